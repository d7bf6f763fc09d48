"""What the robot follows: the tracked human's bodies, scaled to the robot's proportions.

Rest poses: the human's and the robot's zero-hinge poses, standing on the floor (lowest collision
geom at z = 0). ``s`` is the ratio of the robots's pelvis-over-ankle height to the human's.

* Positions of a mapped body (SMPL-X joint ``j``, human pelvis ``p``): horizontally about the human's
  pelvis, ``x_y = p_xy + s (j_xy - p_xy)`` (the robot stays where the human is, next to the object);
  vertically from the floor through the ankle, ``z = z_ankle_robot + s (j_z - z_ankle_human)``; the
  feet rise above their rest height by the human's, unscaled (a step's floor clearance is the
  floor's business, not the leg's length: scaled, a low step would drag the foot along the floor).
* Orientations: ``R_j(t) R_j,rest^T R_b,rest`` (the human joint's rotation away from its rest, applied
  to the robot body's rest frame), weighted by the map's ``orientation``.
* Bodies carrying an engaged contact group follow the human's joint unscaled (the object is not
  scaled, so a scaled hand would miss it); the contact term then closes the gap.
* Planted feet: while a human toe sticks (:func:`sticking`), the robot's foot holds the pose it had on
  the first frame of the plant.
* Feet that slide: where the human's toe stays as low as a planted one but moves (a tracked foot
  that slides along the floor, :func:`shuffling`), the robot's foot and toe rise by
  :data:`SHUFFLE_CLEARANCE` above their target, and above their rest height (:func:`lifted_heights`):
  a robot foot that moves under load slides, one that clears the floor steps.
* The object (:func:`object_offsets`): a robot smaller than the human cannot hold the object where the
  human's longer arms held it without leaning and lifting a foot off the floor. While a hand holds it,
  the object moves horizontally towards where the robot's scaled hands are, by at most
  :data:`OBJECT_TOLERANCE` and :data:`OBJECT_OFFSET_STEP` per frame; it keeps its offset when let go
  (it was put down there) and its height and rotation as tracked. The holding hands' targets move with it.
"""

from __future__ import annotations

from dataclasses import dataclass

import mujoco
import numpy as np
from numpy.typing import NDArray

from anchorhoi_sim.conventions import quat_to_mat
from anchorhoi_sim.motion import Motion
from anchorhoi_sim.retarget.mapping import RobotMap

#: m above its lowest height a human toe may be and still stick.
PLANT_HEIGHT = 0.05
#: m per frame: a sticking human toe moves less than this (holosoma's sliding threshold).
PLANT_STEP = 0.01
#: m: how high a robot foot clears the floor where the human's foot slides along it.
SHUFFLE_CLEARANCE = 0.02
#: frames before a slide that its foot starts to rise.
LIFT_LEAD = 1
#: m: the largest horizontal offset of the retargeted object from the tracked one.
OBJECT_TOLERANCE = 0.10
#: m per frame: how fast that offset may change (a held object is carried, not teleported).
OBJECT_OFFSET_STEP = 0.005


def collision_geoms(model: mujoco.MjModel, bodies: set[int]) -> list[int]:
    """Geoms of ``bodies`` that collide (contype or conaffinity set)."""
    return [g for g in range(model.ngeom) if model.geom_bodyid[g] in bodies
            and (model.geom_contype[g] or model.geom_conaffinity[g])]


def floor_geom(model: mujoco.MjModel) -> int:
    g = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_GEOM, "floor")
    if g < 0:
        planes = [i for i in range(model.ngeom) if model.geom_type[i] == mujoco.mjtGeom.mjGEOM_PLANE]
        g = planes[0] if planes else -1
    return g


def standing_rest(model: mujoco.MjModel, root_qpos: int, bodies: set[int]) -> mujoco.MjData:
    """MjData of the zero-hinge pose with the root upright and the lowest collision geom of
    ``bodies`` on the floor (kinematics done)."""
    data = mujoco.MjData(model)
    data.qpos[:] = model.qpos0
    data.qpos[root_qpos:root_qpos + 7] = [0, 0, 2.0, 1, 0, 0, 0]
    mujoco.mj_kinematics(model, data)
    floor = floor_geom(model)
    fromto = np.zeros(6)
    low = min(mujoco.mj_geomDistance(model, data, floor, g, 10.0, fromto) for g in collision_geoms(model, bodies))
    data.qpos[root_qpos + 2] -= low
    mujoco.mj_kinematics(model, data)
    return data


def descendants(model: mujoco.MjModel, body: int) -> set[int]:
    out = {body}
    for b in range(body + 1, model.nbody):
        if model.body_parentid[b] in out:
            out.add(b)
    return out


@dataclass
class Targets:
    """Per-frame targets of the mapped robot bodies (M of them)."""

    bodies: NDArray[np.int_]                 # (M,) robot body ids
    pos: NDArray[np.float64]                 # (T, M, 3) m
    rot: NDArray[np.float64]                 # (T, M, 3, 3)
    ori_weight: NDArray[np.float64]          # (M,)
    contact_body: NDArray[np.int_]           # (C,) robot body id per contact group (-1: unmapped)
    engaged: NDArray[np.bool_]               # (T, C)
    planted: dict[int, NDArray[np.bool_]]    # robot foot body id -> (T,)
    scale: float
    human_planted: dict[str, NDArray[np.bool_]]  # SMPL-X toe name -> (T,) sticking (the plants)
    hand_bodies: tuple[int, ...] = ()        # the map's left and right hand bodies
    held: NDArray[np.bool_] | None = None    # (T, M) hand bodies following an engaged contact group
    object_offset: NDArray[np.float64] | None = None  # (T, 3) m: the object's offset from the tracked one
    seated: NDArray[np.bool_] | None = None  # (T,) a body other than a hand is on the object (it carries weight)
    lifted: dict[int, NDArray[np.bool_]] | None = None  # robot foot/toe body id -> (T,) lifted off a slide


def _rest_frames(model: mujoco.MjModel, data: mujoco.MjData, ids: list[int]) -> tuple[NDArray, NDArray]:
    return data.xpos[ids].copy(), data.xmat[ids].reshape(-1, 3, 3).copy()


def human_rest(human_model: mujoco.MjModel, motion: Motion) -> tuple[dict[str, NDArray], dict[str, NDArray]]:
    """Rest positions and rotations of the human's bodies by name (standing on the floor)."""
    root = mujoco.mj_name2id(human_model, mujoco.mjtObj.mjOBJ_JOINT, "root")
    ids = [mujoco.mj_name2id(human_model, mujoco.mjtObj.mjOBJ_BODY, b) for b in motion.body_names]
    data = standing_rest(human_model, int(human_model.jnt_qposadr[root]), set(ids))
    pos, rot = _rest_frames(human_model, data, ids)
    return dict(zip(motion.body_names, pos)), dict(zip(motion.body_names, rot))


def sticking(toes: NDArray[np.float64]) -> NDArray[np.bool_]:
    """``(T, F)`` frames where the human toes ``(T, F, 3)`` stick: lower than their lowest height over
    the clip + :data:`PLANT_HEIGHT` and moving less than :data:`PLANT_STEP` from the previous frame
    (frame 0: to the next)."""
    step = np.zeros(toes.shape[:2])
    if len(toes) > 1:
        d = np.linalg.norm(np.diff(toes, axis=0), axis=-1)
        step[1:] = d
        step[0] = d[0]
    return (toes[..., 2] <= toes[..., 2].min(axis=0) + PLANT_HEIGHT) & (step < PLANT_STEP)


def shuffling(toes: NDArray[np.float64], stick: NDArray[np.bool_], lead: int | None = None) -> NDArray[np.bool_]:
    """``(T, F)``: the frames where the human toes ``(T, F, 3)`` are as low as a sticking toe
    (:func:`sticking`) but do not stick (the foot slides along the floor), plus ``lead`` frames
    (default :data:`LIFT_LEAD`) before each such frame (a foot rises before it moves) and one after."""
    lead = LIFT_LEAD if lead is None else lead
    low = toes[..., 2] <= toes[..., 2].min(axis=0) + PLANT_HEIGHT
    out = low & ~stick
    grown = out.copy()
    grown[1:] |= out[:-1]
    for k in range(1, lead + 1):
        grown[:-k] |= out[k:]
    return grown


def lifted_heights(z: NDArray[np.float64], rest_z: float, lift: NDArray[np.bool_],
                   clearance: float = SHUFFLE_CLEARANCE) -> NDArray[np.float64]:
    """``(T,)`` m: a foot body's target heights ``z`` ``(T,)`` raised by ``clearance`` on the ``lift``
    frames ``(T,)``, from no lower than its standing rest height ``rest_z``: the human's tracked foot can
    sit below its own rest height (sunk into the floor by a centimetre or two), and a lift from there
    leaves the robot's foot low enough to count as on the floor while it moves (holosoma's sliding)."""
    out = np.array(z, dtype=float, copy=True)
    out[lift] = np.maximum(out[lift], rest_z) + clearance
    return out


def object_offsets(scaled: NDArray[np.float64], human: NDArray[np.float64], held: NDArray[np.bool_],
                   tolerance: float = OBJECT_TOLERANCE, step: float = OBJECT_OFFSET_STEP) -> NDArray[np.float64]:
    """``(T, 3)`` m: the object's horizontal offset (module docstring) from the mapped bodies' scaled
    targets ``(T, M, 3)``, the human's positions of the same bodies ``(T, M, 3)`` and the bodies
    holding the object ``(T, M)``: on a frame with a holding body the offset moves towards the mean
    ``scaled - human`` of the holding bodies by at most ``step``, and stays within ``tolerance``."""
    T = len(held)
    out = np.zeros((T, 3))
    cur = np.zeros(2)
    for t in range(T):
        k = held[t]
        if k.any():
            want = (scaled[t, k, :2] - human[t, k, :2]).mean(axis=0)
            n = float(np.linalg.norm(want))
            if n > tolerance:
                want *= tolerance / n
            move = want - cur
            m = float(np.linalg.norm(move))
            cur = cur + (move if m <= step else move * (step / m))
        out[t, :2] = cur
    return out


def build_targets(motion: Motion, human_model: mujoco.MjModel, robot_model: mujoco.MjModel, rmap: RobotMap,
                  robot_rest: mujoco.MjData) -> Targets:
    """The :class:`Targets` of every frame (module docstring)."""
    h_pos0, h_rot0 = human_rest(human_model, motion)
    names = list(motion.body_names)
    M = len(rmap.bodies)
    ids = np.array([mujoco.mj_name2id(robot_model, mujoco.mjtObj.mjOBJ_BODY, b.body) for b in rmap.bodies])
    r_pos0, r_rot0 = _rest_frames(robot_model, robot_rest, ids.tolist())
    jidx = [names.index(b.joint) for b in rmap.bodies]
    hp = motion.body_pos                                              # (T, B, 3)
    pelvis = hp[:, names.index("pelvis")]
    ank_h = 0.5 * (h_pos0["left_ankle"][2] + h_pos0["right_ankle"][2])
    rl, rr = rmap.body_of("left_ankle"), rmap.body_of("right_ankle")
    ank_r = 0.5 * (r_pos0[[b.body for b in rmap.bodies].index(rl)][2] + r_pos0[[b.body for b in rmap.bodies].index(rr)][2])
    s = (r_pos0[0][2] - ank_r) / max(h_pos0["pelvis"][2] - ank_h, 1e-6)
    J = hp[:, jidx]                                                   # (T, M, 3)
    pos = np.empty_like(J)
    pos[..., :2] = pelvis[:, None, :2] + s * (J[..., :2] - pelvis[:, None, :2])
    pos[..., 2] = ank_r + s * (J[..., 2] - ank_h)
    for k, b in enumerate(rmap.bodies):        # a foot clears the floor by the human's height, unscaled
        if b.foot:
            pos[:, k, 2] = r_pos0[k, 2] + J[:, k, 2] - h_pos0[b.joint][2]
    toes = hp[:, [names.index("left_foot"), names.index("right_foot")]]
    stick = sticking(toes)
    shuffle = shuffling(toes, stick)
    lifted = {}
    for k, b in enumerate(rmap.bodies):        # a foot the human slides along the floor is lifted off it
        side = b.foot or b.toe
        if side:
            lift = shuffle[:, ("left", "right").index(side)]
            pos[:, k, 2] = lifted_heights(pos[:, k, 2], float(r_pos0[k, 2]), lift)
            lifted[int(ids[k])] = lift
    Rh = quat_to_mat(motion.body_quat[:, jidx])                       # (T, M, 3, 3)
    offset = np.array([h_rot0[b.joint].T @ r_rot0[k] for k, b in enumerate(rmap.bodies)])
    rot = Rh @ offset[None]
    # contact groups -> robot bodies (a finger group: its side's hand)
    cbody = []
    for g in motion.contact_names:
        body = rmap.body_of(g)
        if body is None and g.startswith(("left_", "right_")):
            body = rmap.side("hand", g.split("_")[0])
        cbody.append(mujoco.mj_name2id(robot_model, mujoco.mjtObj.mjOBJ_BODY, body) if body else -1)
    cbody = np.array(cbody, int)
    engaged = motion.contact_labels.astype(bool) & (cbody >= 0)[None, :]
    held = np.zeros((len(J), M), bool)
    hand_ids = set()
    for side in ("left", "right"):
        hb = mujoco.mj_name2id(robot_model, mujoco.mjtObj.mjOBJ_BODY, rmap.side("hand", side))
        hand_ids |= descendants(robot_model, hb)
    seated = np.zeros(len(J), bool)
    on_object = []                         # (frames, mapped body) of each engaged contact group
    for c, b in enumerate(cbody):
        if b < 0:
            continue
        if b not in hand_ids:              # a seat on the object: it carries weight
            seated |= engaged[:, c]
        k = np.flatnonzero(ids == b)
        if len(k):
            on_object.append((engaged[:, c], k[0]))
            if b in hand_ids:              # a hand holding the object
                held[engaged[:, c], k[0]] = True
    moved = object_offsets(pos, J, held)   # from the scaled targets, before the bodies on the object move
    for frames, k in on_object:            # bodies on the object follow the human's, unscaled, and the object
        pos[frames, k] = J[frames, k] + moved[frames]
    planted, human_planted = {}, {}
    for k, side in enumerate(("left", "right")):
        human_planted[f"{side}_foot"] = stick[:, k]
        for key in ("foot", "toe"):
            planted[mujoco.mj_name2id(robot_model, mujoco.mjtObj.mjOBJ_BODY, rmap.side(key, side))] = stick[:, k]
    ori = np.array([b.orientation for b in rmap.bodies])
    hands = tuple(mujoco.mj_name2id(robot_model, mujoco.mjtObj.mjOBJ_BODY, rmap.side("hand", s)) for s in ("left", "right"))
    return Targets(ids, pos, rot, ori, cbody, engaged, planted, float(s), human_planted, hands, held, moved, seated, lifted)
