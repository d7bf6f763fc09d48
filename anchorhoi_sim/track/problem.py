"""The tracking problem: variables, layout and tangent-space updates.

Variables are the scene's qpos per frame, ``(T, nq)`` (human root free joint, 63 hinges, object
free joint). Every update is an nv-dimensional increment per frame applied with
``mj_integratePos(qpos, dq, 1)``; free-joint rotations are therefore perturbed in their local
frame (MuJoCo's qvel convention), never by raw quaternion arithmetic. Stacked increments are
``(T, nv)``; a flat index is ``t * nv + dof``.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import mujoco
import numpy as np
from numpy.typing import NDArray

from anchorhoi_sim.model.object import OBJECT_BODY

if TYPE_CHECKING:
    from anchorhoi_sim.track.silhouette import ObjectMasks

#: Default weights of the objective (see :mod:`anchorhoi_sim.track.residuals` for units).
DEFAULT_WEIGHTS: dict[str, float] = {
    "keypoints": 1.0,        # 1 / px^2, times confidence
    "gmof_sigma": 100.0,     # px, Geman-McClure scale
    "contact": 1.0e6,        # 1 / m^2 (engaged frames only: a carried object follows its contacts)
    "penetration": 1.0e7,    # 1 / m^2
    "pen_margin": 0.0,       # m: residual max(0, margin - d)
    "self_margin": 0.0,      # m, self-collision pairs
    "accel": 1.0e4,          # 1 / (rad or m per frame^2)^2, human
    "accel_object": 1.0e5,   # same, object
    "velocity": 10.0,        # 1 / (rad or m per frame)^2, human
    "velocity_object": 1.0e6,  # object velocity on frames where it is released (stays where it was put)
    "velocity_object_engaged": 1.0e5,  # object velocity while a contact group holds it (smooth, no jitter)
    "prior": 1.0,            # 1 / rad^2, human hinges toward the static pose, every frame
    "prior_ends": 3.0,       # 1 / rad^2, the same for the wrist hinges (unseen by body keypoints)
    "static": 1.0e6,         # 1 / (rad or m)^2, frame 0 toward the static HOI
    "ground": 1.0e6,         # 1 / m^2: lowest foot (and each still foot) on the floor (robust, ``ground_sigma``)
    "ground_sigma": 0.05,    # m, Geman-McClure scale of the grounding residual
    "accel_root": 1.0e6,     # 1 / (m per frame^2)^2, human root translation (single-view depth)
    "object_support": 1.0e6,  # 1 / m^2: an object one hand drags stays on the floor
    "stance": 1.0e6,         # 1 / (m per frame)^2: a planted foot's ankle and toe joints stay put
    "stance_sigma": 0.01,    # m per frame, Geman-McClure scale of the stance residual (0.3 m/s at 30 fps)
    "foot_flat": 1.0e3,      # 1 / rad^2: a planted foot's sole flat on the floor (as in the rest stance)
    "foot_flat_sigma": 0.3,  # rad, Geman-McClure scale of the sole tilt (tiptoe costs a bounded amount)
    "drag_heading": 1.0e4,   # 1 / rad^2: an object one hand drags keeps its yaw relative to the heading
    "drag_heading_sigma": 0.5,  # rad, Geman-McClure scale of that yaw (a deliberate turn costs a bounded amount)
    "object_level": 1.0e4,   # 1 / sin^2: a moved object stays level (carried upright, rests on the face it stood on)
    "object_level_sigma": 0.25,  # Geman-McClure scale of that tilt's sine (tipped or put down on another face: bounded)
    "balance": 1.0e5,        # 1 / m^2: standing on both feet, the centre of mass stays over them
    "balance_sigma": 0.05,   # m, Geman-McClure scale of that distance (a real lean costs a bounded amount)
    "balance_radius": 0.07,  # m, free radius about the middle of the feet (half the support's)
    "held": 1.0e6,           # 1 / (m per frame)^2: an object held in both hands moves with the shoulders' midpoint
    "held_sigma": 0.01,      # m per frame, Geman-McClure scale of that (a lift or a put down: bounded)
    "mask": 10.0,            # 1 / px^2: the object's outline on its mask (frames with a mask)
    "mask_sigma": 5.0,       # px, Geman-McClure scale of the outline residual (occluding hands)
}


#: Joints whose rotation body keypoints do not observe (the wrist keypoint sits at the joint itself).
END_JOINTS = frozenset({"left_wrist", "right_wrist"})


@dataclass(frozen=True)
class ContactPair:
    """One anchor contact: a point on a human body and a point on the object that should coincide.

    Attributes:
        body: human body name (SMPL-X joint name); also the contact group.
        human_point: ``(3,)`` m in the human body frame.
        object_point: ``(3,)`` m in the object frame.
        engage_from: the first frame the pair may be engaged on (the frame the contact was found at:
            before it the region had not reached the object).
    """

    body: str
    human_point: NDArray[np.float64]
    object_point: NDArray[np.float64]
    engage_from: int = 0


@dataclass
class Layout:
    """Index bookkeeping of the scene model (all arrays are integer index arrays)."""

    nq: int
    nv: int
    object_body: int
    human_bodies: NDArray[np.int_]          # body ids of the human (1..)
    human_dofs: NDArray[np.int_]            # dof indices of the human (root + hinges)
    object_dofs: NDArray[np.int_]           # dof indices of the object free joint (6)
    hinge_dofs: NDArray[np.int_]            # dof index of every hinge
    hinge_qpos: NDArray[np.int_]            # qpos index of every hinge
    hinge_lo: NDArray[np.float64]           # rad
    hinge_hi: NDArray[np.float64]           # rad
    rot_dofs: list[NDArray[np.int_]]        # 3 dofs of each free-joint rotation
    linear_dofs: NDArray[np.int_]           # every other dof (differences are plain subtraction)
    object_qpos: NDArray[np.int_] = field(default_factory=lambda: np.zeros(0, int))  # object pos + quat (7)


def make_layout(model: mujoco.MjModel) -> Layout:
    """The :class:`Layout` of a scene model (human bodies = every body but world and the object)."""
    obj = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, OBJECT_BODY)
    if obj < 0:
        raise ValueError("scene has no body named 'object'")
    hinge_dofs, hinge_qpos, lo, hi, rot = [], [], [], [], []
    for j in range(model.njnt):
        adr = int(model.jnt_dofadr[j])
        if model.jnt_type[j] == mujoco.mjtJoint.mjJNT_FREE:
            rot.append(np.arange(adr + 3, adr + 6))
        elif model.jnt_type[j] == mujoco.mjtJoint.mjJNT_BALL:
            rot.append(np.arange(adr, adr + 3))
        elif model.jnt_type[j] == mujoco.mjtJoint.mjJNT_HINGE:
            hinge_dofs.append(adr)
            hinge_qpos.append(int(model.jnt_qposadr[j]))
            if model.jnt_limited[j]:
                lo.append(model.jnt_range[j, 0])
                hi.append(model.jnt_range[j, 1])
            else:
                lo.append(-np.inf)
                hi.append(np.inf)
    obj_dofs = np.flatnonzero(model.dof_bodyid == obj)
    rot_all = np.concatenate(rot) if rot else np.zeros(0, int)
    linear = np.setdiff1d(np.arange(model.nv), rot_all)
    obj_q = int(model.jnt_qposadr[int(model.body_jntadr[obj])])
    return Layout(model.nq, model.nv, obj, np.array([b for b in range(1, model.nbody) if b != obj]),
                  np.flatnonzero(model.dof_bodyid != obj), obj_dofs, np.array(hinge_dofs), np.array(hinge_qpos),
                  np.array(lo, float), np.array(hi, float), rot, linear, np.arange(obj_q, obj_q + 7))


@dataclass
class TrackProblem:
    """Everything the residuals need; built by :func:`anchorhoi_sim.track.run.build_problem`.

    Attributes:
        model: the scene ``MjModel``; data: one ``MjData`` reused frame by frame.
        static_qpos: ``(nq,)`` the static HOI (scene keyframe ``static``), frame 0's target.
        K, dist, R, t: OpenCV camera (``dist`` padded to 5: k1, k2, p1, p2, k3).
        site_ids: ``(K,)`` MuJoCo site ids of the keypoints; kp_xy ``(T, K, 2)`` px; kp_conf ``(T, K)``.
        contacts: anchor contact pairs; contact_weight ``(T, P)`` in [0, 1] (0 on released frames).
        weights: objective weights (defaults :data:`DEFAULT_WEIGHTS`).
        prior_qpos / prior_weight: optional per-frame prior targets and per-dof weights (the
            benchmark uses them as IK targets when scripting ground truth).
        pen_pairs: ``(G, 2)`` geom id pairs checked for penetration, with per-pair margins.
        ground_geoms / ground_weight: collision geoms whose lowest one should touch the floor (default:
            the ankle and foot geoms) and a per-frame weight in [0, 1] (0 where the feet are airborne);
            default all 1.
        object_support: ``(T,)`` in [0, 1]: 1 where fewer than two grasping groups hold the object, so
            it stays on its support (the floor); ``None`` = never.
        foot_ground: ``(T, 2)`` in [0, 1]: weight of an extra grounding row per foot (left, right),
            1 where the image shows that foot still; ``None`` = only the lowest-foot row.
        object_rest: ``(T-1,)`` in [0, 1] per frame interval: 1 where no contact holds the object (its
            velocity weight is then ``velocity_object``, else ``velocity_object_engaged``); default all 1.
        stance: ``(T-1, 2)`` in [0, 1]: the left / right foot is planted over [t, t+1] (its ankle and
            toe joints are pulled still); ``None`` = no stance rows.
        held: ``(T-1,)`` in [0, 1] per frame interval: 1 where two grasping groups hold the object on
            either end (carried, or pushed with both hands), so it moves with the shoulders
            (:mod:`~anchorhoi_sim.track.held`); ``None`` = no rows.
        object_masks / object_outline: per-frame object mask outlines and the object's convex hull
            vertices for the silhouette term (:mod:`~anchorhoi_sim.track.silhouette`); ``None`` = no term.
        drag_heading: ``(T,)`` rad: where one grasping group drags the object along the floor, its yaw
            relative to the pelvis heading, held from the grasp's first frame
            (:mod:`~anchorhoi_sim.track.heading`); NaN elsewhere; ``None`` = no rows.
        object_level: ``(T,)`` in [0, 1]: 1 where the object has been moved (held, or resting), so it
            stays as level as it stood at the static pose (:mod:`~anchorhoi_sim.track.level`);
            ``None`` = no rows.
        balance / balance_object: ``(T,)``: 1 where the person stands on both feet with nothing else
            bearing weight, so the centre of mass stays over the feet, and whether it includes the
            object's mass (held off the floor) (:mod:`~anchorhoi_sim.track.balance`); ``None`` = no rows.
        fixed: ``(T, nv)`` dofs the solver never moves (the object's static pose on the frames before it
            is first grasped: the human cannot push it by penetration or drag it by a support contact).
        first_frame: where frame 0 of this problem sits in the whole sequence (:meth:`frames`); the
            static rows hold the sequence's frame 0 only.
    """

    model: mujoco.MjModel
    data: mujoco.MjData
    layout: Layout
    static_qpos: NDArray[np.float64]
    K: NDArray[np.float64]
    dist: NDArray[np.float64]
    R: NDArray[np.float64]
    t: NDArray[np.float64]
    site_ids: NDArray[np.int_]
    kp_xy: NDArray[np.float64]
    kp_conf: NDArray[np.float64]
    contacts: list[ContactPair]
    contact_weight: NDArray[np.float64]
    pen_pairs: NDArray[np.int_]
    pen_margin: NDArray[np.float64]
    weights: dict[str, float] = field(default_factory=lambda: dict(DEFAULT_WEIGHTS))
    pen_kind: NDArray[np.int_] | None = None           # (G,) 0 human-object, 1 floor, 2 self
    prior_qpos: NDArray[np.float64] | None = None      # (T, nq) prior targets; default static_qpos
    prior_weight: NDArray[np.float64] | None = None    # (nv,) 1/unit^2 per dof; default lambda_p on hinges
    object_rest: NDArray[np.float64] | None = None     # (T-1,) 1 = object released over [t, t+1]; default 1
    ground_geoms: NDArray[np.int_] | None = None       # foot collision geoms of the grounding term
    ground_weight: NDArray[np.float64] | None = None   # (T,) in [0, 1] per frame (0 = airborne); default 1
    fixed: NDArray[np.bool_] | None = None             # (T, nv) dofs held at their starting value
    foot_ground: NDArray[np.float64] | None = None     # (T, 2) weight of each foot's own grounding row
    object_support: NDArray[np.float64] | None = None  # (T,) 1 where the object must rest on the floor
    stance: NDArray[np.float64] | None = None          # (T-1, 2) planted left/right foot per interval
    held: NDArray[np.float64] | None = None            # (T-1,) 1 = held in both hands over [t, t+1]
    object_masks: ObjectMasks | None = None            # per-frame object mask outlines (silhouette term)
    object_outline: NDArray[np.float64] | None = None  # (N, 3) m object-frame convex hull vertices
    drag_heading: NDArray[np.float64] | None = None    # (T,) rad relative yaw target of a dragged object
    object_level: NDArray[np.float64] | None = None    # (T,) 1 where a moved object stays level
    balance: NDArray[np.float64] | None = None         # (T,) 1 where standing on both feet (COM over them)
    balance_object: NDArray[np.bool_] | None = None    # (T,) the COM includes the (held, lifted) object
    first_frame: int = 0                                # index of frame 0 in the whole sequence (see frames)

    def first_frames(self, n: int) -> "TrackProblem":
        """The same problem restricted to frames ``0 .. n-1`` (own ``MjData``; per-frame arrays cut)."""
        return self.frames(0, n)

    def frames(self, lo: int, hi: int) -> "TrackProblem":
        """The same problem restricted to frames ``lo .. hi-1`` (own ``MjData``; per-frame arrays and
        per-interval arrays cut; ``first_frame`` += ``lo``, so only the sequence's own frame 0 is held
        to the static HOI)."""
        if not 0 <= lo < hi <= self.T:
            raise ValueError(f"frames [{lo}, {hi}) of a {self.T}-frame problem")

        def cut(a, k=0):
            return None if a is None else a[lo:hi - k]

        return dataclasses.replace(
            self, data=mujoco.MjData(self.model), kp_xy=cut(self.kp_xy), kp_conf=cut(self.kp_conf),
            contact_weight=cut(self.contact_weight), prior_qpos=cut(self.prior_qpos),
            object_rest=cut(self.object_rest, 1), ground_weight=cut(self.ground_weight),
            fixed=cut(self.fixed), stance=cut(self.stance, 1), held=cut(self.held, 1),
            foot_ground=cut(self.foot_ground),
            object_support=cut(self.object_support), drag_heading=cut(self.drag_heading),
            object_level=cut(self.object_level), balance=cut(self.balance),
            balance_object=cut(self.balance_object), weights=dict(self.weights),
            first_frame=self.first_frame + lo,
            object_masks=None if self.object_masks is None else dataclasses.replace(
                self.object_masks, polygons=self.object_masks.polygons[lo:hi]))

    def prior_targets(self) -> NDArray[np.float64]:
        """``(T, nq)`` per-frame prior targets (the static pose unless set)."""
        if self.prior_qpos is not None:
            return self.prior_qpos
        return np.broadcast_to(self.static_qpos, (self.T, len(self.static_qpos)))

    def prior_weights(self) -> NDArray[np.float64]:
        """``(nv,)`` prior weight per dof, unless set: ``weights['prior']`` on hinges,
        ``weights['prior_ends']`` on the wrist hinges (body keypoints do not see a hand turn about its
        joint: only contacts and penetration would move it), 0 elsewhere."""
        if self.prior_weight is not None:
            return self.prior_weight
        w = np.zeros(self.model.nv)
        w[self.layout.hinge_dofs] = self.weights["prior"]
        ends = [d for d in self.layout.hinge_dofs
                if self.model.joint(int(self.model.dof_jntid[d])).name.rsplit("_", 1)[0] in END_JOINTS]
        w[ends] = self.weights.get("prior_ends", self.weights["prior"])
        return w

    @property
    def keypoint_names(self) -> list[str]:
        """OpenPose keypoint names of ``site_ids`` (their ``kp_`` site names without the prefix)."""
        return [self.model.site(int(s)).name.removeprefix("kp_") for s in self.site_ids]

    @property
    def T(self) -> int:
        return int(self.kp_xy.shape[0])

    @property
    def nv(self) -> int:
        return int(self.model.nv)

    @property
    def contact_groups(self) -> tuple[str, ...]:
        """Contact groups (human body names) in first-seen order."""
        return tuple(dict.fromkeys(c.body for c in self.contacts))

    def static_object_direction(self, world: NDArray[np.float64]) -> NDArray[np.float64]:
        """``(3,)`` the object-frame direction that points along the world direction ``world`` ``(3,)``
        at the static pose."""
        R = np.zeros(9)
        mujoco.mju_quat2Mat(R, self.static_qpos[self.layout.object_qpos[3:7]])
        return R.reshape(3, 3).T @ np.asarray(world, dtype=float)

    def human_contact_points(self, pairs: Sequence[int] | NDArray[np.int_]) -> NDArray[np.float64]:
        """World positions ``(n, 3)`` m of the human points of contact ``pairs`` (indices into
        ``contacts``) in the current ``data`` (kinematics done)."""
        m, d = self.model, self.data
        out = np.empty((len(pairs), 3))
        for k, p in enumerate(pairs):
            c = self.contacts[p]
            b = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, c.body)
            out[k] = d.xpos[b] + d.xmat[b].reshape(3, 3) @ c.human_point
        return out


def integrate(model: mujoco.MjModel, qpos: NDArray[np.float64], dq: NDArray[np.float64]) -> NDArray[np.float64]:
    """``(T, nq)`` qpos advanced by per-frame tangent increments ``(T, nv)`` (``mj_integratePos``)."""
    out = np.array(qpos, dtype=float, copy=True)
    for t in range(len(out)):
        mujoco.mj_integratePos(model, out[t], np.ascontiguousarray(dq[t], dtype=float), 1.0)
    return out


def differentiate(model: mujoco.MjModel, qa: NDArray[np.float64], qb: NDArray[np.float64]) -> NDArray[np.float64]:
    """Tangent difference ``(nv,)`` ``v`` with ``integrate(qa, v) = qb`` (``mj_differentiatePos``, dt = 1)."""
    v = np.empty(model.nv)
    mujoco.mj_differentiatePos(model, v, 1.0, np.ascontiguousarray(qa, float), np.ascontiguousarray(qb, float))
    return v


def clamp_hinges(layout: Layout, qpos: NDArray[np.float64]) -> NDArray[np.float64]:
    """``qpos`` (``(T, nq)``) with hinge angles clipped to their ranges (box bounds)."""
    out = np.array(qpos, copy=True)
    out[:, layout.hinge_qpos] = np.clip(out[:, layout.hinge_qpos], layout.hinge_lo, layout.hinge_hi)
    return out


def normalize_quats(model: mujoco.MjModel, qpos: NDArray[np.float64]) -> NDArray[np.float64]:
    """``qpos`` with every quaternion normalised (``mj_normalizeQuat``)."""
    out = np.array(qpos, dtype=float, copy=True)
    for t in range(len(out)):
        mujoco.mj_normalizeQuat(model, out[t])
    return out
