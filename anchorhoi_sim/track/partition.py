"""The solver's per-trial work on a sequence cut into two halves that can run in two processes.

A whole-sequence Levenberg-Marquardt trial is: evaluate every frame (MuJoCo kinematics, Jacobians,
distance queries: independent per frame), form the normal equations (per-frame blocks, plus the
rows that couple neighbouring frames), and solve the banded system. :class:`SplitSequence` gives
frames ``[0, h)`` and ``[h, T)`` a :class:`SequenceHalf` each: its frames' per-frame work and its
side of :class:`~anchorhoi_sim.track.banded.SplitCholesky`'s solve. It adds the rows of the coupling
terms (cheap, vectorised) itself, from both halves' per-frame quantities: a coupling term is present
in both halves or in neither, whichever half its rows fall in.

The first half runs in this process, the second here or in a worker process
(:mod:`~anchorhoi_sim.track.worker`); both work on the arrays of an :class:`ArrayBundle`, which a
worker shares through shared memory. Either way the same arithmetic runs on the same inputs, so the
result does not depend on where it ran, nor on how many cores the machine has.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from anchorhoi_sim.track.arrays import ArrayBundle
from anchorhoi_sim.track.banded import (MIN_SPLIT_FRAMES, BlockCholesky, Half, NormalEquations, assemble,
                                        separator_frame, separator_solve, separator_substitute)
from anchorhoi_sim.track.normal import add_couplings, frame_normal_equations, normal_equations
from anchorhoi_sim.track.problem import TrackProblem
from anchorhoi_sim.track.residuals import evaluate
from anchorhoi_sim.track.terms import build_terms
from anchorhoi_sim.track.terms.base import CouplingTerm
from anchorhoi_sim.track.worker import WorkerGone, placement


def jacobian_name(term: str, key: str) -> str:
    """The :class:`ArrayBundle` name of a coupling term's per-frame Jacobian ``key``."""
    return f"{term}.{key}"


def array_specs(T: int, nv: int, nq: int, coupling: list[CouplingTerm] = ()) -> dict[str, tuple[tuple[int, ...], str]]:
    """Shapes and dtypes of the arrays both halves read and write (:class:`ArrayBundle`): the
    banded system, and the per-frame Jacobians of the ``coupling`` terms."""
    specs = {"qpos": ((T, nq), "f8"), "D": ((T, nv, nv), "f8"), "B1": ((max(T - 1, 0), nv, nv), "f8"),
             "B2": ((max(T - 2, 0), nv, nv), "f8"), "g": ((T, nv), "f8"), "b": ((T, nv), "f8"),
             "damping": ((T, nv), "f8"), "frozen": ((T, nv), "u1")}
    for term in coupling:
        for key, shape in term.jacobian_shapes(T, nv).items():
            specs[jacobian_name(term.name, key)] = (shape, "f8")
    return specs


class SequenceHalf:
    """One half of a split sequence: its frames and its side of the banded solve, on the arrays of an
    :class:`ArrayBundle` (see the module docstring). ``problem`` is the whole problem cut to those
    frames (:meth:`~anchorhoi_sim.track.problem.TrackProblem.frames`): frames ``[0, h)`` are the left
    half, frames ``[h, T)`` the right one."""

    def __init__(self, problem: TrackProblem, T: int, arrays: ArrayBundle) -> None:
        self.problem, self.T, self.arrays = problem, T, arrays
        lo = problem.first_frame
        self.frames = slice(lo, lo + problem.T)
        self.half = Half(T, problem.nv, separator_frame(T), "left" if lo == 0 else "right")
        self._ev = None

    def evaluate(self) -> tuple[dict[str, float], dict[str, dict[str, NDArray[np.float64]]]]:
        """Evaluate the frames at ``arrays['qpos']``; returns their costs and, per coupling term, its
        per-frame values (:class:`~anchorhoi_sim.track.terms.base.Quantities`)."""
        self._ev = evaluate(self.problem, np.array(self.arrays["qpos"][self.frames]), jac=True, coupled=False)
        return self._ev.costs, {name: q.values for name, q in self._ev.quantities.items()}

    def accept(self) -> None:
        """Write the last evaluation's per-frame normal equations and the coupling terms' per-frame
        Jacobians into the arrays."""
        D, g = frame_normal_equations(self.problem, self._ev)
        self.arrays["D"][self.frames], self.arrays["g"][self.frames] = D, g
        for name, q in self._ev.quantities.items():
            for key, J in (q.jacobians or {}).items():
                self.arrays[jacobian_name(name, key)][self.frames] = J

    def factor(self) -> tuple[tuple[NDArray[np.float64], ...], NDArray[np.float64]]:
        """Factor this half of the loaded system and substitute ``arrays['b']`` forward; returns its
        separator parts (:meth:`~anchorhoi_sim.track.banded.Half.factor`) and corrections."""
        a = self.arrays
        parts = self.half.factor(a["D"], a["B1"], a["B2"], a["damping"], a["frozen"].view(bool))
        return parts, self.half.forward(a["b"])

    def backward(self, x_sep: NDArray[np.float64]) -> NDArray[np.float64]:
        """This half's interior solution for the separator's ``x_sep`` ``(2, nv)``."""
        return self.half.backward(x_sep)


class LocalRunner:
    """Runs a :class:`SequenceHalf` in this process (calls complete when they are made)."""

    def __init__(self, second: SequenceHalf) -> None:
        self.second = second

    def submit(self, method: str, *args):
        return _Done(getattr(self.second, method)(*args))

    def close(self) -> None:
        pass


@dataclass
class _Done:
    value: object

    def result(self):
        return self.value


@dataclass
class Costs:
    """Costs of one evaluated configuration (what the solver logs and compares)."""

    costs: dict[str, float]

    @property
    def cost(self) -> float:
        return float(sum(self.costs.values()))


class WholeSequence:
    """The same interface as :class:`SplitSequence` on the whole sequence in one piece (short
    sequences): :func:`~anchorhoi_sim.track.residuals.evaluate`, ``normal_equations`` and one
    :class:`~anchorhoi_sim.track.banded.BlockCholesky`."""

    def __init__(self, problem: TrackProblem) -> None:
        self.problem = problem
        self.cholesky = BlockCholesky(problem.T, problem.nv)
        self.evaluation = None                  # the last evaluated configuration's
        self._ne = None

    def evaluate(self, qpos: NDArray[np.float64]):
        self.evaluation = evaluate(self.problem, qpos, jac=True)
        return self.evaluation

    def accept(self):
        self._ne = normal_equations(self.problem, self.evaluation)
        return self._ne

    def solve(self, b: NDArray[np.float64], damping: NDArray[np.float64],
              frozen: NDArray[np.bool_] | None) -> NDArray[np.float64]:
        ne = self._ne
        return self.cholesky.solve(ne.D, ne.B1, ne.B2, b, damping, frozen if frozen is not None and frozen.any() else None)

    def close(self) -> None:
        pass


def sequence_solver(problem: TrackProblem, place="auto") -> "WholeSequence | SplitSequence":
    """:class:`SplitSequence` for sequences of :data:`~anchorhoi_sim.track.banded.MIN_SPLIT_FRAMES`
    frames or more, else :class:`WholeSequence`. ``place``: where the second half runs (see
    :class:`SplitSequence`); ``"auto"``: in the worker process once it runs
    (:func:`~anchorhoi_sim.track.worker.placement`), in this one until then."""
    if problem.T >= MIN_SPLIT_FRAMES:
        if place == "auto":
            return SplitSequence(problem, placement(), later=placement)
        return SplitSequence(problem, place)
    return WholeSequence(problem)


class SplitSequence:
    """Evaluate, form and solve the normal equations of ``problem`` with frames ``[0, h)`` here and
    ``[h, T)`` in a :class:`SequenceHalf`.

    ``place``: ``None`` runs the second half in this process; else a callable ``(second_problem, T,
    specs) -> (runner, ArrayBundle)`` that places it elsewhere (raising
    :class:`~anchorhoi_sim.track.worker.WorkerGone` if it cannot). ``later``: while the second half runs
    here, asked before each evaluation for such a callable (``None``: not yet); the second half then
    moves there with the arrays' contents (the arithmetic stays the same).
    """

    def __init__(self, problem: TrackProblem, place=None, later=None) -> None:
        T, nv, nq = problem.T, problem.nv, problem.model.nq
        self.problem, self.T, self.nv = problem, T, nv
        self.s = separator_frame(T)
        self.h = self.s + 1
        second = problem.frames(self.h, T)
        self.coupling = [t for t in build_terms(problem) if isinstance(t, CouplingTerm)]
        specs = array_specs(T, nv, nq, self.coupling)
        self._second, self._specs, self._later = second, specs, later
        self.runner = None
        if place is not None:
            try:
                self.runner, self.arrays = place(second, T, specs)
                self._later = None
            except WorkerGone:                  # carry on here
                self.runner = None
        if self.runner is None:
            self.arrays = ArrayBundle(specs)
            self.runner = LocalRunner(SequenceHalf(second, T, self.arrays))
        self.first = SequenceHalf(problem.frames(0, self.h), T, self.arrays)
        self._pending: tuple | None = None

    def _finish(self, job, method: str, *args):
        """``job``'s result; if the worker is gone, the second half moves here (on the same arrays)
        and redoes what ``method`` needs, with the same arithmetic."""
        try:
            return job.result()
        except WorkerGone:
            pass
        self.runner.close()
        second = SequenceHalf(self._second, self.T, self.arrays)
        self.runner = LocalRunner(second)
        if method == "accept":                  # the evaluation it accepts was the worker's
            second.evaluate()
        if method == "backward":                # so was the factor
            second.factor()
        return getattr(second, method)(*args)

    def _move_when_placed(self) -> None:
        """Move the second half where ``later`` says, if it says so now."""
        place = self._later() if self._later is not None and isinstance(self.runner, LocalRunner) else None
        if place is None:
            return
        self._later = None
        try:
            runner, arrays = place(self._second, self.T, self._specs)
        except WorkerGone:
            return
        for name in self._specs:
            arrays[name][...] = self.arrays[name]
        self.runner, self.arrays = runner, arrays
        self.first.arrays = arrays

    def evaluate(self, qpos: NDArray[np.float64]) -> Costs:
        """Costs at ``qpos`` ``(T, nq)`` (both halves' per-frame blocks and the coupling rows); the
        evaluation is kept for :meth:`accept`."""
        self._move_when_placed()
        self.arrays["qpos"][...] = qpos
        job = self.runner.submit("evaluate")
        costs_1, values_1 = self.first.evaluate()
        costs_2, values_2 = self._finish(job, "evaluate")
        costs = {k: v + costs_2[k] for k, v in costs_1.items()}
        pending = []
        for term in self.coupling:
            first, second = values_1[term.name], values_2[term.name]
            values = {k: np.concatenate([first[k], second[k]]) for k in first}
            c, p = term.coupled(qpos, values, True)
            costs.update(c)
            pending.append((term, p))
        self._pending = pending
        return Costs(costs)

    def accept(self) -> NormalEquations:
        """The normal equations at the last evaluated configuration."""
        job = self.runner.submit("accept")
        self.first.accept()
        self._finish(job, "accept")
        a = self.arrays
        a["B1"][...] = 0.0
        a["B2"][...] = 0.0
        rows = [term.normal_rows(p, {k: a[jacobian_name(term.name, k)] for k in term.jacobian_shapes(self.T, self.nv)})
                for term, p in self._pending]
        add_couplings(rows, a["D"], a["B1"], a["B2"], a["g"])
        return NormalEquations(a["D"], a["B1"], a["B2"], a["g"])

    def solve(self, b: NDArray[np.float64], damping: NDArray[np.float64],
              frozen: NDArray[np.bool_] | None) -> NDArray[np.float64]:
        """``x`` ``(T, nv)`` solving the last accepted normal equations (``damping`` on the diagonal,
        ``frozen`` dofs held) for ``b`` ``(T, nv)``; raises
        :class:`~anchorhoi_sim.track.banded.NotPositiveDefinite` as the block solver does."""
        a = self.arrays
        a["b"][...] = b
        a["damping"][...] = damping
        a["frozen"][...] = False if frozen is None else frozen
        job = self.runner.submit("factor")
        error = None
        try:
            parts_1, corr_1 = self.first.factor()
        except ArithmeticError as e:            # still collect the other half's reply
            error = e
        parts_2, corr_2 = self._finish(job, "factor")
        if error is not None:
            raise error
        factor = separator_solve([parts_1, parts_2])
        x_sep = separator_substitute(factor, b[self.s:self.s + 2], [corr_1, corr_2])
        job = self.runner.submit("backward", x_sep)
        x_left = self.first.backward(x_sep)
        return assemble((self.T, self.nv), self.s, x_left, x_sep, self._finish(job, "backward", x_sep))

    def close(self) -> None:
        self.runner.close()
