"""The robot motion in the trainers' own layouts (written into ``RUN_ROBOT/exports/``).

* **InterMimic** (``intermimic.npy`` / ``.npz``, and ``NAME.pt`` with ``--pt``): the ``[T, 591]``
  float32 tensor InterMimic's ``InterMimic._load_motion`` slices (``intermimic/env/tasks/intermimic.py``):
  root pos 0:3, root quat 3:7 (x,y,z,w), 2 unused, dof 9:162 (153 hinges, MJCF order), body positions
  162:318 (52 x 3, MJCF body order), object pos 318:321, object quat 321:325 (x,y,z,w), 5 unused,
  object contact 330 (1 when any contact group is engaged; the loader rounds it), per-body contact
  331:383 (1 on the bodies carrying an engaged contact group), body rotations 383:591 (52 x 4, x,y,z,w).
  The loader finds clips by name, ``subN_<object>_NNN.pt`` (``dataSub`` filters ``subN``, the object
  asset is the second-to-last ``_`` field) and reads each with ``torch.load(path)``: the ``.pt`` is
  torch's zip serialisation of one float32 tensor, written without torch (:mod:`.torch_file`).
  Only for a robot with 52 bodies and 153 hinges.
* **BeyondMimic** (``beyondmimic.csv``): what ``csv_to_npz.py`` of whole_body_tracking reads with
  ``np.loadtxt(file, delimiter=",")``: one row per frame, no header, root pos (3), root quat
  (x,y,z,w), then the joint positions in the map's ``beyondmimic_joints`` order (G1: its 29 joints).
  Its fps is the ``--input_fps`` the user passes; ``beyondmimic.json`` beside it records it and the
  column names.
* **GMR** (``gmr.pkl``): a pickle of ``{"fps", "root_pos" (T,3), "root_rot" (T,4) x,y,z,w,
  "dof_pos" (T, hinges, MJCF order), "local_body_pos": None, "link_body_list": body names}`` as
  GMR's ``save`` writes it, plus ``object_pos`` / ``object_rot`` (x,y,z,w).
"""

from __future__ import annotations

import json
import pickle
from pathlib import Path

import mujoco
import numpy as np
from numpy.typing import NDArray

from anchorhoi_sim.conventions import quat_wxyz_to_xyzw
from anchorhoi_sim.errors import InputError
from anchorhoi_sim.export.common import write_file_atomic
from anchorhoi_sim.motion import Motion
from anchorhoi_sim.retarget.torch_file import write_tensor_pt

INTERMIMIC_WIDTH = 591
INTERMIMIC_BODIES = 52
INTERMIMIC_DOFS = 153
#: column blocks of the InterMimic tensor: name -> (start, stop)
INTERMIMIC_LAYOUT = {"root_pos": (0, 3), "root_rot": (3, 7), "dof_pos": (9, 162), "body_pos": (162, 318),
                     "obj_pos": (318, 321), "obj_rot": (321, 325), "contact_obj": (330, 331),
                     "contact_human": (331, 383), "body_rot": (383, 591)}


def hinge_columns(model: mujoco.MjModel) -> tuple[list[int], list[str]]:
    """qpos indices and names of the robot's hinges (the object's free joint excluded)."""
    cols, names = [], []
    for j in range(model.njnt):
        if model.jnt_type[j] == mujoco.mjtJoint.mjJNT_HINGE:
            cols.append(int(model.jnt_qposadr[j]))
            names.append(model.joint(j).name)
    return cols, names


def intermimic_fits(model: mujoco.MjModel, motion: Motion) -> bool:
    return len(motion.body_names) == INTERMIMIC_BODIES and len(hinge_columns(model)[0]) == INTERMIMIC_DOFS


def intermimic_tensor(model: mujoco.MjModel, motion: Motion) -> NDArray[np.float32]:
    """``[T, 591]`` float32 (module docstring)."""
    if not intermimic_fits(model, motion):
        raise InputError("--robot", f"the InterMimic layout needs {INTERMIMIC_BODIES} bodies and {INTERMIMIC_DOFS} "
                                    f"hinges; this robot has {len(motion.body_names)} and {len(hinge_columns(model)[0])}")
    T = motion.num_frames
    cols, _ = hinge_columns(model)
    out = np.zeros((T, INTERMIMIC_WIDTH))
    L = INTERMIMIC_LAYOUT
    out[:, 0:3] = motion.qpos[:, 0:3]
    out[:, 3:7] = quat_wxyz_to_xyzw(motion.qpos[:, 3:7])
    out[:, slice(*L["dof_pos"])] = motion.qpos[:, cols]
    out[:, slice(*L["body_pos"])] = motion.body_pos.reshape(T, -1)
    out[:, slice(*L["obj_pos"])] = motion.object_pos
    out[:, slice(*L["obj_rot"])] = quat_wxyz_to_xyzw(motion.object_quat)
    labels = motion.contact_labels.astype(bool)
    out[:, 330] = labels.any(axis=1) if labels.size else 0.0
    names = list(motion.body_names)
    for c, g in enumerate(motion.contact_names):
        if g in names:
            out[:, 331 + names.index(g)] = np.maximum(out[:, 331 + names.index(g)], labels[:, c])
    out[:, slice(*L["body_rot"])] = quat_wxyz_to_xyzw(motion.body_quat).reshape(T, -1)
    return out.astype(np.float32)


def beyondmimic_table(model: mujoco.MjModel, motion: Motion, joints: tuple[str, ...]) -> NDArray[np.float64]:
    """``(T, 7 + len(joints))`` rows: root pos, root quat x,y,z,w, joints in ``joints`` order."""
    adr = []
    for j in joints:
        jid = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_JOINT, j)
        if jid < 0:
            raise InputError("--robot", f"has no joint {j!r} of the BeyondMimic joint order")
        adr.append(int(model.jnt_qposadr[jid]))
    return np.hstack([motion.qpos[:, 0:3], quat_wxyz_to_xyzw(motion.qpos[:, 3:7]), motion.qpos[:, adr]])


def gmr_payload(model: mujoco.MjModel, motion: Motion) -> dict:
    cols, _ = hinge_columns(model)
    return {"fps": float(motion.fps), "root_pos": motion.qpos[:, 0:3].copy(),
            "root_rot": quat_wxyz_to_xyzw(motion.qpos[:, 3:7]), "dof_pos": motion.qpos[:, cols].copy(),
            "local_body_pos": None, "link_body_list": list(motion.body_names),
            "object_pos": motion.object_pos.copy(), "object_rot": quat_wxyz_to_xyzw(motion.object_quat)}


def write_exports(out: Path, model: mujoco.MjModel, motion: Motion, *, beyondmimic_joints: tuple[str, ...],
                  intermimic_name: str | None, pt: bool) -> dict[str, str]:
    """Write the exports that apply into ``out`` (a new directory); returns ``{format: file name}``."""
    out.mkdir()
    written = {}
    with open(out / "gmr.pkl", "wb") as fh:
        pickle.dump(gmr_payload(model, motion), fh, protocol=4)
    written["gmr"] = "gmr.pkl"
    if beyondmimic_joints:
        rows = beyondmimic_table(model, motion, beyondmimic_joints)
        text = "".join(",".join(f"{v:.9g}" for v in r) + "\n" for r in rows)
        write_file_atomic(out / "beyondmimic.csv", lambda tmp: tmp.write_text(text, encoding="utf-8"))
        cols = ["root_x", "root_y", "root_z", "root_qx", "root_qy", "root_qz", "root_qw", *beyondmimic_joints]
        (out / "beyondmimic.json").write_text(json.dumps({"fps": motion.fps, "frames": motion.num_frames,
                                                          "columns": cols, "quaternion": "x,y,z,w",
                                                          "units": "m, rad; Z-up world"}, indent=1) + "\n")
        written["beyondmimic"] = "beyondmimic.csv"
    if intermimic_fits(model, motion):
        hoi = intermimic_tensor(model, motion)
        np.save(out / "intermimic.npy", hoi)
        np.savez(out / "intermimic.npz", hoi_data=hoi, fps=np.array(motion.fps),
                 layout=np.array(json.dumps(INTERMIMIC_LAYOUT)))
        written["intermimic"] = "intermimic.npy"
        if pt:
            name = f"{intermimic_name}.pt"
            write_tensor_pt(out / name, hoi)
            written["intermimic_pt"] = name
    return written
