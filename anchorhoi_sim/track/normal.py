"""The normal equations ``J^T J``, ``J^T r`` of an evaluation, as the banded blocks the solver factors.

Per-frame rows (every term whose rows touch one frame) only touch their frame's diagonal block
(:func:`frame_normal_equations`); the rows of the coupling terms (2 or 3 consecutive frames) are
added on top in term order (:func:`add_couplings`), each in the model its term gives the normal
equations (:meth:`~anchorhoi_sim.track.terms.base.CouplingTerm.normal_rows`: the reweighted model of
a robust term, whose ``g`` is the exact gradient and ``J^T J`` that model's).
:mod:`~anchorhoi_sim.track.partition` forms the first part per half of the sequence and the second
once for the whole.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from anchorhoi_sim.track.banded import NormalEquations
from anchorhoi_sim.track.problem import TrackProblem
from anchorhoi_sim.track.residuals import Evaluation


def frame_normal_equations(problem: TrackProblem, ev: Evaluation) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """The per-frame part of ``J^T J`` and ``J^T r``: diagonal blocks ``D`` ``(T, nv, nv)`` and ``g``
    ``(T, nv)`` of the batched rows, the other per-frame rows and the one-row-per-dof terms."""
    T, nv = ev.T, problem.nv
    # batched rows, then each frame's other rows (frame 0's apart: its static rows), zero-padded to a
    # common count so one batched product forms every diagonal block
    batch_r = [b.r for b in ev.batches.values()]
    batch_J = [b.J for b in ev.batches.values()]
    nk = sum(r.shape[1] for r in batch_r)
    m = [len(r) for r in ev.frame_r]
    m_pad = max(m[1:], default=0)
    J = np.zeros((T, nk + m_pad, nv))
    r = np.zeros((T, nk + m_pad))
    if batch_r:
        J[:, :nk] = batch_J[0] if len(batch_J) == 1 else np.concatenate(batch_J, axis=1)
        r[:, :nk] = batch_r[0] if len(batch_r) == 1 else np.concatenate(batch_r, axis=1)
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
    for rows in ev.diagonal:
        rows.add_to(D, g)
    return D, g


def add_couplings(rows: list, D: NDArray[np.float64], B1: NDArray[np.float64], B2: NDArray[np.float64],
                  g: NDArray[np.float64]) -> None:
    """Add the coupling rows ``rows`` (each with ``add_to(D, B1, B2, g)``) to the blocks in place,
    in order: ``B1`` = H[t, t+1], ``B2`` = H[t, t+2]."""
    for r in rows:
        r.add_to(D, B1, B2, g)


def normal_equations(problem: TrackProblem, ev: Evaluation) -> NormalEquations:
    """Accumulate ``J^T J`` blocks and ``J^T r`` from an evaluation with Jacobians."""
    D, g = frame_normal_equations(problem, ev)
    T, nv = len(D), problem.nv
    B1 = np.zeros((max(T - 1, 0), nv, nv))
    B2 = np.zeros((max(T - 2, 0), nv, nv))
    add_couplings([t.normal_rows(ev.pending[t.name], ev.quantities[t.name].jacobians)
                   for t in ev.coupling_terms() if t.name in ev.pending], D, B1, B2, g)
    return NormalEquations(D, B1, B2, g)


def gradient(problem: TrackProblem, ev: Evaluation) -> NDArray[np.float64]:
    """``J^T r`` ``(T, nv)`` of an evaluation with Jacobians: the cost's exact gradient."""
    T, nv = ev.T, problem.nv
    g = np.zeros((T, nv))
    for b in ev.batches.values():
        g += np.matmul(b.J.transpose(0, 2, 1), b.r[:, :, None])[:, :, 0]
    for t in range(T):
        if len(ev.frame_r[t]):
            g[t] += ev.frame_J[t].T @ ev.frame_r[t]
    for rows in ev.diagonal:
        D = np.zeros((T, nv, nv))
        rows.add_to(D, g)
    for rows in ev.coupling_rows():
        g += rows.gradient(T, nv)
    return g
