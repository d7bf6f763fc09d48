"""Track a sequence end to end: scene + keypoints + camera (+ contacts) -> ``RUN/``.

``RUN/motion.npz`` (see :mod:`anchorhoi_sim.motion`), ``RUN/scene/`` (a copy of the scene) and
``RUN/solver_log.json`` (per-iteration cost, step, time, termination reason, per pass).

The solve: a per-frame warm start, contact labels and an object path from it, then whole-sequence
LM with the labels re-estimated once half-way (see :func:`track`).
"""

from __future__ import annotations

import dataclasses
import json
import os
import shutil
import time
import warnings
from dataclasses import dataclass, field
from pathlib import Path

import mujoco
import numpy as np
from numpy.typing import NDArray

from anchorhoi_sim.errors import InputError
from anchorhoi_sim.model.object import OBJECT_BODY
from anchorhoi_sim.track.balance import balance_frames
from anchorhoi_sim.track.heading import drag_frames, drag_heading_targets, turn_with_heading
from anchorhoi_sim.track.feet import stance_weights, still_in_image
from anchorhoi_sim.track.groups import grasp_mask, grasping_groups, object_held
from anchorhoi_sim.track.labels import (STATIC_CONTACT_TOL, engage_weights, estimate_contact_labels, far_contacts,
                                        object_clearance, object_rest_frames, seen_object_clearance)
from anchorhoi_sim.track.level import level_frames
from anchorhoi_sim.track.mask_path import (MaskPath, mask_object_path, object_path_call, observed_in_motion,
                                           with_observed_object)
from anchorhoi_sim.track.problem import ContactPair, TrackProblem, make_layout
from anchorhoi_sim.track.release import hold_through_body
from anchorhoi_sim.track.settings import TrackSettings, as_settings, load_settings, parse_weights
from anchorhoi_sim.track.tangent import root_linear_dofs
from anchorhoi_sim.track.terms.penetration import penetration_pairs
from anchorhoi_sim.track.skin_clearance import ClearanceReport, EngagedContacts, clear_skin
from anchorhoi_sim.track.silhouette import ObjectMasks, convex_points, read_object_masks, surface_points, with_person
from anchorhoi_sim.track.solver import SolveResult, levenberg_marquardt

STATIC_KEY = "static"


# --------------------------------------------------------------------------- contacts file

_REGION_OF_BODY = {"left_wrist": "left_hand", "right_wrist": "right_hand", "left_foot": "left_foot",
                   "right_foot": "right_foot", "pelvis": "buttocks", "left_hip": "thighs", "right_hip": "thighs",
                   "spine1": "back", "spine2": "back", "spine3": "back"}


def contact_pairs_to_json(pairs: list[ContactPair], object_pose=None) -> dict:
    """A ``contacts.json`` dict in the :mod:`anchorhoi_sim.contacts` format for ``pairs`` (normals are
    approximated by the direction from the object origin to the object point)."""
    from anchorhoi_sim.contacts import ContactPair as CP, ContactSet, contacts_to_dict

    cps = []
    for p in pairs:
        n = np.asarray(p.object_point, float)
        n = n / np.linalg.norm(n) if np.linalg.norm(n) > 1e-9 else np.array([0.0, 0.0, 1.0])
        cps.append(CP(p.body, _REGION_OF_BODY.get(p.body, "left_hand"), np.asarray(p.human_point, float), -n,
                      np.asarray(p.object_point, float), n, 0.0, 0.0, -1, -1))
    regions = tuple(dict.fromkeys(c.region for c in cps))
    pos, quat = object_pose if object_pose is not None else (np.zeros(3), np.array([1.0, 0, 0, 0]))
    return contacts_to_dict(ContactSet(tuple(cps), None, regions, 0.02, 0.6, 0.35, 0, len(cps),
                                       np.asarray(pos, float), np.asarray(quat, float)))


def tracker_pairs(contact_set, model: mujoco.MjModel, source: str = "contacts") -> list[ContactPair]:
    """The tracker's pairs of a :class:`~anchorhoi_sim.contacts.ContactSet` (body, human point in the
    body frame, object point in the object frame, the frame the pair was found at); bodies must exist.

    Pairs that meet in the scene's static HOI are anchored to it (:func:`anchor_to_static_pose`)."""
    pairs = [ContactPair(str(c.body), np.asarray(c.human_point, float).reshape(3),
                         np.asarray(c.object_point, float).reshape(3), int(c.frame)) for c in contact_set.pairs]
    for p in pairs:
        if mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, p.body) < 0:
            raise InputError(source, f"contact body {p.body!r} is not a body of the scene")
        if not (np.isfinite(p.human_point).all() and np.isfinite(p.object_point).all()):
            raise InputError(source, f"contact on {p.body!r} has non-finite coordinates")
    return anchor_to_static_pose(pairs, model, static_qpos(model))


#: Most anchor pairs the tracker takes: more are subsampled evenly (file order kept) with a warning. Each
#: pair adds residual rows to every frame; 2,200 pairs took 25 s and 1.5 GB, 10,500 over 600 s and ~10 GB,
#: while extraction gives about a hundred (``contacts --num-object-points 512``).
MAX_TRACK_PAIRS = 512


def cap_pairs(pairs: list[ContactPair], source: str = "contacts") -> tuple[list[ContactPair], list[str]]:
    """``pairs`` subsampled evenly to at most :data:`MAX_TRACK_PAIRS`, and the note saying so (if any)."""
    if len(pairs) <= MAX_TRACK_PAIRS:
        return pairs, []
    keep = np.unique(np.linspace(0, len(pairs) - 1, MAX_TRACK_PAIRS).round().astype(int))
    return [pairs[i] for i in keep], [f"{source}: {len(pairs)} contact pairs subsampled evenly to "
                                      f"{len(keep)} (the tracker's maximum, MAX_TRACK_PAIRS)"]


def read_contact_pairs(path: str | Path, model: mujoco.MjModel) -> list[ContactPair]:
    """:func:`tracker_pairs` of ``contacts.json`` (``anchorhoi_sim.contacts.read_contacts``)."""
    from anchorhoi_sim.contacts import read_contacts

    return tracker_pairs(read_contacts(path), model, str(path))


def anchor_to_static_pose(pairs: list[ContactPair], model: mujoco.MjModel, qpos: NDArray[np.float64],
                          tol: float = STATIC_CONTACT_TOL) -> list[ContactPair]:
    """Pairs whose points lie within ``tol`` (m) of each other at ``qpos`` (``(nq,)``, the static HOI)
    get, as their object point, the human point's place in the object frame at that pose.

    Extracted contact keypoints pair a skin vertex with the nearest of a few hundred object surface
    samples, so they are up to ~2.5 cm apart in the static HOI itself. Pulling them together would drag
    the body into the object; anchored, the static HOI meets every contact exactly and tracking keeps
    that relation while the contact is engaged. Pairs that do not meet at ``qpos`` (taken from another
    frame) are kept as they are.
    """
    d = mujoco.MjData(model)
    d.qpos[:] = qpos
    mujoco.mj_kinematics(model, d)
    ob = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, OBJECT_BODY)
    if ob < 0:
        return pairs
    Ro, po = d.xmat[ob].reshape(3, 3), d.xpos[ob]
    out = []
    for p in pairs:
        b = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, p.body)
        xh = d.xpos[b] + d.xmat[b].reshape(3, 3) @ p.human_point
        meets = np.linalg.norm(xh - (po + Ro @ p.object_point)) <= tol
        out.append(ContactPair(p.body, p.human_point, Ro.T @ (xh - po), p.engage_from) if meets else p)
    return out


# --------------------------------------------------------------------------- problem

def static_qpos(model: mujoco.MjModel) -> NDArray[np.float64]:
    """The scene's ``static`` keyframe qpos (else ``qpos0``)."""
    k = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_KEY, STATIC_KEY)
    return np.array(model.key_qpos[k] if k >= 0 else model.qpos0, dtype=float)


def build_problem(model: mujoco.MjModel, camera, kp_format: str, kp_xy: NDArray[np.float64],
                  kp_conf: NDArray[np.float64], contacts: list[ContactPair] | None = None,
                  weights: TrackSettings | dict[str, float] | None = None, static: NDArray[np.float64] | None = None,
                  object_masks: ObjectMasks | None = None) -> TrackProblem:
    """A :class:`TrackProblem` for a scene model, an OpenCV camera and keypoints ``(T, K, 2)`` px
    (``object_masks``: per-frame object mask outlines for the silhouette term); ``weights``: the
    settings, or term weights by flat name over the defaults
    (:data:`~anchorhoi_sim.track.settings.WEIGHT_KEYS`)."""
    from anchorhoi_sim.keypoints.camera import undistort_pixels
    from anchorhoi_sim.keypoints.mapping import keypoint_names, site_names

    dist = np.asarray(camera.dist, float)
    if dist.size > 5 and np.any(dist[5:] != 0):
        raise InputError(camera.source or "camera", "only k1, k2, p1, p2, k3 distortion is supported by track")
    ids = []
    for name in site_names(kp_format):
        sid = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_SITE, name)
        if sid < 0:
            raise InputError("scene", f"scene has no keypoint site {name!r}")
        ids.append(sid)
    w = as_settings(weights)
    pairs, kind = penetration_pairs(model)
    margin = np.where(kind == 2, w.terms.penetration.self_margin, w.terms.penetration.margin)
    contacts = list(contacts or [])
    T = len(kp_xy)
    layout = make_layout(model)
    outline = surface = None
    if object_masks is not None:
        if len(object_masks.polygons) != T:
            raise InputError(object_masks.source or "masks", f"has {len(object_masks.polygons)} frames, the "
                                                             f"keypoints {T}")
        if layout.object_body < 0 or len(outline := convex_points(model, layout.object_body)) < 4:
            raise InputError(object_masks.source or "masks", "the scene has no object collision mesh to match "
                                                             "the masks with")
        surface = surface_points(model, layout.object_body)
        names = keypoint_names(kp_format)
        # the distance maps are in the undistorted image
        seen = undistort_pixels(camera, np.asarray(kp_xy, float)).reshape(np.shape(kp_xy))
        object_masks = with_person(object_masks, seen, np.asarray(kp_conf, float), names)
    return TrackProblem(model, mujoco.MjData(model), layout,
                        static_qpos(model) if static is None else np.asarray(static, float),
                        np.asarray(camera.K, float), dist[:5], np.asarray(camera.R, float), np.asarray(camera.t, float),
                        np.array(ids), np.asarray(kp_xy, float), np.asarray(kp_conf, float), contacts,
                        np.ones((T, len(contacts))), pairs, margin, w, pen_kind=kind,
                        object_masks=object_masks, object_outline=outline, object_surface=surface)


# --------------------------------------------------------------------------- tracking

@dataclass
class TrackResult:
    """Tracked motion and what the solver did.

    ``stages``: seconds per stage (warm start, hypothesis solve, labels, final solve);
    ``final_start``: ``(T, nq)`` the start of the final solve (baselines start there too);
    ``problem``: the problem with the labels, fixed dofs, stance and support weights of the final solve;
    ``clearance``: what the skin clearance pass (:mod:`~anchorhoi_sim.track.skin_clearance`) moved.
    """

    qpos: NDArray[np.float64]                     # (T, nq)
    labels: NDArray[np.uint8]                     # (T, C) per contact group
    groups: tuple[str, ...]
    passes: list[SolveResult]
    warnings: list[str] = field(default_factory=list)
    seconds: float = 0.0
    stages: dict[str, float] = field(default_factory=dict)
    final_start: NDArray[np.float64] | None = None
    problem: TrackProblem | None = None           # the problem as configured for the final solve
    clearance: ClearanceReport | None = None      # the skin clearance pass after the final solve
    warm_starts: dict[str, dict[str, float]] = field(default_factory=dict)   # each start's final costs
    kept_start: str = ""                          # the warm start whose solve was kept


def _pair_weights(problem: TrackProblem, labels: NDArray[np.uint8]) -> NDArray[np.float64]:
    col = {g: i for i, g in enumerate(problem.contact_groups)}
    return np.stack([labels[:, col[c.body]] for c in problem.contacts], axis=1).astype(float)


def object_support(labels: NDArray[np.uint8], groups: tuple[str, ...], object_on_floor: bool) -> NDArray[np.float64]:
    """``(T,)`` 1 on frames where fewer than two grasping groups are engaged (one hand pushes or drags;
    lifting takes two hands or forearms), if the object starts on the floor (``object_on_floor``)."""
    return ((grasping_groups(labels, groups) < 2) & object_on_floor).astype(float)


def held_in_both_hands(labels: NDArray[np.uint8], groups: tuple[str, ...]) -> NDArray[np.float64]:
    """``(T-1,)`` 1 where two or more grasping groups are engaged on either end of the interval [t, t+1]
    (the object then moves with the shoulders, :mod:`~anchorhoi_sim.track.terms.held`)."""
    both = grasping_groups(labels, groups) >= 2
    return (both[:-1] | both[1:]).astype(float)


def held_rows(labels: NDArray[np.uint8], groups: tuple[str, ...]) -> NDArray[np.float64] | None:
    """:func:`held_in_both_hands`, or ``None`` when no interval is held (no rows, no offsets to compute)."""
    held = held_in_both_hands(labels, groups)
    return held if held.any() else None


def object_rest(labels: NDArray[np.uint8], groups: tuple[str, ...],
                in_motion: NDArray[np.bool_] | None = None) -> NDArray[np.float64]:
    """``(T-1,)`` 1 where no grasping group is engaged on either end of the interval [t, t+1] and the
    object's masks do not show it in motion there (``in_motion`` ``(T-1,)``)."""
    held = object_held(labels, groups)
    rest = ~(held[:-1] | held[1:])
    if in_motion is not None:
        rest &= ~in_motion
    return rest.astype(float)


def fixed_object(problem: TrackProblem, labels: NDArray[np.uint8], rest_frames: int = 0,
                 observed_moving: NDArray[np.bool_] | None = None) -> NDArray[np.bool_]:
    """``(T, nv)`` mask of the object dofs on the frames before a grasping group first holds the object,
    and on the first ``rest_frames`` frames: the object still rests at its static pose there
    (:func:`~anchorhoi_sim.track.labels.object_rest_frames`). An object that nothing ever grasps is
    fixed on every frame.

    Once put down, the object stays free: where it rests is unknown (the start holds it where it was
    last held, possibly in the air), so the object-support rows settle it on the floor and the
    released velocity weight keeps it still.

    ``observed_moving`` ``(T,)``: frames where the object's masks show it moved
    (:class:`~anchorhoi_sim.track.mask_path.MaskPath`); the object is free there, grasped or not."""
    fixed = np.zeros((problem.T, problem.nv), dtype=bool)
    held = object_held(labels, problem.contact_groups)
    first = int(np.argmax(held)) if held.any() else problem.T
    still = np.arange(problem.T) < max(first, rest_frames)
    if observed_moving is not None:
        still &= ~observed_moving
    fixed[np.ix_(still, problem.layout.object_dofs)] = True
    return fixed


def without_object_penetration(problem: TrackProblem) -> TrackProblem:
    """``problem`` without its human-object penetration pairs (same data otherwise).

    The "engaged" hypothesis forces every contact on every frame; where a hand has in fact let go,
    the object it drags along ends up in the body, and resolving that penetration would dominate the
    hypothesis solve. Its evidence is the arm chains' keypoint fit and the contact stretch, so the
    hypothesis is solved without those pairs (floor and self pairs stay)."""
    kind = problem.pen_kinds()
    keep = kind != 0
    return dataclasses.replace(problem, pen_pairs=problem.pen_pairs[keep], pen_margin=problem.pen_margin[keep],
                               pen_kind=kind[keep])


def engaged_contacts(problem: TrackProblem) -> EngagedContacts | None:
    """The anchor contacts' human points and the frames the final solve engages them on."""
    if not problem.contacts or problem.contact_weight is None:
        return None
    bodies = np.array([problem.model.body(c.body).id for c in problem.contacts], dtype=np.int64)
    return EngagedContacts(bodies, np.array([c.human_point for c in problem.contacts], float),
                           np.asarray(problem.contact_weight, float))


def keeps_out_of_object(problem: TrackProblem) -> bool:
    """Whether ``problem``'s objective keeps the human out of the object (human-object penetration
    pairs with a positive weight)."""
    return bool(np.any(problem.pen_kinds() == 0)) and problem.settings.terms.penetration.weight > 0


def rest_at_static_pose(problem: TrackProblem, qpos: NDArray[np.float64], rest: int) -> NDArray[np.float64]:
    """``qpos`` with the object back at its static pose on the first ``rest`` frames, the human root
    shifted by the same translation (the hands that dragged it keep holding it; the shift is mostly
    along the camera rays, where single-view depth is uncertain)."""
    out = np.array(qpos, copy=True)
    oq = problem.layout.object_qpos
    root = root_linear_dofs(problem.model, problem.layout)
    if rest <= 0 or not len(oq):
        return out
    shift = problem.static_qpos[oq[:3]] - out[:rest, oq[:3]]
    if len(root):
        radr = int(problem.model.jnt_qposadr[int(problem.model.dof_jntid[root[0]])])
        out[:rest, radr:radr + 3] += shift
    out[:rest, oq] = problem.static_qpos[oq]
    return out


#: m: on a frame without a mask, the engaged solution's object farther than this from the masks' path
#: (bridged between the fits around the frame) is not taken as the start. The hypothesis solve can let a
#: held chair drift most of a metre between two masks; where a person cuts the masks, the bridge itself
#: can be a few decimetres off and the hands are the better guess (measurements: CHANGELOG.md).
BRIDGE_TOL = 0.5


def labelled_start(problem: TrackProblem, q_engaged: NDArray[np.float64], q_free: NDArray[np.float64],
                   labels: NDArray[np.uint8], object_on_floor: bool = False,
                   observed: MaskPath | None = None) -> NDArray[np.float64]:
    """Start of the final solve ``(T, nq)``: the all-engaged solution on frames where every group is
    engaged, the contact-free one elsewhere; the object follows its masks' path (``observed``) on the
    frames they show it moved, held or not, else the engaged solution while a grasping group holds it
    (on a frame without a mask that the masks show moved, the masks' path bridged between the fits
    around it where the engaged solution lies more than :data:`BRIDGE_TOL` from it),
    and stays where it was last held (at rest) otherwise: the masks place the object in the image to a
    few pixels, where the hands, a few centimetres off in depth, would turn a large object about its
    grip. An object that started on the floor (``object_on_floor``) is lowered onto it where it was
    let go."""
    out = np.where(labels.all(axis=1)[:, None], q_engaged, q_free)
    oq = problem.layout.object_qpos
    held = object_held(labels, problem.contact_groups)
    pose = problem.static_qpos[oq]
    bridge = observed.bridged() if observed is not None else None
    for t in range(len(out)):
        if observed is not None and observed.moving[t] and observed.observed[t]:
            pose = np.concatenate([observed.position[t], observed.quat[t]])
        elif held[t] and observed is not None and observed.moving[t] and (
                np.linalg.norm(q_engaged[t, oq[:3]] - bridge[0][t]) > BRIDGE_TOL):
            pose = np.concatenate([bridge[0][t], bridge[1][t]])
        elif held[t]:
            pose = q_engaged[t, oq]
        out[t, oq] = pose
    if observed is not None:
        held = held | observed.moving
    if object_on_floor and held.any():
        let_go = ~held & (np.arange(len(out)) > int(np.argmax(held)))
        if let_go.any():
            out[let_go, oq[2]] -= object_clearance(problem, out[let_go])
    return out


def balance_targets(problem: TrackProblem, qpos: NDArray[np.float64], labels: NDArray[np.uint8]
                    ) -> tuple[NDArray[np.float64], NDArray[np.bool_]]:
    """``(T,)`` balance weights and ``(T,)`` whether the object's mass counts, for the final solve
    from its start ``qpos`` ``(T, nq)``: frames standing on both feet (``problem.stance``) where no
    contact group bears weight, hands holding the object off the floor (more than 2 cm up) excepted
    (:func:`~anchorhoi_sim.track.balance.balance_frames`)."""
    T = problem.T
    groups = problem.contact_groups
    lifted = (object_clearance(problem, qpos) > problem.settings.labels.lifted_clearance
              if problem.layout.object_body >= 0 else np.zeros(T, bool))
    grasp = grasp_mask(groups)
    bearing = labels.astype(bool) & ~(grasp[None, :] & lifted[:, None])     # (T, C); C may be 0
    stance = problem.stance if problem.stance is not None else np.zeros((max(T - 1, 0), 2))
    return (balance_frames(stance, bearing.any(axis=1), problem.settings.labels.settle_frames),
            object_held(labels, groups) & lifted)


def track(problem: TrackProblem, *, iterations: int | None = None, hypothesis_iterations: int | None = None,
          estimate_labels: bool = True, progress: bool = True) -> TrackResult:
    """Track the whole sequence (``problem`` is left as it is: the solves work on a copy, which the
    result holds). Iterations default to ``problem.settings.solver``.

    1. per-frame warm start (:func:`~anchorhoi_sim.track.warmstart.sequential_warm_start`): keypoints
       only, object at rest (hypothesis "released");
    2. with contacts: whole-sequence LM (``hypothesis_iterations``) with every contact engaged and the
       object free (hypothesis "engaged", without human-object penetration pairs unless the object is
       static), except support contacts (not hands) plainly apart in the warm start
       (:func:`~anchorhoi_sim.track.labels.far_contacts`); labels by the hypothesis test with change
       points (:mod:`~anchorhoi_sim.track.labels`);
    3. final whole-sequence LM (up to ``iterations``; stops on a relative cost decrease < 5e-3 by a step
       the quadratic model predicted well or promised < 5e-3 for) with the labels: engaged contacts
       pull; the object is fixed at its static pose until first grasped, is carried level
       (:mod:`~anchorhoi_sim.track.level`) and, once put down, rests (free, kept still, on its support
       and flat on the face it stood on);
       planted feet stand flat; an object one hand drags along the floor turns with the pelvis heading
       (:mod:`~anchorhoi_sim.track.heading`, also in the start); standing on both feet with nothing
       else bearing weight, the centre of mass stays over them (:mod:`~anchorhoi_sim.track.balance`).

    With ``solver.warm_starts`` 2 (the default), steps 2-3 run from two sweeps: one whose prediction
    carries all motion on with the same momentum, and one that holds the motion the keypoints do not see
    (``solver.unseen_momentum``: a limb turning along the camera rays). A single view leaves that depth
    free, and a sweep that carries it on past a pose where it is ambiguous (an arm swinging through the
    plane of the camera rays) settles on the wrong side, which the whole-sequence solves do not leave.
    The run whose final keypoint cost is lower is kept: the motion that explains the images better.
    The keypoint term is the same in both runs, while their labels set different contact weights, so
    their whole objectives are not comparable: a run that let go of everything would be cheaper. The
    skin clearance pass (:mod:`~anchorhoi_sim.track.skin_clearance`) then runs on the kept one.

    Both LM solves of a sequence of :data:`~anchorhoi_sim.track.banded.MIN_SPLIT_FRAMES` frames or more
    run in two halves (:mod:`~anchorhoi_sim.track.partition`); the worker process that takes the
    second half (:mod:`~anchorhoi_sim.track.worker`) is started here, to boot during the warm start.
    """
    from anchorhoi_sim.track import worker
    from anchorhoi_sim.track.banded import MIN_SPLIT_FRAMES
    from anchorhoi_sim.track.warmstart import sequential_warm_start

    t0 = time.perf_counter()
    problem = dataclasses.replace(problem, data=mujoco.MjData(problem.model))   # the caller's stays as it is
    solver = problem.settings.solver
    iterations = solver.iterations if iterations is None else iterations
    hypothesis_iterations = solver.hypothesis_iterations if hypothesis_iterations is None else hypothesis_iterations
    if problem.T >= MIN_SPLIT_FRAMES:
        worker.start()                                    # boots during the warm start
    stages: dict[str, float] = {}
    notes: list[str] = []
    if not np.any(problem.kp_conf > 0):
        notes.append("no keypoint has positive confidence: the motion is the static pose held by the "
                     "smoothness and prior terms")
        warnings.warn(notes[-1], stacklevel=2)
    T = problem.T
    groups = problem.contact_groups
    problem.drag_heading = None                           # set from the labels, for the final solve only
    problem.object_level = None                           # likewise
    problem.balance = problem.balance_object = None       # likewise
    # the object's masks, if any: their path needs only the masks and the static pose, so with a
    # grasping group (the warm start then does not depend on it) it is found in the worker meanwhile
    path_call = object_path_call(problem)
    job = None
    if path_call is not None and grasp_mask(groups).any() and problem.T >= MIN_SPLIT_FRAMES:
        job = worker.Job(mask_object_path, *path_call[0], **path_call[1])
        observed = None
    else:
        observed = mask_object_path(*path_call[0], **path_call[1]) if path_call is not None else None
    stages["object masks"] = time.perf_counter() - t0
    moving = observed.moving if observed is not None else None
    static_object = not grasp_mask(groups).any() and not (moving is not None and moving.any())
    still = still_in_image(problem, np.tile(problem.static_qpos, (T, 1)))
    problem.foot_ground = still.astype(float)
    starts = {"momentum": sequential_warm_start(problem, static_object=static_object, still=still)}
    if solver.warm_starts > 1:
        starts["unseen held"] = sequential_warm_start(problem, static_object=static_object, still=still,
                                                      unseen_momentum=solver.unseen_momentum)
    if job is not None:
        t1 = time.perf_counter()
        observed = job.result()
        stages["object masks"] += time.perf_counter() - t1
    stages["warm start"] = time.perf_counter() - t0
    branches = {name: _solve_from_warm_start(dataclasses.replace(problem, data=mujoco.MjData(problem.model)), q,
                                             observed, static_object, iterations=iterations,
                                             hypothesis_iterations=hypothesis_iterations,
                                             estimate_labels=estimate_labels, progress=progress,
                                             start=f" [{name} start]" if len(starts) > 1 else "")
                for name, q in starts.items()}
    kept = min(branches, key=lambda name: branches[name].passes[-1].costs.get("keypoints", 0.0))
    best = branches[kept]
    for branch in branches.values():
        for stage, seconds in branch.stages.items():
            stages[stage] = stages.get(stage, 0.0) + seconds
    if keeps_out_of_object(best.problem):     # not in a contact-free pass, which lets the body through
        t1 = time.perf_counter()
        best.qpos, best.clearance = clear_skin(problem.model, problem.layout, best.qpos, problem.settings.clearance,
                                               progress, engaged_contacts(best.problem))
        stages["skin clearance"] = time.perf_counter() - t1
    best.warm_starts = {name: {"keypoints": branch.passes[-1].costs.get("keypoints", 0.0),
                               "total": branch.passes[-1].cost} for name, branch in branches.items()}
    best.kept_start = kept
    best.stages = stages
    best.warnings = notes + best.warnings
    best.seconds = time.perf_counter() - t0
    return best


def _solve_from_warm_start(problem: TrackProblem, q: NDArray[np.float64], observed: MaskPath | None,
                           static_object: bool, *, iterations: int, hypothesis_iterations: int,
                           estimate_labels: bool, progress: bool, start: str = "") -> TrackResult:
    """Steps 2-3 of :func:`track` from the warm start ``q`` ``(T, nq)`` on
    ``problem`` (its own copy: the labels, weights and targets are set on it); ``observed``: the
    object's path from its masks, or None."""
    from anchorhoi_sim.track.warmstart import object_path

    lab, solver = problem.settings.labels, problem.settings.solver
    T = problem.T
    groups = problem.contact_groups
    stages: dict[str, float] = {}
    notes: list[str] = []
    moving = observed.moving if observed is not None else None
    in_motion = observed_in_motion(observed)
    if observed is not None:
        q = with_observed_object(problem, q, observed)
    still = still_in_image(problem, q)
    problem.foot_ground = still.astype(float)
    problem.stance = stance_weights(problem.model, q, still, lab)
    passes = []
    labels = np.ones((T, len(groups)), np.uint8)
    rest = 0
    on_floor = bool(object_clearance(problem, problem.static_qpos[None])[0] <= lab.on_floor)
    problem.object_support = object_support(labels, groups, on_floor)
    if problem.contacts:
        reach = engage_weights(problem)                   # 0 before a pair's region reaches the object
        labels[:] = np.stack([reach[:, [p for p, c in enumerate(problem.contacts) if c.body == g]].max(axis=1)
                              for g in groups], axis=1).astype(np.uint8)
        problem.contact_weight = _pair_weights(problem, labels)
        problem.object_rest = object_rest(labels, groups, in_motion)
        problem.held = held_rows(labels, groups)
        problem.fixed = fixed_object(problem, labels, observed_moving=moving)
        q_e = object_path(problem, q, labels)
        if estimate_labels:
            t1 = time.perf_counter()
            hyp_problem = problem if static_object else without_object_penetration(problem)
            far = far_contacts(hyp_problem, q_e)          # support contacts plainly apart: let go
            if far.any() or (reach < 1).any():
                hyp_problem = dataclasses.replace(hyp_problem, contact_weight=np.where(far, 0.0, reach))
            hyp = levenberg_marquardt(hyp_problem, q_e, max_iterations=hypothesis_iterations,
                                      progress=progress, desc=f"track{start} (hypothesis: engaged)")
            passes.append(hyp)
            stages["hypothesis solve"] = time.perf_counter() - t1
            t1 = time.perf_counter()
            labels, _ = estimate_contact_labels(problem, hyp.qpos, q, seen_object_clearance(problem, observed))
            q_free = q
            labels, q, kept = hold_through_body(
                problem, labels, lambda lab_: labelled_start(problem, hyp.qpos, q_free, lab_, on_floor, observed),
                lab.release_depth)
            if kept:
                notes.append(f"{kept} frame(s) kept held: the body passed through the object where the "
                             "keypoints alone had it let go")
            rest = object_rest_frames(problem)     # the final solve holds a resting object still
            if moving is not None and moving.any():
                # the masks show when it starts to move: until then it rests, hands on it or not
                rest = int(np.argmax(moving))
            q = rest_at_static_pose(problem, q, rest)
            stages["labels"] = time.perf_counter() - t1
        else:
            q = q_e
        problem.contact_weight = _pair_weights(problem, labels)
        problem.object_rest = object_rest(labels, groups, in_motion)
        problem.held = held_rows(labels, groups)
    elif in_motion is not None:
        problem.object_rest = object_rest(labels, groups, in_motion)
    problem.fixed = fixed_object(problem, labels, rest, moving)
    problem.object_support = object_support(labels, groups, on_floor)
    problem.stance = stance_weights(problem.model, q, still, lab)
    w = problem.settings.terms
    if problem.contacts and w.drag_heading.weight > 0:
        drag = drag_frames(labels, groups, on_floor, lab.drag_min_frames)
        if observed is not None:                          # the masks show how the object turns there
            drag = drag & ~observed.observed
        problem.drag_heading = drag_heading_targets(problem, q, drag)
        q = turn_with_heading(problem, q)
    if problem.contacts and w.object_level.weight > 0:
        problem.object_level = level_frames(problem.fixed[:, problem.layout.object_dofs].all(axis=1), on_floor)
    if w.balance.weight > 0:
        problem.balance, problem.balance_object = balance_targets(problem, q, labels)
    t1 = time.perf_counter()
    res = levenberg_marquardt(problem, q, max_iterations=iterations, progress=progress, desc=f"track{start}")
    passes.append(res)
    stages["final solve"] = time.perf_counter() - t1
    if (still := still_falling(res, solver.ftol)) is not None:
        notes.append(f"the final solve stopped at its cap of {res.iterations} iterations while its cost still fell "
                     f"{100 * still:.1f} % per iteration: the motion is not converged (raise the cap with "
                     "--iterations or the settings' solver.iterations)")
    if not problem.contacts:
        notes.append("no contact pairs were given: nothing holds the object"
                     + (" (its masks move it)" if moving is not None and moving.any() else ""))
    elif not labels.any():
        notes.append("no contact pair was ever engaged: nothing held the object"
                     + (" (its masks move it)" if moving is not None and moving.any() else ""))
    return TrackResult(res.qpos, labels, groups, passes, notes, 0.0, stages, q, problem)


def still_falling(res: SolveResult, ftol: float) -> float | None:
    """The relative cost decrease of the last accepted step of a solve ``res`` that stopped at its
    iteration cap while that decrease was above ``ftol`` (the solver's own stopping rule); else None."""
    if res.reason != "max_iterations":
        return None
    costs = [e["cost"] for e in res.log if e.get("accepted")]
    if len(costs) < 2 or costs[-2] <= 0:
        return None
    rel = (costs[-2] - costs[-1]) / costs[-2]
    return rel if rel > ftol else None


def _frames_of(camera, kp_format: str, kp_xy, kp_conf, contacts: list[ContactPair], masks: ObjectMasks | None,
               order: NDArray[np.int_], start: int) -> tuple:
    """The inputs of :func:`build_problem` on the frames ``order`` (a slice of the sequence, maybe
    reversed), the pairs' first engageable frames counted from ``start`` (0 when reversed: the labels
    decide how long each stays engaged going back in time)."""
    reverse = len(order) > 1 and order[1] < order[0]
    pairs = [dataclasses.replace(p, engage_from=0 if reverse else max(0, p.engage_from - start)) for p in contacts]
    sub = None if masks is None else masks.select(order)
    return camera, kp_format, kp_xy[order], kp_conf[order], pairs, sub


def track_from_frame(model: mujoco.MjModel, camera, kp_format: str, kp_xy, kp_conf, contacts: list[ContactPair],
                     weights, masks: ObjectMasks | None, static_frame: int, *,
                     iterations: int | None = None, progress: bool = True, free: bool = False) -> TrackResult:
    """Track a sequence whose static HOI is frame ``static_frame`` (``K``): frames ``K..T-1`` forward and
    ``K..0`` backward in time, each a sequence that starts at the static HOI (the objective is the same
    either way in time: reprojection, contacts, penetration and smoothness do not know its direction),
    joined at frame ``K``, which both pin to the static HOI. ``free``: without human-object penetration
    (the contact-free pass of :mod:`anchorhoi_sim.engagement`)."""
    T = len(kp_xy)
    parts = []
    for order in (np.arange(static_frame, T), np.arange(static_frame, -1, -1)):
        args = _frames_of(camera, kp_format, np.asarray(kp_xy), np.asarray(kp_conf), contacts, masks, order,
                          static_frame)
        problem = build_problem(model, *args[:5], weights, object_masks=args[5])
        if free:
            problem = without_object_penetration(problem)
        parts.append(track(problem, iterations=iterations, progress=progress))
    fwd, back = parts
    qpos = np.concatenate([back.qpos[::-1][:-1], fwd.qpos])
    labels = np.concatenate([back.labels[::-1][:-1], fwd.labels])
    start = np.concatenate([back.final_start[::-1][:-1], fwd.final_start])
    stages = {k: fwd.stages.get(k, 0.0) + back.stages.get(k, 0.0) for k in {**fwd.stages, **back.stages}}
    notes = [f"static HOI at frame {static_frame}: frames {static_frame}..{T - 1} tracked forward, "
             f"{static_frame}..0 backward"] + fwd.warnings + [w for w in back.warnings if w not in fwd.warnings]
    starts = {f"{part} {name}": costs for part, r in (("backward", back), ("forward", fwd))
              for name, costs in r.warm_starts.items()}
    return TrackResult(qpos, labels, fwd.groups, back.passes + fwd.passes, notes, fwd.seconds + back.seconds,
                       stages, start, fwd.problem, _joined_clearance(back.clearance, fwd.clearance), starts,
                       f"backward {back.kept_start}, forward {fwd.kept_start}")


def track_keypoints(model: mujoco.MjModel, camera, kp_format: str, kp_xy, kp_conf, contacts: list[ContactPair],
                    weights, masks: ObjectMasks | None, static_frame: int = 0, *, iterations: int | None = None,
                    progress: bool = True) -> TrackResult:
    """Track a keypoint sequence whose static HOI is frame ``static_frame``: :func:`track` of its
    problem, or :func:`track_from_frame` when that frame is not the first."""
    if static_frame:
        return track_from_frame(model, camera, kp_format, kp_xy, kp_conf, contacts, weights, masks, static_frame,
                                iterations=iterations, progress=progress)
    problem = build_problem(model, camera, kp_format, kp_xy, kp_conf, contacts, weights, object_masks=masks)
    return track(problem, iterations=iterations, progress=progress)


def _joined_clearance(back: ClearanceReport | None, fwd: ClearanceReport | None) -> ClearanceReport | None:
    """The clearance reports of the backward and forward halves of :func:`track_from_frame` as one."""
    if back is None or fwd is None:
        return back or fwd
    n = len(back.depth_before)
    frames = sorted({n - 1 - t for t in back.frames} | {n - 1 + t for t in fwd.frames})
    join = lambda a, b: np.concatenate([a[::-1][:-1], np.maximum(a[0], b[:1]), b[1:]])  # noqa: E731
    return ClearanceReport(tuple(frames), join(back.depth_before, fwd.depth_before),
                           join(back.depth_after, fwd.depth_after))


def solver_log(result: TrackResult) -> dict:
    """The ``solver_log.json`` content."""
    out = {"seconds": result.seconds, "stages": result.stages, "warnings": result.warnings,
           "warm_starts": {"final_costs": result.warm_starts, "kept": result.kept_start},
           "passes": [{"iterations": p.iterations, "termination": p.reason, "final_cost": p.cost,
                       "final_costs": p.costs, "seconds": p.seconds, "log": p.log} for p in result.passes]}
    if result.clearance is not None:
        c = result.clearance
        out["skin_clearance"] = {"frames_moved": len(c.frames),
                                 "deepest_before_mm": round(1000 * float(c.depth_before.max(initial=0.0)), 3),
                                 "deepest_after_mm": round(1000 * float(c.depth_after.max(initial=0.0)), 3)}
    return out


def bundle_files(scene_dir: Path, out: Path) -> list[str]:
    """The files of the scene bundle in ``scene_dir`` that a run copies (relative paths): those its
    manifest lists, else every file, but never the run being written (``out`` and its staging siblings,
    e.g. ``track --scene . --out run`` started inside the scene)."""
    from anchorhoi_sim.outputs import list_files, read_manifest

    scene_dir = Path(os.path.abspath(scene_dir))
    info = read_manifest(scene_dir)
    files = info["files"] if info is not None and info["kind"] == "scene" else list_files(scene_dir)
    keep = []
    for rel in files:
        path = scene_dir / rel
        if not path.is_file():
            continue
        inside = [p for p in (path, *path.parents) if p.parent == out.parent]
        if inside and (inside[0] == out or inside[0].name.startswith(f".{out.name}.")):
            continue
        keep.append(rel)
    return keep


def run_track(scene: str | Path, keypoints: str | Path, camera_path: str | Path, out: str | Path, *,
              contacts: str | Path | None = None, weights: str | dict | None = None, fps: float = 30.0,
              iterations: int | None = None, overwrite: bool = False, progress: bool = True,
              object_masks: str | Path | None = None, static_frame: int = 0,
              config: str | Path | None = None) -> TrackResult:
    """Read the inputs, track, and write ``out`` (complete or absent); ``contacts`` is copied to
    ``out/contacts.json``; ``object_masks``: a directory of per-frame object masks
    (:func:`~anchorhoi_sim.track.silhouette.read_object_masks`); ``config``: a ``track.json`` of
    settings (:mod:`~anchorhoi_sim.track.settings`), ``weights`` (``"k=v,..."`` or a dict of flat
    names) over it; ``iterations`` over both (default the settings')."""
    from anchorhoi_sim.keypoints.camera import read_camera
    from anchorhoi_sim.keypoints.openpose import read_openpose_dir, require_keypoints
    from anchorhoi_sim.motion import motion_from_qpos, save_motion
    from anchorhoi_sim.outputs import check_writable_target, staged_directory

    from anchorhoi_sim.contacts import read_contacts
    from anchorhoi_sim.errors import check_input_file

    from anchorhoi_sim.track.worker import start_for_keypoints

    start_for_keypoints(keypoints, static_frame)          # boots while the inputs are read
    # every path made absolute once, here; the small files are read before the scene is compiled
    scene, keypoints, camera_path = (Path(os.path.abspath(p)) for p in (scene, keypoints, camera_path))
    contacts = Path(os.path.abspath(contacts)) if contacts else None
    object_masks = Path(os.path.abspath(object_masks)) if object_masks else None
    config = Path(os.path.abspath(config)) if config else None
    scene_xml = scene / "scene.xml" if scene.is_dir() else scene
    if not scene_xml.is_file():
        raise InputError(scene, "no scene.xml (build one with 'anchorhoi-sim build')")
    check_input_file(scene_xml, "scene", 64 << 20)
    if not (np.isfinite(fps) and 0 < fps <= 1000):
        raise InputError("--fps", f"must be in (0, 1000], got {fps!r}")
    if iterations is not None and not 1 <= iterations <= 10_000:
        raise InputError("--iterations", f"must be in 1..10000, got {iterations!r}")
    out = check_writable_target(out, overwrite, kind="run")
    cam = read_camera(camera_path)
    seq = require_keypoints(read_openpose_dir(keypoints, width=cam.width, height=cam.height), keypoints)
    base = load_settings(config)
    w = parse_weights(weights, base) if isinstance(weights, (str, type(None))) else base.with_weights(**weights)
    contact_set = read_contacts(contacts) if contacts else None
    masks = read_object_masks(object_masks, len(seq.xy), cam, seq.first_number) if object_masks else None
    if not 0 <= static_frame < len(seq.xy):
        raise InputError("--static-frame", f"must be a frame of the keypoints (0..{len(seq.xy) - 1}), got {static_frame}")
    try:
        model = mujoco.MjModel.from_xml_path(str(scene_xml))
    except ValueError as exc:
        raise InputError(scene_xml, f"MuJoCo cannot load the scene ({' '.join(str(exc).split())})") from None
    from anchorhoi_sim.keypoints.detector_sites import adapt_to_detector   # detected keypoints: sites, filter
    seq, detector_notes = adapt_to_detector(model, keypoints, seq, cam, static_frame)
    pairs, pair_notes = cap_pairs(tracker_pairs(contact_set, model, str(contacts)) if contact_set is not None else [],
                                  str(contacts))
    result = track_keypoints(model, cam, seq.format, seq.xy, seq.conf, pairs, w, masks, static_frame,
                             iterations=iterations, progress=progress)
    result.warnings[:0] = list(seq.warnings) + detector_notes + pair_notes
    motion = motion_from_qpos(model, result.qpos, fps, result.groups, result.labels)
    scene_files = bundle_files(scene_xml.parent, Path(os.path.abspath(out)))
    with staged_directory(out, kind="run", overwrite=overwrite,
                          manifest={"scene": str(scene_xml), "keypoints": str(keypoints),
                                    "camera": str(camera_path), "contacts": str(contacts) if contacts else None,
                                    "object_masks": str(object_masks) if object_masks else None,
                                    "config": str(config) if config else None,
                                    "weights": w.flat_weights(), "fps": fps, "static_frame": static_frame}) as stage:
        save_motion(motion, stage / "motion.npz")
        for rel in scene_files:
            (stage / "scene" / rel).parent.mkdir(parents=True, exist_ok=True)
            shutil.copyfile(scene_xml.parent / rel, stage / "scene" / rel)
        if contacts:                  # the physics check reads RUN/contacts.json
            shutil.copyfile(contacts, stage / "contacts.json")
        (stage / "solver_log.json").write_text(json.dumps(solver_log(result), indent=1) + "\n")
    return result
