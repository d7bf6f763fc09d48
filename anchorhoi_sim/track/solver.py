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
        """``H @ x`` for ``x`` ``(T, nv)`` (batched matrix-vector products)."""
        y = _blocks_times(self.D, x)
        y[:-1] += _blocks_times(self.B1, x[1:])
        y[1:] += _blocks_times(self.B1, x[:-1], transpose=True)
        if len(self.B2):
            y[:-2] += _blocks_times(self.B2, x[2:])
            y[2:] += _blocks_times(self.B2, x[:-2], transpose=True)
        return y


def _blocks_times(A: NDArray[np.float64], x: NDArray[np.float64], transpose: bool = False) -> NDArray[np.float64]:
    """``A[t] @ x[t]`` (or ``A[t].T @ x[t]``) ``(k, n)`` for blocks ``A`` ``(k, n, n)`` and ``x`` ``(k, n)``."""
    if transpose:
        return np.matmul(x[:, None, :], A)[:, 0]
    return np.matmul(A, x[:, :, None])[:, :, 0]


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
    BLAS-3 steps per block: two triangular solves (``dtrsm``), one symmetric rank-``2n`` update of
    the pivot by ``[L[t, t-2], L[t, t-1]]`` (``dsyrk``), one ``dgemm`` and one ``dpotrf`` (about
    ``6 n^3`` flops; no explicit inverses). The pivots ``D_t`` + damping and the off-diagonal blocks
    ``H[t, t-1]``, ``H[t, t-2]`` (frozen rows and columns cleared) are copied into the factor buffers
    in one vectorised pass over all blocks first, so the per-block loop only calls BLAS and LAPACK.
    The buffers are allocated once (Fortran-order views of ``(T, n, n)`` and ``(T, 2, n, n)``
    arrays), so repeated solves (one per damping trial) allocate nothing per block. The inputs
    ``D``, ``B1``, ``B2`` are never written (one factorisation per damping trial).
    """

    def __init__(self, T: int, n: int) -> None:
        self.shape = (T, n)
        # _S[t] holds C_t^T (C-order), _L[t] holds L[t, t-2]^T, L[t, t-1]^T: Fortran-order block views
        self._S = np.empty((T, n, n))
        self._L = np.empty((T, 2, n, n))
        self._C = list(self._S.transpose(0, 2, 1))                      # lower Cholesky factors of the pivots
        self._L21 = list(self._L.reshape(T, 2 * n, n).transpose(0, 2, 1))   # (n, 2n): [L[t, t-2], L[t, t-1]]
        self._L2 = [b[:, :n] for b in self._L21]                        # L[t, t-2]
        self._L1 = [b[:, n:] for b in self._L21]                        # L[t, t-1]

    def solve(self, D: NDArray[np.float64], B1: NDArray[np.float64], B2: NDArray[np.float64],
              b: NDArray[np.float64], damping: NDArray[np.float64] | None = None,
              frozen: NDArray[np.bool_] | None = None) -> NDArray[np.float64]:
        """``x`` ``(T, n)`` for the blocks ``D`` ``(T, n, n)``, ``B1`` = H[t, t+1], ``B2`` = H[t, t+2]
        and ``b`` ``(T, n)``; ``damping`` ``(T, n)`` is added to the diagonal of ``D``; on ``frozen``
        ``(T, n)`` dofs the rows and columns of H count as 0 with a unit pivot (``D``, ``B1`` and ``B2``
        are not modified). Raises :class:`NotPositiveDefinite` if a pivot block is not positive definite."""
        if D.shape[:2] != self.shape:
            raise ValueError(f"system of shape {D.shape[:2]}, solver built for {self.shape}")
        self._load(D, B1, B2, damping, frozen)
        self._factor()
        return self._substitute(b)

    def _load(self, D: NDArray[np.float64], B1: NDArray[np.float64], B2: NDArray[np.float64],
              damping: NDArray[np.float64] | None, frozen: NDArray[np.bool_] | None) -> None:
        """All blocks at once into the buffers: pivots ``D_t`` + damping, ``H[t, t-1]`` and ``H[t, t-2]``,
        with the rows and columns of ``frozen`` ``(T, n)`` dofs cleared and a unit pivot."""
        S, L = self._S, self._L                 # transposed blocks: S[t] = C_t^T, L[t, k] = L[t, t-2+k]^T
        S[...] = D                              # = D^T: H is symmetric (only one triangle is read)
        L[1:, 1] = B1                           # H[t, t-1]^T = H[t-1, t]
        L[2:, 0] = B2
        if frozen is not None:
            t, i = np.nonzero(frozen)
            S[t, i, :] = 0.0
            S[t, :, i] = 0.0
            S[t, i, i] = 1.0
            L[t, :, :, i] = 0.0                 # rows of H[t, t-1], H[t, t-2]
            for k, off in ((1, 1), (0, 2)):     # columns of H[t+1, t], H[t+2, t]
                sel = t + off < len(L)
                L[t[sel] + off, k, i[sel], :] = 0.0
        if damping is not None:
            T, n = self.shape
            S.reshape(T, n * n)[:, ::n + 1] += damping  # the diagonals

    def _factor(self) -> None:
        """Block by block, the factor of the loaded blocks in place (see :meth:`_load`)."""
        T, _ = self.shape
        C, L1, L2, L21 = self._C, self._L1, self._L2, self._L21
        dtrsm, dsyrk, dgemm, dpotrf = blas.dtrsm, blas.dsyrk, blas.dgemm, lapack.dpotrf
        for t in range(T):
            S = C[t]
            if t >= 2:                          # L2 C_{t-2}^T = H[t, t-2]
                dtrsm(1.0, C[t - 2], L2[t], side=1, lower=1, trans_a=1, overwrite_b=1)
                dgemm(-1.0, L2[t], L1[t - 1], beta=1.0, c=L1[t], trans_b=1, overwrite_c=1)
            if t >= 1:                          # L1 C_{t-1}^T = H[t, t-1] - L2 L1[t-1]^T
                dtrsm(1.0, C[t - 1], L1[t], side=1, lower=1, trans_a=1, overwrite_b=1)
                dsyrk(-1.0, L21[t] if t >= 2 else L1[t], beta=1.0, c=S, lower=1, overwrite_c=1)
            _, info = dpotrf(S, lower=1, clean=0, overwrite_a=1)    # the upper triangle is never read
            if info != 0:
                raise NotPositiveDefinite(f"block {t} is not positive definite")

    def _substitute(self, b: NDArray[np.float64]) -> NDArray[np.float64]:
        """Forward then backward substitution with the factor of the last :meth:`_factor`."""
        T, n = self.shape
        C, L1, L2, L21 = self._C, self._L1, self._L2, self._L21
        dtrsv, dgemv = blas.dtrsv, blas.dgemv
        y = np.array(b, dtype=float)            # each row becomes its solution in place
        flat = y.reshape(-1)
        for t in range(T):                      # y_t = C_t^{-1} (b_t - L[t, t-2] y_{t-2} - L[t, t-1] y_{t-1})
            r = y[t]
            if t >= 2:
                dgemv(-1.0, L21[t], flat[(t - 2) * n:t * n], beta=1.0, y=r, overwrite_y=1)
            elif t == 1:
                dgemv(-1.0, L1[t], y[0], beta=1.0, y=r, overwrite_y=1)
            dtrsv(C[t], r, lower=1, overwrite_x=1)
        x = y
        for t in range(T - 1, -1, -1):          # x_t = C_t^{-T} (y_t - L[t+1, t]^T x_{t+1} - L[t+2, t]^T x_{t+2})
            r = x[t]
            if t + 1 < T:
                dgemv(-1.0, L1[t + 1], x[t + 1], beta=1.0, y=r, trans=1, overwrite_y=1)
            if t + 2 < T:
                dgemv(-1.0, L2[t + 2], x[t + 2], beta=1.0, y=r, trans=1, overwrite_y=1)
            dtrsv(C[t], r, lower=1, trans=1, overwrite_x=1)
        return x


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
