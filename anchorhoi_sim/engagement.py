"""Contact keypoints over a whole sequence: where each region of the interaction reaches the object.

The static HOI gives contact pairs only where its skin already touches the object. In a real clip the
person walks up to the object first, or the avatar's hand sits a few centimetres off the captured
object, and the static pose has no pair at all. This module finds the pairs from the motion itself,
with no ground truth:

1. a contact-free track of the sequence (keypoints, floor and smoothness; with object masks the
   object follows them, :mod:`~anchorhoi_sim.track.mask_path`, else it rests at its static pose),
   without human-object penetration (a carried object's pose is unknown here);
2. per region of the interaction (left hand, right hand, buttocks, ...), the exact distance of the
   region's collision geoms to the object's hulls on every frame (``mj_geomDistance``);
3. the region's engagement frame: the first frame it touches the object (within ``touch_tol``), else
   its closest approach if that is within ``reach_tol`` (a hand that stops short of the object by
   the avatar's misfit, or reaches it only on frames the keypoints track loosely); for a hand, earlier
   where the image shows its wrist keypoint within a hand's reach of the object's outline for a few
   frames in a row while the 3D fit has it within ``LOOSE_TOL`` (:mod:`~anchorhoi_sim.track.image_contact`:
   single-view depth leaves a holding hand 10-20 cm off the object in 3D, never in the image);
4. the region's pairs at that frame, as the static extraction makes them
   (:func:`~anchorhoi_sim.contacts.extract_contacts`, antiparallel normals, the same distance bound)
   with the region moved onto the object by its gap there, so a hand that stops short of the object
   gets the pairs a touching hand would, on the face it reaches for. With the camera known, a region
   farther off than ``reach_tol`` on a frame other than the static one (whose pose is the static
   HOI's, not the single view's) is first slid along its viewing ray to where it meets the object
   (:func:`region_shift`): one view fixes a hand's place in the image but not its depth, so a hand
   that a depth error holds 10-30 cm off a large object reaches the face it covers in the image,
   not the face nearest to it in 3D, which can be the one the other hand holds (where no frame of
   the search has pairs that way, as on a chair's thin bars, the region moves by its gap alone).
   Each pair carries its frame: the tracker keeps it released before then and its hypothesis test
   decides engagement from then on (several regions and phases in one run);
5. without masks, regions that get no pairs from the contact-free pass are searched again, the same
   way, on the motion tracked with the pairs found so far (:func:`carried_contacts`): the object
   rests at its static pose in that pass, so a second hand that joins once the first has
   moved the object (a box dragged along by one hand, then by both) meets it only where it is carried.
"""

from __future__ import annotations

import sys
from collections.abc import Sequence
from dataclasses import dataclass, replace
from typing import TYPE_CHECKING

import mujoco
import numpy as np
from numpy.typing import NDArray

from anchorhoi_sim.avatar.rig import RiggedAvatar
from anchorhoi_sim.contacts import DEFAULT_SIGMA, DEFAULT_TAU_D, ContactSet, extract_contacts, regions_for
from anchorhoi_sim.model.object import OBJECT_BODY
from anchorhoi_sim.model.proximity import closest_points, object_hull_geoms, region_distances, region_geoms

if TYPE_CHECKING:  # only named in annotations
    import trimesh

#: m: a region this close to the object touches it.
TOUCH_TOL = 0.01
#: m: a region whose closest approach is this close reaches the object (avatar misfit, loose tracking).
REACH_TOL = 0.06
#: m: with image evidence of a grip, the contact-free 3D fit may have the region this far off.
LOOSE_TOL = 0.3
#: frames: the image must show the grip this many frames in a row.
GRIP_RUN = 3
#: LM iterations of the contact-free pass (its hands only need to be near where the keypoints put them).
FREE_PASS_ITERATIONS = 8
#: m: how far along its viewing ray, toward and away from the camera, a region's depth is searched
#: for the object; samples on that interval (then bisection to the first touch).
RAY_SEARCH = 0.5
RAY_SAMPLES = 41
RAY_BISECTIONS = 8


@dataclass(frozen=True)
class RegionEngagement:
    """Where one region reaches the object: ``frame`` (None if never), the gap there (m), its pairs."""

    region: str
    frame: int | None
    gap: float
    closest: float
    pairs: int = 0
    #: found on the motion tracked with the other regions' pairs (:func:`carried_contacts`)
    carried: bool = False


def engagement_frame(dist: NDArray[np.float64], touch_tol: float = TOUCH_TOL,
                     reach_tol: float = REACH_TOL) -> int | None:
    """The first frame ``dist`` ``(T,)`` is within ``touch_tol``, else the closest approach if within
    ``reach_tol``, else ``None``."""
    touch = np.flatnonzero(dist <= touch_tol)
    if len(touch):
        return int(touch[0])
    best = int(np.argmin(dist)) if len(dist) else 0
    return best if len(dist) and dist[best] <= reach_tol else None


def image_reach_frames(grip: NDArray[np.float64], dist: NDArray[np.float64], loose: float = LOOSE_TOL,
                       run: int = GRIP_RUN) -> NDArray[np.bool_]:
    """``(T,)`` frames where the image puts the region's keypoint within a hand's reach of the object
    (``grip`` ``(T,)`` < 0, :func:`~anchorhoi_sim.track.image_contact.grip_score`) on ``run`` consecutive
    frames, and the contact-free 3D fit has it within ``loose`` m (``dist`` ``(T,)``): the image has no
    depth to get wrong, the 3D fit rules out a hand in front of or behind the object."""
    near = (grip < 0) & (dist <= loose)
    out = np.zeros(len(near), bool)
    count = 0
    for t in range(len(near)):
        count = count + 1 if near[t] else 0
        if count >= run:
            out[t - run + 1:t + 1] = True
    return out


def sequence_contacts(model: mujoco.MjModel, qpos: NDArray[np.float64], avatar: RiggedAvatar,
                      object_mesh: trimesh.Trimesh, *, interaction: str | None = "hold",
                      regions: Sequence[str] | None = None, touch_tol: float = TOUCH_TOL,
                      reach_tol: float = REACH_TOL, grip: dict[str, NDArray[np.float64]] | None = None,
                      camera_center: NDArray[np.float64] | None = None, static_frame: int = 0,
                      **extract) -> tuple[ContactSet, list[RegionEngagement]]:
    """Contact pairs of every region of the interaction at the frame it reaches the object in the
    contact-free motion ``qpos`` ``(T, nq)`` (module docstring); ``grip``: per region the image's grip
    score ``(T,)`` (:func:`image_reach_frames`); ``camera_center`` ``(3,)`` m: the camera the motion
    was tracked from, whose rays a region farther off than ``reach_tol`` slides along onto the object
    on every frame but ``static_frame``; ``extract``: options of
    :func:`~anchorhoi_sim.contacts.extract_contacts` (``num_object_points``, ``seed``, ``sigma``, ``tau_n``)."""
    names = regions_for(interaction, regions)
    hulls = object_hull_geoms(model)
    sigma = float(extract.pop("sigma", DEFAULT_SIGMA))
    tau_d = float(extract.pop("tau_d", DEFAULT_TAU_D))
    pairs, found = [], []
    base = None
    for r in names:
        dist = region_distances(model, qpos, region_geoms(model, r), hulls)
        t = engagement_frame(dist, touch_tol, reach_tol)
        if grip is not None and r in grip:
            seen = np.flatnonzero(image_reach_frames(grip[r], dist))
            if len(seen) and (t is None or seen[0] < t):
                t = int(seen[0])
        if t is None:
            found.append(RegionEngagement(r, None, float("nan"), float(dist.min()) if len(dist) else float("nan")))
            continue
        t, cs = _first_pairs(model, qpos, dist, t, r, avatar, object_mesh, sigma, tau_d, reach_tol, extract,
                             camera_center, static_frame)
        gap = float(max(dist[t], 0.0))
        pairs.extend(replace(p, frame=t) for p in cs.pairs)
        found.append(RegionEngagement(r, t, gap, float(dist.min()), len(cs.pairs)))
        base = base or cs
    if base is None:
        base = extract_contacts(model, qpos[0], avatar, object_mesh, regions=names, sigma=sigma, tau_d=tau_d,
                                **extract)
    d = mujoco.MjData(model)
    d.qpos[:] = qpos[0]
    mujoco.mj_kinematics(model, d)
    obj = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, OBJECT_BODY)
    quat = np.empty(4)
    mujoco.mju_mat2Quat(quat, d.xmat[obj])
    return replace(base, pairs=tuple(pairs), interaction=interaction, regions=names, sigma=sigma, tau_d=tau_d,
                   object_position=d.xpos[obj].copy(), object_quat=quat), found


#: frames after the engagement frame searched for one whose skin meets the object with antiparallel
#: normals (the collision hull touches first; the palm turns onto the object as the grip closes).
PAIR_SEARCH_FRAMES = 12
#: the normal test of the fallback, when no frame of the search has pairs: within 90 degrees of antiparallel.
FALLBACK_TAU_N = 1.0


def _first_pairs(model, qpos, dist, t0: int, region: str, avatar, mesh, sigma: float, tau_d: float,
                 reach_tol: float, extract: dict, camera_center=None, static_frame: int = 0
                 ) -> tuple[int, ContactSet]:
    """The first frame from ``t0`` on (within :data:`PAIR_SEARCH_FRAMES`, the region no farther than at
    ``t0`` or ``reach_tol``) whose extraction finds pairs with the region moved onto the object
    (:func:`region_shift`: along the camera's ray when given, then, if no frame has pairs that way, by
    its gap alone), else ``t0`` with the normal test relaxed to :data:`FALLBACK_TAU_N`."""
    def at(t: int, center, **kw) -> ContactSet:
        return extract_contacts(model, qpos[t], avatar, mesh, regions=[region], sigma=sigma, tau_d=tau_d,
                                shift=region_shift(model, qpos[t], region, None if t == static_frame else center,
                                                   reach_tol), **{**extract, **kw})

    frames = [t for t in range(t0, min(t0 + PAIR_SEARCH_FRAMES, len(qpos))) if dist[t] <= max(reach_tol, dist[t0])]
    for center in ([camera_center, None] if camera_center is not None else [None]):
        for t in frames:
            cs = at(t, center)
            if cs.pairs:
                return t, cs
    return t0, at(t0, None, tau_n=max(FALLBACK_TAU_N, float(extract.get("tau_n", 0.0))))


def region_shift(model: mujoco.MjModel, qpos: NDArray[np.float64], region: str,
                 camera_center: NDArray[np.float64] | None = None, ray_gap: float = REACH_TOL
                 ) -> NDArray[np.float64]:
    """``(3,)`` m: the translation that brings the region's collision geoms onto the object at ``qpos``
    (zero where they touch or overlap). With ``camera_center`` ``(3,)`` m, a region farther off than
    ``ray_gap`` (m; nearer, the avatar's misfit explains the gap better than depth) first slides
    along the camera's ray through its nearest point to where it first meets the object
    (:func:`depth_to_touch`), then by the gap still left there; where that ray misses the object
    within :data:`RAY_SEARCH`, by its gap alone."""
    d = mujoco.MjData(model)
    geoms, hulls = region_geoms(model, region), object_hull_geoms(model)
    gap, p_region, p_object, _ = _closest_shifted(model, d, qpos, geoms, hulls, np.zeros(3))
    if gap <= 0:
        return np.zeros(3)
    if camera_center is not None and gap > ray_gap:
        ray = p_region - np.asarray(camera_center, dtype=float)
        ray /= np.linalg.norm(ray)
        s = depth_to_touch(model, qpos, geoms, hulls, ray)
        if s is not None:
            slid = ray * s
            left, a, b, _ = _closest_shifted(model, d, qpos, geoms, hulls, slid)
            return slid + (b - a if left > 0 else 0.0)
    return p_object - p_region


def _closest_shifted(model: mujoco.MjModel, d: mujoco.MjData, qpos: NDArray[np.float64], geoms: Sequence[int],
                     hulls: Sequence[int], shift: NDArray[np.float64]):
    """:func:`~anchorhoi_sim.model.proximity.closest_points` of ``geoms`` and ``hulls`` with the human's
    root translated by ``shift`` ``(3,)`` m from ``qpos`` (kinematics in ``d``)."""
    q = np.array(qpos, copy=True)
    q[:3] += shift
    d.qpos[:] = q
    mujoco.mj_kinematics(model, d)
    return closest_points(model, d, geoms, hulls)


def depth_to_touch(model: mujoco.MjModel, qpos: NDArray[np.float64], geoms: Sequence[int],
                   hulls: Sequence[int], direction: NDArray[np.float64], reach: float = RAY_SEARCH
                   ) -> float | None:
    """The shift ``s`` (m, smallest ``|s|`` within ``reach``) of the human along the unit ``direction``
    ``(3,)`` (its root translated by ``s * direction``) at which ``geoms`` first touch ``hulls``;
    ``None`` if they touch nowhere on that interval. :data:`RAY_SAMPLES` samples, then
    :data:`RAY_BISECTIONS` bisections toward the untouched side."""
    d = mujoco.MjData(model)

    def gap(s: float) -> float:
        return _closest_shifted(model, d, qpos, geoms, hulls, s * direction)[0]

    samples = np.linspace(-reach, reach, RAY_SAMPLES)
    touching = [s for s in samples if gap(s) <= 0.0]
    if not touching:
        return None
    hit = min(touching, key=abs)
    lo = hit - np.sign(hit) * (samples[1] - samples[0])      # the untouched sample next to it, toward 0
    for _ in range(RAY_BISECTIONS):                  # lo untouched (or 0), hit touching
        mid = 0.5 * (lo + hit)
        if gap(mid) <= 0.0:
            hit = mid
        else:
            lo = mid
    return float(hit)


def one_sweep(weights=None):
    """The track settings of the contact search's passes: ``weights`` (settings, flat term weights or
    None) with one warm start (``solver.warm_starts`` 1). The search needs where the hands meet the
    object, not which side of an ambiguous depth a free limb takes, and a second sweep would double
    the passes' time and can move a hand's pairs to another face of the object (CHANGELOG.md)."""
    from anchorhoi_sim.track.settings import as_settings

    settings = as_settings(weights)
    return replace(settings, solver=replace(settings.solver, warm_starts=1))


def contact_free_motion(model: mujoco.MjModel, camera, keypoints, masks=None, *, weights=None,
                        iterations: int = FREE_PASS_ITERATIONS, progress: bool = True, static_frame: int = 0
                        ) -> tuple[NDArray[np.float64], dict[str, NDArray[np.float64]]]:
    """``(T, nq)`` the contact-free track of a keypoint sequence (``keypoints``: an
    :class:`~anchorhoi_sim.keypoints.openpose.OpenPoseSequence`), the object following its masks if
    given, and per hand region the image's grip score ``(T,)`` against the masks (or, without masks,
    the object's outline at its static pose, valid while it rests)."""
    from anchorhoi_sim.track.image_contact import grip_score, keypoint_gaps, reach_pixels, static_outlines
    from anchorhoi_sim.track.run import build_problem, track, track_from_frame, without_object_penetration

    weights = one_sweep(weights)
    # the object's pose is unknown wherever something moves it: the pass lets the body pass through it
    problem = without_object_penetration(build_problem(model, camera, keypoints.format, keypoints.xy,
                                                       keypoints.conf, [], weights, object_masks=masks))
    if static_frame:
        qpos = track_from_frame(model, camera, keypoints.format, keypoints.xy, keypoints.conf, [], weights, masks,
                                static_frame, iterations=iterations, progress=progress, free=True).qpos
    else:
        qpos = track(problem, iterations=iterations, progress=progress).qpos
    lay = problem.layout
    if masks is not None:
        polygons = masks.polygons
    else:
        from anchorhoi_sim.track.mask_path import _quat_to_mat
        from anchorhoi_sim.track.silhouette import convex_points

        oq = problem.static_qpos[lay.object_qpos]
        polygons = static_outlines(convex_points(model, lay.object_body), oq[:3], _quat_to_mat(oq[3:]),
                                   problem.K, problem.R, problem.t, problem.T)
    bodies = {"left_hand": "left_wrist", "right_hand": "right_wrist"}
    groups = tuple(bodies.values())
    gaps = keypoint_gaps(problem.kp_xy, problem.kp_conf, problem.keypoint_names, groups, polygons)
    score = grip_score(gaps, reach_pixels(problem.K, problem.R, problem.t, qpos[:, lay.object_qpos[:3]]))
    return qpos, {r: score[:, c] for c, r in enumerate(bodies)}


def carried_contacts(model: mujoco.MjModel, qpos: NDArray[np.float64], contact_set: ContactSet,
                     found: Sequence[RegionEngagement], avatar: RiggedAvatar, object_mesh: trimesh.Trimesh, *,
                     touch_tol: float = TOUCH_TOL, reach_tol: float = REACH_TOL,
                     camera_center: NDArray[np.float64] | None = None, static_frame: int = 0,
                     **extract) -> tuple[ContactSet, list[RegionEngagement]]:
    """``contact_set`` with the pairs of the regions of ``found`` that had not reached the object (or
    reached it without pairs), searched on ``qpos`` ``(T, nq)``, the motion tracked with
    ``contact_set``'s pairs (the object carried by them), as :func:`sequence_contacts` searches the
    contact-free pass (no image grip: that needs the object where the masks put it); their
    :class:`RegionEngagement` say ``carried``.
    ``extract``: options of :func:`~anchorhoi_sim.contacts.extract_contacts`."""
    hulls = object_hull_geoms(model)
    pairs, out = list(contact_set.pairs), []
    for f in found:
        if f.pairs:
            out.append(f)
            continue
        dist = region_distances(model, qpos, region_geoms(model, f.region), hulls)
        t = engagement_frame(dist, touch_tol, reach_tol)
        if t is None:
            out.append(f)
            continue
        t, cs = _first_pairs(model, qpos, dist, t, f.region, avatar, object_mesh, contact_set.sigma,
                             contact_set.tau_d, reach_tol, dict(extract), camera_center, static_frame)
        pairs.extend(replace(p, frame=t) for p in cs.pairs)
        out.append(RegionEngagement(f.region, t, float(max(dist[t], 0.0)), float(dist.min()), len(cs.pairs), True))
    return replace(contact_set, pairs=tuple(pairs)), out


def whole_sequence_contacts(model: mujoco.MjModel, camera, keypoints, masks, avatar: RiggedAvatar,
                            object_mesh: trimesh.Trimesh, *, interaction: str | None = "hold",
                            regions: Sequence[str] | None = None, touch_tol: float = TOUCH_TOL,
                            reach_tol: float = REACH_TOL, static_frame: int = 0, progress: bool = True,
                            **extract) -> tuple[ContactSet, list[RegionEngagement]]:
    """Contact pairs of a keypoint sequence (``keypoints``: an
    :class:`~anchorhoi_sim.keypoints.openpose.OpenPoseSequence` seen by ``camera``; ``masks``: its
    :class:`~anchorhoi_sim.track.silhouette.ObjectMasks` or ``None``): :func:`sequence_contacts` on the
    contact-free pass (:func:`contact_free_motion`), then, without masks, where some region got no
    pairs while a grasping one did, :func:`carried_contacts` on the motion ``track`` makes of those pairs."""
    from anchorhoi_sim.track.groups import GRASP_BODIES

    sigma = float(extract.pop("sigma", DEFAULT_SIGMA))       # carried_contacts reads them from the set
    tau_d = float(extract.pop("tau_d", DEFAULT_TAU_D))
    free, grip = contact_free_motion(model, camera, keypoints, masks, progress=progress, static_frame=static_frame)
    cs, found = sequence_contacts(model, free, avatar, object_mesh, interaction=interaction, regions=regions,
                                  touch_tol=touch_tol, reach_tol=reach_tol, grip=grip, camera_center=camera.center,
                                  static_frame=static_frame, sigma=sigma, tau_d=tau_d, **extract)
    if masks is not None or all(f.pairs for f in found) or not any(p.body in GRASP_BODIES for p in cs.pairs):
        return cs, found                       # with masks the object already moved in the contact-free pass
    from anchorhoi_sim.progress import show_progress
    from anchorhoi_sim.track.run import cap_pairs, track_keypoints, tracker_pairs

    if show_progress(progress):
        missing = ", ".join(f.region for f in found if not f.pairs)
        print(f"{missing}: no pairs from the contact-free track; tracking with the pairs found so far to "
              "search again where they carry the object", file=sys.stderr)
    pairs, _ = cap_pairs(tracker_pairs(cs, model))
    carried = track_keypoints(model, camera, keypoints.format, keypoints.xy, keypoints.conf, pairs, one_sweep(), masks,
                              static_frame, progress=progress).qpos
    return carried_contacts(model, carried, cs, found, avatar, object_mesh, touch_tol=touch_tol, reach_tol=reach_tol,
                            camera_center=camera.center, static_frame=static_frame, **extract)
