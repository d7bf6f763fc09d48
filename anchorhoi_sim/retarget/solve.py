"""The retarget solve: frame after frame, a bounded Gauss-Newton / Levenberg-Marquardt least squares
over the robot's qpos (free root + hinges), the object held on its tracked trajectory.

Rows of frame ``t`` (``cost = 1/2 |r|^2``; weights in :class:`RetargetWeights`):

* ``position``: mapped body origin - its target (m); a hand holding the object (an engaged contact
  group) follows the human's unscaled position at ``held_position`` (the contact rows place it on
  the surface; a lighter row let the hand wander along the surface, away from where the human held
  it, and lose its grip on a chair's back);
* ``orientation``: ``log(R_target^T R_body)`` (rad), times the map's orientation weight;
* ``contact``: for each engaged contact group, the signed distance (``mj_geomDistance``) of the
  nearest pair of the hand's geoms (the mapped body and its descendants) and the object's hulls,
  minus :data:`CONTACT_GAP`; derivative ``n . (J2 - J1)`` at the two nearest points;
* ``penetration``: the tracker's penetration term (:mod:`anchorhoi_sim.track.terms.penetration`,
  rows ``sqrt(w) max(0, margin - d)``) over robot-object, robot-floor and robot self pairs;
* ``planted``: a planted foot's horizontal place - where it was on its plant's first frame; its
  height follows the human's at ``planted_height`` (above the mapped bodies' ``position``: a light
  row let the legs lift a planted foot to help the arms reach), except while a body other than a
  hand is on the object (seated: the seat carries the weight and the feet may hang); a foot lifted
  off a slide (:func:`~anchorhoi_sim.retarget.targets.shuffling`) holds its raised height at
  ``planted_height`` too;
* ``smooth``: ``q_t - q_{t-1}`` and ``accel``: ``q_t`` - its constant-velocity prediction from
  ``q_{t-1}``, ``q_{t-2}`` (tangent space, rad / m), and unmapped hinges towards 0 (``rest``).

Bounds: the hinge ranges, intersected with ``q_{t-1} +- v_max / fps`` (the joint velocity limits).
Dofs on a bound whose gradient points outward are frozen for the step (active set); trial points are
clipped into the box, steps to at most ``max_step`` per dof. A trial point's rows are evaluated
without their Jacobian (:meth:`Retargeter.rows` keeps the nearest points of its contact and
penetration pairs); the Jacobian is built for the points that are accepted (:meth:`Retargeter.jacobian`),
as about half the trials are rejected. Most rejected trials had pushed a geom into the object: the
penetration rows are hinges, off outside their margin, so the model did not see the pair. Pairs within
:data:`APPROACH` outside their margin are linearised with each accepted point, and a step that would
take them inside it is re-solved with their rows in its model (:func:`step_with_switching_rows`).

The first frame is solved from the robot's rest pose, first without the contact and penetration rows
(the pose that follows the human, near penetration-free as the human is), then with all rows. Every
later frame starts from the constant-velocity prediction and takes ``iterations`` iterations, more
(up to ``extra_factor`` times) while it penetrates deeper than :data:`VIOLATION`, a planted foot is
off its place by more than :data:`SLIP` or the cost still falls fast, and stops once an iteration
gains less than :data:`STALL` of its cost. A repair pass re-solves the frames still deeper than
:data:`VIOLATION`, bounded by the velocity limits towards both neighbours, from up to three starts
with the damping reset (:meth:`Retargeter.repair`); a frame that only slips is left (a planted foot
the reach pulls off its place: the starts did not mend one on the ten seed clips).

Why not the tracker's whole-sequence solver (:mod:`anchorhoi_sim.track.solver`): its problem layout
(:class:`~anchorhoi_sim.track.problem.TrackProblem`) is the human scene's (every non-object body is the
human; 63 hinges; labels, schedules and keypoint terms), and its bounds are fixed per dof, while joint
velocity limits bound each frame relative to its neighbour. Given the human's motion the retarget
separates into frames coupled only by smoothness and those velocity bounds, so a forward sweep (each
frame starting from, and bounded around, the previous one) solves it at hundreds of frames per
second; the penetration rows and the broad phase are the tracker's own.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import mujoco
import numpy as np
from numpy.typing import NDArray

from anchorhoi_sim.retarget.targets import Targets, collision_geoms, descendants, floor_geom
from anchorhoi_sim.track.terms.penetration import penetration

#: m: the gap an engaged hand keeps to the object's surface.
CONTACT_GAP = 0.002
#: m: margins of the penetration pairs (robot-object, robot-floor, self).
OBJECT_MARGIN = 0.003
FLOOR_MARGIN = 0.002
SELF_MARGIN = 0.002
#: m: a frame whose deepest penetration exceeds this (or whose cost still falls by 10 % per
#: iteration) gets up to ``extra_factor`` times the iterations.
VIOLATION = 0.005
#: m: how far a planted foot may be off its place before the frame counts as violating.
SLIP = 0.004
#: iterations of a violating frame in the repair pass, per start; how many starts; their damping.
REPAIR_ITERATIONS = 80
REPAIR_STARTS = 3
REPAIR_MU = 1e-4
#: m: pairs this far outside their margin are linearised with every accepted point; a step that
#: would take them inside it has their rows in its model (:func:`step_with_switching_rows`).
APPROACH = 0.005
ACTIVE_PASSES = 3
#: a violating frame stops once an iteration gains less than this fraction of its cost (after at
#: least ``min(iterations, STALL_AFTER)`` iterations).
STALL = 0.01
STALL_AFTER = 5


@dataclass(frozen=True)
class RetargetWeights:
    position: float = 1.0
    held_position: float = 1.0
    root_position: float = 4.0
    orientation: float = 0.1
    contact: float = 400.0
    penetration: float = 4000.0
    planted: float = 1000.0
    planted_height: float = 30.0
    smooth: float = 0.02
    accel: float = 0.0
    rest: float = 0.002
    first_iterations: int = 60
    iterations: int = 2
    ftol: float = 1e-3
    mu_min: float = 1e-3
    max_step: float = 0.1
    extra_factor: int = 15


@dataclass
class SolveStats:
    seconds: float = 0.0
    cpu_seconds: float = 0.0
    iterations: int = 0
    evaluations: int = 0
    repaired: int = 0
    frames: int = 0
    log: list = field(default_factory=list)


def _rotvec(R: NDArray[np.float64]) -> NDArray[np.float64]:
    """log map of a rotation matrix (3,)."""
    c = np.clip((np.trace(R) - 1.0) / 2.0, -1.0, 1.0)
    a = np.arccos(c)
    w = np.array([R[2, 1] - R[1, 2], R[0, 2] - R[2, 0], R[1, 0] - R[0, 1]])
    if a < 1e-6:
        return 0.5 * w
    if np.pi - a < 1e-4:
        # near pi: the axis from the symmetric part (sign from the antisymmetric part)
        v = np.sqrt(np.maximum(np.diag(R) + 1.0, 0.0) / 2.0)
        v = np.where(w >= 0, v, -v) if np.any(np.abs(w) > 1e-12) else v
        return a * v / max(np.linalg.norm(v), 1e-12)
    return a / (2 * np.sin(a)) * w


def _rotvecs(R: NDArray[np.float64]) -> NDArray[np.float64]:
    """log map of rotation matrices ``(n, 3, 3)`` -> ``(n, 3)``."""
    c = np.clip((np.einsum("nii->n", R) - 1.0) / 2.0, -1.0, 1.0)
    a = np.arccos(c)
    w = np.stack([R[:, 2, 1] - R[:, 1, 2], R[:, 0, 2] - R[:, 2, 0], R[:, 1, 0] - R[:, 0, 1]], axis=1)
    s = np.sin(a)
    f = np.where(a < 1e-6, 0.5, a / (2 * np.where(s < 1e-9, 1.0, s)))
    out = f[:, None] * w
    near_pi = np.pi - a < 1e-4
    for i in np.flatnonzero(near_pi):
        out[i] = _rotvec(R[i])
    return out


def _left_jacobian_inv(phi: NDArray[np.float64]) -> NDArray[np.float64]:
    """Inverse left Jacobians of SO(3) at rotation vectors ``phi`` ``(n, 3)`` -> ``(n, 3, 3)``."""
    n = len(phi)
    th = np.linalg.norm(phi, axis=1)
    K = np.zeros((n, 3, 3))
    K[:, 0, 1], K[:, 0, 2], K[:, 1, 2] = -phi[:, 2], phi[:, 1], -phi[:, 0]
    K[:, 1, 0], K[:, 2, 0], K[:, 2, 1] = phi[:, 2], -phi[:, 1], phi[:, 0]
    small = th < 1e-4
    ths = np.where(small, 1.0, th)
    c = np.where(small, 1.0 / 12.0, 1.0 / ths ** 2 - (1 + np.cos(ths)) / (2 * ths * np.sin(np.minimum(ths, np.pi - 1e-6))))
    return np.eye(3)[None] - 0.5 * K + c[:, None, None] * (K @ K)


def step_with_switching_rows(A: NDArray[np.float64], b: NDArray[np.float64], Jn: NDArray[np.float64] | None,
                             rn: NDArray[np.float64] | None, passes: int | None = None) -> NDArray[np.float64]:
    """The damped Gauss-Newton step ``A x = b`` ``(n, n)``, ``(n,)``, with the hinge rows
    ``max(0, rn + Jn x)`` (``(k,)``, ``(k, n)``: penetration rows now off, their pairs just outside
    the margin) that the step would switch on added to the model, up to ``passes`` (default
    :data:`ACTIVE_PASSES`) times: a step that ignored them went into the object and was rejected."""
    x = np.linalg.solve(A, b)
    passes = ACTIVE_PASSES if passes is None else passes
    if Jn is None or not len(Jn):
        return x
    on = np.zeros(len(rn), bool)
    for _ in range(passes):
        new = (rn + Jn @ x > 0) & ~on
        if not new.any():
            break
        on |= new
        Ja = Jn[on]
        x = np.linalg.solve(A + Ja.T @ Ja, b - Ja.T @ rn[on])
    return x


def sphere_box_gap(model: mujoco.MjModel, data: mujoco.MjData, a: NDArray[np.int_], b: NDArray[np.int_]
                   ) -> NDArray[np.float64]:
    """Lower bounds ``(n,)`` of the distances of geoms ``a`` to geoms ``b``: the distance of ``a``'s
    bounding sphere to ``b``'s bounding box (``geom_aabb``, in ``b``'s frame)."""
    Rb = data.geom_xmat[b].reshape(-1, 3, 3)
    local = np.einsum("nji,nj->ni", Rb, data.geom_xpos[a] - data.geom_xpos[b]) - model.geom_aabb[b, :3]
    out = np.maximum(np.abs(local) - model.geom_aabb[b, 3:], 0.0)
    return np.sqrt(np.einsum("ni,ni->n", out, out)) - model.geom_rbound[a]


def _path_length(model: mujoco.MjModel, a: int, b: int) -> int:
    """Number of tree edges between bodies ``a`` and ``b``."""
    up = {}
    x, k = a, 0
    while True:
        up[x] = k
        if x == 0:
            break
        x, k = int(model.body_parentid[x]), k + 1
    x, k = b, 0
    while x not in up:
        x, k = int(model.body_parentid[x]), k + 1
    return k + up[x]


def self_pairs(model: mujoco.MjModel, geoms: list[int], rest: mujoco.MjData, hands: list[set[int]],
               hops: int = 3) -> list[tuple[int, int]]:
    """Robot self pairs: geoms of bodies more than ``hops`` tree edges apart, not both in one hand
    (fingers), at least 1 cm apart at rest (shapes that touch by design are not penetration)."""
    out, fromto = [], np.zeros(6)
    for i, a in enumerate(geoms):
        ba = int(model.geom_bodyid[a])
        for b in geoms[i + 1:]:
            bb = int(model.geom_bodyid[b])
            if ba == bb or _path_length(model, ba, bb) <= hops or any(ba in h and bb in h for h in hands):
                continue
            if mujoco.mj_geomDistance(model, rest, a, b, 0.05, fromto) < 0.01:
                continue
            out.append((a, b))
    return out


class Retargeter:
    """The frame problem of one robot scene and its targets (module docstring)."""

    def __init__(self, model: mujoco.MjModel, targets: Targets, robot_bodies: set[int], object_body: int,
                 lo: NDArray[np.float64], hi: NDArray[np.float64], vmax: NDArray[np.float64],
                 hinge_qpos: NDArray[np.int_], hinge_dofs: NDArray[np.int_], rest: mujoco.MjData,
                 object_qpos: NDArray[np.float64], fps: float, weights: RetargetWeights | None = None) -> None:
        self.model, self.tg, self.w = model, targets, weights or RetargetWeights()
        self.data = mujoco.MjData(model)
        self.nv = model.nv - 6                       # robot dofs (the object's free joint comes last)
        self.lo, self.hi, self.vmax, self.fps = lo, hi, vmax, fps
        self.hq, self.hd = hinge_qpos, hinge_dofs
        self.object_qpos = object_qpos
        self.object_body = object_body
        obj_geoms = [g for g in range(model.ngeom) if model.geom_bodyid[g] == object_body
                     and model.geom(g).name.startswith("object_hull")]
        self.obj_geoms = obj_geoms
        robot_geoms = collision_geoms(model, robot_bodies)
        floor = floor_geom(model)
        pairs = [(a, b) for a in robot_geoms for b in obj_geoms] + [(floor, a) for a in robot_geoms]
        kind = [0] * (len(robot_geoms) * len(obj_geoms)) + [1] * len(robot_geoms)
        margin = [OBJECT_MARGIN] * (len(robot_geoms) * len(obj_geoms)) + [FLOOR_MARGIN] * len(robot_geoms)
        hands = [descendants(model, int(b)) for b in targets.hand_bodies]
        sp = self_pairs(model, robot_geoms, rest, hands)
        pairs += sp
        kind += [2] * len(sp)
        margin += [SELF_MARGIN] * len(sp)
        self.pen = penetration(self.w.penetration, np.array(pairs, int).reshape(-1, 2), np.array(margin), np.array(kind),
                               model)
        self.pen_kind = np.asarray(kind, int)
        self.hand_geoms = {}
        for b in set(int(x) for x in targets.contact_body if x >= 0):
            gs = collision_geoms(model, descendants(model, b)) or [g for g in range(model.ngeom)
                                                                 if model.geom_bodyid[g] in descendants(model, b)]
            self.hand_geoms[b] = gs
        self.hand_pairs = {}
        for b, gs in self.hand_geoms.items():
            a = np.repeat(np.array(gs, int), len(obj_geoms))
            o = np.tile(np.array(obj_geoms, int), len(gs))
            self.hand_pairs[b] = (a, o)
        # unmapped hinges: those no mapped body's position depends on (the fingers beyond the hands)
        chain = set()
        for b in targets.bodies:
            x = int(b)
            while x > 0:
                chain.add(x)
                x = int(model.body_parentid[x])
        self.rest_dofs = np.array([d for d in hinge_dofs if int(model.dof_bodyid[d]) not in chain], int)
        self.rest_qpos = hinge_qpos[np.searchsorted(hinge_dofs, self.rest_dofs)] if len(self.rest_dofs) else self.rest_dofs
        self.body_ids = np.array(targets.bodies, int)
        M = len(self.body_ids)
        self.Jb = np.zeros((6 * M, model.nv))
        self.wp = np.full((M, 3), self.w.position)
        self.wp[0] = self.w.root_position
        self.wr = self.w.orientation * np.asarray(targets.ori_weight, float)
        self.foot_slots = [(int(k), int(b)) for k, b in enumerate(self.body_ids) if int(b) in targets.planted]
        self.mu = 1e-4
        self.evaluations = 0
        self.q_pred = None                            # constant-velocity prediction of the frame
        self.physical = True                          # False: the kinematic rows only (the first frame's start)
        self.jacp = np.zeros((3, model.nv))
        self.foot_anchor: dict[int, tuple[NDArray, NDArray]] = {}

    # ----------------------------------------------------------------------------------------------
    def _kin(self, q: NDArray[np.float64]) -> None:
        d = self.data
        d.qpos[:] = q
        mujoco.mj_kinematics(self.model, d)

    def _body_block(self, t: int) -> tuple[NDArray, tuple]:
        """Position and orientation rows of every mapped body at frame ``t`` (kinematics done), and
        what :meth:`_body_jacobian` needs: the orientation errors' log vectors and the row weights."""
        d, tg, w = self.data, self.tg, self.w
        ids = self.body_ids
        pos, R = tg.pos[t].copy(), tg.rot[t]
        wp = self.wp.copy()                                   # (M, 3)
        if tg.held is not None:                               # a holding body: the contact rows place it
            wp[tg.held[t]] = w.held_position
        for k, b in self.foot_slots:                          # a planted foot holds its place on the
            if tg.planted[b][t] and b in self.foot_anchor:    # floor and its height over it
                pos[k, :2] = self.foot_anchor[b][0][:2]
                wp[k, :2] = w.planted
                if tg.seated is None or not tg.seated[t]:     # seated, the seat carries the weight
                    wp[k, 2] = w.planted_height
                self.slip = max(self.slip, float(np.linalg.norm(d.xpos[b][:2] - pos[k, :2])))
        for k, b in self.foot_slots:                          # a foot lifted off a slide: as firmly
            if tg.lifted and b in tg.lifted and tg.lifted[b][t]:  # as a planted one's height
                wp[k, 2] = w.planted_height
        Rb = d.xmat[ids].reshape(-1, 3, 3)
        E = Rb @ R.transpose(0, 2, 1)
        sp, sr = np.sqrt(wp), np.sqrt(self.wr)
        rp = (d.xpos[ids] - pos) * sp
        phi = _rotvecs(E)
        rr = phi * sr[:, None]
        r = np.concatenate([rp, rr], axis=1).ravel()
        sw = np.concatenate([sp, np.repeat(sr[:, None], 3, 1)], axis=1).ravel()[:, None]
        return r, (phi, sw)

    def _body_jacobian(self, phi: NDArray[np.float64], sw: NDArray[np.float64]) -> NDArray[np.float64]:
        """``(6 M, nv_robot)``: the Jacobian of :meth:`_body_block`'s rows (``mj_comPos`` done)."""
        m, d, ids, Jb = self.model, self.data, self.body_ids, self.Jb
        for k, b in enumerate(ids):
            mujoco.mj_jacBody(m, d, Jb[6 * k:6 * k + 3], Jb[6 * k + 3:6 * k + 6], int(b))
        Jr = Jb.reshape(len(ids), 6, -1)[:, 3:, :self.nv]
        Jrot = np.einsum("mij,mjv->miv", _left_jacobian_inv(phi), Jr)   # d log(E) = Jl^-1(phi) omega
        out = Jb[:, :self.nv].reshape(len(ids), 6, -1).copy()
        out[:, 3:] = Jrot
        return out.reshape(6 * len(ids), -1) * sw

    def _contact_gap(self, body: int) -> tuple[float, int, int, NDArray[np.float64]]:
        """The nearest (hand geom, object hull) pair of ``body``'s hand: distance, geoms, fromto.
        Pairs are tried in order of their bounding spheres' gap, which bounds their distance below."""
        m, d = self.model, self.data
        a, b = self.hand_pairs[body]
        lower = sphere_box_gap(m, d, a, b)
        best, fromto, ft = np.inf, np.zeros(6), np.zeros(6)
        ga = gb = -1
        for k in np.argsort(lower):
            if lower[k] > best:
                break
            dist = mujoco.mj_geomDistance(m, d, int(a[k]), int(b[k]), 1.0, fromto)
            if dist < best:
                best, ga, gb, ft = dist, int(a[k]), int(b[k]), fromto.copy()
        return best, ga, gb, ft

    def rows(self, t: int, q: NDArray[np.float64], q_prev: NDArray[np.float64] | None
             ) -> tuple[NDArray, float, dict]:
        """Frame ``t``'s rows at ``q`` (module docstring): ``r``, cost and measures; ``meas["lin"]``
        holds what :meth:`jacobian` needs, in ``self.data``, until the next call."""
        m, d, tg, w, nv = self.model, self.data, self.tg, self.w, self.nv
        self.evaluations += 1
        self.slip = 0.0
        self._kin(q)
        r0, body_lin = self._body_block(t)
        rs: list = [r0]
        gaps, contacts = [], []
        sc = np.sqrt(w.contact)
        for c in np.flatnonzero(tg.engaged[t]) if self.physical else ():
            dist, ga, gb, ft = self._contact_gap(int(tg.contact_body[c]))
            gaps.append(dist)
            contacts.append((ga, gb, ft, dist))
            rs.append(np.array([sc * (dist - CONTACT_GAP)]))
        near = self.pen.sphere_near(m, d) if self.physical else []
        if near:                            # robot-object candidates: a tighter bound (sphere to hull box)
            k = np.asarray(near)
            obj = self.pen_kind[k] == 0
            if obj.any():
                lb = sphere_box_gap(m, d, self.pen.pairs[k[obj], 0], self.pen.pairs[k[obj], 1])
                keep = np.ones(len(k), bool)
                keep[np.flatnonzero(obj)] = lb < self.pen.margin[k[obj]] + 0.01
                near = k[keep].tolist()
        points: list = []
        close: list = []
        pr, _, depth = self.pen.rows(m, d, near, False, points, (close, APPROACH) if APPROACH > 0 else None)
        if len(pr):
            rs.append(pr)
        # one-row-per-dof terms, kept apart: their J^T J is diagonal (weights dw, residuals rd)
        dw, rd = np.zeros(nv), np.zeros(nv)
        if q_prev is not None and w.smooth > 0:
            dq = np.zeros(m.nv)
            mujoco.mj_differentiatePos(m, dq, 1.0, q_prev, q)
            dw += w.smooth
            rd += np.sqrt(w.smooth) * dq[:nv]
        if self.q_pred is not None and w.accel > 0:   # deviation from the constant-velocity prediction
            da = np.zeros(m.nv)
            mujoco.mj_differentiatePos(m, da, 1.0, self.q_pred, q)
            ra = np.sqrt(w.accel) * da[:nv]
            dw += w.accel
            g_acc = np.sqrt(w.accel) * ra
        else:
            ra = np.zeros(0)
            g_acc = 0.0
        extra = 0.5 * float(rd @ rd) + 0.5 * float(ra @ ra)
        g_rest = np.zeros(nv)
        if len(self.rest_dofs):
            qa = q[self.rest_qpos]
            rest_r = np.sqrt(w.rest) * qa
            extra += 0.5 * float(rest_r @ rest_r)
            # both terms on a dof: weights add, the gradient is sum(sqrt(w_k) r_k)
            g_rest[self.rest_dofs] = np.sqrt(w.rest) * rest_r
            dw[self.rest_dofs] += w.rest
        r = np.concatenate([np.ravel(x) for x in rs])
        # deepest penetration of any pair (m; the rows are sqrt(w) (margin - d), margins >= FLOOR_MARGIN)
        deepest = float(pr.max()) / np.sqrt(w.penetration) - FLOOR_MARGIN if len(pr) else 0.0
        diag = (dw, (np.sqrt(w.smooth) * rd if q_prev is not None else 0.0) + g_rest + g_acc)
        return r, 0.5 * float(r @ r) + extra, {"gaps": gaps, "depth": depth, "deepest": deepest, "diag": diag,
                                               "slip": self.slip, "lin": (body_lin, contacts, points, close)}

    def jacobian(self, meas: dict) -> tuple[NDArray[np.float64], tuple[NDArray, NDArray] | None]:
        """``(m, nv_robot)``: the Jacobian of the rows the last :meth:`rows` call returned (its
        ``meas``; ``self.data`` still holds its kinematics), and the rows a step from there may
        switch on (``Jn`` ``(k, nv_robot)``, ``rn`` ``(k,)``, :func:`step_with_switching_rows`; None: none)."""
        m, d, nv = self.model, self.data, self.nv
        mujoco.mj_comPos(m, d)                    # mj_jac* read what it fills
        (phi, sw), contacts, points, close = meas["lin"]
        Js = [self._body_jacobian(phi, sw)]
        sc = np.sqrt(self.w.contact)
        for ga, gb, ft, dist in contacts:         # the object is held on its trajectory: its dofs are not solved
            row = self.pen.distance_gradient(m, d, ga, gb, ft, dist, self.jacp, self.object_body)
            Js.append(sc * row[None, :nv])
        if points:
            Js.append(self.pen.jacobian(m, d, points, self.object_body)[:, :nv])
        switching = None
        if close:
            switching = (self.pen.jacobian(m, d, close, self.object_body)[:, :nv],
                         np.sqrt(self.w.penetration) * np.array([mk - dist for *_, dist, mk in close]))
        return np.vstack(Js), switching

    @staticmethod
    def violates(meas: dict) -> bool:
        """Whether a frame's measures break the hard targets: penetration deeper than :data:`VIOLATION`,
        or a planted foot off its place by more than :data:`SLIP` (a contact gap the robot's reach
        cannot close is left to the contact rows)."""
        return meas["deepest"] > VIOLATION or meas["slip"] > SLIP

    def bounds(self, q_prev: NDArray[np.float64] | None) -> tuple[NDArray, NDArray]:
        lo, hi = self.lo.copy(), self.hi.copy()
        if q_prev is not None:
            step = self.vmax / self.fps
            lo = np.maximum(lo, q_prev[self.hq] - step)
            hi = np.minimum(hi, q_prev[self.hq] + step)
        return lo, hi

    def solve_frame(self, t: int, q0: NDArray[np.float64], q_prev: NDArray[np.float64] | None, iterations: int,
                    box: tuple[NDArray, NDArray] | None = None) -> tuple[NDArray[np.float64], int, dict]:
        m, nv = self.model, self.nv
        lo, hi = self.bounds(q_prev) if box is None else box
        q = q0.copy()
        q[self.hq] = np.clip(q[self.hq], lo, hi)
        r, cost, meas = self.rows(t, q, q_prev)
        J, switching = self.jacobian(meas)
        mu = self.mu
        it = 0
        dq_full = np.zeros(m.nv)
        limit = iterations if t == 0 or box is not None else iterations * self.w.extra_factor
        for it in range(1, limit + 1):
            dw, dg = meas["diag"]
            # dofs no row but the one-per-dof ones moves (fingers away from everything) decouple:
            # their block of H is diagonal, solved apart from the coupled system
            coupled = np.any(J != 0.0, axis=0)
            g = J.T @ r + dg
            qh = q[self.hq]
            gh = g[self.hd]
            frozen = np.zeros(nv, bool)
            frozen[self.hd] = ((qh <= lo + 1e-10) & (gh > 0)) | ((qh >= hi - 1e-10) & (gh < 0))
            cf = np.flatnonzero(coupled & ~frozen)
            df = np.flatnonzero(~coupled & ~frozen)
            Jc = J[:, cf]
            Hf = Jc.T @ Jc
            Jn, rn = (None, None) if switching is None else (switching[0][:, cf], switching[1])
            Hf[np.diag_indices(len(cf))] += dw[cf]
            diag = np.maximum(np.diag(Hf), 1e-6)
            ddiag = np.maximum(dw[df], 1e-6)
            accepted = False
            while mu < 1e8:
                try:
                    step = step_with_switching_rows(Hf + mu * np.diag(diag), -g[cf], Jn, rn)
                except np.linalg.LinAlgError:
                    mu *= 10
                    continue
                cap = self.w.max_step if t else 1.0
                dq_full[:] = 0.0
                dq_full[cf] = np.clip(step, -cap, cap)      # trust region per dof (rad or m)
                dq_full[df] = np.clip(-g[df] / (dw[df] + mu * ddiag), -cap, cap)
                q_new = q.copy()
                mujoco.mj_integratePos(m, q_new, dq_full, 1.0)
                q_new[self.hq] = np.clip(q_new[self.hq], lo, hi)
                r_new, c_new, meas_new = self.rows(t, q_new, q_prev)
                if c_new < cost:
                    rel = (cost - c_new) / max(cost, 1e-300)
                    mu = max(mu / 3.0, self.w.mu_min)
                    q, r, cost, meas = q_new, r_new, c_new, meas_new
                    J, switching = self.jacobian(meas)
                    accepted = True
                    break
                mu *= 4.0
            violated = self.violates(meas)
            # past the base iterations, a frame goes on while it violates or still gains 10 % per step
            if not accepted or (rel < (self.w.ftol if t else 1e-4) or it >= iterations and rel < 0.1) and not violated:
                break
            # a violation the iterations no longer mend (a planted foot the reach pulls off its place)
            if violated and STALL and it >= min(iterations, STALL_AFTER) and rel < STALL:
                break
        self.mu = min(max(mu, self.w.mu_min), 1e-1)
        return q, it, {**meas, "cost": cost}

    def repair(self, Q: NDArray[np.float64], anchors: list[dict], metas: list[dict], stats: SolveStats) -> int:
        """Re-solve the frames the sweep left penetrating deeper than :data:`VIOLATION` with more iterations, bounded
        by the velocity limits to both neighbours, from :data:`REPAIR_STARTS` starts (the frame's pose,
        the previous frame's, the neighbours' midpoint; on frame 0, which the sweep solves from the
        robot's rest pose, its pose and the next frame's), each with the damping reset to
        :data:`REPAIR_MU`: the sweep carries its damping from frame to frame, and a frame that arrives
        with the damping at its cap creeps instead of leaving a hull. The best
        result (no violation first, then the lower cost) replaces the frame if it is better.
        Returns the number of frames improved."""
        T, fixed = len(Q), 0
        for t in range(T):
            if metas[t]["deepest"] <= VIOLATION:        # a slip alone: the starts did not mend it
                continue
            self.foot_anchor = dict(anchors[t])
            prev = np.concatenate([Q[t - 1][:-7], self.object_qpos[t]]) if t > 0 else None
            lo, hi = self.bounds(prev)
            if t + 1 < T:
                lo2, hi2 = self.bounds(Q[t + 1])
                lo, hi = np.maximum(lo, lo2), np.minimum(hi, hi2)
            if np.any(lo > hi):
                continue
            best = (self.violates(metas[t]), metas[t]["cost"])
            for q0 in self._repair_starts(Q, t)[:REPAIR_STARTS]:
                self.mu = REPAIR_MU
                q, it, meas = self.solve_frame(t, q0, prev, REPAIR_ITERATIONS, box=(lo, hi))
                stats.iterations += it
                key = (self.violates(meas), meas["cost"])
                if key < best:
                    best = key
                    Q[t], metas[t] = q, meas
                    stats.log[t].update({"repaired": True, "cost": meas["cost"],
                                         "gaps": [float(x) for x in meas["gaps"]],
                                         "object_depth": float(meas["depth"]), "deepest": float(meas["deepest"])})
                if not key[0]:
                    break
            fixed += bool(stats.log[t].get("repaired"))
        return fixed

    def _repair_starts(self, Q: NDArray[np.float64], t: int) -> list[NDArray[np.float64]]:
        """Starts of frame ``t``'s repair: its pose, the previous frame's, the neighbours' midpoint (frame 0:
        its pose and the next frame's)."""
        if t == 0:
            starts = [Q[0].copy()] + ([Q[1].copy()] if len(Q) > 1 else [])
        else:
            starts = [Q[t].copy(), Q[t - 1].copy()]
        if 0 < t and t + 1 < len(Q):
            mid = Q[t - 1].copy()
            dq = np.zeros(self.model.nv)
            mujoco.mj_differentiatePos(self.model, dq, 1.0, Q[t - 1], Q[t + 1])
            mujoco.mj_integratePos(self.model, mid, dq, 0.5)
            starts.append(mid)
        for q in starts:
            q[-7:] = self.object_qpos[t]
        return starts

    def solve(self, q_init: NDArray[np.float64], progress=None) -> tuple[NDArray[np.float64], SolveStats]:
        """All frames; ``q_init`` ``(nq,)`` the first frame's start. Returns ``(T, nq)`` qpos."""
        T = len(self.tg.pos)
        Q = np.empty((T, self.model.nq))
        stats = SolveStats(frames=T)
        t0, c0 = time.perf_counter(), time.process_time()
        q = q_init.copy()
        q_prev = None
        q_prev2 = None
        anchors: list[dict] = []
        metas: list[dict] = []
        for t in range(T):
            q[-7:] = self.object_qpos[t]
            if q_prev is not None:
                q0 = q_prev.copy()
                if q_prev2 is not None:             # constant-velocity prediction
                    dq = np.zeros(self.model.nv)
                    mujoco.mj_differentiatePos(self.model, dq, 1.0, q_prev2, q_prev)
                    mujoco.mj_integratePos(self.model, q0, dq, 1.0)
                q0[-7:] = self.object_qpos[t]
                self.q_pred = q0.copy() if q_prev2 is not None else None
            else:
                q0 = q
            prev = None if q_prev is None else np.concatenate([q_prev[:-7], self.object_qpos[t]])
            for k, b in self.foot_slots:                 # a lifted foot lets go of its anchor; a foot
                mask = self.tg.planted[b]                # set down stays where it was horizontally
                if not mask[t]:
                    self.foot_anchor.pop(b, None)
                elif b not in self.foot_anchor and q_prev is not None:
                    self._kin(q_prev)
                    p = np.array([*self.data.xpos[b][:2], self.tg.pos[t, k, 2]])
                    self.foot_anchor[b] = (p, self.tg.rot[t, k].copy())
            if t == 0:      # first the pose that follows the human (near penetration-free, as the human
                self.physical = False                       # is), then contacts and penetration from there
                q0, it0, _ = self.solve_frame(t, q0, prev, self.w.first_iterations)
                self.physical = True
                stats.iterations += it0
            q, it, meas = self.solve_frame(t, q0, prev, self.w.first_iterations if t == 0 else self.w.iterations)
            # feet: a plant's first frame fixes the pose the foot holds while planted
            for b, mask in self.tg.planted.items():
                if mask[t] and b not in self.foot_anchor:
                    self._kin(q)
                    self.foot_anchor[b] = (self.data.xpos[b].copy(), self.data.xmat[b].reshape(3, 3).copy())
            anchors.append(dict(self.foot_anchor))
            metas.append(meas)
            Q[t] = q
            stats.iterations += it
            stats.log.append({"frame": t, "iterations": it, "cost": meas["cost"], "gaps": [float(x) for x in meas["gaps"]],
                              "object_depth": float(meas["depth"]), "deepest": float(meas["deepest"])})
            q_prev2, q_prev = q_prev, q.copy()
            if progress is not None:
                progress.update(1)
        stats.repaired = self.repair(Q, anchors, metas, stats)
        stats.seconds = time.perf_counter() - t0
        stats.cpu_seconds = time.process_time() - c0
        stats.evaluations = self.evaluations
        return Q, stats
