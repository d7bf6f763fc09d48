"""The human as an ``mujoco.MjSpec``: kinematic tree, collision capsules, masses, sites, actuators.

Bodies are named after SMPL-X joints and sit at the rest joint positions; body frames are
world-aligned at rest (see :mod:`anchorhoi_sim.model.joints` for the hinge convention). The root body
``pelvis`` carries the free joint ``root``.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from importlib import resources
from pathlib import Path
from typing import TYPE_CHECKING

import mujoco
import numpy as np
from numpy.typing import NDArray

from anchorhoi_sim.avatar.rig import RiggedAvatar
from anchorhoi_sim.avatar.skeleton import NOMINAL_HEIGHT, tree_distance
from anchorhoi_sim.conventions import mat_to_quat
from anchorhoi_sim.model.bodyfit import (
    DEFAULT_COLLISION,
    BodyInertial,
    Capsule,
    CollisionShape,
    Hull,
    body_inertials,
    fit_capsules,
    set_explicit_inertial,
)
from anchorhoi_sim.model.joints import JOINT_SPECS, ROOT_JOINT

if TYPE_CHECKING:                                   # trimesh loads in 0.5 s: only where meshes are made
    import trimesh

#: Bodies closer than this in the kinematic tree never collide with each other (parent/child,
#: siblings, grandparent/grandchild): their capsules overlap by construction at the shared joints.
SELF_COLLISION_MIN_TREE_DISTANCE = 3
#: A fitted capsule shorter than this (half length, metres) is written as a sphere.
MIN_CAPSULE_HALF_LENGTH = 1e-3
#: Damping ratio of each position servo about its joint's rest-pose inertia (see :func:`servo_damping`).
SERVO_DAMPING_RATIO = 1.0


def template_path(name: str) -> Path:
    """Path of an MJCF template shipped in ``anchorhoi_sim.mjcf``."""
    return Path(str(resources.files("anchorhoi_sim.mjcf").joinpath(name)))


def load_data_json(name: str) -> dict:
    return json.loads(resources.files("anchorhoi_sim.data").joinpath(name).read_text())


@dataclass(frozen=True)
class HumanBuild:
    """What the human build produced besides the spec (used by the bundle writer and tests)."""

    spec: mujoco.MjSpec
    capsules: list[CollisionShape]
    inertials: list[BodyInertial]
    excluded_pairs: list[tuple[str, str]]
    meshes: dict[str, trimesh.Trimesh]          # asset file name -> mesh in its body frame
    rest_qpos: NDArray[np.float64]              # (7 + n_hinges,) root at the rest pelvis, hinges 0
    primitives: list[CollisionShape]            # capsules/boxes per body (the GPU-simulator scene's colliders)


def _lowest_point(shape: CollisionShape) -> float:
    """Lowest z (m) of a collision shape at rest."""
    if isinstance(shape, Capsule):
        return min(shape.a[2], shape.b[2]) - shape.radius
    if isinstance(shape, Hull):
        return float(shape.vertices[:, 2].min())
    return float(shape.center[2] - np.abs(shape.axes[2]) @ shape.half_sizes)


def excluded_body_pairs(avatar: RiggedAvatar) -> list[tuple[str, str]]:
    """Body pairs that must not collide, derived from the kinematic tree."""
    pairs = []
    n = avatar.num_joints
    for a in range(n):
        for b in range(a + 1, n):
            if tree_distance(avatar.parents, a, b) < SELF_COLLISION_MIN_TREE_DISTANCE:
                pairs.append((avatar.joint_names[a], avatar.joint_names[b]))
    return pairs


def _visual_pieces(avatar: RiggedAvatar) -> dict[str, trimesh.Trimesh]:
    """The skin split by skin-weight partition into one rigid piece per body, in body frames."""
    import trimesh

    part = avatar.partition()
    owner = np.array([np.bincount(row, minlength=avatar.num_joints).argmax() for row in part[avatar.faces]])
    pieces = {}
    for j, name in enumerate(avatar.joint_names):
        faces = avatar.faces[owner == j]
        if len(faces) == 0:
            continue
        piece = trimesh.Trimesh(avatar.vertices - avatar.joints[j], faces, process=False)
        piece.remove_unreferenced_vertices()
        pieces[f"human_{name}.obj"] = piece
    return pieces


def keypoint_site_positions(avatar: RiggedAvatar) -> dict[str, tuple[str, NDArray[np.float64]]]:
    """``{site name: (body, world rest position)}`` for every OpenPose keypoint (COCO-18 ∪ BODY_25)."""
    table = load_data_json("openpose_sites.json")
    scale = avatar.height / NOMINAL_HEIGHT
    out = {}
    for kp, d in table["sites"].items():
        pos = sum(w * avatar.joints[avatar.joint_index(j)] for j, w in d["joints"].items())
        out[table["site_prefix"] + kp] = (d["body"], pos + np.asarray(d["offset"], dtype=float) * scale)
    return out


def contact_region_vertices(avatar: RiggedAvatar) -> dict[str, NDArray[np.int_]]:
    """``{region: vertex indices}`` of the contact-candidate regions in ``contact_regions.json``."""
    import trimesh

    table = load_data_json("contact_regions.json")["regions"]
    part = avatar.partition()
    normals = trimesh.Trimesh(avatar.vertices, avatar.faces, process=False).vertex_normals
    out = {}
    for region, d in table.items():
        ids = [avatar.joint_index(b) for b in d["bodies"]]
        mask = np.isin(part, ids)
        if "normal" in d:
            mask &= normals @ np.asarray(d["normal"], dtype=float) >= float(d["min_cos"])
        out[region] = np.flatnonzero(mask)
    return out


def add_collision_geom(body: mujoco.MjsBody, name: str, shape: CollisionShape, origin: NDArray[np.float64],
                       default: mujoco.MjsDefault, meshname: str | None = None) -> mujoco.MjsGeom:
    """Add ``shape`` (world rest coordinates) to ``body`` whose frame sits at ``origin`` (3,) m, world-aligned:
    a capsule (a sphere when shorter than :data:`MIN_CAPSULE_HALF_LENGTH`), a box, or a hull (the mesh
    ``meshname``)."""
    if isinstance(shape, Hull):
        if meshname is None:
            raise ValueError(f"{name}: a hull needs its mesh name")
        return body.add_geom(name=name, default=default, type=mujoco.mjtGeom.mjGEOM_MESH, meshname=meshname)
    if isinstance(shape, Capsule) and shape.half_length < MIN_CAPSULE_HALF_LENGTH:
        return body.add_geom(name=name, default=default, type=mujoco.mjtGeom.mjGEOM_SPHERE,
                             pos=shape.center - origin, size=[shape.radius, 0, 0])
    if isinstance(shape, Capsule):
        return body.add_geom(name=name, default=default, type=mujoco.mjtGeom.mjGEOM_CAPSULE,
                             fromto=np.concatenate([shape.a - origin, shape.b - origin]), size=[shape.radius, 0, 0])
    return body.add_geom(name=name, default=default, type=mujoco.mjtGeom.mjGEOM_BOX, pos=shape.center - origin,
                         quat=mat_to_quat(shape.axes), size=shape.half_sizes)


def rest_inertia(spec: mujoco.MjSpec) -> dict[str, float]:
    """kg m^2: each hinge's joint-space inertia at the rest pose (the diagonal of the mass matrix: the
    subtree's inertia about the hinge axis with the other joints held), from the bodies' explicit
    inertials (the geoms and meshes are left out of the compile)."""
    bare = spec.copy()
    for geom in list(bare.geoms):
        bare.delete(geom)
    for mesh in list(bare.meshes):
        bare.delete(mesh)
    model = bare.compile()
    data = mujoco.MjData(model)
    mujoco.mj_fwdPosition(model, data)
    M = np.zeros((model.nv, model.nv))
    mujoco.mj_fullM(model, data, M)
    return {model.joint(j).name: float(M[model.jnt_dofadr[j], model.jnt_dofadr[j]]) for j in range(model.njnt)
            if model.jnt_type[j] == mujoco.mjtJoint.mjJNT_HINGE}


def servo_damping(kp: float, inertia: float, joint_damping: float) -> float:
    """N m s / rad: the servo's velocity gain ``kv``, so that with the joint's own damping the servo is
    damped at :data:`SERVO_DAMPING_RATIO` about ``inertia`` (``2 zeta sqrt(kp I)``), and never below
    ``0.2 sqrt(kp)``. Light distal joints (wrists, feet) keep the floor; the trunk, hips and shoulders,
    which carry a heavy subtree, would otherwise swing on their servos for seconds after a disturbance."""
    return max(0.2 * kp ** 0.5, 2.0 * SERVO_DAMPING_RATIO * (kp * inertia) ** 0.5 - joint_damping)


def build_human_spec(avatar: RiggedAvatar, density: float | None = 1000.0,
                     total_mass: float | None = None, collision: str = DEFAULT_COLLISION) -> HumanBuild:
    """Build the human ``MjSpec`` from ``avatar`` (starts from the ``mjcf/human.xml`` template).

    ``collision``: ``"primitive"`` (capsules, boxes for flat parts) or ``"hull"`` (convex hull per body).
    """
    import trimesh

    spec = mujoco.MjSpec.from_file(str(template_path("human.xml")))
    spec.compiler.degree = False
    spec.modelname = "human"
    capsules = fit_capsules(avatar, collision)
    inertials = body_inertials(avatar, capsules, density=density, total_mass=total_mass)
    visuals = _visual_pieces(avatar)
    hull_meshes = {f"human_{avatar.joint_names[j]}_col.obj": trimesh.Trimesh(c.vertices - avatar.joints[j], c.faces)
                   for j, c in enumerate(capsules) if isinstance(c, Hull)}
    human_cls = spec.find_default("human")
    visual_cls = spec.find_default("visual")
    collision_cls = spec.find_default("collision")
    keypoint_cls = spec.find_default("keypoint")
    region_cls = spec.find_default("contact_region")

    for fname in visuals:
        spec.add_mesh(name=fname[:-4], file=fname, inertia=mujoco.mjtMeshInertia.mjMESH_INERTIA_SHELL)
    for fname in hull_meshes:
        spec.add_mesh(name=fname[:-4], file=fname, inertia=mujoco.mjtMeshInertia.mjMESH_INERTIA_CONVEX)

    bodies: dict[str, mujoco.MjsBody] = {}
    for j, name in enumerate(avatar.joint_names):
        p = int(avatar.parents[j])
        parent = spec.worldbody if p < 0 else bodies[avatar.joint_names[p]]
        pos = avatar.joints[j] - (0.0 if p < 0 else avatar.joints[p])
        body = parent.add_body(name=name, pos=pos, childclass=human_cls.name)
        bodies[name] = body
        if p < 0:
            body.add_freejoint(name=ROOT_JOINT)
        else:
            js = JOINT_SPECS[name]
            for axis in js.order:
                vec = {"x": [1.0, 0, 0], "y": [0, 1.0, 0], "z": [0, 0, 1.0]}[axis]
                body.add_joint(name=f"{name}_{axis}", type=mujoco.mjtJoint.mjJNT_HINGE, axis=vec,
                               range=js.range_rad(axis), damping=js.damping)
        cap, inert = capsules[j], inertials[j]
        add_collision_geom(body, f"{name}_col", cap, avatar.joints[j], collision_cls, meshname=f"human_{name}_col")
        if f"human_{name}.obj" in visuals:
            body.add_geom(name=f"{name}_vis", default=visual_cls, type=mujoco.mjtGeom.mjGEOM_MESH,
                          meshname=f"human_{name}")
        set_explicit_inertial(body, inert.mass, inert.com - avatar.joints[j], inert.inertia)

    for site, (body, pos) in keypoint_site_positions(avatar).items():
        bodies[body].add_site(name=site, default=keypoint_cls, pos=pos - avatar.joints[avatar.joint_index(body)])

    part = avatar.partition()
    for region, vids in contact_region_vertices(avatar).items():
        if len(vids) == 0:
            continue
        counts = np.bincount(part[vids], minlength=avatar.num_joints)
        j = int(counts.argmax())
        pts = avatar.vertices[vids[part[vids] == j]]
        center = pts.mean(axis=0)
        radius = float(np.sqrt(((pts - center) ** 2).sum(axis=1).mean()))
        bodies[avatar.joint_names[j]].add_site(name=f"contact_{region}", default=region_cls,
                                               pos=center - avatar.joints[j], size=[max(radius, 0.01), 0, 0])

    excluded = excluded_body_pairs(avatar)
    for a, b in excluded:
        spec.add_exclude(name=f"exclude_{a}__{b}", bodyname1=a, bodyname2=b)

    inertia = rest_inertia(spec)
    for j, name in enumerate(avatar.joint_names):
        if avatar.parents[j] < 0:
            continue
        js = JOINT_SPECS[name]
        for axis in js.order:
            hinge = f"{name}_{axis}"
            act = spec.add_actuator(name=hinge, target=hinge, trntype=mujoco.mjtTrn.mjTRN_JOINT,
                                    default=spec.find_default("human"))
            act.set_to_position(kp=js.kp, kv=servo_damping(js.kp, inertia[hinge], js.damping))
            act.ctrlrange = js.range_rad(axis)
            act.forcerange = [-2.0 * js.kp, 2.0 * js.kp]

    n_hinges = 3 * (avatar.num_joints - 1)
    # Stand the rest pose on the floor: lift the root until no capsule dips below z = 0.
    lowest = min(_lowest_point(c) for c in capsules)
    root = avatar.joints[0] + np.array([0.0, 0.0, max(0.0, -lowest)])
    rest_qpos = np.concatenate([root, [1.0, 0, 0, 0], np.zeros(n_hinges)])
    primitives = capsules if collision == "primitive" else fit_capsules(avatar, "primitive")
    return HumanBuild(spec, capsules, inertials, excluded, {**visuals, **hull_meshes}, rest_qpos, primitives)
