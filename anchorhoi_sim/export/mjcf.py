"""MJCF keyframes (format ``mjcf-keyframes``): the run's scene as one model file with a key per frame.

The file is a complete MJCF model: the run's ``scene/scene.xml`` (human, object, floor, camera,
actuators) flattened into one file whose ``<compiler meshdir=...>`` points at the run's
``scene/assets`` relative to the file, followed by ``<keyframe>`` with one ``<key name="frame_00000"
time qpos qvel ctrl>`` per frame. Load it from anywhere with ``MjModel.from_xml_path`` (the relative
path to the scene's assets must stay as exported: keep it inside the run directory, or export it where
it should live). Each key is the frame as a state a simulation can start from and keep
(:func:`~anchorhoi_sim.model.keyframes.static_equilibria`): with the frame's hinges locked, the human
settles onto the floor and the object; where it comes to rest within :data:`MAX_SETTLE` of the
frame, the key is that rest: qpos with the frame's hinge angles and the free bodies' (the human's root,
the object) settled poses (they move by millimetres: a tracked seated pose floats a few millimetres
above the colliders), qvel 0, and ``ctrl`` = the position servos' setpoints that hold it against
gravity and its contacts. Other frames keep their tracked qpos and qvel (finite differences), with the
holding ``ctrl`` where the locked pose came to rest and the hinge angles where it did not (in the air,
mid-step). So a reset to a key and stepping holds the pose instead of sagging onto
the servos' errors or dropping onto the seat; the run's ``motion.npz`` keeps the tracked motion itself.
qpos in MuJoCo order (quaternions w,x,y,z; metres/radians); ``time`` = frame / fps seconds. Numbers are
written with 17 significant digits (exact round trip). The scene's own ``static`` key is not repeated here.
"""

from __future__ import annotations

import os
import xml.etree.ElementTree as ET
from pathlib import Path

import mujoco
import numpy as np

from anchorhoi_sim.errors import InputError
from anchorhoi_sim.export.common import ExportData, write_file_atomic
from anchorhoi_sim.model.keyframes import format_vector, static_equilibria
from anchorhoi_sim.model.mjcf_xml import spec_xml

SUFFIXES = (".xml",)
KEY_PREFIX = "frame_"
MODEL_NAME = "anchorhoi_motion"
#: m: a frame whose locked human comes to rest within this of its tracked root and object positions is
#: written at that rest; one that rocks further (a standing frame tipping onto its other foot) is
#: written as tracked.
MAX_SETTLE = 0.015


def _relative_dir(target: Path, start: Path) -> str:
    """``target`` relative to ``start`` with forward slashes (MJCF paths)."""
    return Path(os.path.relpath(target, start)).as_posix()


def keyframes_xml(data: ExportData, scene_xml: Path, out_dir: Path, progress: bool = False) -> str:
    """The keyframe model text for a file written into ``out_dir`` (its asset paths are relative to it)."""
    spec = mujoco.MjSpec.from_file(str(scene_xml))
    for key in list(spec.keys):
        spec.delete(key)
    scene_dir = scene_xml.parent
    spec.modelname = MODEL_NAME
    root = ET.fromstring(spec_xml(spec))            # written first: to_xml compiles against the scene's paths
    compiler = root.find("compiler")
    if compiler is None:
        compiler = ET.Element("compiler")
        root.insert(0, compiler)
    compiler.set("meshdir", _relative_dir(scene_dir / spec.meshdir, out_dir))          # "" = the scene's directory
    compiler.set("texturedir", _relative_dir(scene_dir / spec.texturedir, out_dir))
    for old in root.findall("keyframe"):
        root.remove(old)
    root.insert(0, ET.Comment(f" anchorhoi-sim motion keyframes: the run's scene with one key per frame; "
                              f"fps={data.fps:.17g}; qpos/qvel in MuJoCo order, quaternions w,x,y,z, SI units; "
                              "a frame whose locked pose comes to rest on its contacts is that rest (hinges as "
                              "tracked, root and object settled, qvel 0) and ctrl = the position setpoints that "
                              "hold it; other frames as tracked. "))
    rest = static_equilibria(scene_xml, data.qpos, progress=progress)
    settled = rest.at_rest & (rest.shift <= MAX_SETTLE)
    qpos = np.where(settled[:, None], rest.qpos, data.qpos)
    qvel = np.where(settled[:, None], 0.0, data.qvel)
    keyframe = ET.SubElement(root, "keyframe")
    for t in range(len(data.qpos)):
        ET.SubElement(keyframe, "key", name=f"{KEY_PREFIX}{t:05d}", time=f"{t / data.fps:.17g}",
                      qpos=format_vector(qpos[t], 17), qvel=format_vector(qvel[t], 17),
                      ctrl=format_vector(rest.ctrl[t], 17))
    ET.indent(root, "  ")
    return ET.tostring(root, encoding="unicode") + "\n"


def write(run, data: ExportData, out: Path, progress: bool = False) -> Path:
    """Write the keyframe model of ``run`` (an :class:`~anchorhoi_sim.run_dir.Run`) to ``out``."""
    text = keyframes_xml(data, run.scene_xml, out.parent.absolute(), progress)
    return write_file_atomic(out, lambda tmp: tmp.write_text(text, encoding="utf-8"))


def read(path: str | Path) -> dict[str, np.ndarray]:
    """``names`` (T,), ``time`` (T,), ``qpos`` (T, nq), ``qvel`` (T, nv), ``ctrl`` (T, nu) of a keyframe file
    (``ctrl`` is empty ``(T, 0)`` for keys without one)."""
    p = Path(path)
    try:
        root = ET.parse(p).getroot()
    except (ET.ParseError, OSError) as exc:
        raise InputError(p, f"not a readable XML file ({exc})") from None
    keys = root.findall("./keyframe/key")
    if not keys:
        raise InputError(p, "holds no <keyframe><key> elements")

    def values(k: ET.Element, name: str) -> list[float]:
        return [float(x) for x in k.get(name, "").split()]

    try:
        return {"names": np.array([k.get("name", "") for k in keys]),
                "time": np.array([float(k.get("time", "0")) for k in keys]),
                "qpos": np.array([values(k, "qpos") for k in keys]),
                "qvel": np.array([values(k, "qvel") for k in keys]),
                "ctrl": np.array([values(k, "ctrl") for k in keys]).reshape(len(keys), -1)}
    except ValueError as exc:
        raise InputError(p, f"bad key values ({exc})") from None
