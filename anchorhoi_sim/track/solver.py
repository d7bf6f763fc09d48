"""Whole-sequence Levenberg-Marquardt with box bounds, exploiting the banded structure.

Frames couple only through the temporal rows (velocity, stance and a held object: t, t+1;
acceleration: t-1, t, t+1), so the Gauss-Newton matrix ``J^T J`` over the stacked ``T * nv``
increments is block-pentadiagonal with ``(nv x nv)`` blocks, factored in ``O(T nv^3)`` (never a
dense ``(T nv)^2`` system;
:mod:`~anchorhoi_sim.track.banded`). Sequences of :data:`~anchorhoi_sim.track.banded.MIN_SPLIT_FRAMES`
frames or more are evaluated and solved in two halves, the second in a worker process when the
machine has a second core (:mod:`~anchorhoi_sim.track.partition`); the result is the same either way.
Hinge limits are box bounds: hinges sitting on a bound whose gradient points outward are frozen for
the step (active set), and trial points are clipped into the box.

Dofs in ``problem.fixed`` are frozen the same way on every iteration (held at their start value).

Each step is scaled down so that no dof moves more than ``max_step`` (rad or m) per iteration.

Stopping (:class:`~anchorhoi_sim.track.settings.SolverSettings`): relative cost decrease below
``ftol`` on a step the quadratic model predicted well (gain ratio above ``good_fit``) or for which
the model itself predicted a relative decrease below ``ptol`` (its minimum is near; a small decrease
after a poorly predicted step that promised much more says the model is off, not that the minimum is
near), ``slow_iterations`` accepted steps in a row each lowering the cost by less than ``ftol``
however well predicted (a poorly modelled tail gains little per iteration), step norm below ``xtol``
(tangent units), damping above ``mu_max`` (no descent possible), or ``max_iterations``; the reason
is reported.
"""

from __future__ import annotations

import dataclasses
import time
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from anchorhoi_sim.track.banded import NotPositiveDefinite
from anchorhoi_sim.track.partition import sequence_solver
from anchorhoi_sim.track.problem import TrackProblem, clamp_hinges, integrate
from anchorhoi_sim.track.residuals import Evaluation
from anchorhoi_sim.track.settings import SolverSettings


@dataclass
class SolveResult:
    """Outcome of :func:`levenberg_marquardt` (``evaluation``: the final configuration's, ``None``
    for a sequence solved in two halves)."""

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


def levenberg_marquardt(problem: TrackProblem, qpos0: NDArray[np.float64], *, max_iterations: int | None = None,
                        progress: bool = True, desc: str = "track", place="auto",
                        settings: SolverSettings | None = None, **rules: float) -> SolveResult:
    """Minimise the tracking cost from ``qpos0`` ``(T, nq)``; deterministic for a given input.

    Stopping rules: ``settings`` (default ``problem.settings.solver``; module docstring) with the
    fields named in ``rules`` replaced (e.g. ``ftol=1e-6``), and at most ``max_iterations``
    iterations (default its ``iterations``). Sequences of
    :data:`~anchorhoi_sim.track.banded.MIN_SPLIT_FRAMES` frames or more are solved in two halves
    (:class:`~anchorhoi_sim.track.partition.SplitSequence`; ``place`` says where the second half runs:
    ``None`` in this process, ``"auto"`` in a worker process once one runs), shorter ones whole; the
    result is the same wherever the second half runs."""
    from anchorhoi_sim.progress import progress_bar

    st = dataclasses.replace(settings if settings is not None else problem.settings.solver, **rules)
    max_iterations = st.iterations if max_iterations is None else max_iterations
    ftol, good_fit, ptol, xtol, mu0, mu_max = st.ftol, st.good_fit, st.ptol, st.xtol, st.mu0, st.mu_max
    max_step, slow_iterations = st.max_step, st.slow_iterations

    t_start = time.perf_counter()
    q = clamp_hinges(problem.layout, qpos0)
    seq = sequence_solver(problem, place=place)
    bar = progress_bar(total=max_iterations, enabled=progress, desc=desc, unit="it")
    try:
        ev = seq.evaluate(q)
        cost = ev.cost
        log = [{"iteration": 0, "cost": cost, "step": 0.0, "mu": mu0, "seconds": time.perf_counter() - t_start,
                "accepted": True, **{f"cost_{k}": v for k, v in ev.costs.items()}}]
        mu, nu = mu0, 2.0
        reason = "max_iterations"
        it = 0
        slow = 0
        while it < max_iterations:
            it += 1
            ne = seq.accept()
            frozen = _active_bounds(problem, q, ne.g)
            if problem.fixed is not None:
                frozen |= problem.fixed
            diag = np.einsum("tii->ti", ne.D).copy()
            scale = np.maximum(diag, 1e-6)
            accepted = False
            # frozen dofs: rows and columns of H cleared (in the factorisation), unit pivot, zero
            # gradient
            g = np.where(frozen, 0.0, ne.g)
            while mu <= mu_max:
                try:
                    step = seq.solve(-g, np.where(frozen, 0.0, mu * scale), frozen)
                except NotPositiveDefinite:
                    mu *= 10.0
                    continue
                largest = float(np.abs(step).max(initial=0.0))
                if largest > max_step:          # trust region on each dof: poorly observed dofs (a
                    step *= max_step / largest  # neck behind occlusion) would otherwise leap
                predicted = -(g * step).sum() - 0.5 * (step * ne.matvec(step)).sum()
                q_new = clamp_hinges(problem.layout, integrate(problem.model, q, step))
                ev_new = seq.evaluate(q_new)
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
            slow = slow + 1 if rel < ftol else 0
            if slow_iterations and slow >= slow_iterations:
                reason = "slow_progress"
                break
            if snorm < xtol:
                reason = "step_norm"
                break
    finally:
        bar.close()
        seq.close()
    return SolveResult(q, cost, dict(ev.costs), it, reason, log, ev if isinstance(ev, Evaluation) else None,
                       time.perf_counter() - t_start)
