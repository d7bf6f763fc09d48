"""Benchmark scenarios with ground truth: sit on a chair (and stand up and sit again), lift and carry a
box, push a chair.

Each scenario scripts the trunk, arms, root and object per frame (smooth keyframes); the legs are set
by inverse kinematics so that every foot is either planted (still, level, on the floor) or swinging
(lifted clear of the floor on its way to the next footprint): the body crosses the floor only by
alternating steps (:class:`Walk`, :func:`walk_feet`). An inverse-kinematics problem solved with the
tracking machinery itself (no keypoints; contacts pull on engaged frames; penetration, floor and
planted-foot terms on; arms free, trunk and legs held to the script) then keeps the hands on the object
while it moves and the object on the floor otherwise; a second solve holds each hand rigidly to the
object in the pose it grasped with (:func:`rigid_grasp_pairs`: hands do not pivot about a point on a
box they carry or push). Contact pairs are taken from the ground truth at frame 0 (the static HOI).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import mujoco
import numpy as np
from numpy.typing import NDArray

from anchorhoi_sim.model.bodyfit import DEFAULT_COLLISION
from anchorhoi_sim.keypoints.camera import look_at_camera
from anchorhoi_sim.track.problem import ContactPair

SCENARIOS = ("sit", "carry", "push")


@dataclass
class Scenario:
    """A scripted interaction with ground truth.

    Attributes:
        name: scenario name; scene_dir: written scene bundle; model: its ``MjModel``.
        qpos: ``(T, nq)`` ground-truth qpos; fps: frames per second.
        contacts: anchor contact pairs (from frame 0); labels: ``(T, C)`` ground-truth engaged flags
            per contact group (``groups``).
        asset: the object (``ObjectAsset``, scaled as in the scene).
    """

    name: str
    scene_dir: Path
    model: mujoco.MjModel
    qpos: NDArray[np.float64]
    fps: float
    contacts: list[ContactPair]
    groups: tuple[str, ...]
    labels: NDArray[np.uint8]
    camera: object = None
    info: dict = field(default_factory=dict)
    asset: object = None

    def static_hoi(self) -> dict:
        """Frame 0 as a static-HOI stage hands it over (``static_hoi.json`` dict): the ground-truth
        joint positions by SMPL-X name (m, Z-up world) and the object pose."""
        from anchorhoi_sim.avatar.skeleton import BODY_JOINT_NAMES
        from anchorhoi_sim.compose.inputs import static_hoi_to_dict

        d = mujoco.MjData(self.model)
        d.qpos[:] = self.qpos[0]
        mujoco.mj_kinematics(self.model, d)
        ids = {n: mujoco.mj_name2id(self.model, mujoco.mjtObj.mjOBJ_BODY, n) for n in BODY_JOINT_NAMES}
        ob = mujoco.mj_name2id(self.model, mujoco.mjtObj.mjOBJ_BODY, "object")
        return static_hoi_to_dict({n: d.xpos[i] for n, i in ids.items() if i >= 0}, (d.xpos[ob], d.xquat[ob]))


def smoothstep(x: NDArray[np.float64]) -> NDArray[np.float64]:
    """``3x^2 - 2x^3`` of ``x`` clipped to [0, 1]: 0 before 0, 1 after 1, flat at both ends."""
    x = np.clip(x, 0.0, 1.0)
    return x * x * (3 - 2 * x)


def keyframes(s: NDArray[np.float64], keys: list[tuple[float, float]]) -> NDArray[np.float64]:
    """Piecewise smoothstep interpolation of ``(fraction, value)`` keys at fractions ``s``."""
    out = np.full_like(s, keys[0][1], dtype=float)
    for (s0, v0), (s1, v1) in zip(keys[:-1], keys[1:]):
        sel = (s >= s0) & (s <= s1)
        out[sel] = v0 + (v1 - v0) * smoothstep((s[sel] - s0) / max(s1 - s0, 1e-9))
    out[s > keys[-1][0]] = keys[-1][1]
    return out


def _qadr(model: mujoco.MjModel, joint: str) -> int:
    return int(model.jnt_qposadr[mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_JOINT, joint)])


def _scene(avatar, asset, out_dir: Path, qpos0: NDArray[np.float64], camera, collision: str) -> mujoco.MjModel:
    from anchorhoi_sim.model.scene import write_scene

    write_scene(avatar, asset, out_dir, camera=camera, object_pose=(qpos0[-7:-4], qpos0[-4:]),
                human_qpos=qpos0[:-7], overwrite=True, collision=collision)
    return mujoco.MjModel.from_xml_path(str(out_dir / "scene.xml"))


def solve_ground_truth(model: mujoco.MjModel, script: NDArray[np.float64], pairs: list[ContactPair],
                       engaged: NDArray[np.float64], free_dofs: NDArray[np.int_], camera,
                       iterations: int = 80, stance: bool | NDArray[np.float64] = False,
                       start: NDArray[np.float64] | None = None) -> NDArray[np.float64]:
    """IK over the sequence: hold the script (strongly on trunk/legs/root/object, weakly on
    ``free_dofs``), pull engaged contacts together, keep penetration and floor terms on.

    ``stance`` holds planted feet still (their ankle and toe joints): ``(T-1, 2)`` flags per frame
    interval for the left and right foot (:meth:`Feet.stance`), True for both feet on every interval,
    False for none. ``start``: where the solve starts ``(T, nq)`` (default the script)."""
    from anchorhoi_sim.track.run import build_problem
    from anchorhoi_sim.track.solver import levenberg_marquardt

    T = len(script)
    w = {"keypoints": 0.0, "static": 0.0, "contact": 1e6, "accel": 1e2, "accel_object": 1e2,
         "velocity": 0.0, "velocity_object": 0.0, "velocity_object_engaged": 0.0,
         "ground": 0.0, "accel_root": 1e2}
    prob = build_problem(model, camera, "COCO18", np.zeros((T, 18, 2)), np.zeros((T, 18)), pairs, w,
                         static=script[0])
    pw = np.full(model.nv, 1e3)
    pw[free_dofs] = 1.0
    pw[prob.layout.object_dofs] = 1e6
    prob.prior_qpos = script
    prob.prior_weight = pw
    prob.contact_weight = np.asarray(engaged, float)
    if isinstance(stance, (bool, np.bool_)):
        stance = np.full((max(T - 1, 0), 2), float(stance))
    if np.any(stance):
        prob.stance = np.asarray(stance, float)
        prob.settings = prob.settings.with_weights(stance=1e8, stance_sigma=1.0)
    return levenberg_marquardt(prob, script if start is None else start, max_iterations=iterations, ftol=1e-6,
                               good_fit=0.0, mu0=1e-4, max_step=1.0, progress=False).qpos


#: m, arm of the two extra hand-frame points that make a grasp rigid (:func:`rigid_grasp_pairs`)
GRASP_ARM = 0.06


def rigid_grasp_pairs(model: mujoco.MjModel, qpos: NDArray[np.float64], pairs: list[ContactPair]
                      ) -> tuple[list[ContactPair], list[int]]:
    """Pairs that hold each hand of ``pairs`` rigidly to the object as it is at ``qpos`` ``(nq,)``.

    A contact pair is one point: a hand held by it alone may pivot about it, which no hand carrying
    or pushing a box does (and no body keypoint would see). Three more points of each hand's frame
    (its origin and :data:`GRASP_ARM` along its x and y axes), paired with where they are in the
    object frame at ``qpos``, fix the hand's whole pose to the object. Returns the pairs and, for
    each, the index of the pair in ``pairs`` whose engagement it shares."""
    hands = [i for i, p in enumerate(pairs) if p.body.endswith("_wrist")]
    points = [np.zeros(3), np.array([GRASP_ARM, 0.0, 0.0]), np.array([0.0, GRASP_ARM, 0.0])]
    out: list[ContactPair] = []
    owner: list[int] = []
    for i in hands:
        out += _pairs_from_frame(model, qpos, [pairs[i].body] * len(points), points)
        owner += [i] * len(points)
    return out, owner


def _pairs_from_frame(model: mujoco.MjModel, qpos: NDArray[np.float64], bodies: list[str],
                      human_points: list[NDArray[np.float64]]) -> list[ContactPair]:
    """Contact pairs whose object points coincide with the human points at ``qpos`` (frame 0)."""
    d = mujoco.MjData(model)
    d.qpos[:] = qpos
    mujoco.mj_kinematics(model, d)
    obj = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, "object")
    Ro, po = d.xmat[obj].reshape(3, 3), d.xpos[obj]
    out = []
    for b, hp in zip(bodies, human_points):
        bid = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, b)
        x = d.xpos[bid] + d.xmat[bid].reshape(3, 3) @ hp
        out.append(ContactPair(b, np.asarray(hp, float), Ro.T @ (x - po)))
    return out


def _site_in_body(model: mujoco.MjModel, site: str) -> NDArray[np.float64]:
    return np.array(model.site_pos[mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_SITE, site)])


def _arm_dofs(model: mujoco.MjModel) -> NDArray[np.int_]:
    names = ("collar", "shoulder", "elbow", "wrist")
    return np.array([int(model.jnt_dofadr[j]) for j in range(model.njnt)
                     if any(n in model.joint(j).name for n in names)])


#: m, contact points on the box sides sit this far out from the faces (hand half thickness + slack)
HAND_OFFSET = 0.045
#: m, depth of the palm skin below the hand contact site of a palm-down hand (push)
PALM_DEPTH = 0.025


def _shoulder_mid(model: mujoco.MjModel, d: mujoco.MjData) -> NDArray[np.float64]:
    ids = [mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, b) for b in ("left_shoulder", "right_shoulder")]
    return d.xpos[ids].mean(axis=0)


def _carry_object_path(model: mujoco.MjModel, q: NDArray[np.float64], lift: NDArray[np.float64],
                       obj_pts: list[NDArray[np.float64]]) -> NDArray[np.float64]:
    """Box path for ``carry``: on the floor until the lift, then at an offset from the shoulder midpoint
    that blends (with ``lift``) from the squat's offset to a chest-height carry offset. Both offsets are
    within arm's reach, so the hands can keep the contacts exactly; put-down mirrors the lift."""
    d = mujoco.MjData(model)
    out = q.copy()
    d.qpos[:] = q[0]
    mujoco.mj_kinematics(model, d)
    floor_pos = q[0, -7:-4].copy()
    off0 = floor_pos - _shoulder_mid(model, d)             # squat: box on the floor
    grip = np.mean([p[0] for p in obj_pts])                 # object-frame x of the grip points
    off1 = np.array([0.28 - grip, 0.0, -0.42])               # carry: hands 0.28 m ahead, 0.42 m below
    for t in range(len(q)):
        d.qpos[:] = q[t]
        mujoco.mj_kinematics(model, d)
        if lift[t] > 0:
            target = _shoulder_mid(model, d) + (1 - lift[t]) * off0 + lift[t] * off1
            target[0] += 0.08 * np.sin(np.pi * lift[t])      # swing out in front of the knees
            target[2] = max(target[2], floor_pos[2])
            out[t, -7:-4] = target
        else:                                   # resting: where it was put (or never moved)
            out[t, -7:-4] = floor_pos if t == 0 else out[t - 1, -7:-4]
    return out


#: m, seat height of the bundled chair and the height it is scaled to for ``sit``
CHAIR_SEAT_HEIGHT = 0.47
SIT_SEAT_HEIGHT = 0.42


def _leg_ik(model: mujoco.MjModel, d: mujoco.MjData, q: NDArray[np.float64], side: str,
            ankle_target: NDArray[np.float64]) -> NDArray[np.float64]:
    """``q`` with ``side``'s hip, knee and ankle pitch set so that the ankle joint is at
    ``ankle_target`` (x, z; m) and the foot is level (Gauss-Newton on the sagittal chain)."""
    jnt = [mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_JOINT, f"{side}_{j}_y") for j in ("hip", "knee", "ankle")]
    adr = [int(model.jnt_qposadr[j]) for j in jnt]
    lo, hi = model.jnt_range[jnt, 0], model.jnt_range[jnt, 1]
    ankle = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, f"{side}_ankle")
    out = q.copy()

    def residual(x: NDArray[np.float64]) -> NDArray[np.float64]:
        out[adr] = x
        d.qpos[:] = out
        mujoco.mj_kinematics(model, d)
        return np.array([d.xpos[ankle, 0] - ankle_target[0], d.xpos[ankle, 2] - ankle_target[1],
                         0.3 * d.xmat[ankle, 6]])          # foot level: its x axis has no z component

    x = out[adr].copy()
    for _ in range(30):
        r = residual(x)
        if np.abs(r).max() < 1e-7:
            break
        J = np.empty((3, 3))
        for k in range(3):
            e = np.zeros(3)
            e[k] = 1e-6
            J[:, k] = (residual(x + e) - r) / 1e-6
        x = np.clip(x - np.linalg.lstsq(J, r, rcond=None)[0], lo, hi)
    residual(x)
    return out


#: Legs in the order of the stance flags and foot arrays (axis 1 of :class:`Feet`).
SIDES = ("left", "right")


def _leg_adr(model: mujoco.MjModel, side: str) -> list[int]:
    """qpos addresses of ``side``'s hip, knee and ankle pitch (the joints :func:`_leg_ik` solves)."""
    return [_qadr(model, f"{side}_{j}_y") for j in ("hip", "knee", "ankle")]


class LegIK:
    """Both legs by :func:`_leg_ik`, frame after frame; each solve starts from the previous solution
    (``guess``: hip, knee, ankle pitch in rad for the first one)."""

    def __init__(self, model: mujoco.MjModel, guess: NDArray[np.float64]) -> None:
        self.model, self.data = model, mujoco.MjData(model)
        self.adr = {side: _leg_adr(model, side) for side in SIDES}
        self.guess = {side: np.array(guess, float) for side in SIDES}

    def __call__(self, qt: NDArray[np.float64], targets: NDArray[np.float64]) -> NDArray[np.float64]:
        """``qt`` (nq,) with both legs solved so the ankle joints reach ``targets`` ``(2, 2)`` (left,
        right; x, z in m) with the feet level."""
        qt = np.array(qt, float)
        for side, target in zip(SIDES, np.asarray(targets, float)):
            qt[self.adr[side]] = self.guess[side]
            qt = _leg_ik(self.model, self.data, qt, side, target)
            self.guess[side] = qt[self.adr[side]]
        return qt


def _rest_stance(model: mujoco.MjModel) -> tuple[NDArray[np.float64], float]:
    """Standing rest pose (joints at zero, feet level): the left ankle joint's offset from the root
    ``(3,)`` and the root's height above the sole (the lowest skin point), m."""
    d = mujoco.MjData(model)
    d.qpos[:] = model.qpos0
    d.qpos[:7] = [0, 0, 0, 1, 0, 0, 0]
    mujoco.mj_kinematics(model, d)
    skin, owner = _human_skin(model, d)
    sole = skin[owner != mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, "object"), 2].min()
    return d.xpos[mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, "left_ankle")].copy(), -float(sole)


# --------------------------------------------------------------------------- stepping

#: m, height a swinging foot is lifted to (level, ankle and toe together) above its planted height
STEP_LIFT = 0.06
#: Swing shape, in fractions of the swing: the foot rises over the first SWING_LIFT and comes down
#: over the last; it travels to its next footprint between SWING_TRAVEL and 1 - SWING_TRAVEL, when
#: it is already most of the way up (so it never slides over the floor).
SWING_LIFT, SWING_TRAVEL = 0.3, 0.2
#: Fraction of each step's time slot spent swinging; the rest is double support.
SWING_SHARE = 0.85
#: m, the pelvis is held this much lower than its scripted (straight-legged) height, so that both
#: legs reach footprints a step apart with the knees slightly bent.
KNEE_SLACK = 0.03


@dataclass(frozen=True)
class Walk:
    """Walking ``distance`` m forward (+x) in ``steps`` (>= 2) alternating steps over the sequence
    fractions ``span``; the first step is taken by the ``lead`` foot (one of :data:`SIDES`). The first
    and last steps are half strides: the feet start and end side by side."""

    distance: float
    span: tuple[float, float]
    steps: int
    lead: str = "right"

    def __post_init__(self) -> None:
        if self.steps < 2 or not 0.0 <= self.span[0] < self.span[1] <= 1.0 or self.lead not in SIDES:
            raise ValueError(f"a walk needs >= 2 steps over an increasing span in [0, 1] and a lead foot "
                             f"in {SIDES}, got {self}")

    def progress(self, s: NDArray[np.float64]) -> NDArray[np.float64]:
        """``(T,)`` pelvis progress 0 -> 1 (smooth) at sequence fractions ``s``."""
        return keyframes(s, [(self.span[0], 0.0), (self.span[1], 1.0)])

    def footprint(self, k: int) -> float:
        """m, how far the foot of step ``k`` has advanced once it lands (0 for k < 0)."""
        return 0.0 if k < 0 else self.distance * min(1.0, (k + 1) / (self.steps - 1))


@dataclass(frozen=True)
class Feet:
    """Scripted ankle joints of both feet (axis 1: :data:`SIDES`): ``x`` ``(T, 2)`` m forward, ``lift``
    ``(T, 2)`` m above the planted height, ``planted`` ``(T, 2)`` bool (not in a swing)."""

    x: NDArray[np.float64]
    lift: NDArray[np.float64]
    planted: NDArray[np.bool_]

    def stance(self) -> NDArray[np.float64]:
        """``(T-1, 2)`` 1 on frame intervals where the foot is planted at both ends, else 0."""
        return (self.planted[:-1] & self.planted[1:]).astype(float)


def swing_profile(u: NDArray[np.float64]) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Horizontal progress (0 -> 1) and lift (fraction of :data:`STEP_LIFT`) of a swinging foot at swing
    fractions ``u`` (0 at lift-off, 1 at touch-down; both are 0 before and after the swing, progress 1
    after)."""
    travel = smoothstep((u - SWING_TRAVEL) / (1.0 - 2.0 * SWING_TRAVEL))
    lift = smoothstep(u / SWING_LIFT) - smoothstep((u - 1.0 + SWING_LIFT) / SWING_LIFT)
    return travel, lift


def walk_feet(s: NDArray[np.float64], start: NDArray[np.float64], walk: Walk) -> Feet:
    """Footsteps of ``walk`` at sequence fractions ``s`` ``(T,)`` from the ankle x ``start`` ``(2,)`` (m):
    step k takes the middle :data:`SWING_SHARE` of the k-th of ``walk.steps`` equal time slots."""
    x = np.tile(np.asarray(start, float), (len(s), 1))
    lift = np.zeros_like(x)
    planted = np.ones(x.shape, dtype=bool)
    slot = (walk.span[1] - walk.span[0]) / walk.steps
    for k in range(walk.steps):
        side = (SIDES.index(walk.lead) + k) % 2
        t0 = walk.span[0] + slot * (k + 0.5 * (1.0 - SWING_SHARE))
        u = (s - t0) / (slot * SWING_SHARE)
        travel, up = swing_profile(u)
        x[:, side] += (walk.footprint(k) - walk.footprint(k - 2)) * travel
        lift[:, side] += STEP_LIFT * up
        planted[(u > 0.0) & (u < 1.0), side] = False
    return Feet(x, lift, planted)


def _ankles_from_root(model: mujoco.MjModel, q: NDArray[np.float64]) -> NDArray[np.float64]:
    """``(T, 2, 3)`` world offsets of the left and right ankle joints from the root, m."""
    d = mujoco.MjData(model)
    ids = [mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, f"{side}_ankle") for side in SIDES]
    out = np.empty((len(q), 2, 3))
    for t in range(len(q)):
        d.qpos[:] = q[t]
        mujoco.mj_kinematics(model, d)
        out[t] = d.xpos[ids] - q[t, :3]
    return out


def _script_walk(model: mujoco.MjModel, q: NDArray[np.float64], s: NDArray[np.float64], walk: Walk
                 ) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Root path and legs of a scenario that stands, squats and walks: each frame's pelvis keeps its
    offset from the ankles of the scripted leg angles (lowered by :data:`KNEE_SLACK`) over feet that
    start where frame 0 puts them and advance with ``walk`` (the pelvis smoothly, the feet by
    :func:`walk_feet`); the legs are then solved for the footsteps (:class:`LegIK`, feet level).
    Returns ``(qpos (T, nq), stance flags (T-1, 2))``."""
    ankle, height = _rest_stance(model)
    ankle_z = ankle[2] + height                         # ankle joint above the floor, foot planted
    rel = _ankles_from_root(model, q)
    start = q[0, 0] + rel[0, :, 0]                      # (2,) ankle x of the first footprints, m
    out = q.copy()
    out[:, 0] = start.mean() + walk.distance * walk.progress(s) - rel[:, :, 0].mean(axis=1)
    out[:, 2] = ankle_z - KNEE_SLACK - rel[:, :, 2].mean(axis=1)
    feet = walk_feet(s, start, walk)
    legs = LegIK(model, q[0, _leg_adr(model, "left")])
    for t in range(len(q)):
        out[t] = legs(out[t], np.stack([feet.x[t], ankle_z + feet.lift[t]], axis=1))
    return out, feet.stance()


def _human_skin(model: mujoco.MjModel, d: mujoco.MjData) -> tuple[NDArray[np.float64], NDArray[np.int_]]:
    """World vertices of every human visual mesh (``<body>_vis``) and the body id of each."""
    pts, owner = [], []
    for g in range(model.ngeom):
        if not model.geom(g).name.endswith("_vis") or model.geom_dataid[g] < 0:
            continue
        mid = model.geom_dataid[g]
        v = model.mesh_vert[model.mesh_vertadr[mid]:model.mesh_vertadr[mid] + model.mesh_vertnum[mid]]
        pts.append(d.geom_xpos[g] + v @ d.geom_xmat[g].reshape(3, 3).T)
        owner.append(np.full(len(v), model.geom_bodyid[g]))
    return np.concatenate(pts), np.concatenate(owner)


def _script_sit(model: mujoco.MjModel, q: NDArray[np.float64], up: NDArray[np.float64], asset_top: float
                ) -> tuple[NDArray[np.float64], NDArray[np.float64], list[NDArray[np.float64]]]:
    """Root path and legs of ``sit``: the pelvis moves from the seat (skin resting on the seat top
    ``asset_top``) to upright over the feet and back; the ankles stay at one floor point each with
    the feet level. Returns ``(qpos, engaged (T,), thigh contact points in the hip body frames)``."""
    d = mujoco.MjData(model)
    chair_x = float(q[0, -7])
    half = 0.225 * asset_top / CHAIR_SEAT_HEIGHT            # half width of the (scaled) chair, m
    seat_front = chair_x + half
    ankle0, height = _rest_stance(model)
    ankle_z = ankle0[2] + height
    feet_x = chair_x + 0.40                                # ankles in front of the seat
    stand = np.array([feet_x - ankle0[0], 0.0, 0.0])       # pelvis over the ankles ...
    stand_z = height - 0.005                               # ... knees slightly bent
    obj = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, "object")
    legs = LegIK(model, np.array([-1.5, 1.5, 0.0]))        # seated: thighs forward, shins down

    def pose(t: int, root_xz: tuple[float, float]) -> NDArray[np.float64]:
        qt = q[t].copy()
        qt[0], qt[2] = root_xz
        return legs(qt, [(feet_x, ankle_z)] * 2)

    def seat_gap(qt: NDArray[np.float64]) -> float:
        d.qpos[:] = qt
        mujoco.mj_kinematics(model, d)
        pts, owner = _human_skin(model, d)
        over = (pts[:, 0] < seat_front) & (np.abs(pts[:, 1]) < half) & (owner != obj)
        return float(pts[over, 2].min() - asset_top) if over.any() else np.inf

    # seated root: x behind the seat front, z so that the lowest skin over the seat touches it
    seat_x = chair_x + 0.0
    z = asset_top + 0.15
    for _ in range(6):
        z -= seat_gap(pose(0, (seat_x, z)))
    out = q.copy()
    gaps = np.zeros(len(q))
    for t in range(len(q)):
        a = float(up[t])
        root = ((1 - a) * seat_x + a * stand[0], (1 - a) * z + a * stand_z)
        out[t] = pose(t, root)
        gaps[t] = seat_gap(out[t])
    out[:, -7:] = q[:, -7:]
    # thigh contact points: the lowest skin point of each thigh over the seat at frame 0
    d.qpos[:] = out[0]
    mujoco.mj_kinematics(model, d)
    pts, owner = _human_skin(model, d)
    hpts = []
    for side in ("left", "right"):
        b = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, f"{side}_hip")
        sel = np.flatnonzero((owner == b) & (pts[:, 0] < seat_front - 0.05))
        i = sel[np.argmin(pts[sel, 2])]
        hpts.append(d.xmat[b].reshape(3, 3).T @ (pts[i] - d.xpos[b]))
    return out, (gaps < 0.01).astype(float), hpts


def make_scenario(name: str, out_dir: str | Path, *, frames: int = 150, fps: float = 30.0,
                  cache_dir: str | Path | None = None, collision: str = DEFAULT_COLLISION) -> Scenario:
    """Script and solve scenario ``name`` (one of :data:`SCENARIOS`); writes the scene to ``out_dir``."""
    from anchorhoi_sim.avatar.mannequin import mannequin
    from anchorhoi_sim.demo import bundled_object
    from anchorhoi_sim.objects import load_object

    if name not in SCENARIOS:
        raise ValueError(f"unknown scenario {name!r}; expected one of {SCENARIOS}")
    out_dir = Path(out_dir)
    avatar = mannequin()
    obj_name = "box" if name == "carry" else "chair"
    # the bundled chair's seat is 0.47 m high; for sitting it is scaled so that the 1.75 m mannequin's
    # feet rest flat on the floor with the thighs on the seat
    scale = SIT_SEAT_HEIGHT / CHAIR_SEAT_HEIGHT if name == "sit" else 1.0
    asset = load_object(bundled_object(obj_name), density=300.0 if obj_name == "box" else 500.0,
                        scale=scale, cache_dir=cache_dir)
    T = int(frames)
    s = np.linspace(0.0, 1.0, T)
    camera = look_at_camera([3.0, -2.2, 1.4], [0.3, 0.0, 0.75])
    # a provisional scene (rest pose) to get the model layout
    model = _scene(avatar, asset, out_dir, np.concatenate([[0, 0, 0.97, 1, 0, 0, 0], np.zeros(63),
                                                           [2.0, 0, 0.5, 1, 0, 0, 0]]), camera, collision)
    nq = model.nq
    rest = np.array(model.key_qpos[0])
    q = np.tile(rest, (T, 1))

    def setj(joint: str, values) -> None:
        q[:, _qadr(model, joint)] = values

    def legs(hip, knee, ankle) -> None:
        for side in ("left", "right"):
            setj(f"{side}_hip_y", hip)
            setj(f"{side}_knee_y", knee)
            setj(f"{side}_ankle_y", ankle)

    def arms_forward(amount, elbow=0.0, down=0.0) -> None:
        setj("left_shoulder_z", -amount)
        setj("right_shoulder_z", amount)
        setj("left_shoulder_x", -down)
        setj("right_shoulder_x", down)
        setj("left_elbow_z", -elbow)
        setj("right_elbow_z", elbow)

    if name == "carry":
        # box on the floor in front; squat with the trunk pitched forward and grasp its rear sides (static
        # HOI), stand up lifting it to the chest, walk forward in three steps, squat and put it down,
        # release, stand up. The feet stay planted except for the steps.
        bx0 = 0.62
        lift = keyframes(s, [(0.15, 0.0), (0.35, 1.0), (0.60, 1.0), (0.80, 0.0)])
        walk = Walk(0.55, (0.35, 0.60), steps=3)
        crouch = np.where(s < 0.85, 1.0 - lift, 1.0 - smoothstep((s - 0.85) / 0.15))
        pitch = 0.45 * crouch                                 # root pitch forward (rad)
        # the squat's shape (it places the pelvis over the feet; the legs are then solved for the feet)
        legs(-1.5 * crouch - pitch, 1.9 * crouch, -0.45 * crouch)
        setj("spine1_y", 0.35 * crouch + 0.05)
        setj("spine2_y", 0.25 * crouch)
        release = keyframes(s, [(0.82, 0.0), (0.95, 1.0)])
        arms_forward(1.35 * (1 - release), elbow=0.3 * (1 - release), down=0.6 * crouch * (1 - release) + 1.2 * release)
        q[:, 3:7] = np.stack([np.cos(pitch / 2), 0 * pitch, np.sin(pitch / 2), 0 * pitch], axis=1)
        q[:, -7:-4] = [bx0, 0.0, 0.14]
        q[:, -4:] = [1, 0, 0, 0]
        engaged_t = (s < 0.83).astype(float)
        bodies = ["left_wrist", "right_wrist"]
        hpts = [_site_in_body(model, "contact_left_hand"), _site_in_body(model, "contact_right_hand")]
        # rear corners of the box's side faces, offset out by the hand's half thickness (no penetration)
        obj_pts = [np.array([-0.15, 0.16 + HAND_OFFSET, 0.07]), np.array([-0.15, -0.16 - HAND_OFFSET, 0.07])]
    elif name == "push":
        # stand behind the chair's backrest, hands on its top; push it 0.6 m forward in five steps; let go
        cx0 = 0.62
        walk = Walk(0.60, (0.15, 0.65), steps=5)
        release = keyframes(s, [(0.72, 0.0), (0.85, 1.0)])
        setj("spine1_y", 0.25)
        arms_forward(1.2 * (1 - release), elbow=0.3 * (1 - release), down=0.5 * (1 - release) + 1.2 * release)
        q[:, -7] = cx0 + walk.distance * walk.progress(s)
        q[:, -6:-4] = 0.0
        q[:, -4:] = [1, 0, 0, 0]
        engaged_t = (s < 0.74).astype(float)
        bodies = ["left_wrist", "right_wrist"]
        hpts = [_site_in_body(model, "contact_left_hand"), _site_in_body(model, "contact_right_hand")]
        # on the backrest top (0.92 m), raised by the palm's depth below the hand contact site (no penetration)
        obj_pts = [np.array([-0.20, 0.15, 0.92 + PALM_DEPTH]), np.array([-0.20, -0.15, 0.92 + PALM_DEPTH])]
    else:  # sit
        # seated on the chair (static HOI), stand up, stand, sit down again; the feet stay planted and
        # flat on the floor throughout (legs by inverse kinematics), the trunk leans forward to rise
        up = keyframes(s, [(0.15, 0.0), (0.35, 1.0), (0.60, 1.0), (0.80, 0.0)])
        lean = np.sin(np.pi * up) ** 2
        setj("spine1_y", 0.45 * lean)
        setj("spine2_y", 0.25 * lean)
        arms_forward(0.0, down=1.25)
        q[:, -7:-4] = [-0.03, 0.0, 0.0]
        q[:, -4:] = [1, 0, 0, 0]
        bodies = ["left_hip", "right_hip"]
        obj_pts = None
    if name == "sit":
        q, engaged_t, hpts = _script_sit(model, q, up, asset_top=SIT_SEAT_HEIGHT)
        stance = np.ones((T - 1, 2))                          # both feet planted throughout
    else:
        q, stance = _script_walk(model, q, s, walk)
    if name == "carry":
        q = _carry_object_path(model, q, lift, obj_pts)
    engaged = np.repeat(engaged_t[:, None], 2, axis=1)
    if obj_pts is None:
        pairs = _pairs_from_frame(model, q[0], bodies, hpts)
    else:
        pairs = [ContactPair(b, hp, op) for b, hp, op in zip(bodies, hpts, obj_pts)]
    free = _arm_dofs(model)
    if name == "sit":
        free = np.array([], dtype=int)
    gt = solve_ground_truth(model, q, pairs, engaged, free, camera, stance=stance)
    grasp, owner = rigid_grasp_pairs(model, gt[0], pairs)
    if grasp:                 # hold the hands as they grasp at frame 0 (the solve above placed them)
        gt = solve_ground_truth(model, q, pairs + grasp, np.concatenate([engaged, engaged[:, owner]], axis=1),
                                free, camera, stance=stance, start=gt)
    pairs = _pairs_from_frame(model, gt[0], bodies, [p.human_point for p in pairs])
    model = _scene(avatar, asset, out_dir, gt[0], camera, collision)
    groups = tuple(dict.fromkeys(bodies))
    labels = np.stack([engaged[:, bodies.index(g)] for g in groups], axis=1).astype(np.uint8)
    return Scenario(name, out_dir, model, gt, fps, pairs, groups, labels, camera,
                    {"object": obj_name, "frames": T, "nq": nq}, asset)
