"""Load a user's robot: MJCF or URDF, mesh paths resolved as the file means them, a free root.

* MJCF (``.xml``): MuJoCo resolves ``meshdir`` / ``assetdir`` against the file's directory. The root
  body must carry a free joint (a fixed-base robot cannot follow a moving human).
* URDF (``.urdf``): MuJoCo's URDF import. Mesh ``filename``s are resolved as URDF means them, before
  MuJoCo sees them: relative to the URDF file, ``package://NAME/rest`` against the nearest ancestor
  directory named ``NAME`` (else the URDF's directory), ``file://`` and absolute paths as they are. A
  ``<mujoco><compiler meshdir=...>`` block is dropped (the resolved paths are absolute; keeping it
  would double the directory). URDF has no floating root joint in MuJoCo's import, so the root link
  gets a free joint (the URDF convention: the root link is the floating base). Joint velocity limits
  (``<limit velocity=...>``, rad/s) are read from the URDF (MuJoCo drops them).

The free root joint is renamed ``root`` (the human scene's name, which ``export`` reads).
"""

from __future__ import annotations

import os
import xml.etree.ElementTree as ET
from dataclasses import dataclass, field
from pathlib import Path

import mujoco

from anchorhoi_sim.errors import InputError

ROOT_JOINT = "root"


@dataclass
class Robot:
    """A loaded robot: its spec (free root named ``root``, mesh files absolute), compiled model and
    per-hinge velocity limits (rad/s, ``nan`` where the file gives none)."""

    path: Path
    spec: mujoco.MjSpec
    model: mujoco.MjModel
    root_body: str
    velocity_limits: dict[str, float] = field(default_factory=dict)
    original_root_joint: str = ""


def _one_line(exc: Exception) -> str:
    return " ".join(str(exc).split())


def resolve_urdf_mesh(filename: str, urdf: Path) -> Path:
    """The file a URDF mesh ``filename`` means (see the module docstring)."""
    if filename.startswith("file://"):
        return Path(filename[len("file://"):])
    if filename.startswith("package://"):
        pkg, _, rest = filename[len("package://"):].partition("/")
        for parent in urdf.resolve().parents:
            if parent.name == pkg:
                return parent / rest
            if (parent / pkg).is_dir():
                return parent / pkg / rest
        return urdf.parent / rest
    p = Path(filename)
    return p if p.is_absolute() else urdf.parent / p


def _urdf_text(urdf: Path) -> tuple[str, dict[str, float]]:
    """URDF text with absolute mesh paths and no meshdir; velocity limits by joint name."""
    try:
        root = ET.fromstring(urdf.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, ET.ParseError) as exc:
        raise InputError(urdf, f"not a readable URDF ({_one_line(exc)})") from None
    if root.tag != "robot":
        raise InputError(urdf, f"not a URDF (root element <{root.tag}>, expected <robot>)")
    for compiler in root.iter("compiler"):
        for key in ("meshdir", "assetdir"):
            compiler.attrib.pop(key, None)
    for mesh in root.iter("mesh"):
        name = mesh.get("filename")
        if name is None:
            continue
        path = resolve_urdf_mesh(name, urdf)
        if not path.is_file():
            raise InputError(urdf, f"mesh {name!r} not found (looked for {path})")
        mesh.set("filename", str(path.resolve()))
    vel = {}
    for joint in root.iter("joint"):
        lim = joint.find("limit")
        if lim is not None and lim.get("velocity") is not None:
            try:
                vel[joint.get("name", "")] = float(lim.get("velocity"))
            except ValueError:
                raise InputError(urdf, f"joint {joint.get('name')!r}: bad velocity limit {lim.get('velocity')!r}") from None
    return ET.tostring(root, encoding="unicode"), vel


def _free_joint(body: mujoco.MjsBody):
    for j in body.joints:
        if j.type == mujoco.mjtJoint.mjJNT_FREE:
            return j
    return None


def load_robot(path: str | os.PathLike[str]) -> Robot:
    """Load ``path`` (``.xml`` MJCF or ``.urdf``); every problem is one :class:`InputError`."""
    path = Path(os.path.abspath(path))
    if not path.is_file():
        raise InputError(path, "robot file not found")
    suffix = path.suffix.lower()
    vel: dict[str, float] = {}
    try:
        if suffix == ".urdf":
            text, vel = _urdf_text(path)
            spec = mujoco.MjSpec.from_string(text)
        elif suffix == ".xml":
            spec = mujoco.MjSpec.from_file(str(path))
        else:
            raise InputError(path, "expected a robot model ending in .xml (MJCF) or .urdf")
    except ValueError as exc:
        raise InputError(path, f"MuJoCo cannot load it: {_one_line(exc)}") from None
    bodies = list(spec.worldbody.bodies)
    if len(bodies) != 1:
        raise InputError(path, f"expected one root body under the world, found {len(bodies)}")
    root = bodies[0]
    free = _free_joint(root)
    original = ""
    if free is None:
        if suffix != ".urdf":
            raise InputError(path, f"root body {root.name!r} has no free joint; a fixed-base robot cannot "
                                   "follow the human (add <freejoint/> to it)")
        free = root.add_freejoint()
    else:
        original = free.name
    free.name = ROOT_JOINT
    # mesh files made absolute against the model's own mesh directory (the scene is written elsewhere)
    meshdir = Path(spec.meshdir) if spec.meshdir else Path()
    for mesh in spec.meshes:
        if mesh.file:
            f = Path(mesh.file)
            if not f.is_absolute():
                f = (path.parent / meshdir / f) if not meshdir.is_absolute() else meshdir / f
            if not f.is_file():
                raise InputError(path, f"mesh {mesh.name or mesh.file!r} not found (looked for {f})")
            mesh.file = str(f.resolve())
    spec.meshdir = ""
    try:
        model = spec.compile()
    except ValueError as exc:
        raise InputError(path, f"MuJoCo cannot compile it: {_one_line(exc)}") from None
    hinges = [model.joint(j).name for j in range(model.njnt) if model.jnt_type[j] == mujoco.mjtJoint.mjJNT_HINGE]
    if not hinges:
        raise InputError(path, "has no hinge joints to retarget")
    bad = [model.joint(j).name for j in range(model.njnt)
           if model.jnt_type[j] in (mujoco.mjtJoint.mjJNT_BALL, mujoco.mjtJoint.mjJNT_SLIDE)
           or (model.jnt_type[j] == mujoco.mjtJoint.mjJNT_FREE and j != 0)]
    if bad:
        raise InputError(path, f"joints other than one free root and hinges are not supported: {', '.join(bad[:4])}")
    return Robot(path, spec, model, root.name, {h: vel.get(h, float("nan")) for h in hinges}, original)
