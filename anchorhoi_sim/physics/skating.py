"""Foot skating, as OMOMO (Li et al., 2023, "Object Motion Guided Human Motion Synthesis") measures it,
plus a thresholded skating ratio.

**OMOMO foot sliding** (their ``compute_foot_sliding_for_smpl``), on the SMPL-X joints
``left/right_ankle`` (height threshold ``H_ankle`` = 8 cm) and ``left/right_foot`` (the toe-base
joint, ``H_toe`` = 4 cm), floor at z = 0: for every pair of consecutive frames where the joint's
height ``h`` (at the first frame) is below its threshold ``H``, add the horizontal (x-y)
displacement times ``2 - 2^(h / H)``; divide the sum by the number of frames; report millimetres;
average the four joints.

**Skating ratio**: a foot joint (``left/right_foot``) skates at frame t when it is lower than
``skate_height_m`` (5 cm) and its horizontal speed (central differences, m/s) exceeds
``skate_speed_m_s``. The ratio is the fraction of frames where any foot skates; the mean skate speed
is averaged over skating (joint, frame) samples.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

ANKLES = ("left_ankle", "right_ankle")
TOES = ("left_foot", "right_foot")

DEFINITION = (
    "OMOMO foot sliding (mm): for ankles (H=8 cm) and toe-base joints left/right_foot (H=4 cm), sum over "
    "consecutive frames with height h < H of the horizontal displacement times (2 - 2^(h/H)), divided by "
    "the number of frames, averaged over the 4 joints. Skating ratio: fraction of frames where a "
    "left/right_foot joint is below skate_height_m and moves horizontally faster than skate_speed_m_s; "
    "mean skate speed over those samples (m/s)."
)


def omomo_foot_sliding(pos: NDArray[np.float64], h_thresh: float) -> float:
    """OMOMO sliding (mm) of one joint trajectory ``(T, 3)`` (Z-up, floor at 0) with threshold ``h_thresh`` m."""
    T = len(pos)
    if T < 2:
        return 0.0
    disp = np.linalg.norm(pos[1:, :2] - pos[:-1, :2], axis=1)
    h = pos[:-1, 2]
    keep = h < h_thresh
    return float(np.sum(np.abs(disp * (2.0 - 2.0 ** (h / h_thresh)))[keep]) / T * 1000.0)


def horizontal_speed(pos: NDArray[np.float64], fps: float) -> NDArray[np.float64]:
    """(T,) m/s, central differences (one-sided at the ends)."""
    if len(pos) < 2:
        return np.zeros(len(pos))
    v = np.gradient(pos[:, :2], 1.0 / fps, axis=0)
    return np.linalg.norm(v, axis=1)


@dataclass(frozen=True)
class Skating:
    omomo_sliding_mm: float                 # average of the 4 joints
    per_joint_mm: dict[str, float]
    ratio: float                            # fraction of frames with a skating foot
    mean_speed: float                       # m/s over skating samples (0 if none)
    skating_frames: NDArray[np.bool_]       # (T,)


def foot_skating(body_pos: dict[str, NDArray[np.float64]], fps: float, *, ankle_height: float, toe_height: float,
                 skate_height: float, skate_speed: float) -> Skating:
    """Foot skating from world joint trajectories ``{name: (T, 3)}`` (names above; missing ones skipped)."""
    per = {}
    for name in ANKLES:
        if name in body_pos:
            per[name] = omomo_foot_sliding(body_pos[name], ankle_height)
    for name in TOES:
        if name in body_pos:
            per[name] = omomo_foot_sliding(body_pos[name], toe_height)
    T = len(next(iter(body_pos.values()))) if body_pos else 0
    skating = np.zeros(T, dtype=bool)
    speeds = []
    for name in TOES:
        if name not in body_pos:
            continue
        p = body_pos[name]
        s = horizontal_speed(p, fps)
        mask = (p[:, 2] < skate_height) & (s > skate_speed)
        skating |= mask
        speeds.extend(s[mask].tolist())
    return Skating(float(np.mean(list(per.values()))) if per else 0.0, per,
                   float(skating.mean()) if T else 0.0, float(np.mean(speeds)) if speeds else 0.0, skating)
