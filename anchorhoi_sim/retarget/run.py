"""``anchorhoi-sim retarget RUN --robot MODEL --out RUN_ROBOT``: a tracked run onto a robot.

Writes a run directory ``check``, ``replay`` and ``export`` open like ``track``'s::

    RUN_ROBOT/
      motion.npz        the robot's motion (qpos of scene/scene.xml; body_names: the robot's bodies;
                        contact groups renamed to the robot bodies that carry them)
      scene/            the robot, the run's object, floor and camera (:mod:`.scene`)
      retarget.json     the metrics (:mod:`.metrics`), the map, the scale, the solver's timing and log
      exports/          gmr.pkl, beyondmimic.csv (maps with a BeyondMimic joint order),
                        intermimic.npy/.npz (and .pt) for a 52-body / 153-hinge humanoid (:mod:`.exports`)

The object keeps its tracked height and rotation; horizontally it may move by up to
:data:`~anchorhoi_sim.retarget.targets.OBJECT_TOLERANCE` (10 cm) while a hand holds it
(:func:`~anchorhoi_sim.retarget.targets.object_offsets`): a robot smaller than the human (the G1 is
0.81 of it) cannot hold the object where the human's longer arms did without leaning out and lifting
a planted foot off the floor. The offset changes by at most 5 mm per frame while held and stays when
the object is let go (it was put down there); the object's own motion in ``motion.npz`` and the
exports is the robot run's, and ``retarget.json`` records the largest offset.
"""

from __future__ import annotations

import json
import os
from dataclasses import asdict, dataclass
from pathlib import Path

import mujoco
import numpy as np

from anchorhoi_sim.errors import InputError
from anchorhoi_sim.model.object import OBJECT_BODY
from anchorhoi_sim.motion import Motion, motion_from_qpos, save_motion
from anchorhoi_sim.outputs import check_writable_target, staged_directory
from anchorhoi_sim.retarget import exports, metrics
from anchorhoi_sim.retarget.mapping import RobotMap, choose_map
from anchorhoi_sim.retarget.robot import Robot, load_robot
from anchorhoi_sim.retarget.scene import write_robot_scene
from anchorhoi_sim.retarget.solve import Retargeter, RetargetWeights, SolveStats
from anchorhoi_sim.retarget.targets import OBJECT_TOLERANCE, Targets, build_targets, standing_rest

REPORT = "retarget.json"


@dataclass
class RetargetResult:
    out: Path
    motion: Motion
    metrics: dict
    stats: SolveStats
    exports: dict
    map_name: str
    scale: float


def _human_run(path: str | os.PathLike[str]):
    from anchorhoi_sim.run_dir import open_run

    run = open_run(path)
    names = set(run.motion.body_names)
    need = {"pelvis", "left_ankle", "right_ankle", "left_wrist", "right_wrist", "left_foot", "right_foot"}
    if not need <= names or mujoco.mj_name2id(run.model, mujoco.mjtObj.mjOBJ_JOINT, "root") < 0:
        raise InputError(run.motion_file, "is not a tracked human motion (no SMPL-X pelvis/ankles/wrists); "
                                          "retarget takes the output of 'track'")
    return run


def hinge_arrays(model: mujoco.MjModel, robot: Robot, rmap: RobotMap):
    """Hinge qpos / dof indices, ranges and velocity bounds of the robot in the scene ``model``."""
    hq, hd, lo, hi, vmax = [], [], [], [], []
    for j in range(model.njnt):
        if model.jnt_type[j] != mujoco.mjtJoint.mjJNT_HINGE:
            continue
        hq.append(int(model.jnt_qposadr[j]))
        hd.append(int(model.jnt_dofadr[j]))
        if model.jnt_limited[j]:
            lo.append(float(model.jnt_range[j, 0]))
            hi.append(float(model.jnt_range[j, 1]))
        else:
            lo.append(-np.pi)
            hi.append(np.pi)
        v = robot.velocity_limits.get(model.joint(j).name, float("nan"))
        vmax.append(v if np.isfinite(v) and v > 0 else rmap.max_joint_velocity)
    return np.array(hq), np.array(hd), np.array(lo), np.array(hi), np.array(vmax)


def initial_qpos(model: mujoco.MjModel, rest: mujoco.MjData, targets: Targets, object_qpos) -> np.ndarray:
    """The rest pose with the root on its first-frame target (position and orientation)."""
    from anchorhoi_sim.conventions import mat_to_quat

    q = rest.qpos.copy()
    q[0:3] = targets.pos[0, 0]
    q[3:7] = mat_to_quat(targets.rot[0, 0])
    q[-7:] = object_qpos[0]
    return q


def retarget(run_path: str | os.PathLike[str], robot_path: str | os.PathLike[str], out: str | os.PathLike[str], *,
             map_file: str | os.PathLike[str] | None = None, overwrite: bool = False, progress: bool = True,
             pt: bool = False, intermimic_name: str = "sub1_object_000",
             weights: RetargetWeights | None = None) -> RetargetResult:
    """Retarget the tracked run ``run_path`` onto the robot file ``robot_path``; write ``out``
    (complete or absent). Every bad input is one :class:`InputError`, raised before anything is written."""
    from anchorhoi_sim.progress import progress_bar

    out = Path(os.path.abspath(out))
    check_writable_target(out, overwrite)
    if pt:
        if not all(intermimic_name.split("_")) or len(intermimic_name.split("_")) < 3 or "/" in intermimic_name:
            raise InputError("--intermimic-name", f"{intermimic_name!r}: InterMimic's loader expects subN_OBJECT_NNN")
    run = _human_run(run_path)
    robot = load_robot(robot_path)
    rmap = choose_map(robot.model, robot.path, map_file)
    if pt and not (len(list(robot.model.body(i).name for i in range(1, robot.model.nbody))) == exports.INTERMIMIC_BODIES):
        raise InputError("--pt", f"the InterMimic tensor needs a 52-body humanoid; {robot.path.name} has "
                                 f"{robot.model.nbody - 1} bodies")
    with staged_directory(out, kind="run", overwrite=overwrite,
                          manifest={"retargeted_from": str(run.path), "robot": str(robot.path),
                                    "map": rmap.source}) as stage:
        scene_xml = write_robot_scene(robot, run.scene_dir, stage / "scene")
        try:
            model = mujoco.MjModel.from_xml_path(str(scene_xml))
        except ValueError as exc:
            raise InputError(robot.path, f"MuJoCo cannot combine it with the run's scene: {' '.join(str(exc).split())}"
                             ) from None
        obj = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, OBJECT_BODY)
        robot_bodies = set(range(1, model.nbody)) - {obj}
        rest = standing_rest(model, 0, robot_bodies)
        targets = build_targets(run.motion, run.model, model, rmap, rest)
        hq, hd, lo, hi, vmax = hinge_arrays(model, robot, rmap)
        m = run.motion
        object_qpos = np.hstack([m.object_pos + targets.object_offset, m.object_quat])
        solver = Retargeter(model, targets, robot_bodies, obj, lo, hi, vmax, hq, hd, rest, object_qpos, m.fps, weights)
        bar = progress_bar(total=m.num_frames, enabled=progress, desc="retarget", unit="frame")
        try:
            Q, stats = solver.solve(initial_qpos(model, rest, targets, object_qpos), bar)
        finally:
            bar.close()
        groups = tuple(model.body(int(b)).name if b >= 0 else g for g, b in zip(m.contact_names, targets.contact_body))
        motion = motion_from_qpos(model, Q, m.fps, groups, m.contact_labels)
        save_motion(motion, stage / "motion.npz")
        report = measure(model, motion, run.motion, targets, solver, rmap, hq, lo, hi, vmax, stats)
        written = exports.write_exports(stage / "exports", model, motion, beyondmimic_joints=rmap.beyondmimic_joints,
                                        intermimic_name=intermimic_name, pt=pt)
        (stage / REPORT).write_text(json.dumps({
            "robot": str(robot.path), "map": rmap.source, "map_name": rmap.name, "scale": targets.scale,
            "object_tolerance_m": OBJECT_TOLERANCE, "metrics": report, "exports": written,
            "weights": asdict(solver.w), "solver": {"seconds": stats.seconds, "cpu_seconds": stats.cpu_seconds, "iterations": stats.iterations,
                                                   "evaluations": stats.evaluations,
                                                   "repaired_frames": stats.repaired,
                                                   "frames": stats.frames, "log": stats.log}},
            indent=1) + "\n")
    return RetargetResult(out, motion, report, stats, written, rmap.name, targets.scale)


def measure(model, motion: Motion, human: Motion, targets: Targets, solver: Retargeter, rmap: RobotMap,
            hq, lo, hi, vmax, stats: SolveStats) -> dict:
    """The metrics of :mod:`.metrics` for the robot ``motion`` against the human's."""
    out = metrics.penetration_metrics(model, motion.qpos, solver.pen)
    names = list(motion.body_names)
    hn = list(human.body_names)
    hands = [rmap.side("hand", s) for s in ("left", "right")]
    out["contact_preservation"] = metrics.contact_preservation(
        human.body_pos[:, [hn.index("left_wrist"), hn.index("right_wrist")]],
        motion.body_pos[:, [names.index(h) for h in hands]], human.object_pos, human.object_quat,
        motion.object_pos, motion.object_quat)
    out["object_offset_max_m"] = float(np.linalg.norm(motion.object_pos - human.object_pos, axis=1).max())
    gaps = [max(g, 0.0) for rec in stats.log for g in rec.get("gaps", [])]
    # the gaps the solver measured are of its last evaluation of each frame: the final pose
    out["contact_gap_m"] = float(np.mean(gaps)) if gaps else 0.0
    out["engaged_samples"] = len(gaps)
    toes_h = human.body_pos[:, [hn.index("left_foot"), hn.index("right_foot")]]
    toes_r = motion.body_pos[:, [names.index(rmap.side("toe", s)) for s in ("left", "right")]]
    robot_slide, human_slide = metrics.foot_sliding(toes_r), metrics.foot_sliding(toes_h)
    out["foot_sliding"], out["human_foot_sliding"] = robot_slide["duration"], human_slide["duration"]
    out["foot_slide_mm"] = 1000 * robot_slide["mean_step_m"]
    out["human_foot_slide_mm"] = 1000 * human_slide["mean_step_m"]
    out["foot_sliding_human_sticking"] = metrics.sliding_duration(toes_r, metrics.velocity_sticking(toes_h))
    out.update(metrics.limit_violations(motion.qpos, hq, lo, hi, vmax, motion.fps))
    out["frames"] = motion.num_frames
    out["solve_seconds"] = stats.seconds
    out["frames_per_second"] = motion.num_frames / max(stats.seconds, 1e-9)
    out["cpu_seconds"] = stats.cpu_seconds
    out["frames_per_cpu_second"] = motion.num_frames / max(stats.cpu_seconds, 1e-9)
    return out
