"""Object level: an object that stood on the floor stays level once moved (:mod:`~anchorhoi_sim.track.level`,
where the frames come from).

Rows, on frames with ``w_t > 0``: ``e`` = the horizontal part of ``R u0`` (``u0`` the object-frame
direction that points up at the static pose; ``|e|`` = sine of the tilt), as the Geman-McClure square
root ``sqrt(weight w_t) sigma e / sqrt(sigma^2 + |e|^2)``: an object tipped on purpose or put down on
another face costs a bounded amount. Jacobian ``d (R u0) = omega x (R u0)``, ``omega = jacr dq``
(``mj_jacBody``).
"""

from __future__ import annotations

from dataclasses import dataclass

import mujoco
import numpy as np
from numpy.typing import NDArray

from anchorhoi_sim.track.level import horizontal_rate
from anchorhoi_sim.track.robust import gmof_vector
from anchorhoi_sim.track.settings import Robust
from anchorhoi_sim.track.terms.base import Needs, Sweep, Term


@dataclass(frozen=True)
class ObjectLevel(Term):
    """Rows of the object body ``object_body`` (static-pose up ``up`` ``(3,)``, object frame) on
    frames with ``frames`` ``(T,)`` > 0."""

    name = "object_level"
    needs = Needs()
    robust = "gmof"

    settings: Robust
    frames: NDArray[np.float64]
    object_body: int
    up: NDArray[np.float64]

    def frame(self, state, sweep: Sweep, t: int) -> list:
        lam = self.settings.weight * float(self.frames[t])
        if lam <= 0.0:
            return []
        m, d = sweep.model, sweep.data
        v = d.xmat[self.object_body].reshape(3, 3) @ self.up
        r, dr = gmof_vector(v[:2], self.settings.sigma, np.sqrt(lam))
        J = None
        if sweep.jac:
            jacr = np.zeros((3, m.nv))
            mujoco.mj_jacBody(m, d, None, jacr, self.object_body)
            J = dr @ horizontal_rate(v, jacr)
        return [(r, J, 0.5 * float(r @ r))]
