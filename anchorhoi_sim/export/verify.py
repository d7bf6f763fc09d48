"""Round-trip verification of an export: read it back and compare it with the run it came from.

:func:`round_trip_error` returns the largest absolute difference (metres / radians / quaternion or
rotation-matrix entries) between what the file encodes and the run: rebuilt qpos for the motion
formats, posed vertices for ``obj``, body poses for ``gltf``. For ``mjcf-keyframes`` it compares the
hinge angles: a key that is a static equilibrium carries its free bodies' settled poses, not the
tracked ones (:mod:`anchorhoi_sim.export.mjcf`).
"""

from __future__ import annotations

from pathlib import Path

import mujoco
import numpy as np

from anchorhoi_sim.conventions import quat_to_mat, quat_xyzw_to_wxyz
from anchorhoi_sim.export import read_export


def _qpos_from(run, root_pos, root_quat, hinges, obj_pos=None, obj_quat=None) -> np.ndarray:
    m = run.model
    q = run.motion.qpos.copy()
    r = m.joint("root").qposadr[0]
    q[:, r:r + 3], q[:, r + 3:r + 7] = root_pos, root_quat
    cols = [m.joint(j).qposadr[0] for j in range(m.njnt)
            if int(m.jnt_type[j]) == mujoco.mjtJoint.mjJNT_HINGE and m.body(m.jnt_bodyid[j]).name != "object"]
    q[:, cols] = hinges
    if obj_pos is not None:
        o = m.joint("object_root").qposadr[0]
        q[:, o:o + 3], q[:, o + 3:o + 7] = obj_pos, obj_quat
    return q


def _err(a, b) -> float:
    return float(np.max(np.abs(np.asarray(a, float) - np.asarray(b, float))))


def round_trip_error(run, fmt: str, path: str | Path) -> float:
    """Largest absolute difference between the export at ``path`` and ``run``."""
    got = read_export(fmt, path)
    m = run.motion
    if fmt == "npz":
        return max(_err(got["qpos"], m.qpos), _err(got["body_pos"], m.body_pos), _err(got["body_quat"], m.body_quat))
    if fmt == "mjcf-keyframes":
        model = run.model
        hinges = [model.jnt_qposadr[j] for j in range(model.njnt)
                  if int(model.jnt_type[j]) != int(mujoco.mjtJoint.mjJNT_FREE)]
        return _err(got["qpos"][:, hinges], m.qpos[:, hinges])
    if fmt == "csv":
        return _err(_qpos_from(run, got["root_pos"], got["root_quat"], got["hinge_qpos"]), m.qpos)
    if fmt == "phc":
        return _err(_qpos_from(run, got["root_trans_offset"], got["root_quat"], got["dof"], got["object_pos"],
                               got["object_quat"]), m.qpos)
    if fmt == "intermimic":
        b = got["blocks"]
        return _err(_qpos_from(run, b["root_pos"], quat_xyzw_to_wxyz(b["root_rot"]), b["dof_pos"], b["obj_pos"],
                               quat_xyzw_to_wxyz(b["obj_rot"])), m.qpos)
    if fmt == "obj":
        from anchorhoi_sim.export.meshes import posed_meshes

        hv, _, ov, _ = posed_meshes(run)
        return max(max(_err(a, b) for a, b in zip(got["human"], hv)), max(_err(a, b) for a, b in zip(got["object"], ov)))
    if fmt == "gltf":
        worst = 0.0
        for b, name in enumerate(m.body_names):
            node = got["nodes"][name]
            worst = max(worst, _err(node["translation"], m.body_pos[:, b]),
                        _err(quat_to_mat(node["rotation"]), quat_to_mat(m.body_quat[:, b])))
        node = got["nodes"]["object"]
        return max(worst, _err(node["translation"], m.object_pos),
                   _err(quat_to_mat(node["rotation"]), quat_to_mat(m.object_quat)))
    raise ValueError(f"unknown format {fmt!r}")
