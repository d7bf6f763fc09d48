"""Writing the composed frame 0: a new scene, or the static keyframe of an existing one."""

from __future__ import annotations

import os
import tempfile
import xml.etree.ElementTree as ET
from pathlib import Path

import mujoco
import numpy as np
from numpy.typing import ArrayLike

from anchorhoi_sim.compose.constants import STATIC_KEY
from anchorhoi_sim.compose.pipelines import ComposeResult
from anchorhoi_sim.errors import InputError
from anchorhoi_sim.model.bodyfit import DEFAULT_COLLISION
from anchorhoi_sim.model.keyframes import format_vector, holding_ctrl


def jsonable(v):
    """``v`` with numpy scalars turned into Python numbers (recursively through dicts, lists, tuples)."""
    if isinstance(v, dict):
        return {k: jsonable(x) for k, x in v.items()}
    if isinstance(v, (list, tuple)):
        return [jsonable(x) for x in v]
    if isinstance(v, (np.floating, float)):
        return float(v)
    if isinstance(v, (np.integer, int)) and not isinstance(v, bool):
        return int(v)
    return v


def write_composed_scene(result: ComposeResult, asset, out: str | os.PathLike[str], *, camera=None,
                         density: float | None = 1000.0, total_mass: float | None = None,
                         overwrite: bool = False, provenance: dict | None = None,
                         collision: str = DEFAULT_COLLISION):
    """Write a new scene directory whose ``static`` keyframe is the composed frame 0 (complete or
    absent), with the human's ``collision`` shapes (``write_scene``'s). The manifest records the fit
    metrics (and, in ``avatar``, a mannequin's bone lengths and offsets, so later commands can rebuild
    the same avatar)."""
    from anchorhoi_sim.model.scene import write_scene

    prov = {"compose": jsonable(result.metrics)}
    if provenance:
        prov.update(provenance)
    return write_scene(result.avatar, asset, out, camera=camera, density=density, total_mass=total_mass,
                       collision=collision, object_pose=result.object_pose, human_qpos=result.human_qpos, overwrite=overwrite,
                       provenance=prov)


def compose_static_hoi(hoi, asset, out: str | os.PathLike[str], *, interaction: str, camera=None,
                       overwrite: bool = False):
    """Frame 0 from a static HOI (``StaticHOI``: 3D joints, object at its given pose), written as the
    scene ``out`` (:func:`write_composed_scene`), and the contact keypoints of the composed static HOI
    for ``interaction`` (``anchorhoi_sim.contacts.extract_contacts``). Returns
    ``(ComposeResult, ContactSet)``."""
    from anchorhoi_sim.compose.pipelines import compose_from_joints
    from anchorhoi_sim.contacts import extract_contacts

    comp = compose_from_joints(hoi.joints3d, asset, object_pose=hoi.object_pose)
    write_composed_scene(comp, asset, out, camera=camera, overwrite=overwrite)
    model = mujoco.MjModel.from_xml_path(str(Path(out) / "scene.xml"))
    return comp, extract_contacts(model, comp.qpos, comp.avatar, asset.mesh, interaction=interaction)


def set_static_keyframe(scene_dir: str | os.PathLike[str], qpos: ArrayLike) -> Path:
    """Rewrite ``<key name="static" qpos=... ctrl=...>`` of an existing ``scene_dir/scene.xml`` in place
    (``ctrl``: the servo setpoints that hold the pose, :func:`~anchorhoi_sim.model.keyframes.holding_ctrl`; validated by loading the edited scene; written to a temporary file and renamed)."""
    scene_xml = Path(scene_dir) / "scene.xml"
    if not scene_xml.is_file():
        raise InputError(scene_dir, "is not a scene directory (no scene.xml)")
    q = np.asarray(qpos, dtype=float).reshape(-1)
    if not np.all(np.isfinite(q)):
        raise InputError(scene_xml, "the new keyframe qpos is not finite")
    tree = ET.parse(scene_xml)
    key = tree.getroot().find(f"./keyframe/key[@name='{STATIC_KEY}']")
    if key is None:
        raise InputError(scene_xml, f"has no keyframe {STATIC_KEY!r}")
    key.set("qpos", format_vector(q))
    try:
        current = mujoco.MjModel.from_xml_path(str(scene_xml))
    except ValueError as exc:
        raise InputError(scene_xml, f"MuJoCo cannot load it: {' '.join(str(exc).split())}") from None
    if current.nq != q.size:
        raise InputError(scene_xml, f"the scene has nq = {current.nq}, the keyframe has {q.size} values")
    key.set("ctrl", format_vector(holding_ctrl(scene_xml, q)[0]))          # the servos hold the new pose
    fd, tmp = tempfile.mkstemp(prefix=".scene.xml.partial-", suffix=".xml", dir=scene_xml.parent)
    os.close(fd)
    try:
        tree.write(tmp, encoding="unicode", xml_declaration=False)
        try:
            model = mujoco.MjModel.from_xml_path(tmp)
        except ValueError as exc:
            raise InputError(scene_xml, f"the edited keyframe does not load: {' '.join(str(exc).split())}") from None
        if model.nq != q.size:
            raise InputError(scene_xml, f"the scene has nq = {model.nq}, the keyframe has {q.size} values")
        os.replace(tmp, scene_xml)
    finally:
        Path(tmp).unlink(missing_ok=True)
    return scene_xml
