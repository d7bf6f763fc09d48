"""Anchor contacts: on engaged frames a contact pair's human point and object point coincide.

Rows ``sqrt(weight w_t) (x_human - x_object)`` m per pair and frame (``w_t`` in [0, 1], 0 on released
frames); Jacobian ``mj_jac`` of the human body minus ``mj_jac`` of the object at the two points.
"""

from __future__ import annotations

from dataclasses import dataclass

import mujoco
import numpy as np
from numpy.typing import NDArray

from anchorhoi_sim.track.terms.base import Needs, Sweep, Term


@dataclass
class ContactState:
    """One evaluation's contact points of every frame and pair (``P`` pairs).

    Attributes: human / object ``(T, P, 3)`` m, world; dist ``(T, P)`` m their distance; scale ``(T,
    P)`` ``sqrt(weight w_t)``; rows ``(T, P, 3)``; sq ``(T, P)`` ``|row|^2``; engaged: per frame, the
    pairs with nonzero scale; J_human / J_object ``(P, 3, nv)`` Jacobian buffers of the current frame.
    """

    human: NDArray[np.float64]
    object: NDArray[np.float64]
    dist: NDArray[np.float64]
    scale: NDArray[np.float64]
    rows: NDArray[np.float64]
    sq: NDArray[np.float64]
    engaged: list[list[int]]
    J_human: NDArray[np.float64] | None
    J_object: NDArray[np.float64] | None


@dataclass(frozen=True)
class Contact(Term):
    """Rows of the pairs ``bodies`` ``(P,)`` (human body ids), ``human_points`` / ``object_points``
    ``(P, 3)`` m in their body frames, per-frame pair weights ``pair_weight`` ``(T, P)``."""

    name = "contact"
    needs = Needs(bodies=True)

    weight: float
    bodies: tuple[int, ...]
    object_body: int
    human_points: NDArray[np.float64]
    object_points: NDArray[np.float64]
    pair_weight: NDArray[np.float64]

    def begin(self, sweep: Sweep) -> ContactState:
        xpos, xmat = sweep.poses.xpos, sweep.poses.xmat
        T, P, ob, bodies = sweep.T, len(self.bodies), self.object_body, list(self.bodies)
        hp = self.human_points[None, :, :, None]                                     # (1, P, 3, 1)
        op = self.object_points[None, :, :, None]
        human = xpos[:, bodies] + np.matmul(xmat[:, bodies].reshape(T, P, 3, 3), hp)[..., 0]
        obj = xpos[:, ob, None] + np.matmul(xmat[:, ob].reshape(T, 1, 3, 3), op)[..., 0]
        diff = human - obj
        sq_dist = np.matmul(diff[..., None, :], diff[..., :, None])[..., 0, 0]
        scale = np.sqrt(self.weight) * np.sqrt(self.pair_weight[:T])
        rows = scale[:, :, None] * diff
        sq = np.matmul(rows[..., None, :], rows[..., :, None])[..., 0, 0]
        engaged = [np.flatnonzero(scale[t] != 0.0).tolist() for t in range(T)]
        buffers = [np.zeros((P, 3, sweep.nv)) for _ in range(2)] if sweep.jac else [None, None]
        return ContactState(human, obj, np.sqrt(sq_dist), scale, rows, sq, engaged, *buffers)

    def frame(self, s: ContactState, sweep: Sweep, t: int) -> list:
        e = s.engaged[t]
        if not e:
            return []
        cost = 0.5 * float(sum(s.sq[t, p] for p in e))
        pick = slice(None) if len(e) == len(self.bodies) else e        # every pair engaged: no copy
        J = None
        if sweep.jac:
            m, d = sweep.model, sweep.data
            for p in e:
                mujoco.mj_jac(m, d, s.J_human[p], None, s.human[t, p], self.bodies[p])
                mujoco.mj_jac(m, d, s.J_object[p], None, s.object[t, p], self.object_body)
            J = (s.scale[t, pick][:, None, None] * (s.J_human[pick] - s.J_object[pick])).reshape(-1, sweep.nv)
        return [(s.rows[t, pick].ravel(), J, cost)]

    def measures(self, s: ContactState) -> dict[str, NDArray[np.float64]]:
        return {"contact_dist": s.dist}
