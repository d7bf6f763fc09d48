"""Image evidence of a grip: how far a hand's keypoint lies from the object's outline in the image.

A single view leaves the depth of the body and of the object each uncertain by centimetres to
decimetres, so a hand and the object it holds can be 10-20 cm apart in a contact-free 3D fit. In the
image there is no depth to get wrong: a hand that holds the object has its wrist keypoint on the
object's outline or within a hand's length of it (the fingers hold the object, not the wrist joint),
and a hand that has let go soon lies well outside. The gap is measured from the keypoint to the
object's convex outline (the mask's, or the object's own projection where it rests), in pixels, and
compared with the hand's reach projected at the object's depth.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from anchorhoi_sim.track.settings import LabelSettings
from anchorhoi_sim.track.silhouette import batched_sdf, polygon_edges

#: m: how far past its wrist joint a hand holds an object (palm and fingers; settings: ``hand_reach``).
HAND_REACH = LabelSettings.hand_reach
#: keypoints below this confidence say nothing about the hand.
MIN_CONFIDENCE = 0.2
#: OpenPose keypoint of each grasping body.
GRASP_KEYPOINT = {"left_wrist": "lwrist", "right_wrist": "rwrist", "left_elbow": "lelbow", "right_elbow": "relbow"}


def keypoint_gaps(kp_xy: NDArray[np.float64], kp_conf: NDArray[np.float64], keypoint_names: tuple[str, ...],
                  groups: tuple[str, ...], polygons) -> NDArray[np.float64]:
    """``(T, C)`` px: signed distance of each grasping group's keypoint to frame t's object outline
    (negative inside; NaN where the group has no keypoint, the keypoint is not seen, or the frame has
    no outline). ``kp_xy`` ``(T, K, 2)``, ``kp_conf`` ``(T, K)``, ``polygons``: ``T`` convex outlines or None."""
    T, C = len(kp_xy), len(groups)
    out = np.full((T, C), np.nan)
    have = np.array([p is not None for p in polygons[:T]], bool)
    if not have.any():
        return out
    edges = polygon_edges(list(polygons[:T]))         # frames without an outline: placeholder edges
    for c, g in enumerate(groups):
        kp = GRASP_KEYPOINT.get(g)
        if kp not in keypoint_names:
            continue
        k = keypoint_names.index(kp)
        d, _ = batched_sdf(edges, kp_xy[:, k][:, None, :])
        out[:, c] = np.where(have & (kp_conf[:, k] >= MIN_CONFIDENCE), d[:, 0], np.nan)
    return out


def reach_pixels(K: NDArray[np.float64], R: NDArray[np.float64], t: NDArray[np.float64],
                 object_pos: NDArray[np.float64], reach: float = HAND_REACH) -> NDArray[np.float64]:
    """``(T,)`` px: a hand's reach ``reach`` (m) seen at the depth of the object positions ``(T, 3)``."""
    z = (object_pos @ np.asarray(R).T + t)[:, 2]
    return float(K[0, 0]) * reach / np.maximum(z, 0.1)


def grip_score(gaps: NDArray[np.float64], reach_px: NDArray[np.float64]) -> NDArray[np.float64]:
    """``(T, C)`` in [-1, 1]: -1 for a keypoint well within reach of the outline (holding is likely),
    +1 for one well beyond it (let go), 0 where nothing is seen; linear over half a reach either side."""
    s = (gaps - reach_px[:, None]) / (0.5 * reach_px[:, None])
    return np.where(np.isfinite(s), np.clip(s, -1.0, 1.0), 0.0)


def static_outlines(points: NDArray[np.float64], pos: NDArray[np.float64], Rm: NDArray[np.float64],
                    K: NDArray[np.float64], R: NDArray[np.float64], t: NDArray[np.float64], frames: int):
    """``frames`` copies of the convex outline ``(N, 2)`` px of the object ``points`` (body frame) at one
    pose (position ``(3,)``, rotation ``(3, 3)``): the object's image while it rests."""
    import cv2

    from anchorhoi_sim.track.silhouette import positive_area

    xc = (points @ Rm.T + pos) @ np.asarray(R).T + t
    u = xc[:, :2] / xc[:, 2:] @ K[:2, :2].T + K[:2, 2]
    hull = positive_area(cv2.convexHull(u.astype(np.float32)).reshape(-1, 2).astype(float))
    return (hull,) * frames
