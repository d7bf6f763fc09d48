"""Object support: an object nothing can lift stays on the floor.

On frames with ``support[t] > 0`` (fewer than two grasping groups hold the object: one hand drags or
pushes it along its support, lifting takes two), the row ``sqrt(weight w_t) d``: ``d`` the signed
distance (m) of the object's lowest collision hull to the floor; Jacobian ``n . J(point)``.
"""

from __future__ import annotations

from dataclasses import dataclass

import mujoco
import numpy as np
from numpy.typing import NDArray

from anchorhoi_sim.track.terms.base import Needs, Sweep, Term
from anchorhoi_sim.track.terms.ground import lowest_geom


@dataclass(frozen=True)
class ObjectSupport(Term):
    """The row of the object's ``hulls`` (geom ids) above the ``floor`` geom on frames with
    ``support`` ``(T,)`` > 0."""

    name = "object_support"
    needs = Needs()

    weight: float
    floor: int
    hulls: tuple[int, ...]
    support: NDArray[np.float64]

    def frame(self, state, sweep: Sweep, t: int) -> list:
        lam = self.weight * float(self.support[t])
        if lam <= 0.0 or not self.hulls or self.floor < 0:
            return []
        dist, grad = lowest_geom(sweep.model, sweep.data, self.floor, list(self.hulls), sweep.jac)
        s = np.sqrt(lam)
        r = np.array([s * dist])
        return [(r, (s * grad)[None, :] if sweep.jac else None, 0.5 * float(r @ r))]


def object_support(weight: float, model: mujoco.MjModel, support: NDArray[np.float64]) -> ObjectSupport:
    """The :class:`ObjectSupport` term of ``model``'s ``object_hull_*`` geoms."""
    floor = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_GEOM, "floor")
    hulls = tuple(g for g in range(model.ngeom) if model.geom(g).name.startswith("object_hull_"))
    return ObjectSupport(weight, floor, hulls, support)
