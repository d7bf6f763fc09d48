"""PHC-style motion dictionary (format ``phc``), the layout PHC / SMPLSim motion libraries load
(``joblib.load`` reads this plain pickle; so does ``pickle.load``).

The file holds ``{motion_name: entry}``; ``entry`` (float32 arrays, T frames):

====================== ========== =================================================================
key                    shape      meaning
====================== ========== =================================================================
root_trans_offset      (T, 3)     pelvis (root body) world position, m, Z-up
trans                  (T, 3)     SMPL ``trans`` in the Z-up world: root_trans_offset - J_pelvis,
                                  with J_pelvis = R_YUP_FROM_ZUP @ rest pelvis (avatar rest_offset 0)
pose_aa                (T, 72)    24 SMPL joints x axis-angle (rad); joint 0 maps SMPL's Y-up body
                                  into the Z-up world (R_world @ R_ZUP_FROM_YUP); joints 1..21 are
                                  local rotations in SMPL's Y-up frame; 22, 23 (hands) are zero
root_rot               (T, 4)     pelvis world orientation, quaternion x,y,z,w (scipy order)
dof                    (T, 63)    human hinge angles, rad, MJCF qpos order (``dof_names``)
pose_quat_global       (T, 24, 4) world rotation of each SMPL joint's body, x,y,z,w (Z-up world)
pose_quat              (T, 24, 4) local rotation of each SMPL joint (world axes), x,y,z,w
beta                   (16,)      zeros (shape lives in the scene's avatar)
gender                 str        "neutral"
fps                    int/float  frames per second
object_pos / object_rot (T,3)/(T,4) object position (m) and orientation x,y,z,w, Z-up world
contact_labels         (T, C)     uint8, with ``contact_names``
smpl_joint_names, dof_names       name lists; ``conventions``: this summary in one string
====================== ========== =================================================================
"""

from __future__ import annotations

import pickle
from pathlib import Path

import numpy as np

from anchorhoi_sim.avatar.skeleton import BODY_JOINT_NAMES
from anchorhoi_sim.conventions import R_YUP_FROM_ZUP, R_ZUP_FROM_YUP, mat_to_axis_angle, mat_to_quat
from anchorhoi_sim.conventions import quat_wxyz_to_xyzw, quat_xyzw_to_wxyz
from anchorhoi_sim.errors import InputError
from anchorhoi_sim.export.common import ExportData, local_rotations, to_yup, world_rotations, write_file_atomic

SUFFIXES = (".pkl",)
SMPL_JOINT_NAMES = BODY_JOINT_NAMES + ("left_hand", "right_hand")
CONVENTIONS = ("PHC layout; Z-up world, metres, radians; quaternions x,y,z,w; pose_aa: SMPL 24 joints, root maps "
               "SMPL Y-up to the Z-up world, others local in SMPL Y-up; dof = MJCF hinge order of the scene")


def entry(data: ExportData) -> dict[str, object]:
    """The motion entry written by :func:`write`."""
    T = len(data.qpos)
    f32 = np.float32
    Rw = world_rotations(data)                                  # (T, 22, 3, 3)
    local = local_rotations(data)
    aa = np.zeros((T, 24, 3))
    aa[:, 0] = mat_to_axis_angle(Rw[:, 0] @ R_ZUP_FROM_YUP)
    aa[:, 1:22] = mat_to_axis_angle(to_yup(local[:, 1:]))
    qg = np.tile(np.array([0, 0, 0, 1.0]), (T, 24, 1))
    ql = qg.copy()
    qg[:, :22] = quat_wxyz_to_xyzw(mat_to_quat(Rw))
    ql[:, :22] = quat_wxyz_to_xyzw(mat_to_quat(local))
    j0 = R_YUP_FROM_ZUP @ data.pelvis_rest
    return {
        "root_trans_offset": data.root_pos.astype(f32), "trans": (data.root_pos - j0).astype(f32),
        "pose_aa": aa.reshape(T, 72).astype(f32), "root_rot": quat_wxyz_to_xyzw(data.root_quat).astype(f32),
        "dof": data.hinge_qpos.astype(f32), "pose_quat_global": qg.astype(f32), "pose_quat": ql.astype(f32),
        "beta": np.zeros(16, f32), "gender": "neutral",
        "fps": int(data.fps) if float(data.fps).is_integer() else float(data.fps),
        "object_pos": data.object_pos.astype(f32), "object_rot": quat_wxyz_to_xyzw(data.object_quat).astype(f32),
        "contact_labels": data.contact_labels.astype(np.uint8), "contact_names": list(data.contact_names),
        "smpl_joint_names": list(SMPL_JOINT_NAMES), "dof_names": list(data.hinge_names),
        "conventions": CONVENTIONS,
    }


def write(data: ExportData, out: Path, name: str = "anchorhoi_motion") -> Path:
    payload = {name: entry(data)}

    def dump(tmp: Path) -> None:
        with open(tmp, "wb") as fh:
            pickle.dump(payload, fh, protocol=4)

    return write_file_atomic(out, dump)


def read(path: str | Path) -> dict[str, object]:
    """The (single) motion entry of a PHC-style pickle, plus ``name``, ``root_quat`` (w,x,y,z) and
    ``object_quat`` (w,x,y,z). Only read files you trust (pickle)."""
    p = Path(path)
    try:
        with open(p, "rb") as fh:
            payload = pickle.load(fh)
    except (OSError, pickle.UnpicklingError, EOFError, AttributeError, ValueError) as exc:
        raise InputError(p, f"not a readable pickle ({exc.__class__.__name__})") from None
    if not isinstance(payload, dict) or len(payload) != 1:
        raise InputError(p, "expected {motion_name: entry} with one motion")
    (name, e), = payload.items()
    missing = [k for k in ("root_trans_offset", "pose_aa", "fps", "root_rot", "dof") if k not in e]
    if missing:
        raise InputError(p, f"entry {name!r} lacks {', '.join(missing)}")
    out = dict(e)
    out.update(name=name, root_quat=quat_xyzw_to_wxyz(np.asarray(e["root_rot"], float)),
               object_quat=quat_xyzw_to_wxyz(np.asarray(e["object_rot"], float)) if "object_rot" in e else None)
    return out
