"""MediaPipe Pose / Hands landmarks -> OpenPose keypoints (COCO-18, BODY_25, 21-point hands).

MediaPipe Pose gives 33 landmarks (normalised image coordinates, a visibility in [0, 1]); OpenPose's
formats name 18 or 25 of them, two of which MediaPipe does not have:

* ``neck`` is the midpoint of the shoulders and ``midhip`` the midpoint of the hips (how OpenPose's
  COCO/BODY_25 models place them), with the smaller of the two visibilities as confidence;
* BODY_25's small toes have no MediaPipe landmark and are missing (confidence 0); its big toes are
  MediaPipe's ``foot_index``.

Left and right are the person's own in both (not the image's). Hands: MediaPipe Hands' 21 landmarks are
in OpenPose's hand order already (wrist, then thumb, index, middle, ring, pinky from base to tip).
Pixel coordinates follow OpenCV (origin at the centre of the top-left pixel): ``u = x * width - 0.5``.
Points outside the image (``-0.5 <= u <= width - 0.5``, same for ``v``) get confidence 0.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from anchorhoi_sim.keypoints.mapping import keypoint_names

__all__ = ["MEDIAPIPE_POSE", "to_openpose", "hand_to_openpose", "to_pixels", "HAND_POINTS"]

#: MediaPipe Pose's 33 landmark names, in its order.
MEDIAPIPE_POSE: tuple[str, ...] = (
    "nose", "left_eye_inner", "left_eye", "left_eye_outer", "right_eye_inner", "right_eye", "right_eye_outer",
    "left_ear", "right_ear", "mouth_left", "mouth_right", "left_shoulder", "right_shoulder", "left_elbow",
    "right_elbow", "left_wrist", "right_wrist", "left_pinky", "right_pinky", "left_index", "right_index",
    "left_thumb", "right_thumb", "left_hip", "right_hip", "left_knee", "right_knee", "left_ankle", "right_ankle",
    "left_heel", "right_heel", "left_foot_index", "right_foot_index",
)
#: Points of an OpenPose hand.
HAND_POINTS = 21

#: OpenPose keypoint -> the MediaPipe landmarks it is the mean of (empty: MediaPipe has no such point).
_SOURCES: dict[str, tuple[str, ...]] = {
    "nose": ("nose",), "neck": ("left_shoulder", "right_shoulder"),
    "rshoulder": ("right_shoulder",), "relbow": ("right_elbow",), "rwrist": ("right_wrist",),
    "lshoulder": ("left_shoulder",), "lelbow": ("left_elbow",), "lwrist": ("left_wrist",),
    "midhip": ("left_hip", "right_hip"),
    "rhip": ("right_hip",), "rknee": ("right_knee",), "rankle": ("right_ankle",),
    "lhip": ("left_hip",), "lknee": ("left_knee",), "lankle": ("left_ankle",),
    "reye": ("right_eye",), "leye": ("left_eye",), "rear": ("right_ear",), "lear": ("left_ear",),
    "lbigtoe": ("left_foot_index",), "lsmalltoe": (), "lheel": ("left_heel",),
    "rbigtoe": ("right_foot_index",), "rsmalltoe": (), "rheel": ("right_heel",),
}


def to_pixels(xy_norm: NDArray[np.float64], width: int, height: int) -> NDArray[np.float64]:
    """``(..., 2)`` normalised MediaPipe coordinates -> OpenCV pixels."""
    return np.asarray(xy_norm, float) * np.array([width, height], float) - 0.5


def _inside(uv: NDArray[np.float64], width: int, height: int) -> NDArray[np.bool_]:
    return ((uv[..., 0] >= -0.5) & (uv[..., 0] <= width - 0.5) & (uv[..., 1] >= -0.5) & (uv[..., 1] <= height - 0.5)
            & np.isfinite(uv).all(axis=-1))


def to_openpose(landmarks: NDArray[np.float64], width: int, height: int, fmt: str = "COCO18"
                ) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """OpenPose keypoints of one person from MediaPipe Pose landmarks.

    Args:
        landmarks: ``(33, 3)`` normalised ``x, y`` and ``visibility`` in MediaPipe's order.
        width, height: image size (pixels).
        fmt: ``"COCO18"`` or ``"BODY25"``.

    Returns:
        ``xy`` ``(K, 2)`` pixels (0 where missing) and ``conf`` ``(K,)`` in ``[0, 1]``.
    """
    lm = np.asarray(landmarks, float)
    if lm.shape != (len(MEDIAPIPE_POSE), 3):
        raise ValueError(f"expected ({len(MEDIAPIPE_POSE)}, 3) landmarks, got {lm.shape}")
    uv = to_pixels(lm[:, :2], width, height)
    vis = np.clip(np.nan_to_num(lm[:, 2], nan=0.0), 0.0, 1.0)
    vis = np.where(_inside(uv, width, height), vis, 0.0)
    index = {n: i for i, n in enumerate(MEDIAPIPE_POSE)}
    names = keypoint_names(fmt)
    xy = np.zeros((len(names), 2))
    conf = np.zeros(len(names))
    for k, name in enumerate(names):
        src = [index[s] for s in _SOURCES[name]]
        if not src:
            continue
        c = float(vis[src].min())
        if c > 0:
            xy[k] = uv[src].mean(axis=0)
            conf[k] = c
    return xy, conf


def hand_to_openpose(landmarks: NDArray[np.float64], score: float, width: int, height: int
                     ) -> NDArray[np.float64]:
    """``(21, 3)`` OpenPose hand keypoints ``u, v, c`` from MediaPipe Hands' ``(21, 2)`` normalised
    landmarks and the hand's detection score ``score`` (MediaPipe gives no per-point confidence);
    points outside the image are ``0, 0, 0``."""
    uv = to_pixels(np.asarray(landmarks, float)[:, :2], width, height)
    ok = _inside(uv, width, height)
    out = np.zeros((HAND_POINTS, 3))
    c = float(np.clip(score, 0.0, 1.0))
    out[ok, :2] = uv[ok]
    out[ok, 2] = c
    return out
