"""The mapping from robot bodies to SMPL-X joints (``--map MAP.json``), and the built-in maps.

A map is JSON::

    {"name": "g1_29dof",
     "bodies": [{"body": "pelvis", "joint": "pelvis", "orientation": 1.0},
                {"body": "left_ankle_roll_link", "joint": "left_ankle", "orientation": 1.0,
                 "foot": "left", "toe": "left"},
                {"body": "left_wrist_yaw_link", "joint": "left_wrist", "hand": "left"}, ...],
     "beyondmimic_joints": ["left_hip_pitch_joint", ...],      (optional: the CSV's joint order)
     "intermimic": true,                                       (optional: the [T, 591] layout applies)
     "max_joint_velocity": 20.0}                               (optional, rad/s, default below)

``body``: a robot body; ``joint``: the SMPL-X joint whose position (scaled, see
:mod:`~anchorhoi_sim.retarget.targets`) it follows; ``orientation``: the weight of its orientation
(relative to the position's; 0 = position only, for bodies whose rest frames differ between the
robot's and the human's rest poses); ``foot`` / ``toe``: the body that stays planted / the toe the
foot-sliding metric measures; ``hand``: the body hand contacts are measured on (with its
descendants). The first entry is the root (``pelvis``).

The built-in maps (``anchorhoi_sim/data/retarget_*.json``) are chosen when every body they name is in
the robot.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from importlib import resources
from pathlib import Path

import mujoco

from anchorhoi_sim.avatar.skeleton import BODY_JOINT_NAMES
from anchorhoi_sim.errors import InputError, read_json_file

#: SMPL-X joints every map must give a robot body for.
REQUIRED_JOINTS = ("pelvis", "left_knee", "right_knee", "left_ankle", "right_ankle", "left_elbow", "right_elbow",
                   "left_wrist", "right_wrist")
#: Joint velocity bound (rad/s) for hinges the robot file gives none for.
DEFAULT_MAX_JOINT_VELOCITY = 20.0
BUILTIN_MAPS = ("retarget_g1_29dof.json", "retarget_intermimic_smplx.json")


@dataclass(frozen=True)
class BodyMap:
    body: str
    joint: str
    orientation: float = 0.0
    foot: str = ""
    toe: str = ""
    hand: str = ""


@dataclass(frozen=True)
class RobotMap:
    name: str
    bodies: tuple[BodyMap, ...]
    source: str
    beyondmimic_joints: tuple[str, ...] = ()
    intermimic: bool = False
    max_joint_velocity: float = DEFAULT_MAX_JOINT_VELOCITY
    description: str = ""

    def body_of(self, joint: str) -> str | None:
        return next((b.body for b in self.bodies if b.joint == joint), None)

    def side(self, key: str, side: str) -> str | None:
        return next((b.body for b in self.bodies if getattr(b, key) == side), None)


def parse_map(raw: object, source: str) -> RobotMap:
    """A :class:`RobotMap` from parsed JSON; problems are one :class:`InputError` naming ``source``."""
    if not isinstance(raw, dict) or not isinstance(raw.get("bodies"), list) or not raw["bodies"]:
        raise InputError(source, "a retarget map is a JSON object with a non-empty 'bodies' list")
    bodies = []
    for k, e in enumerate(raw["bodies"]):
        if not isinstance(e, dict) or not isinstance(e.get("body"), str) or not isinstance(e.get("joint"), str):
            raise InputError(source, f"bodies[{k}] needs string 'body' and 'joint'")
        if e["joint"] not in BODY_JOINT_NAMES:
            raise InputError(source, f"bodies[{k}]: {e['joint']!r} is not an SMPL-X body joint "
                                     f"({', '.join(BODY_JOINT_NAMES[:4])}, ...)")
        try:
            w = float(e.get("orientation", 0.0))
        except (TypeError, ValueError):
            raise InputError(source, f"bodies[{k}]: 'orientation' must be a number") from None
        for key in ("foot", "toe", "hand"):
            if e.get(key, "") not in ("", "left", "right"):
                raise InputError(source, f"bodies[{k}]: {key!r} must be 'left' or 'right'")
        bodies.append(BodyMap(e["body"], e["joint"], w, e.get("foot", ""), e.get("toe", ""), e.get("hand", "")))
    joints = [b.joint for b in bodies]
    missing = [j for j in REQUIRED_JOINTS if j not in joints]
    if missing:
        raise InputError(source, f"no mapping for the required SMPL-X joint(s) {', '.join(missing)}")
    if joints[0] != "pelvis":
        raise InputError(source, "the first entry must map the root body to 'pelvis'")
    for key in ("foot", "toe", "hand"):
        for side in ("left", "right"):
            if sum(getattr(b, key) == side for b in bodies) != 1:
                raise InputError(source, f"exactly one body must be marked \"{key}\": \"{side}\"")
    vmax = raw.get("max_joint_velocity", DEFAULT_MAX_JOINT_VELOCITY)
    if not isinstance(vmax, (int, float)) or vmax <= 0:
        raise InputError(source, "'max_joint_velocity' must be a positive number (rad/s)")
    bm = raw.get("beyondmimic_joints", [])
    if not isinstance(bm, list) or not all(isinstance(j, str) for j in bm):
        raise InputError(source, "'beyondmimic_joints' must be a list of joint names")
    return RobotMap(str(raw.get("name", Path(source).stem)), tuple(bodies), source, tuple(bm),
                    bool(raw.get("intermimic", False)), float(vmax), str(raw.get("description", "")))


def read_map(path: str | Path) -> RobotMap:
    return parse_map(read_json_file(path, "retarget map"), str(path))


def builtin_maps() -> list[RobotMap]:
    out = []
    for name in BUILTIN_MAPS:
        text = resources.files("anchorhoi_sim.data").joinpath(name).read_text(encoding="utf-8")
        out.append(parse_map(json.loads(text), f"anchorhoi_sim/data/{name}"))
    return out


def check_map(rmap: RobotMap, model: mujoco.MjModel, robot_file: str | Path) -> None:
    """Raise unless every body and joint the map names is in the robot ``model``."""
    missing = [b.body for b in rmap.bodies if mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, b.body) < 0]
    if missing:
        raise InputError(robot_file, f"has no body {missing[0]!r} named by the map {rmap.source} "
                                     f"(required SMPL-X joint {next(b.joint for b in rmap.bodies if b.body == missing[0])!r})")
    root = model.body(1).name
    if rmap.bodies[0].body != root:
        raise InputError(rmap.source, f"maps {rmap.bodies[0].body!r} to 'pelvis' but the robot's root body is {root!r}")
    bad = [j for j in rmap.beyondmimic_joints if mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_JOINT, j) < 0]
    if bad:
        raise InputError(rmap.source, f"beyondmimic_joints names joints the robot lacks: {', '.join(bad[:3])}")


def choose_map(model: mujoco.MjModel, robot_file: str | Path, map_file: str | Path | None) -> RobotMap:
    """The user's map, else the built-in one whose bodies are all in the robot; else an error."""
    if map_file is not None:
        rmap = read_map(map_file)
        check_map(rmap, model, robot_file)
        return rmap
    for rmap in builtin_maps():
        if all(mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, b.body) >= 0 for b in rmap.bodies):
            return rmap
    raise InputError(robot_file, "no built-in retarget map fits this robot (built-in: "
                                 f"{', '.join(m.name for m in builtin_maps())}); give one with --map MAP.json")
