"""Smoothness: acceleration and velocity of every dof, rows that couple 3 and 2 consecutive frames.

Rows: acceleration ``sa (v_t - v_{t-1})`` for t = 1 .. T-2, then velocity ``sv_t v_t`` for t = 0 ..
T-2, with ``v_t = diff(q_t, q_{t+1})`` (``mj_differentiatePos``; rad or m per frame). Weights
(:class:`~anchorhoi_sim.track.settings.AccelSettings`, :class:`~anchorhoi_sim.track.settings.VelocitySettings`):
the human's dofs, the object's, the human root translation (acceleration); the object's velocity
weight is ``object`` on intervals where it rests and ``object_engaged`` where a contact holds it.
The Jacobian is kept in compact form (:class:`TemporalTerms`; sparse over the stacked ``T * nv``
increments on demand).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from functools import cached_property
from typing import TYPE_CHECKING, Any

import mujoco
import numpy as np
from numpy.typing import NDArray

if TYPE_CHECKING:  # the sparse Jacobian is for tests and baselines; the solver never builds it
    import scipy.sparse as sp

from anchorhoi_sim.track.problem import Layout
from anchorhoi_sim.track.settings import AccelSettings, VelocitySettings
from anchorhoi_sim.track.tangent import interval_differences
from anchorhoi_sim.track.terms.base import CouplingTerm, Needs


@dataclass
class TemporalTerms:
    """Jacobian of the accel + velocity rows in compact form (``T`` frames, ``nv`` dofs).

    Rows: accel ``(t - 1, dof)`` for t = 1 .. T-2, ``sa (v_t - v_{t-1})``, then velocity ``(t, dof)``
    for t = 0 .. T-2, ``sv_t v_t``, with ``v_t = diff(q_t, q_{t+1})``. Attributes: sa ``(nv,)`` and
    sv ``(T-1, nv)`` the square-root weights (``None``: no rows); linear ``(n,)`` the dofs whose
    differences are plain (``dv_t / dq_t = -1``, ``dv_t / dq_{t+1} = +1``); rot_dofs the 3 dofs of each
    free-joint rotation; A / B ``(T-1, R, 3, 3)`` ``dv_t / dq_t`` and ``dv_t / dq_{t+1}`` of rotation R
    (``mjd_subQuat``).
    """

    T: int
    nv: int
    sa: NDArray[np.float64] | None = None
    sv: NDArray[np.float64] | None = None
    linear: NDArray[np.int_] | None = None
    rot_dofs: list[NDArray[np.int_]] = field(default_factory=list)
    A: NDArray[np.float64] | None = None
    B: NDArray[np.float64] | None = None

    @cached_property
    def jacobian(self) -> sp.csr_matrix:
        """The sparse ``(M, T * nv)`` Jacobian (rows as in the class docstring)."""
        import scipy.sparse as sp

        T, nv, sa, SV, lin = self.T, self.nv, self.sa, self.sv, self.linear
        if sa is None or T < 2:
            return sp.csr_matrix((0, T * nv))
        n_acc = (T - 2) * nv
        rows, cols, vals = [], [], []
        ta = np.arange(1, T - 1)
        # linear dofs: a_t = q_{t+1} - 2 q_t + q_{t-1};  v_t = q_{t+1} - q_t
        if len(ta):
            R0 = ((ta - 1)[:, None] * nv + lin[None, :]).ravel()
            for off, c in ((-1, 1.0), (0, -2.0), (1, 1.0)):
                rows.append(R0)
                cols.append(((ta + off)[:, None] * nv + lin[None, :]).ravel())
                vals.append(np.broadcast_to(c * sa[lin], (len(ta), len(lin))).ravel())
        tv = np.arange(T - 1)
        R1 = n_acc + (tv[:, None] * nv + lin[None, :]).ravel()
        for off, c in ((0, -1.0), (1, 1.0)):
            rows.append(R1)
            cols.append(((tv + off)[:, None] * nv + lin[None, :]).ravel())
            vals.append((c * SV[:, lin]).ravel())
        # rotation dofs: 3x3 blocks from mjd_subQuat
        ii, jj = np.meshgrid(np.arange(3), np.arange(3), indexing="ij")
        for k, dofs in enumerate(self.rot_dofs):
            A, B = self.A[:, k], self.B[:, k]

            def put(row_t, col_t, M, scale, base):
                rows.append((base + row_t[:, None, None] * nv + dofs[ii][None]).ravel())
                cols.append((col_t[:, None, None] * nv + dofs[jj][None]).ravel())
                sc = scale[dofs][None, :, None] if scale.ndim == 1 else scale[:, dofs][:, :, None]
                vals.append((M * sc).ravel())
            if len(ta):
                put(ta - 1, ta - 1, -A[ta - 1], sa, 0)
                put(ta - 1, ta, A[ta] - B[ta - 1], sa, 0)
                put(ta - 1, ta + 1, B[ta], sa, 0)
            put(tv, tv, A, SV, n_acc)
            put(tv, tv + 1, B, SV, n_acc)
        return sp.csr_matrix((np.concatenate(vals), (np.concatenate(rows), np.concatenate(cols))),
                             shape=(n_acc + (T - 1) * nv, T * nv))

    def add_normal_equations(self, r: NDArray[np.float64], D: NDArray[np.float64], B1: NDArray[np.float64],
                             B2: NDArray[np.float64], g: NDArray[np.float64]) -> None:
        """Add ``J^T J`` into the banded blocks ``D`` ``(T, nv, nv)``, ``B1`` = H[t, t+1], ``B2`` =
        H[t, t+2] and ``J^T r`` into ``g`` ``(T, nv)``, for the residuals ``r`` of these rows.

        Each entry sums its products from +0 row by row in row order, as the sparse product
        ``J^T J`` does, so the sums are the same to the last bit.
        """
        T, nv = self.T, self.nv
        if self.sa is None or T < 2:
            return
        res = (r[:(T - 2) * nv].reshape(T - 2, nv), r[(T - 2) * nv:].reshape(T - 1, nv))
        lin, sa, SV = self.linear, self.sa[self.linear], self.sv[:, self.linear]
        acc = [np.broadcast_to(c * sa, (T - 2, len(lin))) for c in (1.0, -2.0, 1.0)]
        _add_band(D, B1, B2, g, lin, acc, [-1.0 * SV, 1.0 * SV], [x[:, lin] for x in res], diagonal=True)
        for k, dofs in enumerate(self.rot_dofs):
            A, B = self.A[:, k], self.B[:, k]
            sc, sv = self.sa[dofs][None, :, None], self.sv[:, dofs][:, :, None]
            acc = [-A[:T - 2] * sc, (A[1:] - B[:T - 2]) * sc, B[1:] * sc]
            _add_band(D, B1, B2, g, dofs, acc, [A * sv, B * sv], [x[:, dofs] for x in res], diagonal=False)


def _shift(X: NDArray[np.float64], first: int, shift: int, n: int) -> NDArray[np.float64]:
    """``Y`` ``(n, ...)`` with ``Y[t]`` = the entry of row group ``t + shift`` in ``X`` (whose ``X[0]``
    is group ``first``), 0 where ``X`` has no such group."""
    Y = np.zeros((n,) + X.shape[1:])
    lo, hi = max(0, first - shift), min(n, first - shift + len(X))
    if hi > lo:
        Y[lo:hi] = X[lo + shift - first:hi + shift - first]
    return Y


def _add_band(D, B1, B2, g, dofs: NDArray[np.int_], acc: list[NDArray[np.float64]], vel: list[NDArray[np.float64]],
              res: tuple[NDArray[np.float64], NDArray[np.float64]], diagonal: bool) -> None:
    """Add the normal equations of one dof group's accel and velocity rows (see
    :meth:`TemporalTerms.add_normal_equations`; ``D``, ``B1``, ``B2`` C-contiguous).

    ``acc``: coefficients of columns ta-1, ta, ta+1 in the rows of accel group ta = 1 .. T-2 (``(T-2,
    n)`` per dof if ``diagonal``, else ``(T-2, 3, 3)`` row x column blocks); ``vel``: of columns tv,
    tv+1 in velocity group tv = 0 .. T-2; ``res``: the groups' residuals ``(T-2, n)``, ``(T-1, n)``.
    """
    T = len(D)

    def shifted(groups: list[tuple[NDArray[np.float64], int, int]], n: int) -> list[NDArray[np.float64]]:
        return [_shift(X, first, s, n) for X, first, s in groups]

    # the row groups holding column t, in row order: accel t-1, t, t+1 (first group 1), velocity t-1, t
    column = shifted([(acc[2], 1, -1), (acc[1], 1, 0), (acc[0], 1, 1), (vel[1], 0, -1), (vel[0], 0, 0)], T)
    residual = shifted([(res[0], 1, -1), (res[0], 1, 0), (res[0], 1, 1), (res[1], 0, -1), (res[1], 0, 0)], T)
    blocks = [(D, column, column),
              # columns t, t+1: accel group t (its columns ta, ta+1), t+1 (ta-1, ta), velocity group t
              (B1, shifted([(acc[1], 1, 0), (acc[0], 1, 1), (vel[0], 0, 0)], T - 1),
               shifted([(acc[2], 1, 0), (acc[1], 1, 1), (vel[1], 0, 0)], T - 1)),
              # columns t, t+2: accel group t+1 (its columns ta-1, ta+1)
              (B2, shifted([(acc[0], 1, 1)], T - 2), shifted([(acc[2], 1, 1)], T - 2))]
    for target, left, right in blocks:
        if len(target):
            n = target.shape[1]
            flat = dofs * (n + 1) if diagonal else (dofs[:, None] * n + dofs[None, :]).ravel()
            target.reshape(len(target), n * n)[:, flat] += _sum_products(left, right, diagonal, outer=True)
    g[:, dofs] += _sum_products(column, residual, diagonal, outer=False)


def _sum_products(left: list[NDArray[np.float64]], right: list[NDArray[np.float64]], diagonal: bool,
                  outer: bool) -> NDArray[np.float64]:
    """``sum_groups sum_rows left[row, a] * right[row, b]`` (``outer``) or ``left[row, a] * right[row]``
    per frame, accumulated from +0 group by group and, in 3x3 blocks, row by row; flattened per frame."""
    n = len(left[0])
    total = np.zeros((n, left[0].shape[-1] ** 2 if outer and not diagonal else left[0].shape[-1]))
    for L, R in zip(left, right, strict=True):
        if diagonal:
            total = total + L * R
        elif outer:
            for ii in range(3):
                total = total + (L[:, ii, :, None] * R[:, ii, None, :]).reshape(n, 9)
        else:
            for ii in range(3):
                total = total + L[:, ii, :] * R[:, ii, None]
    return total


@dataclass
class TemporalRows:
    """The acceleration and velocity rows ``r`` ``(M,)`` at one configuration and their Jacobian
    ``terms`` (``None`` without Jacobians)."""

    r: NDArray[np.float64]
    terms: TemporalTerms | None

    def residual(self) -> NDArray[np.float64]:
        return self.r

    def add_to(self, D: NDArray[np.float64], B1: NDArray[np.float64], B2: NDArray[np.float64],
               g: NDArray[np.float64]) -> None:
        """Add ``J^T J`` into the banded blocks and ``J^T r`` into ``g`` in place."""
        if self.terms is not None:
            self.terms.add_normal_equations(self.r, D, B1, B2, g)

    def jacobian(self, T: int, nv: int) -> NDArray[np.float64]:
        return self.terms.jacobian.toarray()

    def gradient(self, T: int, nv: int) -> NDArray[np.float64]:
        J = self.terms.jacobian
        return (J.T @ self.r).reshape(T, nv) if J.shape[0] else np.zeros((T, nv))


@dataclass(frozen=True)
class Temporal(CouplingTerm):
    """Acceleration and velocity rows of every dof of ``model``; ``object_rest`` ``(T-1,)`` in [0, 1] (or ``None``:
    all 1) per interval; ``accel`` / ``velocity`` ``False``: those rows are 0."""

    name = "temporal"
    costs = ("accel", "velocity")
    couples = 3
    needs = Needs(per_frame=False)

    model: mujoco.MjModel
    accel_settings: AccelSettings
    velocity_settings: VelocitySettings
    layout: Layout
    root_dofs: NDArray[np.int_]
    object_rest: NDArray[np.float64] | None
    accel: bool = True
    velocity: bool = True

    def weights(self, T: int, nv: int) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """Square-root weights: acceleration ``(nv,)``, velocity ``(T-1, nv)`` per interval and dof."""
        a, v, lay = self.accel_settings, self.velocity_settings, self.layout
        wa, wao = (a.weight, a.object) if self.accel else (0.0, 0.0)
        war = a.root if self.accel else 0.0
        wv, wvo, wve = (v.weight, v.object, v.object_engaged) if self.velocity else (0.0, 0.0, 0.0)
        sa = np.full(nv, np.sqrt(wa))
        sa[lay.object_dofs] = np.sqrt(wao)
        sa[self.root_dofs] = np.sqrt(war)
        SV = np.tile(np.sqrt(wv), (max(T - 1, 0), nv))
        rest = self.object_rest if self.object_rest is not None else np.ones(max(T - 1, 0))
        w_obj = wve + (wvo - wve) * rest[:T - 1]
        SV[:, lay.object_dofs] = np.sqrt(w_obj)[:, None]
        return sa, SV

    def coupled(self, qpos: NDArray[np.float64], values: dict, jac: bool) -> tuple[dict[str, float], Any]:
        model = self.model
        T, nv = len(qpos), model.nv
        sa, SV = self.weights(T, nv)
        if T < 2:
            return {"accel": 0.0, "velocity": 0.0}, TemporalRows(np.zeros(0), TemporalTerms(T, nv) if jac else None)
        V, A, B = interval_differences(model, self.layout, qpos)
        r_vel = (V * SV).ravel()
        r_acc = ((V[1:] - V[:-1]) * sa).ravel() if T >= 3 else np.zeros(0)
        r = np.concatenate([r_acc, r_vel])
        terms = TemporalTerms(T, nv, sa, SV, self.layout.linear_dofs, self.layout.rot_dofs, A, B) if jac else None
        return {"accel": 0.5 * float(r_acc @ r_acc), "velocity": 0.5 * float(r_vel @ r_vel)}, TemporalRows(r, terms)

    def normal_rows(self, pending: TemporalRows, jacobians) -> TemporalRows:
        return pending

    def exact_rows(self, pending: TemporalRows, jacobians) -> TemporalRows:
        return pending
