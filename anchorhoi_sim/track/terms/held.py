"""A held object moves with the person holding it.

While two grasping contacts hold the object (carried, or pushed with both hands), its position
relative to the shoulders' midpoint (where the arms that hold it attach) changes little from one
frame to the next: the arms carry it, they do not wave it about. One view sees the arms' depth
poorly (an upper arm nearly parallel to the image plane leaves the elbow free to swing out of it), so
without these rows a carried object could lead or lag the body along the camera rays while every
keypoint still fits. One hand dragging an object along the floor gets no rows: the body moves past it.

Rows, per interval [t, t+1] with ``held[t] > 0``: ``v = (o(t+1) - a(t+1)) - (o(t) - a(t))`` (m per
frame), ``o`` the object's position and ``a`` the shoulders' midpoint, as the Geman-McClure square
root (scale ``sigma``: a lift or a put-down costs a bounded amount); world axes, so a person turning
while carrying pays at most that bound. The normal equations take the reweighted model (same
gradient).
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

#: The bodies whose midpoint a held object moves with (SMPL-X names; the arms attach there).
ANCHOR_BODIES = ("left_shoulder", "right_shoulder")


def anchor_body_ids(model: mujoco.MjModel) -> NDArray[np.int_]:
    """Body ids of :data:`ANCHOR_BODIES`; empty if the model lacks one of them."""
    ids = [mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, name) for name in ANCHOR_BODIES]
    return np.array(ids if min(ids) >= 0 else [], dtype=int)


@dataclass(frozen=True)
class Held(CouplingTerm):
    """Rows of the object (free-joint position qpos ``object_qpos`` (3,), dofs ``object_dofs`` (3,))
    against the midpoint of ``anchors`` on intervals weighted by ``held`` ``(T-1,)``."""

    name = "held"
    couples = 2
    needs = Needs(bodies=True, per_frame=False)
    robust = "gmof-reweighted"

    settings: Robust
    anchors: NDArray[np.int_]
    object_qpos: NDArray[np.int_]
    object_dofs: NDArray[np.int_]
    held: NDArray[np.float64]

    def jacobian_shapes(self, T: int, nv: int) -> dict[str, tuple[int, ...]]:
        return {"J": (T, 3, nv)}

    def begin(self, sweep: Sweep) -> tuple[NDArray[np.float64], NDArray[np.bool_]] | None:
        """Jacobian buffers and the frames whose Jacobians a row can read: those next to a held
        interval, and the first and last (their other interval lies beyond this range of frames)."""
        if not sweep.jac:
            return None
        T = sweep.T
        near = np.ones(T, bool)
        if T > 2:
            held = np.asarray(self.held[:T - 1]) > 0
            near[1:-1] = held[:-1] | held[1:]
        return np.zeros((T, 3, sweep.nv)), near

    def frame(self, state, sweep: Sweep, t: int) -> list:
        if state is not None and state[1][t]:
            J = state[0]
            jacp = np.zeros((3, sweep.nv))
            for b in self.anchors:
                mujoco.mj_jacBody(sweep.model, sweep.data, jacp, None, int(b))
                J[t] += jacp
            J[t] /= len(self.anchors)
        return []

    def finish(self, state, sweep: Sweep) -> Quantities:
        """The object's offset from the shoulders' midpoint ``(T, 3)`` m and its Jacobian ``(T, 3, nv)``
        (the object's position dofs move it one to one in world axes)."""
        offset = sweep.qpos[:, self.object_qpos] - sweep.poses.xpos[:, self.anchors].mean(axis=1)
        if state is None:
            return Quantities({"offset": offset})
        J = -state[0]
        J[:, np.arange(3), self.object_dofs] += 1.0
        return Quantities({"offset": offset}, {"J": J})

    def coupled(self, qpos: NDArray[np.float64], values: dict, jac: bool) -> tuple[dict[str, float], Any]:
        r = self.rows(values["offset"], None)[1]
        return {"held": 0.5 * float((r ** 2).sum())}, values["offset"]

    def normal_rows(self, offset: NDArray[np.float64], jacobians: dict) -> IntervalRows:
        return IntervalRows(*self.rows(offset, jacobians["J"], reweighted=True))

    def exact_rows(self, offset: NDArray[np.float64], jacobians: dict | None) -> IntervalRows:
        return IntervalRows(*self.rows(offset, None if jacobians is None else jacobians["J"]))

    def rows(self, offset: NDArray[np.float64], J: NDArray[np.float64] | None, reweighted: bool = False
             ) -> tuple[NDArray[np.int_], NDArray[np.float64], NDArray[np.float64] | None, NDArray[np.float64] | None]:
        """``(t (n,), r (n, 3), dr/d dq_t, dr/d dq_{t+1} (n, 3, nv))`` from the offsets ``(T, 3)`` and
        their Jacobians ``(T, 3, nv)`` (``None``: no Jacobians); ``reweighted``: the reweighted model."""
        T = len(offset)
        nv = J.shape[-1] if J is not None else 0
        lam, sig = self.settings.weight, self.settings.sigma
        held = np.asarray(self.held[:max(T - 1, 0)], float)
        ts = np.flatnonzero(held > 0)
        if lam <= 0.0 or not len(ts):
            empty = np.zeros((0, 3, nv))
            return np.zeros(0, int), np.zeros((0, 3)), (empty if J is not None else None), \
                (empty.copy() if J is not None else None)
        v = offset[ts + 1] - offset[ts]                                      # (n, 3) m per frame
        scale = np.sqrt(lam * held[ts])[:, None]                             # (n, 1)
        if reweighted:
            r, w = gmof_reweighted(v, sig, scale)                            # w: (n, 1)
            if J is None:
                return ts, r, None, None
            return ts, r, -w[:, :, None] * J[ts], w[:, :, None] * J[ts + 1]
        r, dr = gmof_vector(v, sig, scale)                                   # dr: (n, 3, 3)
        if J is None:
            return ts, r, None, None
        return ts, r, -np.matmul(dr, J[ts]), np.matmul(dr, J[ts + 1])
