"""The object as an ``mujoco.MjSpec``: a free body with an explicit inertial, a visual mesh and
convex collision hulls, all in the object frame (the mesh file's own coordinates, scaled)."""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

import mujoco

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
