"""Where the feet stand: the stance joints, the flat-footed rest stance, and which feet are planted.

A foot is planted on a frame when its ankle and toe joints are near their rest heights above the
floor and its ankle keypoint is still in the image (:func:`still_in_image`); the planted-foot rows
(:mod:`~anchorhoi_sim.track.terms.stance`) hold such a foot still over an interval planted at both
ends (:func:`stance_weights`). Thresholds: :class:`~anchorhoi_sim.track.settings.LabelSettings`.
"""

from __future__ import annotations

import mujoco
import numpy as np
from numpy.typing import NDArray

from anchorhoi_sim.track.problem import TrackProblem
from anchorhoi_sim.track.settings import LabelSettings

#: Joints of each foot whose world positions a planted foot keeps still: (left, right).
STANCE_BODIES = (("left_ankle", "left_foot"), ("right_ankle", "right_foot"))


def stance_body_ids(model: mujoco.MjModel) -> NDArray[np.int_]:
    """``(2, 2)`` body ids of :data:`STANCE_BODIES` (-1 where the model lacks one)."""
    return np.array([[mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, b) for b in side]
                     for side in STANCE_BODIES], dtype=int)


def rest_foot_heights(model: mujoco.MjModel) -> NDArray[np.float64]:
    """``(2,)`` m: heights of the ankle and toe joints above the sole (lowest skin vertex of the foot
    bodies' ``<body>_vis`` meshes, else their collision geoms' lowest point) at the rest pose."""
    ids = stance_body_ids(model)
    d = mujoco.MjData(model)
    mujoco.mj_kinematics(model, d)           # qpos0: hinges at 0 (the rest stance)
    lows = []
    for g in range(model.ngeom):
        if int(model.geom_bodyid[g]) not in ids or model.geom_dataid[g] < 0:
            continue
        name = model.geom(g).name
        if not (name.endswith("_vis") or name.endswith("_col")) or model.geom_type[g] != mujoco.mjtGeom.mjGEOM_MESH:
            continue
        mid = model.geom_dataid[g]
        v = model.mesh_vert[model.mesh_vertadr[mid]:model.mesh_vertadr[mid] + model.mesh_vertnum[mid]]
        lows.append(float((d.geom_xpos[g] + v @ d.geom_xmat[g].reshape(3, 3).T)[:, 2].min()))
    if not lows:                              # primitive feet without meshes: their bounding boxes
        for b in ids.ravel():
            for g in np.flatnonzero(model.geom_bodyid == b):
                lows.append(float(d.geom_xpos[g, 2] - model.geom_rbound[g]))
    sole = min(lows) if lows else 0.0
    return np.array([d.xpos[ids[:, 0], 2].mean() - sole, d.xpos[ids[:, 1], 2].mean() - sole])


def foot_planted(pos: NDArray[np.float64], rest: NDArray[np.float64], labels: LabelSettings = LabelSettings()
                 ) -> NDArray[np.bool_]:
    """``(2,)`` left / right planted, from stance joint positions ``(2, 2, 3)`` (side, [ankle, toe])
    and the rest heights ``(2,)`` (ankle, toe) of :func:`rest_foot_heights` (floor at z = 0): both
    joints less than ``labels.toe_lift`` / ``labels.ankle_lift`` above their rest heights."""
    return (pos[:, 1, 2] < rest[1] + labels.toe_lift) & (pos[:, 0, 2] < rest[0] + labels.ankle_lift)


#: Keypoints whose image motion tells whether a foot is still: (left, right).
STANCE_KEYPOINTS = ("lankle", "rankle")


def still_in_image(problem: TrackProblem, qpos: NDArray[np.float64]) -> NDArray[np.bool_]:
    """``(T, 2)`` whether the left / right ankle keypoint is still on frame t (True where unknown).

    The keypoint's image velocity is the confidence-weighted least-squares slope over frames
    ``t - w .. t + w`` (``w = stance_window`` of ``problem.settings.labels``); it is still when that
    slope is below ``stance_speed`` projected at the ankle's depth in ``qpos``. A window with fewer
    than 3 observations seen (confidence ``stance_seen`` or more: below it a keypoint is an occluded
    guess, too noisy for a slope over so few frames) is widened to ``stance_wide_window``, where
    fewer than 3 observations above 0.1 leave the frame unknown (still).
    """
    T, lab = problem.T, problem.settings.labels
    out = np.ones((T, 2), dtype=bool)
    names = problem.keypoint_names
    ids = stance_body_ids(problem.model)
    if (ids < 0).any():
        return out
    d = mujoco.MjData(problem.model)
    depth = np.empty((T, 2))
    for t in range(T):
        d.qpos[:] = qpos[t]
        mujoco.mj_kinematics(problem.model, d)
        depth[t] = (d.xpos[ids[:, 0]] @ problem.R.T + problem.t)[:, 2]
    fps_px = problem.K[0, 0] * lab.stance_speed / 30.0                   # px/frame at 1 m depth (30 fps)
    for side, name in enumerate(STANCE_KEYPOINTS):
        if name not in names:
            continue
        k = names.index(name)
        xy, c = problem.kp_xy[:, k], problem.kp_conf[:, k]
        for t in range(T):
            lo, hi = max(0, t - lab.stance_window), min(T, t + lab.stance_window + 1)
            if np.count_nonzero(c[lo:hi] >= lab.stance_seen) < 3:
                lo, hi = max(0, t - lab.stance_wide_window), min(T, t + lab.stance_wide_window + 1)
                if np.count_nonzero(c[lo:hi] > 0.1) < 3:
                    continue
            w = c[lo:hi]
            tau = np.arange(lo, hi) - t
            tm = (w * tau).sum() / w.sum()
            den = (w * (tau - tm) ** 2).sum()
            if den <= 0:
                continue
            slope = ((w * (tau - tm))[:, None] * xy[lo:hi]).sum(axis=0) / den      # px/frame
            out[t, side] = float(np.linalg.norm(slope)) < fps_px / max(depth[t, side], 0.1)
    return out


def stance_weights(model: mujoco.MjModel, qpos: NDArray[np.float64], still: NDArray[np.bool_] | None = None,
                   labels: LabelSettings = LabelSettings()) -> NDArray[np.float64]:
    """``(T-1, 2)`` 1 on intervals [t, t+1] where a foot (left, right) is planted at both ends in
    ``qpos`` (:func:`foot_planted`) and, if given, ``still`` ``(T, 2)`` there (image evidence,
    :func:`still_in_image`)."""
    ids = stance_body_ids(model)
    d = mujoco.MjData(model)
    T = len(qpos)
    low = np.zeros((T, 2), dtype=bool)
    if (ids < 0).any():
        return np.zeros((max(T - 1, 0), 2))
    rest = rest_foot_heights(model)
    for t in range(T):
        d.qpos[:] = qpos[t]
        mujoco.mj_kinematics(model, d)
        low[t] = foot_planted(d.xpos[ids], rest, labels)
    if still is not None:
        low &= still
    return (low[:-1] & low[1:]).astype(float)


def rest_up_vectors(model: mujoco.MjModel, data: mujoco.MjData, bodies: NDArray[np.int_]
                    ) -> NDArray[np.float64]:
    """``(len(bodies), 3)`` the directions, in each body's frame, that point up (world +z) in the
    avatar's flat-footed rest stance (hinges at 0, ``qpos0``; ``data`` is overwritten)."""
    data.qpos[:] = model.qpos0
    mujoco.mj_kinematics(model, data)
    return np.stack([data.xmat[b].reshape(3, 3)[2] for b in bodies])    # R^T e_z = third row of R

