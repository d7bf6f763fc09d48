"""Baselines on the same objective: the seed's Adam (lr 0.01, 1000 iterations, analytic gradient
``J^T r``) and ``scipy.optimize.least_squares`` with finite-difference Jacobians."""

from __future__ import annotations

import time

import numpy as np
from numpy.typing import NDArray

from anchorhoi_sim.track.problem import TrackProblem, clamp_hinges, integrate
from anchorhoi_sim.track.normal import gradient
from anchorhoi_sim.track.residuals import dense_residual, evaluate


def adam(problem: TrackProblem, qpos0: NDArray[np.float64], *, lr: float = 0.01, iterations: int = 1000,
         betas: tuple[float, float] = (0.9, 0.999), eps: float = 1e-8) -> tuple[NDArray[np.float64], float, float]:
    """The seed's optimiser on the tangent space (``problem.fixed`` dofs stay put); returns
    ``(qpos, final cost, seconds)``."""
    t0 = time.perf_counter()
    q = clamp_hinges(problem.layout, qpos0)
    m1 = np.zeros((len(q), problem.nv))
    m2 = np.zeros_like(m1)
    for k in range(1, iterations + 1):
        g = gradient(problem, evaluate(problem, q, jac=True))
        if problem.fixed is not None:
            g = np.where(problem.fixed, 0.0, g)
        m1 = betas[0] * m1 + (1 - betas[0]) * g
        m2 = betas[1] * m2 + (1 - betas[1]) * g * g
        step = -lr * (m1 / (1 - betas[0] ** k)) / (np.sqrt(m2 / (1 - betas[1] ** k)) + eps)
        q = clamp_hinges(problem.layout, integrate(problem.model, q, step))
    cost = evaluate(problem, q, jac=False).cost
    return q, cost, time.perf_counter() - t0


def scipy_least_squares(problem: TrackProblem, qpos0: NDArray[np.float64], *, max_nfev: int = 20
                        ) -> tuple[NDArray[np.float64], float, float]:
    """``scipy.optimize.least_squares`` (trf, 2-point finite differences) over tangent offsets from
    ``qpos0`` (``problem.fixed`` dofs are not variables); penetration rows are kept at a fixed count by
    the dense mode. Small problems only."""
    from scipy.optimize import least_squares

    T, nv = len(qpos0), problem.nv
    base = clamp_hinges(problem.layout, qpos0)
    size = {}
    free = np.ones(T * nv, bool) if problem.fixed is None else ~problem.fixed.ravel()

    def full(x: NDArray[np.float64]) -> NDArray[np.float64]:
        dq = np.zeros(T * nv)
        dq[free] = x
        return dq.reshape(T, nv)

    def fun(x: NDArray[np.float64]) -> NDArray[np.float64]:
        q = clamp_hinges(problem.layout, integrate(problem.model, base, full(x)))
        r = dense_residual(evaluate(problem, q, jac=False, dense_penetration=True))
        size.setdefault("m", len(r))
        return r

    t0 = time.perf_counter()
    sol = least_squares(fun, np.zeros(int(free.sum())), jac="2-point", method="trf", max_nfev=max_nfev, x_scale=1.0)
    q = clamp_hinges(problem.layout, integrate(problem.model, base, full(sol.x)))
    return q, evaluate(problem, q, jac=False).cost, time.perf_counter() - t0
