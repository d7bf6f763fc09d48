"""The robot run's scene bundle: the robot in place of the human, the run's object, floor and camera.

::

    RUN_ROBOT/scene/
      scene.xml      the run's scene.xml with robot.xml included in place of human.xml (no keyframe)
      robot.xml      the robot as MuJoCo compiled it (free root ``root``; world-level geoms, lights
                     and skybox of the robot file dropped: the scene has its own floor)
      object.xml     the run's object, as tracked
      assets/        the object's meshes, and the robot's meshes and textures under assets/robot/
"""

from __future__ import annotations

import shutil
import xml.etree.ElementTree as ET
from pathlib import Path

import mujoco

from anchorhoi_sim.errors import InputError
from anchorhoi_sim.retarget.robot import Robot

ROBOT_XML = "robot.xml"


def _copy_assets(spec: mujoco.MjSpec, assets: Path) -> dict[str, str]:
    """Copy the spec's mesh and texture files to ``assets/robot/``; ``{absolute path: robot/NAME}``."""
    dest = assets / "robot"
    dest.mkdir(parents=True, exist_ok=True)
    used: dict[str, str] = {}
    for item in list(spec.meshes) + list(spec.textures):
        if not item.file or item.file in used:
            continue
        src = Path(item.file)
        name, k = src.name, 1
        while (dest / name).exists():
            name, k = f"{src.stem}_{k}{src.suffix}", k + 1
        shutil.copyfile(src, dest / name)
        used[item.file] = f"robot/{name}"
    return used


def robot_xml(robot: Robot, assets: Path) -> str:
    """The robot's MJCF text for the bundle (its mesh and texture files copied into ``assets``)."""
    spec = robot.spec.copy()
    for geom in list(spec.worldbody.geoms):
        spec.delete(geom)
    for light in list(spec.worldbody.lights):
        spec.delete(light)
    for tex in list(spec.textures):
        if tex.type == mujoco.mjtTexture.mjTEXTURE_SKYBOX:
            spec.delete(tex)
    for key in list(spec.keys):
        spec.delete(key)
    files = _copy_assets(spec, assets)
    root = ET.fromstring(spec.to_xml())
    compiler = root.find("compiler")
    if compiler is None:
        compiler = ET.SubElement(root, "compiler")
        root.remove(compiler)
        root.insert(0, compiler)
    compiler.set("meshdir", "assets")
    compiler.set("texturedir", "assets")
    for tag in ("mesh", "texture", "hfield", "skin"):
        for e in root.iter(tag):
            if e.get("file") in files:
                e.set("file", files[e.get("file")])
    ET.indent(root)
    return ET.tostring(root, encoding="unicode") + "\n"


def write_robot_scene(robot: Robot, run_scene: Path, out: Path) -> Path:
    """Write ``out`` (a new scene directory) from ``robot`` and the run's ``run_scene`` directory;
    returns ``out/scene.xml``."""
    src_xml = run_scene / "scene.xml"
    try:
        root = ET.parse(src_xml).getroot()
    except (OSError, ET.ParseError) as exc:
        raise InputError(src_xml, f"not a readable scene ({exc.__class__.__name__})") from None
    includes = [e for e in root.findall("include")]
    if not any(e.get("file") == "human.xml" for e in includes) or not any(e.get("file") == "object.xml" for e in includes):
        raise InputError(src_xml, "does not include human.xml and object.xml; not a run of 'track'")
    out.mkdir(parents=True)
    assets = out / "assets"
    assets.mkdir()
    for e in includes:
        if e.get("file") == "human.xml":
            e.set("file", ROBOT_XML)
    for key in root.findall("keyframe"):
        root.remove(key)
    obj = ET.parse(run_scene / "object.xml").getroot()
    for mesh in obj.iter("mesh"):
        f = mesh.get("file")
        if f:
            shutil.copyfile(run_scene / "assets" / f, assets / f)
    shutil.copyfile(run_scene / "object.xml", out / "object.xml")
    (out / ROBOT_XML).write_text(robot_xml(robot, assets), encoding="utf-8")
    ET.indent(root)
    (out / "scene.xml").write_text(ET.tostring(root, encoding="unicode") + "\n", encoding="utf-8")
    return out / "scene.xml"
