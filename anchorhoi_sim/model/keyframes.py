"""Keyframe controls: the actuator setpoints that belong with a keyframe's ``qpos``.

The human's actuators are position servos on its hinges. A key written without ``ctrl`` resets
every setpoint to 0, so stepping from it pulls each joint to its rest angle and the pose collapses.
Every key the project writes therefore carries ``ctrl`` = the key's actuated joint angles (each
clipped to its actuator's ``ctrlrange``): reset to the key, step, and the servos hold its pose.
"""

from __future__ import annotations

import mujoco
import numpy as np
from numpy.typing import ArrayLike, NDArray

_SCALAR_JOINTS = (int(mujoco.mjtJoint.mjJNT_HINGE), int(mujoco.mjtJoint.mjJNT_SLIDE))


def actuator_targets(model: mujoco.MjModel, qpos: ArrayLike) -> NDArray[np.float64]:
    """``ctrl`` ``(..., nu)`` holding ``qpos`` ``(..., nq)``: each joint actuator's joint angle (rad) or
    position (m), clipped to its ``ctrlrange`` when ctrl-limited; 0 for other actuators."""
    q = np.asarray(qpos, dtype=float)
    if q.shape[-1] != model.nq:
        raise ValueError(f"qpos has {q.shape[-1]} values, the model has nq = {model.nq}")
    ctrl = np.zeros(q.shape[:-1] + (model.nu,))
    for a in range(model.nu):
        j = int(model.actuator_trnid[a, 0])
        if int(model.actuator_trntype[a]) != int(mujoco.mjtTrn.mjTRN_JOINT) or int(model.jnt_type[j]) not in _SCALAR_JOINTS:
            continue
        value = q[..., model.jnt_qposadr[j]]
        if model.actuator_ctrllimited[a]:
            value = np.clip(value, *model.actuator_ctrlrange[a])
        ctrl[..., a] = value
    return ctrl


def format_vector(v: ArrayLike, digits: int = 9) -> str:
    """Space-separated numbers with ``digits`` significant digits (MJCF attribute text)."""
    return " ".join(f"{x:.{digits}g}" for x in np.asarray(v, dtype=float).reshape(-1))


def hold_drift(model: mujoco.MjModel, key: int, seconds: float = 2.0) -> NDArray[np.float64]:
    """``(nbody,)`` m: how far each body's origin moves when the model is reset to keyframe ``key``
    (its qpos, qvel and ctrl) and stepped for ``seconds``; 0 for the world body."""
    data = mujoco.MjData(model)
    mujoco.mj_resetDataKeyframe(model, data, key)
    mujoco.mj_forward(model, data)
    start = data.xpos.copy()
    for _ in range(int(round(seconds / model.opt.timestep))):
        mujoco.mj_step(model, data)
    return np.linalg.norm(data.xpos - start, axis=1)
