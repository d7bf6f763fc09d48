"""Contact labels (engaged / released) by a hypothesis test with change points.

Two solutions of the sequence are compared per frame and contact group g (a human body carrying
anchor contacts):

* hypothesis E ("engaged"): the whole sequence solved with every contact engaged and the object free
  (contacts hold the object rigidly; this also keeps the grip width where wrists are occluded),
  except support contacts plainly apart in the warm start (:func:`far_contacts`);
* hypothesis R ("released"): the warm start, which fits the keypoints with no contact at all.

Evidence (cost units of the objective, ``1/2 |r|^2``):

* ``engaged_cost[t, g]``: robust keypoint cost of g's kinematic chain (e.g. shoulder, elbow, wrist)
  under E + g's contact cost under E, averaged over g's pairs so that a region sampled by many contact
  keypoints weighs as one contact (forcing a contact that is not there distorts the chain or
  stretches the contact) + for a grasping group, the object-support cost under E of the clearance
  beyond ``lift_tol`` where one hand alone holds the object (it would have to float off the floor).
  Penetration under E is not used: it is shared by all groups and, with a few iterations, mostly
  reflects the unconverged solve;
* ``released_cost[t, g]``: the same chain's keypoint cost under R.

Physics, from the object's clearance above the floor under E (lowest hull vertex, m):

* a group that cannot grasp (thighs, buttocks, back, feet: support contacts) cannot hold an object
  that is lifted off its support (clearance > ``lift_tol``, 4 cm by default: the hypothesis solve is not converged): there it is released;
* a grasping group (hands) can let go only while the object rests on its support (clearance
  <= ``lift_tol``): an engaged -> released switch is allowed only on such frames.

Once hypothesis E has put the object down (it came back to its support after being lifted, or after
sliding along it, :func:`put_down_relift`), a frame where E lifts it again gives the hands no margin:
its evidence counts from zero, so only keypoints that fit a carry as well as a release keep the hands
on it. Nothing observes an object without masks, and hands forced onto one that was put down carry it
up as the person stands; a real second lift, which fits the keypoints, stays engaged. And where the
labels leave one hand holding an object that stood on the floor while E had others on it too, that
hand pays for E's lift as a one-hand grasp does from the start (:func:`left_alone_lift`; one pass).

With the object's masks, where they fit it (:class:`~anchorhoi_sim.track.mask_path.MaskPath`) and
show it resting while E holds it more than ``seen_lift_tol`` higher, the object rests (hands may let
go) and every grasping group pays the object-support cost of that lift; the wrists' image grip
(:func:`image_grip`) weighs in by its confidence (:func:`with_image_grip`).

Labels are then fitted per group as the state sequence that minimises the summed evidence plus
``switch_penalty`` per switch (dynamic programming over frames), starting engaged at frame 0 where the
group's contacts meet in the static HOI (they were taken from it; else frame 0 follows the evidence):
a change point model, not a per-frame threshold.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import mujoco
import numpy as np
from numpy.typing import NDArray

from anchorhoi_sim.model.object import floor_clearance
from anchorhoi_sim.track.groups import GRASP_BODIES, grasp_mask
from anchorhoi_sim.track.mask_path import MaskPath
from anchorhoi_sim.track.problem import TrackProblem
from anchorhoi_sim.track.residuals import evaluate
from anchorhoi_sim.track.settings import LabelSettings

#: m: a contact group whose pairs meet this closely in the static HOI holds the object at frame 0.
STATIC_CONTACT_TOL = LabelSettings.static_contact_tol

#: OpenPose keypoints of each contact body's kinematic chain (fallback: every keypoint).
CHAIN_KEYPOINTS: dict[str, tuple[str, ...]] = {
    "left_wrist": ("lshoulder", "lelbow", "lwrist"),
    "right_wrist": ("rshoulder", "relbow", "rwrist"),
    "left_elbow": ("lshoulder", "lelbow", "lwrist"),
    "right_elbow": ("rshoulder", "relbow", "rwrist"),
    "left_hip": ("lhip", "lknee", "lankle"),
    "right_hip": ("rhip", "rknee", "rankle"),
    "left_knee": ("lhip", "lknee", "lankle"),
    "right_knee": ("rhip", "rknee", "rankle"),
    "left_foot": ("lknee", "lankle", "lbigtoe", "lsmalltoe", "lheel"),
    "right_foot": ("rknee", "rankle", "rbigtoe", "rsmalltoe", "rheel"),
    "left_ankle": ("lknee", "lankle", "lbigtoe", "lsmalltoe", "lheel"),
    "right_ankle": ("rknee", "rankle", "rbigtoe", "rsmalltoe", "rheel"),
    "pelvis": ("lhip", "rhip", "neck"),
    "spine1": ("lhip", "rhip", "neck", "lshoulder", "rshoulder"),
    "spine2": ("lhip", "rhip", "neck", "lshoulder", "rshoulder"),
    "spine3": ("lhip", "rhip", "neck", "lshoulder", "rshoulder"),
}


@dataclass
class LabelEvidence:
    """Per-frame evidence of the hypothesis test.

    Attributes:
        engaged_cost / released_cost: ``(T, C)`` cost of each state per frame and group.
        clearance: ``(T,)`` m, lowest object hull point above the floor under hypothesis E.
        grasp: ``(C,)`` whether each group can grasp.
        resting: ``(T,)`` frames the object rests on its support: as hypothesis E has it, and where
            the masks show it resting while E holds it more than ``seen_lift_tol`` higher.
        seen_lift: ``(T,)`` cost units: the object-support cost of E's clearance more than
            ``seen_lift_tol`` above the masks' on the frames they show the object resting (hands
            forced onto it lifted it off its support; 0 without masks). It counts against every
            grasping group's engagement.
        relifted: ``(T,)`` frames where E lifts the object again after putting it down
            (:func:`put_down_relift`).
    """

    engaged_cost: NDArray[np.float64]
    released_cost: NDArray[np.float64]
    clearance: NDArray[np.float64]
    grasp: NDArray[np.bool_]
    resting: NDArray[np.bool_]
    seen_lift: NDArray[np.float64]
    relifted: NDArray[np.bool_]


def object_clearance(problem: TrackProblem, qpos: NDArray[np.float64]) -> NDArray[np.float64]:
    """``(T,)`` m: lowest object hull vertex above the floor (:func:`~anchorhoi_sim.model.object.floor_clearance`)."""
    return floor_clearance(problem.model, qpos)


def seen_object_clearance(problem: TrackProblem, observed: MaskPath | None) -> NDArray[np.float64] | None:
    """``(T,)`` m: the object's clearance above the floor at the pose its masks fit on each frame
    (:class:`~anchorhoi_sim.track.mask_path.MaskPath`), NaN where no fit was accepted; ``None``
    without masks. On the real clips this tells a resting object from a lifted one on 97-100 % of
    the frames, where the engaged hypothesis lifts an object the hands were forced onto."""
    if observed is None or not len(problem.layout.object_qpos):
        return None
    oq = problem.layout.object_qpos
    q = np.tile(problem.static_qpos, (problem.T, 1))
    q[:, oq[:3]], q[:, oq[3:]] = observed.position[:problem.T], observed.quat[:problem.T]
    return np.where(observed.fitted[:problem.T], object_clearance(problem, q), np.nan)


def _chain_columns(problem: TrackProblem, group: str) -> NDArray[np.int_]:
    """Residual columns (``2K`` layout) of the keypoints of ``group``'s chain."""
    names = problem.keypoint_names
    chain = CHAIN_KEYPOINTS.get(group)
    ks = [k for k, n in enumerate(names) if chain is None or n in chain] or list(range(len(names)))
    return np.array([c for k in ks for c in (2 * k, 2 * k + 1)], dtype=int)


def far_contacts(problem: TrackProblem, qpos: NDArray[np.float64]) -> NDArray[np.bool_]:
    """``(T, P)`` support contact pairs (not of a grasping body) more than ``labels.far_contact`` m
    apart in ``qpos`` ``(T, nq)``: plainly not in contact on that frame (a person standing away from
    the seat). Forced on, such a pair's pull would dominate the engaged hypothesis' few iterations and
    leave the frames that are in contact unconverged, so the hypothesis lets it go. Hands are left
    alone: an object they are forced to hold follows them."""
    far = problem.settings.labels.far_contact
    support = np.array([pc.body not in GRASP_BODIES for pc in problem.contacts], bool)
    if not support.any():
        return np.zeros((len(qpos), len(problem.contacts)), bool)
    return (evaluate(problem, qpos, jac=False, terms=("contact",)).contact_dist > far) & support


def hypothesis_evidence(problem: TrackProblem, q_engaged: NDArray[np.float64],
                        q_released: NDArray[np.float64],
                        seen_clearance: NDArray[np.float64] | None = None) -> LabelEvidence:
    """Evidence (see module docstring) from the all-engaged solution and the contact-free one.

    ``seen_clearance`` ``(T,)`` m: the object's clearance as its masks show it (NaN on frames without
    a fit; :func:`seen_object_clearance`), or ``None`` without masks.
    ``problem.contact_weight`` is ignored (all pairs count under hypothesis E)."""
    groups = problem.contact_groups
    lab = problem.settings.labels
    lift_tol = lab.lift_tol
    engaged = dataclasses.replace(problem, contact_weight=np.ones((problem.T, len(problem.contacts))))
    ev_e = evaluate(engaged, q_engaged, jac=False, terms=("keypoints", "contact"))
    ev_r = evaluate(problem, q_released, jac=False, terms=("keypoints",))
    w = problem.settings.terms
    C = len(groups)
    E = np.zeros((problem.T, C))
    Rc = np.zeros((problem.T, C))
    grasp = grasp_mask(groups)
    for c, g in enumerate(groups):
        cols = _chain_columns(problem, g)
        members = [p for p, pc in enumerate(problem.contacts) if pc.body == g]
        E[:, c] = 0.5 * (ev_e.kp_r[:, cols] ** 2).sum(axis=1) \
            + 0.5 * w.contact.weight * (ev_e.contact_dist[:, members] ** 2).mean(axis=1)
        Rc[:, c] = 0.5 * (ev_r.kp_r[:, cols] ** 2).sum(axis=1)
    clear = object_clearance(problem, q_engaged)
    lifted = clear > lift_tol
    if problem.object_support is not None and grasp.any():   # one hand cannot hold the object up
        lam = w.object_support.weight * problem.object_support[:problem.T]
        E[:, grasp] += (0.5 * lam * np.maximum(clear - lift_tol, 0.0) ** 2)[:, None]
    resting, seen_lift = ~lifted, np.zeros(problem.T)
    if seen_clearance is not None:
        seen_resting = np.where(np.isfinite(seen_clearance), seen_clearance, np.inf) <= lift_tol
        above = np.where(seen_resting, clear - np.maximum(seen_clearance, 0.0) - lab.seen_lift_tol, 0.0)
        resting |= above > 0                   # E lifted it off where the masks show it resting
        seen_lift = 0.5 * w.object_support.weight * np.maximum(above, 0.0) ** 2
    if (~grasp).any():                         # support contacts cannot hold a lifted object
        E[:, ~grasp] = np.where(lifted[:, None], np.inf, E[:, ~grasp])
    relifted = np.zeros(problem.T, bool)
    if len(problem.layout.object_qpos):
        oq = problem.layout.object_qpos[:3]
        relifted = put_down_relift(clear, q_engaged[:, oq], problem.static_qpos[oq], lab)
    return LabelEvidence(E, Rc, clear, grasp, resting, seen_lift, relifted)


def put_down_relift(clearance: NDArray[np.float64], position: NDArray[np.float64], static_position: NDArray[np.float64],
                    lab: LabelSettings) -> NDArray[np.bool_]:
    """``(T,)`` frames where an object is lifted (``clearance`` ``(T,)`` m above ``lab.lift_tol``) after it
    was put down: back within ``lift_tol`` of its support on an earlier frame, having risen more than
    ``lab.put_down_lift`` before it or lying more than ``lab.put_down_drag`` horizontally from
    ``static_position`` ``(3,)`` (slid along the floor; ``position`` ``(T, 3)`` m) and sunk no deeper
    than ``lab.put_down_sink`` (an unconverged hypothesis can push an object through the floor)."""
    resting = clearance <= lab.lift_tol
    was_lifted = np.maximum.accumulate(clearance > lab.put_down_lift)
    along = np.linalg.norm((position - static_position)[:, :2], axis=1)        # horizontal, m
    slid = (clearance >= -lab.put_down_sink) & (along > lab.put_down_drag)
    put_down = np.cumsum(resting & (was_lifted | slid)) > 0
    return put_down & ~resting


def fit_switches(engaged_cost: NDArray[np.float64], released_cost: NDArray[np.float64],
                 can_release: NDArray[np.bool_], switch_penalty: float, start_engaged: bool = True
                 ) -> NDArray[np.uint8]:
    """``(T,)`` 1/0 labels minimising ``sum_t cost_t(state_t) + switch_penalty * #switches``.

    Viterbi over two states; an engaged -> released switch into frame ``t`` is allowed only where
    ``can_release[t]``; frame 0 is engaged when ``start_engaged``.
    """
    T = len(engaged_cost)
    cost = np.stack([released_cost, engaged_cost], axis=1)          # state 0 released, 1 engaged
    acc = np.full((T, 2), np.inf)
    back = np.zeros((T, 2), dtype=np.int8)
    acc[0] = cost[0] if not start_engaged else [np.inf, cost[0, 1]]
    for t in range(1, T):
        for s in (0, 1):
            stay = acc[t - 1, s]
            other = acc[t - 1, 1 - s] + switch_penalty
            if s == 0 and not can_release[t]:
                other = np.inf                                       # engaged -> released forbidden
            if stay <= other:
                acc[t, s], back[t, s] = stay + cost[t, s], s
            else:
                acc[t, s], back[t, s] = other + cost[t, s], 1 - s
    s = int(np.argmin(acc[-1]))
    if not np.isfinite(acc[-1, s]):                                  # no feasible path: stay engaged
        return np.ones(T, np.uint8)
    out = np.empty(T, np.uint8)
    for t in range(T - 1, -1, -1):
        out[t] = s
        s = back[t, s]
    return out


def estimate_contact_labels(problem: TrackProblem, q_engaged: NDArray[np.float64],
                            q_released: NDArray[np.float64], seen_clearance: NDArray[np.float64] | None = None
                            ) -> tuple[NDArray[np.uint8], LabelEvidence]:
    """Labels ``(T, C)`` (1 = engaged) per contact group and the evidence (see module docstring;
    ``seen_clearance``: :func:`hypothesis_evidence`).

    The per-frame cost of staying engaged is ``clip(E - R - margin, -margin, inf)`` (released: 0):
    forcing a contact must cost clearly more than the keypoint noise (``margin``, cost units; the
    thresholds are ``problem.settings.labels``) before
    it counts against the contact, so an unconverged hypothesis solve does not release it.
    ``switch_penalty`` (cost units) is about 20-40 frames of keypoint noise: a grip is not let go and
    retaken for a few frames on noisy evidence, while a real release (a contact stretched by 5 cm costs
    ~1250 per frame) pays it within a few frames.
    """
    lab = problem.settings.labels
    margin, switch_penalty = lab.label_margin, lab.switch_penalty
    ev = hypothesis_evidence(problem, q_engaged, q_released, seen_clearance)
    labels = np.ones((problem.T, len(problem.contact_groups)), np.uint8)
    held0 = static_contact_held(problem, lab.static_contact_tol)
    first = engage_frames(problem)
    grip = image_grip(problem, q_engaged)
    diffs = np.zeros(labels.shape)
    for c in range(labels.shape[1]):
        diff = np.clip(ev.engaged_cost[:, c] - ev.released_cost[:, c] - margin, -margin, 1e12)
        diff = np.where(np.isfinite(diff), diff, 1e12)
        if ev.grasp[c]:
            diff = np.where(ev.relifted, diff + margin, diff)     # no benefit of the doubt for a re-lift
            if grip is not None:
                diff = with_image_grip(diff, grip[:, c], lab.image_grip_weight * margin)
            diff = diff + ev.seen_lift
        diff[:first[c]] = 1e12                       # the region had not reached the object yet
        diffs[:, c] = diff

    def fit(c: int) -> NDArray[np.uint8]:
        can = ev.resting if ev.grasp[c] else np.ones(problem.T, bool)
        return fit_switches(diffs[:, c], np.zeros(problem.T), can, switch_penalty,
                            start_engaged=bool(held0[c]) and first[c] == 0)

    for c in range(labels.shape[1]):
        labels[:, c] = fit(c)
    lift = left_alone_lift(problem, labels, ev)
    for c in np.flatnonzero(lift.any(axis=0)):       # one pass: a hand left holding alone pays for E's lift
        diffs[:, c] += lift[:, c]
        labels[:, c] = fit(c)
    return labels, ev


def left_alone_lift(problem: TrackProblem, labels: NDArray[np.uint8], ev: LabelEvidence) -> NDArray[np.float64]:
    """``(T, C)`` cost units: on frames where a grasping group is the only one engaged in ``labels``
    ``(T, C)`` after others that held the object with it let go (the engaged hypothesis had them
    holding it there too), the object-support
    cost of E's lift beyond ``lift_tol`` (:class:`LabelEvidence` ``ev``), which a one-hand grasp pays
    from the start (:func:`hypothesis_evidence`): one hand drags an object that stood on the floor,
    it does not lift what two held up (0 for an object that did not stand on the floor)."""
    lab = problem.settings.labels
    out = np.zeros(labels.shape)
    grasp = np.flatnonzero(ev.grasp)
    if len(grasp) < 2 or problem.object_support is None:
        return out
    if object_clearance(problem, problem.static_qpos[None])[0] > lab.on_floor:
        return out
    counted = problem.object_support[:problem.T] > 0            # already in E's evidence there
    lift = 0.5 * problem.settings.terms.object_support.weight * np.maximum(ev.clearance - lab.lift_tol, 0.0) ** 2
    held = labels[:, grasp].astype(bool)
    for k, c in enumerate(grasp):
        others = np.delete(held, k, axis=1).any(axis=1)
        left_alone = held[:, k] & ~others & np.maximum.accumulate(others) & ~counted   # the others let go
        out[:, c] = np.where(left_alone, lift, 0.0)
    return out


def with_image_grip(diff: NDArray[np.float64], grip: NDArray[np.float64], weight: float) -> NDArray[np.float64]:
    """``(T,)`` per-frame label evidence (cost units, > 0 favours released) of a grasping group with the
    image's grip scores ``grip`` ``(T,)`` in [-1, 1] (:func:`image_grip`) weighed in by their confidence:
    ``(1 - |g|) diff + weight g``. A wrist plainly on the object's outline or plainly away from it
    (``|g|`` = 1) is decided by the image alone (single-view depth leaves a holding hand 10-20 cm off
    the object in 3D); one about a hand's reach from it (``g`` near 0: in the image it may or may not
    touch) leaves the 3D evidence nearly whole, so a hand that let go and stays by the object in the
    image is still released where forcing the contact costs thousands."""
    g = np.asarray(grip, float)
    return (1.0 - np.abs(g)) * diff + weight * g


def image_grip(problem: TrackProblem, qpos: NDArray[np.float64]) -> NDArray[np.float64] | None:
    """``(T, C)`` grip scores in [-1, 1] (:func:`~anchorhoi_sim.track.image_contact.grip_score`) of the
    grasping groups from their keypoints and the object's masks, the hand's reach taken at the object's
    depth in ``qpos`` ``(T, nq)``; ``None`` without masks."""
    from anchorhoi_sim.track.image_contact import grip_score, keypoint_gaps, reach_pixels

    if problem.object_masks is None:
        return None
    gaps = keypoint_gaps(problem.kp_xy, problem.kp_conf, problem.keypoint_names, problem.contact_groups,
                         problem.object_masks.polygons)
    reach = reach_pixels(problem.K, problem.R, problem.t, qpos[:, problem.layout.object_qpos[:3]],
                         problem.settings.labels.hand_reach)
    return grip_score(gaps, reach)


def engage_frames(problem: TrackProblem) -> NDArray[np.int_]:
    """``(C,)`` per contact group the first frame any of its pairs may be engaged on
    (:attr:`~anchorhoi_sim.track.problem.ContactPair.engage_from`)."""
    return np.array([min(p.engage_from for p in problem.contacts if p.body == g) for g in problem.contact_groups],
                    dtype=int)


def engage_weights(problem: TrackProblem) -> NDArray[np.float64]:
    """``(T, P)`` 1 from each pair's first engageable frame on, 0 before it."""
    start = np.array([p.engage_from for p in problem.contacts], dtype=int)
    return (np.arange(problem.T)[:, None] >= start[None, :]).astype(float)


def static_contact_held(problem: TrackProblem, tol: float) -> NDArray[np.bool_]:
    """``(C,)`` whether each contact group's pairs meet (within ``tol`` m) in the static HOI: then the
    group is engaged at frame 0 (the contacts were taken from it); otherwise frame 0 is left to the
    evidence (contacts taken from a later frame)."""
    ev = evaluate(problem.first_frames(1), problem.static_qpos[None], jac=False, terms=("contact",))
    groups = problem.contact_groups
    return np.array([bool((ev.contact_dist[0, [p for p, pc in enumerate(problem.contacts) if pc.body == g]]
                           <= tol).all()) for g in groups], dtype=bool)


#: OpenPose keypoint that follows each grasping body (the joint the contact point hangs from).
GRASP_KEYPOINT = {"left_wrist": "lwrist", "right_wrist": "rwrist", "left_elbow": "lelbow", "right_elbow": "relbow"}


def object_rest_frames(problem: TrackProblem) -> int:
    """Number of frames from frame 0 during which the image shows the grasped object still at its
    static pose (0 when no grasping group holds it in the static HOI).

    For every grasping contact pair engaged in the static HOI, the wrist (or elbow) keypoint keeps a
    fixed image offset from the projection of the pair's object point at the static pose while the
    object rests (hands settle on a box before lifting it); the rest ends at the first frame where that
    offset has moved by more than ``rest_tol_px`` (median over ``rest_window`` frames, so keypoint
    noise and dropped frames do not end it; ``problem.settings.labels``). A resting object cannot
    slide with the hands' depth uncertainty. With 3 px of keypoint noise an offset's deviation is
    about 3.4 px (Rayleigh): a median of 7 above 9 px is four frames out of seven at 2.6 sigma.
    """
    lab = problem.settings.labels
    tol_px, window = lab.rest_tol_px, lab.rest_window
    groups = problem.contact_groups
    held0 = static_contact_held(problem, lab.static_contact_tol)
    names = problem.keypoint_names
    d = mujoco.MjData(problem.model)
    d.qpos[:] = problem.static_qpos
    mujoco.mj_kinematics(problem.model, d)
    ob = problem.layout.object_body
    Ro, po = d.xmat[ob].reshape(3, 3), d.xpos[ob]
    T = problem.T
    moved = np.full(T, False)
    used = False
    for c, g in enumerate(groups):
        kp = GRASP_KEYPOINT.get(g)
        if not held0[c] or kp not in names:
            continue
        k = names.index(kp)
        for pair in (p for p in problem.contacts if p.body == g):
            xc = problem.R @ (po + Ro @ pair.object_point) + problem.t
            if xc[2] <= 1e-3:
                continue
            u = problem.K[:2, :2] @ (xc[:2] / xc[2]) + problem.K[:2, 2]
            rel = problem.kp_xy[:, k] - u                              # (T, 2) px
            seen = problem.kp_conf[:, k] > 0.1
            first = np.flatnonzero(seen)[:window]
            if not len(first):
                continue
            off0 = np.median(rel[first], axis=0)
            dev = np.where(seen, np.linalg.norm(rel - off0, axis=1), np.nan)
            for t in range(T):
                seg = dev[max(0, t - window // 2):t + window // 2 + 1]
                if np.isfinite(seg).any() and np.nanmedian(seg) > tol_px:
                    moved[t] = True
            used = True
    if not used:
        return 0
    return int(np.argmax(moved)) if moved.any() else T
