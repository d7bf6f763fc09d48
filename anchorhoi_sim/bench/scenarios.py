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


def _scene(avatar, asset, out_dir: Path, qpos0: NDArray[np.float64], camera) -> mujoco.MjModel:
    from anchorhoi_sim.model.scene import write_scene

    write_scene(avatar, asset, out_dir, camera=camera, object_pose=(qpos0[-7:-4], qpos0[-4:]),
                human_qpos=qpos0[:-7], overwrite=True)
    return mujoco.MjModel.from_xml_path(str(out_dir / "scene.xml"))


def solve_ground_truth(model: mujoco.MjModel, script: NDArray[np.float64], pairs: list[ContactPair],
                       engaged: NDArray[np.float64], free_dofs: NDArray[np.int_], camera,
                       iterations: int = 80) -> NDArray[np.float64]:
    """IK over the sequence: hold the script (strongly on trunk/legs/root/object, weakly on
    ``free_dofs``), pull engaged contacts together, keep penetration and floor terms on."""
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


def make_scenario(name: str, out_dir: str | Path, *, frames: int = 150, fps: float = 30.0,
                  cache_dir: str | Path | None = None) -> Scenario:
    """Script and solve scenario ``name`` (one of :data:`SCENARIOS`); writes the scene to ``out_dir``."""
    from anchorhoi_sim.avatar.mannequin import mannequin
    from anchorhoi_sim.demo import bundled_object
    from anchorhoi_sim.objects import load_object

    if name not in SCENARIOS:
        raise ValueError(f"unknown scenario {name!r}; expected one of {SCENARIOS}")
    out_dir = Path(out_dir)
    avatar = mannequin()
    obj_name = "box" if name == "carry" else "chair"
    asset = load_object(bundled_object(obj_name), density=300.0 if obj_name == "box" else 500.0,
                       cache_dir=cache_dir)
    T = int(frames)
    s = np.linspace(0.0, 1.0, T)
    camera = look_at_camera([3.0, -2.2, 1.4], [0.3, 0.0, 0.75])
    # a provisional scene (rest pose) to get the model layout
    model = _scene(avatar, asset, out_dir, np.concatenate([[0, 0, 0.97, 1, 0, 0, 0], np.zeros(63),
                                                           [2.0, 0, 0.5, 1, 0, 0, 0]]), camera)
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
        # seated on the chair (static HOI), stand up, stand, sit down again
        up = keyframes(s, [(0.15, 0.0), (0.35, 1.0), (0.60, 1.0), (0.80, 0.0)])
        sit = 1.0 - up
        legs(-1.57 * sit, 1.57 * sit, 0.0 * sit)
        setj("spine1_y", 0.35 * np.sin(np.pi * np.clip((s - 0.15) / 0.2, 0, 1)) * (s < 0.35)
             + 0.35 * np.sin(np.pi * np.clip((s - 0.6) / 0.2, 0, 1)) * (s > 0.6))
        arms_forward(0.0, down=1.25)
        q[:, 0] = 0.28 * up
        q[:, -7:-4] = [-0.03, 0.0, 0.0]
        q[:, -4:] = [1, 0, 0, 0]
        engaged_t = (up < 0.15).astype(float)
        bodies = ["left_hip", "right_hip"]
        r_thigh = 0.0
        for b in bodies:
            g = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_GEOM, f"{b}_col")
            r_thigh = float(model.geom_size[g, 0])
        hpts = [np.array([0.0, 0.0, -0.20]) + np.array([0.0, 0.0, 0.0]) for _ in bodies]
        # a point on the back of each thigh, near the hip (thigh axis is -z at rest; back is -x)
        hpts = [np.array([-r_thigh, 0.0, -0.12]) for _ in bodies]
        obj_pts = None
    q = ground_root(model, q)
    if name == "carry":
        q = _carry_object_path(model, q, lift, walk, obj_pts)
    if name == "sit":
        # lower the seated frames onto the seat: the thigh backs rest on the seat top (0.47 m)
        d = mujoco.MjData(model)
        for t in range(T):
            if up[t] < 1.0:
                d.qpos[:] = q[t]
                mujoco.mj_kinematics(model, d)
                b = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, "left_hip")
                z = (d.xpos[b] + d.xmat[b].reshape(3, 3) @ hpts[0])[2]
                q[t, 2] += (0.47 - z) * sit[t] if sit[t] > 0 else 0.0
    engaged = np.repeat(engaged_t[:, None], 2, axis=1)
    if obj_pts is None:
        pairs = _pairs_from_frame(model, q[0], bodies, hpts)
    else:
        pairs = [ContactPair(b, hp, op) for b, hp, op in zip(bodies, hpts, obj_pts)]
    free = _arm_dofs(model)
    if name == "sit":
        free = np.array([], dtype=int)
    gt = solve_ground_truth(model, q, pairs, engaged, free, camera)
    pairs = _pairs_from_frame(model, gt[0], bodies, [p.human_point for p in pairs])
    model = _scene(avatar, asset, out_dir, gt[0], camera)
    groups = tuple(dict.fromkeys(bodies))
    labels = np.stack([engaged[:, bodies.index(g)] for g in groups], axis=1).astype(np.uint8)
    return Scenario(name, out_dir, model, gt, fps, pairs, groups, labels, camera,
                    {"object": obj_name, "frames": T, "nq": nq})
