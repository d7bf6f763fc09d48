"""Detected keypoints checked against the static HOI: a detector run that starts from a wrong pose is dropped.

The tracker pins its static frame (frame 0 unless ``--static-frame``) to the scene's static HOI
(keyframe ``static``), a 3D pose with the avatar's own bone lengths that the camera sees. Projecting
that pose's keypoint sites (already moved to where the detector puts its joints) gives the keypoints
the detector should report on that frame. A tracking detector (MediaPipe Pose follows the person from
frame to frame once found) that got the person wrong there (a crouched mannequin read as a person
standing beside it, every point off by half a body) stays wrong while it keeps tracking: the frames
after it continue the same wrong skeleton with visibility near 1, which neither the temporal nor the
bone-length test of :mod:`~anchorhoi_sim.keypoints.consistency` can see.

So: if the median distance between the detection on the static frame and the static pose's projection
exceeds ``tolerance`` times the pose's image size (its keypoints' largest extent, px), the detector run
holding that frame is dropped (confidence 0): the frames around it up to the first frame without a
person on each side (where the detector lost the person and searched afresh). A run longer than
``max_fraction`` of the clip is kept (the tracker needs keypoints; the note says so), only the static
frame's keypoints are dropped.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import mujoco
import numpy as np
from numpy.typing import NDArray

from anchorhoi_sim.keypoints.mapping import keypoint_points
from anchorhoi_sim.keypoints.openpose import KeypointSequence

__all__ = ["StaticCheck", "check_static_frame", "static_keypoints"]

#: Median error on the static frame, as a fraction of the pose's image size, above which the detection is wrong.
TOLERANCE = 0.2
#: Longest run (fraction of the frames) that is dropped whole.
MAX_FRACTION = 0.5


@dataclass
class StaticCheck:
    """``seq``: the keypoints with the wrong run dropped; ``error``: the static frame's median error over the
    pose's image size (NaN: no detection there or no static pose); ``frames``: the frames dropped."""

    seq: KeypointSequence
    error: float
    frames: tuple[int, int] | None
    kept_long_run: bool = False
    #: keypoints set to confidence 0
    dropped: int = 0

    def note(self) -> str | None:
        if self.frames is None:
            return None
        a, b = self.frames
        what = (f"frames {a}..{b} (the detector's run through the static frame) dropped" if not self.kept_long_run
                else f"its keypoints there dropped; the detector's run through it ({a}..{b}) is too long to drop "
                     f"and is kept: expect errors there")
        return (f"keypoint static check: the detection on the static frame is {self.error:.2f} body sizes from "
                f"the static HOI's projection; {what} ({self.dropped} keypoints)")


def static_keypoints(model: mujoco.MjModel, qpos: NDArray[np.float64], camera, fmt: str) -> NDArray[np.float64]:
    """``(K, 2)`` px: the scene's keypoint sites of ``fmt`` at ``qpos`` projected through ``camera``
    (blended keypoints at their sources' mean; NaN for a site the scene lacks or behind the camera)."""
    d = mujoco.MjData(model)
    d.qpos[:] = qpos
    mujoco.mj_kinematics(model, d)
    pts = keypoint_points(model, d, fmt)
    out = np.full((len(pts), 2), np.nan)
    have = np.isfinite(pts).all(axis=1)
    if have.any():
        out[have] = camera.project(pts[have])
    return out


def _run(found: NDArray[np.bool_], t: int) -> tuple[int, int]:
    """First and last frame of the run of ``found`` frames holding ``t``."""
    a = t
    while a > 0 and found[a - 1]:
        a -= 1
    b = t
    while b + 1 < len(found) and found[b + 1]:
        b += 1
    return a, b


def check_static_frame(seq: KeypointSequence, model: mujoco.MjModel, camera, static_frame: int = 0, *,
                       tolerance: float = TOLERANCE, max_fraction: float = MAX_FRACTION) -> StaticCheck:
    """``seq`` checked against the scene's static HOI on ``static_frame`` (module docstring); the model's
    keypoint sites must already sit where the detector puts its joints."""
    key = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_KEY, "static")
    res = StaticCheck(seq, float("nan"), None)
    ok = seq.conf > 0
    if key < 0 or not 0 <= static_frame < seq.num_frames or not ok[static_frame].any():
        return res
    ref = static_keypoints(model, np.asarray(model.key_qpos[key]), camera, seq.format)
    have = ok[static_frame] & np.isfinite(ref).all(axis=1)
    if have.sum() < 3:
        return res
    size = float(np.ptp(ref[np.isfinite(ref).all(axis=1)], axis=0).max())
    err = float(np.median(np.linalg.norm(seq.xy[static_frame, have] - ref[have], axis=1))) / max(size, 1.0)
    res.error = err
    if err <= tolerance:
        return res
    found = ok.any(axis=1)
    a, b = _run(found, static_frame)
    conf = seq.conf.copy()
    long_run = (b - a + 1) > max_fraction * seq.num_frames
    rows = slice(static_frame, static_frame + 1) if long_run else slice(a, b + 1)
    res.dropped = int((conf[rows] > 0).sum())
    conf[rows] = 0.0
    res.seq = dataclasses.replace(seq, conf=conf, xy=np.where(conf[..., None] > 0, seq.xy, 0.0),
                                  warnings=list(seq.warnings))
    res.frames, res.kept_long_run = (a, b), long_run
    return res
