"""Whole-sequence Levenberg-Marquardt with box bounds, exploiting the banded structure.

Frames couple only through the temporal block (velocity and stance: t, t+1; acceleration: t-1, t,
t+1), so the Gauss-Newton matrix ``J^T J`` over the stacked ``T * nv`` increments is block-pentadiagonal with
``(nv x nv)`` blocks. :class:`BlockCholesky` factors it in ``O(T nv^3)`` (never a dense
``(T nv)^2`` system). Hinge limits are box bounds: hinges sitting on a bound whose gradient points
outward are frozen for the step (active set), and trial points are clipped into the box.

Dofs in ``problem.fixed`` are frozen the same way on every iteration (held at their start value).

Each step is scaled down so that no dof moves more than ``max_step`` (rad or m) per iteration.

Stopping: relative cost decrease below ``ftol`` on a step the quadratic model predicted well (gain
ratio above ``good_fit``) or for which the model itself predicted a relative decrease below ``ptol``
(its minimum is near; a small decrease after a poorly predicted step that promised much more says the
model is off, not that the minimum is near), step norm below ``xtol`` (tangent units), damping above
``mu_max`` (no descent possible), or ``max_iterations``; the reason is reported.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray
from scipy.linalg import blas, lapack

from anchorhoi_sim.track.problem import TrackProblem, clamp_hinges, integrate
from anchorhoi_sim.track.residuals import Evaluation, evaluate


@dataclass
class NormalEquations:
    """``H = J^T J`` as blocks and the gradient ``g = J^T r``.

    Attributes: D ``(T, nv, nv)`` diagonal blocks; B1 ``(T-1, nv, nv)`` = H[t, t+1];
    B2 ``(T-2, nv, nv)`` = H[t, t+2]; g ``(T, nv)``.
    """

    D: NDArray[np.float64]
    B1: NDArray[np.float64]
    B2: NDArray[np.float64]
    g: NDArray[np.float64]

    def matvec(self, x: NDArray[np.float64]) -> NDArray[np.float64]:
        """``H @ x`` for ``x`` ``(T, nv)``."""
        y = np.einsum("tij,tj->ti", self.D, x)
        y[:-1] += np.einsum("tij,tj->ti", self.B1, x[1:])
        y[1:] += np.einsum("tji,tj->ti", self.B1, x[:-1])
        if len(self.B2):
            y[:-2] += np.einsum("tij,tj->ti", self.B2, x[2:])
            y[2:] += np.einsum("tji,tj->ti", self.B2, x[:-2])
        return y


def normal_equations(problem: TrackProblem, ev: Evaluation) -> NormalEquations:
    """Accumulate ``J^T J`` blocks and ``J^T r`` from an evaluation with Jacobians."""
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
    B1 = np.zeros((max(T - 1, 0), nv, nv))
    B2 = np.zeros((max(T - 2, 0), nv, nv))
    if ev.temporal is not None:
        ev.temporal.add_normal_equations(ev.temporal_r, D, B1, B2, g)
    if ev.pair is not None and len(ev.pair[0]):
        t, r, Ja, Jb = ev.pair
        # only the dofs that move the feet (root and legs) have nonzero columns
        cols = np.flatnonzero(np.abs(Ja).sum(axis=(0, 1)) + np.abs(Jb).sum(axis=(0, 1)))
        Ja, Jb = Ja[:, :, cols], Jb[:, :, cols]
        JaT, JbT = Ja.transpose(0, 2, 1), Jb.transpose(0, 2, 1)
        # flat indices of the (cols x cols) sub-blocks of blocks t; one block per interval: t is unique
        idx = t[:, None] * (nv * nv) + (cols[:, None] * nv + cols[None, :]).ravel()[None, :]
        n = len(t)
        D.reshape(-1)[idx] += np.matmul(JaT, Ja).reshape(n, -1)
        D.reshape(-1)[idx + nv * nv] += np.matmul(JbT, Jb).reshape(n, -1)
        B1.reshape(-1)[idx] += np.matmul(JaT, Jb).reshape(n, -1)
        g += ev.pair_gradient(nv)
    return NormalEquations(D, B1, B2, g)


class NotPositiveDefinite(ArithmeticError):
    pass


class BlockCholesky:
    """Solver of symmetric block-pentadiagonal systems ``H x = b`` of one shape (``T`` blocks of ``n``).

    Block Cholesky ``H = L L^T`` with ``L[t, t] = C_t`` (lower), ``L[t, t-1]``, ``L[t, t-2]``, in
    BLAS-3 steps per block: two triangular solves (``dtrsm``), two symmetric rank-k updates
    (``dsyrk``), one ``dgemm`` and one ``dpotrf`` (about ``6 n^3`` flops; no explicit inverses).
    The factor blocks are written in place into arrays allocated once (Fortran-order views of
    ``(T, n, n)`` buffers), so repeated solves (one per damping trial) allocate nothing per block.
    The inputs ``D``, ``B1``, ``B2`` are never written (one factorisation per damping trial).
    """

    def __init__(self, T: int, n: int) -> None:
        self.shape = (T, n)

        def blocks() -> list[NDArray[np.float64]]:
            return list(np.empty((T, n, n)).transpose(0, 2, 1))

        self._C = blocks()                 # lower Cholesky factors of the pivots
        self._L1 = blocks()                # L[t, t-1]
        self._L2 = blocks()                # L[t, t-2]
        self._L1T = [b.T for b in self._L1]
        self._L2T = [b.T for b in self._L2]

    def solve(self, D: NDArray[np.float64], B1: NDArray[np.float64], B2: NDArray[np.float64],
              b: NDArray[np.float64], damping: NDArray[np.float64] | None = None,
              frozen: NDArray[np.bool_] | None = None) -> NDArray[np.float64]:
        """``x`` ``(T, n)`` for the blocks ``D`` ``(T, n, n)``, ``B1`` = H[t, t+1], ``B2`` = H[t, t+2]
        and ``b`` ``(T, n)``; ``damping`` ``(T, n)`` is added to the diagonal of ``D``; on ``frozen``
        ``(T, n)`` dofs the rows and columns of H count as 0 with a unit pivot (``D``, ``B1`` and ``B2``
        are not modified). Raises :class:`NotPositiveDefinite` if a pivot block is not positive definite."""
        if D.shape[:2] != self.shape:
            raise ValueError(f"system of shape {D.shape[:2]}, solver built for {self.shape}")
        self._factor(D, B1, B2, damping, frozen)
        return self._substitute(b)

    def _factor(self, D: NDArray[np.float64], B1: NDArray[np.float64], B2: NDArray[np.float64],
                damping: NDArray[np.float64] | None, frozen: NDArray[np.bool_] | None) -> None:
        """Block by block, the factor of H (+ damping, frozen dofs cleared) into the buffers."""
        T, n = self.shape
        C, L1, L2 = self._C, self._L1, self._L2
        B1T, B2T = B1.transpose(0, 2, 1), B2.transpose(0, 2, 1)   # Fortran-order views: H[t+1, t], H[t+2, t]
        diag = np.arange(n)
        fz = [None] * T if frozen is None else [np.flatnonzero(f) if f.any() else None for f in frozen]
        dtrsm, dsyrk, dgemm = blas.dtrsm, blas.dsyrk, blas.dgemm
        for t in range(T):
            S = C[t]
            _copy_cleared(S, D[t], fz[t], fz[t])
            if fz[t] is not None:
                S[fz[t], fz[t]] = 1.0
            if damping is not None:
                S[diag, diag] += damping[t]
            if t >= 1:
                l1 = L1[t]
                _copy_cleared(l1, B1T[t - 1], fz[t], fz[t - 1])
            if t >= 2:                          # L2 C_{t-2}^T = H[t, t-2]
                l2 = L2[t]
                _copy_cleared(l2, B2T[t - 2], fz[t], fz[t - 2])
                dtrsm(1.0, C[t - 2], l2, side=1, lower=1, trans_a=1, overwrite_b=1)
                dsyrk(-1.0, l2, beta=1.0, c=S, lower=1, overwrite_c=1)
                dgemm(-1.0, l2, L1[t - 1], beta=1.0, c=l1, trans_b=1, overwrite_c=1)
            if t >= 1:                          # L1 C_{t-1}^T = H[t, t-1] - L2 L1[t-1]^T
                dtrsm(1.0, C[t - 1], l1, side=1, lower=1, trans_a=1, overwrite_b=1)
                dsyrk(-1.0, l1, beta=1.0, c=S, lower=1, overwrite_c=1)
            _, info = lapack.dpotrf(S, lower=1, clean=1, overwrite_a=1)
            if info != 0:
                raise NotPositiveDefinite(f"block {t} is not positive definite")

    def _substitute(self, b: NDArray[np.float64]) -> NDArray[np.float64]:
        """Forward then backward substitution with the factor of the last :meth:`_factor`."""
        T, _ = self.shape
        C, L1, L2 = self._C, self._L1, self._L2
        dtrsv, matmul = blas.dtrsv, np.matmul
        tmp = np.empty(b.shape[1])
        y = np.array(b, dtype=float)            # each row becomes its solution in place
        for t in range(T):
            r = y[t]
            if t >= 1:
                r -= matmul(L1[t], y[t - 1], out=tmp)
            if t >= 2:
                r -= matmul(L2[t], y[t - 2], out=tmp)
            dtrsv(C[t], r, lower=1, overwrite_x=1)
        L1T, L2T = self._L1T, self._L2T
        x = y
        for t in range(T - 1, -1, -1):
            r = x[t]
            if t + 1 < T:
                r -= matmul(L1T[t + 1], x[t + 1], out=tmp)
            if t + 2 < T:
                r -= matmul(L2T[t + 2], x[t + 2], out=tmp)
            dtrsv(C[t], r, lower=1, trans=1, overwrite_x=1)
        return x


def _copy_cleared(dst: NDArray[np.float64], src: NDArray[np.float64], rows: NDArray[np.int_] | None,
                  cols: NDArray[np.int_] | None) -> None:
    """``dst[...] = src`` with the given rows and columns set to 0 (``None``: none)."""
    dst[...] = src
    if rows is not None:
        dst[rows, :] = 0.0
    if cols is not None:
        dst[:, cols] = 0.0


def block_cholesky_solve(D: NDArray[np.float64], B1: NDArray[np.float64], B2: NDArray[np.float64],
                         b: NDArray[np.float64]) -> NDArray[np.float64]:
    """Solve the symmetric block-pentadiagonal system ``H x = b`` (``b``, ``x``: ``(T, n)``) once
    (see :class:`BlockCholesky`)."""
    return BlockCholesky(*D.shape[:2]).solve(D, B1, B2, b)


@dataclass
class SolveResult:
    """Outcome of :func:`levenberg_marquardt`."""

    qpos: NDArray[np.float64]
    cost: float
    costs: dict[str, float]
    iterations: int
    reason: str
    log: list[dict] = field(default_factory=list)
    evaluation: Evaluation | None = None
    seconds: float = 0.0


def _active_bounds(problem: TrackProblem, qpos: NDArray[np.float64], g: NDArray[np.float64]) -> NDArray[np.bool_]:
    """``(T, nv)`` mask of hinge dofs on a bound with the gradient pushing outward (frozen this step)."""
    lay = problem.layout
    q = qpos[:, lay.hinge_qpos]
    gh = g[:, lay.hinge_dofs]
    tol = 1e-10
    frozen = ((q <= lay.hinge_lo + tol) & (gh > 0)) | ((q >= lay.hinge_hi - tol) & (gh < 0))
    mask = np.zeros_like(g, dtype=bool)
    mask[:, lay.hinge_dofs] = frozen
    return mask


def levenberg_marquardt(problem: TrackProblem, qpos0: NDArray[np.float64], *, max_iterations: int = 30,
                        ftol: float = 5e-3, good_fit: float = 0.25, ptol: float = 5e-3, xtol: float = 1e-6,
                        mu0: float = 1e-3, mu_max: float = 1e8, max_step: float = 0.5,
                        progress: bool = True, desc: str = "track") -> SolveResult:
    """Minimise the tracking cost from ``qpos0`` ``(T, nq)``; deterministic for a given input."""
    from anchorhoi_sim.progress import progress_bar

    t_start = time.perf_counter()
    q = clamp_hinges(problem.layout, qpos0)
    ev = evaluate(problem, q, jac=True)
    cost = ev.cost
    log = [{"iteration": 0, "cost": cost, "step": 0.0, "mu": mu0, "seconds": time.perf_counter() - t_start,
            "accepted": True, **{f"cost_{k}": v for k, v in ev.costs.items()}}]
    mu, nu = mu0, 2.0
    cholesky = BlockCholesky(len(q), problem.nv)
    reason = "max_iterations"
    it = 0
    bar = progress_bar(total=max_iterations, enabled=progress, desc=desc, unit="it")
    try:
        while it < max_iterations:
            it += 1
            ne = normal_equations(problem, ev)
            frozen = _active_bounds(problem, q, ne.g)
            if problem.fixed is not None:
                frozen |= problem.fixed
            diag = np.einsum("tii->ti", ne.D).copy()
            scale = np.maximum(diag, 1e-6)
            accepted = False
            # frozen dofs: rows and columns of H cleared (in the factorisation), unit pivot, zero
            # gradient
            g = np.where(frozen, 0.0, ne.g)
            any_frozen = bool(frozen.any())
            while mu <= mu_max:
                try:
                    step = cholesky.solve(ne.D, ne.B1, ne.B2, -g, np.where(frozen, 0.0, mu * scale),
                                          frozen if any_frozen else None)
                except NotPositiveDefinite:
                    mu *= 10.0
                    continue
                largest = float(np.abs(step).max(initial=0.0))
                if largest > max_step:          # trust region on each dof: poorly observed dofs (a
                    step *= max_step / largest  # neck behind occlusion) would otherwise leap
                predicted = -(g * step).sum() - 0.5 * (step * ne.matvec(step)).sum()
                q_new = clamp_hinges(problem.layout, integrate(problem.model, q, step))
                ev_new = evaluate(problem, q_new, jac=True)
                actual = cost - ev_new.cost
                snorm = float(np.linalg.norm(step))
                if actual > 0:
                    rho = actual / max(predicted, 1e-300)
                    # Nielsen's damping update: shrink by up to 3x on a good model fit, reset the growth
                    mu = max(mu * max(1.0 / 3.0, 1.0 - (2.0 * rho - 1.0) ** 3), 1e-10)
                    nu = 2.0
                    rel = actual / max(cost, 1e-300)
                    promised = predicted / max(cost, 1e-300)
                    q, ev, cost = q_new, ev_new, ev_new.cost
                    accepted = True
                    log.append({"iteration": it, "cost": cost, "step": snorm, "mu": mu, "gain_ratio": float(rho),
                                "predicted_decrease": float(promised),
                                "seconds": time.perf_counter() - t_start, "accepted": True,
                                **{f"cost_{k}": v for k, v in ev.costs.items()}})
                    break
                mu *= nu
                nu *= 2.0
                log.append({"iteration": it, "cost": ev_new.cost, "step": snorm, "mu": mu,
                            "seconds": time.perf_counter() - t_start, "accepted": False})
                if snorm < xtol:
                    break
            bar.update(1)
            bar.set_postfix(cost=f"{cost:.4g}")
            if not accepted:
                reason = "step_norm" if log[-1]["step"] < xtol else "no_descent"
                break
            if rel < ftol and (rho > good_fit or promised < ptol):
                reason = "relative_cost_decrease"
                break
            if snorm < xtol:
                reason = "step_norm"
                break
    finally:
        bar.close()
    return SolveResult(q, cost, dict(ev.costs), it, reason, log, ev, time.perf_counter() - t_start)
