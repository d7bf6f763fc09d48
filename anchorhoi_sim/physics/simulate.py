"""Forward simulation of the object against the kinematically driven human; drift from the track.

The human is made kinematic in a copy of the model: every human dof gets an armature of
:data:`KINEMATIC_ARMATURE` (so contact impulses cannot move it), actuators and joint limits are
disabled, and before every step its qpos and qvel are overwritten from the motion, interpolated
at the simulation time along the geodesic between frames (``mj_integratePos`` of the half-step
finite-difference velocity, which is also the qvel set). Human capsules collide with the object
only (not with the floor or each other). The object starts at frame 0's tracked pose and velocity (second-order finite difference)
and then moves freely under gravity, floor and human contacts. The simulation timestep is the
scene's, shortened so that a whole number of steps spans one frame.

Drift at frame t = |p_sim(t) - p_track(t)| of the object body origin (and the rotation angle
between the simulated and tracked orientations).
"""

from __future__ import annotations

import copy
from dataclasses import dataclass

import mujoco
import numpy as np
from numpy.typing import NDArray
from anchorhoi_sim.progress import progress_bar

from anchorhoi_sim.physics.dynamics import finite_differences

#: Armature (kg m^2 or kg) added to every human dof to make the human kinematic in the simulation.
KINEMATIC_ARMATURE = 1.0e6
HUMAN_COLLISION_BIT = 2


@dataclass(frozen=True)
class Drift:
    position: NDArray[np.float64]     # (T,) m
    angle: NDArray[np.float64]        # (T,) rad
    sim_pos: NDArray[np.float64]      # (T, 3) m, simulated object position at the frame times
    timestep: float                   # s
    steps: int

    @property
    def max_position(self) -> float:
        return float(self.position.max()) if self.position.size else 0.0

    @property
    def final_position(self) -> float:
        return float(self.position[-1]) if self.position.size else 0.0


def _free_qpos_dofs(model: mujoco.MjModel, body: int) -> tuple[slice, slice]:
    j = int(model.body_jntadr[body])
    q, v = int(model.jnt_qposadr[j]), int(model.jnt_dofadr[j])
    return slice(q, q + 7), slice(v, v + 6)


def kinematic_human_model(model: mujoco.MjModel, human_bodies: list[int], object_body: int) -> mujoco.MjModel:
    """A copy of ``model`` with the human kinematic and colliding with the object only."""
    sim = copy.deepcopy(model)
    human = set(human_bodies)
    for d in range(sim.nv):
        if int(sim.dof_bodyid[d]) in human:
            sim.dof_armature[d] += KINEMATIC_ARMATURE
            sim.dof_damping[d] = 0.0
    for g in range(sim.ngeom):
        b = int(sim.geom_bodyid[g])
        if b in human and (sim.geom_contype[g] or sim.geom_conaffinity[g]):
            sim.geom_contype[g], sim.geom_conaffinity[g] = HUMAN_COLLISION_BIT, 0
        elif b == object_body and (sim.geom_contype[g] or sim.geom_conaffinity[g]):
            sim.geom_conaffinity[g] |= HUMAN_COLLISION_BIT
    sim.opt.disableflags |= mujoco.mjtDisableBit.mjDSBL_ACTUATION | mujoco.mjtDisableBit.mjDSBL_LIMIT
    return sim


def simulate_object(model: mujoco.MjModel, qpos: NDArray[np.float64], fps: float, human_bodies: list[int],
                    object_body: int, progress: bool = False) -> Drift:
    """Simulate the object freely from frame 0 with the human replayed kinematically; drift per frame."""
    T = len(qpos)
    sim = kinematic_human_model(model, human_bodies, object_body)
    n_sub = max(1, int(round(1.0 / (fps * model.opt.timestep))))
    h = 1.0 / (fps * n_sub)
    sim.opt.timestep = h
    qvel, _, half = finite_differences(model, qpos, fps)
    oq, ov = _free_qpos_dofs(model, object_body)
    human_q = np.ones(model.nq, dtype=bool)
    human_q[oq] = False
    human_v = np.ones(model.nv, dtype=bool)
    human_v[ov] = False
    data = mujoco.MjData(sim)
    data.qpos[:] = qpos[0]
    data.qvel[:] = half[0] if T > 1 else 0.0
    data.qvel[ov] = qvel[0][ov]          # the object's velocity at frame 0 (second-order estimate)
    mujoco.mj_forward(sim, data)
    sim_pos = np.zeros((T, 3))
    sim_quat = np.zeros((T, 4))
    sim_pos[0], sim_quat[0] = data.qpos[oq][:3], data.qpos[oq][3:]
    target = np.zeros(model.nq)
    for f in progress_bar(range(T - 1), desc="object simulation", unit="frame", enabled=progress):
        for k in range(n_sub):
            target[:] = qpos[f]
            mujoco.mj_integratePos(model, target, half[f], k * h)
            data.qpos[human_q] = target[human_q]
            data.qvel[human_v] = half[f][human_v]
            mujoco.mj_step(sim, data)
        if not np.all(np.isfinite(data.qpos)):
            sim_pos[f + 1:] = np.inf
            sim_quat[f + 1:] = [1, 0, 0, 0]
            break
        sim_pos[f + 1], sim_quat[f + 1] = data.qpos[oq][:3], data.qpos[oq][3:]
    track_pos, track_quat = qpos[:, oq][:, :3], qpos[:, oq][:, 3:]
    pos_err = np.linalg.norm(sim_pos - track_pos, axis=1)
    dots = np.abs(np.sum(sim_quat / np.linalg.norm(sim_quat, axis=1, keepdims=True) *
                         track_quat / np.linalg.norm(track_quat, axis=1, keepdims=True), axis=1))
    angle = 2 * np.arccos(np.clip(dots, 0.0, 1.0))
    return Drift(pos_err, angle, sim_pos, h, n_sub * (T - 1))
