"""Rigid grip: while one hand alone holds the object, the object keeps its orientation in that hand.

One contact pair pins a point of the object to the hand but leaves it free to spin about that point;
nothing in body keypoints observes the spin (a box pushed along the floor by one hand turns with the
hand). A grip, once taken, is rigid: with ``R_ref`` the object's rotation in the hand frame when the
grip was taken (``R_hand^T R_object``), the residual of a frame is the rotation vector (rad)::

    r = sqrt(lambda_grip) * log(R_object R_ref^T R_hand^T)          (world frame, zero when rigid)

Its Jacobian w.r.t. the tangent increment uses the world angular Jacobians ``J_o``, ``J_h`` of the two
bodies (``mj_jac``) and the inverse Jacobians of SO(3)'s exponential map at ``phi = r / sqrt(lambda)``::

    d r / d dq = sqrt(lambda) (J_l^{-1}(phi) J_o - J_r^{-1}(phi) J_h),   J_r^{-1}(phi) = J_l^{-1}(-phi)
"""

from __future__ import annotations

import mujoco
import numpy as np
from numpy.typing import NDArray


def skew(v: NDArray[np.float64]) -> NDArray[np.float64]:
    """``[v]_x`` ``(3, 3)`` of ``v`` ``(3,)``."""
    return np.array([[0.0, -v[2], v[1]], [v[2], 0.0, -v[0]], [-v[1], v[0], 0.0]])


def so3_log(R: NDArray[np.float64]) -> NDArray[np.float64]:
    """Rotation vector ``(3,)`` (rad, angle in [0, pi]) of the rotation matrix ``R`` ``(3, 3)``."""
    quat = np.zeros(4)
    mujoco.mju_mat2Quat(quat, np.ascontiguousarray(R).reshape(9))
    if quat[0] < 0:
        quat = -quat
    s = float(np.linalg.norm(quat[1:]))
    if s < 1e-12:
        return 2.0 * quat[1:]
    return (2.0 * np.arctan2(s, quat[0]) / s) * quat[1:]


def left_jacobian_inverse(phi: NDArray[np.float64]) -> NDArray[np.float64]:
    """``J_l^{-1}(phi)`` ``(3, 3)``: ``log(exp([d]_x) exp([phi]_x)) = phi + J_l^{-1}(phi) d + O(d^2)``."""
    theta = float(np.linalg.norm(phi))
    W = skew(phi)
    if theta < 1e-6:
        c = 1.0 / 12.0
    else:
        c = 1.0 / theta ** 2 - (1.0 + np.cos(theta)) / (2.0 * theta * np.sin(theta))
    return np.eye(3) - 0.5 * W + c * (W @ W)


def relative_rotation(data: mujoco.MjData, hand: int, obj: int) -> NDArray[np.float64]:
    """``R_hand^T R_object`` ``(3, 3)`` of the current kinematics in ``data``."""
    return data.xmat[hand].reshape(3, 3).T @ data.xmat[obj].reshape(3, 3)


def grip_rows(model: mujoco.MjModel, data: mujoco.MjData, hand: int, obj: int, R_ref: NDArray[np.float64],
              scale: float, jac: bool) -> tuple[NDArray[np.float64], NDArray[np.float64] | None]:
    """Rigid-grip residual ``(3,)`` of one frame and its Jacobian ``(3, nv)`` (module docstring).

    ``data`` holds the frame's kinematics and ``mj_comPos``; ``scale = sqrt(lambda_grip)``.
    """
    R_err = data.xmat[obj].reshape(3, 3) @ R_ref.T @ data.xmat[hand].reshape(3, 3).T
    phi = so3_log(R_err)
    r = scale * phi
    if not jac:
        return r, None
    Jo, Jh = np.zeros((3, model.nv)), np.zeros((3, model.nv))
    mujoco.mj_jacBody(model, data, None, Jo, obj)
    mujoco.mj_jacBody(model, data, None, Jh, hand)
    return r, scale * (left_jacobian_inverse(phi) @ Jo - left_jacobian_inverse(-phi) @ Jh)
