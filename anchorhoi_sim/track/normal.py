"""The normal equations ``J^T J``, ``J^T r`` of an evaluation, as the banded blocks the solver factors.

Per-frame rows (keypoints, contacts, penetration, ground, ..., the static rows of frame 0, the prior)
only touch their frame's diagonal block (:func:`frame_normal_equations`); the rows that couple
frames (velocity, planted feet and a held object: t, t+1; acceleration: t-1, t, t+1) are added on top
(:func:`add_couplings`). :mod:`~anchorhoi_sim.track.partition` forms the first part per half of the
sequence and the second once for the whole.

The planted-foot and held-object rows enter as their reweighted model
(:func:`~anchorhoi_sim.track.robust.gmof_reweighted`), not as the Geman-McClure square root the cost
is the norm of: ``g`` is the exact gradient either way, and ``J^T J`` is that model's.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from anchorhoi_sim.track.banded import NormalEquations
from anchorhoi_sim.track.held import held_block
from anchorhoi_sim.track.problem import TrackProblem
from anchorhoi_sim.track.residuals import Evaluation, stance_block


def frame_normal_equations(problem: TrackProblem, ev: Evaluation) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """The per-frame part of ``J^T J`` and ``J^T r``: diagonal blocks ``D`` ``(T, nv, nv)`` and ``g``
    ``(T, nv)`` of the keypoint, per-frame (contact, penetration, ground, ..., static) and prior rows."""
    T, nv = ev.kp_r.shape[0], problem.nv
    # per-frame rows (keypoints + contact/penetration/ground; frame 0's static rows apart), zero-padded
    # to a common count so one batched product forms every diagonal block
    m = [len(r) for r in ev.frame_r]
    m_pad = max(m[1:], default=0)
    nk = ev.kp_J.shape[1]
    J = np.zeros((T, nk + m_pad, nv))
    r = np.zeros((T, nk + m_pad))
    J[:, :nk] = ev.kp_J
    r[:, :nk] = ev.kp_r
    for t in range(1, T):
        if m[t]:
            J[t, nk:nk + m[t]] = ev.frame_J[t]
            r[t, nk:nk + m[t]] = ev.frame_r[t]
    JT = J.transpose(0, 2, 1)
    D = np.matmul(JT, J)
    g = np.matmul(JT, r[:, :, None])[:, :, 0]
    if T and m[0]:
        J0 = ev.frame_J[0]
        D[0] += J0.T @ J0
        g[0] += J0.T @ ev.frame_r[0]
    sw = ev.prior_sqrt_w
    lin = problem.layout.linear_dofs
    D[:, lin, lin] += sw[lin] ** 2
    g[:, lin] += sw[lin] * ev.prior_r[:, lin]
    if ev.prior_rot:
        for k, (dofs, _, _) in enumerate(ev.prior_rot[0]):
            Jb = sw[dofs][None, :, None] * np.array([rot[k][2] for rot in ev.prior_rot])   # (T, 3, 3)
            D[:, dofs[:, None], dofs[None, :]] += np.matmul(Jb.transpose(0, 2, 1), Jb)
            g[:, dofs] += np.einsum("tki,tk->ti", Jb, ev.prior_r[:, dofs])
    return D, g


def add_couplings(nv: int, temporal, temporal_r: NDArray[np.float64], pairs: list[tuple | None],
                  D: NDArray[np.float64], B1: NDArray[np.float64], B2: NDArray[np.float64],
                  g: NDArray[np.float64]) -> None:
    """Add the rows that couple frames to the blocks in place: the temporal rows (``temporal``, a
    :class:`~anchorhoi_sim.track.residuals.TemporalTerms`, with residuals ``temporal_r``; ``None``:
    none) and, in order, each block of interval rows in ``pairs`` ``(t, r, J_t, J_t+1)`` (``None``:
    none)."""
    if temporal is not None:
        temporal.add_normal_equations(temporal_r, D, B1, B2, g)
    for pair in pairs:
        if pair is not None and len(pair[0]):
            add_interval_rows(nv, pair, D, B1, g)


def add_interval_rows(nv: int, pair: tuple, D: NDArray[np.float64], B1: NDArray[np.float64],
                      g: NDArray[np.float64]) -> None:
    """Add one block of interval rows ``(t (n,), r (n, k), J_t, J_t+1 (n, k, nv))`` (one block per
    interval) to ``D``, ``B1`` and ``g`` in place."""
    t, r, Ja, Jb = pair
    # only the dofs that move the rows' points (feet: root and legs) have nonzero columns
    cols = np.flatnonzero(np.abs(Ja).sum(axis=(0, 1)) + np.abs(Jb).sum(axis=(0, 1)))
    Ja, Jb = Ja[:, :, cols], Jb[:, :, cols]
    JaT, JbT = Ja.transpose(0, 2, 1), Jb.transpose(0, 2, 1)
    # flat indices of the (cols x cols) sub-blocks of blocks t; one block per interval: t is unique
    idx = t[:, None] * (nv * nv) + (cols[:, None] * nv + cols[None, :]).ravel()[None, :]
    n = len(t)
    D.reshape(-1)[idx] += np.matmul(JaT, Ja).reshape(n, -1)
    D.reshape(-1)[idx + nv * nv] += np.matmul(JbT, Jb).reshape(n, -1)
    B1.reshape(-1)[idx] += np.matmul(JaT, Jb).reshape(n, -1)
    g += pair_gradient(pair, len(g), nv)


def pair_gradient(pair: tuple, T: int, nv: int) -> NDArray[np.float64]:
    """``J^T r`` ``(T, nv)`` of interval rows ``(t (n,), r (n, k), J_t, J_t+1 (n, k, nv))``."""
    g = np.zeros((T, nv))
    t, r, Ja, Jb = pair                         # one block per interval: t is unique
    if len(t):
        g[t] += np.einsum("nkv,nk->nv", Ja, r)
        g[t + 1] += np.einsum("nkv,nk->nv", Jb, r)
    return g


def normal_equations(problem: TrackProblem, ev: Evaluation) -> NormalEquations:
    """Accumulate ``J^T J`` blocks and ``J^T r`` from an evaluation with Jacobians (the stance and
    held-object rows in their reweighted models, :func:`~anchorhoi_sim.track.residuals.stance_block`,
    :func:`~anchorhoi_sim.track.held.held_block`)."""
    D, g = frame_normal_equations(problem, ev)
    T, nv = len(D), problem.nv
    B1 = np.zeros((max(T - 1, 0), nv, nv))
    B2 = np.zeros((max(T - 2, 0), nv, nv))
    pair = (stance_block(problem, ev.stance_pos, ev.stance_J, reweighted=True)
            if ev.pair is not None and ev.stance_J is not None else None)
    held = (held_block(problem, ev.held_offset, ev.held_J, reweighted=True)
            if ev.held is not None and ev.held_J is not None else None)
    add_couplings(nv, ev.temporal, ev.temporal_r, [pair, held], D, B1, B2, g)
    return NormalEquations(D, B1, B2, g)
