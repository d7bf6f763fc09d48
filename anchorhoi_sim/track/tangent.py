"""Tangent-space differences of configurations: ``diff = mj_differentiatePos`` and its Jacobians.

``v = diff(qa, qb)`` has Jacobians -I / +I on linear dofs (hinges, positions) and ``mjd_subQuat``
blocks on free-joint rotations.
"""

from __future__ import annotations

import mujoco
import numpy as np
from numpy.typing import NDArray

from anchorhoi_sim.track.problem import Layout


def diff_jacobians(model: mujoco.MjModel, layout: Layout, qa: NDArray[np.float64], qb: NDArray[np.float64]
                   ) -> tuple[NDArray[np.float64], list[tuple[NDArray[np.int_], NDArray[np.float64], NDArray[np.float64]]]]:
    """``v = diff(qa, qb)`` ``(nv,)`` and, per free-joint rotation, ``(dofs, dv/d dq_a, dv/d dq_b)`` (3x3).

    Linear dofs have ``dv/d dq_a = -1`` and ``dv/d dq_b = +1``.
    """
    v = np.empty(model.nv)
    mujoco.mj_differentiatePos(model, v, 1.0, qa, qb)
    blocks = []
    for dofs in layout.rot_dofs:
        adr = quat_address(model, dofs)
        Db_, Da_ = np.zeros((3, 3)), np.zeros((3, 3))
        # diff uses mju_subQuat(v, qb, qa): derivative w.r.t. its first argument is d/d qb.
        mujoco.mjd_subQuat(qb[adr:adr + 4], qa[adr:adr + 4], Db_, Da_)
        blocks.append((dofs, Da_, Db_))
    return v, blocks


def quat_address(model: mujoco.MjModel, dofs: NDArray[np.int_]) -> int:
    """qpos address of the quaternion of the ball or free joint whose 3 rotation ``dofs`` are given."""
    jnt = int(model.dof_jntid[dofs[0]])
    return int(model.jnt_qposadr[jnt]) + (3 if model.jnt_type[jnt] == mujoco.mjtJoint.mjJNT_FREE else 0)


def diff_matrices(layout: Layout, blocks) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    nv = layout.nv
    A, B = -np.eye(nv), np.eye(nv)
    for dofs, Da, Db in blocks:
        A[np.ix_(dofs, dofs)] = Da
        B[np.ix_(dofs, dofs)] = Db
    return A, B

def interval_differences(model: mujoco.MjModel, layout: Layout, qpos: NDArray[np.float64]
                         ) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
    """``v_t = diff(q_t, q_{t+1})`` ``(T-1, nv)`` and, per free-joint rotation R, ``dv_t / dq_t`` and
    ``dv_t / dq_{t+1}`` ``(T-1, R, 3, 3)`` (as :func:`diff_jacobians`, for every interval)."""
    T = len(qpos)
    adrs = [quat_address(model, dofs) for dofs in layout.rot_dofs]
    V = np.empty((T - 1, model.nv))
    A = np.zeros((T - 1, len(adrs), 3, 3))
    B = np.zeros((T - 1, len(adrs), 3, 3))
    for t in range(T - 1):
        qa, qb = qpos[t], qpos[t + 1]
        mujoco.mj_differentiatePos(model, V[t], 1.0, qa, qb)
        for k, adr in enumerate(adrs):
            mujoco.mjd_subQuat(qb[adr:adr + 4], qa[adr:adr + 4], B[t, k], A[t, k])
    return V, A, B


def linear_qpos_index(model: mujoco.MjModel, dofs: NDArray[np.int_]) -> NDArray[np.int_]:
    """qpos index of each linear dof (hinge, slide, free-joint position component)."""
    out = np.empty(len(dofs), dtype=int)
    for k, dof in enumerate(dofs):
        j = int(model.dof_jntid[dof])
        out[k] = int(model.jnt_qposadr[j]) + (int(dof) - int(model.jnt_dofadr[j]))
    return out



def root_linear_dofs(model: mujoco.MjModel, layout: Layout) -> NDArray[np.int_]:
    """The 3 translation dofs of the human root free joint (empty if the human has no free root)."""
    for j in range(model.njnt):
        if model.jnt_type[j] == mujoco.mjtJoint.mjJNT_FREE and model.jnt_bodyid[j] != layout.object_body:
            a = int(model.jnt_dofadr[j])
            return np.arange(a, a + 3)
    return np.zeros(0, int)

