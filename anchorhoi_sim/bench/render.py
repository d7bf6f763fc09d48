"""Synthetic OpenPose detections of a ground-truth motion through a camera.

Per frame and keypoint: project the ``kp_*`` site (``PinholeCamera.project``), add Gaussian pixel
noise (``noise_px``), and set a confidence: visible ones get ``U(0.6, 0.95)``; a keypoint whose line
of sight from the camera centre is blocked (``mujoco.mj_ray`` against collision geoms of the object
and of other body parts) gets ``occluded_conf`` and 3x the noise; dropped frames (probability
``drop_rate``, never frame 0) get zero confidence everywhere; points outside the image get zero.
Deterministic for a given ``seed``.
"""

from __future__ import annotations

from pathlib import Path

import mujoco
import numpy as np
from numpy.typing import NDArray


def render_keypoints(model: mujoco.MjModel, qpos: NDArray[np.float64], camera, *, fmt: str = "COCO18",
                     noise_px: float = 3.0, occluded_conf: float = 0.15, drop_rate: float = 0.05,
                     seed: int = 0):
    """A :class:`~anchorhoi_sim.keypoints.openpose.KeypointSequence` of ``qpos`` ``(T, nq)`` seen by ``camera``."""
    from anchorhoi_sim.keypoints.mapping import keypoint_names, keypoint_points, site_names
    from anchorhoi_sim.keypoints.openpose import KeypointSequence

    rng = np.random.default_rng(seed)
    d = mujoco.MjData(model)
    sids = [mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_SITE, n) for n in site_names(fmt)]
    T, K = len(qpos), len(sids)
    xy = np.zeros((T, K, 2))
    conf = np.zeros((T, K))
    eye = camera.center
    group = np.array([0, 0, 0, 1, 0, 0], dtype=np.uint8)   # collision geoms (group 3)
    geomid = np.zeros(1, dtype=np.int32)
    occluded = np.zeros((T, K), bool)
    obj = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, "object")
    for t in range(T):
        d.qpos[:] = qpos[t]
        mujoco.mj_kinematics(model, d)
        pts = keypoint_points(model, d, fmt)
        uv = camera.project(pts)
        for k, sid in enumerate(sids):
            vec = pts[k] - eye
            dist = float(np.linalg.norm(vec))
            hit = mujoco.mj_ray(model, d, eye, vec / dist, group, 1, int(model.site_bodyid[sid]), geomid)
            if hit >= 0:   # the object occludes from 1 cm in front; other body parts from 12 cm
                slack = 0.01 if model.geom_bodyid[geomid[0]] == obj else 0.12
                occluded[t, k] = hit < dist - slack
        c = rng.uniform(0.6, 0.95, K)
        c[occluded[t]] = occluded_conf
        noise = rng.normal(0.0, noise_px, (K, 2)) * np.where(occluded[t], 3.0, 1.0)[:, None]
        xy[t] = uv + noise
        inside = (np.isfinite(uv).all(axis=1) & (xy[t, :, 0] >= 0) & (xy[t, :, 0] <= camera.width - 1)
                  & (xy[t, :, 1] >= 0) & (xy[t, :, 1] <= camera.height - 1))
        conf[t] = np.where(inside, c, 0.0)
    drops = rng.random(T) < drop_rate
    drops[0] = False
    conf[drops] = 0.0
    xy[conf == 0] = 0.0
    seq = KeypointSequence(fmt, keypoint_names(fmt), xy, conf, tuple(f"frame_{t:06d}" for t in range(T)))
    return seq, {"occluded_fraction": float(occluded.mean()), "dropped_frames": int(drops.sum())}


def write_keypoints(seq, path: str | Path) -> Path:
    """Write ``seq`` as OpenPose JSON files under ``path`` (returns ``path``)."""
    from anchorhoi_sim.keypoints.openpose import write_openpose_dir

    write_openpose_dir(seq, path)
    return Path(path)


def write_object_masks(model: mujoco.MjModel, qpos: NDArray[np.float64], camera, path: str | Path, *,
                       drop_rate: float = 0.05, seed: int = 1) -> dict:
    """Render the object's mask of every frame of ``qpos`` ``(T, nq)`` through the scene camera
    ``anchor_cam`` (``camera``'s size; MuJoCo segmentation rendering, so the human occludes it) and write
    ``path/frame_%012d_mask.png`` (255 = object); dropped frames (probability ``drop_rate``, never
    frame 0) get no file, like a segmenter that missed them. Returns counts."""
    from anchorhoi_sim.viewer.replay import camera_id, make_renderer
    import cv2

    out = Path(path)
    out.mkdir(parents=True, exist_ok=False)
    renderer, _ = make_renderer(model, camera.width, camera.height)
    renderer.enable_segmentation_rendering()
    cam = camera_id(model, None)
    obj = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, "object")
    obj_geoms = np.flatnonzero(model.geom_bodyid == obj)
    drops = np.random.default_rng(seed).random(len(qpos)) < drop_rate
    drops[0] = False
    d = mujoco.MjData(model)
    pixels = []
    try:
        for t, q in enumerate(qpos):
            if drops[t]:
                continue
            d.qpos[:] = q
            mujoco.mj_forward(model, d)
            renderer.update_scene(d, camera=cam)
            seg = renderer.render()
            mask = (seg[..., 1] == int(mujoco.mjtObj.mjOBJ_GEOM)) & np.isin(seg[..., 0], obj_geoms)
            pixels.append(int(mask.sum()))
            cv2.imwrite(str(out / f"frame_{t:012d}_mask.png"), mask.astype(np.uint8) * 255)
    finally:
        renderer.close()
    return {"mask_frames": len(pixels), "mask_dropped": int(drops.sum()),
            "mask_pixels_median": float(np.median(pixels)) if pixels else 0.0}
