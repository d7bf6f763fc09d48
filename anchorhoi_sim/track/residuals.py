"""Residual blocks of the tracking objective, each with its analytic Jacobian w.r.t. the per-frame
tangent increment ``dq`` (``qpos <- mj_integratePos(qpos, dq, 1)``).

The cost is ``1/2 sum |r|^2`` over all blocks (weights are folded into the residuals as square roots):

=============  ========================================================  =========================
block          residual (per frame t unless noted)                       Jacobian
=============  ========================================================  =========================
keypoints      sqrt(lambda_J c) GMoF-sqrt(uv(site) - obs), px (kernels)  warp d r/d x  @  mj_jacSite
contact        sqrt(lambda_C w_t) (x_human - x_object), m                mj_jac(body) - mj_jac(object)
penetration    sqrt(lambda_pen) max(0, margin - d), m (mj_geomDistance)  -(p2 - p1)/d . (J2 - J1)
accel          sqrt(lambda_a) (v_t - v_{t-1}), v_t = diff(q_t, q_{t+1})  couples t-1, t, t+1
velocity       sqrt(lambda_v) v_t                                        couples t, t+1
prior          sqrt(w_dof) diff(target_t, q_t) (default: hinges->static)  identity / mjd_subQuat
static         sqrt(lambda_s) diff(q_static, q_0), frame 0 only          identity / mjd_subQuat
ground         sqrt(lambda_g w_t) GMoF-sqrt(d(floor, feet)), m (+ still feet) psi'(d) n . J(foot point)
object_support sqrt(lambda_os w_t) d(floor, object hulls), m             n . J(hull point)
stance         sqrt(lambda_st s_t) GMoF-sqrt(x_f(t+1) - x_f(t)), m       couples t, t+1 (mj_jacBody)
mask           sqrt(lambda_m) GMoF-sqrt(sdf(outline vertex)), px         grad sdf . du/dx . J(vertex) (silhouette)
foot_flat      sqrt(lambda_ff w_t) GMoF-sqrt((R_ankle u_rest)_xy), still  -[v]x jacr (mj_jacBody)
               feet: the sole's tilt from the flat rest stance
drag_heading   sqrt(lambda_dh) GMoF-sqrt(yaw(object) - yaw(pelvis) -      d yaw/d omega . jacr, object
               target), rad, frames one hand drags the object (heading)   minus pelvis (mj_jacBody)
object_level   sqrt(lambda_ol w_t) GMoF-sqrt((R_object u_static)_xy),     -[v]x jacr (mj_jacBody)
               frames a moved object is held or rests: it stays level
balance        sqrt(lambda_b w_t) GMoF-sqrt(|c_xy - s_xy| - radius), m,  u . (J_com - J_feet)_xy
               standing on both feet: COM c over the feet' middle s      (mj_jacSubtreeCom)
held           sqrt(lambda_h h_t) GMoF-sqrt(rel(t+1) - rel(t)), rel =    couples t, t+1: object dofs
               object - shoulders' midpoint, m, held in both hands       minus mj_jacBody (held)
=============  ========================================================  =========================

``diff`` is ``mj_differentiatePos``; its Jacobians are -I / +I on linear dofs and ``mjd_subQuat``
blocks on free-joint rotations. Per-frame blocks are dense ``(m_t, nv)``; temporal blocks are kept
in compact form (:class:`TemporalTerms`; sparse over the stacked ``T * nv`` increments on demand).
Penetration pairs go through a conservative broad phase (:mod:`~anchorhoi_sim.track.broadphase`).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from functools import cached_property

import mujoco
import numpy as np
import scipy.sparse as sp
from numpy.typing import NDArray

from anchorhoi_sim.track.balance import balance_rows
from anchorhoi_sim.track.broadphase import BROADPHASE_SLACK, near_pairs
from anchorhoi_sim.track.heading import heading_rows
from anchorhoi_sim.track.held import anchor_body_ids, held_block, held_offsets
from anchorhoi_sim.track.kernels import camera_intrinsics, reproject
from anchorhoi_sim.track.level import horizontal_rate, level_rows
from anchorhoi_sim.track.problem import Layout, TrackProblem
from anchorhoi_sim.track.robust import gmof_reweighted, gmof_vector
from anchorhoi_sim.track.silhouette import outline_terms

#: Distance cap passed to ``mj_geomDistance`` (m).
DISTMAX = 0.05


@dataclass
class Evaluation:
    """Residuals (and Jacobians) of one configuration ``(T, nq)``.

    Attributes:
        costs: ``{block: 1/2 |r|^2}``.
        kp_r: ``(T, 2K)`` keypoint residuals; kp_J ``(T, 2K, nv)``.
        frame_r / frame_J: per frame, the stacked contact, penetration and static rows
            ``(m_t,)`` / ``(m_t, nv)``.
        prior_r: ``(T, nv)`` prior residuals ``sqrt(w) diff(target_t, q_t)``; Jacobian ``sqrt(w)`` on
            linear dofs and ``sqrt(w) mjd_subQuat`` blocks (``prior_rot``) on rotations.
        temporal_r: ``(M,)`` accel + velocity residuals; temporal: their Jacobian in compact form
            (:class:`TemporalTerms`, ``None`` without Jacobians); temporal_J the same as a sparse
            ``(M, T * nv)`` matrix.
        pair: stance rows, each block coupling frames t and t+1 only: ``(t (n,), r (n, k),
            d r / d dq_t (n, k, nv), d r / d dq_{t+1} (n, k, nv))`` (the cost's square root and its
            exact Jacobian; the normal equations take the reweighted model of the same rows from
            ``stance_pos`` / ``stance_J``, :func:`stance_block`).
        contact_dist: ``(T, P)`` m, |x_human - x_object| per contact pair (unweighted).
        pen_depth: ``(T,)`` m, deepest human-object penetration per frame (>= 0).
        stance_pos / stance_J: the stance joints' positions and Jacobians the ``pair`` rows come from
            (``None`` without stance rows; ``stance_J`` also without Jacobians).
        held: the held-object rows (:func:`~anchorhoi_sim.track.held.held_block`), in the form of
            ``pair`` (exact; the normal equations take their reweighted model); held_offset ``(T, 3)``
            m and held_J ``(T, 3, nv)`` the object's offset from the shoulders' midpoint and its
            Jacobian they come from (``None`` as for ``stance_pos`` / ``stance_J``).
    """

    costs: dict[str, float]
    kp_r: NDArray[np.float64]
    kp_J: NDArray[np.float64] | None
    frame_r: list[NDArray[np.float64]]
    frame_J: list[NDArray[np.float64]] | None
    prior_r: NDArray[np.float64]
    temporal_r: NDArray[np.float64]
    temporal: TemporalTerms | None
    contact_dist: NDArray[np.float64]
    pen_depth: NDArray[np.float64]
    prior_rot: list = None            # per frame: [(dofs, d diff / d dq)] of rotation dofs (if weighted)
    prior_sqrt_w: NDArray[np.float64] | None = None
    pair: tuple | None = None         # rows coupling frames t, t+1: (t (n,), r (n, k), J_t, J_t+1 (n, k, nv))
    stance_pos: NDArray[np.float64] | None = None   # (T, 2, 2, 3) m stance joints (side, ankle | toe)
    stance_J: NDArray[np.float64] | None = None     # (T, 2, 2, 3, nv) their translational Jacobians
    held: tuple | None = None         # held-object rows, as pair
    held_offset: NDArray[np.float64] | None = None  # (T, 3) m object minus the shoulders' midpoint
    held_J: NDArray[np.float64] | None = None       # (T, 3, nv) its Jacobian

    @property
    def cost(self) -> float:
        return float(sum(self.costs.values()))

    @property
    def temporal_J(self) -> sp.csr_matrix | None:
        return self.temporal.jacobian if self.temporal is not None else None


# --------------------------------------------------------------------------- tangent differences

def diff_jacobians(model: mujoco.MjModel, layout: Layout, qa: NDArray[np.float64], qb: NDArray[np.float64]
                   ) -> tuple[NDArray[np.float64], list[tuple[NDArray[np.int_], NDArray[np.float64], NDArray[np.float64]]]]:
    """``v = diff(qa, qb)`` ``(nv,)`` and, per free-joint rotation, ``(dofs, dv/d dq_a, dv/d dq_b)`` (3x3).

    Linear dofs have ``dv/d dq_a = -1`` and ``dv/d dq_b = +1``.
    """
    v = np.empty(model.nv)
    mujoco.mj_differentiatePos(model, v, 1.0, qa, qb)
    blocks = []
    for dofs in layout.rot_dofs:
        adr = _quat_address(model, dofs)
        Db_, Da_ = np.zeros((3, 3)), np.zeros((3, 3))
        # diff uses mju_subQuat(v, qb, qa): derivative w.r.t. its first argument is d/d qb.
        mujoco.mjd_subQuat(qb[adr:adr + 4], qa[adr:adr + 4], Db_, Da_)
        blocks.append((dofs, Da_, Db_))
    return v, blocks


def _quat_address(model: mujoco.MjModel, dofs: NDArray[np.int_]) -> int:
    """qpos address of the quaternion of the ball or free joint whose 3 rotation ``dofs`` are given."""
    jnt = int(model.dof_jntid[dofs[0]])
    return int(model.jnt_qposadr[jnt]) + (3 if model.jnt_type[jnt] == mujoco.mjtJoint.mjJNT_FREE else 0)


def _diff_matrices(layout: Layout, blocks) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    nv = layout.nv
    A, B = -np.eye(nv), np.eye(nv)
    for dofs, Da, Db in blocks:
        A[np.ix_(dofs, dofs)] = Da
        B[np.ix_(dofs, dofs)] = Db
    return A, B


# --------------------------------------------------------------------------- temporal block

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


def temporal_block(problem: TrackProblem, qpos: NDArray[np.float64], jac: bool = True
                   ) -> tuple[NDArray[np.float64], TemporalTerms | None, float, float]:
    """Acceleration and velocity residuals over the sequence; returns ``(r, Jacobian terms, cost_acc,
    cost_vel)`` (rows as in :class:`TemporalTerms`)."""
    m, lay, w = problem.model, problem.layout, problem.weights
    T, nv = len(qpos), m.nv
    sa = np.full(nv, np.sqrt(w["accel"]))
    sa[lay.object_dofs] = np.sqrt(w["accel_object"])
    sa[root_linear_dofs(m, lay)] = np.sqrt(w.get("accel_root", w["accel"]))
    SV = np.tile(np.sqrt(w["velocity"]), (max(T - 1, 0), nv))          # (T-1, nv) per interval and dof
    rest = problem.object_rest if problem.object_rest is not None else np.ones(max(T - 1, 0))
    w_obj = w["velocity_object_engaged"] + (w["velocity_object"] - w["velocity_object_engaged"]) * rest[:T - 1]
    SV[:, lay.object_dofs] = np.sqrt(w_obj)[:, None]
    if T < 2:
        return np.zeros(0), (TemporalTerms(T, nv) if jac else None), 0.0, 0.0
    V, A, B = interval_differences(m, lay, qpos)
    r_vel = (V * SV).ravel()
    r_acc = ((V[1:] - V[:-1]) * sa).ravel() if T >= 3 else np.zeros(0)
    r = np.concatenate([r_acc, r_vel])
    cost_acc, cost_vel = 0.5 * float(r_acc @ r_acc), 0.5 * float(r_vel @ r_vel)
    terms = TemporalTerms(T, nv, sa, SV, lay.linear_dofs, lay.rot_dofs, A, B) if jac else None
    return r, terms, cost_acc, cost_vel


def interval_differences(model: mujoco.MjModel, layout: Layout, qpos: NDArray[np.float64]
                         ) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
    """``v_t = diff(q_t, q_{t+1})`` ``(T-1, nv)`` and, per free-joint rotation R, ``dv_t / dq_t`` and
    ``dv_t / dq_{t+1}`` ``(T-1, R, 3, 3)`` (as :func:`diff_jacobians`, for every interval)."""
    T = len(qpos)
    adrs = [_quat_address(model, dofs) for dofs in layout.rot_dofs]
    V = np.empty((T - 1, model.nv))
    A = np.zeros((T - 1, len(adrs), 3, 3))
    B = np.zeros((T - 1, len(adrs), 3, 3))
    for t in range(T - 1):
        qa, qb = qpos[t], qpos[t + 1]
        mujoco.mj_differentiatePos(model, V[t], 1.0, qa, qb)
        for k, adr in enumerate(adrs):
            mujoco.mjd_subQuat(qb[adr:adr + 4], qa[adr:adr + 4], B[t, k], A[t, k])
    return V, A, B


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


def root_linear_dofs(model: mujoco.MjModel, layout: Layout) -> NDArray[np.int_]:
    """The 3 translation dofs of the human root free joint (empty if the human has no free root)."""
    for j in range(model.njnt):
        if model.jnt_type[j] == mujoco.mjtJoint.mjJNT_FREE and model.jnt_bodyid[j] != layout.object_body:
            a = int(model.jnt_dofadr[j])
            return np.arange(a, a + 3)
    return np.zeros(0, int)


# --------------------------------------------------------------------------- grounding

FOOT_BODIES = ("left_ankle", "left_foot", "right_ankle", "right_foot")
#: Distance cap of the grounding query (m); a foot farther above the floor counts as this far.
GROUND_DISTMAX = 1.0


def foot_geoms(model: mujoco.MjModel) -> NDArray[np.int_]:
    """Collision geoms (``<body>_col``) of the ankle and foot bodies present in ``model``."""
    out = []
    for b in FOOT_BODIES:
        g = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_GEOM, f"{b}_col")
        if g >= 0:
            out.append(g)
    return np.array(out, dtype=int)


def _ground_groups(problem: TrackProblem) -> list[list[int]]:
    """Geom groups of the grounding term: all foot geoms (``problem.ground_geoms`` if set), then, with
    ``problem.foot_ground``, one group per foot (left, right)."""
    m = problem.model
    geoms = problem.ground_geoms if problem.ground_geoms is not None else foot_geoms(m)
    groups = [[int(g) for g in geoms]] if len(geoms) else []
    if problem.foot_ground is not None:
        for side in ("left", "right"):
            ids = [mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, f"{side}_{b}_col") for b in ("ankle", "foot")]
            groups.append([g for g in ids if g >= 0])
    return groups


def lowest_geom(model: mujoco.MjModel, data: mujoco.MjData, floor: int, geoms: list[int], jac: bool,
                scratch: dict) -> tuple[float, NDArray[np.float64] | None]:
    """Signed distance (m) of the lowest of ``geoms`` to the ``floor`` geom (``mj_geomDistance``, capped
    at :data:`GROUND_DISTMAX`) and its gradient ``n . J(point)`` ``(nv,)`` (zeros when capped)."""
    ft = scratch.setdefault("gft", np.zeros(6))
    best, best_g, best_ft = np.inf, -1, None
    for g in geoms:
        dist = mujoco.mj_geomDistance(model, data, floor, g, GROUND_DISTMAX, ft)
        if dist < best:
            best, best_g, best_ft = dist, g, ft.copy()
    if not jac:
        return best, None
    if best >= GROUND_DISTMAX:              # capped: no gradient information
        return best, np.zeros(model.nv)
    # d(dist) = n . (dp_geom - dp_floor), floor static; n = unit normal from floor point to geom point
    p1, p2 = best_ft[:3], best_ft[3:]
    n = (p2 - p1) / best if abs(best) > 1e-9 else np.array([0.0, 0.0, 1.0])
    jp = scratch.setdefault("gjp", np.zeros((3, model.nv)))
    mujoco.mj_jac(model, data, jp, None, p2, int(model.geom_bodyid[best_g]))
    return best, n @ jp


def ground_rows(problem: TrackProblem, t: int, jac: bool, scratch: dict
                ) -> tuple[NDArray[np.float64], NDArray[np.float64] | None, float]:
    """Grounding rows of frame ``t`` for the current ``problem.data`` (kinematics [+ comPos] done).

    ``d`` = signed distance (m) of the lowest foot geom to the floor (some foot supports the body), and
    with ``problem.foot_ground`` ``(T, 2)`` also of each foot's lowest geom, weighted per frame by it
    (a foot the image shows still is on the floor; a swinging foot is left free). The residual is the
    Geman-McClure square root ``sqrt(lambda_g w_t) sigma d / sqrt(sigma^2 + d^2)`` (``|r|^2 ->
    lambda_g w_t sigma^2`` for a foot far off the floor: a jump costs a bounded amount, while a foot
    floating a few cm is pulled down). Returns ``(r (n,), J (n, nv), lowest d)``.
    """
    m, d = problem.model, problem.data
    groups = scratch.get("ground_groups")
    if groups is None:
        floor = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, "floor")
        scratch["ground_groups"] = groups = _ground_groups(problem) if floor >= 0 else []
        scratch["floor"] = floor
    wt = 1.0 if problem.ground_weight is None else float(problem.ground_weight[t])
    lam = problem.weights.get("ground", 0.0) * wt
    if not groups or lam <= 0.0:
        return np.zeros(0), (np.zeros((0, m.nv)) if jac else None), 0.0
    sig = problem.weights.get("ground_sigma", 0.05)
    s = np.sqrt(lam)
    rs, Js, lowest = [], [], np.inf
    per_foot = [lowest_geom(m, d, scratch["floor"], geoms, jac, scratch) for geoms in groups[1:]]
    for k, geoms in enumerate(groups):
        if k and problem.foot_ground[t, k - 1] <= 0:
            continue
        if k:
            best, grad = per_foot[k - 1]
        elif per_foot and problem.ground_geoms is None:      # the lowest foot is the lower of the two
            best, grad = min(per_foot, key=lambda bg: bg[0])
        else:
            best, grad = lowest_geom(m, d, scratch["floor"], geoms, jac, scratch)
        lowest = min(lowest, best)
        sk = s if k == 0 else s * np.sqrt(problem.foot_ground[t, k - 1])
        den = np.sqrt(sig * sig + best * best)
        rs.append(sk * sig * best / den)
        if jac:
            Js.append(sk * sig ** 3 / den ** 3 * grad)
    return np.array(rs), (np.array(Js).reshape(len(rs), m.nv) if jac else None), lowest


def object_support_rows(problem: TrackProblem, t: int, jac: bool, scratch: dict
                        ) -> tuple[NDArray[np.float64], NDArray[np.float64] | None]:
    """Row ``sqrt(lambda_os w_t) d`` of frame ``t``: ``d`` = signed distance (m) of the object's lowest
    collision hull to the floor, on frames where nothing can lift the object
    (``problem.object_support[t] > 0``: one hand drags or pushes it along its support; lifting takes
    two). Returns ``(r (0|1,), J (0|1, nv))``."""
    m, d = problem.model, problem.data
    w = 0.0 if problem.object_support is None else float(problem.object_support[t])
    lam = problem.weights.get("object_support", 0.0) * w
    hulls = scratch.get("support_hulls")
    if hulls is None:
        scratch["support_floor"] = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, "floor")
        scratch["support_hulls"] = hulls = [g for g in range(m.ngeom) if m.geom(g).name.startswith("object_hull_")]
    if lam <= 0.0 or not hulls or scratch["support_floor"] < 0:
        return np.zeros(0), (np.zeros((0, m.nv)) if jac else None)
    dist, grad = lowest_geom(m, d, scratch["support_floor"], hulls, jac, scratch)
    s = np.sqrt(lam)
    return np.array([s * dist]), ((s * grad)[None, :] if jac else None)


# --------------------------------------------------------------------------- stance (planted feet)

#: Joints of each foot whose world positions a planted foot keeps still: (left, right).
STANCE_BODIES = (("left_ankle", "left_foot"), ("right_ankle", "right_foot"))


def stance_body_ids(model: mujoco.MjModel) -> NDArray[np.int_]:
    """``(2, 2)`` body ids of :data:`STANCE_BODIES` (-1 where the model lacks one)."""
    return np.array([[mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, b) for b in side]
                     for side in STANCE_BODIES], dtype=int)


#: m: a foot is planted when its toe and ankle joints are less than this above their heights in the
#: avatar's flat-footed rest stance (:func:`rest_foot_heights`; the mannequin: toe 0.025 m, ankle 0.085 m).
TOE_LIFT, ANKLE_LIFT = 0.035, 0.045


def rest_foot_heights(model: mujoco.MjModel) -> NDArray[np.float64]:
    """``(2,)`` m: heights of the ankle and toe joints above the sole (lowest skin vertex of the foot
    bodies' ``<body>_vis`` meshes, else their collision geoms' lowest point) at the rest pose."""
    ids = stance_body_ids(model)
    d = mujoco.MjData(model)
    mujoco.mj_kinematics(model, d)           # qpos0: hinges at 0 (the rest stance)
    lows = []
    for g in range(model.ngeom):
        if int(model.geom_bodyid[g]) not in ids or model.geom_dataid[g] < 0:
            continue
        name = model.geom(g).name
        if not (name.endswith("_vis") or name.endswith("_col")) or model.geom_type[g] != mujoco.mjtGeom.mjGEOM_MESH:
            continue
        mid = model.geom_dataid[g]
        v = model.mesh_vert[model.mesh_vertadr[mid]:model.mesh_vertadr[mid] + model.mesh_vertnum[mid]]
        lows.append(float((d.geom_xpos[g] + v @ d.geom_xmat[g].reshape(3, 3).T)[:, 2].min()))
    if not lows:                              # primitive feet without meshes: their bounding boxes
        for b in ids.ravel():
            for g in np.flatnonzero(model.geom_bodyid == b):
                lows.append(float(d.geom_xpos[g, 2] - model.geom_rbound[g]))
    sole = min(lows) if lows else 0.0
    return np.array([d.xpos[ids[:, 0], 2].mean() - sole, d.xpos[ids[:, 1], 2].mean() - sole])


def foot_planted(pos: NDArray[np.float64], rest: NDArray[np.float64]) -> NDArray[np.bool_]:
    """``(2,)`` left / right planted, from stance joint positions ``(2, 2, 3)`` (side, [ankle, toe])
    and the rest heights ``(2,)`` (ankle, toe) of :func:`rest_foot_heights` (floor at z = 0)."""
    return (pos[:, 1, 2] < rest[1] + TOE_LIFT) & (pos[:, 0, 2] < rest[0] + ANKLE_LIFT)


#: Keypoints whose image motion tells whether a foot is still: (left, right).
STANCE_KEYPOINTS = ("lankle", "rankle")
#: Half width (frames) of the window over which a foot keypoint's image speed is fitted.
STANCE_WINDOW = 3
#: Confidence from which a foot keypoint counts as seen. Below it (an occluded keypoint, guessed: the
#: bench renders those at 0.15 with 3x the pixel noise) the slope over :data:`STANCE_WINDOW` cannot
#: tell a still foot from a moving one (9 px noise: ~2 px/frame of slope error, against ~2.4 px/frame
#: for 0.25 m/s at 3.5 m), so a window without three seen observations is widened to
#: :data:`STANCE_WIDE_WINDOW` (2.6x smaller slope error). On carry (the left ankle hidden behind the
#: box while it is lifted) still feet called moving went from 27-41 to 6-10 frames per draw (draws
#: 0-7), on push from 14-25 to 3-8, with moving feet called still unchanged (0-2, 1-9).
STANCE_SEEN = 0.2
#: Half width (frames) of the window for a foot keypoint seen on fewer than three frames of
#: :data:`STANCE_WINDOW`.
STANCE_WIDE_WINDOW = 6
#: m/s: a foot whose keypoint moves slower than this (at the foot's depth) may be planted.
STANCE_SPEED = 0.25


def still_in_image(problem: TrackProblem, qpos: NDArray[np.float64]) -> NDArray[np.bool_]:
    """``(T, 2)`` whether the left / right ankle keypoint is still on frame t (True where unknown).

    The keypoint's image velocity is the confidence-weighted least-squares slope over frames
    ``t - STANCE_WINDOW .. t + STANCE_WINDOW`` (3 px noise gives a slope error of ~0.6 px/frame); it is
    still when that slope is below :data:`STANCE_SPEED` projected at the ankle's depth in ``qpos``.
    A window with fewer than 3 observations seen (confidence of :data:`STANCE_SEEN` or more) is
    widened to :data:`STANCE_WIDE_WINDOW`, where fewer than 3 observations above 0.1 leave the frame
    unknown (still).
    """
    T = problem.T
    out = np.ones((T, 2), dtype=bool)
    names = problem.keypoint_names
    ids = stance_body_ids(problem.model)
    if (ids < 0).any():
        return out
    d = mujoco.MjData(problem.model)
    depth = np.empty((T, 2))
    for t in range(T):
        d.qpos[:] = qpos[t]
        mujoco.mj_kinematics(problem.model, d)
        depth[t] = (d.xpos[ids[:, 0]] @ problem.R.T + problem.t)[:, 2]
    fps_px = problem.K[0, 0] * STANCE_SPEED / 30.0                   # px/frame at 1 m depth (30 fps)
    for side, name in enumerate(STANCE_KEYPOINTS):
        if name not in names:
            continue
        k = names.index(name)
        xy, c = problem.kp_xy[:, k], problem.kp_conf[:, k]
        for t in range(T):
            lo, hi = max(0, t - STANCE_WINDOW), min(T, t + STANCE_WINDOW + 1)
            if np.count_nonzero(c[lo:hi] >= STANCE_SEEN) < 3:
                lo, hi = max(0, t - STANCE_WIDE_WINDOW), min(T, t + STANCE_WIDE_WINDOW + 1)
                if np.count_nonzero(c[lo:hi] > 0.1) < 3:
                    continue
            w = c[lo:hi]
            tau = np.arange(lo, hi) - t
            tm = (w * tau).sum() / w.sum()
            den = (w * (tau - tm) ** 2).sum()
            if den <= 0:
                continue
            slope = ((w * (tau - tm))[:, None] * xy[lo:hi]).sum(axis=0) / den      # px/frame
            out[t, side] = float(np.linalg.norm(slope)) < fps_px / max(depth[t, side], 0.1)
    return out


def stance_weights(model: mujoco.MjModel, qpos: NDArray[np.float64],
                   still: NDArray[np.bool_] | None = None) -> NDArray[np.float64]:
    """``(T-1, 2)`` 1 on intervals [t, t+1] where a foot (left, right) is planted at both ends in
    ``qpos`` (:func:`foot_planted`) and, if given, ``still`` ``(T, 2)`` there (image evidence,
    :func:`still_in_image`)."""
    ids = stance_body_ids(model)
    d = mujoco.MjData(model)
    T = len(qpos)
    low = np.zeros((T, 2), dtype=bool)
    if (ids < 0).any():
        return np.zeros((max(T - 1, 0), 2))
    rest = rest_foot_heights(model)
    for t in range(T):
        d.qpos[:] = qpos[t]
        mujoco.mj_kinematics(model, d)
        low[t] = foot_planted(d.xpos[ids], rest)
    if still is not None:
        low &= still
    return (low[:-1] & low[1:]).astype(float)


def stance_block(problem: TrackProblem, pos: NDArray[np.float64], jacs: NDArray[np.float64] | None,
                 reweighted: bool = False) -> tuple[NDArray[np.int_], NDArray[np.float64],
                                                    NDArray[np.float64] | None, NDArray[np.float64] | None]:
    """Planted-foot rows ``sqrt(lambda_st s_t) sigma v / sqrt(sigma^2 + |v|^2)``, ``v = x(t+1) - x(t)``
    (m per frame) for each stance joint on intervals with ``problem.stance[t, side] > 0``.

    A planted foot is pulled still; a foot that really moves costs at most ``lambda_st sigma^2 / 2``
    per joint (Geman-McClure), so a wrong stance flag cannot pin a stepping foot. ``pos``
    ``(T, 2, 2, 3)`` and ``jacs`` ``(T, 2, 2, 3, nv)`` are the stance joints' world positions and
    translational Jacobians. Returns, per interval with a planted foot, ``(t (n,), r (n, 12),
    dr/d dq_t (n, 12, nv), dr/d dq_{t+1} (n, 12, nv))`` (rows: side, joint, xyz; an unplanted side's
    rows are 0): rows that couple frames t and t+1 only, one block per interval.

    ``reweighted``: the rows and Jacobians of the reweighted model of the same cost instead
    (:func:`~anchorhoi_sim.track.robust.gmof_reweighted`; same gradient), which the normal equations
    use: a foot slipping past ``sigma`` is pulled back at full strength instead of modelled as nearly
    flat. On push's keypoint draws 0-7 the final solve took 8.2 iterations instead of 14.6 (draw 0:
    8 instead of 19), at a lower final cost on 7 of the 8 draws.
    """
    T, nv = len(pos), problem.nv
    lam, sig = problem.weights.get("stance", 0.0), problem.weights.get("stance_sigma", 0.01)
    W = problem.stance
    if W is None or lam <= 0.0 or T < 2:
        empty = np.zeros((0, 12, nv))
        return np.zeros(0, int), np.zeros((0, 12)), (empty if jacs is not None else None), \
            (empty.copy() if jacs is not None else None)
    ts = np.flatnonzero((W[:T - 1] > 0).any(axis=1))                   # intervals with a planted foot
    n = len(ts)
    # both feet of an interval in one block of 12 rows (side, joint, xyz); an unplanted side has weight 0
    scale = np.sqrt(lam * W[ts])[:, :, None, None]                       # (n, 2, 1, 1)
    v = pos[ts + 1] - pos[ts]                                            # (n, 2 sides, 2 joints, 3)
    if reweighted:
        r, w = gmof_reweighted(v, sig, scale)                            # w: (n, 2, 2, 1)
        if jacs is None:
            return ts, r.reshape(n, 12), None, None
        return (ts, r.reshape(n, 12), -(w[..., None] * jacs[ts]).reshape(n, 12, nv),
                (w[..., None] * jacs[ts + 1]).reshape(n, 12, nv))
    r, dr = gmof_vector(v, sig, scale)                                   # dr: (n, 2, 2, 3, 3)
    r = r.reshape(n, 12)
    if jacs is None:
        return ts, r, None, None
    Jb = np.einsum("nsjab,nsjbv->nsjav", dr, jacs[ts + 1]).reshape(n, 12, nv)
    Ja = -np.einsum("nsjab,nsjbv->nsjav", dr, jacs[ts]).reshape(n, 12, nv)
    return ts, r, Ja, Jb


def rest_up_vectors(model: mujoco.MjModel, data: mujoco.MjData, bodies: NDArray[np.int_]
                    ) -> NDArray[np.float64]:
    """``(len(bodies), 3)`` the directions, in each body's frame, that point up (world +z) in the
    avatar's flat-footed rest stance (hinges at 0, ``qpos0``; ``data`` is overwritten)."""
    data.qpos[:] = model.qpos0
    mujoco.mj_kinematics(model, data)
    return np.stack([data.xmat[b].reshape(3, 3)[2] for b in bodies])    # R^T e_z = third row of R


@dataclass
class FootFlatTerms:
    """Flat-foot rows of every frame: a planted foot's sole lies flat on the floor.

    ``v = R u`` is the ankle body's rest "up" direction ``u`` in the world and ``e`` its horizontal
    (x, y) part (``|e|`` = sine of the sole's tilt), robust ``r = sqrt(lambda_ff w) sigma e / sqrt(sigma^2 +
    |e|^2)`` (a foot the flags wrongly call planted, e.g. on tiptoe, costs at most
    ``lambda_ff sigma^2 / 2``). Attributes: w ``(T, 2)`` per foot weight (0: no rows); r ``(T, 2, 2)``;
    v ``(T, 2, 3)``; dr ``(T, 2, 2, 2)`` ``d r / d e``.
    """

    w: NDArray[np.float64]
    r: NDArray[np.float64]
    v: NDArray[np.float64]
    dr: NDArray[np.float64]

    def rows(self, jacr: NDArray[np.float64] | None, t: int, side: int
             ) -> tuple[NDArray[np.float64], NDArray[np.float64] | None]:
        """Frame ``t``'s two rows for foot ``side`` and their Jacobian from the ankle body's rotational
        Jacobian ``jacr`` ``(3, nv)``: ``d v = omega x v``, so ``d e = [[0, v_z, -v_y], [-v_z, 0, v_x]]
        jacr dq``."""
        if jacr is None:
            return self.r[t, side], None
        de = horizontal_rate(self.v[t, side], jacr)
        return self.r[t, side], self.dr[t, side] @ de


def foot_flat_terms(problem: TrackProblem, xmat: NDArray[np.float64], ankles: NDArray[np.int_],
                    up: NDArray[np.float64]) -> FootFlatTerms:
    """:class:`FootFlatTerms` from the body orientations ``xmat`` ``(T, nbody, 9)``, the left / right
    ankle body ids ``ankles`` ``(2,)`` and their rest up directions ``up`` ``(2, 3)``
    (:func:`rest_up_vectors`), on frames where ``problem.foot_ground`` grounds the foot (the image
    shows it still: it stands on the floor, so its sole is flat; the toe height is no test, a foot
    wrongly tilted toes-up is what the rows correct)."""
    T = len(xmat)
    lam, sig = problem.weights.get("foot_flat", 0.0), problem.weights.get("foot_flat_sigma", 0.3)
    w = lam * np.asarray(problem.foot_ground[:T], float)
    v = np.einsum("tsij,sj->tsi", xmat[:, ankles].reshape(T, 2, 3, 3), up)
    r, dr = gmof_vector(v[..., :2], sig, np.sqrt(w)[..., None])
    return FootFlatTerms(w, r, v, dr)


# --------------------------------------------------------------------------- penetration pairs

def _sphere_near(problem: TrackProblem, scratch: dict) -> list[int]:
    """Ascending indices of the penetration pairs whose bounding spheres (a plane against a geom: its
    height minus its radius) are closer than ``margin + BROADPHASE_SLACK`` (current ``problem.data``)."""
    m, d = problem.model, problem.data
    static = scratch.get("broad")
    if static is None:              # per-problem constants of the broad phase (int compare: no enum loop)
        pairs = problem.pen_pairs
        g1, g2 = pairs[:, 0], pairs[:, 1]
        plane1 = m.geom_type[g1] == int(mujoco.mjtGeom.mjGEOM_PLANE)
        static = scratch["broad"] = (g1, g2, m.geom_rbound[g1] + m.geom_rbound[g2], m.geom_rbound[g2],
                                     plane1, problem.pen_margin + BROADPHASE_SLACK)
    g1, g2, rsum, rb2, plane1, limit = static
    xpos = d.geom_xpos
    x1, x2 = xpos[g1], xpos[g2]
    # plane vs geom: height of the geom above the plane (world floor is z = 0, normal +z)
    dx = x2 - x1
    gap = np.where(plane1, dx[:, 2] - rb2, np.sqrt(np.einsum("ij,ij->i", dx, dx)) - rsum)
    return np.flatnonzero(gap < limit).tolist()


def _penetration_context(problem: TrackProblem, scratch: dict) -> tuple:
    """Per-problem constants of :func:`penetration_rows`, cached in ``scratch``: the residual scale,
    ``fromto`` and Jacobian buffers, the human-object pair indices, the pairs' geoms and margins and
    the body of every geom (as lists: scalar access in the pair loop)."""
    m, pairs = problem.model, problem.pen_pairs
    ho = set(np.flatnonzero(problem.pen_kind == 0).tolist()) if problem.pen_kind is not None else set()
    ctx = (np.sqrt(problem.weights["penetration"]), np.zeros(6), np.zeros((3, m.nv)), ho, pairs[:, 0].tolist(),
           pairs[:, 1].tolist(), problem.pen_margin.tolist(), m.geom_bodyid.tolist())
    scratch["penetration"] = ctx
    return ctx


def penetration_rows(problem: TrackProblem, jac: bool, scratch: dict, dense: bool = False,
                     near: list[int] | None = None) -> tuple[NDArray[np.float64], NDArray[np.float64] | None, float]:
    """Rows ``sqrt(lambda_pen) max(0, margin - d)`` for the current ``problem.data`` (kinematics done).

    Returns ``(r (m,), J (m, nv), deepest human-object penetration >= 0)``. Only the pairs in ``near``
    (ascending indices, from :func:`~anchorhoi_sim.track.broadphase.near_pairs`) are measured; by
    default a conservative bounding-sphere broad phase picks them. Skipped pairs have residual 0.
    """
    m, d = problem.model, problem.data
    pairs = problem.pen_pairs
    if len(pairs) == 0:
        return np.zeros(0), (np.zeros((0, m.nv)) if jac else None), 0.0
    if near is None:
        near = _sphere_near(problem, scratch)
    ctx = scratch.get("penetration") or _penetration_context(problem, scratch)
    s, fromto, jp, human_object, g1l, g2l, ml, geom_body = ctx
    rs, Js = [], []
    dense_r = np.zeros(len(pairs)) if dense else None
    deepest = 0.0
    geomdist = mujoco.mj_geomDistance
    for k in near:
        a, b = g1l[k], g2l[k]
        dist = geomdist(m, d, a, b, DISTMAX, fromto)
        if k in human_object and -dist > deepest:
            deepest = -dist
        mk = ml[k]
        if dist >= mk:
            continue
        rs.append(s * (mk - dist))
        if dense:
            dense_r[k] = rs[-1]
        if jac:
            p1, p2 = fromto[:3], fromto[3:]
            n = np.zeros(3) if abs(dist) < 1e-9 else (p2 - p1) / dist   # d(dist) = n . (dp2 - dp1)
            row = np.zeros(m.nv)
            for body, p, sign in ((geom_body[b], p2, 1.0), (geom_body[a], p1, -1.0)):
                if body == 0:
                    continue
                mujoco.mj_jac(m, d, jp, None, p, body)
                row += sign * (n @ jp)
            Js.append(-s * row)
    if dense:
        return dense_r, None, deepest
    r = np.array(rs)
    J = (np.array(Js).reshape(len(rs), m.nv) if jac else None)
    return r, J, deepest


def penetration_pairs(model: mujoco.MjModel) -> tuple[NDArray[np.int_], NDArray[np.float64], NDArray[np.int_]]:
    """Geom pairs for the penetration block: human collision geoms vs object hulls and vs the floor,
    object hulls vs the floor, and non-excluded human self pairs (no parent-child).

    Returns ``(pairs (G, 2), kind (G,) 0=human-object 1=floor 2=self)``, margins applied by the caller.
    """
    from anchorhoi_sim.model.object import OBJECT_BODY

    obj = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, OBJECT_BODY)
    floor = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_GEOM, "floor")
    human = [g for g in range(model.ngeom) if model.geom(g).name.endswith("_col") and model.geom_bodyid[g] != obj]
    hulls = [g for g in range(model.ngeom) if model.geom(g).name.startswith("object_hull_")]
    excluded = set()
    for sig in np.asarray(model.exclude_signature).ravel():
        excluded.add((int(sig) >> 16, int(sig) & 0xFFFF))
    pairs, kind = [], []
    for h in human:
        for o in hulls:
            pairs.append((h, o))
            kind.append(0)
    if floor >= 0:
        for g in human + hulls:
            pairs.append((floor, g))
            kind.append(1)
    for i, a in enumerate(human):
        for b in human[i + 1:]:
            ba, bb = int(model.geom_bodyid[a]), int(model.geom_bodyid[b])
            if (ba, bb) in excluded or (bb, ba) in excluded:
                continue
            if model.body_parentid[ba] == bb or model.body_parentid[bb] == ba:
                continue
            pairs.append((a, b))
            kind.append(2)
    return np.array(pairs, dtype=int).reshape(-1, 2), np.array(kind, dtype=int)


# --------------------------------------------------------------------------- per-frame sweep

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
class ContactTerms:
    """Contact rows of every frame and pair (``P`` pairs), vectorised over frames.

    Attributes: bodies ``(P,)`` human body ids; object_body; human / object ``(T, P, 3)`` the contact
    points (m, world); dist ``(T, P)`` m, their distance; scale ``(T, P)`` ``sqrt(lambda_C w_t)``;
    rows ``(T, P, 3)`` ``scale (x_human - x_object)``; sq ``(T, P)`` ``|row|^2``; engaged: per frame,
    the pairs with nonzero scale; J_human / J_object ``(T, P, 3, nv)`` the points' translational
    Jacobians (filled per frame by :meth:`jacobians`; ``None`` without Jacobians).
    """

    bodies: list[int]
    object_body: int
    human: NDArray[np.float64]
    object: NDArray[np.float64]
    dist: NDArray[np.float64]
    scale: NDArray[np.float64]
    rows: NDArray[np.float64]
    sq: NDArray[np.float64]
    engaged: list[list[int]]
    J_human: NDArray[np.float64] | None
    J_object: NDArray[np.float64] | None

    def jacobians(self, model: mujoco.MjModel, data: mujoco.MjData, t: int) -> None:
        """``mj_jac`` of frame ``t``'s engaged pairs (``data`` holds frame t: kinematics and comPos done)."""
        for p in self.engaged[t]:
            mujoco.mj_jac(model, data, self.J_human[t, p], None, self.human[t, p], self.bodies[p])
            mujoco.mj_jac(model, data, self.J_object[t, p], None, self.object[t, p], self.object_body)

    def row_jacobians(self) -> NDArray[np.float64]:
        """``(T, P, 3, nv)`` Jacobians of :attr:`rows` (after :meth:`jacobians` on every frame)."""
        return self.scale[:, :, None, None] * (self.J_human - self.J_object)


def contact_terms(problem: TrackProblem, xpos: NDArray[np.float64], xmat: NDArray[np.float64], jac: bool
                  ) -> ContactTerms:
    """:class:`ContactTerms` from body poses ``(T, nbody, 3)`` / ``(T, nbody, 9)`` of every frame."""
    m, ob = problem.model, problem.layout.object_body
    T, P = len(xpos), len(problem.contacts)
    bodies = [mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, c.body) for c in problem.contacts]
    hp = np.array([c.human_point for c in problem.contacts], dtype=float)[None, :, :, None]     # (1, P, 3, 1)
    op = np.array([c.object_point for c in problem.contacts], dtype=float)[None, :, :, None]
    human = xpos[:, bodies] + np.matmul(xmat[:, bodies].reshape(T, P, 3, 3), hp)[..., 0]
    obj = xpos[:, ob, None] + np.matmul(xmat[:, ob].reshape(T, 1, 3, 3), op)[..., 0]
    diff = human - obj
    sq_dist = np.matmul(diff[..., None, :], diff[..., :, None])[..., 0, 0]
    scale = np.sqrt(problem.weights["contact"]) * np.sqrt(problem.contact_weight[:T])
    rows = scale[:, :, None] * diff
    sq = np.matmul(rows[..., None, :], rows[..., :, None])[..., 0, 0]
    engaged = [np.flatnonzero(scale[t] != 0.0).tolist() for t in range(T)]
    J_human = np.zeros((T, P, 3, m.nv)) if jac else None
    J_object = np.zeros((T, P, 3, m.nv)) if jac else None
    return ContactTerms(bodies, ob, human, obj, np.sqrt(sq_dist), scale, rows, sq, engaged, J_human, J_object)


def _frame_rows(contact: ContactTerms | None, extra: list[list[tuple[NDArray, NDArray | None]]], nv: int,
                jac: bool) -> tuple[list[NDArray[np.float64]], list[NDArray[np.float64]] | None]:
    """Per frame, the stacked rows ``(m_t,)`` and Jacobians ``(m_t, nv)``: engaged contacts, then the
    ``extra`` ``(r, J)`` blocks of that frame in order (penetration, ground, object support, foot flat,
    mask, static)."""
    contact_J = contact.row_jacobians() if contact is not None and jac else None
    frame_r: list[NDArray[np.float64]] = []
    frame_J: list[NDArray[np.float64]] | None = [] if jac else None
    for t, blocks in enumerate(extra):
        rs, Js = [], []
        if contact is not None and contact.engaged[t]:
            e = contact.engaged[t]
            rs.append(contact.rows[t, e].ravel())
            if jac:
                Js.append(contact_J[t, e].reshape(-1, nv))
        for r, J in blocks:
            rs.append(np.ravel(r))
            if jac:
                Js.append(J.reshape(-1, nv))
        frame_r.append(np.concatenate(rs) if rs else np.zeros(0))
        if jac:
            frame_J.append(np.concatenate(Js) if Js else np.zeros((0, nv)))
    return frame_r, frame_J


def evaluate(problem: TrackProblem, qpos: NDArray[np.float64], jac: bool = True,
             blocks: tuple[str, ...] | None = None, dense_penetration: bool = False,
             coupled: bool = True) -> Evaluation:
    """All residual blocks at ``qpos`` ``(T, nq)`` (Jacobians if ``jac``).

    ``blocks`` restricts the evaluation (used by the derivative checks); default all.
    ``dense_penetration`` gives one penetration row per candidate pair (zeros included) so the
    residual vector has a fixed length (finite-difference baselines).
    ``coupled=False`` leaves out the rows that couple frames (accel, velocity, stance, held: no
    ``temporal_r``, ``pair`` and ``held``, their costs 0) but still returns ``stance_pos`` /
    ``stance_J`` and ``held_offset`` / ``held_J``: the per-frame part of a range of frames
    (:mod:`~anchorhoi_sim.track.partition` adds the couplings).

    Two sweeps over the frames: the poses of every frame first (contacts, stance positions and the
    penetration broad phase are then vectorised over frames), then the MuJoCo queries that need each
    frame's state (Jacobians, ``mj_geomDistance``).
    """
    want = set(blocks) if blocks is not None else {"keypoints", "contact", "penetration", "accel",
                                                      "velocity", "prior", "static", "ground", "stance",
                                                      "object_support", "mask", "foot_flat", "drag_heading",
                                                      "object_level", "balance", "held"}
    m, d, lay, w = problem.model, problem.data, problem.layout, problem.weights
    T, nv, K = len(qpos), m.nv, len(problem.site_ids)
    P = len(problem.contacts)
    site_J = np.zeros((T, K, 3, nv)) if jac else None
    costs = {"contact": 0.0, "penetration": 0.0, "static": 0.0, "ground": 0.0, "object_support": 0.0,
             "mask": 0.0, "foot_flat": 0.0, "drag_heading": 0.0, "object_level": 0.0, "balance": 0.0}
    use_mask = "mask" in want and problem.object_masks is not None and problem.object_outline is not None
    use_contact = bool(P) and "contact" in want
    use_pen = "penetration" in want
    stance_ids = stance_body_ids(m)                  # (side, ankle | toe); -1 where the model lacks one
    has_feet = bool((stance_ids >= 0).all())
    use_stance = "stance" in want and problem.stance is not None and has_feet
    use_flat = ("foot_flat" in want and problem.foot_ground is not None and problem.weights.get("foot_flat", 0.0) > 0
                and has_feet)
    anchor_ids = anchor_body_ids(m)
    # every part of a sequence with held rows computes its offsets (a row couples frames across the
    # parts' boundary), so the test is whether the sequence has them (run: ``held`` is None otherwise)
    use_held = ("held" in want and problem.held is not None and w.get("held", 0.0) > 0
                and len(anchor_ids) > 0)
    # pass 1: positions of every frame; the position-only parts of the blocks, vectorised over frames
    poses = frame_poses(m, d, qpos, bodies=use_contact or use_stance or use_mask or use_flat or use_held,
                        sites="keypoints" in want and K > 0, geoms=use_pen and len(problem.pen_pairs) > 0)
    site_pos = poses.site_xpos[:, problem.site_ids] if poses.site_xpos is not None else np.zeros((T, K, 3))
    stance_pos = poses.xpos[:, stance_ids] if use_stance else None
    contact = contact_terms(problem, poses.xpos, poses.xmat, jac) if use_contact else None
    contact_dist = contact.dist if use_contact else np.zeros((T, P))
    if use_contact:
        for t in range(T):
            if contact.engaged[t]:
                costs["contact"] += 0.5 * float(sum(contact.sq[t, p] for p in contact.engaged[t]))
    outline = (outline_terms(problem.object_outline, problem.object_masks, poses.xpos[:, lay.object_body],
                             poses.xmat[:, lay.object_body], problem.K, problem.R, problem.t,
                             float(np.sqrt(w["mask"])), w["mask_sigma"], jac) if use_mask else None)
    ankles = stance_ids[:, 0]
    flat = foot_flat_terms(problem, poses.xmat, ankles, rest_up_vectors(m, d, ankles)) if use_flat else None
    flat_ids = ankles.tolist()
    flat_sides = [[k for k in (0, 1) if wk[k] > 0] for wk in flat.w.tolist()] if use_flat else None
    near = (near_pairs(m, problem.pen_pairs, problem.pen_margin, poses.geom_xpos, poses.geom_xmat)
            if poses.geom_xpos is not None else [[] for _ in range(T)])
    # pass 2: what needs the frame's MuJoCo state (Jacobians, distance queries)
    pen_depth = np.zeros(T)
    scratch: dict = {}
    sites = [int(sid) for sid in problem.site_ids]
    stance_J = np.zeros((T, 2, 2, 3, nv)) if use_stance and jac else None
    stance_bodies = [(i, j, int(stance_ids[i, j])) for i in range(2) for j in range(2)] if use_stance else []
    anchor_J = np.zeros((T, 3, nv)) if use_held and jac else None
    jacp = np.zeros((3, nv)) if anchor_J is not None else None
    extra: list[list[tuple[NDArray, NDArray | None]]] = [[] for _ in range(T)]   # penetration .. static rows
    jacr = np.zeros((3, nv)) if use_flat and jac else None
    use_heading = "drag_heading" in want and problem.drag_heading is not None
    use_level = "object_level" in want and problem.object_level is not None
    use_balance = "balance" in want and problem.balance is not None
    # per-frame blocks of the form (problem, t, jac, scratch) -> (r, J, ...), in row order
    frame_blocks = [(name, block_rows) for name, block_rows, on in (
        ("ground", ground_rows, "ground" in want), ("object_support", object_support_rows, "object_support" in want),
        ("drag_heading", heading_rows, use_heading), ("object_level", level_rows, use_level),
        ("balance", balance_rows, use_balance)) if on]
    if jac or use_pen or use_mask or use_flat or frame_blocks or "static" in want:
        for t in range(T):
            d.qpos[:] = qpos[t]
            mujoco.mj_kinematics(m, d)
            if jac:
                mujoco.mj_comPos(m, d)
                if "keypoints" in want:
                    for k, sid in enumerate(sites):
                        mujoco.mj_jacSite(m, d, site_J[t, k], None, sid)
                if use_contact:
                    contact.jacobians(m, d, t)
                for i, j, b in stance_bodies:
                    mujoco.mj_jacBody(m, d, stance_J[t, i, j], None, b)
                if anchor_J is not None:
                    for b in anchor_ids:
                        mujoco.mj_jacBody(m, d, jacp, None, int(b))
                        anchor_J[t] += jacp
                    anchor_J[t] /= len(anchor_ids)
            rows = extra[t]
            if use_pen:
                r_pen, J_pen, pen_depth[t] = penetration_rows(problem, jac, scratch, dense_penetration, near[t])
                if len(r_pen):
                    costs["penetration"] += 0.5 * float(r_pen @ r_pen)
                    rows.append((r_pen, J_pen))
            for name, block_rows in frame_blocks:
                r_b, J_b = block_rows(problem, t, jac, scratch)[:2]
                if len(r_b):
                    costs[name] += 0.5 * float(r_b @ r_b)
                    rows.append((r_b, J_b))
            if use_flat:
                for side in flat_sides[t]:
                    if jacr is not None:
                        mujoco.mj_jacBody(m, d, None, jacr, flat_ids[side])
                    r_f, J_f = flat.rows(jacr, t, side)
                    costs["foot_flat"] += 0.5 * float(r_f @ r_f)
                    rows.append((r_f, J_f))
            if use_mask and len(outline.idx[t]):
                r_m, J_m = outline.rows(m, d, lay.object_body, t, jac)
                costs["mask"] += 0.5 * float(r_m @ r_m)
                rows.append((r_m, J_m))
            if t == 0 and problem.first_frame == 0 and "static" in want:
                v, rot = diff_jacobians(m, lay, problem.static_qpos, qpos[0])
                s = np.sqrt(w["static"])
                costs["static"] += 0.5 * float(s * s * (v @ v))
                rows.append((s * v, s * _diff_matrices(lay, rot)[1] if jac else None))
    frame_r, frame_J = _frame_rows(contact, extra, nv, jac)

    # keypoints: all frames x keypoints in one warp launch, then chain with the site Jacobians
    kp_r = np.zeros((T, 2 * K))
    kp_J = np.zeros((T, 2 * K, nv)) if jac else None
    costs["keypoints"] = 0.0
    if "keypoints" in want and K:
        wts = w["keypoints"] * problem.kp_conf[:T]
        res, dres = reproject(site_pos.reshape(-1, 3), problem.kp_xy[:T].reshape(-1, 2), wts.ravel(),
                              camera_intrinsics(problem.K, problem.dist), problem.R, problem.t, w["gmof_sigma"])
        kp_r = res.reshape(T, 2 * K)
        costs["keypoints"] = 0.5 * float((kp_r ** 2).sum())
        if jac:
            kp_J = np.matmul(dres.reshape(T * K, 2, 3), site_J.reshape(T * K, 3, nv)).reshape(T, 2 * K, nv)

    prior_r = np.zeros((T, nv))
    prior_rot: list = []
    costs["prior"] = 0.0
    if "prior" in want:
        sp_w = np.sqrt(problem.prior_weights())
        targets = problem.prior_targets()
        rot_idx = np.concatenate(lay.rot_dofs) if lay.rot_dofs else np.zeros(0, int)
        rot_on = bool(np.any(sp_w[rot_idx] > 0))
        lin = lay.linear_dofs
        # linear dofs: plain differences (hinges, positions); rotations: diff + mjd_subQuat
        qadr = _linear_qpos_index(m, lin)
        prior_r[:, lin] = sp_w[lin] * (qpos[:, qadr] - targets[:T, qadr])
        if rot_on:
            for t in range(T):
                v, rot = diff_jacobians(m, lay, targets[t], qpos[t])
                prior_r[t, rot_idx] = sp_w[rot_idx] * v[rot_idx]
                prior_rot.append(rot)
        costs["prior"] = 0.5 * float((prior_r ** 2).sum())

    temporal_r, temporal = np.zeros(0), (TemporalTerms(T, nv) if jac else None)
    costs["accel"] = costs["velocity"] = 0.0
    if coupled and ("accel" in want or "velocity" in want):
        saved = dict(w)
        if "accel" not in want:
            w["accel"] = w["accel_object"] = 0.0
        if "velocity" not in want:
            w["velocity"] = w["velocity_object"] = w["velocity_object_engaged"] = 0.0
        try:
            temporal_r, temporal, costs["accel"], costs["velocity"] = temporal_block(problem, qpos, jac)
        finally:
            w.clear()
            w.update(saved)
    costs["stance"] = 0.0
    pair = None
    if use_stance and coupled:
        pair = stance_block(problem, stance_pos, stance_J)
        costs["stance"] = 0.5 * float((pair[1] ** 2).sum())
    costs["held"] = 0.0
    held = held_offset = held_J = None
    if use_held:
        held_offset, held_J = held_offsets(problem, qpos[:, lay.object_qpos[:3]],
                                           poses.xpos[:, anchor_ids].mean(axis=1), anchor_J)
        if coupled:
            held = held_block(problem, held_offset, held_J)
            costs["held"] = 0.5 * float((held[1] ** 2).sum())
    return Evaluation(costs, kp_r, kp_J, frame_r, frame_J, prior_r, temporal_r, temporal,
                      contact_dist, pen_depth, prior_rot,
                      np.sqrt(problem.prior_weights()) if "prior" in want else np.zeros(nv), pair,
                      stance_pos, stance_J, held, held_offset, held_J)


def _linear_qpos_index(model: mujoco.MjModel, dofs: NDArray[np.int_]) -> NDArray[np.int_]:
    """qpos index of each linear dof (hinge, slide, free-joint position component)."""
    out = np.empty(len(dofs), dtype=int)
    for k, dof in enumerate(dofs):
        j = int(model.dof_jntid[dof])
        out[k] = int(model.jnt_qposadr[j]) + (int(dof) - int(model.jnt_dofadr[j]))
    return out


# --------------------------------------------------------------------------- dense forms (tests, baselines)

def dense_residual(ev: Evaluation) -> NDArray[np.float64]:
    """All residuals of ``ev`` as one vector (same order as :func:`dense_jacobian`)."""
    coupled = [p[1].ravel() for p in (ev.pair, ev.held) if p is not None]
    return np.concatenate([ev.kp_r.ravel(), *ev.frame_r, ev.prior_r.ravel(), ev.temporal_r, *coupled])


def dense_jacobian(problem: TrackProblem, ev: Evaluation) -> NDArray[np.float64]:
    """The full ``(M, T * nv)`` Jacobian of :func:`dense_residual` (small problems only)."""
    T, nv = ev.kp_r.shape[0], problem.nv
    parts = []
    kp = np.zeros((T, ev.kp_J.shape[1], T * nv))
    for t in range(T):
        kp[t, :, t * nv:(t + 1) * nv] = ev.kp_J[t]
    parts.append(kp.reshape(-1, T * nv))
    for t in range(T):
        J = np.zeros((len(ev.frame_r[t]), T * nv))
        J[:, t * nv:(t + 1) * nv] = ev.frame_J[t]
        parts.append(J)
    Jp = np.zeros((T, nv, T * nv))
    sw = ev.prior_sqrt_w
    for t in range(T):
        B = np.diag(sw)
        if ev.prior_rot:
            for dofs, _, Db in ev.prior_rot[t]:
                B[np.ix_(dofs, dofs)] = sw[dofs][:, None] * Db
        Jp[t, :, t * nv:(t + 1) * nv] = B
    parts.append(Jp.reshape(-1, T * nv))
    parts.append(ev.temporal_J.toarray())
    for pair in (ev.pair, ev.held):
        if pair is not None and len(pair[0]):
            t, r, Ja, Jb = pair
            Jp = np.zeros((len(t), r.shape[1], T * nv))
            for i, ti in enumerate(t):
                Jp[i, :, ti * nv:(ti + 1) * nv] = Ja[i]
                Jp[i, :, (ti + 1) * nv:(ti + 2) * nv] = Jb[i]
            parts.append(Jp.reshape(-1, T * nv))
    return np.concatenate(parts, axis=0)


def jacobian_fd_error(problem: TrackProblem, qpos: NDArray[np.float64], blocks: tuple[str, ...],
                      eps: float = 1e-6) -> float:
    """Max abs difference between the analytic Jacobian of ``blocks`` and central finite differences
    in the tangent space (``mj_integratePos``), relative to the Jacobian's largest entry."""
    from anchorhoi_sim.track.problem import integrate

    T, nv = len(qpos), problem.nv
    ev = evaluate(problem, qpos, jac=True, blocks=blocks)
    J = dense_jacobian(problem, ev)
    r0 = dense_residual(ev)
    Jfd = np.zeros_like(J)
    for k in range(T * nv):
        dq = np.zeros((T, nv))
        dq.flat[k] = eps
        rp = dense_residual(evaluate(problem, integrate(problem.model, qpos, dq), jac=False, blocks=blocks))
        rm = dense_residual(evaluate(problem, integrate(problem.model, qpos, -dq), jac=False, blocks=blocks))
        if len(rp) != len(r0) or len(rm) != len(r0):
            raise ValueError("active set changed under the finite-difference step")
        Jfd[:, k] = (rp - rm) / (2 * eps)
    return float(np.abs(J - Jfd).max() / max(np.abs(J).max(), 1e-12))
