"""Object silhouette: the object's projected outline on its mask, on frames with a mask
(:mod:`~anchorhoi_sim.track.silhouette`, where the rows are formed).

Rows, per outline vertex: its signed distance (px) to the mask polygon as the Geman-McClure square
root (scale ``sigma`` px: a hand occluding part of the object costs a bounded amount), weight 1 / px^2.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from anchorhoi_sim.track.settings import Robust
from anchorhoi_sim.track.silhouette import ObjectMasks, OutlineTerms, outline_terms
from anchorhoi_sim.track.terms.base import Needs, Sweep, Term


@dataclass(frozen=True)
class Mask(Term):
    """Rows of the object body ``object_body``'s convex ``outline`` ``(N, 3)`` m (body frame) against
    ``masks``; camera ``K``, ``R``, ``t``."""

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

    def begin(self, sweep: Sweep) -> OutlineTerms:
        p, ob = sweep.poses, self.object_body
        return outline_terms(self.outline, self.masks, p.xpos[:, ob], p.xmat[:, ob], self.K, self.R, self.t,
                             float(np.sqrt(self.settings.weight)), self.settings.sigma, sweep.jac)

    def frame(self, s: OutlineTerms, sweep: Sweep, t: int) -> list:
        if not len(s.idx[t]):
            return []
        r, J = s.rows(sweep.model, sweep.data, self.object_body, t, sweep.jac)
        return [(r, J, 0.5 * float(r @ r))]
