"""An object held in both hands moves with the person holding it.

While two grasping contacts hold the object (carried, or pushed with both hands), its position
relative to the shoulders' midpoint (where the arms that hold it attach) changes little from one
frame to the next: the arms carry it, they do not wave it about. One hand dragging an object along
the floor gets no such rows: the body moves past it. One view sees the arms' depth poorly (an upper
arm nearly parallel to the image plane leaves the elbow free to swing out of it), so without these
rows a carried object can lead or lag the body along the camera rays by several centimetres while
every keypoint still fits.

Rows, per frame interval [t, t+1] on which both hands hold the object (``problem.held > 0``):
``v = (o(t+1) - a(t+1)) - (o(t) - a(t))`` (m per frame), ``o`` the object's position and ``a`` the
shoulders' midpoint, robust (Geman-McClure, scale ``held_sigma``), so a deliberate move (a lift, a
put-down) costs a bounded amount. World axes: a person turning while carrying pays at most that bound.
"""

from __future__ import annotations

import mujoco
import numpy as np
from numpy.typing import NDArray

from anchorhoi_sim.track.problem import TrackProblem
from anchorhoi_sim.track.robust import gmof_reweighted, gmof_vector

#: The bodies whose midpoint a held object moves with (SMPL-X names; the arms attach there).
ANCHOR_BODIES = ("left_shoulder", "right_shoulder")


def anchor_body_ids(model: mujoco.MjModel) -> NDArray[np.int_]:
    """Body ids of :data:`ANCHOR_BODIES`; empty if the model lacks one of them."""
    ids = [mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, name) for name in ANCHOR_BODIES]
    return np.array(ids if min(ids) >= 0 else [], dtype=int)


def held_intervals(problem: TrackProblem, T: int) -> tuple[NDArray[np.int_], NDArray[np.float64]]:
    """Intervals ``t`` (``[t, t+1]``) on which both hands hold the object and their weights
    ``problem.held`` in (0, 1]; none if that is unset."""
    if problem.held is None or T < 2:
        return np.zeros(0, int), np.zeros(0)
    held = np.asarray(problem.held[:T - 1], float)
    ts = np.flatnonzero(held > 0)
    return ts, held[ts]


def held_offsets(problem: TrackProblem, object_pos: NDArray[np.float64], anchor_pos: NDArray[np.float64],
                 anchor_J: NDArray[np.float64] | None) -> tuple[NDArray[np.float64], NDArray[np.float64] | None]:
    """The object's offset from the shoulders' midpoint ``(T, 3)`` m and its Jacobian ``(T, 3, nv)``
    (``None`` if ``anchor_J`` is): ``object_pos`` is the object's free-joint position, whose linear dofs
    move it one to one in world axes; ``anchor_pos`` / ``anchor_J`` the midpoint and its translational
    Jacobian (``mj_jacBody``)."""
    offset = object_pos - anchor_pos
    if anchor_J is None:
        return offset, None
    J = -anchor_J
    J[:, np.arange(3), problem.layout.object_dofs[:3]] += 1.0
    return offset, J


def held_block(problem: TrackProblem, offset: NDArray[np.float64], offset_J: NDArray[np.float64] | None,
               reweighted: bool = False) -> tuple[NDArray[np.int_], NDArray[np.float64],
                                                  NDArray[np.float64] | None, NDArray[np.float64] | None]:
    """The held-object rows (module docstring) of frames ``(T,)`` from the object's offsets ``(T, 3)``
    m and their Jacobians ``(T, 3, nv)`` (:func:`held_offsets`; ``None``: no Jacobians).

    Returns ``(t (n,), r (n, 3), dr/d dq_t (n, 3, nv), dr/d dq_t+1 (n, 3, nv))``: rows that couple
    frames t and t+1 only, one block per interval, as :func:`~anchorhoi_sim.track.residuals.stance_block`.
    ``reweighted``: the reweighted model of the same cost
    (:func:`~anchorhoi_sim.track.robust.gmof_reweighted`; same gradient), which the normal equations use.
    """
    T, nv = len(offset), problem.nv
    lam, sig = problem.weights.get("held", 0.0), problem.weights.get("held_sigma", 0.01)
    ts, held = held_intervals(problem, T)
    if lam <= 0.0 or not len(ts):
        empty = np.zeros((0, 3, nv))
        return np.zeros(0, int), np.zeros((0, 3)), (empty if offset_J is not None else None), \
            (empty.copy() if offset_J is not None else None)
    v = offset[ts + 1] - offset[ts]                                      # (n, 3) m per frame
    scale = np.sqrt(lam * held)[:, None]                                 # (n, 1)
    if reweighted:
        r, w = gmof_reweighted(v, sig, scale)                            # w: (n, 1)
        if offset_J is None:
            return ts, r, None, None
        return ts, r, -w[:, :, None] * offset_J[ts], w[:, :, None] * offset_J[ts + 1]
    r, dr = gmof_vector(v, sig, scale)                                   # dr: (n, 3, 3)
    if offset_J is None:
        return ts, r, None, None
    return ts, r, -np.matmul(dr, offset_J[ts]), np.matmul(dr, offset_J[ts + 1])


def held_cost(problem: TrackProblem, offset: NDArray[np.float64]) -> float:
    """The held-object cost ``1/2 |r|^2`` of :func:`held_block`'s rows at the offsets ``(T, 3)`` m."""
    r = held_block(problem, offset, None)[1]
    return 0.5 * float((r ** 2).sum())
