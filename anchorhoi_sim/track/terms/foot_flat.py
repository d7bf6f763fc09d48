"""Flat feet: a foot the image shows still stands flat on the floor.

``v = R u`` is the ankle body's rest "up" direction ``u`` (the flat-footed rest stance) in the world
and ``e`` its horizontal (x, y) part (``|e|`` = sine of the sole's tilt). Rows, per still foot and
frame: the Geman-McClure square root ``sqrt(weight w) sigma e / sqrt(sigma^2 + |e|^2)`` (a foot
wrongly called still, e.g. on tiptoe, costs at most ``weight sigma^2 / 2``; the toe height is no
test, a foot wrongly tilted toes-up is what the rows correct). Jacobian ``d v = omega x v``,
``omega = jacr dq`` (``mj_jacBody`` of the ankle).
"""

from __future__ import annotations

from dataclasses import dataclass

import mujoco
import numpy as np
from numpy.typing import NDArray

from anchorhoi_sim.track.feet import rest_up_vectors
from anchorhoi_sim.track.level import horizontal_rate
from anchorhoi_sim.track.robust import gmof_vector
from anchorhoi_sim.track.settings import Robust
from anchorhoi_sim.track.terms.base import Needs, Sweep, Term


@dataclass
class FootFlatState:
    """Rows of every frame: r ``(T, 2, 2)``; v ``(T, 2, 3)``; dr ``(T, 2, 2, 2)`` ``d r / d e``;
    sides: per frame, the feet with rows; jacr ``(3, nv)`` a Jacobian buffer."""

    r: NDArray[np.float64]
    v: NDArray[np.float64]
    dr: NDArray[np.float64]
    sides: list[list[int]]
    jacr: NDArray[np.float64]


@dataclass(frozen=True)
class FootFlat(Term):
    """Rows of the left / right ankle bodies ``ankles`` ``(2,)`` weighted per frame and foot by
    ``foot_ground`` ``(T, 2)``."""

    name = "foot_flat"
    needs = Needs(bodies=True)
    robust = "gmof"

    settings: Robust
    ankles: NDArray[np.int_]
    foot_ground: NDArray[np.float64]

    def begin(self, sweep: Sweep) -> FootFlatState:
        xmat, T = sweep.poses.xmat, sweep.T
        up = rest_up_vectors(sweep.model, sweep.data, self.ankles)
        w = self.settings.weight * np.asarray(self.foot_ground[:T], float)
        v = np.einsum("tsij,sj->tsi", xmat[:, self.ankles].reshape(T, 2, 3, 3), up)
        r, dr = gmof_vector(v[..., :2], self.settings.sigma, np.sqrt(w)[..., None])
        return FootFlatState(r, v, dr, [[k for k in (0, 1) if wk[k] > 0] for wk in w.tolist()],
                             np.zeros((3, sweep.nv)))

    def frame(self, s: FootFlatState, sweep: Sweep, t: int) -> list:
        out = []
        jacr = s.jacr if sweep.jac else None
        for side in s.sides[t]:
            r, J = s.r[t, side], None
            if jacr is not None:
                mujoco.mj_jacBody(sweep.model, sweep.data, None, jacr, int(self.ankles[side]))
                J = s.dr[t, side] @ horizontal_rate(s.v[t, side], jacr)
            out.append((r, J, 0.5 * float(r @ r)))
        return out
