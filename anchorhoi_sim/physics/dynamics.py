"""Dynamics check: finite-difference velocities/accelerations and the residual ("ghost") wrenches.

Velocities and accelerations come from finite differences of qpos with ``mj_differentiatePos``
(central for velocities, second-order one-sided at the ends; differences of the half-step velocities
for accelerations, whose end frames copy their neighbours). ``mj_inverse`` with constraints disabled gives the generalised force the
motion needs, ``qfrc_inverse`` (gravity, inertia and Coriolis terms; the hinges are actuated).
Neither the human root (free joint) nor the object has an actuator, so their 6 rows each must be
supplied by contact forces. We explain them with the best non-negative combination of friction-pyramid
forces (Coulomb ``mu``, 4 edges) at the support points of the frame:

* human skin vertices within ``support_distance`` of the floor (normal +z),
* object vertices within ``support_distance`` of the floor,
* human skin vertices within ``support_distance`` of the object (force on the object along its inward
  normal, the opposite force on the human body),

solved as bounded least squares (``scipy.optimize.lsq_linear``) on rows scaled by ``m g`` (forces) and
``m g * 1 m`` (torques) of the human and of the object. What remains is the residual: its root
force norm over ``m_human g`` is the fraction of body weight no contact can explain (0 for a
physically consistent motion), and likewise for the object.
"""

from __future__ import annotations

from dataclasses import dataclass

import mujoco
import numpy as np
from numpy.typing import NDArray
from scipy.optimize import lsq_linear
from anchorhoi_sim.progress import progress_bar

from anchorhoi_sim.conventions import GRAVITY
from anchorhoi_sim.physics.penetration import HumanObjectDistances
from anchorhoi_sim.physics.surfaces import HumanSurface, Piece, Trajectory, to_world

#: Support points kept per frame and kind (farthest point subsampling).
MAX_FLOOR_POINTS = 16
MAX_OBJECT_FLOOR_POINTS = 8
MAX_HUMAN_OBJECT_POINTS = 24


def finite_differences(model: mujoco.MjModel, qpos: NDArray[np.float64], fps: float
                       ) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
    """Velocities ``(T, nv)``, accelerations ``(T, nv)`` and half-step velocities ``(T-1, nv)``."""
    T, dt = len(qpos), 1.0 / fps
    half = np.zeros((max(T - 1, 0), model.nv))
    for t in range(T - 1):
        mujoco.mj_differentiatePos(model, half[t], dt, qpos[t], qpos[t + 1])
    qvel = np.zeros((T, model.nv))
    qacc = np.zeros((T, model.nv))
    if T == 2:
        qvel[0] = qvel[1] = half[0]
    elif T >= 3:   # second-order one-sided differences at the ends
        qvel[0] = 1.5 * half[0] - 0.5 * half[1]
        qvel[-1] = 1.5 * half[-1] - 0.5 * half[-2]
        for t in range(1, T - 1):
            mujoco.mj_differentiatePos(model, qvel[t], 2 * dt, qpos[t - 1], qpos[t + 1])
    if T >= 3:
        qacc[1:-1] = (half[1:] - half[:-1]) / dt
        qacc[0], qacc[-1] = qacc[1], qacc[-2]
    return qvel, qacc, half


def accelerations(positions: NDArray[np.float64], fps: float) -> NDArray[np.float64]:
    """Second differences of positions ``(T, ..., 3)`` -> acceleration norms ``(T-2, ...)`` m/s^2."""
    if len(positions) < 3:
        return np.zeros((0,) + positions.shape[1:-1])
    a = (positions[2:] - 2 * positions[1:-1] + positions[:-2]) * fps * fps
    return np.linalg.norm(a, axis=-1)


def free_dofs(model: mujoco.MjModel, body: int) -> NDArray[np.int_]:
    """The 6 dof indices of ``body``'s free joint (empty when its first joint is not free, or it has none)."""
    j = int(model.body_jntadr[body])
    if j < 0 or model.jnt_type[j] != mujoco.mjtJoint.mjJNT_FREE:
        return np.zeros(0, np.int64)
    a = int(model.jnt_dofadr[j])
    return np.arange(a, a + 6)


def _fps_subsample(points: NDArray[np.float64], k: int) -> NDArray[np.int_]:
    """Indices of a farthest point subsample of ``points`` (N, 3) of size <= k (deterministic)."""
    n = len(points)
    if n <= k:
        return np.arange(n)
    chosen = [int(np.argmin(points[:, 2]))]
    d = np.linalg.norm(points - points[chosen[0]], axis=1)
    for _ in range(k - 1):
        i = int(np.argmax(d))
        chosen.append(i)
        d = np.minimum(d, np.linalg.norm(points - points[i], axis=1))
    return np.array(chosen)


def _cross(u, v) -> tuple[float, float, float]:
    """``u x v`` of two 3-vectors as floats (``np.cross`` costs ~40x more on one pair)."""
    return (u[1] * v[2] - u[2] * v[1], u[2] * v[0] - u[0] * v[2], u[0] * v[1] - u[1] * v[0])


def _pyramid(normal: NDArray[np.float64], mu: float) -> NDArray[np.float64]:
    """(4, 3) edges of the linearised friction cone around unit ``normal``."""
    n = [float(x) for x in normal]
    a = (1.0, 0.0, 0.0) if abs(n[0]) < 0.9 else (0.0, 1.0, 0.0)
    t1 = np.array(_cross(n, a))
    t1 /= np.linalg.norm(t1)
    t2 = np.array(_cross(n, t1))
    normal = np.asarray(normal, dtype=float)
    return np.stack([normal + mu * t1, normal - mu * t1, normal + mu * t2, normal - mu * t2])


@dataclass(frozen=True)
class Residuals:
    """Per-frame residual wrenches after the best contact explanation."""

    root_force: NDArray[np.float64]          # (T,) N, human root residual force
    root_torque: NDArray[np.float64]         # (T,) N m
    object_force: NDArray[np.float64]        # (T,) N
    object_torque: NDArray[np.float64]       # (T,) N m
    root_force_required: NDArray[np.float64] # (T,) N, root force needed before any contact (inverse dynamics)
    human_weight: float                      # N, m_human g
    object_weight: float                     # N
    support_points: NDArray[np.int_]         # (T, 3) floor / object-floor / human-object points used

    @property
    def root_force_frac(self) -> NDArray[np.float64]:
        return self.root_force / self.human_weight

    @property
    def object_force_frac(self) -> NDArray[np.float64]:
        return self.object_force / self.object_weight if self.object_weight > 0 else np.zeros_like(self.object_force)


def residual_wrenches(model: mujoco.MjModel, traj: Trajectory, human: HumanSurface, obj: Piece,
                      hod: HumanObjectDistances, human_root: int, object_body: int, *, mu: float,
                      support_distance: float, progress: bool = False) -> Residuals:
    """Inverse dynamics per frame and the contact-explained residual of the root and object rows."""
    qvel, qacc, _ = finite_differences(model, traj.qpos, traj.fps)
    data = mujoco.MjData(model)
    root_dofs, obj_dofs = free_dofs(model, human_root), free_dofs(model, object_body)
    rows = np.concatenate([root_dofs, obj_dofs])
    m_h = float(model.body_subtreemass[human_root])
    m_o = float(model.body_subtreemass[object_body])
    w_h, w_o = m_h * GRAVITY, m_o * GRAVITY
    scale = np.concatenate([np.full(3, 1 / w_h), np.full(3, 1 / w_h),
                            np.full(3, 1 / max(w_o, 1e-9)), np.full(3, 1 / max(w_o, 1e-9))])[:len(rows)]
    T = traj.num_frames
    out = {k: np.zeros(T) for k in ("rf", "rt", "of", "ot", "req")}
    counts = np.zeros((T, 3), dtype=np.int64)
    jacp = np.zeros((3, model.nv))
    saved = model.opt.disableflags
    model.opt.disableflags = saved | mujoco.mjtDisableBit.mjDSBL_CONSTRAINT
    try:
        for t in progress_bar(range(T), desc="dynamics", unit="frame", enabled=progress):
            data.qpos[:], data.qvel[:], data.qacc[:] = traj.qpos[t], qvel[t], qacc[t]
            mujoco.mj_inverse(model, data)
            b = data.qfrc_inverse[rows].copy()
            out["req"][t] = np.linalg.norm(b[:3]) if len(root_dofs) else 0.0
            mujoco.mj_kinematics(model, data)
            mujoco.mj_comPos(model, data)
            columns = []

            def add(point: NDArray[np.float64], normal: NDArray[np.float64], on: int, against: int) -> None:
                mujoco.mj_jac(model, data, jacp, None, point, on)
                J = jacp[:, rows].copy()
                if against >= 0:
                    mujoco.mj_jac(model, data, jacp, None, point, against)
                    J -= jacp[:, rows]
                for e in _pyramid(normal, mu):
                    columns.append(J.T @ e)

            verts = human.world_vertices(traj, t)
            low = np.flatnonzero(verts[:, 2] <= support_distance)
            sel = low[_fps_subsample(verts[low], MAX_FLOOR_POINTS)]
            up = np.array([0.0, 0.0, 1.0])
            for i in sel:
                add(verts[i], up, human.pieces[human.owner[i]].body, -1)
            ov = to_world(obj.vertices, traj.xpos[t, object_body], traj.xmat[t, object_body])
            olow = np.flatnonzero(ov[:, 2] <= support_distance)
            osel = olow[_fps_subsample(ov[olow], MAX_OBJECT_FLOOR_POINTS)]
            for i in osel:
                add(ov[i], up, object_body, -1)
            near = hod.near[t]
            hsel = _fps_subsample(near.surface, MAX_HUMAN_OBJECT_POINTS) if len(near.surface) else []
            for i in hsel:
                # force on the object pushes into it (-n); the human body feels the opposite
                add(near.surface[i], -near.normals[i], object_body, int(near.bodies[i]))
            counts[t] = (len(sel), len(osel), len(hsel))
            if columns:
                A = np.stack(columns, axis=1) * scale[:, None]
                sol = lsq_linear(A, b * scale, bounds=(0.0, np.inf), method="bvls")
                r = (b * scale - A @ sol.x) / scale
            else:
                r = b
            if len(root_dofs):
                out["rf"][t], out["rt"][t] = np.linalg.norm(r[:3]), np.linalg.norm(r[3:6])
            if len(obj_dofs):
                k = len(root_dofs)
                out["of"][t], out["ot"][t] = np.linalg.norm(r[k:k + 3]), np.linalg.norm(r[k + 3:k + 6])
    finally:
        model.opt.disableflags = saved
    return Residuals(out["rf"], out["rt"], out["of"], out["ot"], out["req"], w_h, w_o, counts)
