"""Geometry helpers of compose: scaled avatars, scene models, projections, triangulation, similarity fits."""

from __future__ import annotations

import tempfile
from collections.abc import Sequence
from dataclasses import replace
from pathlib import Path

import mujoco
import numpy as np
from numpy.typing import NDArray

from anchorhoi_sim.avatar.rig import RiggedAvatar
from anchorhoi_sim.compose.constants import DISTANCE_CUTOFF, MIN_CONFIDENCE
from anchorhoi_sim.compose.fitter import _layout
from anchorhoi_sim.errors import InputError


def rescale_avatar(avatar: RiggedAvatar, s: float) -> RiggedAvatar:
    """``avatar`` uniformly scaled by ``s`` about its floor origin.

    The mannequin is rebuilt (at height ``s`` times its own, or with bone lengths times ``s``), so its
    mesh resolution stays consistent; any other avatar has its joints and vertices scaled.
    """
    if abs(s - 1.0) < 1e-12:
        return avatar
    if avatar.name == "mannequin":
        from anchorhoi_sim.avatar.mannequin import mannequin_from_source

        return mannequin_from_source(avatar.source, s)
    return replace(avatar, joints=avatar.joints * s, vertices=avatar.vertices * s,
                   rest_offset=avatar.rest_offset * s, source={**avatar.source, "uniform_scale": float(s)})


def build_scene_model(avatar: RiggedAvatar, asset, object_pose=None) -> mujoco.MjModel:
    """The scene ``MjModel`` (human + object + floor) built exactly as ``write_scene`` builds it."""
    from anchorhoi_sim.model.scene import write_scene

    with tempfile.TemporaryDirectory(prefix="anchorhoi_compose_") as tmp:
        info = write_scene(avatar, asset, Path(tmp) / "scene", object_pose=object_pose)
        return mujoco.MjModel.from_xml_path(str(info.scene_xml))


def floor_gap(model: mujoco.MjModel, qpos: NDArray[np.float64], joint_names: Sequence[str],
              cutoff: float = DISTANCE_CUTOFF) -> float:
    """Height (m) of the human's lowest collision geom over the floor: negative when it dips in,
    ``cutoff`` when every geom is at least that high (or there is no floor)."""
    L = _layout(model, joint_names)
    if L.floor_geom < 0:
        return cutoff
    d = mujoco.MjData(model)
    d.qpos[:] = qpos
    mujoco.mj_kinematics(model, d)
    ft = np.zeros(6)
    return min([cutoff] + [mujoco.mj_geomDistance(model, d, L.floor_geom, int(g), cutoff, ft)
                           for g in L.capsule_geoms])


def penetration_depths(model: mujoco.MjModel, qpos: NDArray[np.float64], joint_names: Sequence[str]
                       ) -> tuple[float, float]:
    """Deepest human-capsule penetration (m, >= 0) into the object hulls and into the floor."""
    d = mujoco.MjData(model)
    d.qpos[:] = qpos
    mujoco.mj_kinematics(model, d)
    L = _layout(model, joint_names)
    ft = np.zeros(6)
    obj = max([0.0] + [-mujoco.mj_geomDistance(model, d, int(g), int(h), DISTANCE_CUTOFF, ft)
                       for g in L.capsule_geoms for h in L.object_geoms])
    flo = max([0.0] + [-mujoco.mj_geomDistance(model, d, int(g), L.floor_geom, DISTANCE_CUTOFF, ft)
                       for g in L.capsule_geoms]) if L.floor_geom >= 0 else 0.0
    return max(obj, 0.0), max(flo, 0.0)


def project_keypoints(model: mujoco.MjModel, qpos: NDArray[np.float64], cameras: Sequence, fmt: str = "COCO18"
                      ) -> NDArray[np.float64]:
    """Pixels ``(V, K, 2)`` of the model's ``kp_*`` sites of OpenPose format ``fmt`` at ``qpos`` seen by
    each camera (with its distortion; NaN behind a camera)."""
    from anchorhoi_sim.keypoints.mapping import blend_keypoints, keypoint_blends, keypoint_names

    d = mujoco.MjData(model)
    d.qpos[:] = qpos
    mujoco.mj_kinematics(model, d)
    names = keypoint_names(fmt)
    p = blend_keypoints(d.site_xpos[_site_ids(model, names)], keypoint_blends(names))
    return np.stack([cam.project(p) for cam in cameras])


def body_positions(model: mujoco.MjModel, qpos: NDArray[np.float64], names: Sequence[str]) -> NDArray[np.float64]:
    """World positions ``(J, 3)`` of the named bodies at ``qpos``."""
    d = mujoco.MjData(model)
    d.qpos[:] = qpos
    mujoco.mj_kinematics(model, d)
    return np.array([d.xpos[model.body(n).id] for n in names])


def umeyama(src: NDArray[np.float64], dst: NDArray[np.float64], weights: NDArray[np.float64] | None = None,
            with_scale: bool = True) -> tuple[float, NDArray[np.float64], NDArray[np.float64]]:
    """Similarity ``dst ~ s R src + t`` (weighted least squares); returns ``(s, R (3,3), t (3,))``."""
    w = np.ones(len(src)) if weights is None else np.asarray(weights, float)
    w = w / w.sum()
    mu_s, mu_d = w @ src, w @ dst
    A, B = src - mu_s, dst - mu_d
    H = (A * w[:, None]).T @ B
    U, S, Vt = np.linalg.svd(H)
    D = np.eye(3)
    D[2, 2] = np.sign(np.linalg.det(Vt.T @ U.T)) or 1.0
    R = Vt.T @ D @ U.T
    s = float(np.trace(np.diag(S) @ D) / (w @ np.sum(A * A, axis=1))) if with_scale else 1.0
    return s, R, mu_d - s * R @ mu_s


def triangulate(cameras: Sequence, uv: NDArray[np.float64], conf: NDArray[np.float64]
                ) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Confidence-weighted DLT triangulation of ``uv`` ``(V, K, 2)`` undistorted pixels.

    Returns points ``(K, 3)`` (NaN where fewer than two views see the keypoint) and the mean
    confidence ``(K,)`` of the views used.
    """
    V, K = conf.shape
    X = np.full((K, 3), np.nan)
    c = np.zeros(K)
    for k in range(K):
        rows = []
        seen = [v for v in range(V) if conf[v, k] >= MIN_CONFIDENCE]
        if len(seen) < 2:
            continue
        for v in seen:
            cam = cameras[v]
            P = np.hstack([cam.R, cam.t[:, None]])
            xn = np.linalg.solve(cam.K, np.array([uv[v, k, 0], uv[v, k, 1], 1.0]))
            rows += [conf[v, k] * (xn[0] * P[2] - P[0]), conf[v, k] * (xn[1] * P[2] - P[1])]
        _, _, Vt = np.linalg.svd(np.array(rows))
        h = Vt[-1]
        if abs(h[3]) < 1e-12:
            continue
        X[k] = h[:3] / h[3]
        c[k] = float(np.mean(conf[seen, k]))
    return X, c


def _site_ids(model: mujoco.MjModel, names: Sequence[str]) -> NDArray[np.int_]:
    from anchorhoi_sim.keypoints.mapping import site_prefix

    ids = []
    for n in names:
        sid = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_SITE, site_prefix() + n)
        if sid < 0:
            raise InputError("scene", f"has no keypoint site {site_prefix() + n!r}")
        ids.append(sid)
    return np.array(ids)
