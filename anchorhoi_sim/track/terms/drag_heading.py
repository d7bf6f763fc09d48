"""Drag heading: an object one hand drags along the floor keeps its yaw relative to the person's
heading (:mod:`~anchorhoi_sim.track.heading`, where the targets come from).

Row, on frames with a finite target: ``e`` = the wrapped difference (rad) between the object's yaw
minus the pelvis heading and the target, as the Geman-McClure square root (scale ``sigma`` rad: a
deliberate turn costs a bounded amount). Jacobian: ``d yaw / d omega . jacr`` of the object minus
that of the pelvis (``mj_jacBody``).
"""

from __future__ import annotations

from dataclasses import dataclass

import mujoco
import numpy as np
from numpy.typing import NDArray

from anchorhoi_sim.track.heading import FORWARD, horizontal_yaw, wrap_angle
from anchorhoi_sim.track.robust import gmof_vector
from anchorhoi_sim.track.settings import Robust
from anchorhoi_sim.track.terms.base import Needs, Sweep, Term


@dataclass(frozen=True)
class DragHeading(Term):
    """Rows toward the relative-yaw ``targets`` ``(T,)`` rad (NaN: no row) of the object body
    ``object_body`` (its axis ``axis`` ``(3,)``, horizontal at the static pose) against the heading
    body ``pelvis``."""

    name = "drag_heading"
    needs = Needs()
    robust = "gmof"

    settings: Robust
    targets: NDArray[np.float64]
    object_body: int
    pelvis: int
    axis: NDArray[np.float64]

    def frame(self, state, sweep: Sweep, t: int) -> list:
        lam = self.settings.weight
        if lam <= 0.0 or not np.isfinite(self.targets[t]):
            return []
        m, d = sweep.model, sweep.data
        psi_o, g_o = horizontal_yaw(d.xmat[self.object_body], self.axis)
        psi_h, g_h = horizontal_yaw(d.xmat[self.pelvis], FORWARD)
        e = float(wrap_angle(psi_o - psi_h - self.targets[t]))
        r, dr = gmof_vector(np.array([e]), self.settings.sigma, np.sqrt(lam))
        J = None
        if sweep.jac:
            jacr = np.zeros((3, m.nv))
            mujoco.mj_jacBody(m, d, None, jacr, self.object_body)
            row = g_o @ jacr
            mujoco.mj_jacBody(m, d, None, jacr, self.pelvis)
            row = row - g_h @ jacr
            J = dr @ row[None, :]
        return [(r, J, 0.5 * float(r @ r))]
