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

from anchorhoi_sim.keypoints.mapping import Blend, keypoint_blends
from anchorhoi_sim.model.object import OBJECT_BODY
from anchorhoi_sim.track.settings import TrackSettings

if TYPE_CHECKING:
    from anchorhoi_sim.track.silhouette import ObjectMasks

#: Field metadata of :class:`TrackProblem`: per-frame arrays ``(T, ...)`` and per-interval arrays
#: ``(T-1, ...)``, which :meth:`TrackProblem.frames` cuts.
PER_FRAME = {"per": "frame"}
PER_INTERVAL = {"per": "interval"}

#: Joints whose rotation body keypoints do not observe (the wrist keypoint sits at the joint itself).
END_JOINTS = frozenset({"left_wrist", "right_wrist"})
#: The spine's axial (twist) hinges, about each body's local z (the rest frame's up).
TWIST_JOINTS = frozenset({"spine1_z", "spine2_z", "spine3_z"})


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
        settings: the objective's weights and scales, the label thresholds and the solver's stopping
            rules (:class:`~anchorhoi_sim.track.settings.TrackSettings`).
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
            (:mod:`~anchorhoi_sim.track.terms.held`); ``None`` = no rows.
        object_masks / object_outline / object_surface: per-frame object masks, the object's convex hull
            vertices and points on its surface for the silhouette term
            (:mod:`~anchorhoi_sim.track.silhouette`); ``None`` = no term (no surface rows).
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
    kp_xy: NDArray[np.float64] = field(metadata=PER_FRAME)
    kp_conf: NDArray[np.float64] = field(metadata=PER_FRAME)
    contacts: list[ContactPair]
    contact_weight: NDArray[np.float64] = field(metadata=PER_FRAME)
    pen_pairs: NDArray[np.int_]
    pen_margin: NDArray[np.float64]
    settings: TrackSettings = field(default_factory=TrackSettings)
    pen_kind: NDArray[np.int_] | None = None           # (G,) 0 human-object, 1 floor, 2 self
    prior_qpos: NDArray[np.float64] | None = field(default=None, metadata=PER_FRAME)     # (T, nq)
    prior_weight: NDArray[np.float64] | None = None    # (nv,) 1/unit^2 per dof; default lambda_p on hinges
    object_rest: NDArray[np.float64] | None = field(default=None, metadata=PER_INTERVAL)  # (T-1,)
    ground_geoms: NDArray[np.int_] | None = None       # foot collision geoms of the grounding term
    ground_weight: NDArray[np.float64] | None = field(default=None, metadata=PER_FRAME)  # (T,)
    fixed: NDArray[np.bool_] | None = field(default=None, metadata=PER_FRAME)            # (T, nv)
    foot_ground: NDArray[np.float64] | None = field(default=None, metadata=PER_FRAME)    # (T, 2)
    object_support: NDArray[np.float64] | None = field(default=None, metadata=PER_FRAME)  # (T,)
    stance: NDArray[np.float64] | None = field(default=None, metadata=PER_INTERVAL)      # (T-1, 2)
    held: NDArray[np.float64] | None = field(default=None, metadata=PER_INTERVAL)        # (T-1,)
    object_masks: ObjectMasks | None = None            # per-frame object mask outlines (silhouette term)
    object_outline: NDArray[np.float64] | None = None  # (N, 3) m object-frame convex hull vertices
    object_surface: NDArray[np.float64] | None = None  # (S, 3) m object-frame points on its surface
    drag_heading: NDArray[np.float64] | None = field(default=None, metadata=PER_FRAME)   # (T,) rad
    object_level: NDArray[np.float64] | None = field(default=None, metadata=PER_FRAME)   # (T,)
    balance: NDArray[np.float64] | None = field(default=None, metadata=PER_FRAME)        # (T,)
    balance_object: NDArray[np.bool_] | None = field(default=None, metadata=PER_FRAME)   # (T,)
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
        cut = {}
        for f in dataclasses.fields(self):
            value, per = getattr(self, f.name), f.metadata.get("per")
            if value is not None and per is not None:
                cut[f.name] = value[lo:hi - (per == "interval")]
        masks = self.object_masks
        return dataclasses.replace(
            self, data=mujoco.MjData(self.model), first_frame=self.first_frame + lo, **cut,
            object_masks=None if masks is None else masks.select(range(lo, hi)))

    def prior_targets(self) -> NDArray[np.float64]:
        """``(T, nq)`` per-frame prior targets (the static pose unless set)."""
        if self.prior_qpos is not None:
            return self.prior_qpos
        return np.broadcast_to(self.static_qpos, (self.T, len(self.static_qpos)))

    def pen_kinds(self) -> NDArray[np.int_]:
        """``(G,)`` each penetration pair's kind: 0 human-object, 1 floor, 2 self (all 0 when unset)."""
        return self.pen_kind if self.pen_kind is not None else np.zeros(len(self.pen_pairs), int)

    def prior_weights(self) -> NDArray[np.float64]:
        """``(nv,)`` prior weight per dof, unless set: the prior's ``weight`` on hinges, its
        ``ends`` on the wrist hinges (body keypoints do not see a hand turn about its
        joint: only contacts and penetration would move it), its ``twist`` on the spine's axial
        hinges, 0 elsewhere."""
        if self.prior_weight is not None:
            return self.prior_weight
        prior = self.settings.terms.prior
        w = np.zeros(self.model.nv)
        w[self.layout.hinge_dofs] = prior.weight
        ends = [d for d in self.layout.hinge_dofs
                if self.model.joint(int(self.model.dof_jntid[d])).name.rsplit("_", 1)[0] in END_JOINTS]
        w[ends] = prior.ends
        twist = [d for d in self.layout.hinge_dofs
                 if self.model.joint(int(self.model.dof_jntid[d])).name in TWIST_JOINTS]
        w[twist] = prior.twist
        return w

    @property
    def keypoint_names(self) -> list[str]:
        """OpenPose keypoint names of ``site_ids`` (their ``kp_`` site names without the prefix)."""
        return [self.model.site(int(s)).name.removeprefix("kp_") for s in self.site_ids]

    @property
    def keypoint_blends(self) -> tuple[Blend, ...]:
        """The keypoints that are means of other keypoints' sites (OpenPose's neck: the shoulders'
        midpoint; :func:`~anchorhoi_sim.keypoints.mapping.keypoint_blends`)."""
        return keypoint_blends(self.keypoint_names)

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
