"""Pose prior: the human's hinges toward a per-frame target (the static pose unless set), every frame.

Rows ``sqrt(w_dof) diff(target_t, q_t)`` (rad or m), one per dof and frame; Jacobian ``sqrt(w)`` on
linear dofs and ``sqrt(w) mjd_subQuat`` blocks on rotations (only with a weighted rotation).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from anchorhoi_sim.track.problem import Layout
from anchorhoi_sim.track.tangent import diff_jacobians, linear_qpos_index
from anchorhoi_sim.track.terms.base import DiagonalRows, Needs, Sweep, Term


@dataclass(frozen=True)
class Prior(Term):
    """Rows with per-dof weights ``weights`` ``(nv,)`` toward ``targets`` ``(T, nq)``."""

    name = "prior"
    needs = Needs(per_frame=False)

    weights: NDArray[np.float64]
    targets: NDArray[np.float64]
    layout: Layout

    def finish(self, state, sweep: Sweep) -> DiagonalRows:
        m, lay, qpos, T = sweep.model, self.layout, sweep.qpos, sweep.T
        sp_w = np.sqrt(self.weights)
        r = np.zeros((T, m.nv))
        rot_idx = np.concatenate(lay.rot_dofs) if lay.rot_dofs else np.zeros(0, int)
        lin = lay.linear_dofs
        qadr = linear_qpos_index(m, lin)
        r[:, lin] = sp_w[lin] * (qpos[:, qadr] - self.targets[:T, qadr])
        rot: list = []
        if np.any(sp_w[rot_idx] > 0):
            for t in range(T):
                v, blocks = diff_jacobians(m, lay, self.targets[t], qpos[t])
                r[t, rot_idx] = sp_w[rot_idx] * v[rot_idx]
                rot.append(blocks)
        return DiagonalRows(r, sp_w, lin, rot, 0.5 * float((r ** 2).sum()))
