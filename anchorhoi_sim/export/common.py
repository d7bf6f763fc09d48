"""Quantities every exporter needs, computed once from a run, and safe file writing.

Frames and conventions:

* MuJoCo world: Z-up, metres, the canonical human faces +X with its left along +Y; quaternions
  w,x,y,z unless a key or column says ``xyzw``.
* SMPL-X parameters are given in SMPL-X's own Y-up frame (x = subject's left, y = up, z = forward):
  a world rotation ``R`` becomes ``R_YUP_FROM_ZUP @ R @ R_ZUP_FROM_YUP`` (conjugation) and a world
  displacement ``d`` becomes ``R_YUP_FROM_ZUP @ d`` (:mod:`anchorhoi_sim.conventions`). Because the
  human's body frames are world-aligned at rest, the local joint rotation is
  ``R_parent^T @ R_joint`` of the bodies' world rotations, and ``transl`` is the pelvis displacement
  from its rest position: SMPL-X (same betas) then puts its pelvis at ``J_pelvis + transl``.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

import mujoco
import numpy as np
from numpy.typing import NDArray

from anchorhoi_sim.avatar.skeleton import BODY_JOINT_NAMES, BODY_PARENTS
from anchorhoi_sim.conventions import R_YUP_FROM_ZUP, R_ZUP_FROM_YUP, mat_to_axis_angle, quat_to_mat
from anchorhoi_sim.errors import InputError
from anchorhoi_sim.run_dir import file_mode


@dataclass(frozen=True)
class ExportData:
    """A run's motion in every form the exporters write (T frames)."""

    fps: float
    qpos: NDArray[np.float64]               # (T, nq)
    qvel: NDArray[np.float64]               # (T, nv) finite differences (mj_differentiatePos)
    joint_names: tuple[str, ...]            # MuJoCo joints in qpos order
    hinge_names: tuple[str, ...]            # (63,) human hinges in qpos order
    hinge_qpos: NDArray[np.float64]         # (T, 63) rad
    root_pos: NDArray[np.float64]           # (T, 3) m, pelvis (free joint) position
    root_quat: NDArray[np.float64]          # (T, 4) w,x,y,z
    body_names: tuple[str, ...]             # human bodies, MuJoCo order
    body_pos: NDArray[np.float64]           # (T, B, 3) m
    body_quat: NDArray[np.float64]          # (T, B, 4) w,x,y,z
    object_pos: NDArray[np.float64]         # (T, 3)
    object_quat: NDArray[np.float64]        # (T, 4) w,x,y,z
    contact_names: tuple[str, ...]
    contact_labels: NDArray[np.uint8]       # (T, C)
    pelvis_rest: NDArray[np.float64]        # (3,) m, rest pelvis position in the world


def _hinge_columns(model: mujoco.MjModel) -> tuple[list[int], list[str]]:
    cols, names = [], []
    for j in range(model.njnt):
        if model.jnt_type[j] == mujoco.mjtJoint.mjJNT_HINGE and model.body(model.jnt_bodyid[j]).name != "object":
            cols.append(int(model.jnt_qposadr[j]))
            names.append(model.joint(j).name)
    return cols, names


def free_joint_qposadr(model: mujoco.MjModel, joint: str) -> int:
    j = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_JOINT, joint)
    if j < 0 or model.jnt_type[j] != mujoco.mjtJoint.mjJNT_FREE:
        raise InputError("scene", f"has no free joint {joint!r}")
    return int(model.jnt_qposadr[j])


def export_data(run) -> ExportData:
    """Collect the export quantities of ``run`` (an :class:`~anchorhoi_sim.run_dir.Run`)."""
    from anchorhoi_sim.physics.dynamics import finite_differences

    model, m = run.model, run.motion
    qvel, _, _ = finite_differences(model, m.qpos, m.fps)
    cols, names = _hinge_columns(model)
    r = free_joint_qposadr(model, "root")
    pelvis = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, "pelvis")
    return ExportData(m.fps, m.qpos.copy(), qvel, tuple(m.joint_names), tuple(names), m.qpos[:, cols].copy(),
                      m.qpos[:, r:r + 3].copy(), m.qpos[:, r + 3:r + 7].copy(), tuple(m.body_names),
                      m.body_pos.copy(), m.body_quat.copy(), m.object_pos.copy(), m.object_quat.copy(),
                      tuple(m.contact_names), m.contact_labels.copy(), model.body_pos[pelvis].copy())


def world_rotations(data: ExportData, joints: tuple[str, ...] = BODY_JOINT_NAMES) -> NDArray[np.float64]:
    """(T, J, 3, 3) world rotations of ``joints`` (SMPL-X names; missing ones -> identity)."""
    T = len(data.qpos)
    out = np.tile(np.eye(3), (T, len(joints), 1, 1))
    for k, name in enumerate(joints):
        if name in data.body_names:
            out[:, k] = quat_to_mat(data.body_quat[:, data.body_names.index(name)])
    return out


def local_rotations(data: ExportData) -> NDArray[np.float64]:
    """(T, 22, 3, 3) SMPL-X body-joint rotations relative to the parent, world axes (Z-up)."""
    Rw = world_rotations(data)
    out = Rw.copy()
    for j, p in enumerate(BODY_PARENTS):
        if p >= 0:
            out[:, j] = np.swapaxes(Rw[:, p], -1, -2) @ Rw[:, j]
    return out


def to_yup(R: NDArray[np.float64]) -> NDArray[np.float64]:
    """Conjugate Z-up world rotations ``(..., 3, 3)`` into SMPL-X's Y-up frame."""
    return R_YUP_FROM_ZUP @ R @ R_ZUP_FROM_YUP


def smplx_parameters(data: ExportData) -> dict[str, NDArray[np.float64]]:
    """SMPL-X ``transl`` (T, 3) m, ``global_orient`` (T, 3) and ``body_pose`` (T, 63) axis-angle (rad),
    all in SMPL-X's Y-up frame (see the module docstring)."""
    local = to_yup(local_rotations(data))
    T = len(data.qpos)
    pelvis = data.body_pos[:, data.body_names.index("pelvis")]
    return {"transl": (pelvis - data.pelvis_rest) @ R_YUP_FROM_ZUP.T,
            "global_orient": mat_to_axis_angle(local[:, 0]),
            "body_pose": mat_to_axis_angle(local[:, 1:]).reshape(T, -1)}


def write_file_atomic(path: Path, write) -> Path:
    """Call ``write(tmp_path)`` on a temporary file beside ``path`` (same suffix), then rename it into
    place (:func:`~anchorhoi_sim.outputs.staged_file`: an existing ``path`` is replaced only if it is an
    unchanged export of ours; :func:`~anchorhoi_sim.export.check_target` refused it before any work
    unless ``--overwrite``)."""
    from anchorhoi_sim.outputs import staged_file

    with staged_file(path, kind=EXPORT_KIND, overwrite=True) as tmp:
        write(tmp)
        os.chmod(tmp, file_mode())
    return Path(path)


#: ``kind`` recorded for single-file exports (:mod:`anchorhoi_sim.outputs`).
EXPORT_KIND = "export"


def text_array(values: list[str] | tuple[str, ...]) -> NDArray[np.str_]:
    return np.array(list(values), dtype=str)
