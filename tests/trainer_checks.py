"""Read exports the way the trainers' own code reads them and measure what it gets (shared by
tests/test_trainer_formats.py, which asserts on the numbers, and examples/interop_formats.py, which
prints them). Each function cites the consumer code whose access pattern it follows."""

from __future__ import annotations

import importlib.util
import json
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

import mujoco
import numpy as np

from anchorhoi_sim.conventions import R_YUP_FROM_ZUP, R_ZUP_FROM_YUP, axis_angle_to_mat, quat_to_mat
from anchorhoi_sim.export.phc import MUJOCO_JOINT_NAMES, SMPL_BONE_NAMES, SMPL_JOINT_NAMES, SMPL_NEUTRAL_J0
from anchorhoi_sim.run_dir import open_run

CONSUMER = Path(__file__).resolve().parent / "consumers" / "phc_motion_lib.py"
#: SMPL's kinematic tree (SMPL order), as PHC's / SMPLSim's SMPL parsers have it.
SMPL_PARENTS = (-1, 0, 0, 0, 1, 2, 3, 4, 5, 6, 7, 8, 9, 9, 9, 12, 13, 14, 16, 17, 18, 19, 20, 21)


def move_whole_body(run_dir: Path, fps: float = 30.0) -> None:
    """Rewrite ``run_dir/motion.npz`` so the whole body moves: the root travels, turns and tilts and
    every hinge swings within its range (exports must carry all of it)."""
    from runs import save_run

    r = open_run(run_dir)
    model, q = r.model, r.motion.qpos.copy()
    s = np.linspace(0.0, 1.0, len(q))
    rng = np.random.default_rng(7)
    adr = model.joint("root").qposadr[0]
    q[:, adr:adr + 3] += np.stack([0.6 * s, -0.3 * s, 0.05 * np.sin(3 * s)], 1)
    yaw, tilt = 1.2 * s + 0.4, 0.25 * np.sin(2 * s)
    q[:, adr + 3:adr + 7] = np.stack([np.cos(yaw / 2) * np.cos(tilt / 2), -np.sin(yaw / 2) * np.sin(tilt / 2),
                                      np.cos(yaw / 2) * np.sin(tilt / 2), np.sin(yaw / 2) * np.cos(tilt / 2)], 1)
    for j in range(model.njnt):
        if model.jnt_type[j] == mujoco.mjtJoint.mjJNT_HINGE and model.body(model.jnt_bodyid[j]).name != "object":
            lo, hi = model.jnt_range[j]
            a = q[0, model.jnt_qposadr[j]] + 0.35 * np.sin(2 * np.pi * s + rng.uniform(0, 6)) * rng.uniform(0.3, 1)
            q[:, model.jnt_qposadr[j]] = np.clip(a, lo, hi)
    save_run(run_dir, model, q, fps)


def torch_python() -> str | None:
    """An interpreter with torch, joblib and scipy: this one, else Debian's /usr/bin/python3."""
    if all(importlib.util.find_spec(m) for m in ("torch", "joblib", "scipy")):
        return sys.executable
    debian = shutil.which("python3", path="/usr/bin")
    if debian and subprocess.run([debian, "-c", "import torch, joblib, scipy"], capture_output=True).returncode == 0:
        return debian
    return None


def world_rot(run) -> np.ndarray:
    """(T, 24, 3, 3) world rotations of the 24 SMPL joints (SMPL order; hands = wrists)."""
    m = run.motion
    names = [n if "hand" not in n else n.replace("hand", "wrist") for n in SMPL_JOINT_NAMES]
    return np.stack([quat_to_mat(m.body_quat[:, m.body_names.index(n)]) for n in names], 1)


def world_pos(run) -> np.ndarray:
    """(T, 22, 3) world positions of the 22 SMPL body joints (SMPL order)."""
    m = run.motion
    return np.stack([m.body_pos[:, m.body_names.index(n)] for n in SMPL_JOINT_NAMES[:22]], 1)


def phc_consumer(run, path: Path, python: str, yaw: float = 0.7) -> dict:
    """Run PHC's and SMPLSim's loading pattern (tests/consumers/phc_motion_lib.py, which cites it) on
    ``path`` under ``python``; returns what they loaded and their errors against ``run`` (m, matrix entries)."""
    ours = dict(zip(SMPL_BONE_NAMES, SMPL_JOINT_NAMES))
    local_t = [run.model.body(ours[n]).pos.copy() if "Hand" not in n else
               np.array([0.0, 0.08 if n.startswith("L") else -0.08, 0.0]) for n in MUJOCO_JOINT_NAMES]
    template = [R_YUP_FROM_ZUP @ t for t in local_t]            # the skeleton in SMPL's Y-up template frame
    template[0] = np.asarray(SMPL_NEUTRAL_J0)                   # row 0: the body model's pelvis J0
    with tempfile.TemporaryDirectory() as tmp:
        sk, out = Path(tmp) / "skeleton.json", Path(tmp) / "loaded.json"
        sk.write_text(json.dumps({"local_translation": [list(map(float, t)) for t in local_t],
                                  "template_offsets": [list(map(float, t)) for t in template], "yaw": yaw}))
        proc = subprocess.run([python, str(CONSUMER), str(path), str(sk), str(out)], capture_output=True, text=True,
                              timeout=300)
        if proc.returncode != 0:
            return {"loaded": False, "error": proc.stderr.strip().splitlines()[-1] if proc.stderr else "failed"}
        got = json.loads(out.read_text())
    phc = got["phc"]
    sl = slice(phc["start"], phc["end"])
    Rz = np.array([[np.cos(yaw), -np.sin(yaw), 0], [np.sin(yaw), np.cos(yaw), 0], [0, 0, 1]])
    idx = [MUJOCO_JOINT_NAMES.index(n) for n in SMPL_BONE_NAMES[:22]]
    mj = [SMPL_BONE_NAMES.index(n) for n in MUJOCO_JOINT_NAMES]
    gpos = np.asarray(phc["global_translation"])
    grot = quat_to_mat(np.asarray(phc["global_rotation"])[..., [3, 0, 1, 2]])
    spos = np.asarray(got["smplsim"]["global_translation"])
    srot = np.asarray(got["smplsim"]["global_rotation_mat"])
    return {"loaded": True, "keys": got["keys"], "types": got["types"], "dtypes": got["dtypes"],
            "fps": phc["fps"], "motion_aa_shape": tuple(phc["motion_aa"]),
            "phc_pos_err": float(np.abs(gpos[:, idx] - world_pos(run)[sl] @ Rz.T).max()),
            "phc_rot_err": float(np.abs(grot - Rz @ world_rot(run)[sl][:, mj]).max()),
            "smplsim_pos_err": float(np.abs(spos[:, idx] - world_pos(run)).max()),
            "smplsim_rot_err": float(np.abs(srot - world_rot(run)[:, mj] @ R_ZUP_FROM_YUP).max())}


def amass_consumer(run, path: Path) -> dict:
    """ZhengyiLuo/PHC scripts/data_process/convert_amass_data.py (its __main__ loop): ``dict(np.load(open(path,
    "rb"), allow_pickle=True))``, files without ``mocap_framerate`` are skipped, ``skip = int(framerate / 30)``,
    ``trans[::skip]``, ``poses[::skip, :66]`` + 6 zeros, ``betas``, ``gender``; then the SMPL rule (pelvis =
    ``trans + J0``, ``pose_aa`` composed over SMPL's tree from the Y-up template into the Z-up world)."""
    entry_data = dict(np.load(open(path, "rb"), allow_pickle=True))
    if "mocap_framerate" not in entry_data:
        return {"loaded": False, "error": "no mocap_framerate: skipped"}
    framerate = entry_data["mocap_framerate"]
    skip = int(framerate / 30)
    root_trans = entry_data["trans"][::skip, :]
    pose_aa = np.concatenate([entry_data["poses"][::skip, :66], np.zeros((root_trans.shape[0], 6))], axis=-1)
    betas, gender = entry_data["betas"], entry_data["gender"]
    N = pose_aa.shape[0]
    R = axis_angle_to_mat(pose_aa.reshape(N, 24, 3))
    world = R.copy()
    for j, p in enumerate(SMPL_PARENTS):
        if p >= 0:
            world[:, j] = world[:, p] @ R[:, j]
    pelvis = root_trans + np.asarray(entry_data["trans_j0"])
    return {"loaded": True, "frames": N, "betas_shape": betas.shape, "gender": str(gender),
            "up_axis": str(entry_data.get("up_axis")), "framerate": float(framerate),
            "trans_j0": np.asarray(entry_data["trans_j0"]).tolist(),
            "pelvis_err": float(np.abs(pelvis - world_pos(run)[:, 0]).max()),
            "rot_err": float(np.abs(world[:, :22] - world_rot(run)[:, :22] @ R_ZUP_FROM_YUP).max()),
            "beyond_body_zero": bool(np.all(entry_data["poses"][:, 66:] == 0))}


def beyondmimic_consumer(run, path: Path, sidecar: dict, start: int, end: int) -> dict:
    """HybridRobotics/whole_body_tracking scripts/csv_to_npz.py MotionLoader._load_motion: ``np.loadtxt(file,
    delimiter=",", skiprows=START - 1, max_rows=END - START + 1)`` (1-based, inclusive) as float32,
    ``motion[:, :3]``, ``motion[:, 3:7][:, [3, 0, 1, 2]]`` (x,y,z,w -> w,x,y,z), ``motion[:, 7:]``;
    ``duration = (frames - 1) / input_fps`` with ``--input_fps`` an int (the sidecar's ``fps``)."""
    m = run.motion
    motion = np.loadtxt(path, delimiter=",", skiprows=start - 1, max_rows=end - start + 1).astype(np.float32)
    adr = run.model.joint("root").qposadr[0]
    q = m.qpos[start - 1:end]
    full = np.loadtxt(path, delimiter=",")
    input_fps = int(sidecar["fps"])
    hinge = [run.model.joint(n).qposadr[0] for n in sidecar["columns"][7:]]
    return {"rows": motion.shape[0], "cols": motion.shape[1], "input_fps": input_fps,
            "pos_err": float(np.abs(motion[:, :3] - q[:, adr:adr + 3]).max()),
            "quat_err": float(np.abs(motion[:, 3:7][:, [3, 0, 1, 2]] - q[:, adr + 3:adr + 7]).max()),
            "dof_err": float(np.abs(motion[:, 7:] - q[:, hinge]).max()),
            "all_rows": full.shape[0],
            "duration_err": abs((full.shape[0] - 1) / input_fps - (m.num_frames - 1) / m.fps),
            "csv_to_npz_args": sidecar["csv_to_npz_args"]}
