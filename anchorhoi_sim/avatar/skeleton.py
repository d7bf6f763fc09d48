"""The SMPL-X kinematic tree: joint names, parents, and the mannequin's nominal rest skeleton.

Indices and names follow the official SMPL-X model files (``kintree_table``). The simulated human uses
the 22 body joints; hands are single bodies at the wrists.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

#: The 55 SMPL-X joints, in model-file order.
SMPLX_JOINT_NAMES: tuple[str, ...] = (
    "pelvis", "left_hip", "right_hip", "spine1", "left_knee", "right_knee", "spine2",
    "left_ankle", "right_ankle", "spine3", "left_foot", "right_foot", "neck", "left_collar",
    "right_collar", "head", "left_shoulder", "right_shoulder", "left_elbow", "right_elbow",
    "left_wrist", "right_wrist", "jaw", "left_eye_smplhf", "right_eye_smplhf",
    "left_index1", "left_index2", "left_index3", "left_middle1", "left_middle2", "left_middle3",
    "left_pinky1", "left_pinky2", "left_pinky3", "left_ring1", "left_ring2", "left_ring3",
    "left_thumb1", "left_thumb2", "left_thumb3",
    "right_index1", "right_index2", "right_index3", "right_middle1", "right_middle2", "right_middle3",
    "right_pinky1", "right_pinky2", "right_pinky3", "right_ring1", "right_ring2", "right_ring3",
    "right_thumb1", "right_thumb2", "right_thumb3",
)

#: Parent index of each of the 55 SMPL-X joints (-1 for the root), as in ``kintree_table[0]``.
SMPLX_PARENTS: tuple[int, ...] = (
    -1, 0, 0, 0, 1, 2, 3, 4, 5, 6, 7, 8, 9, 9, 9, 12, 13, 14, 16, 17, 18, 19, 15, 15, 15,
    20, 25, 26, 20, 28, 29, 20, 31, 32, 20, 34, 35, 20, 37, 38,
    21, 40, 41, 21, 43, 44, 21, 46, 47, 21, 49, 50, 21, 52, 53,
)

NUM_BODY_JOINTS = 22
#: The 22 body joints the simulated human is built from.
BODY_JOINT_NAMES: tuple[str, ...] = SMPLX_JOINT_NAMES[:NUM_BODY_JOINTS]
BODY_PARENTS: tuple[int, ...] = SMPLX_PARENTS[:NUM_BODY_JOINTS]

#: Nominal rest (T-pose) joint positions of the 1.75 m mannequin, metres, Z-up world, floor at z=0,
#: facing +X, left along +Y. Proportions follow the SMPL-X neutral template.
NOMINAL_HEIGHT = 1.75
NOMINAL_REST_JOINTS: dict[str, tuple[float, float, float]] = {
    "pelvis": (0.000, 0.000, 0.970),
    "left_hip": (0.000, 0.085, 0.885),
    "right_hip": (0.000, -0.085, 0.885),
    "spine1": (-0.010, 0.000, 1.075),
    "left_knee": (0.010, 0.100, 0.490),
    "right_knee": (0.010, -0.100, 0.490),
    "spine2": (-0.005, 0.000, 1.210),
    "left_ankle": (-0.030, 0.105, 0.085),
    "right_ankle": (-0.030, -0.105, 0.085),
    "spine3": (0.000, 0.000, 1.270),
    "left_foot": (0.095, 0.115, 0.025),
    "right_foot": (0.095, -0.115, 0.025),
    "neck": (-0.015, 0.000, 1.490),
    "left_collar": (-0.010, 0.070, 1.410),
    "right_collar": (-0.010, -0.070, 1.410),
    "head": (0.010, 0.000, 1.580),
    "left_shoulder": (-0.015, 0.180, 1.430),
    "right_shoulder": (-0.015, -0.180, 1.430),
    "left_elbow": (-0.025, 0.440, 1.430),
    "right_elbow": (-0.025, -0.440, 1.430),
    "left_wrist": (-0.025, 0.690, 1.430),
    "right_wrist": (-0.025, -0.690, 1.430),
}

#: Left/right mirror pairs among body joints.
MIRROR: dict[str, str] = {
    n: (n.replace("left_", "right_") if n.startswith("left_") else n.replace("right_", "left_"))
    for n in BODY_JOINT_NAMES
}


def children_of(parents: tuple[int, ...] | NDArray[np.int_]) -> list[list[int]]:
    """Child lists for a parent array."""
    kids: list[list[int]] = [[] for _ in parents]
    for j, p in enumerate(parents):
        if p >= 0:
            kids[int(p)].append(j)
    return kids


def tree_distance(parents: tuple[int, ...] | NDArray[np.int_], a: int, b: int) -> int:
    """Number of edges between joints ``a`` and ``b`` in the kinematic tree."""
    def chain(j: int) -> list[int]:
        out = [j]
        while parents[j] >= 0:
            j = int(parents[j])
            out.append(j)
        return out

    ca, cb = chain(a), chain(b)
    common = set(ca) & set(cb)
    da = next(i for i, j in enumerate(ca) if j in common)
    db = next(i for i, j in enumerate(cb) if j in common)
    return da + db


def nominal_rest_joints(height: float = NOMINAL_HEIGHT) -> NDArray[np.float64]:
    """``(22, 3)`` rest joint positions for a mannequin of ``height`` metres (uniform scaling)."""
    s = height / NOMINAL_HEIGHT
    return np.array([NOMINAL_REST_JOINTS[n] for n in BODY_JOINT_NAMES], dtype=float) * s
