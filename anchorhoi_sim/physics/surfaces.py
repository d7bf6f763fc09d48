"""Per-frame kinematics of a run and the surfaces the checks measure, read from the compiled scene.

The human surface is the visual mesh geoms ``<body>_vis`` (the avatar's rest skin split per body,
``RUN/scene/assets/human_<body>.obj``) moved rigidly by their bodies' world poses (a scene without
them, the robot of a ``retarget`` run: its collision geoms, primitives triangulated); the object surface
is the visual geom ``object_visual`` (the full-resolution mesh, possibly open) and its collision
hulls ``object_hull_NN`` (watertight, convex). Vertices are taken from the compiled ``MjModel`` and
its geom offsets, so whatever MuJoCo re-centres is accounted for.
"""

from __future__ import annotations

from dataclasses import dataclass

import mujoco
import numpy as np
from numpy.typing import NDArray

from anchorhoi_sim.conventions import quat_to_mat
from anchorhoi_sim.model.object import OBJECT_BODY


@dataclass(frozen=True)
class Piece:
    """One rigid mesh in its body's frame."""

    name: str
    body: int                          # MuJoCo body id
    vertices: NDArray[np.float64]      # (N, 3) m, body frame
    faces: NDArray[np.int_]            # (F, 3)


@dataclass(frozen=True)
class Trajectory:
    """World poses of every body per frame (``mj_kinematics`` of each qpos)."""

    fps: float
    qpos: NDArray[np.float64]          # (T, nq)
    xpos: NDArray[np.float64]          # (T, nbody, 3) m
    xmat: NDArray[np.float64]          # (T, nbody, 3, 3)

    @property
    def num_frames(self) -> int:
        return int(self.qpos.shape[0])


def trajectory(model: mujoco.MjModel, qpos: NDArray[np.float64], fps: float) -> Trajectory:
    """Body world poses for every row of ``qpos`` ``(T, nq)``."""
    data = mujoco.MjData(model)
    T = len(qpos)
    xpos = np.empty((T, model.nbody, 3))
    xmat = np.empty((T, model.nbody, 3, 3))
    for t in range(T):
        data.qpos[:] = qpos[t]
        mujoco.mj_kinematics(model, data)
        xpos[t] = data.xpos
        xmat[t] = data.xmat.reshape(-1, 3, 3)
    return Trajectory(float(fps), np.asarray(qpos, float), xpos, xmat)


def mesh_geom_piece(model: mujoco.MjModel, geom: int) -> Piece:
    """The mesh of mesh geom ``geom`` in its body's frame."""
    mid = int(model.geom_dataid[geom])
    va, vn = model.mesh_vertadr[mid], model.mesh_vertnum[mid]
    fa, fn = model.mesh_faceadr[mid], model.mesh_facenum[mid]
    verts = model.mesh_vert[va:va + vn].astype(float)
    faces = model.mesh_face[fa:fa + fn].astype(np.int64)
    R = quat_to_mat(model.geom_quat[geom])
    return Piece(model.geom(geom).name, int(model.geom_bodyid[geom]), verts @ R.T + model.geom_pos[geom], faces)


def _mesh_geoms(model: mujoco.MjModel) -> list[int]:
    return [g for g in range(model.ngeom) if model.geom_type[g] == mujoco.mjtGeom.mjGEOM_MESH]


def human_pieces(model: mujoco.MjModel, human_bodies: list[int]) -> list[Piece]:
    """Visual skin pieces ``<body>_vis`` of the human bodies; a scene without them (a robot run of
    ``retarget``) is measured on its collision geoms instead (:func:`collision_pieces`)."""
    bodies = set(human_bodies)
    skin = [mesh_geom_piece(model, g) for g in _mesh_geoms(model)
            if model.geom_bodyid[g] in bodies and model.geom(g).name.endswith("_vis")]
    return skin or collision_pieces(model, human_bodies)


def _primitive_mesh(model: mujoco.MjModel, geom: int):
    """A triangle mesh of primitive geom ``geom`` in its own frame (trimesh), or None (plane, hfield)."""
    import trimesh

    G = mujoco.mjtGeom
    kind, size = int(model.geom_type[geom]), model.geom_size[geom]
    if kind == G.mjGEOM_SPHERE:
        return trimesh.creation.icosphere(subdivisions=2, radius=float(size[0]))
    if kind == G.mjGEOM_ELLIPSOID:
        mesh = trimesh.creation.icosphere(subdivisions=2, radius=1.0)
        mesh.vertices = mesh.vertices * size[:3]
        return mesh
    if kind == G.mjGEOM_CAPSULE:
        return trimesh.creation.capsule(height=2 * float(size[1]), radius=float(size[0]), count=[12, 12])
    if kind == G.mjGEOM_CYLINDER:
        return trimesh.creation.cylinder(radius=float(size[0]), height=2 * float(size[1]), sections=16)
    if kind == G.mjGEOM_BOX:
        return trimesh.creation.box(extents=2 * size[:3])
    return None


def collision_pieces(model: mujoco.MjModel, bodies: list[int]) -> list[Piece]:
    """The collision geoms (contype or conaffinity set) of ``bodies`` as meshes in their bodies' frames:
    mesh geoms as the convex hulls MuJoCo collides, primitives triangulated (spheres and ellipsoids
    162 vertices, capsules and cylinders 12-16 around). The surface of a body whose scene carries no skin (a robot)."""
    keep, out = set(bodies), []
    for g in range(model.ngeom):
        if model.geom_bodyid[g] not in keep or not (model.geom_contype[g] or model.geom_conaffinity[g]):
            continue
        if model.geom_type[g] == mujoco.mjtGeom.mjGEOM_MESH:    # MuJoCo collides a mesh's convex hull
            import trimesh

            piece = mesh_geom_piece(model, g)
            hull = trimesh.Trimesh(piece.vertices, piece.faces, process=False).convex_hull
            out.append(Piece(piece.name, piece.body, np.asarray(hull.vertices, float),
                             np.asarray(hull.faces, np.int64)))
            continue
        mesh = _primitive_mesh(model, g)
        if mesh is None:
            continue
        R = quat_to_mat(model.geom_quat[g])
        out.append(Piece(model.geom(g).name or f"geom{g}", int(model.geom_bodyid[g]),
                         np.asarray(mesh.vertices, float) @ R.T + model.geom_pos[g], np.asarray(mesh.faces, np.int64)))
    return out


def object_body(model: mujoco.MjModel) -> int:
    return mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, OBJECT_BODY)


def object_surface(model: mujoco.MjModel) -> Piece:
    """The object's full-resolution visual mesh (object body frame)."""
    g = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_GEOM, "object_visual")
    if g < 0:
        hulls = object_hulls(model)
        verts = np.concatenate([h.vertices for h in hulls])
        offs = np.cumsum([0] + [len(h.vertices) for h in hulls[:-1]])
        faces = np.concatenate([h.faces + o for h, o in zip(hulls, offs)])
        return Piece("object_hulls", object_body(model), verts, faces)
    return mesh_geom_piece(model, g)


def object_hulls(model: mujoco.MjModel) -> list[Piece]:
    """The object's convex collision hulls (object body frame)."""
    obj = object_body(model)
    return [mesh_geom_piece(model, g) for g in _mesh_geoms(model)
            if model.geom_bodyid[g] == obj and model.geom(g).name.startswith("object_hull")]


def to_world(points: NDArray[np.float64], pos: NDArray[np.float64], mat: NDArray[np.float64]) -> NDArray[np.float64]:
    """Body-frame points ``(N, 3)`` to the world, with the body's ``pos`` ``(3,)`` and ``mat`` ``(3, 3)``."""
    return points @ mat.T + pos


def to_local(points: NDArray[np.float64], pos: NDArray[np.float64], mat: NDArray[np.float64]) -> NDArray[np.float64]:
    """World points ``(N, 3)`` to a body frame."""
    return (points - pos) @ mat


@dataclass(frozen=True)
class HumanSurface:
    """All human skin vertices stacked, with the owning piece of each."""

    pieces: list[Piece]
    owner: NDArray[np.int_]            # (V,) index into pieces

    @classmethod
    def from_pieces(cls, pieces: list[Piece]) -> "HumanSurface":
        owner = np.concatenate([np.full(len(p.vertices), i) for i, p in enumerate(pieces)]) if pieces \
            else np.zeros(0, np.int64)
        return cls(pieces, owner)

    @property
    def num_vertices(self) -> int:
        return int(len(self.owner))

    def world_vertices(self, traj: Trajectory, t: int) -> NDArray[np.float64]:
        """``(V, 3)`` world skin vertices at frame ``t``."""
        if not self.pieces:
            return np.zeros((0, 3))
        return np.concatenate([to_world(p.vertices, traj.xpos[t, p.body], traj.xmat[t, p.body]) for p in self.pieces])
