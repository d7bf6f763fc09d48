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
=============  ========================================================  =========================

``diff`` is ``mj_differentiatePos``; its Jacobians are -I / +I on linear dofs and ``mjd_subQuat``
blocks on free-joint rotations. Per-frame blocks are dense ``(m_t, nv)``; temporal blocks are sparse
over the stacked ``T * nv`` increments.
"""

from __future__ import annotations

from dataclasses import dataclass

import mujoco
import numpy as np
import scipy.sparse as sp
from numpy.typing import NDArray

from anchorhoi_sim.track.kernels import camera_intrinsics, reproject
from anchorhoi_sim.track.problem import Layout, TrackProblem

#: Extra broad-phase slack (m) beyond bounding spheres; any pair farther apart contributes exactly 0.
BROADPHASE_SLACK = 0.01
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
        temporal_r: ``(M,)`` accel + velocity residuals; temporal_J sparse ``(M, T * nv)``.
        pair: stance rows, each block coupling frames t and t+1 only: ``(t (n,), r (n, k),
            d r / d dq_t (n, k, nv), d r / d dq_{t+1} (n, k, nv))`` (accumulated into the banded
            normal equations directly, never as a sparse matrix).
        contact_dist: ``(T, P)`` m, |x_human - x_object| per contact pair (unweighted).
        pen_depth: ``(T,)`` m, deepest human-object penetration per frame (>= 0).
    """

    costs: dict[str, float]
    kp_r: NDArray[np.float64]
    kp_J: NDArray[np.float64] | None
    frame_r: list[NDArray[np.float64]]
    frame_J: list[NDArray[np.float64]] | None
    prior_r: NDArray[np.float64]
    temporal_r: NDArray[np.float64]
    temporal_J: sp.csr_matrix | None
    contact_dist: NDArray[np.float64]
    pen_depth: NDArray[np.float64]
    prior_rot: list = None            # per frame: [(dofs, d diff / d dq)] of rotation dofs (if weighted)
    prior_sqrt_w: NDArray[np.float64] | None = None
    pair: tuple | None = None         # rows coupling frames t, t+1: (t (n,), r (n, k), J_t, J_t+1 (n, k, nv))

    @property
    def cost(self) -> float:
        return float(sum(self.costs.values()))

    def pair_gradient(self, nv: int) -> NDArray[np.float64]:
        """``J^T r`` ``(T, nv)`` of the pair rows (zeros without them)."""
        T = self.kp_r.shape[0]
        g = np.zeros((T, nv))
        if self.pair is not None and len(self.pair[0]) and self.pair[2] is not None:
            t, r, Ja, Jb = self.pair                # one block per interval: t is unique
            g[t] += np.einsum("nkv,nk->nv", Ja, r)
            g[t + 1] += np.einsum("nkv,nk->nv", Jb, r)
        return g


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
        jnt = int(model.dof_jntid[dofs[0]])
        adr = int(model.jnt_qposadr[jnt]) + (3 if model.jnt_type[jnt] == mujoco.mjtJoint.mjJNT_FREE else 0)
        Db_, Da_ = np.zeros((3, 3)), np.zeros((3, 3))
        # diff uses mju_subQuat(v, qb, qa): derivative w.r.t. its first argument is d/d qb.
        mujoco.mjd_subQuat(qb[adr:adr + 4], qa[adr:adr + 4], Db_, Da_)
        blocks.append((dofs, Da_, Db_))
    return v, blocks


def _diff_matrices(layout: Layout, blocks) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    nv = layout.nv
    A, B = -np.eye(nv), np.eye(nv)
    for dofs, Da, Db in blocks:
        A[np.ix_(dofs, dofs)] = Da
        B[np.ix_(dofs, dofs)] = Db
    return A, B


# --------------------------------------------------------------------------- temporal block

def temporal_block(problem: TrackProblem, qpos: NDArray[np.float64], jac: bool = True
                   ) -> tuple[NDArray[np.float64], sp.csr_matrix | None, float, float]:
    """Acceleration and velocity residuals over the sequence; returns ``(r, J, cost_acc, cost_vel)``."""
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
        return np.zeros(0), (sp.csr_matrix((0, T * nv)) if jac else None), 0.0, 0.0
    vs, rotA, rotB = [], [], []
    for t in range(T - 1):
        v, blocks = diff_jacobians(m, lay, qpos[t], qpos[t + 1])
        vs.append(v)
        rotA.append([b[1] for b in blocks])
        rotB.append([b[2] for b in blocks])
    V = np.array(vs)                                       # (T-1, nv)
    r_vel = (V * SV).ravel()
    r_acc = ((V[1:] - V[:-1]) * sa).ravel() if T >= 3 else np.zeros(0)
    r = np.concatenate([r_acc, r_vel])
    cost_acc, cost_vel = 0.5 * float(r_acc @ r_acc), 0.5 * float(r_vel @ r_vel)
    if not jac:
        return r, None, cost_acc, cost_vel
    # Jacobian, assembled in COO form: per row, the frame and dof of each entry
    n_acc = len(r_acc)
    lin = lay.linear_dofs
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
    for k, dofs in enumerate(lay.rot_dofs):
        A = np.array([a[k] for a in rotA])               # (T-1, 3, 3) d v_t / d q_t
        B = np.array([b[k] for b in rotB])               # d v_t / d q_{t+1}
        ii, jj = np.meshgrid(np.arange(3), np.arange(3), indexing="ij")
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
    J = sp.csr_matrix((np.concatenate(vals), (np.concatenate(rows), np.concatenate(cols))),
                      shape=(len(r), T * nv))
    return r, J, cost_acc, cost_vel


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
#: m/s: a foot whose keypoint moves slower than this (at the foot's depth) may be planted.
STANCE_SPEED = 0.25


def still_in_image(problem: TrackProblem, qpos: NDArray[np.float64]) -> NDArray[np.bool_]:
    """``(T, 2)`` whether the left / right ankle keypoint is still on frame t (True where unknown).

    The keypoint's image velocity is the confidence-weighted least-squares slope over frames
    ``t - STANCE_WINDOW .. t + STANCE_WINDOW`` (3 px noise gives a slope error of ~0.6 px/frame); it is
    still when that slope is below :data:`STANCE_SPEED` projected at the ankle's depth in ``qpos``.
    A window with fewer than 3 confident observations leaves the frame unknown (still).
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
            w = c[lo:hi]
            if np.count_nonzero(w > 0.1) < 3:
                continue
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


def stance_block(problem: TrackProblem, pos: NDArray[np.float64], jacs: NDArray[np.float64] | None
                 ) -> tuple[NDArray[np.int_], NDArray[np.float64], NDArray[np.float64] | None,
                            NDArray[np.float64] | None]:
    """Planted-foot rows ``sqrt(lambda_st s_t) sigma v / sqrt(sigma^2 + |v|^2)``, ``v = x(t+1) - x(t)``
    (m per frame) for each stance joint on intervals with ``problem.stance[t, side] > 0``.

    A planted foot is pulled still; a foot that really moves costs at most ``lambda_st sigma^2 / 2``
    per joint (Geman-McClure), so a wrong stance flag cannot pin a stepping foot. ``pos``
    ``(T, 2, 2, 3)`` and ``jacs`` ``(T, 2, 2, 3, nv)`` are the stance joints' world positions and
    translational Jacobians. Returns, per interval with a planted foot, ``(t (n,), r (n, 12),
    dr/d dq_t (n, 12, nv), dr/d dq_{t+1} (n, 12, nv))`` (rows: side, joint, xyz; an unplanted side's
    rows are 0): rows that couple frames t and t+1 only, one block per interval.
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
    den = np.sqrt(sig * sig + np.einsum("nsji,nsji->nsj", v, v))[..., None]
    r = (scale * sig * v / den).reshape(n, 12)
    if jacs is None:
        return ts, r, None, None
    # d r / d v per joint: scale sigma (I / den - v v^T / den^3), (n, 2, 2, 3, 3)
    dr = scale[..., None] * sig * (np.eye(3) / den[..., None] - v[..., :, None] * v[..., None, :]
                                   / den[..., None] ** 3)
    Jb = np.einsum("nsjab,nsjbv->nsjav", dr, jacs[ts + 1]).reshape(n, 12, nv)
    Ja = -np.einsum("nsjab,nsjbv->nsjav", dr, jacs[ts]).reshape(n, 12, nv)
    return ts, r, Ja, Jb


# --------------------------------------------------------------------------- penetration pairs

def penetration_rows(problem: TrackProblem, jac: bool, scratch: dict, dense: bool = False
                     ) -> tuple[NDArray[np.float64], NDArray[np.float64] | None, float]:
    """Rows ``sqrt(lambda_pen) max(0, margin - d)`` for the current ``problem.data`` (kinematics done).

    Returns ``(r (m,), J (m, nv), deepest human-object penetration >= 0)``. A conservative bounding-
    sphere broad phase skips pairs whose residual is exactly zero.
    """
    m, d = problem.model, problem.data
    pairs, margin = problem.pen_pairs, problem.pen_margin
    if len(pairs) == 0:
        return np.zeros(0), (np.zeros((0, m.nv)) if jac else None), 0.0
    static = scratch.get("broad")
    if static is None:              # per-problem constants of the broad phase (int compare: no enum loop)
        g1, g2 = pairs[:, 0], pairs[:, 1]
        plane1 = m.geom_type[g1] == int(mujoco.mjtGeom.mjGEOM_PLANE)
        static = scratch["broad"] = (g1, g2, m.geom_rbound[g1] + m.geom_rbound[g2], m.geom_rbound[g2],
                                     plane1, ~plane1, margin + BROADPHASE_SLACK)
    g1, g2, rsum, rb2, plane1, sphere, limit = static
    xpos = d.geom_xpos
    x1, x2 = xpos[g1], xpos[g2]
    # plane vs geom: height of the geom above the plane (world floor is z = 0, normal +z)
    dx = x2 - x1
    gap = np.where(plane1, dx[:, 2] - rb2, np.sqrt(np.einsum("ij,ij->i", dx, dx)) - rsum)
    near = np.flatnonzero(gap < limit).tolist()
    s = np.sqrt(problem.weights["penetration"])
    fromto = scratch.setdefault("fromto", np.zeros(6))
    if "jp" not in scratch:
        scratch["jp"] = np.zeros((3, m.nv))
        scratch["ho"] = set(np.flatnonzero(problem.pen_kind == 0).tolist()) if problem.pen_kind is not None else set()
    jp, human_object = scratch["jp"], scratch["ho"]
    bodyid = m.geom_bodyid
    if "lists" not in scratch:
        scratch["lists"] = (g1.tolist(), g2.tolist(), margin.tolist())
    g1l, g2l, ml = scratch["lists"]
    rs, Js = [], []
    dense_r = np.zeros(len(pairs))
    deepest = 0.0
    geomdist = mujoco.mj_geomDistance
    for k in near:
        a, b = g1l[k], g2l[k]
        dist = geomdist(m, d, a, b, DISTMAX, fromto)
        if k in human_object and -dist > deepest:
            deepest = -dist
        mk = ml[k]
        if dist >= mk:
            if dense:
                dense_r[k] = 0.0
            continue
        rs.append(s * (mk - dist))
        if dense:
            dense_r[k] = rs[-1]
        if jac:
            p1, p2 = fromto[:3].copy(), fromto[3:].copy()
            n = np.zeros(3) if abs(dist) < 1e-9 else (p2 - p1) / dist   # d(dist) = n . (dp2 - dp1)
            row = np.zeros(m.nv)
            for body, p, sign in ((int(bodyid[b]), p2, 1.0), (int(bodyid[a]), p1, -1.0)):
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

def evaluate(problem: TrackProblem, qpos: NDArray[np.float64], jac: bool = True,
             blocks: tuple[str, ...] | None = None, dense_penetration: bool = False) -> Evaluation:
    """All residual blocks at ``qpos`` ``(T, nq)`` (Jacobians if ``jac``).

    ``blocks`` restricts the evaluation (used by the derivative checks); default all.
    ``dense_penetration`` gives one penetration row per candidate pair (zeros included) so the
    residual vector has a fixed length (finite-difference baselines).
    """
    want = set(blocks) if blocks is not None else {"keypoints", "contact", "penetration", "accel",
                                                      "velocity", "prior", "static", "ground", "stance",
                                                      "object_support"}
    m, d, lay, w = problem.model, problem.data, problem.layout, problem.weights
    T, nv, K = len(qpos), m.nv, len(problem.site_ids)
    P = len(problem.contacts)
    site_pos = np.zeros((T, K, 3))
    site_J = np.zeros((T, K, 3, nv)) if jac else None
    frame_r: list[NDArray] = []
    frame_J: list[NDArray] = [] if jac else None
    contact_dist = np.zeros((T, P))
    pen_depth = np.zeros(T)
    costs = {"contact": 0.0, "penetration": 0.0, "static": 0.0, "ground": 0.0, "object_support": 0.0}
    scratch: dict = {}
    jp = np.zeros((3, nv))
    jp2 = np.zeros((3, nv))
    cbody = [mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, c.body) for c in problem.contacts]
    sC = np.sqrt(w["contact"])
    use_stance = "stance" in want and problem.stance is not None
    stance_ids = stance_body_ids(m) if use_stance else None
    if use_stance and (stance_ids < 0).any():
        use_stance = False
    stance_pos = np.zeros((T, 2, 2, 3)) if use_stance else None
    stance_J = np.zeros((T, 2, 2, 3, nv)) if use_stance and jac else None
    for t in range(T):
        d.qpos[:] = qpos[t]
        mujoco.mj_kinematics(m, d)
        if jac:
            mujoco.mj_comPos(m, d)
        rows_r, rows_J = [], []
        if "keypoints" in want:
            site_pos[t] = d.site_xpos[problem.site_ids]
            if jac:
                for k, sid in enumerate(problem.site_ids):
                    mujoco.mj_jacSite(m, d, site_J[t, k], None, int(sid))
        if P and ("contact" in want or blocks is None):
            ob = lay.object_body
            xo_R, xo_p = d.xmat[ob].reshape(3, 3), d.xpos[ob]
            for p, c in enumerate(problem.contacts):
                b = cbody[p]
                xh = d.xpos[b] + d.xmat[b].reshape(3, 3) @ c.human_point
                xo = xo_p + xo_R @ c.object_point
                contact_dist[t, p] = float(np.linalg.norm(xh - xo))
                if "contact" not in want:
                    continue
                s = sC * np.sqrt(problem.contact_weight[t, p])
                if s == 0.0:
                    continue
                rows_r.append(s * (xh - xo))
                if jac:
                    mujoco.mj_jac(m, d, jp, None, xh, b)
                    mujoco.mj_jac(m, d, jp2, None, xo, ob)
                    rows_J.append(s * (jp - jp2))
            if "contact" in want and rows_r:
                costs["contact"] += 0.5 * float(sum((x @ x) for x in rows_r))
        if "penetration" in want or blocks is None:
            r_pen, J_pen, deepest = penetration_rows(problem, jac and "penetration" in want, scratch,
                                                     dense_penetration)
            pen_depth[t] = deepest
            if "penetration" in want and len(r_pen):
                costs["penetration"] += 0.5 * float(r_pen @ r_pen)
                rows_r.append(r_pen)
                if jac:
                    rows_J.append(J_pen)
        if "ground" in want:
            r_g, J_g, _ = ground_rows(problem, t, jac, scratch)
            if len(r_g):
                costs["ground"] += 0.5 * float(r_g @ r_g)
                rows_r.append(r_g)
                if jac:
                    rows_J.append(J_g)
        if "object_support" in want:
            r_o, J_o = object_support_rows(problem, t, jac, scratch)
            if len(r_o):
                costs["object_support"] += 0.5 * float(r_o @ r_o)
                rows_r.append(r_o)
                if jac:
                    rows_J.append(J_o)
        if use_stance:
            stance_pos[t] = d.xpos[stance_ids]
            if jac:
                for i in range(2):
                    for j in range(2):
                        mujoco.mj_jacBody(m, d, stance_J[t, i, j], None, int(stance_ids[i, j]))
        if t == 0 and "static" in want:
            v, rot = diff_jacobians(m, lay, problem.static_qpos, qpos[0])
            s = np.sqrt(w["static"])
            rows_r.append(s * v)
            costs["static"] += 0.5 * float(s * s * (v @ v))
            if jac:
                _, B = _diff_matrices(lay, rot)
                rows_J.append(s * B)
        frame_r.append(np.concatenate([np.ravel(x) for x in rows_r]) if rows_r else np.zeros(0))
        if jac:
            frame_J.append(np.concatenate([x.reshape(-1, nv) for x in rows_J]) if rows_J else np.zeros((0, nv)))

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

    temporal_r, temporal_J = np.zeros(0), (sp.csr_matrix((0, T * nv)) if jac else None)
    costs["accel"] = costs["velocity"] = 0.0
    if "accel" in want or "velocity" in want:
        saved = dict(w)
        if "accel" not in want:
            w["accel"] = w["accel_object"] = 0.0
        if "velocity" not in want:
            w["velocity"] = w["velocity_object"] = w["velocity_object_engaged"] = 0.0
        try:
            temporal_r, temporal_J, costs["accel"], costs["velocity"] = temporal_block(problem, qpos, jac)
        finally:
            w.clear()
            w.update(saved)
    costs["stance"] = 0.0
    pair = None
    if use_stance:
        pair = stance_block(problem, stance_pos, stance_J)
        costs["stance"] = 0.5 * float((pair[1] ** 2).sum())
    return Evaluation(costs, kp_r, kp_J, frame_r, frame_J, prior_r, temporal_r, temporal_J,
                      contact_dist, pen_depth, prior_rot,
                      np.sqrt(problem.prior_weights()) if "prior" in want else np.zeros(nv), pair)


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
    pair_r = ev.pair[1].ravel() if ev.pair is not None else np.zeros(0)
    return np.concatenate([ev.kp_r.ravel(), *ev.frame_r, ev.prior_r.ravel(), ev.temporal_r, pair_r])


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
    if ev.pair is not None and len(ev.pair[0]):
        t, r, Ja, Jb = ev.pair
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
