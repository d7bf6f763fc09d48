"""Conventions, decided once.

- Units: SI (metres, kilograms, seconds, radians inside; degrees only in human-facing tables).
- World: Z-up, floor at z = 0. The canonical human faces +X with its left along +Y (REP-103).
- SMPL-X / OpenGL data are Y-up (x = subject's left, y = up, z = forward). :data:`R_ZUP_FROM_YUP`
  converts at the boundary: ``p_zup = R_ZUP_FROM_YUP @ p_yup`` (forward -> +X, left -> +Y, up -> +Z).
- Quaternions: MuJoCo order ``w, x, y, z`` everywhere inside the package; exported files state theirs.
- Cameras: OpenCV pinhole (K; world-to-camera R, t; x right, y down, z forward).
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

#: Rotation taking Y-up SMPL-X coordinates to the Z-up world (a cyclic axis permutation, det = +1).
R_ZUP_FROM_YUP: NDArray[np.float64] = np.array(
    [[0.0, 0.0, 1.0],
     [1.0, 0.0, 0.0],
     [0.0, 1.0, 0.0]]
)
R_YUP_FROM_ZUP: NDArray[np.float64] = R_ZUP_FROM_YUP.T.copy()

QUAT_ORDER = "wxyz"
GRAVITY = 9.81  # m/s^2


def quat_normalize(q: ArrayLike) -> NDArray[np.float64]:
    """Unit quaternion(s) ``(..., 4)`` w,x,y,z with w >= 0."""
    q = np.asarray(q, dtype=float)
    q = q / np.linalg.norm(q, axis=-1, keepdims=True)
    return np.where(q[..., :1] < 0, -q, q)


def quat_to_mat(q: ArrayLike) -> NDArray[np.float64]:
    """Rotation matrices ``(..., 3, 3)`` from w,x,y,z quaternions ``(..., 4)``."""
    q = np.asarray(q, dtype=float)
    q = q / np.linalg.norm(q, axis=-1, keepdims=True)
    w, x, y, z = np.moveaxis(q, -1, 0)
    return np.stack(
        [
            np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)], -1),
            np.stack([2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)], -1),
            np.stack([2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)], -1),
        ],
        -2,
    )


def mat_to_quat(R: ArrayLike) -> NDArray[np.float64]:
    """w,x,y,z quaternions ``(..., 4)`` (w >= 0) from rotation matrices ``(..., 3, 3)``."""
    from scipy.spatial.transform import Rotation

    R = np.asarray(R, dtype=float)
    xyzw = Rotation.from_matrix(R.reshape(-1, 3, 3)).as_quat()
    return quat_normalize(xyzw[:, [3, 0, 1, 2]].reshape(R.shape[:-2] + (4,)))


def quat_wxyz_to_xyzw(q: ArrayLike) -> NDArray[np.float64]:
    q = np.asarray(q, dtype=float)
    return q[..., [1, 2, 3, 0]]


def quat_xyzw_to_wxyz(q: ArrayLike) -> NDArray[np.float64]:
    q = np.asarray(q, dtype=float)
    return q[..., [3, 0, 1, 2]]


def axis_angle_to_mat(rotvec: ArrayLike) -> NDArray[np.float64]:
    """Rotation matrices ``(..., 3, 3)`` from axis-angle vectors ``(..., 3)`` (radians)."""
    from scipy.spatial.transform import Rotation

    rotvec = np.asarray(rotvec, dtype=float)
    return Rotation.from_rotvec(rotvec.reshape(-1, 3)).as_matrix().reshape(rotvec.shape[:-1] + (3, 3))


def mat_to_axis_angle(R: ArrayLike) -> NDArray[np.float64]:
    """Axis-angle vectors ``(..., 3)`` (radians) from rotation matrices ``(..., 3, 3)``."""
    from scipy.spatial.transform import Rotation

    R = np.asarray(R, dtype=float)
    return Rotation.from_matrix(R.reshape(-1, 3, 3)).as_rotvec().reshape(R.shape[:-2] + (3,))


def yup_to_zup(points: ArrayLike) -> NDArray[np.float64]:
    """Convert points ``(..., 3)`` from a Y-up (SMPL-X/OpenGL) frame to the Z-up world."""
    return np.asarray(points, dtype=float) @ R_ZUP_FROM_YUP.T


def zup_to_yup(points: ArrayLike) -> NDArray[np.float64]:
    """Convert points ``(..., 3)`` from the Z-up world to a Y-up (SMPL-X/OpenGL) frame."""
    return np.asarray(points, dtype=float) @ R_YUP_FROM_ZUP.T
