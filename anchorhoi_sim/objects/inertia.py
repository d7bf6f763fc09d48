"""Rigid-body mass properties of a watertight mesh (SI units, object frame)."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import trimesh
from numpy.typing import NDArray

#: Default density (kg/m^3) when neither density nor mass is given: a light plastic/wood.
DEFAULT_DENSITY = 500.0


@dataclass(frozen=True)
class MassProperties:
    """Mass (kg), volume (m^3), density (kg/m^3), COM ``(3,)`` (m), inertia about the COM ``(3, 3)`` (kg m^2)."""

    mass: float
    volume: float
    density: float
    com: NDArray[np.float64]
    inertia: NDArray[np.float64]


def mass_properties(mesh: trimesh.Trimesh, *, density: float | None = None, mass: float | None = None) -> MassProperties:
    """Uniform-density mass properties of a watertight, outward-oriented ``mesh`` (metres).

    Give at most one of ``density`` (kg/m^3) or ``mass`` (kg); the default is :data:`DEFAULT_DENSITY`.
    The inertia tensor is taken about the centre of mass, in the mesh's axes (polyhedral integration,
    Eberly's method as implemented by :func:`trimesh.triangles.mass_properties`).
    """
    if density is not None and mass is not None:
        raise ValueError("give density or mass, not both")
    unit = trimesh.triangles.mass_properties(np.asarray(mesh.triangles, dtype=np.float64), density=1.0)
    volume = float(unit["volume"])
    if not (volume > 0 and math.isfinite(volume)):
        raise ValueError(f"mesh encloses no positive volume ({volume:g} m^3)")
    if mass is not None:
        rho = float(mass) / volume
    else:
        rho = float(DEFAULT_DENSITY if density is None else density)
    inertia = np.asarray(unit["inertia"], dtype=np.float64) * rho  # about center_mass at density 1
    inertia = 0.5 * (inertia + inertia.T)
    com = np.asarray(unit["center_mass"], dtype=np.float64).copy()
    return MassProperties(mass=rho * volume, volume=volume, density=rho, com=com, inertia=inertia)


def principal_axes(inertia: NDArray[np.float64]) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Principal moments ``(3,)`` (ascending, kg m^2) and axes as matrix columns ``(3, 3)`` (det +1)."""
    moments, axes = np.linalg.eigh(inertia)
    if np.linalg.det(axes) < 0:
        axes[:, 2] *= -1
    return moments, axes
