"""Object assets for the benchmark: ``anchorhoi_sim.objects.load_object`` when it is installed, else a
small self-contained loader (mesh + convex pieces from CoACD + solid inertia) with the same fields.

The fallback exists only so the benchmark runs while the objects module is being written; it
computes real hulls and inertia (no placeholders) but has no repair and no cache beyond memory.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import trimesh
from numpy.typing import NDArray

from anchorhoi_sim.errors import InputError


@dataclass
class SimpleAsset:
    """The fields of ``anchorhoi_sim.objects.ObjectAsset`` that the scene builder reads."""

    name: str
    mesh: trimesh.Trimesh                 # watertight, object frame, metres
    visual: trimesh.Trimesh
    hulls: list[trimesh.Trimesh]          # convex pieces, object frame
    mass: float                           # kg
    com: NDArray[np.float64]              # (3,) m, object frame
    inertia: NDArray[np.float64]          # (3, 3) kg m^2 about the COM, object frame
    source: dict = field(default_factory=dict)


def _hulls(mesh: trimesh.Trimesh, max_hulls: int) -> list[trimesh.Trimesh]:
    hull = mesh.convex_hull
    if abs(hull.volume - mesh.volume) <= 0.02 * hull.volume:
        return [hull]
    import coacd

    coacd.set_log_level("error")
    parts = coacd.run_coacd(coacd.Mesh(mesh.vertices, mesh.faces), threshold=0.05,
                            max_convex_hull=max_hulls, seed=0)
    return [trimesh.Trimesh(v, f).convex_hull for v, f in parts]


def load_asset(path: str | Path, *, scale: float = 1.0, density: float = 500.0, mass: float | None = None,
               cache_dir: str | Path | None = None, max_hulls: int = 16):
    """An object asset from a mesh file (see module docstring); ``density`` kg/m^3 or ``mass`` kg."""
    try:
        from anchorhoi_sim.objects import load_object  # type: ignore[attr-defined]
    except ImportError:
        load_object = None
    if load_object is not None:
        return load_object(path, scale=scale, density=None if mass else density, mass=mass,
                           max_hulls=max_hulls, cache_dir=cache_dir)
    path = Path(path)
    if not path.is_file():
        raise InputError(path, "object mesh not found")
    mesh = trimesh.load(path, force="mesh", process=True)
    if not isinstance(mesh, trimesh.Trimesh) or len(mesh.faces) == 0:
        raise InputError(path, "no triangles in the object mesh")
    mesh.apply_scale(scale)
    if not mesh.is_watertight:
        mesh = mesh.convex_hull
    if mesh.volume < 0:
        mesh.invert()
    solid = mesh.copy()
    solid.density = 1.0
    m = float(mass) if mass else density * solid.volume
    inertia = np.asarray(solid.moment_inertia) * (m / solid.volume)
    return SimpleAsset(path.stem, mesh, mesh.copy(), _hulls(mesh, max_hulls), m,
                       np.asarray(solid.center_mass, float), inertia,
                       {"path": str(path), "scale": scale, "loader": "bench fallback"})
