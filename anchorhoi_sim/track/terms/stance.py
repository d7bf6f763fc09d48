"""Planted feet: a foot planted over an interval keeps its ankle and toe joints still.

Rows, per interval [t, t+1] with a planted foot (``stance[t, side] > 0``, :mod:`~anchorhoi_sim.track.feet`):
``v = x(t+1) - x(t)`` (m per frame) of each stance joint as the Geman-McClure square root
``sqrt(weight s_t) sigma v / sqrt(sigma^2 + |v|^2)``, so a wrong stance flag cannot pin a stepping
foot (it costs at most ``weight sigma^2 / 2`` per joint). Both feet of an interval form one block of
12 rows (side, joint, xyz; an unplanted side's rows are 0). The normal equations take the reweighted
model of the same cost (same gradient): a foot slipping past ``sigma`` is pulled back at full
strength instead of modelled as nearly flat.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import mujoco
import numpy as np
from numpy.typing import NDArray

from anchorhoi_sim.track.robust import gmof_reweighted, gmof_vector
from anchorhoi_sim.track.settings import Robust
from anchorhoi_sim.track.terms.base import CouplingTerm, IntervalRows, Needs, Quantities, Sweep


@dataclass(frozen=True)
class Stance(CouplingTerm):
    """Rows of the stance joints ``bodies`` ``(2, 2)`` (side, ankle | toe) on intervals weighted by
    ``stance`` ``(T-1, 2)``."""

    name = "stance"
    couples = 2
    needs = Needs(bodies=True, per_frame=False)
    robust = "gmof-reweighted"

    settings: Robust
    bodies: NDArray[np.int_]
    stance: NDArray[np.float64]

    def jacobian_shapes(self, T: int, nv: int) -> dict[str, tuple[int, ...]]:
        return {"J": (T, 2, 2, 3, nv)}

    def begin(self, sweep: Sweep) -> NDArray[np.float64] | None:
        return np.zeros((sweep.T, 2, 2, 3, sweep.nv)) if sweep.jac else None

    def frame(self, J, sweep: Sweep, t: int) -> list:
        if J is not None:
            for i in range(2):
                for j in range(2):
                    mujoco.mj_jacBody(sweep.model, sweep.data, J[t, i, j], None, int(self.bodies[i, j]))
        return []

    def finish(self, J, sweep: Sweep) -> Quantities:
        return Quantities({"pos": sweep.poses.xpos[:, self.bodies]}, None if J is None else {"J": J})

    def coupled(self, qpos: NDArray[np.float64], values: dict, jac: bool) -> tuple[dict[str, float], Any]:
        r = self.rows(values["pos"], None)[1]
        return {"stance": 0.5 * float((r ** 2).sum())}, values["pos"]

    def normal_rows(self, pos: NDArray[np.float64], jacobians: dict) -> IntervalRows:
        return IntervalRows(*self.rows(pos, jacobians["J"], reweighted=True))

    def exact_rows(self, pos: NDArray[np.float64], jacobians: dict | None) -> IntervalRows:
        return IntervalRows(*self.rows(pos, None if jacobians is None else jacobians["J"]))

    def rows(self, pos: NDArray[np.float64], jacs: NDArray[np.float64] | None, reweighted: bool = False
             ) -> tuple[NDArray[np.int_], NDArray[np.float64], NDArray[np.float64] | None, NDArray[np.float64] | None]:
        """``(t (n,), r (n, 12), dr/d dq_t, dr/d dq_{t+1} (n, 12, nv))`` from the stance joints'
        positions ``(T, 2, 2, 3)`` and translational Jacobians ``(T, 2, 2, 3, nv)`` (``None``: no
        Jacobians); ``reweighted``: the reweighted model's rows instead."""
        T = len(pos)
        nv = jacs.shape[-1] if jacs is not None else 0
        lam, sig, W = self.settings.weight, self.settings.sigma, self.stance
        if lam <= 0.0 or T < 2:
            empty = np.zeros((0, 12, nv))
            return np.zeros(0, int), np.zeros((0, 12)), (empty if jacs is not None else None), \
                (empty.copy() if jacs is not None else None)
        ts = np.flatnonzero((W[:T - 1] > 0).any(axis=1))                   # intervals with a planted foot
        n = len(ts)
        scale = np.sqrt(lam * W[ts])[:, :, None, None]                       # (n, 2, 1, 1)
        v = pos[ts + 1] - pos[ts]                                            # (n, 2 sides, 2 joints, 3)
        if reweighted:
            r, w = gmof_reweighted(v, sig, scale)                            # w: (n, 2, 2, 1)
            if jacs is None:
                return ts, r.reshape(n, 12), None, None
            return (ts, r.reshape(n, 12), -(w[..., None] * jacs[ts]).reshape(n, 12, nv),
                    (w[..., None] * jacs[ts + 1]).reshape(n, 12, nv))
        r, dr = gmof_vector(v, sig, scale)                                   # dr: (n, 2, 2, 3, 3)
        r = r.reshape(n, 12)
        if jacs is None:
            return ts, r, None, None
        Jb = np.einsum("nsjab,nsjbv->nsjav", dr, jacs[ts + 1]).reshape(n, 12, nv)
        Ja = -np.einsum("nsjab,nsjbv->nsjav", dr, jacs[ts]).reshape(n, 12, nv)
        return ts, r, Ja, Jb
