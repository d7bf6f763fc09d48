"""Keyframe controls: the actuator setpoints that belong with a keyframe's ``qpos``.

The human's actuators are position servos on its hinges. A key written without ``ctrl`` resets
every setpoint to 0, so stepping from it pulls each joint to its rest angle and the pose collapses.
Every key the project writes carries a ``ctrl``, from :func:`holding_ctrl`:

* :func:`actuator_targets`, the fallback: the key's actuated joint angles (each clipped to its ``ctrlrange``). A
  servo only pushes when its joint is off target, so under gravity the pose sags until the error
  carries the load: centimetres at the hands and head of a seated human, whose upper body then
  sways on its spine servos.
* :func:`holding_ctrl`: the setpoints of the static equilibrium at the key. The key's hinges are
  locked (a stiff joint equality per actuated hinge) and the now rigid human settles onto the
  floor and the object, so the contact forces, friction included, are the forward solver's own;
  the locks' torques are then what the servos must supply at the key, and ``ctrl = q + tau / kp``
  (for the affine position servos; other actuators keep their targets). A key whose locked pose
  does not come to rest (mid-step, airborne) keeps its targets. Gravity compensation alone
  (``tau = qfrc_bias``) over-compensates: the seat and the floor carry much of the load.
* :func:`static_equilibria`: the same settle, returning also where the free bodies (the human's
  root, the object) came to rest. A tracked pose may float millimetres above a seat, and the settle
  drops it there; a key written at that rest (hinges as given, qvel 0) holds from its first step.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import mujoco
import numpy as np
from numpy.typing import ArrayLike, NDArray

from anchorhoi_sim.progress import progress_bar

#: s: how long the locked human settles onto its contacts before the locks' torques are read.
SETTLE_SECONDS = 0.5
#: MuJoCo solref (time constant s, damping ratio) of the hinge locks: stiff, critically damped.
LOCK_SOLREF = (0.004, 1.0)
#: m/s, rad/s: the locked human is at rest (supported) when no root velocity component exceeds this.
REST_SPEED = 0.02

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


def _locked_model(model_xml: Path) -> tuple[mujoco.MjModel, int]:
    """The model of ``model_xml`` without keys, plus a joint equality (``eq_data[e, 0]`` = the locked
    angle) on each joint-actuated hinge or slide, in actuator order; and the first lock's index."""
    spec = mujoco.MjSpec.from_file(str(model_xml))
    for key in list(spec.keys):
        spec.delete(key)
    first = len(spec.equalities)
    scalar = (mujoco.mjtJoint.mjJNT_HINGE, mujoco.mjtJoint.mjJNT_SLIDE)
    for act in spec.actuators:
        joint = spec.joint(act.target) if act.trntype == mujoco.mjtTrn.mjTRN_JOINT else None
        if joint is not None and joint.type in scalar:
            spec.add_equality(type=mujoco.mjtEq.mjEQ_JOINT, name1=joint.name, data=np.zeros(12),
                              solref=list(LOCK_SOLREF))
    return spec.compile(), first


@dataclass(frozen=True)
class Equilibria:
    """The static equilibria of a sequence of poses (:func:`static_equilibria`).

    ``ctrl`` ``(T, nu)``: the holding setpoints; ``qpos`` ``(T, nq)``: each pose with its free joints
    (the human's root, the object) where the locked model came to rest, its hinges as given;
    ``at_rest`` ``(T,)``: whether it came to rest (otherwise ``ctrl`` is the targets and ``qpos`` the
    pose as given); ``shift`` ``(T,)`` m: the largest free-body origin displacement of the settle."""

    ctrl: NDArray[np.float64]
    qpos: NDArray[np.float64]
    at_rest: NDArray[np.bool_]
    shift: NDArray[np.float64]


def holding_ctrl(model_xml: str | Path, qpos: ArrayLike, progress: bool = False) -> NDArray[np.float64]:
    """``ctrl`` ``(T, nu)`` under which each pose of ``qpos`` ``(T, nq)`` is a static equilibrium of the
    model in ``model_xml`` (see the module docstring); each key costs :data:`SETTLE_SECONDS` of simulation."""
    return static_equilibria(model_xml, qpos, progress).ctrl


def static_equilibria(model_xml: str | Path, qpos: ArrayLike, progress: bool = False) -> Equilibria:
    """Settle each pose of ``qpos`` ``(T, nq)`` with its hinges locked in the model of ``model_xml``: the
    holding ``ctrl`` and where the free bodies came to rest (see the module docstring and
    :class:`Equilibria`); each pose costs :data:`SETTLE_SECONDS` of simulation."""
    q_all = np.atleast_2d(np.asarray(qpos, dtype=float))
    locked, first = _locked_model(Path(model_xml))
    targets = actuator_targets(locked, q_all)
    at_rest = np.zeros(q_all.shape[0], dtype=bool)
    shift = np.zeros(q_all.shape[0])
    if q_all.shape[0] == 0:
        return Equilibria(targets, q_all.copy(), at_rest, shift)
    free = [j for j in range(locked.njnt) if int(locked.jnt_type[j]) == int(mujoco.mjtJoint.mjJNT_FREE)]
    free_adr = [int(locked.jnt_qposadr[j]) for j in free]
    free_q = [i for a in free_adr for i in range(a, a + 7)]
    root_dofs = [d for j in free for d in range(locked.jnt_dofadr[j], locked.jnt_dofadr[j] + 6)]
    act = [a for a in range(locked.nu)
           if int(locked.actuator_trntype[a]) == int(mujoco.mjtTrn.mjTRN_JOINT)
           and int(locked.jnt_type[locked.actuator_trnid[a, 0]]) in _SCALAR_JOINTS]
    servo = [i for i, a in enumerate(act)                   # force = gain * ctrl + b0 + b1 * length
             if int(locked.actuator_gaintype[a]) == int(mujoco.mjtGain.mjGAIN_FIXED)
             and int(locked.actuator_biastype[a]) == int(mujoco.mjtBias.mjBIAS_AFFINE)
             and locked.actuator_gainprm[a, 0] > 0]
    joints = locked.actuator_trnid[act, 0]
    qadr, dadr = locked.jnt_qposadr[joints], locked.jnt_dofadr[joints]
    gear = locked.actuator_gear[act, 0]
    steps = int(round(SETTLE_SECONDS / locked.opt.timestep))
    data = mujoco.MjData(locked)
    lock_force = np.zeros(locked.nv)
    out, rest_q = targets.copy(), q_all.copy()
    for t in progress_bar(range(q_all.shape[0]), desc="keyframe ctrl", unit="key", enabled=progress):
        mujoco.mj_resetData(locked, data)
        data.qpos[:] = q_all[t]
        data.ctrl[:] = targets[t]
        locked.eq_data[first:first + len(act), 0] = q_all[t, qadr]
        mujoco.mj_step(locked, data, steps)
        mujoco.mj_forward(locked, data)
        if not np.all(np.isfinite(data.qvel)) or (root_dofs and np.abs(data.qvel[root_dofs]).max() > REST_SPEED):
            continue
        at_rest[t] = True
        rest_q[t, free_q] = data.qpos[free_q]
        if free_adr:
            shift[t] = max(float(np.linalg.norm(data.qpos[a:a + 3] - q_all[t, a:a + 3])) for a in free_adr)
        lock_rows = (data.efc_type == int(mujoco.mjtConstraint.mjCNSTR_EQUALITY)) & (data.efc_id >= first)
        f = np.where(lock_rows, data.efc_force, 0.0)
        mujoco.mj_mulJacTVec(locked, data, lock_force, f)
        tau = (lock_force + data.qfrc_actuator)[dadr] / gear        # actuator force at the key, N m or N
        for i in servo:
            a = act[i]
            bias = locked.actuator_biasprm[a, 0] + locked.actuator_biasprm[a, 1] * gear[i] * q_all[t, qadr[i]]
            value = (tau[i] - bias) / locked.actuator_gainprm[a, 0]
            if locked.actuator_ctrllimited[a]:
                value = np.clip(value, *locked.actuator_ctrlrange[a])
            out[t, a] = value
    return Equilibria(out, rest_q, at_rest, shift)


def format_vector(v: ArrayLike, digits: int = 9) -> str:
    """Space-separated numbers with ``digits`` significant digits (MJCF attribute text)."""
    return " ".join(f"{x:.{digits}g}" for x in np.asarray(v, dtype=float).reshape(-1))


def _held(model: mujoco.MjModel, key: int, seconds: float) -> tuple[mujoco.MjData, NDArray[np.float64],
                                                                    NDArray[np.float64]]:
    """Reset to keyframe ``key`` (qpos, qvel, ctrl), step ``seconds``: the data and the start body and
    site positions."""
    data = mujoco.MjData(model)
    mujoco.mj_resetDataKeyframe(model, data, key)
    mujoco.mj_forward(model, data)
    start, start_sites = data.xpos.copy(), data.site_xpos.copy()
    mujoco.mj_step(model, data, int(round(seconds / model.opt.timestep)))
    mujoco.mj_kinematics(model, data)
    return data, start, start_sites


def hold_drift(model: mujoco.MjModel, key: int, seconds: float = 2.0) -> NDArray[np.float64]:
    """``(nbody,)`` m: how far each body's origin moves when the model is reset to keyframe ``key``
    (its qpos, qvel and ctrl) and stepped for ``seconds``; 0 for the world body."""
    data, start, _ = _held(model, key, seconds)
    return np.linalg.norm(data.xpos - start, axis=1)


def hold_drift_all(model: mujoco.MjModel, key: int, seconds: float = 2.0) -> tuple[NDArray[np.float64],
                                                                                 NDArray[np.float64]]:
    """``(nbody,), (nsite,)`` m: :func:`hold_drift` of every body origin and of every site (the
    keypoint and contact sites reach the hands, feet and face, beyond the body origins)."""
    data, start, start_sites = _held(model, key, seconds)
    return np.linalg.norm(data.xpos - start, axis=1), np.linalg.norm(data.site_xpos - start_sites, axis=1)
