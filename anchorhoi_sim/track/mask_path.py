"""The object's path as its masks show it, whether or not anything grasps it.

The whole-sequence solves pull the object's projected outline onto each frame's mask with a
Geman-McClure scale of a few pixels (:mod:`~anchorhoi_sim.track.silhouette`): from a start a metre
off, the outline's residuals saturate and the object stays put. This module gives those solves a
start and a schedule: a sweep over the frames fits the object pose alone to each mask, starting from
the previous frame's pose, with graduated scales (wide, then the solve's own) so a pose far off is
still pulled in. A frame without an accepted fit (no mask, or an outline left more than
:data:`BAD_FIT_PX` off) holds the previous pose; :meth:`MaskPath.bridged` puts such frames on the
way between the fits before and after them instead (position linear, rotation slerp), which the
final solve's start compares the hands' pose for a held object with.

A single view fixes the outline's image position and size (hence depth) but only weakly: a depth
error of 1 cm at 3.5 m changes a box's outline by a fraction of a pixel, and depth and rotation
trade against each other. So each frame's fit starts from, and is damped toward, the pose the last
two observed frames predict (constant velocity across the camera rays: damping toward the previous
pose would make a moving object lag, and motion along the rays is what the outline measures worst,
so predicting it would carry one frame's depth error on to the next). The object's lowest hull point
is kept above the floor and, robustly, pulled onto it: of the depths the outline leaves open, the one
that stands the object on the floor is the likely one. A lifted object's outline leaves its depth
open too (its size trades against a turn), and the pull then slides it along the rays toward the
floor: the masks place a lifted object across the rays; its depth comes from the hands holding it,
in the whole-sequence solve.

The sweep also says where the object *moves*: frames whose fitted pose has left the frame-0 fit by
more than ``move_tol`` (m) for at least ``min_frames`` frames in a row. Comparing fits with fits
cancels the silhouette's own bias (a ragged mask edge, a hull slightly larger than the scan), so an
object that rests is never called moving by its masks.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from anchorhoi_sim.track.settings import LabelSettings
from anchorhoi_sim.track.silhouette import ObjectMasks, cross, inside_terms, outline_terms

#: the surface rows' scale against the outline rows' 1 in the per-frame fit (a few hundred surface
#: points against tens of outline vertices: about as much weight in all).
SURFACE_SCALE = float(np.sqrt(0.2))
#: px: the graduated Geman-McClure scales of the per-frame fit (the last is the solve's).
SWEEP_SIGMAS = (30.0, 5.0)
#: m: a fitted position this far from the frame-0 fit means the object moved (settings: ``move_tol``).
MOVE_TOL = LabelSettings.move_tol
#: frames: the departure must last this long (settings: ``move_frames``).
MIN_MOVE_FRAMES = LabelSettings.move_frames
#: px per m: the floor row below the floor (hard).
FLOOR_PX_PER_M = 1e4
#: px per m and m: the robust pull of the lowest hull point onto the floor above it. A single view
#: leaves the object's depth along the camera rays, which slope down to the floor, nearly free; an
#: object on the floor is the likely reading, and the Geman-McClure scale bounds what a lifted one
#: pays (50 px^2 at most, against the hundreds its outline pays for the depth that would lower it).
REST_PX_PER_M = 300.0
REST_SIGMA = 0.02
#: m per frame: the fastest an object is taken to move (4.5 m/s at 30 fps) when predicting the next frame.
MAX_SPEED = 0.15
#: px: a fit whose outline stays this far from its mask (RMS) is not trusted: the pose is held.
BAD_FIT_PX = 12.0


@dataclass(frozen=True)
class MaskPath:
    """The object's pose per frame from its masks.

    Attributes:
        position: ``(T, 3)`` m; quat ``(T, 4)`` w,x,y,z.
        moving: ``(T,)`` frames where the masks show the object away from where it started.
        observed: ``(T,)`` frames with a mask.
        fitted: ``(T,)`` frames whose pose is the mask's fit (the others are bridged between fits).
    """

    position: NDArray[np.float64]
    quat: NDArray[np.float64]
    moving: NDArray[np.bool_]
    observed: NDArray[np.bool_]
    fitted: NDArray[np.bool_]

    def bridged(self) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """Positions ``(T, 3)`` and quaternions ``(T, 4)`` with every frame outside :attr:`fitted` on the
        way between the fits around it (:func:`bridge_unfitted`)."""
        return bridge_unfitted(self.position, self.quat, self.fitted)


def _rotation(omega: NDArray[np.float64]) -> NDArray[np.float64]:
    """Rotation matrix of the rotation vector ``omega`` (rad, world frame)."""
    a = float(np.linalg.norm(omega))
    if a < 1e-12:
        return np.eye(3)
    k = omega / a
    Kx = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    return np.eye(3) + np.sin(a) * Kx + (1 - np.cos(a)) * Kx @ Kx


def _quat_to_mat(q: NDArray[np.float64]) -> NDArray[np.float64]:
    w, x, y, z = q / np.linalg.norm(q)
    return np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
                     [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
                     [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)]])


def _mat_to_quat(R: NDArray[np.float64]) -> NDArray[np.float64]:
    import mujoco

    q = np.zeros(4)
    mujoco.mju_mat2Quat(q, np.ascontiguousarray(R).ravel())
    return q


def bridge_unfitted(position: NDArray[np.float64], quat: NDArray[np.float64], fitted: NDArray[np.bool_]
                    ) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Poses ``(T, 3)``, ``(T, 4)`` (w, x, y, z) with every frame outside ``fitted`` ``(T,)`` set on
    the way between the fitted frames around it: position linear in time, rotation along the shorter
    great arc; before the first fitted frame and after the last, that frame's pose. Without a fitted
    frame the poses are returned as they are."""
    P, Q = np.array(position, float), np.array(quat, float)
    idx = np.flatnonzero(fitted)
    if not len(idx):
        return P, Q
    T = len(P)
    after = np.searchsorted(idx, np.arange(T))             # the first fitted frame at or after t
    for t in np.flatnonzero(~np.asarray(fitted, bool)):
        k = after[t]
        if k == 0 or k == len(idx):                        # before the first fit, after the last
            src = idx[min(k, len(idx) - 1)]
            P[t], Q[t] = P[src], Q[src]
            continue
        a, b = idx[k - 1], idx[k]
        s = (t - a) / (b - a)
        P[t] = (1 - s) * P[a] + s * P[b]
        qa, qb = Q[a], Q[b] if Q[a] @ Q[b] >= 0 else -Q[b]
        angle = np.arccos(np.clip(qa @ qb, -1.0, 1.0))
        if angle < 1e-9:
            q = qa
        else:
            q = (np.sin((1 - s) * angle) * qa + np.sin(s * angle) * qb) / np.sin(angle)
        Q[t] = q / np.linalg.norm(q)
    return P, Q


def fit_pose_to_mask(points: NDArray[np.float64], masks: ObjectMasks, frame: int, pos: NDArray[np.float64],
                     R: NDArray[np.float64], K: NDArray[np.float64], Rc: NDArray[np.float64],
                     tc: NDArray[np.float64], *, floor_z: float = 0.0, damping: float = 1e3,
                     iterations: int = 4, surface: NDArray[np.float64] | None = None,
                     surface_scale: float = SURFACE_SCALE) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Object pose ``(position (3,), rotation (3, 3))`` fitted to frame ``frame``'s mask from ``pos``, ``R``.

    Gauss-Newton on the outline residuals (:func:`~anchorhoi_sim.track.silhouette.outline_terms`,
    scale 1) and, with ``surface`` points ``(S, 3)`` (body frame) and the masks' distance maps, the
    surface rows (:func:`~anchorhoi_sim.track.silhouette.inside_terms`, scale ``surface_scale``), through
    :data:`SWEEP_SIGMAS`, damped toward the start pose (the prediction) by ``damping`` (px^2 per m^2
    and per rad^2) and a soft floor row on the lowest of ``points`` (body frame, ``(N, 3)``)."""
    single = masks.frame(frame)
    p0, R0 = pos.copy(), R.copy()
    for sigma in SWEEP_SIGMAS:
        for _ in range(iterations):
            terms = outline_terms(points, single, pos[None], R.reshape(1, 9), K, Rc, tc, 1.0, sigma, True)
            n = len(terms.idx[0])
            if n < 3:
                return pos, R
            r = terms.r[0, :n]
            J = np.concatenate([terms.g_world[0, :n], terms.g_rot[0, :n]], axis=1)     # (n, 6)
            # damping toward the start pose: translation and rotation (small-angle) offsets
            dp = pos - p0
            dR = R @ R0.T
            dw = 0.5 * np.array([dR[2, 1] - dR[1, 2], dR[0, 2] - dR[2, 0], dR[1, 0] - dR[0, 1]])
            rows = [r, np.sqrt(damping) * np.concatenate([dp, dw])]
            Js = [J, np.sqrt(damping) * np.eye(6)]
            if surface is not None and single.distances:
                inside = inside_terms(surface, single, pos[None], R.reshape(1, 9), K, Rc, tc, surface_scale,
                                      sigma, True)
                m = len(inside.idx[0])
                rows.append(inside.r[0, :m])
                Js.append(np.concatenate([inside.g_world[0, :m], inside.g_rot[0, :m]], axis=1))
            world = points @ R.T + pos
            low = int(np.argmin(world[:, 2]))
            clear = world[low, 2] - floor_z
            jz = np.zeros(6)
            jz[2] = 1.0
            jz[3:] = cross(world[low] - pos, np.array([0.0, 0.0, 1.0]))
            if clear < 0:                                       # the floor: hard below it
                rows.append(np.array([FLOOR_PX_PER_M * clear]))
                Js.append(FLOOR_PX_PER_M * jz[None])
            else:                                               # resting on it is the likely depth
                sig = REST_SIGMA
                den = np.sqrt(clear * clear + sig * sig)
                rows.append(np.array([REST_PX_PER_M * sig * clear / den]))
                Js.append((REST_PX_PER_M * sig ** 3 / den ** 3) * jz[None])
            rr, JJ = np.concatenate(rows), np.concatenate(Js)
            H = JJ.T @ JJ + 1e-6 * np.eye(6)
            step = -np.linalg.solve(H, JJ.T @ rr)
            pos = pos + step[:3]
            R = _rotation(step[3:]) @ R
            if np.linalg.norm(step[:3]) < 5e-4 and np.linalg.norm(step[3:]) < 2e-3:
                break
    return pos, R


def outline_rms(points: NDArray[np.float64], masks: ObjectMasks, frame: int, pos: NDArray[np.float64],
                R: NDArray[np.float64], K: NDArray[np.float64], Rc: NDArray[np.float64],
                tc: NDArray[np.float64]) -> float:
    """px: RMS distance of the object's projected outline at a pose to frame ``frame``'s mask."""
    terms = outline_terms(points, masks.frame(frame), pos[None], R.reshape(1, 9), K, Rc, tc, 1.0, 1e6, False)
    n = len(terms.idx[0])
    return float(np.sqrt(np.mean(terms.r[0, :n] ** 2))) if n else float("inf")


def mask_object_path(points: NDArray[np.float64], masks: ObjectMasks, start_pos: NDArray[np.float64],
                     start_quat: NDArray[np.float64], K: NDArray[np.float64], Rc: NDArray[np.float64],
                     tc: NDArray[np.float64], *, floor_z: float = 0.0, move_tol: float = MOVE_TOL,
                     min_frames: int = MIN_MOVE_FRAMES, surface: NDArray[np.float64] | None = None,
                     surface_scale: float = SURFACE_SCALE) -> MaskPath:
    """The object's path from its masks (module docstring): ``points`` ``(N, 3)`` its convex outline
    vertices (body frame), ``surface`` ``(S, 3)`` points on its surface (body frame; ``None``: outline
    only), the start pose its static pose, ``K, Rc, tc`` the undistorted pinhole camera."""
    T = len(masks.polygons)
    observed = masks.observed
    pos, R = np.asarray(start_pos, float).copy(), _quat_to_mat(np.asarray(start_quat, float))
    P, Q = np.zeros((T, 3)), np.zeros((T, 4))
    velocity = np.zeros(3)                       # m per frame, of the last two observed frames
    eye = -np.asarray(Rc).T @ np.asarray(tc)      # the camera centre
    fitted = np.zeros(T, bool)
    last = None
    for t in range(T):
        if observed[t]:
            dt = t - last if last is not None else 0
            new, R_new = fit_pose_to_mask(points, masks, t, pos + velocity * dt, R, K, Rc, tc, floor_z=floor_z,
                                          surface=surface, surface_scale=surface_scale)
            if outline_rms(points, masks, t, new, R_new, K, Rc, tc) <= BAD_FIT_PX:
                if last is not None:
                    velocity = (new - pos) / dt
                    ray = new - eye
                    ray /= np.linalg.norm(ray)
                    velocity -= (velocity @ ray) * ray          # the image measures motion across the rays
                    speed = float(np.linalg.norm(velocity))
                    if speed > MAX_SPEED:
                        velocity *= MAX_SPEED / speed
                pos, R, last = new, R_new, t
                fitted[t] = True
            else:
                velocity = np.zeros(3)
        P[t], Q[t] = pos, _mat_to_quat(R)
    first = int(np.argmax(observed)) if observed.any() else 0
    away = observed & (np.linalg.norm(P - P[first], axis=1) > move_tol)
    moving = np.zeros(T, bool)
    run = 0
    for t in range(T):
        run = run + 1 if away[t] else 0
        if run >= min_frames:
            moving[t - run + 1:t + 1] = True
    if moving.any():                   # once moved, an object is where the masks put it from then on
        moving[int(np.argmax(moving)):] = True
    return MaskPath(P, Q, moving, observed, fitted)


#: m per frame: the masks' path moving this fast (median over 5 frames) shows the object in motion.
MOTION_SPEED = 0.004


def observed_object_path(problem) -> MaskPath | None:
    """The :class:`MaskPath` of a :class:`~anchorhoi_sim.track.problem.TrackProblem` with object masks
    (``None`` without masks), from the object's static pose; the camera's distortion is already
    undone in the mask outlines."""
    call = object_path_call(problem)
    return None if call is None else mask_object_path(*call[0], **call[1])


def object_path_call(problem) -> tuple[tuple, dict] | None:
    """The arguments ``(args, kwargs)`` of :func:`mask_object_path` that :func:`observed_object_path`
    calls it with (``None`` without masks): plain arrays, so that the call can run in another process."""
    if problem.object_masks is None or problem.object_outline is None or problem.layout.object_body < 0:
        return None
    from anchorhoi_sim.model.object import floor_height

    oq = problem.layout.object_qpos
    start = problem.static_qpos[oq]
    lab = problem.settings.labels
    return ((problem.object_outline, problem.object_masks, start[:3], start[3:], problem.K, problem.R, problem.t),
            {"floor_z": floor_height(problem.model), "move_tol": lab.move_tol, "min_frames": lab.move_frames,
             "surface": problem.object_surface})


def observed_in_motion(observed: MaskPath | None, speed: float = MOTION_SPEED) -> NDArray[np.bool_] | None:
    """``(T-1,)`` intervals [t, t+1] where the masks' path moves faster than ``speed`` (m per frame,
    median over 5 frames), only on frames the masks show moved; ``None`` without masks."""
    if observed is None:
        return None
    v = np.linalg.norm(np.diff(observed.position, axis=0), axis=1)
    if not len(v):
        return np.zeros(0, bool)
    pad = np.pad(v, 2, mode="edge")
    med = np.median(np.lib.stride_tricks.sliding_window_view(pad, 5), axis=1)
    return (med > speed) & observed.moving[1:]


def with_observed_object(problem, qpos: NDArray[np.float64], observed: MaskPath) -> NDArray[np.float64]:
    """``qpos`` ``(T, nq)`` with the object at the masks' pose on the frames they show it moved."""
    out = np.array(qpos, copy=True)
    oq = problem.layout.object_qpos
    out[np.ix_(observed.moving, oq[:3])] = observed.position[observed.moving]
    out[np.ix_(observed.moving, oq[3:])] = observed.quat[observed.moving]
    return out
