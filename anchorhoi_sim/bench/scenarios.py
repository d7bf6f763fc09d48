"""Benchmark scenarios with ground truth: sit on a chair (and stand up and sit again), lift and carry a
box, push a chair.

Each scenario scripts the trunk, legs, root and object per frame (smooth keyframes) and then solves
an inverse-kinematics problem with the tracking machinery itself (no keypoints; contacts pull on
engaged frames; penetration and floor terms on; arms free, trunk and legs held to the script), so the
ground truth keeps the hands on the object while it moves and the object on the floor otherwise.
Contact pairs are then taken from the ground truth at frame 0 (the static HOI).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import mujoco
import numpy as np
from numpy.typing import NDArray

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


def smoothstep(x: NDArray[np.float64]) -> NDArray[np.float64]:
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


def _yaw_quat(yaw: float) -> NDArray[np.float64]:
    return np.array([np.cos(yaw / 2), 0.0, 0.0, np.sin(yaw / 2)])


def ground_root(model: mujoco.MjModel, qpos: NDArray[np.float64]) -> NDArray[np.float64]:
    """Shift each frame's root height so the lowest human collision geom touches z = 0."""
    d = mujoco.MjData(model)
    floor = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_GEOM, "floor")
    obj = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, "object")
    geoms = [g for g in range(model.ngeom) if model.geom(g).name.endswith("_col") and model.geom_bodyid[g] != obj]
    out = qpos.copy()
    ft = np.zeros(6)
    for t in range(len(out)):
        d.qpos[:] = out[t]
        mujoco.mj_kinematics(model, d)
        low = min(mujoco.mj_geomDistance(model, d, floor, g, 2.0, ft) for g in geoms)
        out[t, 2] -= low
    return out


def _scene(avatar, asset, out_dir: Path, qpos0: NDArray[np.float64], camera, collision: str) -> mujoco.MjModel:
    from anchorhoi_sim.model.scene import write_scene

    write_scene(avatar, asset, out_dir, camera=camera, object_pose=(qpos0[-7:-4], qpos0[-4:]),
                human_qpos=qpos0[:-7], overwrite=True, collision=collision)
    return mujoco.MjModel.from_xml_path(str(out_dir / "scene.xml"))


def solve_ground_truth(model: mujoco.MjModel, script: NDArray[np.float64], pairs: list[ContactPair],
                       engaged: NDArray[np.float64], free_dofs: NDArray[np.int_], camera,
                       iterations: int = 80, stance: bool = False) -> NDArray[np.float64]:
    """IK over the sequence: hold the script (strongly on trunk/legs/root/object, weakly on
    ``free_dofs``), pull engaged contacts together, keep penetration and floor terms on; with
    ``stance`` both feet are planted on every frame (their ankle and toe joints held still)."""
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
    if stance:
        prob.stance = np.ones((max(T - 1, 0), 2))
        prob.weights.update(stance=1e8, stance_sigma=1.0)
    return levenberg_marquardt(prob, script, max_iterations=iterations, progress=False).qpos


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
HAND_OFFSET = 0.06


def _shoulder_mid(model: mujoco.MjModel, d: mujoco.MjData) -> NDArray[np.float64]:
    ids = [mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, b) for b in ("left_shoulder", "right_shoulder")]
    return d.xpos[ids].mean(axis=0)


def _carry_object_path(model: mujoco.MjModel, q: NDArray[np.float64], lift: NDArray[np.float64],
                       walk: NDArray[np.float64], obj_pts: list[NDArray[np.float64]]) -> NDArray[np.float64]:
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
    rest = q[0].copy()
    rest[:7] = [0, 0, 0, 1, 0, 0, 0]
    d.qpos[:] = rest
    mujoco.mj_kinematics(model, d)
    skin, _ = _human_skin(model, d)
    ankle0 = d.xpos[mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, "left_ankle")].copy()
    sole = float(skin[:, 2].min())                       # floor under the rest pose (m, relative)
    ankle_z = ankle0[2] - sole
    feet_x = chair_x + 0.40                                # ankles in front of the seat
    stand = np.array([feet_x - ankle0[0], 0.0, 0.0])       # pelvis over the ankles ...
    stand_z = -sole - 0.005                                # ... knees slightly bent
    obj = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, "object")

    legs = {side: [_qadr(model, f"{side}_{j}_y") for j in ("hip", "knee", "ankle")] for side in ("left", "right")}
    guess = {side: np.array([-1.5, 1.5, 0.0]) for side in legs}      # seated: thighs forward, shins down

    def pose(t: int, root_xz: tuple[float, float]) -> NDArray[np.float64]:
        qt = q[t].copy()
        qt[0], qt[2] = root_xz
        for side, adr in legs.items():
            qt[adr] = guess[side]
            qt = _leg_ik(model, d, qt, side, np.array([feet_x, ankle_z]))
            guess[side] = qt[adr]
        return qt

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
                  cache_dir: str | Path | None = None, collision: str = "primitive") -> Scenario:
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
        # HOI), stand up lifting it to the chest, walk forward, squat and put it down, release, stand up.
        bx0 = 0.62
        lift = keyframes(s, [(0.15, 0.0), (0.35, 1.0), (0.60, 1.0), (0.80, 0.0)])
        walk = keyframes(s, [(0.35, 0.0), (0.60, 1.0)])
        crouch = np.where(s < 0.85, 1.0 - lift, 1.0 - smoothstep((s - 0.85) / 0.15))
        pitch = 0.45 * crouch                                 # root pitch forward (rad)
        legs(-1.5 * crouch - pitch, 1.9 * crouch, -0.45 * crouch)
        setj("spine1_y", 0.35 * crouch + 0.05)
        setj("spine2_y", 0.25 * crouch)
        release = keyframes(s, [(0.82, 0.0), (0.95, 1.0)])
        arms_forward(1.35 * (1 - release), elbow=0.3 * (1 - release), down=0.6 * crouch * (1 - release) + 1.2 * release)
        q[:, 3:7] = np.stack([np.cos(pitch / 2), 0 * pitch, np.sin(pitch / 2), 0 * pitch], axis=1)
        q[:, 0] = walk * 0.55
        q[:, -7:-4] = [bx0, 0.0, 0.14]
        q[:, -4:] = [1, 0, 0, 0]
        engaged_t = (s < 0.83).astype(float)
        bodies = ["left_wrist", "right_wrist"]
        hpts = [_site_in_body(model, "contact_left_hand"), _site_in_body(model, "contact_right_hand")]
        # rear corners of the box's side faces, offset out by the hand's half thickness (no penetration)
        obj_pts = [np.array([-0.15, 0.16 + HAND_OFFSET, 0.07]), np.array([-0.15, -0.16 - HAND_OFFSET, 0.07])]
    elif name == "push":
        # stand behind the chair's backrest, hands on its top; push it 0.6 m forward; let go
        cx0 = 0.62
        walk = keyframes(s, [(0.15, 0.0), (0.65, 1.0)])
        stride = np.sin(2 * np.pi * 3 * np.clip((s - 0.15) / 0.5, 0, 1))
        setj("left_hip_y", -0.35 * stride * (walk > 0) * (walk < 1))
        setj("right_hip_y", 0.35 * stride * (walk > 0) * (walk < 1))
        release = keyframes(s, [(0.72, 0.0), (0.85, 1.0)])
        setj("spine1_y", 0.25)
        arms_forward(1.2 * (1 - release), elbow=0.3 * (1 - release), down=0.5 * (1 - release) + 1.2 * release)
        q[:, 0] = walk * 0.6
        q[:, -7] = cx0 + walk * 0.6
        q[:, -6:-4] = 0.0
        q[:, -4:] = [1, 0, 0, 0]
        engaged_t = (s < 0.74).astype(float)
        bodies = ["left_wrist", "right_wrist"]
        hpts = [_site_in_body(model, "contact_left_hand"), _site_in_body(model, "contact_right_hand")]
        obj_pts = [np.array([-0.20, 0.15, 0.93]), np.array([-0.20, -0.15, 0.93])]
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
    if name != "sit":
        q = ground_root(model, q)
    if name == "carry":
        q = _carry_object_path(model, q, lift, walk, obj_pts)
    engaged = np.repeat(engaged_t[:, None], 2, axis=1)
    if obj_pts is None:
        pairs = _pairs_from_frame(model, q[0], bodies, hpts)
    else:
        pairs = [ContactPair(b, hp, op) for b, hp, op in zip(bodies, hpts, obj_pts)]
    free = _arm_dofs(model)
    if name == "sit":
        free = np.array([], dtype=int)
    gt = solve_ground_truth(model, q, pairs, engaged, free, camera, stance=name == "sit")
    pairs = _pairs_from_frame(model, gt[0], bodies, [p.human_point for p in pairs])
    model = _scene(avatar, asset, out_dir, gt[0], camera, collision)
    groups = tuple(dict.fromkeys(bodies))
    labels = np.stack([engaged[:, bodies.index(g)] for g in groups], axis=1).astype(np.uint8)
    return Scenario(name, out_dir, model, gt, fps, pairs, groups, labels, camera,
                    {"object": obj_name, "frames": T, "nq": nq})
