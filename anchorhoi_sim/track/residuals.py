"""One evaluation of the tracking objective: every term's rows (and Jacobians w.r.t. the per-frame
tangent increment ``dq``, ``qpos <- mj_integratePos(qpos, dq, 1)``) from one kinematics sweep.

The cost is ``1/2 sum |r|^2`` over the terms of :func:`~anchorhoi_sim.track.terms.build_terms`
(weights folded into the rows as square roots). The sweep and the term interface:
:mod:`~anchorhoi_sim.track.terms.base`. Rows of one frame are stacked in term order (keypoints first,
then the ragged per-frame blocks); rows coupling frames are formed from the whole sequence's
per-frame quantities (:class:`~anchorhoi_sim.track.terms.base.Quantities`).
"""

from __future__ import annotations

from collections.abc import Collection
from dataclasses import dataclass, field
from typing import Any

import mujoco
import numpy as np
from numpy.typing import NDArray

from anchorhoi_sim.track.problem import TrackProblem, integrate
from anchorhoi_sim.track.terms import build_terms
from anchorhoi_sim.track.terms.base import CouplingTerm, DiagonalRows, FrameBatch, Quantities, Sweep, Term


@dataclass
class FramePoses:
    """World poses of every frame from ``mj_kinematics`` (``None``: not requested).

    Attributes: xpos ``(T, nbody, 3)`` m, xmat ``(T, nbody, 9)``; site_xpos ``(T, nsite, 3)`` m;
    geom_xpos ``(T, ngeom, 3)`` m, geom_xmat ``(T, ngeom, 9)``.
    """

    xpos: NDArray[np.float64] | None
    xmat: NDArray[np.float64] | None
    site_xpos: NDArray[np.float64] | None
    geom_xpos: NDArray[np.float64] | None
    geom_xmat: NDArray[np.float64] | None


def frame_poses(model: mujoco.MjModel, data: mujoco.MjData, qpos: NDArray[np.float64], *, bodies: bool,
                sites: bool, geoms: bool) -> FramePoses:
    """Body, site and geom poses of every frame of ``qpos`` ``(T, nq)`` (``data`` is overwritten)."""
    T = len(qpos)

    def buf(flag: bool, n: int, k: int) -> NDArray[np.float64] | None:
        return np.empty((T, n, k)) if flag else None

    out = FramePoses(buf(bodies, model.nbody, 3), buf(bodies, model.nbody, 9), buf(sites, model.nsite, 3),
                     buf(geoms, model.ngeom, 3), buf(geoms, model.ngeom, 9))
    if bodies or sites or geoms:
        for t in range(T):
            data.qpos[:] = qpos[t]
            mujoco.mj_kinematics(model, data)
            if bodies:
                out.xpos[t] = data.xpos
                out.xmat[t] = data.xmat
            if sites:
                out.site_xpos[t] = data.site_xpos
            if geoms:
                out.geom_xpos[t] = data.geom_xpos
                out.geom_xmat[t] = data.geom_xmat
    return out


@dataclass
class Evaluation:
    """The terms' rows at one configuration ``(T, nq)``.

    Attributes:
        costs: ``{cost id: 1/2 |r|^2}`` in term order.
        terms: the terms evaluated.
        batches: rows with a fixed count per frame (:class:`~anchorhoi_sim.track.terms.base.FrameBatch`,
            the keypoints), first in each frame's stack.
        frame_r / frame_J: per frame, the other per-frame rows stacked in term order ``(m_t,)`` /
            ``(m_t, nv)`` (``None`` without Jacobians).
        diagonal: one-row-per-dof terms (:class:`~anchorhoi_sim.track.terms.base.DiagonalRows`, the prior).
        quantities: per coupling term, the per-frame quantities its rows are formed from.
        pending: per coupling term, what :meth:`~anchorhoi_sim.track.terms.base.CouplingTerm.coupled`
            returned (empty when the coupling rows were left out).
        measures: per-frame measurements the terms took (``contact_dist`` ``(T, P)`` m, ``pen_depth``
            ``(T,)`` m).
    """

    T: int
    nv: int
    contacts: int
    costs: dict[str, float]
    terms: tuple[Term, ...]
    batches: dict[str, FrameBatch]
    frame_r: list[NDArray[np.float64]]
    frame_J: list[NDArray[np.float64]] | None
    diagonal: list[DiagonalRows]
    quantities: dict[str, Quantities]
    pending: dict[str, Any] = field(default_factory=dict)
    measures: dict[str, NDArray[np.float64]] = field(default_factory=dict)

    @property
    def cost(self) -> float:
        return float(sum(self.costs.values()))

    @property
    def kp_r(self) -> NDArray[np.float64]:
        """``(T, 2K)`` keypoint rows (px, robust)."""
        b = self.batches.get("keypoints")
        return b.r if b is not None else np.zeros((self.T, 0))

    @property
    def contact_dist(self) -> NDArray[np.float64]:
        """``(T, P)`` m, ``|x_human - x_object|`` per contact pair (unweighted)."""
        return self.measures.get("contact_dist", np.zeros((self.T, self.contacts)))

    @property
    def pen_depth(self) -> NDArray[np.float64]:
        """``(T,)`` m, deepest human-object penetration per frame (>= 0)."""
        return self.measures.get("pen_depth", np.zeros(self.T))

    def coupling_terms(self) -> list[CouplingTerm]:
        return [t for t in self.terms if isinstance(t, CouplingTerm)]

    def coupling_rows(self, normal_model: bool = False) -> list:
        """The coupling terms' rows in term order: the cost's own (exact Jacobians), or with
        ``normal_model`` the model the normal equations take (Jacobians needed)."""
        return [t.normal_rows(self.pending[t.name], self.quantities[t.name].jacobians) if normal_model
                else t.exact_rows(self.pending[t.name], self.quantities[t.name].jacobians)
                for t in self.coupling_terms() if t.name in self.pending]


def evaluate(problem: TrackProblem, qpos: NDArray[np.float64], jac: bool = True,
             terms: Collection[str] | None = None, dense_penetration: bool = False,
             coupled: bool = True) -> Evaluation:
    """Every term of ``problem`` at ``qpos`` ``(T, nq)`` (Jacobians if ``jac``).

    ``terms``: only the terms with these cost ids (derivative checks, label evidence); default all.
    ``dense_penetration``: one penetration row per candidate pair (zeros included), a residual vector
    of fixed length (finite-difference baselines). ``coupled=False`` leaves out the rows that couple
    frames (their costs 0) but keeps their per-frame quantities: the per-frame part of a range of
    frames (:mod:`~anchorhoi_sim.track.partition` adds the couplings).
    """
    built = build_terms(problem, terms, dense_penetration)
    m, d = problem.model, problem.data
    T, nv = len(qpos), m.nv
    needs = [t.needs for t in built]
    poses = frame_poses(m, d, qpos, bodies=any(n.bodies for n in needs), sites=any(n.sites for n in needs),
                        geoms=any(n.geoms for n in needs))
    sweep = Sweep(m, d, qpos, jac, poses)
    states = [t.begin(sweep) for t in built]
    costs = {name: 0.0 for t in built for name in t.cost_names}
    frame_r: list[NDArray[np.float64]] = []
    frame_J: list[NDArray[np.float64]] | None = [] if jac else None
    if jac or any(n.per_frame for n in needs):
        for t in range(T):
            d.qpos[:] = qpos[t]
            mujoco.mj_kinematics(m, d)
            if jac:
                mujoco.mj_comPos(m, d)          # mj_jac* read what it fills
            rs, Js = [], []
            for term, state in zip(built, states):
                for r, J, c in term.frame(state, sweep, t):
                    costs[term.name] += c
                    if len(r):
                        rs.append(np.ravel(r))
                        if jac:
                            Js.append(J.reshape(-1, nv))
            frame_r.append(np.concatenate(rs) if rs else np.zeros(0))
            if jac:
                frame_J.append(np.concatenate(Js) if Js else np.zeros((0, nv)))
    else:
        frame_r = [np.zeros(0) for _ in range(T)]
    batches: dict[str, FrameBatch] = {}
    diagonal: list[DiagonalRows] = []
    quantities: dict[str, Quantities] = {}
    measures: dict[str, NDArray[np.float64]] = {}
    for term, state in zip(built, states):
        out = term.finish(state, sweep)
        if isinstance(out, FrameBatch):
            batches[term.name] = out
            costs[term.name] = out.cost
        elif isinstance(out, DiagonalRows):
            diagonal.append(out)
            costs[term.name] = out.cost
        elif isinstance(term, CouplingTerm):
            quantities[term.name] = out if out is not None else Quantities()
        measures.update(term.measures(state))
    ev = Evaluation(T, nv, len(problem.contacts), costs, built, batches, frame_r, frame_J, diagonal, quantities,
                    measures=measures)
    if coupled:
        for term in ev.coupling_terms():
            c, ev.pending[term.name] = term.coupled(qpos, quantities[term.name].values, jac)
            costs.update(c)
    return ev


# --------------------------------------------------------------------------- dense forms (tests, baselines)

def dense_residual(ev: Evaluation, normal_model: bool = False) -> NDArray[np.float64]:
    """All residuals of ``ev`` as one vector (same order as :func:`dense_jacobian`; ``normal_model``:
    the coupling rows of the normal equations' model)."""
    return np.concatenate([*(b.r.ravel() for b in ev.batches.values()), *ev.frame_r,
                           *(dg.r.ravel() for dg in ev.diagonal),
                           *(c.residual() for c in ev.coupling_rows(normal_model))])


def dense_jacobian(problem: TrackProblem, ev: Evaluation, normal_model: bool = False) -> NDArray[np.float64]:
    """The full ``(M, T * nv)`` Jacobian of :func:`dense_residual` (small problems only)."""
    T, nv = ev.T, problem.nv
    parts = []
    for b in ev.batches.values():
        J = np.zeros((T, b.J.shape[1], T * nv))
        for t in range(T):
            J[t, :, t * nv:(t + 1) * nv] = b.J[t]
        parts.append(J.reshape(-1, T * nv))
    for t in range(T):
        J = np.zeros((len(ev.frame_r[t]), T * nv))
        J[:, t * nv:(t + 1) * nv] = ev.frame_J[t]
        parts.append(J)
    for dg in ev.diagonal:
        J = np.zeros((T, nv, T * nv))
        for t in range(T):
            J[t, :, t * nv:(t + 1) * nv] = dg.frame_jacobian(t)
        parts.append(J.reshape(-1, T * nv))
    parts.extend(c.jacobian(T, nv) for c in ev.coupling_rows(normal_model))
    return np.concatenate(parts, axis=0)


def jacobian_fd_error(problem: TrackProblem, qpos: NDArray[np.float64], terms: Collection[str],
                      eps: float = 1e-6) -> float:
    """Max abs difference between the analytic Jacobian of ``terms`` and central finite differences
    in the tangent space (``mj_integratePos``), relative to the Jacobian's largest entry."""
    T, nv = len(qpos), problem.nv
    ev = evaluate(problem, qpos, jac=True, terms=terms)
    J = dense_jacobian(problem, ev)
    r0 = dense_residual(ev)
    Jfd = np.zeros_like(J)
    for k in range(T * nv):
        dq = np.zeros((T, nv))
        dq.flat[k] = eps
        rp = dense_residual(evaluate(problem, integrate(problem.model, qpos, dq), jac=False, terms=terms))
        rm = dense_residual(evaluate(problem, integrate(problem.model, qpos, -dq), jac=False, terms=terms))
        if len(rp) != len(r0) or len(rm) != len(r0):
            raise ValueError("active set changed under the finite-difference step")
        Jfd[:, k] = (rp - rm) / (2 * eps)
    return float(np.abs(J - Jfd).max() / max(np.abs(J).max(), 1e-12))
