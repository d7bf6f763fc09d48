"""Object pipeline: a mesh file of any quality -> watertight solid, mass properties, convex hulls.

>>> from anchorhoi_sim.objects import load_object
>>> asset = load_object("mug.obj", scale=0.001, mass=0.35)   # doctest: +SKIP
>>> asset.mass, asset.com, asset.inertia, len(asset.hulls)   # doctest: +SKIP

All outputs are in the object frame (the file's coordinates times ``scale``), SI units.
"""

from __future__ import annotations

from .cache import default_cache_dir
from .decompose import Decomposition, decompose
from .inertia import DEFAULT_DENSITY, MassProperties, mass_properties
from .load import ObjectAsset, load_object
from .reader import read_mesh, sanitize_name
from .repair import Repaired, repair_mesh
from .visual import visual_mesh

__all__ = [
    "DEFAULT_DENSITY",
    "Decomposition",
    "MassProperties",
    "ObjectAsset",
    "Repaired",
    "decompose",
    "default_cache_dir",
    "load_object",
    "mass_properties",
    "read_mesh",
    "repair_mesh",
    "sanitize_name",
    "visual_mesh",
]
