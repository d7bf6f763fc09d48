"""Write the MuJoCo scene bundle (Menagerie layout) for an avatar and an object.

::

    scene/
      scene.xml        includes human.xml and object.xml; floor, lights, camera, keyframe "static"
                       (qpos, and ctrl = the servo setpoints that hold it: keyframes.holding_ctrl)
      human.xml        the human (kinematic tree, colliders, sites, actuators, excludes); attachable
      object.xml       the object (free body, visual mesh, convex hulls); attachable
      scene_mjx.xml    the same scene flattened for MJX / MuJoCo Warp: primitive colliders (human
                       capsules/boxes, one box per object hull), explicit <pair>s only, <size> hints
                       (anchorhoi_sim.model.mjx_scene)
      assets/          meshes (OBJ)
      anchorhoi_sim.json   manifest: what was built from what

The directory is written to a staging name and renamed at the end: complete or absent.
"""

from __future__ import annotations

import time
import xml.etree.ElementTree as ET
from dataclasses import dataclass
from pathlib import Path

import mujoco
import numpy as np
from numpy.typing import NDArray

from anchorhoi_sim.avatar.rig import RiggedAvatar
from anchorhoi_sim.model.bodyfit import DEFAULT_COLLISION
from anchorhoi_sim.model.human import build_human_spec, template_path
from anchorhoi_sim.model.keyframes import format_vector, holding_ctrl
from anchorhoi_sim.model.mjcf_xml import write_spec
from anchorhoi_sim.model.mjx_scene import write_mjx_scene
from anchorhoi_sim.model.object import OBJECT_BODY, ObjectBuild, build_object_spec
from anchorhoi_sim.outputs import staged_directory

STATIC_KEY = "static"
MJX_SCENE = "scene_mjx.xml"
DEFAULT_CAMERA = "anchor_cam"
#: Gap between the human's rest bounding box and a default-placed object, metres.
DEFAULT_OBJECT_GAP = 0.35


@dataclass(frozen=True)
class SceneInfo:
    """Summary of a written scene bundle."""

    directory: Path
    scene_xml: Path
    nq: int
    nv: int
    nbody: int
    human_mass: float
    object_mass: float
    keyframe_qpos: NDArray[np.float64]


def default_object_pose(avatar: RiggedAvatar, asset) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Object position and w,x,y,z quaternion for a scene without a static HOI: upright, resting on
    the floor, in front of the human (+X) and clear of it."""
    lo, hi = asset.mesh.bounds
    front = avatar.vertices[:, 0].max()
    center_y = 0.5 * (lo[1] + hi[1])
    pos = np.array([front + DEFAULT_OBJECT_GAP - lo[0], -center_y, -lo[2]])
    return pos, np.array([1.0, 0.0, 0.0, 0.0])


def _camera_element(camera, name: str) -> ET.Element:
    """The ``<camera>`` MJCF element for an OpenCV camera (via the keypoints camera converter)."""
    from anchorhoi_sim.keypoints.camera import add_mujoco_camera

    scratch = mujoco.MjSpec()
    scratch.compiler.degree = False
    add_mujoco_camera(scratch, camera, name=name)
    root = ET.fromstring(scratch.to_xml())
    element = root.find("./worldbody/camera")
    assert element is not None
    return element


def _default_camera_element(name: str) -> ET.Element:
    """A camera 3.5 m in front of the human, looking at the pelvis."""
    return ET.Element("camera", name=name, mode="fixed", pos="3.5 0 1.1", xyaxes="0 1 0 -0.08 0 1", fovy="45")


def _write_scene_xml(path: Path, camera_el: ET.Element, qpos: NDArray[np.float64],
                     offscreen: tuple[int, int], ctrl: NDArray[np.float64] | None = None) -> None:
    """``scene.xml`` from the template: camera, offscreen size, keyframe ``static`` (``qpos`` and,
    when given, ``ctrl``: the actuator setpoints that hold it)."""
    tree = ET.parse(template_path("scene.xml"))
    root = tree.getroot()
    root.find("worldbody").append(camera_el)
    glob = root.find("./visual/global")
    glob.set("offwidth", str(max(int(glob.get("offwidth")), offscreen[0])))
    glob.set("offheight", str(max(int(glob.get("offheight")), offscreen[1])))
    keyframe = ET.SubElement(root, "keyframe")
    key = ET.SubElement(keyframe, "key", name=STATIC_KEY, qpos=format_vector(qpos))
    if ctrl is not None:
        key.set("ctrl", format_vector(ctrl))
    ET.indent(tree, "  ")
    tree.write(path, encoding="unicode", xml_declaration=False)


def write_scene(avatar: RiggedAvatar, asset, out_dir: str | Path, *, camera=None, density: float | None = 1000.0,
                total_mass: float | None = None, collision: str = DEFAULT_COLLISION,
                object_pose: tuple[NDArray, NDArray] | None = None,
                human_qpos: NDArray[np.float64] | None = None, overwrite: bool = False,
                provenance: dict | None = None) -> SceneInfo:
    """Build and write the scene bundle; returns a summary. ``asset`` is an ``ObjectAsset``.

    Args:
        camera: an OpenCV ``PinholeCamera`` (``None`` gives a default front camera).
        density / total_mass: human body density (kg/m^3) or target total mass (kg).
        collision: human collision shapes, ``"primitive"`` (capsules/boxes) or ``"hull"`` (convex hulls).
        object_pose: ``(position (3,), quaternion w,x,y,z (4,))`` for the keyframe; default in front.
        human_qpos: human part of the keyframe (root pos, root quat, hinges); default rest pose.
    """
    t0 = time.perf_counter()
    human = build_human_spec(avatar, density=density, total_mass=total_mass, collision=collision)
    obj: ObjectBuild = build_object_spec(asset)
    pos, quat = object_pose if object_pose is not None else default_object_pose(avatar, asset)
    hq = human.rest_qpos if human_qpos is None else np.asarray(human_qpos, dtype=float)
    qpos = np.concatenate([hq, np.asarray(pos, float), np.asarray(quat, float)])
    camera_el = _camera_element(camera, camera.name if getattr(camera, "name", None) else DEFAULT_CAMERA) \
        if camera is not None else _default_camera_element(DEFAULT_CAMERA)
    offscreen = (int(camera.width), int(camera.height)) if camera is not None else (0, 0)

    manifest = {
        "avatar": {"name": avatar.name, "rest_offset_m": [float(v) for v in avatar.rest_offset],
                   "rest_pelvis_m": [float(v) for v in avatar.joints[0]],
                   **{k: v for k, v in avatar.source.items() if isinstance(v, (str, int, float, bool, list))},
                   # a mannequin's bone lengths and offsets: later commands rebuild the same avatar
                   **{k: avatar.source[k] for k in ("bone_lengths", "bone_offsets")
                      if avatar.name == "mannequin" and avatar.source.get(k)}},
        "object": {k: v for k, v in asset.source.items() if isinstance(v, (str, int, float, bool, list))},
        "human_density": density, "human_total_mass": total_mass, "human_collision": collision,
        "joint_convention": "3 hinges per joint, intrinsic Euler order per joint (see human.xml joint order); "
                            "root free joint; quaternions w,x,y,z; Z-up; metres",
    }
    if provenance:
        manifest.update(provenance)
    with staged_directory(out_dir, kind="scene", overwrite=overwrite, manifest=manifest) as stage:
        assets = stage / "assets"
        assets.mkdir()
        for fname, mesh in {**human.meshes, **obj.meshes}.items():
            mesh.export(assets / fname)
        for spec, name in ((human.spec, "human.xml"), (obj.spec, "object.xml")):
            spec.modelfiledir = str(stage)
            write_spec(spec, stage / name)
        scene_xml = stage / "scene.xml"
        _write_scene_xml(scene_xml, camera_el, qpos, offscreen)
        # the key's ctrl (the servo setpoints that hold its pose) needs the compiled scene: write it again with it
        _write_scene_xml(scene_xml, camera_el, qpos, offscreen, holding_ctrl(scene_xml, qpos)[0])
        model = mujoco.MjModel.from_xml_path(str(scene_xml))
        origins = {name: avatar.joints[j] for j, name in enumerate(avatar.joint_names)}
        write_mjx_scene(scene_xml, stage / MJX_SCENE, human, origins, list(asset.hulls))
        obj_id = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, OBJECT_BODY)
        human_mass = float(model.body_subtreemass[mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, "pelvis")])
        info = SceneInfo(Path(out_dir).absolute(), Path(out_dir).absolute() / "scene.xml", model.nq, model.nv,
                         model.nbody, human_mass, float(model.body_subtreemass[obj_id]), qpos)
    _ = time.perf_counter() - t0
    return info
