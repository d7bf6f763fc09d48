"""PHC / SMPLSim motion dictionary (format ``phc``): the file PHC's ``MotionLibSMPL`` and SMPLSim's
motion library load as they are.

The file holds ``{key: entry}`` with ``key`` = the file name up to its first dot (``motion_phc.pkl`` ->
``motion_phc``), the key PHC's loader looks up for a single-motion file. It is a *portable pickle*
(:mod:`.portable_pickle`): ``joblib.load`` / ``pickle.load`` read it under numpy 1.x or 2.x;
``root_trans_offset`` unpickles to a ``torch.float64`` tensor (PHC calls ``.clone()`` on it and
multiplies it by a float64 rotation), so loading the file needs torch, as PHC itself does; writing it
does not. Every other array is numpy float64, as PHC's own converters write them. T frames:

====================== ========== =================================================================
key                    shape      meaning
====================== ========== =================================================================
root_trans_offset      (T, 3)     torch.float64: pelvis (root body) world position, m, Z-up
trans, trans_orig      (T, 3)     SMPL / SMPLSim ``trans``: root_trans_offset - J0, with J0 = the
                                  pelvis joint of the neutral SMPL body (betas 0) that
                                  ``beta``/``gender`` select, so ``trans + J0`` (SMPLSim's
                                  ``count_offset``) is the pelvis again
pose_aa                (T, 72)    24 SMPL joints (SMPL order) x axis-angle (rad); joint 0 maps SMPL's
                                  Y-up body into the Z-up world; joints 1..21 local rotations in
                                  SMPL's Y-up frame; 22, 23 (hands) zero
pose_quat_global       (T, 24, 4) world rotation of each body, x,y,z,w, **PHC's MuJoCo body order**
                                  (``mujoco_joint_names``), upright-start convention (identity = the
                                  body's rest orientation standing upright in the Z-up world)
pose_quat              (T, 24, 4) local rotations (parent^-1 * body), x,y,z,w, MuJoCo body order
root_rot               (T, 4)     pelvis world orientation, x,y,z,w
dof                    (T, 63)    this scene's hinge angles, rad, MJCF qpos order (``dof_names``)
beta                   (16,)      zeros (the body's shape lives in the scene's avatar)
gender                 str        "neutral"
fps                    int/float  frames per second
object_pos / object_rot (T,3)/(T,4) object position (m) and orientation x,y,z,w, Z-up world
contact_labels         (T, C)     uint8, with ``contact_names``
smpl_joint_names, mujoco_joint_names, dof_names   name lists; ``conventions``: this summary
====================== ========== =================================================================
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from anchorhoi_sim.avatar.skeleton import BODY_JOINT_NAMES
from anchorhoi_sim.conventions import R_ZUP_FROM_YUP, mat_to_axis_angle, mat_to_quat
from anchorhoi_sim.conventions import quat_wxyz_to_xyzw, quat_xyzw_to_wxyz
from anchorhoi_sim.errors import InputError
from anchorhoi_sim.export import portable_pickle
from anchorhoi_sim.export.common import ExportData, local_rotations, to_yup, world_rotations, write_file_atomic

SUFFIXES = (".pkl",)
#: Our names of the 24 SMPL joints, SMPL order (SMPL-X's first 22 body joints, then the hands).
SMPL_JOINT_NAMES = BODY_JOINT_NAMES + ("left_hand", "right_hand")
#: PHC's / SMPLSim's names of the same 24 joints, SMPL order.
SMPL_BONE_NAMES = ("Pelvis", "L_Hip", "R_Hip", "Torso", "L_Knee", "R_Knee", "Spine", "L_Ankle", "R_Ankle", "Chest",
                   "L_Toe", "R_Toe", "Neck", "L_Thorax", "R_Thorax", "Head", "L_Shoulder", "R_Shoulder", "L_Elbow",
                   "R_Elbow", "L_Wrist", "R_Wrist", "L_Hand", "R_Hand")
#: The body order of PHC's SMPL humanoid (its MJCF's depth-first tree), which ``pose_quat_global`` uses.
MUJOCO_JOINT_NAMES = ("Pelvis", "L_Hip", "L_Knee", "L_Ankle", "L_Toe", "R_Hip", "R_Knee", "R_Ankle", "R_Toe",
                      "Torso", "Spine", "Chest", "Neck", "Head", "L_Thorax", "L_Shoulder", "L_Elbow", "L_Wrist",
                      "L_Hand", "R_Thorax", "R_Shoulder", "R_Elbow", "R_Wrist", "R_Hand")
#: For each MuJoCo-order body, its index in SMPL order.
SMPL_TO_MUJOCO = tuple(SMPL_BONE_NAMES.index(n) for n in MUJOCO_JOINT_NAMES)
#: Parent of each MuJoCo-order body (MuJoCo-order index; -1 = root).
MUJOCO_PARENTS = (-1, 0, 1, 2, 3, 0, 5, 6, 7, 0, 9, 10, 11, 12, 11, 14, 15, 16, 17, 11, 19, 20, 21, 22)
#: Pelvis joint J0 of the neutral SMPL body with betas 0, in SMPL's Y-up template frame (m): the
#: Pelvis body position of PHC's and SMPLSim's SMPL humanoid. SMPL puts the pelvis at ``trans + J0``.
SMPL_NEUTRAL_J0 = (-0.0018, -0.2233, 0.0282)
CONVENTIONS = ("PHC layout; Z-up world, metres, radians; quaternions x,y,z,w; root_trans_offset = pelvis "
               "(torch.float64); trans = root_trans_offset - SMPL neutral J0; pose_aa: 24 SMPL joints in SMPL order, "
               "root maps SMPL Y-up to the Z-up world, others local in SMPL Y-up; pose_quat_global / pose_quat: "
               "PHC MuJoCo body order, upright start; dof = MJCF hinge order of the scene")


def motion_key(path: str | Path) -> str:
    """The key PHC looks the motion up by: the file name up to its first dot (InputError if empty)."""
    key = Path(path).name.split(".")[0]
    if not key:
        raise InputError(Path(path), "needs a name before its first dot (PHC keys the motion by it)")
    return key


def _mujoco_order(R_smpl: np.ndarray) -> np.ndarray:
    """(T, 24, ...) SMPL-order values -> PHC's MuJoCo body order."""
    return R_smpl[:, list(SMPL_TO_MUJOCO)]


def entry(data: ExportData) -> dict[str, object]:
    """The motion entry written by :func:`write` (numpy arrays; ``root_trans_offset`` a
    :class:`~anchorhoi_sim.export.portable_pickle.TorchTensor`)."""
    T = len(data.qpos)
    Rw = world_rotations(data)                                  # (T, 22, 3, 3), body frames world-aligned at rest
    local = local_rotations(data)
    aa = np.zeros((T, 24, 3))
    aa[:, 0] = mat_to_axis_angle(Rw[:, 0] @ R_ZUP_FROM_YUP)
    aa[:, 1:22] = mat_to_axis_angle(to_yup(local[:, 1:]))
    Rg = np.concatenate([Rw, Rw[:, [20, 21]]], axis=1)          # hands: rigid with the wrists (local identity)
    Rg = _mujoco_order(Rg)
    Rl = Rg.copy()
    for j, p in enumerate(MUJOCO_PARENTS):
        if p >= 0:
            Rl[:, j] = np.swapaxes(Rg[:, p], -1, -2) @ Rg[:, j]
    trans = data.root_pos - np.asarray(SMPL_NEUTRAL_J0)
    return {
        "root_trans_offset": portable_pickle.TorchTensor(data.root_pos.astype(np.float64)),
        "trans": trans, "trans_orig": trans.copy(),
        "pose_aa": aa.reshape(T, 72), "root_rot": quat_wxyz_to_xyzw(data.root_quat),
        "dof": data.hinge_qpos.astype(np.float64),
        "pose_quat_global": quat_wxyz_to_xyzw(mat_to_quat(Rg)), "pose_quat": quat_wxyz_to_xyzw(mat_to_quat(Rl)),
        "beta": np.zeros(16), "gender": "neutral",
        "fps": int(data.fps) if float(data.fps).is_integer() else float(data.fps),
        "object_pos": data.object_pos.astype(np.float64), "object_rot": quat_wxyz_to_xyzw(data.object_quat),
        "contact_labels": data.contact_labels.astype(np.uint8), "contact_names": list(data.contact_names),
        "smpl_joint_names": list(SMPL_BONE_NAMES), "mujoco_joint_names": list(MUJOCO_JOINT_NAMES),
        "dof_names": list(data.hinge_names), "smpl_neutral_j0": list(SMPL_NEUTRAL_J0),
        "conventions": CONVENTIONS,
    }


def write(data: ExportData, out: Path) -> Path:
    payload = portable_pickle.dumps({motion_key(out): entry(data)})
    return write_file_atomic(out, lambda tmp: tmp.write_bytes(payload))


def read(path: str | Path) -> dict[str, object]:
    """The (single) motion entry of a file :func:`write` wrote (numpy arrays, no torch needed), plus
    ``name``, ``root_quat`` (w,x,y,z) and ``object_quat`` (w,x,y,z). Refuses pickles that reference
    anything but numpy arrays and torch.from_numpy."""
    p = Path(path)
    try:
        payload = portable_pickle.loads(p.read_bytes())
    except (OSError, portable_pickle.pickle.UnpicklingError, EOFError, ValueError, TypeError) as exc:
        raise InputError(p, f"not a readable anchorhoi-sim PHC pickle ({exc})") from None
    if not isinstance(payload, dict) or len(payload) != 1:
        raise InputError(p, "expected {motion_name: entry} with one motion")
    (name, e), = payload.items()
    missing = [k for k in ("root_trans_offset", "pose_aa", "pose_quat_global", "fps", "root_rot", "dof") if k not in e]
    if missing:
        raise InputError(p, f"entry {name!r} lacks {', '.join(missing)}")
    out = dict(e)
    out.update(name=name, root_quat=quat_xyzw_to_wxyz(np.asarray(e["root_rot"], float)),
               object_quat=quat_xyzw_to_wxyz(np.asarray(e["object_rot"], float)) if "object_rot" in e else None)
    return out
