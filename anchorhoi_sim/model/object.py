"""The object as an ``mujoco.MjSpec``: a free body with an explicit inertial, a visual mesh and
convex collision hulls, all in the object frame (the mesh file's own coordinates, scaled)."""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

import mujoco
import numpy as np
from numpy.typing import NDArray

from anchorhoi_sim.model.bodyfit import set_explicit_inertial
from anchorhoi_sim.model.human import template_path

if TYPE_CHECKING:                                   # trimesh loads in 0.5 s: only where meshes are made
    import trimesh

OBJECT_BODY = "object"
OBJECT_JOINT = "object_root"


@dataclass(frozen=True)
class ObjectBuild:
    spec: mujoco.MjSpec
    meshes: dict[str, trimesh.Trimesh]   # asset file name -> mesh in the object frame


def build_object_spec(asset) -> ObjectBuild:
    """Build the object ``MjSpec`` from an :class:`anchorhoi_sim.objects.ObjectAsset`."""
    spec = mujoco.MjSpec.from_file(str(template_path("object.xml")))
    spec.compiler.degree = False
    spec.modelname = "object"
    meshes: dict[str, trimesh.Trimesh] = {"object_visual.obj": asset.visual}
    for i, hull in enumerate(asset.hulls):
        meshes[f"object_hull_{i:02d}.obj"] = hull
    for fname in meshes:
        inertia = (mujoco.mjtMeshInertia.mjMESH_INERTIA_SHELL if fname == "object_visual.obj"
                   else mujoco.mjtMeshInertia.mjMESH_INERTIA_CONVEX)
        spec.add_mesh(name=fname[:-4], file=fname, inertia=inertia)
    body = spec.worldbody.add_body(name=OBJECT_BODY, childclass="object")
    body.add_freejoint(name=OBJECT_JOINT)
    body.add_geom(name="object_visual", default=spec.find_default("object_visual"),
                  type=mujoco.mjtGeom.mjGEOM_MESH, meshname="object_visual")
    for i in range(len(asset.hulls)):
        body.add_geom(name=f"object_hull_{i:02d}", default=spec.find_default("object_collision"),
                      type=mujoco.mjtGeom.mjGEOM_MESH, meshname=f"object_hull_{i:02d}")
    set_explicit_inertial(body, asset.mass, asset.com, asset.inertia)
    return ObjectBuild(spec, meshes)


def hull_vertices(model: mujoco.MjModel, obj: int) -> NDArray[np.float64]:
    """Collision-hull vertices of the object body ``obj`` in its body frame, ``(N, 3)`` m (a zero row
    when it has none)."""
    pts = []
    for g in range(model.ngeom):
        if model.geom_bodyid[g] != obj or model.geom_type[g] != mujoco.mjtGeom.mjGEOM_MESH:
            continue
        if not model.geom(g).name.startswith("object_hull_"):
            continue
        mid = int(model.geom_dataid[g])
        a, n = int(model.mesh_vertadr[mid]), int(model.mesh_vertnum[mid])
        v = model.mesh_vert[a:a + n]
        R = np.zeros(9)
        mujoco.mju_quat2Mat(R, model.geom_quat[g])
        pts.append(v @ R.reshape(3, 3).T + model.geom_pos[g])
    return np.concatenate(pts) if pts else np.zeros((1, 3))


def floor_height(model: mujoco.MjModel) -> float:
    """m: the height of the world geom ``floor`` (0 without one)."""
    floor = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_GEOM, "floor")
    return float(model.geom_pos[floor, 2]) if floor >= 0 else 0.0      # a world geom: its position is its place


def floor_clearance(model: mujoco.MjModel, qpos: NDArray[np.float64]) -> NDArray[np.float64]:
    """``(T,)`` m: the object's lowest hull vertex above the floor (the world geom ``floor``'s height,
    else 0) for scene configurations ``qpos`` ``(T, nq)``; about 0 for an object standing on it."""
    obj = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, OBJECT_BODY)
    verts = hull_vertices(model, obj)
    a = int(model.jnt_qposadr[model.body_jntadr[obj]])
    fz = floor_height(model)
    R = np.zeros(9)
    out = np.empty(len(qpos))
    for t, q in enumerate(qpos):
        mujoco.mju_quat2Mat(R, q[a + 3:a + 7])
        out[t] = float((verts @ R.reshape(3, 3)[2] + q[a + 2]).min()) - fz
    return out
