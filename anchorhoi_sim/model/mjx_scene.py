"""``scene_mjx.xml``: the scene for the GPU simulators MJX (``mujoco.mjx``) and MuJoCo Warp.

MJX computes every candidate contact of every collision pair at every step, and its mesh-mesh
collision is costly in memory (the default scene's 340 hull-hull pairs exhaust a 24 GB machine
under ``jax.jit``); MuJoCo Warp allocates contacts and constraint rows up front. So this variant keeps
the bodies, joints, inertials, actuators, visuals, camera and keyframes of ``scene.xml`` and changes
only what collides:

* the human collides through primitives, one per body: capsules (spheres for short parts) and boxes
  for flat parts (:func:`anchorhoi_sim.model.bodyfit.fit_capsules` ``"primitive"``), whatever
  ``scene.xml`` uses. Against the object each capsule collides through a chain of spheres along its
  segment (:func:`sphere_chain`): MJX's capsule-box collider clips the segment to a box face and
  measures depth along that face's normal, where C MuJoCo (and MuJoCo Warp) take the exact closest
  points, so a thigh over a seat's edge gets a different depth in MJX and the two simulators part
  within a few steps; sphere-box is exact in all three. Against the floor and itself the human keeps
  its capsules (capsule-plane and capsule-capsule agree);
* the object collides through one box per convex hull: the hull's oriented bounding box, in the
  object frame (at most the decomposition's hull count, 16);
* no geom collides by ``contype``/``conaffinity``; the contact pairs are an explicit ``<pair>`` list:
  floor x human, floor x object, human x object, and the human's self pairs the scene does not exclude.
  Each pair has the friction, solref and solimp MuJoCo would mix from its two geoms;
* each key's ``ctrl`` is :func:`~anchorhoi_sim.model.keyframes.holding_ctrl` on these colliders;
* ``<size nconmax njmax>`` hold allocation hints for MuJoCo Warp (:func:`size_hints`); pass them to
  ``mujoco_warp.put_data(m, d, nconmax=m.nconmax, njmax=m.njmax)``.

Inertials are explicit on every body, so the collider swap leaves masses unchanged.
"""

from __future__ import annotations

import xml.etree.ElementTree as ET
from pathlib import Path
from typing import TYPE_CHECKING

import mujoco
import numpy as np
from numpy.typing import NDArray

from anchorhoi_sim.conventions import mat_to_quat
from anchorhoi_sim.model.human import HumanBuild, add_collision_geom
from anchorhoi_sim.model.keyframes import format_vector, holding_ctrl
from anchorhoi_sim.model.mjcf_xml import spec_xml
from anchorhoi_sim.model.object import OBJECT_BODY

if TYPE_CHECKING:
    import trimesh

MJX_MODEL_NAME = "anchorhoi_scene_mjx"
FLOOR = "floor"
OBJECT_COLLIDER = "object_box_{:02d}"
#: Name of sphere ``k`` of the chain standing in for body ``{0}``'s capsule against the object.
CHAIN_SPHERE = "{0}_ball_{1:02d}"
#: m: how far a sphere chain may fall inside its capsule's surface midway between two spheres.
CHAIN_RIDGE = 0.001
#: Contact points budgeted per colliding geom for MuJoCo Warp's ``nconmax`` (a foot box flat on the
#: floor makes 4, a capsule lying on a seat 2, a chair leg on the floor up to 4).
CONTACTS_PER_GEOM = 4
#: Constraint rows of one pyramidal condim-3 contact.
ROWS_PER_CONTACT = 4


def object_boxes(hulls: list[trimesh.Trimesh]) -> list[tuple[NDArray[np.float64], NDArray[np.float64],
                                                               NDArray[np.float64]]]:
    """``(pos (3,), quat w,x,y,z (4,), half sizes (3,))`` in the object frame: each hull's oriented
    bounding box."""
    out = []
    for hull in hulls:
        box = hull.bounding_box_oriented.primitive
        T = np.asarray(box.transform, dtype=float)
        R = T[:3, :3]
        if np.linalg.det(R) < 0:
            R = R @ np.diag([1.0, 1.0, -1.0])
        out.append((T[:3, 3].copy(), mat_to_quat(R), 0.5 * np.asarray(box.extents, dtype=float)))
    return out


def sphere_chain(a: NDArray[np.float64], b: NDArray[np.float64], radius: float,
                 ridge: float = CHAIN_RIDGE) -> NDArray[np.float64]:
    """``(n, 3)`` sphere centres (m) on the segment ``a``-``b``, ends included: spheres of the capsule's
    ``radius`` close enough that their union falls at most ``ridge`` m inside the capsule's surface."""
    spacing = 2.0 * np.sqrt(max(2.0 * radius * ridge - ridge * ridge, 1e-12))
    n = max(2, int(np.ceil(np.linalg.norm(b - a) / spacing)) + 1)
    return a + np.linspace(0.0, 1.0, n)[:, None] * (b - a)


def _mixed(g1: mujoco.MjsGeom, g2: mujoco.MjsGeom) -> dict:
    """Pair parameters as MuJoCo mixes them for a dynamic contact of ``g1`` and ``g2`` (equal solmix):
    max condim and friction, mean solref and solimp."""
    f = np.maximum(np.asarray(g1.friction), np.asarray(g2.friction))
    return {"condim": max(int(g1.condim), int(g2.condim)),
            "friction": [f[0], f[0], f[1], f[2], f[2]],
            "solref": 0.5 * (np.asarray(g1.solref) + np.asarray(g2.solref)),
            "solimp": 0.5 * (np.asarray(g1.solimp) + np.asarray(g2.solimp))}


def size_hints(n_colliding_geoms: int, n_limited_dofs: int, n_chain_spheres: int = 0) -> tuple[int, int]:
    """``(nconmax, njmax)`` for MuJoCo Warp: :data:`CONTACTS_PER_GEOM` contacts per colliding geom and
    one per chain sphere (a sphere touches a box at one point), :data:`ROWS_PER_CONTACT` rows per
    contact plus one row per limited dof."""
    nconmax = CONTACTS_PER_GEOM * n_colliding_geoms + n_chain_spheres
    return nconmax, ROWS_PER_CONTACT * nconmax + n_limited_dofs


def write_mjx_scene(scene_xml: Path, out: Path, human: HumanBuild, joint_origins: dict[str, NDArray[np.float64]],
                    hulls: list[trimesh.Trimesh]) -> Path:
    """Write ``out`` from the bundle's ``scene_xml`` (see the module docstring). ``joint_origins``: each
    human body's rest position (3,) m (body frames are world-aligned at rest); ``hulls``: the object's
    convex hulls in the object frame."""
    spec = mujoco.MjSpec.from_file(str(scene_xml))
    spec.compiler.degree = False
    for geom in spec.geoms:
        geom.contype = 0
        geom.conaffinity = 0
    for ex in list(spec.excludes):
        spec.delete(ex)
    dropped_meshes = set()
    collision_cls = spec.find_default("collision")
    human_geoms, chain = [], []           # chain: the spheres standing in for capsules against the object
    for body, shape in zip(joint_origins, human.primitives):
        name = f"{body}_col"
        old = spec.geom(name)
        if old is not None:
            if old.type == mujoco.mjtGeom.mjGEOM_MESH:
                dropped_meshes.add(old.meshname)
            spec.delete(old)
        geom = add_collision_geom(spec.body(body), name, shape, joint_origins[body], collision_cls)
        geom.contype = geom.conaffinity = 0
        human_geoms.append(geom)
        if geom.type != mujoco.mjtGeom.mjGEOM_CAPSULE:
            continue
        for k, centre in enumerate(sphere_chain(shape.a, shape.b, shape.radius)):
            ball = spec.body(body).add_geom(name=CHAIN_SPHERE.format(body, k), default=collision_cls,
                                            type=mujoco.mjtGeom.mjGEOM_SPHERE, pos=centre - joint_origins[body],
                                            size=[shape.radius, 0, 0])
            ball.contype = ball.conaffinity = 0
            chain.append(ball)
    obj_body = spec.body(OBJECT_BODY)
    obj_cls = spec.find_default("object_collision")
    for g in [g for g in spec.geoms if g.name.startswith("object_hull_")]:
        dropped_meshes.add(g.meshname)
        spec.delete(g)
    obj_geoms = []
    for i, (pos, quat, half) in enumerate(object_boxes(hulls)):
        geom = obj_body.add_geom(name=OBJECT_COLLIDER.format(i), default=obj_cls, type=mujoco.mjtGeom.mjGEOM_BOX,
                                 pos=pos, quat=quat, size=half)
        geom.contype = geom.conaffinity = 0
        obj_geoms.append(geom)
    for mesh in [m for m in spec.meshes if m.name in dropped_meshes]:
        spec.delete(mesh)

    floor = spec.geom(FLOOR)
    excluded = set(human.excluded_pairs) | {(b, a) for a, b in human.excluded_pairs}
    pairs = [(floor, g) for g in human_geoms + obj_geoms]
    against_object = [g for g in human_geoms if g.type != mujoco.mjtGeom.mjGEOM_CAPSULE] + chain
    pairs += [(h, o) for o in obj_geoms for h in against_object]
    pairs += [(a, b) for i, a in enumerate(human_geoms) for b in human_geoms[i + 1:]
              if (a.name[:-4], b.name[:-4]) not in excluded]
    for g1, g2 in pairs:
        spec.add_pair(name=f"{g1.name}__{g2.name}", geomname1=g1.name, geomname2=g2.name, **_mixed(g1, g2))
    n_limited = sum(1 for j in spec.joints if j.type == mujoco.mjtJoint.mjJNT_HINGE and j.range[1] > j.range[0])
    spec.nconmax, spec.njmax = size_hints(1 + len(human_geoms) + len(obj_geoms), n_limited, len(chain))
    spec.modelname = MJX_MODEL_NAME
    root = ET.fromstring(spec_xml(spec))
    for old in root.findall("keyframe"):               # MjSpec writes 6 digits: keep scene.xml's keys as written
        root.remove(old)
    root.extend(ET.parse(scene_xml).getroot().findall("keyframe"))
    ET.indent(root, "  ")
    out.write_text(ET.tostring(root, encoding="unicode") + "\n", encoding="utf-8")
    # each key's ctrl holds its pose on this file's own colliders (a seated key, whose primitives lie
    # inside the skin, drops onto them and keeps its hinge angles)
    keys = root.findall("./keyframe/key")
    if keys:
        qpos = [[float(x) for x in k.get("qpos", "").split()] for k in keys]
        for key, ctrl in zip(keys, holding_ctrl(out, qpos)):
            key.set("ctrl", format_vector(ctrl))
        out.write_text(ET.tostring(root, encoding="unicode") + "\n", encoding="utf-8")
    return out
