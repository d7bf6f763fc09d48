"""Run every physics check on a run and collect a JSON-ready report (``RUN/report.json``).

Report layout (``version`` 2)::

    {"format": "anchorhoi_sim.report", "version": 2, "run": ..., "frames": T, "fps": ..., "passed": bool,
     "failed": [check names], "not_evaluated": [check names],
     "checks": {name: {"status" ("pass" | "fail" | "not_evaluated"), "passed" (bool, null when not
                       evaluated), "reason" (why not evaluated, else null), "value", "threshold",
                       "comparison" ("<=" | ">="), "unit", "frame" (worst frame or null), "detail": {...},
                       "description"}},
     "metrics": {...more numbers...}, "per_frame": {series name: [T values]},
     "sampled": {"volume_frames": [...], "penetration_volume_cm3": [...]},
     "definitions": {...}, "thresholds": {...}, "units": ..., "timings_s": {...}}

Version 2 added ``status``, ``reason`` and ``not_evaluated``; version-1 readers of ``passed`` and
``failed`` keep working (``passed`` is null only where the check was not evaluated).

Check names: human_object_penetration, penetration_volume, human_floor_penetration,
object_floor_penetration, self_penetration, contact_labels, anchor_contacts, foot_skating,
joint_limits, human_jitter, object_jitter, root_residual, object_residual, object_drift. Every
report holds all of them.

**Not evaluated.** A check whose quantity is undefined on a run (nothing to measure) is reported
``not_evaluated`` with its reason, never as a pass; a small value that was measured is a pass. Per
check (an object body with a mesh is guaranteed by :func:`anchorhoi_sim.run_dir.open_run`):

* human_object_penetration, human_floor_penetration: the scene has no human skin (``*_vis``) mesh;
* penetration_volume: no human skin mesh or no object collision hull;
* object_floor_penetration: the object has no vertices;
* self_penetration: no pair of human collision geoms is allowed to collide;
* contact_labels: the motion has no contact group, none of its groups names a human body of the
  scene, or no (frame, group) sample is labelled in contact or measured touching: agreement is then
  about contact events of which there are none;
* anchor_contacts: no ``RUN/contacts.json``, no pair on a body of the scene, or no frame where a
  pair is engaged (its body's contact label is 1);
* foot_skating: no ``left/right_foot`` joint, fewer than 2 frames, or no foot ever lower than
  ``skate_height_m``: skating is the sliding of a planted foot, and no foot is ever planted;
* joint_limits: no limited hinge or slide joint;
* human_jitter, object_jitter: fewer than 3 frames (no second difference);
* root_residual, object_residual: fewer than 3 frames (no acceleration), no free joint, or (object)
  no mass;
* object_drift: fewer than 2 frames (nothing is simulated). An untouched object that rests is
  evaluated: the simulation then tests that its tracked pose is supported (a hovering box falls).

**Verdict.** ``passed`` is true when every evaluated check passes and at least one was evaluated.
A check that could not be evaluated neither passes nor fails the run: it depends on what the run
holds (a run tracked without ``contacts.json`` has no anchor pairs), not on its physics; the
summary line names it next to the verdict.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field

import mujoco
import numpy as np
from numpy.typing import NDArray

from anchorhoi_sim.physics import contact as contact_mod
from anchorhoi_sim.physics.config import Thresholds
from anchorhoi_sim.physics.dynamics import accelerations, free_dofs, residual_wrenches
from anchorhoi_sim.physics.floor import floor_penetration
from anchorhoi_sim.physics.penetration import human_object_distances, penetration_volume, self_penetration
from anchorhoi_sim.physics.simulate import simulate_object
from anchorhoi_sim.physics.skating import DEFINITION as SKATING_DEFINITION
from anchorhoi_sim.physics.skating import TOES, foot_skating
from anchorhoi_sim.physics.surfaces import HumanSurface, human_pieces, object_hulls, object_surface, trajectory

FORMAT = "anchorhoi_sim.report"
VERSION = 2

DEFINITIONS = {
    "human_object_penetration": "Deepest human skin vertex (visual pieces, full resolution, posed by the body "
                                "world poses) inside the object's full visual mesh; depth = distance to the "
                                "object surface; inside/outside by the generalised winding number (warp).",
    "penetration_volume": "Volume of (union of the convex hulls of the human skin pieces) ∩ (union of the "
                          "object's convex collision hulls), manifold3d, on every n-th frame and the deepest frame.",
    "human_floor_penetration": "Lowest human skin vertex below the floor plane z = 0.",
    "object_floor_penetration": "Lowest object visual-mesh vertex below z = 0.",
    "self_penetration": "Deepest overlap (exact mj_geomDistance < 0) of human collision geoms MuJoCo would "
                        "collide (not excluded, not parent-child).",
    "contact_labels": "Fraction of (frame, contact group) samples whose measured touch state (skin within "
                      "contact_distance_mm of the object) equals motion.contact_labels.",
    "anchor_contacts": "Mean distance between the paired human point (body frame) and object point (object "
                       "frame) of RUN/contacts.json over frames where the pair is engaged.",
    "contact_ratio": "Fraction of frames in which any human skin vertex is within contact_distance_mm of the object.",
    "foot_skating": SKATING_DEFINITION,
    "joint_limits": "Largest excursion of a hinge qpos outside its jnt_range.",
    "human_jitter": "Largest acceleration norm of any human body position, second finite differences (m/s^2).",
    "object_jitter": "Largest acceleration norm of the object position, second finite differences (m/s^2).",
    "root_residual": "Human root (free joint) force from mj_inverse (qvel/qacc by mj_differentiatePos finite "
                     "differences) left after the best friction-cone contact forces at floor and object support "
                     "points, as a fraction of body weight; mean over frames.",
    "object_residual": "The same for the object's free joint, fraction of the object's weight; mean over frames.",
    "object_drift": "Object simulated forward from frame 0 (gravity, floor, human driven kinematically) vs its "
                    "tracked trajectory: largest position difference.",
}


@dataclass
class Check:
    """One check's outcome; ``passed`` is None when it was not evaluated (``reason`` says why)."""

    name: str
    passed: bool | None
    value: float | None
    threshold: float
    unit: str
    comparison: str = "<="
    frame: int | None = None
    detail: dict = field(default_factory=dict)
    reason: str | None = None

    @property
    def status(self) -> str:
        """``"pass"``, ``"fail"`` or ``"not_evaluated"``."""
        if self.passed is None:
            return "not_evaluated"
        return "pass" if self.passed else "fail"

    def as_dict(self) -> dict:
        return {"status": self.status, "passed": None if self.passed is None else bool(self.passed),
                "reason": self.reason, "value": _num(self.value), "threshold": _num(self.threshold),
                "comparison": self.comparison, "unit": self.unit, "frame": self.frame,
                "detail": _clean(self.detail), "description": DEFINITIONS.get(self.name, "")}


def not_evaluated(name: str, threshold: float, unit: str, reason: str, comparison: str = "<=", **detail) -> Check:
    """A check with nothing to measure on this run (``reason``: why, one short clause)."""
    return Check(name, None, None, threshold, unit, comparison, None, detail, reason)


def _num(x: float | None, digits: int = 6) -> float | None:
    if x is None:
        return None
    x = float(x)
    if not math.isfinite(x):
        return None
    return float(f"{x:.{digits}g}")


def _clean(obj):
    if isinstance(obj, dict):
        return {str(k): _clean(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_clean(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return _clean(obj.tolist())
    if isinstance(obj, (bool, np.bool_)):
        return bool(obj)
    if isinstance(obj, (int, np.integer)):
        return int(obj)
    if isinstance(obj, (float, np.floating)):
        return _num(float(obj))
    return obj


def _series(a: NDArray[np.float64], scale: float = 1.0) -> list[float | None]:
    return [_num(v * scale, 5) for v in np.asarray(a, dtype=float)]


def _le(name: str, value: float, threshold: float, unit: str, frame: int | None = None, **detail) -> Check:
    return Check(name, bool(value <= threshold + 1e-12), value, threshold, unit, "<=", frame, detail)


def joint_limit_violation(model: mujoco.MjModel, qpos: NDArray[np.float64]) -> tuple[NDArray[np.float64], list[str]]:
    """(T,) rad, largest hinge excursion outside its range per frame, and the joint name per frame."""
    T = len(qpos)
    worst = np.zeros(T)
    names = [""] * T
    for j in range(model.njnt):
        if not _limited(model, j):
            continue
        lo, hi = model.jnt_range[j]
        q = qpos[:, model.jnt_qposadr[j]]
        v = np.maximum(lo - q, q - hi)
        better = v > worst
        worst = np.where(better, v, worst)
        for t in np.flatnonzero(better):
            names[t] = model.joint(j).name
    return np.maximum(worst, 0.0), names


def run_checks(run, thresholds: Thresholds, progress: bool = False) -> dict:
    """All checks on ``run`` (an :class:`anchorhoi_sim.run_dir.Run`); returns the report dict."""
    timings: dict[str, float] = {}
    clock = time.perf_counter()

    def lap(key: str) -> None:
        nonlocal clock
        now = time.perf_counter()
        timings[key] = round(now - clock, 3)
        clock = now

    model, motion, th = run.model, run.motion, thresholds
    T, fps = motion.num_frames, motion.fps
    traj = trajectory(model, motion.qpos, fps)
    human_ids = run.human_bodies
    obj_id = run.object_body
    body_names = [model.body(b).name for b in range(model.nbody)]
    human = HumanSurface.from_pieces(human_pieces(model, human_ids))
    obj = object_surface(model)
    hulls = object_hulls(model)
    lap("kinematics")

    checks: list[Check] = []
    per_frame: dict[str, list] = {}
    metrics: dict[str, object] = {}
    skin = human.num_vertices > 0
    no_skin = "the scene has no human skin mesh (<body>_vis geoms)"

    # --- penetration (full meshes)
    hod = human_object_distances(model, traj, human, obj, th.support_distance_m, progress)
    t_deep = int(np.argmax(hod.depth))
    if skin:
        checks.append(_le("human_object_penetration", 1000 * hod.depth.max(), th.max_human_object_penetration_mm,
                          "mm", t_deep, body=hod.deepest_body[t_deep], frames_penetrating=int((hod.depth > 0).sum())))
    else:
        checks.append(not_evaluated("human_object_penetration", th.max_human_object_penetration_mm, "mm", no_skin))
    per_frame["human_object_penetration_mm"] = _series(hod.depth, 1000)
    per_frame["human_object_min_distance_mm"] = _series(hod.min_distance, 1000)
    lap("penetration_mesh")

    step = int(th.volume_every_n_frames)
    vframes = sorted(set(range(0, T, step)) | {t_deep})
    if skin and hulls:
        vol = penetration_volume(traj, human, hulls, vframes, progress)
        k = int(np.argmax(vol))
        checks.append(_le("penetration_volume", 1e6 * float(vol.max()), th.max_penetration_volume_cm3, "cm3",
                          vframes[k], sampled_frames=len(vframes)))
    else:
        vframes, vol = [], np.zeros(0)
        checks.append(not_evaluated("penetration_volume", th.max_penetration_volume_cm3, "cm3",
                                    no_skin if not skin else "the object has no collision hulls (object_hull_NN)"))
    lap("penetration_volume")

    fl = floor_penetration(traj, human, obj, body_names)
    th_ = int(np.argmax(fl.human_depth))
    if skin:
        checks.append(_le("human_floor_penetration", 1000 * fl.human_depth.max(), th.max_human_floor_penetration_mm,
                          "mm", th_, body=fl.human_lowest_body[th_],
                          lowest_height_mm=1000 * float(fl.human_lowest.min())))
    else:
        checks.append(not_evaluated("human_floor_penetration", th.max_human_floor_penetration_mm, "mm", no_skin))
    to_ = int(np.argmax(fl.object_depth))
    if len(obj.vertices):
        checks.append(_le("object_floor_penetration", 1000 * fl.object_depth.max(),
                          th.max_object_floor_penetration_mm, "mm", to_,
                          lowest_height_mm=1000 * float(fl.object_lowest.min())))
    else:
        checks.append(not_evaluated("object_floor_penetration", th.max_object_floor_penetration_mm, "mm",
                                    "the object has no mesh vertices"))
    per_frame["human_floor_penetration_mm"] = _series(fl.human_depth, 1000)
    per_frame["object_floor_penetration_mm"] = _series(fl.object_depth, 1000)

    sp = self_penetration(model, motion.qpos, human_ids, progress)
    ts = int(np.argmax(sp.depth))
    if sp.num_pairs:
        checks.append(_le("self_penetration", 1000 * sp.depth.max(), th.max_self_penetration_mm, "mm", ts,
                          pair=sp.pair[ts], pairs_tested=sp.num_pairs))
    else:
        checks.append(not_evaluated("self_penetration", th.max_self_penetration_mm, "mm",
                                    "no pair of human collision geoms is allowed to collide"))
    per_frame["self_penetration_mm"] = _series(sp.depth, 1000)
    lap("floor_self")

    # --- contact
    cd = th.contact_distance_mm / 1000.0
    cs = contact_mod.contact_summary(hod, motion.contact_names, motion.contact_labels, cd)
    metrics["contact_ratio"] = cs.contact_ratio
    checks.append(_contact_labels_check(cs, motion.contact_names, th.min_contact_label_agreement_frac))
    for c, g in enumerate(motion.contact_names):
        per_frame[f"contact_distance_mm/{g}"] = _series(cs.group_distance[:, c], 1000)
        per_frame[f"contact_label/{g}"] = [int(v) for v in motion.contact_labels[:, c]]
    checks.append(_anchor_check(run, traj, obj_id, th.max_anchor_distance_mm, per_frame))
    lap("contact")

    # --- skating, limits, jitter
    named = {n: traj.xpos[:, mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, n)]
             for n in ("left_ankle", "right_ankle", "left_foot", "right_foot") if n in motion.body_names}
    sk = foot_skating(named, fps, ankle_height=th.skate_ankle_height_m, toe_height=th.skate_toe_height_m,
                      skate_height=th.skate_height_m, skate_speed=th.skate_speed_m_s)
    feet = [named[n] for n in TOES if n in named]
    planted = int(np.any([p[:, 2] < th.skate_height_m for p in feet], axis=0).sum()) if feet else 0
    if not feet:
        checks.append(not_evaluated("foot_skating", th.max_skate_ratio_frac, "fraction",
                                    "the motion has no left_foot / right_foot joint"))
    elif T < 2:
        checks.append(not_evaluated("foot_skating", th.max_skate_ratio_frac, "fraction",
                                    "fewer than 2 frames: no foot speed"))
    elif not planted:
        checks.append(not_evaluated("foot_skating", th.max_skate_ratio_frac, "fraction",
                                    f"no foot is ever lower than skate_height_m ({th.skate_height_m:g} m): "
                                    "no planted foot to skate",
                                    lowest_foot_m=float(min(p[:, 2].min() for p in feet))))
    else:
        checks.append(_le("foot_skating", sk.ratio, th.max_skate_ratio_frac, "fraction", None,
                          omomo_foot_sliding_mm=sk.omomo_sliding_mm, per_joint_mm=sk.per_joint_mm,
                          mean_skate_speed_m_s=sk.mean_speed, planted_frames=planted))
    per_frame["foot_skating"] = [int(v) for v in sk.skating_frames]

    jl, jl_names = joint_limit_violation(model, motion.qpos)
    tj = int(np.argmax(jl))
    if any(_limited(model, j) for j in range(model.njnt)):
        checks.append(_le("joint_limits", float(np.rad2deg(jl.max())), th.max_joint_limit_violation_deg, "deg", tj,
                          joint=jl_names[tj], frames_violating=int((jl > 1e-9).sum())))
    else:
        checks.append(not_evaluated("joint_limits", th.max_joint_limit_violation_deg, "deg",
                                    "the scene has no limited hinge or slide joint"))
    per_frame["joint_limit_violation_deg"] = _series(np.rad2deg(jl))

    acc_h = accelerations(traj.xpos[:, human_ids], fps)
    acc_o = accelerations(traj.xpos[:, obj_id], fps)
    few = "fewer than 3 frames: no second difference"
    if acc_h.size:
        th_i = np.unravel_index(int(np.argmax(acc_h)), acc_h.shape)
        checks.append(_le("human_jitter", float(acc_h.max()), th.max_human_acceleration_m_s2, "m/s^2",
                          int(th_i[0]) + 1, body=motion.body_names[int(th_i[1])], mean_m_s2=float(acc_h.mean())))
        per_frame["human_max_acceleration_m_s2"] = [None] + _series(acc_h.max(axis=1)) + [None]
    else:
        checks.append(not_evaluated("human_jitter", th.max_human_acceleration_m_s2, "m/s^2",
                                    few if T < 3 else "the motion has no human body"))
    if acc_o.size:
        to_i = int(np.argmax(acc_o))
        checks.append(_le("object_jitter", float(acc_o.max()), th.max_object_acceleration_m_s2, "m/s^2", to_i + 1,
                          mean_m_s2=float(acc_o.mean())))
        per_frame["object_acceleration_m_s2"] = [None] + _series(acc_o) + [None]
    else:
        checks.append(not_evaluated("object_jitter", th.max_object_acceleration_m_s2, "m/s^2", few))
    lap("skating_limits_jitter")

    # --- dynamics
    root = human_ids[0] if human_ids else 0
    res = residual_wrenches(model, traj, human, obj, hod, root, obj_id, mu=th.friction_coefficient,
                            support_distance=th.support_distance_m, progress=progress)
    rf = res.root_force_frac
    no_acc = "fewer than 3 frames: no acceleration" if T < 3 else None
    if no_acc or not len(free_dofs(model, root)):
        checks.append(not_evaluated("root_residual", th.max_root_residual_force_frac, "fraction of m g",
                                    no_acc or "the human root has no free joint"))
    else:
        checks.append(_le("root_residual", float(rf.mean()), th.max_root_residual_force_frac, "fraction of m g",
                          int(np.argmax(rf)), max_frac=float(rf.max()), mean_torque_n_m=float(res.root_torque.mean()),
                          max_torque_n_m=float(res.root_torque.max()), human_weight_n=res.human_weight,
                          mean_required_root_force_frac=float((res.root_force_required / res.human_weight).mean())))
    of = res.object_force_frac
    object_free = len(free_dofs(model, obj_id)) > 0
    if no_acc or not object_free or res.object_weight <= 0:
        checks.append(not_evaluated("object_residual", th.max_object_residual_force_frac, "fraction of m g",
                                    no_acc or ("the object has no free joint" if not object_free
                                               else "the object has no mass")))
    else:
        checks.append(_le("object_residual", float(of.mean()), th.max_object_residual_force_frac, "fraction of m g",
                          int(np.argmax(of)), max_frac=float(of.max()), mean_torque_n_m=float(res.object_torque.mean()),
                          object_weight_n=res.object_weight))
    per_frame["root_residual_force_frac"] = _series(rf)
    per_frame["object_residual_force_frac"] = _series(of)
    lap("dynamics")

    drift = None
    if T < 2 or not object_free:
        checks.append(not_evaluated("object_drift", th.max_object_drift_cm, "cm",
                                    "fewer than 2 frames: nothing to simulate" if T < 2
                                    else "the object has no free joint to simulate"))
    else:
        drift = simulate_object(model, motion.qpos, fps, human_ids, obj_id, progress)
        td = int(np.argmax(drift.position))
        checks.append(_le("object_drift", 100 * drift.max_position, th.max_object_drift_cm, "cm", td,
                          final_cm=100 * drift.final_position, max_angle_deg=float(np.rad2deg(drift.angle.max())),
                          sim_timestep_s=drift.timestep, sim_steps=drift.steps))
        per_frame["object_drift_cm"] = _series(drift.position, 100)
    lap("simulation")

    metrics.update({
        "human_mass_kg": float(model.body_subtreemass[root]), "object_mass_kg": float(model.body_subtreemass[obj_id]),
        "human_vertices": human.num_vertices, "object_vertices": int(len(obj.vertices)),
        "object_faces": int(len(obj.faces)), "object_hulls": len(hulls),
        "omomo_foot_sliding_mm": sk.omomo_sliding_mm, "mean_skate_speed_m_s": sk.mean_speed,
        "object_drift_final_cm": 100 * drift.final_position if drift is not None else None,
        "mean_human_acceleration_m_s2": float(acc_h.mean()) if acc_h.size else None,
    })
    passed, failed, skipped = outcome(checks)
    return {
        "format": FORMAT, "version": VERSION, "run": str(run.path), "frames": T, "fps": fps,
        "passed": passed, "failed": failed, "not_evaluated": skipped,
        "checks": {c.name: c.as_dict() for c in checks},
        "metrics": _clean(metrics),
        "per_frame": per_frame,
        "sampled": {"volume_frames": vframes, "penetration_volume_cm3": _series(vol, 1e6)},
        "definitions": DEFINITIONS, "thresholds": th.as_dict(),
        "units": "lengths in the unit named by each key (mm, cm, cm3); world Z-up, floor z = 0; SI otherwise",
        "timings_s": timings,
    }


def outcome(checks: list[Check]) -> tuple[bool, list[str], list[str]]:
    """(passed, failed names, not-evaluated names): passed when no evaluated check fails and one was evaluated."""
    failed = [c.name for c in checks if c.status == "fail"]
    skipped = [c.name for c in checks if c.status == "not_evaluated"]
    return not failed and len(skipped) < len(checks), failed, skipped


def _limited(model: mujoco.MjModel, j: int) -> bool:
    return (int(model.jnt_type[j]) in (mujoco.mjtJoint.mjJNT_HINGE, mujoco.mjtJoint.mjJNT_SLIDE)
            and bool(model.jnt_limited[j]))


def _contact_labels_check(cs: contact_mod.ContactSummary, groups: tuple[str, ...], threshold: float) -> Check:
    """contact_labels: agreement of the measured touch state with the labels (not evaluated rules: module docstring)."""
    name, unit = "contact_labels", "fraction"
    if not groups:
        return not_evaluated(name, threshold, unit, "the motion has no contact groups", ">=")
    unknown = [g for g, ok in zip(groups, cs.measurable) if not ok]
    if cs.label_agreement is None:
        return not_evaluated(name, threshold, unit, "no contact group names a human body of the scene", ">=",
                             groups=list(groups))
    if cs.events == 0:
        return not_evaluated(name, threshold, unit, "no frame is labelled in contact and none is measured touching",
                             ">=", groups=list(groups), contact_ratio=cs.contact_ratio)
    return Check(name, cs.label_agreement >= threshold, cs.label_agreement, threshold, unit, ">=", None,
                 {"groups": list(groups), "mismatched_frames": cs.mismatched_frames, "contact_ratio": cs.contact_ratio,
                  "contact_samples": cs.events, **({"unmeasured_groups": unknown} if unknown else {})})


def _anchor_check(run, traj, obj_id: int, threshold: float, per_frame: dict[str, list]) -> Check:
    """anchor_contacts from ``RUN/contacts.json`` (not evaluated rules: module docstring)."""
    name, unit = "anchor_contacts", "mm"
    if run.contacts_file is None:
        return not_evaluated(name, threshold, unit, "no RUN/contacts.json")
    from anchorhoi_sim.contacts import read_contacts

    model, motion = run.model, run.motion
    contacts = read_contacts(run.contacts_file)
    ids = {b: mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, b) for b in motion.body_names}
    ad = contact_mod.anchor_distances(traj, contacts, ids, obj_id, motion.contact_names, motion.contact_labels)
    if not ad.bodies:
        return not_evaluated(name, threshold, unit, "contacts.json has no pair on a body of the scene",
                             pairs_in_file=len(contacts.pairs))
    per_frame["anchor_distance_mm"] = _series(ad.per_frame_mean, 1000)
    if not ad.engaged.any():
        return not_evaluated(name, threshold, unit,
                             "no frame engages a pair: its body's contact label is 0 in every frame", pairs=len(ad.bodies))
    return _le(name, 1000 * ad.mean_engaged, threshold, unit, None, pairs=len(ad.bodies),
               max_engaged_mm=1000 * ad.max_engaged,
               engaged_frames=int(ad.engaged.any(axis=1).sum()))
