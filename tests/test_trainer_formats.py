"""Trainer formats load in the trainers' own reading code: every test reads the export with the
consumer's access pattern (keys, dtypes, slicing, joint order), cited per test, not with our reader.

PHC and SMPLSim need torch: their pattern runs in ``tests/consumers/phc_motion_lib.py`` under an
interpreter that has torch, joblib and scipy (this one, or Debian's ``python3`` with
``python3-torch python3-joblib python3-scipy``, which ``.ci/run`` installs); without one it skips.
"""

from __future__ import annotations

import dataclasses
import importlib.util
import json
import shutil
import subprocess
import sys
from pathlib import Path

import mujoco
import numpy as np
import pytest

from anchorhoi_sim.conventions import R_YUP_FROM_ZUP, R_ZUP_FROM_YUP, axis_angle_to_mat, quat_to_mat
from anchorhoi_sim.export import export_run, portable_pickle
from anchorhoi_sim.export.beyondmimic import sidecar_path
from anchorhoi_sim.export.beyondmimic import write as write_csv
from anchorhoi_sim.export.common import export_data
from anchorhoi_sim.export.phc import MUJOCO_JOINT_NAMES, SMPL_BONE_NAMES, SMPL_JOINT_NAMES, SMPL_NEUTRAL_J0
from anchorhoi_sim.run_dir import open_run
from runs import make_scripted_run, save_run

CONSUMER = Path(__file__).resolve().parent / "consumers" / "phc_motion_lib.py"
#: SMPL's kinematic tree (SMPL order), as PHC's / SMPLSim's SMPL parsers have it.
SMPL_PARENTS = (-1, 0, 0, 0, 1, 2, 3, 4, 5, 6, 7, 8, 9, 9, 9, 12, 13, 14, 16, 17, 18, 19, 20, 21)


@pytest.fixture(scope="module")
def run(tmp_path_factory, hull_cache):
    """A scripted run whose whole body moves: root travelling, turning and tilting, every hinge swinging."""
    run_dir = make_scripted_run(tmp_path_factory.mktemp("trainer") / "run", hull_cache=hull_cache, frames=24)
    r = open_run(run_dir)
    model, q = r.model, r.motion.qpos.copy()
    T = len(q)
    s = np.linspace(0.0, 1.0, T)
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
    save_run(run_dir, model, q, 30.0)
    return open_run(run_dir)


def _torch_python() -> str | None:
    """An interpreter with torch, joblib and scipy: this one, else Debian's python3."""
    if all(importlib.util.find_spec(m) for m in ("torch", "joblib", "scipy")):
        return sys.executable
    debian = shutil.which("python3", path="/usr/bin")
    if debian and subprocess.run([debian, "-c", "import torch, joblib, scipy"], capture_output=True).returncode == 0:
        return debian
    return None


def _body_rest(run, name: str) -> np.ndarray:
    """Rest offset of body ``name`` from its parent body, m (body frames are world-aligned at rest)."""
    return run.model.body(name).pos.copy()


def _world_rot(run) -> np.ndarray:
    """(T, 24, 3, 3) world rotations of the 24 SMPL joints (SMPL order; hands = wrists)."""
    m = run.motion
    names = [n if "hand" not in n else n.replace("hand", "wrist") for n in SMPL_JOINT_NAMES]
    return np.stack([quat_to_mat(m.body_quat[:, m.body_names.index(n)]) for n in names], 1)


def _world_pos(run) -> np.ndarray:
    m = run.motion
    return np.stack([m.body_pos[:, m.body_names.index(n)] for n in SMPL_JOINT_NAMES[:22]], 1)


def test_phc_pickle_references_only_numpy_array_and_torch_from_numpy(run, tmp_path):
    """What lets PHC's numpy-1.x / torch stack unpickle it: no numpy-2-only module names, no classes of ours."""
    path = export_run(run, "phc", tmp_path / "sit_clip.v2.pkl")
    raw = path.read_bytes()
    assert portable_pickle.globals_referenced(raw) == {("numpy", "array"), ("torch", "from_numpy")}
    (key, entry), = portable_pickle.loads(raw).items()
    assert key == "sit_clip"                                    # the file name up to its first dot


def test_phc_motion_lib_loads_the_export_with_torch(run, tmp_path):
    """ZhengyiLuo/PHC phc/utils/motion_lib_smpl.py MotionLibSMPL.load_motion_with_skeleton and
    phc/utils/motion_lib_base.py MotionLibBase.load_data / load_motions; ZhengyiLuo/SMPLSim
    smpl_sim/smpllib/motion_lib_smpl.py MotionLibSMPL.load_motion_with_skeleton with
    smpl_sim/smpllib/torch_smpl_humanoid_batch.py Humanoid_Batch.fk_batch (see tests/consumers/)."""
    python = _torch_python()
    if python is None:
        pytest.skip("no interpreter with torch, joblib and scipy (Debian: apt-get install python3-torch "
                    "python3-joblib python3-scipy)")
    path = export_run(run, "phc", tmp_path / "motion_phc.pkl")
    ours = dict(zip(SMPL_BONE_NAMES, SMPL_JOINT_NAMES))
    local_t = []
    for n in MUJOCO_JOINT_NAMES:
        local_t.append(_body_rest(run, ours[n]) if "Hand" not in n else np.array([0.0, 0.08 * np.sign(
            0.5 - n.startswith("R")), 0.0]))
    template = [R_YUP_FROM_ZUP @ t for t in local_t]
    template[0] = np.asarray(SMPL_NEUTRAL_J0)                   # the body model's pelvis J0
    yaw = 0.7
    sk = {"local_translation": [list(map(float, t)) for t in local_t],
          "template_offsets": [list(map(float, t)) for t in template], "yaw": yaw}
    (tmp_path / "sk.json").write_text(json.dumps(sk))
    out = tmp_path / "loaded.json"
    proc = subprocess.run([python, str(CONSUMER), str(path), str(tmp_path / "sk.json"), str(out)],
                          capture_output=True, text=True, timeout=240)
    assert proc.returncode == 0, proc.stderr[-2000:]
    got = json.loads(out.read_text())
    assert got["keys"] == ["motion_phc"]
    assert got["types"]["root_trans_offset"] == "Tensor" and got["dtypes"]["root_trans_offset"] == "torch.float64"
    for k in ("pose_aa", "pose_quat_global", "pose_quat", "trans", "beta"):
        assert got["dtypes"][k] == "float64", k
    T = run.motion.num_frames
    phc = got["phc"]
    sl = slice(phc["start"], phc["end"])
    assert phc["fps"] == 30 and tuple(phc["motion_aa"]) == (T, 72)
    # PHC's forward kinematics from pose_quat_global (MuJoCo order) lands on our bodies, turned by the yaw.
    Rz = np.array([[np.cos(yaw), -np.sin(yaw), 0], [np.sin(yaw), np.cos(yaw), 0], [0, 0, 1]])
    gpos = np.asarray(phc["global_translation"])
    idx = [MUJOCO_JOINT_NAMES.index(n) for n in SMPL_BONE_NAMES[:22]]
    np.testing.assert_allclose(gpos[:, idx], _world_pos(run)[sl] @ Rz.T, atol=1e-6)
    grot = np.asarray(phc["global_rotation"])                  # x,y,z,w
    want = Rz @ _world_rot(run)[sl][:, [SMPL_BONE_NAMES.index(n) for n in MUJOCO_JOINT_NAMES]]
    np.testing.assert_allclose(quat_to_mat(grot[..., [3, 0, 1, 2]]), want, atol=1e-6)
    # SMPLSim: trans + J0 is the pelvis; the SMPL-order pose_aa rotates the Y-up template onto our bodies.
    spos = np.asarray(got["smplsim"]["global_translation"])
    np.testing.assert_allclose(spos[:, idx], _world_pos(run), atol=2e-5)
    srot = np.asarray(got["smplsim"]["global_rotation_mat"])
    want = _world_rot(run)[:, [SMPL_BONE_NAMES.index(n) for n in MUJOCO_JOINT_NAMES]] @ R_ZUP_FROM_YUP
    np.testing.assert_allclose(srot, want, atol=2e-5)


def test_amass_keys_load_in_phcs_amass_converter(run, tmp_path):
    """ZhengyiLuo/PHC scripts/data_process/convert_amass_data.py (its __main__ loop): ``dict(np.load(open(path,
    "rb"), allow_pickle=True))``, skips files without ``mocap_framerate``, ``skip = int(framerate / 30)``,
    ``trans[::skip]``, ``poses[::skip, :66]`` + 6 zeros, ``betas``, ``gender``; SMPL puts the pelvis at
    ``trans + J0`` and composes ``pose_aa`` over SMPL's tree from a Y-up template into the Z-up world."""
    path = export_run(run, "npz", tmp_path / "motion_smplx.npz")
    entry_data = dict(np.load(open(path, "rb"), allow_pickle=True))
    assert "mocap_framerate" in entry_data
    framerate = entry_data["mocap_framerate"]
    skip = int(framerate / 30)
    root_trans = entry_data["trans"][::skip, :]
    pose_aa = np.concatenate([entry_data["poses"][::skip, :66], np.zeros((root_trans.shape[0], 6))], axis=-1)
    betas, gender = entry_data["betas"], entry_data["gender"]
    N = pose_aa.shape[0]
    assert N == run.motion.num_frames and betas.shape == (16,) and str(gender) == "neutral"
    assert str(entry_data["up_axis"]) == "z" and float(entry_data["mocap_frame_rate"]) == 30.0
    pelvis = root_trans + np.asarray(entry_data["trans_j0"])
    np.testing.assert_allclose(pelvis, _world_pos(run)[:, 0], atol=1e-9)
    np.testing.assert_allclose(entry_data["trans_j0"], SMPL_NEUTRAL_J0)
    R = axis_angle_to_mat(pose_aa.reshape(N, 24, 3))
    world = R.copy()
    for j, p in enumerate(SMPL_PARENTS):
        if p >= 0:
            world[:, j] = world[:, p] @ R[:, j]
    np.testing.assert_allclose(world[:, :22], _world_rot(run)[:, :22] @ R_ZUP_FROM_YUP, atol=1e-6)
    np.testing.assert_array_equal(entry_data["poses"][:, 66:], 0.0)
    np.testing.assert_array_equal(entry_data["pose_body"], entry_data["poses"][:, 3:66])


def test_beyondmimic_csv_to_npz_frame_range_and_fps(run, tmp_path):
    """HybridRobotics/whole_body_tracking scripts/csv_to_npz.py MotionLoader._load_motion: ``np.loadtxt(file,
    delimiter=",", skiprows=START - 1, max_rows=END - START + 1)`` (1-based, inclusive), ``motion[:, :3]``,
    ``motion[:, 3:7][:, [3, 0, 1, 2]]`` (x,y,z,w -> w,x,y,z), ``motion[:, 7:]``; ``duration = (frames - 1) /
    input_fps`` with ``--input_fps`` an int (the sidecar's ``fps``)."""
    path = export_run(run, "csv", tmp_path / "motion.csv")
    meta = json.loads(sidecar_path(path).read_text())
    m, T = run.motion, run.motion.num_frames
    start, end = 11, 20
    motion = np.loadtxt(path, delimiter=",", skiprows=start - 1, max_rows=end - start + 1).astype(np.float32)
    adr = run.model.joint("root").qposadr[0]
    np.testing.assert_allclose(motion[:, :3], m.qpos[start - 1:end, adr:adr + 3], atol=1e-6)
    np.testing.assert_allclose(motion[:, 3:7][:, [3, 0, 1, 2]], m.qpos[start - 1:end, adr + 3:adr + 7], atol=1e-6)
    assert motion.shape == (end - start + 1, 7 + 63) and meta["columns"][7:] == list(export_data(run).hinge_names)
    full = np.loadtxt(path, delimiter=",")
    input_fps = int(meta["fps"])
    assert full.shape == (T, 70) and f"--input_fps {input_fps}" in meta["csv_to_npz_args"]
    assert (full.shape[0] - 1) / input_fps == pytest.approx((T - 1) / m.fps)
    # a fractional rate is resampled to the integer rate csv_to_npz can be told, over the same duration
    data = dataclasses.replace(export_data(run), fps=29.97)
    out = write_csv(data, tmp_path / "ntsc.csv")
    meta = json.loads(sidecar_path(out).read_text())
    rows = np.loadtxt(out, delimiter=",")
    assert meta["fps"] == 30 and meta["resampled"] and meta["frames"] == len(rows)
    assert abs((len(rows) - 1) / meta["fps"] - (T - 1) / 29.97) < 1 / 30
    np.testing.assert_allclose(rows[0], full[0], atol=1e-12)
