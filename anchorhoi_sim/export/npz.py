"""Canonical motion ``.npz`` (format ``npz``): everything, with units and conventions stated inside.

Keys (T frames, nq/nv of RUN/scene/scene.xml, B human bodies in MuJoCo order, C contact groups):

===================== ============= ===========================================================
key                   shape         meaning
===================== ============= ===========================================================
fps                   ()            frames per second
qpos / qvel           (T,nq)/(T,nv) MuJoCo state (qvel by mj_differentiatePos finite differences)
joint_names           (nj,)         MuJoCo joints in qpos order
hinge_names           (63,)         human hinges in qpos order (intrinsic Euler order per joint)
body_names            (B,)          human bodies (SMPL-X joint names), MuJoCo order
body_pos / body_quat  (T,B,3/4)     world body poses, m / w,x,y,z (Z-up world)
object_pos/object_quat(T,3)/(T,4)   object body pose, m / w,x,y,z (Z-up world)
smplx_joint_names     (22,)         SMPL-X body joints, model-file order
transl                (T,3)         SMPL-X translation, m, SMPL-X Y-up frame
global_orient         (T,3)         SMPL-X root orientation, axis-angle rad, Y-up frame
body_pose             (T,63)        SMPL-X body_pose (joints 1..21), axis-angle rad, Y-up frame
object_pos_yup        (T,3)         object position in the SMPL-X Y-up frame
object_quat_yup       (T,4)         object orientation in the Y-up frame, w,x,y,z
contact_names         (C,)          contact groups
contact_labels        (T,C)         1 engaged / 0 released
units, quat_order, up_axis, smplx_frame, conventions   () str
===================== ============= ===========================================================

AMASS-style keys (SMPL-X layout, **Z-up world** as AMASS has it), read as they are by AMASS
converters (``trans``, ``poses``, ``betas``, ``gender``, ``mocap_framerate``):

===================== ============= ===========================================================
trans                 (T,3)         pelvis world position minus ``trans_j0``, m, Z-up world: a
                                    body model puts its pelvis at ``trans + J0`` (the SMPL rule)
trans_j0              (3,)          the J0 used: the neutral SMPL body's pelvis joint (betas 0),
                                    SMPL's Y-up template frame
poses                 (T,165)       55 SMPL-X joints x axis-angle (rad): root maps the Y-up body
                                    into the Z-up world, 21 body joints local (Y-up frame), jaw,
                                    eyes and 30 hand joints zero
root_orient, pose_body, pose_hand, pose_jaw, pose_eye   the same, split as AMASS's SMPL-X files
betas                 (16,)         zeros; ``gender`` "neutral"; ``surface_model_type`` "smplx"
mocap_framerate       ()            fps (also ``mocap_frame_rate``, AMASS's SMPL-X spelling)
===================== ============= ===========================================================
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from anchorhoi_sim.avatar.skeleton import BODY_JOINT_NAMES
from anchorhoi_sim.conventions import R_YUP_FROM_ZUP, R_ZUP_FROM_YUP, mat_to_axis_angle, mat_to_quat, quat_to_mat
from anchorhoi_sim.errors import InputError, read_npz_file
from anchorhoi_sim.export.common import ExportData, smplx_parameters, text_array, world_rotations, write_file_atomic
from anchorhoi_sim.export.phc import SMPL_NEUTRAL_J0

SUFFIXES = (".npz",)
FORMAT = "anchorhoi_sim.motion_export"
CONVENTIONS = ("MuJoCo world Z-up, metres, human faces +X with left +Y; quaternions w,x,y,z; SMPL-X keys "
               "(transl, global_orient, body_pose, *_yup) in SMPL-X's Y-up frame (x left, y up, z forward) "
               "obtained with conventions.R_YUP_FROM_ZUP: R_yup = R_YUP_FROM_ZUP R R_ZUP_FROM_YUP, "
               "p_yup = R_YUP_FROM_ZUP p; AMASS keys (trans, poses, root_orient, ...) in the Z-up world, "
               "pelvis = trans + trans_j0")


def amass_arrays(data: ExportData, smplx: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
    """The AMASS-style keys (see the module docstring), from the SMPL-X parameters ``smplx``."""
    T = len(data.qpos)
    root = mat_to_axis_angle(world_rotations(data)[:, 0] @ R_ZUP_FROM_YUP)   # Y-up body -> Z-up world
    poses = np.zeros((T, 55, 3))
    poses[:, 0], poses[:, 1:22] = root, smplx["body_pose"].reshape(T, 21, 3)
    j0 = np.asarray(SMPL_NEUTRAL_J0, float)
    flat = poses.reshape(T, 165)
    return {"trans": data.root_pos - j0, "trans_j0": j0, "poses": flat, "root_orient": flat[:, :3],
            "pose_body": flat[:, 3:66], "pose_jaw": flat[:, 66:69], "pose_eye": flat[:, 69:75],
            "pose_hand": flat[:, 75:165], "betas": np.zeros(16), "gender": np.array("neutral"),
            "surface_model_type": np.array("smplx"), "mocap_framerate": np.array(float(data.fps)),
            "mocap_frame_rate": np.array(float(data.fps))}


def arrays(data: ExportData) -> dict[str, np.ndarray]:
    """The arrays written by :func:`write`."""
    smplx = smplx_parameters(data)
    obj_R = R_YUP_FROM_ZUP @ quat_to_mat(data.object_quat) @ R_YUP_FROM_ZUP.T
    return {
        "format": np.array(FORMAT), "fps": np.array(data.fps),
        "qpos": data.qpos, "qvel": data.qvel, "joint_names": text_array(data.joint_names),
        "hinge_names": text_array(data.hinge_names), "body_names": text_array(data.body_names),
        "body_pos": data.body_pos, "body_quat": data.body_quat,
        "object_pos": data.object_pos, "object_quat": data.object_quat,
        "smplx_joint_names": text_array(BODY_JOINT_NAMES), **smplx,
        "object_pos_yup": data.object_pos @ R_YUP_FROM_ZUP.T, "object_quat_yup": mat_to_quat(obj_R),
        "contact_names": text_array(data.contact_names), "contact_labels": data.contact_labels,
        "units": np.array("SI: m, kg, s, rad"), "quat_order": np.array("wxyz"), "up_axis": np.array("z"),
        "smplx_frame": np.array("y-up (x left, y up, z forward)"), "conventions": np.array(CONVENTIONS),
        **amass_arrays(data, smplx),
    }


def write(data: ExportData, out: Path) -> Path:
    payload = arrays(data)
    return write_file_atomic(out, lambda tmp: np.savez(tmp, **payload))


def read(path: str | Path) -> dict[str, np.ndarray]:
    """All arrays of an exported ``.npz`` (strings as str arrays)."""
    p = Path(path)
    out = read_npz_file(p, "export")
    if str(out.get("format", "")) != FORMAT:
        raise InputError(p, f"not an anchorhoi-sim motion export (format {FORMAT!r})")
    return out
