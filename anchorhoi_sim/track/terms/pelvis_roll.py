"""Level hips: the pelvis's left-right axis stays horizontal.

People stand, walk, sit down and bend over with their hips about level; a single view leaves a
sideways lean of the whole body along the camera rays weakly observed. Row, every frame: ``e`` =
the vertical component of the pelvis's left axis ``v = R y`` (the sine of the hip line's tilt) as
the Geman-McClure square root ``sqrt(weight) sigma e / sqrt(sigma^2 + e^2)``, so a real sideways lean
costs a bounded amount. Jacobian ``d v = omega x v``: ``d e = v_y omega_x - v_x omega_y``,
``omega = jacr dq`` (``mj_jacBody``). Off by default (weight 0): a prior for clips whose person stays
upright, switched on with ``--weights pelvis_roll=...`` or ``--config``.
"""

from __future__ import annotations

from dataclasses import dataclass

import mujoco
import numpy as np

from anchorhoi_sim.track.robust import gmof_vector
from anchorhoi_sim.track.settings import Robust
from anchorhoi_sim.track.terms.base import Needs, Sweep, Term


@dataclass(frozen=True)
class PelvisRoll(Term):
    """The row of the body ``pelvis`` (its left axis: body +y in the rest pose) on every frame."""

    name = "pelvis_roll"
    needs = Needs()
    robust = "gmof"

    settings: Robust
    pelvis: int

    def frame(self, state, sweep: Sweep, t: int) -> list:
        m, d = sweep.model, sweep.data
        v = d.xmat[self.pelvis].reshape(3, 3)[:, 1]
        r, dr = gmof_vector(np.array([v[2]]), self.settings.sigma, np.sqrt(self.settings.weight))
        J = None
        if sweep.jac:
            jacr = np.zeros((3, m.nv))
            mujoco.mj_jacBody(m, d, None, jacr, self.pelvis)
            J = dr @ (v[1] * jacr[0] - v[0] * jacr[1])[None, :]
        return [(r, J, 0.5 * float(r @ r))]
