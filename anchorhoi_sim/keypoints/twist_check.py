"""Detected arms checked against the detector's own 3D: a torso twisted past what a spine does is a wrong skeleton.

MediaPipe Pose also estimates metric 3D landmarks (``pose_world_landmarks``); ``anchorhoi-sim keypoints``
stores, per frame, the yaw of their shoulder line about their hip line (``torso_twist_deg`` in the
keypoints' ``anchorhoi_sim.json``, :func:`~anchorhoi_sim.keypoints.detect.torso_twist`). A spine turns
the shoulders some 30-40 degrees about the hips at most; on frames where the detector folds the arms onto
the torso (shoulders on the chest, elbows and wrists on the belly, at visibility near 1: a failure the 2D
tests of :mod:`~anchorhoi_sim.keypoints.consistency` cannot see, since the folded skeleton is smooth and
its bones short), its 3D shoulder line swings round by 45-75 degrees. On frames whose twist exceeds
``limit`` degrees the neck, shoulders, elbows and wrists are dropped (confidence 0); legs and head stay.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from anchorhoi_sim.keypoints.openpose import KeypointSequence

__all__ = ["TwistCheck", "check_twist", "twist_from_metadata", "LIMIT_DEG", "ARM_POINTS"]

#: Degrees of shoulder-over-hip yaw above which the detector's upper body is taken as wrong.
LIMIT_DEG = 40.0
#: The keypoints dropped on such a frame.
ARM_POINTS = ("neck", "rshoulder", "relbow", "rwrist", "lshoulder", "lelbow", "lwrist")


@dataclass
class TwistCheck:
    """``seq``: the keypoints with the flagged frames' arms dropped; ``frames``: those frames; ``dropped``:
    keypoints set to confidence 0."""

    seq: KeypointSequence
    frames: NDArray[np.int64]
    dropped: int

    def note(self) -> str | None:
        if not len(self.frames):
            return None
        return (f"keypoint twist check: on {len(self.frames)} frame(s) the detector's 3D shoulders turn more than "
                f"{LIMIT_DEG:.0f} degrees about its hips; their arms dropped ({self.dropped} keypoints)")


def twist_from_metadata(info: dict | None, frames: int) -> NDArray[np.float64] | None:
    """``(frames,)`` degrees from the metadata's ``torso_twist_deg`` (NaN where ``null``); ``None`` when
    absent, of another length (the directory's frames were changed) or not numbers."""
    values = None if info is None else info.get("torso_twist_deg")
    if not isinstance(values, list) or len(values) != frames:
        return None
    if not all(v is None or (isinstance(v, (int, float)) and not isinstance(v, bool)) for v in values):
        return None
    out = np.array([np.nan if v is None else float(v) for v in values])
    return np.where(np.isfinite(out), out, np.nan)


def check_twist(seq: KeypointSequence, twist_deg: NDArray[np.float64], limit: float = LIMIT_DEG) -> TwistCheck:
    """``seq`` with the arms of the frames whose ``|twist_deg|`` ``(T,)`` exceeds ``limit`` dropped."""
    twist = np.asarray(twist_deg, float)
    if twist.shape != (seq.num_frames,):
        raise ValueError(f"expected ({seq.num_frames},) twist angles, got {twist.shape}")
    flagged = np.flatnonzero(np.nan_to_num(np.abs(twist), nan=0.0) > limit)
    cols = [seq.names.index(n) for n in ARM_POINTS if n in seq.names]
    conf = seq.conf.copy()
    sub = conf[np.ix_(flagged, cols)]
    dropped = int((sub > 0).sum())
    conf[np.ix_(flagged, cols)] = 0.0
    out = dataclasses.replace(seq, conf=conf, xy=np.where(conf[..., None] > 0, seq.xy, 0.0),
                              warnings=list(seq.warnings))
    return TwistCheck(out, flagged, dropped)
