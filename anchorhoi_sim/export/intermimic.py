"""InterMimic-style HOI tensor (format ``intermimic``): one float32 row per frame, saved in an
``.npz`` as ``hoi_data`` (T, D) with its column names (``columns``), ``layout`` and ``fps``.

InterMimic (IsaacGym) stores a (T, D) tensor per clip whose blocks are, in order, root position,
root rotation, DoF positions, body positions, object position, object rotation, contact flags and
body rotations. We keep that block order with this scene's sizes (B = 22 bodies, 63 hinges):

=============  ======================  =========================================================
columns        block                   meaning
=============  ======================  =========================================================
0:3            root_pos                pelvis position, m, Z-up world
3:7            root_rot                pelvis orientation, quaternion x,y,z,w
7:9            reserved                zeros (InterMimic leaves two columns here)
9:72           dof_pos                 63 hinge angles, rad, MJCF qpos order
72:138         body_pos                22 body positions (SMPL-X joint order), m, flattened x,y,z
138:141        obj_pos                 object position, m
141:145        obj_rot                 object orientation, x,y,z,w
145:150        reserved                zeros
150:151        contact_obj             1 if any contact group is engaged (labels), else 0
151:173        contact_human           per body (SMPL-X order): 1 if it is an engaged contact group
173:261        body_rot                22 body orientations, x,y,z,w, flattened
=============  ======================  =========================================================

To feed InterMimic, convert with ``torch.save(torch.from_numpy(np.load(f)["hoi_data"]), "clip.pt")``
and match its humanoid's DoF/body counts (its SMPL-X humanoid has 153 DoFs and 52 bodies).
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from anchorhoi_sim.avatar.skeleton import BODY_JOINT_NAMES
from anchorhoi_sim.conventions import quat_wxyz_to_xyzw
from anchorhoi_sim.errors import InputError, read_npz_file
from anchorhoi_sim.export.common import ExportData, text_array, write_file_atomic

SUFFIXES = (".npz",)
FORMAT = "anchorhoi_sim.intermimic_hoi"


def layout(num_dofs: int, num_bodies: int) -> list[tuple[str, int, int]]:
    """``[(block, start, stop)]`` column ranges."""
    sizes = [("root_pos", 3), ("root_rot", 4), ("reserved_a", 2), ("dof_pos", num_dofs), ("body_pos", 3 * num_bodies),
             ("obj_pos", 3), ("obj_rot", 4), ("reserved_b", 5), ("contact_obj", 1), ("contact_human", num_bodies),
             ("body_rot", 4 * num_bodies)]
    out, start = [], 0
    for name, n in sizes:
        out.append((name, start, start + n))
        start += n
    return out


def column_names(data: ExportData) -> list[str]:
    bodies = BODY_JOINT_NAMES
    names = ["root_x", "root_y", "root_z", "root_qx", "root_qy", "root_qz", "root_qw", "reserved_0", "reserved_1"]
    names += list(data.hinge_names)
    names += [f"{b}_{a}" for b in bodies for a in "xyz"]
    names += ["obj_x", "obj_y", "obj_z", "obj_qx", "obj_qy", "obj_qz", "obj_qw"] + [f"reserved_{i}" for i in range(2, 7)]
    names += ["contact_obj"] + [f"contact_{b}" for b in bodies]
    names += [f"{b}_q{a}" for b in bodies for a in "xyzw"]
    return names


def hoi_tensor(data: ExportData) -> np.ndarray:
    """(T, D) float32 rows as written."""
    T = len(data.qpos)
    idx = [data.body_names.index(b) for b in BODY_JOINT_NAMES]
    engaged = np.zeros((T, len(BODY_JOINT_NAMES)))
    for c, g in enumerate(data.contact_names):
        if g in BODY_JOINT_NAMES:
            engaged[:, BODY_JOINT_NAMES.index(g)] = data.contact_labels[:, c]
    contact_obj = (data.contact_labels.any(axis=1) if data.contact_labels.size else np.zeros(T)).astype(float)
    blocks = [data.root_pos, quat_wxyz_to_xyzw(data.root_quat), np.zeros((T, 2)), data.hinge_qpos,
              data.body_pos[:, idx].reshape(T, -1), data.object_pos, quat_wxyz_to_xyzw(data.object_quat),
              np.zeros((T, 5)), contact_obj[:, None], engaged,
              quat_wxyz_to_xyzw(data.body_quat[:, idx]).reshape(T, -1)]
    return np.hstack(blocks).astype(np.float32)


def write(data: ExportData, out: Path) -> Path:
    hoi = hoi_tensor(data)
    lay = layout(len(data.hinge_names), len(BODY_JOINT_NAMES))
    payload = {"format": np.array(FORMAT), "hoi_data": hoi, "columns": text_array(column_names(data)),
               "layout": np.array(json.dumps(lay)), "fps": np.array(data.fps),
               "conventions": np.array("Z-up world, metres, radians, quaternions x,y,z,w; see columns/layout")}
    return write_file_atomic(out, lambda tmp: np.savez(tmp, **payload))


def read(path: str | Path) -> dict[str, object]:
    """``hoi_data`` (T, D), ``columns``, ``fps`` and each block by name (``blocks[name]`` -> (T, n))."""
    p = Path(path)
    raw = read_npz_file(p, "export")
    if str(raw.get("format", "")) != FORMAT:
        raise InputError(p, f"not an InterMimic-style export (format {FORMAT!r})")
    hoi = raw["hoi_data"]
    blocks = {name: hoi[:, a:b] for name, a, b in json.loads(str(raw["layout"]))}
    return {"hoi_data": hoi, "columns": [str(c) for c in raw["columns"]], "fps": float(raw["fps"]), "blocks": blocks}
