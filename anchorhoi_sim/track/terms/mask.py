"""Object silhouette: the object's projected outline on its mask, and its surface inside the mask,
on frames with a mask (:mod:`~anchorhoi_sim.track.silhouette`, where the rows are formed).

Rows, per outline vertex: its signed distance (px) to the mask polygon as the Geman-McClure square
root (scale ``sigma`` px: a hand occluding part of the object costs a bounded amount), weight 1 / px^2;
per surface point (with the masks' distance maps): its distance (px) to the nearest mask pixel, the
same robust model with the ``surface`` settings.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from anchorhoi_sim.track.settings import Robust
from anchorhoi_sim.track.silhouette import ObjectMasks, OutlineTerms, inside_terms, outline_terms
from anchorhoi_sim.track.terms.base import Needs, Sweep, Term


@dataclass(frozen=True)
class Mask(Term):
    """Rows of the object body ``object_body``'s convex ``outline`` ``(N, 3)`` m and ``surface`` points
    ``(S, 3)`` m (body frame; ``None``: outline only) against ``masks``; camera ``K``, ``R``, ``t``."""

    name = "mask"
    needs = Needs(bodies=True)
    robust = "gmof"

    settings: Robust
    object_body: int
    outline: NDArray[np.float64]
    masks: ObjectMasks
    K: NDArray[np.float64]
    R: NDArray[np.float64]
    t: NDArray[np.float64]
    surface: NDArray[np.float64] | None = None
    surface_settings: Robust | None = None

    def begin(self, sweep: Sweep) -> tuple[OutlineTerms, ...]:
        p, ob = sweep.poses, self.object_body
        pose = (p.xpos[:, ob], p.xmat[:, ob], self.K, self.R, self.t)
        rows = (outline_terms(self.outline, self.masks, *pose, float(np.sqrt(self.settings.weight)),
                              self.settings.sigma, sweep.jac),)
        s = self.surface_settings
        if self.surface is not None and s is not None and s.weight > 0 and self.masks.distances:
            rows += (inside_terms(self.surface, self.masks, *pose, float(np.sqrt(s.weight)), s.sigma, sweep.jac),)
        return rows

    def frame(self, state: tuple[OutlineTerms, ...], sweep: Sweep, t: int) -> list:
        blocks = []
        for s in state:
            if len(s.idx[t]):
                r, J = s.rows(sweep.model, sweep.data, self.object_body, t, sweep.jac)
                blocks.append((r, J, 0.5 * float(r @ r)))
        return blocks
