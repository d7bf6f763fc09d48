"""Render a motion to a video through the scene camera, for the detector-in-the-loop benchmark.

The frames are what :func:`~anchorhoi_sim.viewer.replay.render_video` draws (the replay renderer,
offscreen on the CPU), taken straight from a ``qpos`` sequence rather than a run directory, and the
truth a detector is scored against comes with them: the avatar's joints projected through the camera.
"""

from __future__ import annotations

from pathlib import Path

import mujoco
import numpy as np
from numpy.typing import NDArray


def render_clip(model: mujoco.MjModel, qpos: NDArray[np.float64], path: str | Path, *, width: int, height: int,
                fps: float = 30.0, fast: bool = True, progress: bool = False) -> Path:
    """Write ``qpos`` ``(T, nq)`` seen by the scene camera ``anchor_cam`` as an mp4 (``mp4v``) of
    ``width`` x ``height`` pixels (the camera's calibrated size, so its ``K`` holds for the frames)."""
    import cv2

    from anchorhoi_sim.progress import progress_bar
    from anchorhoi_sim.viewer.replay import camera_id, make_renderer

    path = Path(path)
    renderer, _ = make_renderer(model, width, height)
    cam = camera_id(model, None)
    data = mujoco.MjData(model)
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"mp4v"), float(fps), (width, height))
    try:
        if not writer.isOpened():
            raise RuntimeError(f"{path}: cv2.VideoWriter could not open an mp4 writer")
        for q in progress_bar(qpos, desc="rendering", unit="frame", enabled=progress):
            data.qpos[:] = q
            mujoco.mj_forward(model, data)
            renderer.update_scene(data, camera=cam)
            if fast:
                renderer.scene.flags[mujoco.mjtRndFlag.mjRND_SHADOW] = 0
                renderer.scene.flags[mujoco.mjtRndFlag.mjRND_REFLECTION] = 0
            writer.write(np.ascontiguousarray(renderer.render()[:, :, ::-1]))
    finally:
        writer.release()
        renderer.close()
    return path


def projected_sites(model: mujoco.MjModel, qpos: NDArray[np.float64], camera, fmt: str = "COCO18"
                    ) -> NDArray[np.float64]:
    """``(T, K, 2)`` pixels: the avatar's keypoint sites of ``fmt`` projected through ``camera`` (no noise),
    the truth a detection is scored against (PCK)."""
    from anchorhoi_sim.keypoints.mapping import keypoint_names, keypoint_points

    d = mujoco.MjData(model)
    out = np.zeros((len(qpos), len(keypoint_names(fmt)), 2))
    for t, q in enumerate(qpos):
        d.qpos[:] = q
        mujoco.mj_kinematics(model, d)
        out[t] = camera.project(keypoint_points(model, d, fmt))
    return out


def pck(xy: NDArray[np.float64], conf: NDArray[np.float64], truth: NDArray[np.float64], camera,
        threshold_px: float = 10.0) -> float:
    """% of the truth's keypoints inside the image that were detected within ``threshold_px`` pixels
    (a missing detection counts as a miss)."""
    inside = ((truth[..., 0] >= 0) & (truth[..., 0] <= camera.width - 1) & (truth[..., 1] >= 0)
              & (truth[..., 1] <= camera.height - 1))
    hit = (conf > 0) & (np.linalg.norm(xy - truth, axis=-1) <= threshold_px)
    return 100.0 * float(hit[inside].mean()) if inside.any() else float("nan")
