"""Initialisation of the whole-sequence solve: a per-frame sweep, then an object path from the labels.

:func:`sequential_warm_start` solves the frames in order, each with a few damped Gauss-Newton steps
from a prediction of the last two solved frames (one frame's step at their velocity per frame:
constant for the root translation, damped by ``momentum`` elsewhere; dropped frames are held, and a
gap's difference counts as that many frames of motion; with ``unseen_momentum`` the part of that motion
the camera does not see is damped by it instead, see :func:`seen_motion_projector`): keypoints (warp kernel; OpenPose's neck at
the shoulder sites' midpoint) + one quadratic pull per dof that folds the hinge prior (toward the static pose), the acceleration term (toward the
prediction) and the velocity term (toward ``q_{t-1}``) into a single
target, + human-floor penetration + grounding (the lowest foot, and each foot the image shows still,
on the floor) + stance (a foot planted on the previous frame is pulled to where it was, robustly)
+ balance (with both feet planted, the body's centre of mass over them, robustly:
:mod:`~anchorhoi_sim.track.balance`; not where the object is static, since a seat may bear weight).
A frame whose prediction leaves the joint box and takes no step from it is solved again from the
prediction clipped into the box (every step is clipped back in, and may cost more than the infeasible
start, which the sweep would then keep and extrapolate).
The object does not move in this sweep and human-object terms are off (the object is not observed;
contacts are labelled afterwards) unless the object is static. Frame 0 is the static HOI.
The sweep uses a 10x wider keypoint Geman-McClure scale than the final solves (graduated
non-convexity: with the final scale a frame that starts > sigma off is no longer pulled back and
the track runs away), and hinges on a bound are handled by an active set, not by clipping alone.

:func:`object_path` places the object on every frame from the contact labels: where groups are
engaged, the pose their bodies imply (the static HOI's object pose carried rigidly by each engaged
body, averaged); elsewhere the object stays where it was last (at rest).
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import mujoco
import numpy as np
from numpy.typing import NDArray

from anchorhoi_sim.keypoints.mapping import blend_keypoints
from anchorhoi_sim.track.feet import foot_planted, rest_foot_heights, stance_body_ids
from anchorhoi_sim.track.groups import GRASP_BODIES
from anchorhoi_sim.track.kernels import Reprojector, camera_intrinsics
from anchorhoi_sim.track.problem import Layout, TrackProblem
from anchorhoi_sim.track.tangent import linear_qpos_index, quat_address, root_linear_dofs
from anchorhoi_sim.track.terms.balance import balance
from anchorhoi_sim.track.terms.ground import ground
from anchorhoi_sim.track.terms.penetration import penetration


#: Scale of the root-translation acceleration pull in the sweep relative to the accel term's ``root``
#: weight (the other dofs use ``temporal_scale``): single-view depth is weakly observed, but a stiffer
#: root lags a root that really moves in depth.
ROOT_SCALE = 0.1

#: Scale of the balance rows in the sweep relative to the balance term's weight: a frame's keypoints
#: leave the body's lean along the camera rays nearly free, and the sweep carries each frame's lean on
#: to the next one through its prediction, so a lean the final solve's balance rows would pull back
#: could grow there instead.
BALANCE_SCALE = 1.0


@dataclass(frozen=True)
class _Blend:
    """Per-problem constants of :meth:`targets` (the folded prior + accel + velocity pulls).

    Attributes: static ``(nq,)`` the static HOI; prior / accel ``(nv,)`` and velocity weights; weight
    ``(nv,)`` their sum, first ``(nv,)`` frame 0's (static + prior); linear ``(n,)`` dofs and their
    qpos ``(n,)``; quats: per free-joint rotation, its first dof and the qpos address of its quaternion.
    """

    static: NDArray[np.float64]
    prior: NDArray[np.float64]
    accel: NDArray[np.float64]
    velocity: float
    weight: NDArray[np.float64]
    first: NDArray[np.float64]
    linear: NDArray[np.int_]
    linear_qpos: NDArray[np.int_]
    quats: tuple[tuple[int, int], ...]

    def targets(self, prev: NDArray | None, pred: NDArray | None) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """Combined per-dof target qpos ``(nq,)`` and weight ``(nv,)`` of prior + accel + velocity terms."""
        if prev is None:                                    # frame 0: the static HOI
            return self.static.copy(), self.first
        wp_, wa, wv, W, lin, qa = self.prior, self.accel, self.velocity, self.weight, self.linear, self.linear_qpos
        target = pred.copy()
        target[qa] = (wp_[lin] * self.static[qa] + wa[lin] * pred[qa] + wv * prev[qa]) / W[lin]
        for dof, a in self.quats:                           # quaternions: weighted blend of pred and prev
            qp, qv = pred[a:a + 4], prev[a:a + 4]
            if qp @ qv < 0:
                qv = -qv
            qb = wa[dof] * qp + wv * qv
            target[a:a + 4] = qb / np.linalg.norm(qb)
        return target, W


def _blend(problem: TrackProblem, scale: float = 1.0, root_scale: float = ROOT_SCALE) -> _Blend:
    """The :class:`_Blend` of ``problem``: accel and velocity weights scaled by ``scale``, the root
    translation's accel weight by ``root_scale``."""
    m, lay, w = problem.model, problem.layout, problem.settings.terms
    wp_ = problem.prior_weights()
    wa = np.full(m.nv, scale * w.accel.weight)
    wa[root_linear_dofs(m, lay)] = root_scale * w.accel.root
    wv = scale * w.velocity.weight
    quats = tuple((int(dofs[0]), quat_address(m, dofs)) for dofs in lay.rot_dofs)
    return _Blend(problem.static_qpos, wp_, wa, wv, wp_ + wa + wv, np.full(m.nv, w.static.weight) + wp_,
                  lay.linear_dofs, linear_qpos_index(m, lay.linear_dofs), quats)


def sequential_warm_start(problem: TrackProblem, iterations: int = 8, mu: float = 1e-3, momentum: float = 0.8,
                          temporal_scale: float = 0.3, sigma_scale: float = 10.0,
                          static_object: bool = False, still: NDArray[np.bool_] | None = None,
                          ftol: float = 1e-4, balance_scale: float = BALANCE_SCALE,
                          unseen_momentum: float | None = None) -> NDArray[np.float64]:
    """``(T, nq)`` per-frame solution (see module docstring); the object stays at the static pose.

    ``static_object``: the object never moves (nothing grasps it, e.g. a chair being sat on), so the
    human-object penetration pairs are on in the sweep too: the track stays outside the object from
    frame 0 on instead of drifting into it along the camera rays.

    ``still``: ``(T, 2)`` image evidence that the left / right foot is still on each frame (see
    :func:`~anchorhoi_sim.track.feet.still_in_image`); a foot is pulled to its previous position
    only when it was planted on the previous frame and is still on this one (default: always still).

    ``balance_scale``: weight of the balance rows relative to the balance term's (0: none); they
    hold on frames where both feet were planted on the previous frame, with the body's mass only (the
    sweep does not know whether the object is held), and not with ``static_object``.

    ``unseen_momentum``: the prediction's damping of the motion the keypoints of the last solved frame
    do not see (the joint motion outside the row space of their image Jacobian: a limb turning along
    the camera rays, or one whose keypoints are missing); ``momentum`` then damps only the seen part.
    None: ``momentum`` damps all of it. With 0 a limb moves along the rays only where its keypoints
    pull it, so it does not carry on across a pose where its depth is ambiguous.

    Each frame takes up to ``iterations`` damped Gauss-Newton steps and stops once a step lowers its
    cost by less than ``ftol`` (relative).

    ``sigma_scale``: graduated non-convexity, the keypoint Geman-McClure scale of the sweep is
    ``sigma_scale`` times the keypoint term's ``sigma`` (a frame that starts far off is still pulled back; the
    whole-sequence solves use the final scale). Hinges on a bound whose gradient points outward are
    frozen for the step (active set), so a limb on a joint limit does not stall the other dofs.
    """
    m, d, lay = problem.model, problem.data, problem.layout
    w = problem.settings.terms
    sigma = sigma_scale * w.keypoints.sigma
    T, nv, K = problem.T, m.nv, len(problem.site_ids)
    hum = lay.human_dofs
    kind = problem.pen_kinds()
    human_geom = np.isin(problem.pen_pairs[:, 1], np.flatnonzero(
        ~np.isin(m.geom_bodyid, [lay.object_body])))
    sel = ((kind == 1) & human_geom) | ((kind == 0) & static_object)   # (floor, human) | (human, object)
    floor = penetration(w.penetration.weight, problem.pen_pairs[sel], problem.pen_margin[sel], kind[sel], m)
    grounding = ground(w.ground, m, problem.ground_geoms, problem.ground_weight, problem.foot_ground)
    reproject = Reprojector(K, camera_intrinsics(problem.K, problem.dist), problem.R, problem.t, sigma)
    site_J = np.zeros((K, 3, nv))
    blends = problem.keypoint_blends
    out = np.tile(problem.static_qpos, (T, 1))
    tmp = np.zeros(nv)
    feet = stance_body_ids(m)
    use_stance = w.stance.weight > 0 and not (feet < 0).any()
    rest = rest_foot_heights(m) if use_stance else None
    s_st, sig_st = np.sqrt(w.stance.weight), w.stance.sigma
    anchor = np.zeros((2, 2, 3))                 # previous frame's stance joint positions
    planted = np.zeros(2, bool)                  # left / right foot planted on the previous frame
    jb = np.zeros((4, 3, nv))                    # Jacobians of the planted stance joints
    eye3 = np.eye(3)
    use_balance = use_stance and not static_object and balance_scale * w.balance.weight > 0
    standing = balance(dataclasses.replace(w.balance, weight=balance_scale * w.balance.weight), m, lay.object_body,
                       np.ones(T), None)
    diag_hum = np.diag_indices(len(hum))

    def stance_terms(jac: bool):
        """Rows pulling each planted foot's ankle and toe joints to the previous frame's positions."""
        sides = np.flatnonzero(planted)
        if not len(sides):
            return np.zeros(0), np.zeros((0, nv))
        bodies = feet[sides].ravel()                          # (side, joint) order
        v = d.xpos[bodies] - anchor[sides].reshape(-1, 3)
        den = np.sqrt(sig_st * sig_st + np.matmul(v[:, None, :], v[:, :, None])[:, 0, 0])[:, None, None]
        rows = (s_st * sig_st * v / den[:, :, 0]).ravel()
        if not jac:
            return rows, None
        for k, b in enumerate(bodies):
            mujoco.mj_jacBody(m, d, jb[k], None, int(b))
        # den^3 by scalar pow per joint: numpy's vectorised power rounds differently
        den3 = np.array([float(x) ** 3 for x in den.ravel()])[:, None, None]
        M = s_st * sig_st * (eye3 / den - v[:, :, None] * v[:, None, :] / den3)
        return rows, np.matmul(M, jb[:len(bodies)]).reshape(-1, nv)

    def frame_terms(q: NDArray, t: int, target: NDArray, sW: NDArray, jac: bool):
        d.qpos[:] = q
        mujoco.mj_kinematics(m, d)
        if jac:
            mujoco.mj_comPos(m, d)
        pts = blend_keypoints(d.site_xpos[problem.site_ids], blends)
        r_kp, J_kp = reproject(pts, problem.kp_xy[t], w.keypoints.weight * problem.kp_conf[t])
        mujoco.mj_differentiatePos(m, tmp, 1.0, target, q)
        r_pr = sW * tmp
        # physical rows (r, J), in row order: floor penetration, grounding, stance, balance
        blocks = [floor.rows(m, d, floor.sphere_near(m, d), jac)[:2], grounding.rows(m, d, t, jac)]
        if use_stance and planted.any():
            blocks.append(stance_terms(jac))
        if use_balance and planted.all():
            blocks.append(standing.rows(m, d, t, jac))
        r_pen = np.concatenate([r for r, _ in blocks])
        J_pen = np.concatenate([J.reshape(-1, nv) for _, J in blocks]) if jac else None
        cost = 0.5 * (float((r_kp ** 2).sum()) + float(r_pr @ r_pr) + float(r_pen @ r_pen))
        if not jac:
            return cost, None
        for k, sid in enumerate(problem.site_ids):
            mujoco.mj_jacSite(m, d, site_J[k], None, int(sid))
        blend_keypoints(site_J, blends, axis=-3, in_place=True)
        Jk = np.einsum("kij,kjv->kiv", J_kp, site_J).reshape(2 * K, nv)[:, hum]
        H = Jk.T @ Jk
        g = Jk.T @ r_kp.ravel()
        sh = sW[hum]
        H[diag_hum] += sh ** 2
        g += sh * r_pr[hum]
        if len(r_pen):
            Jp = J_pen[:, hum]
            H += Jp.T @ Jp
            g += Jp.T @ r_pen
        return cost, (H, g)

    step = np.zeros(nv)
    hinge_in_hum = np.searchsorted(hum, lay.hinge_dofs)      # position of each hinge dof within ``hum``

    def solve_frame(q: NDArray, t: int, target: NDArray, sW: NDArray) -> tuple[NDArray, bool]:
        """Frame ``t``'s damped Gauss-Newton steps from ``q``; returns the pose and whether a step
        was accepted."""
        accepted = False
        cost, (H, g) = frame_terms(q, t, target, sW, True)
        lam = mu
        for _ in range(iterations):
            # active set: hinges on a bound whose gradient pushes outward are frozen for this step
            qh = q[lay.hinge_qpos]
            gh = g[hinge_in_hum]
            frozen = ((qh <= lay.hinge_lo + 1e-9) & (gh > 0)) | ((qh >= lay.hinge_hi - 1e-9) & (gh < 0))
            free = np.ones(len(hum), bool)
            free[hinge_in_hum[frozen]] = False
            Hf, gf = (H, g) if free.all() else (H[np.ix_(free, free)], g[free])
            A = Hf + lam * np.diag(np.maximum(np.diag(Hf), 1e-6))
            try:
                dx = -np.linalg.solve(A, gf)
            except np.linalg.LinAlgError:
                lam *= 10
                continue
            step[:] = 0.0
            step[hum[free]] = dx
            qn = q.copy()
            mujoco.mj_integratePos(m, qn, step, 1.0)
            qn[lay.hinge_qpos] = np.clip(qn[lay.hinge_qpos], lay.hinge_lo, lay.hinge_hi)
            cn, HG = frame_terms(qn, t, target, sW, True)
            if cn < cost:
                converged = cost - cn < ftol * cost
                q, cost, (H, g) = qn, cn, HG
                accepted = True
                lam = max(lam / 3, 1e-8)
                if converged:
                    break
            else:
                lam *= 8
        return q, accepted

    blend = _blend(problem, temporal_scale)
    root_lin = root_linear_dofs(m, lay)
    split_dofs = np.setdiff1d(hum, root_lin)               # the dofs whose prediction is split by the camera
    seen = None                                            # projector onto the seen part, last solved frame

    def seen_projector(q: NDArray, t: int) -> NDArray[np.float64]:
        d.qpos[:] = q
        mujoco.mj_kinematics(m, d)
        mujoco.mj_comPos(m, d)
        for k, sid in enumerate(problem.site_ids):
            mujoco.mj_jacSite(m, d, site_J[k], None, int(sid))
        jac = blend_keypoints(site_J[:, :, split_dofs], blends, axis=-3)
        pts = blend_keypoints(d.site_xpos[problem.site_ids], blends)
        return seen_motion_projector(pts, jac, problem.kp_conf[t] > 0, problem.R, problem.t)

    solved: list[int] = []                   # frames solved so far (frame 0 and observed frames)
    for t in range(T):
        prev = out[t - 1] if t >= 1 else None
        observed = bool(np.any(problem.kp_conf[t] > 0))
        if not observed and t >= 1:          # dropped frame: hold, then interpolate after the sweep
            out[t] = out[t - 1]
            continue
        if len(solved) >= 2:
            pred = _predict(m, out, solved[-2], solved[-1], momentum, lay.object_dofs, root_lin,
                            None if seen is None else (seen, split_dofs, unseen_momentum))
        else:
            pred = out[t - 1].copy() if t >= 1 else problem.static_qpos.copy()
        solved.append(t)
        target, W = blend.targets(prev, pred)
        target[-7:] = problem.static_qpos[-7:] if prev is None else out[t - 1, -7:]
        sW = np.sqrt(W)
        q, accepted = solve_frame(pred.copy(), t, target, sW)
        if not accepted and not _in_box(q, lay):
            # the extrapolation carried a hinge past its bound (a knee straightening into
            # hyperextension) and no step was taken from there: every step is clipped back into the
            # box and costs more than the infeasible start, so the frame would keep it (and the
            # next frames its extrapolation). Solve it again from the prediction clipped into the box.
            start = pred.copy()
            start[lay.hinge_qpos] = np.clip(start[lay.hinge_qpos], lay.hinge_lo, lay.hinge_hi)
            q, _ = solve_frame(start, t, target, sW)
        out[t] = q
        if unseen_momentum is not None:
            seen = seen_projector(q, t)
        if use_stance:
            d.qpos[:] = q
            mujoco.mj_kinematics(m, d)
            anchor[:] = d.xpos[feet]
            planted[:] = foot_planted(d.xpos[feet], rest) & (True if still is None else still[min(t + 1, T - 1)])
    return _fill_unobserved(m, out, np.any(problem.kp_conf > 0, axis=1))


def seen_motion_projector(points: NDArray[np.float64], jac: NDArray[np.float64], observed: NDArray[np.bool_],
                          R: NDArray[np.float64], t: NDArray[np.float64], damping: float = 1e-6
                          ) -> NDArray[np.float64]:
    """``(n, n)`` projector of joint motion onto the part the camera sees at one pose.

    ``points`` ``(K, 3)`` m: the keypoints in the world; ``jac`` ``(K, 3, n)``: their Jacobians for the
    ``n`` dofs; ``observed`` ``(K,)``: the keypoints with confidence on that frame; ``R`` ``(3, 3)``,
    ``t`` ``(3,)``: world to camera. The image Jacobian ``J`` ``(2K, n)`` (normalised image coordinates,
    unobserved keypoints' rows zero) maps joint motion to image motion; ``J^T (J J^T + damping I)^-1 J``
    keeps the motion that moves the observed keypoints in the image and drops what moves them only
    along their camera rays (and what moves only unobserved ones)."""
    pc = points @ np.asarray(R, float).T + np.asarray(t, float)
    z = pc[:, 2]
    proj = np.zeros((len(pc), 2, 3))                       # d(x/z, y/z) / d(camera point)
    proj[:, 0, 0] = proj[:, 1, 1] = 1.0 / z
    proj[:, :, 2] = -pc[:, :2] / (z * z)[:, None]
    J = np.einsum("kij,jl,klv->kiv", proj, np.asarray(R, float), jac)
    J = (J * observed[:, None, None]).reshape(-1, jac.shape[-1])
    return J.T @ np.linalg.solve(J @ J.T + damping * np.eye(len(J)), J)


def _predict(model: mujoco.MjModel, q: NDArray[np.float64], b: int, a: int, momentum: float,
             object_dofs: NDArray[np.int_], root_lin: NDArray[np.int_],
             split: tuple[NDArray[np.float64], NDArray[np.int_], float] | None = None) -> NDArray[np.float64]:
    """Prediction ``(nq,)`` of the next frame to solve from the last two solved frames ``b < a`` of
    ``q`` ``(T, nq)``: one frame's step from ``a`` at their velocity per frame (tangent space; frames
    dropped between them are held, so their difference is ``a - b`` frames of motion), constant for
    the root translation and damped by ``momentum`` for the other dofs; the object does not move.
    ``split``: (projector ``(n, n)`` onto the seen motion of ``n`` dofs, those dofs, the damping of
    their unseen motion); their seen motion is damped by ``momentum``.
    Frames dropped since ``a`` are not extrapolated through: the frame's solve catches up."""
    v = np.empty(model.nv)
    mujoco.mj_differentiatePos(model, v, 1.0, q[b], q[a])
    if a - b > 1:
        v /= a - b
    v[object_dofs] = 0.0
    if split is not None:                    # the root translation is left at constant velocity
        P, dofs, unseen = split
        vs = v[dofs]
        seen = P @ vs
        v[dofs] = momentum * seen + unseen * (vs - seen)
    else:
        v *= momentum
        v[root_lin] /= momentum              # the root translation: constant-velocity prediction
    pred = q[a].copy()
    mujoco.mj_integratePos(model, pred, v, 1.0)
    return pred


def _in_box(q: NDArray[np.float64], layout: Layout) -> bool:
    """Whether every hinge of ``q`` ``(nq,)`` is inside its bounds."""
    qh = q[layout.hinge_qpos]
    return bool(np.all((qh >= layout.hinge_lo) & (qh <= layout.hinge_hi)))


def _fill_unobserved(model: mujoco.MjModel, q: NDArray[np.float64], observed: NDArray[np.bool_]
                     ) -> NDArray[np.float64]:
    """``q`` ``(T, nq)`` with frames without keypoints interpolated between their observed neighbours
    (tangent-space interpolation, ``mj_differentiatePos`` / ``mj_integratePos``); trailing ones held."""
    out = q.copy()
    obs = np.flatnonzero(observed)
    v = np.empty(model.nv)
    for a, b in zip(obs[:-1], obs[1:]):
        if b - a < 2:
            continue
        mujoco.mj_differentiatePos(model, v, 1.0, out[a], out[b])
        for t in range(a + 1, b):
            out[t] = out[a]
            mujoco.mj_integratePos(model, out[t], v, (t - a) / (b - a))
    return out


def _swing(a: NDArray[np.float64], b: NDArray[np.float64]) -> NDArray[np.float64]:
    """Smallest rotation matrix taking direction ``a`` to direction ``b`` (both ``(3,)``)."""
    a, b = a / np.linalg.norm(a), b / np.linalg.norm(b)
    v, c = np.cross(a, b), float(a @ b)
    if c < -1 + 1e-9:
        return np.eye(3)
    V = np.array([[0, -v[2], v[1]], [v[2], 0, -v[0]], [-v[1], v[0], 0]])
    return np.eye(3) + V + V @ V / (1 + c)


def object_path(problem: TrackProblem, qpos: NDArray[np.float64], labels: NDArray[np.uint8],
                tau_move: float = 0.05) -> NDArray[np.float64]:
    """``qpos`` with the object pose set from the labels ``(T, C)``.

    Where grasping groups (hands, forearms) are engaged, the object is placed so that its contact points best meet the engaged
    human contact points: translation by the mean offset, rotation by the smallest swing of the
    object-point spread onto the human-point spread (wrist rotations are not observed by body
    keypoints, so the rotation about that spread is kept). Elsewhere it stays where it was last.
    A resting object starts to move only once the pose the hands imply departs from it by more than
    ``tau_move`` (m; static friction: hands settling on a resting object do not drag it).
    """
    m, d, lay = problem.model, problem.data, problem.layout
    groups = problem.contact_groups
    out = np.array(qpos, copy=True)
    if not groups:
        return out
    a = int(lay.object_qpos[0])
    col = {g: i for i, g in enumerate(groups)}
    pose = problem.static_qpos[a:a + 7].copy()
    R = np.zeros(9)
    moving = False
    for t in range(len(out)):
        eng = [p for p, c in enumerate(problem.contacts) if labels[t, col[c.body]] and c.body in GRASP_BODIES]
        if not eng:
            moving = False
        if eng:
            d.qpos[:] = out[t]
            mujoco.mj_kinematics(m, d)
            xh = problem.human_contact_points(eng)
            mujoco.mju_quat2Mat(R, pose[3:])
            Ro = R.reshape(3, 3)
            xo = np.array([Ro @ problem.contacts[p].object_point for p in eng])   # about the origin
            if len(eng) >= 2 and np.linalg.norm(xh[-1] - xh[0]) > 1e-3 and np.linalg.norm(xo[-1] - xo[0]) > 1e-3:
                Ro = _swing(xo[-1] - xo[0], xh[-1] - xh[0]) @ Ro
            xo = np.array([Ro @ problem.contacts[p].object_point for p in eng])
            quat = np.zeros(4)
            mujoco.mju_mat2Quat(quat, Ro.ravel())
            new = np.concatenate([(xh - xo).mean(axis=0), quat])
            moving = moving or float(np.linalg.norm(new[:3] - pose[:3])) > tau_move
            if moving:
                pose = new
        out[t, a:a + 7] = pose
    return out
