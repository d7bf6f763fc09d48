"""Initialisation of the whole-sequence solve: a per-frame sweep, then an object path from the labels.

:func:`sequential_warm_start` solves the frames in order, each with a few damped Gauss-Newton steps
from a constant-velocity prediction of the previous frames: keypoints (warp kernel) + one quadratic
pull per dof that folds the hinge prior (toward the static pose), the acceleration term (toward the
prediction ``q_{t-1} + (q_{t-1} - q_{t-2})``) and the velocity term (toward ``q_{t-1}``) into a single
target, + human-floor penetration. The object does not move in this sweep and human-object terms are
off (the object is not observed; contacts are labelled afterwards). Frame 0 is the static HOI.

:func:`object_path` places the object on every frame from the contact labels: where groups are
engaged, the pose their bodies imply (the static HOI's object pose carried rigidly by each engaged
body, averaged); elsewhere the object stays where it was last (at rest).
"""

from __future__ import annotations

import dataclasses

import mujoco
import numpy as np
from numpy.typing import NDArray

from anchorhoi_sim.track.kernels import camera_intrinsics, reproject
from anchorhoi_sim.track.problem import TrackProblem
from anchorhoi_sim.track.residuals import penetration_rows


def _blend_targets(problem: TrackProblem, prev: NDArray | None, pred: NDArray | None, scale: float = 1.0
                   ) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Combined per-dof target qpos ``(nq,)`` and weight ``(nv,)`` of prior + accel + velocity terms."""
    m, lay, w = problem.model, problem.layout, problem.weights
    wp_ = problem.prior_weights()
    static = problem.static_qpos
    if prev is None:                                    # frame 0: the static HOI
        return static.copy(), np.full(m.nv, w["static"]) + wp_
    wa, wv = scale * w["accel"], scale * w["velocity"]
    target = pred.copy()
    W = wp_ + wa + wv
    lin = lay.linear_dofs
    from anchorhoi_sim.track.residuals import _linear_qpos_index

    qa = _linear_qpos_index(m, lin)
    target[qa] = (wp_[lin] * static[qa] + wa * pred[qa] + wv * prev[qa]) / W[lin]
    for dofs in lay.rot_dofs:                          # quaternions: weighted blend of pred and prev
        j = int(m.dof_jntid[dofs[0]])
        a = int(m.jnt_qposadr[j]) + (3 if m.jnt_type[j] == mujoco.mjtJoint.mjJNT_FREE else 0)
        qp, qv = pred[a:a + 4], prev[a:a + 4]
        if qp @ qv < 0:
            qv = -qv
        qb = wa * qp + wv * qv
        target[a:a + 4] = qb / np.linalg.norm(qb)
    return target, W


def sequential_warm_start(problem: TrackProblem, iterations: int = 3, mu: float = 1e-3, momentum: float = 0.8,
                          temporal_scale: float = 0.03) -> NDArray[np.float64]:
    """``(T, nq)`` per-frame solution (see module docstring); the object stays at the static pose."""
    m, d, lay, w = problem.model, problem.data, problem.layout, problem.weights
    T, nv, K = problem.T, m.nv, len(problem.site_ids)
    hum = lay.human_dofs
    kind = problem.pen_kind if problem.pen_kind is not None else np.zeros(len(problem.pen_pairs), int)
    human_geom = np.isin(problem.pen_pairs[:, 1], np.flatnonzero(
        ~np.isin(m.geom_bodyid, [lay.object_body])))
    sel = (kind == 1) & human_geom
    floor = dataclasses.replace(problem, pen_pairs=problem.pen_pairs[sel], pen_margin=problem.pen_margin[sel],
                                pen_kind=kind[sel])
    intr = camera_intrinsics(problem.K, problem.dist)
    site_J = np.zeros((K, 3, nv))
    out = np.tile(problem.static_qpos, (T, 1))
    scratch: dict = {}
    tmp = np.zeros(nv)

    def frame_terms(q: NDArray, t: int, target: NDArray, sW: NDArray, jac: bool):
        d.qpos[:] = q
        mujoco.mj_kinematics(m, d)
        if jac:
            mujoco.mj_comPos(m, d)
        pts = d.site_xpos[problem.site_ids]
        r_kp, J_kp = reproject(pts, problem.kp_xy[t], w["keypoints"] * problem.kp_conf[t], intr,
                               problem.R, problem.t, w["gmof_sigma"])
        mujoco.mj_differentiatePos(m, tmp, 1.0, target, q)
        r_pr = sW * tmp
        r_pen, J_pen, _ = penetration_rows(floor, jac, scratch)
        cost = 0.5 * (float((r_kp ** 2).sum()) + float(r_pr @ r_pr) + float(r_pen @ r_pen))
        if not jac:
            return cost, None
        for k, sid in enumerate(problem.site_ids):
            mujoco.mj_jacSite(m, d, site_J[k], None, int(sid))
        Jk = np.einsum("kij,kjv->kiv", J_kp, site_J).reshape(2 * K, nv)[:, hum]
        H = Jk.T @ Jk
        g = Jk.T @ r_kp.ravel()
        sh = sW[hum]
        H[np.diag_indices_from(H)] += sh ** 2
        g += sh * r_pr[hum]
        if len(r_pen):
            Jp = J_pen[:, hum]
            H += Jp.T @ Jp
            g += Jp.T @ r_pen
        return cost, (H, g)

    step = np.zeros(nv)
    for t in range(T):
        prev = out[t - 1] if t >= 1 else None
        if t >= 2:
            v = np.empty(nv)
            mujoco.mj_differentiatePos(m, v, 1.0, out[t - 2], out[t - 1])
            v[lay.object_dofs] = 0.0
            v *= momentum
            pred = out[t - 1].copy()
            mujoco.mj_integratePos(m, pred, v, 1.0)
        else:
            pred = out[t - 1].copy() if t >= 1 else problem.static_qpos.copy()
        target, W = _blend_targets(problem, prev, pred, temporal_scale)
        target[-7:] = problem.static_qpos[-7:] if prev is None else out[t - 1, -7:]
        sW = np.sqrt(W)
        q = pred.copy()
        cost, (H, g) = frame_terms(q, t, target, sW, True)
        lam = mu
        for _ in range(iterations):
            A = H + lam * np.diag(np.maximum(np.diag(H), 1e-6))
            try:
                dx = -np.linalg.solve(A, g)
            except np.linalg.LinAlgError:
                lam *= 10
                continue
            step[:] = 0.0
            step[hum] = dx
            qn = q.copy()
            mujoco.mj_integratePos(m, qn, step, 1.0)
            qn[lay.hinge_qpos] = np.clip(qn[lay.hinge_qpos], lay.hinge_lo, lay.hinge_hi)
            cn, HG = frame_terms(qn, t, target, sW, True)
            if cn < cost:
                q, cost, (H, g) = qn, cn, HG
                lam = max(lam / 3, 1e-8)
            else:
                lam *= 8
        out[t] = q
    return out


def object_path(problem: TrackProblem, qpos: NDArray[np.float64], labels: NDArray[np.uint8]
                ) -> NDArray[np.float64]:
    """``qpos`` with the object pose set from the labels ``(T, C)`` (see module docstring)."""
    m, d, lay = problem.model, problem.data, problem.layout
    groups = problem.contact_groups
    out = np.array(qpos, copy=True)
    if not groups:
        return out
    ob = lay.object_body
    jnt = int(m.body_jntadr[ob])
    a = int(m.jnt_qposadr[jnt])
    bodies = [mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, g) for g in groups]
    d.qpos[:] = problem.static_qpos
    mujoco.mj_kinematics(m, d)
    Ro0, po0 = d.xmat[ob].reshape(3, 3).copy(), d.xpos[ob].copy()
    rel = []
    for b in bodies:
        Rb, pb = d.xmat[b].reshape(3, 3), d.xpos[b]
        rel.append((Rb.T @ Ro0, Rb.T @ (po0 - pb)))
    # object pose from its free joint at the static HOI (body frame == joint frame for a free body)
    pose = problem.static_qpos[a:a + 7].copy()
    quat = np.zeros(4)
    for t in range(len(out)):
        eng = np.flatnonzero(labels[t])
        if len(eng):
            d.qpos[:] = out[t]
            mujoco.mj_kinematics(m, d)
            ps, qs = [], []
            for c in eng:
                Rb, pb = d.xmat[bodies[c]].reshape(3, 3), d.xpos[bodies[c]]
                ps.append(Rb @ rel[c][1] + pb)
                mujoco.mju_mat2Quat(quat, (Rb @ rel[c][0]).ravel())
                qs.append(quat.copy() if not qs or quat @ qs[0] >= 0 else -quat)
            qm = np.mean(qs, axis=0)
            # world pose of the body -> free-joint qpos (the object body has no offset from its joint)
            pose = np.concatenate([np.mean(ps, axis=0), qm / np.linalg.norm(qm)])
        out[t, a:a + 7] = pose
    return out
