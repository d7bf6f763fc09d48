"""Static pose: the sequence's frame 0 is the static HOI (the scene's ``static`` keyframe).

Rows ``sqrt(weight) diff(q_static, q_0)`` (rad or m per dof) on the sequence's own frame 0 only;
Jacobian the identity on linear dofs, ``mjd_subQuat`` blocks on free-joint rotations.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from anchorhoi_sim.track.problem import Layout
from anchorhoi_sim.track.tangent import diff_jacobians, diff_matrices
from anchorhoi_sim.track.terms.base import Needs, Sweep, Term


@dataclass(frozen=True)
class Static(Term):
    """Rows toward ``static_qpos`` ``(nq,)`` on frame 0 when ``first_frame`` (where this frame 0 sits
    in the whole sequence) is 0."""

    name = "static"
    needs = Needs()

    weight: float
    static_qpos: NDArray[np.float64]
    layout: Layout
    first_frame: int

    def frame(self, state, sweep: Sweep, t: int) -> list:
        if t != 0 or self.first_frame != 0:
            return []
        v, rot = diff_jacobians(sweep.model, self.layout, self.static_qpos, sweep.qpos[0])
        s = np.sqrt(self.weight)
        J = s * diff_matrices(self.layout, rot)[1] if sweep.jac else None
        return [(s * v, J, 0.5 * float(s * s * (v @ v)))]
