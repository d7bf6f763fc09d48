"""Trainer formats load in the trainers' own reading code: each test reads the export with the
consumer's access pattern (keys, dtypes, slicing, joint order), cited where it is written
(tests/trainer_checks.py, tests/consumers/phc_motion_lib.py), not with our reader.

PHC and SMPLSim need torch: their pattern runs under an interpreter that has torch, joblib and scipy
(this one, or Debian's ``python3`` with ``python3-torch python3-joblib python3-scipy``, which
``.ci/run`` installs); without one that test skips.
"""

from __future__ import annotations

import dataclasses
import json
import shutil

import numpy as np
import pytest

from anchorhoi_sim.export import export_run, portable_pickle
from anchorhoi_sim.export.beyondmimic import sidecar_path
from anchorhoi_sim.export.beyondmimic import write as write_csv
from anchorhoi_sim.export.common import export_data
from anchorhoi_sim.export.phc import SMPL_NEUTRAL_J0
from anchorhoi_sim.run_dir import open_run
from trainer_checks import amass_consumer, beyondmimic_consumer, move_whole_body, phc_consumer, torch_python


@pytest.fixture(scope="module")
def run(tmp_path_factory, scripted_run_dir):
    """The scripted run with its whole body moving (root travelling, turning, tilting; every hinge swinging)."""
    run_dir = tmp_path_factory.mktemp("trainer") / "run"
    shutil.copytree(scripted_run_dir, run_dir)
    move_whole_body(run_dir)
    return open_run(run_dir)


def test_phc_pickle_references_only_numpy_array_and_torch_from_numpy(run, tmp_path):
    """What lets PHC's numpy-1.x / torch stack unpickle it: no numpy-2-only module names, no classes of ours."""
    path = export_run(run, "phc", tmp_path / "sit_clip.v2.pkl")
    raw = path.read_bytes()
    assert portable_pickle.globals_referenced(raw) == {("numpy", "array"), ("torch", "from_numpy")}
    (key, _), = portable_pickle.loads(raw).items()
    assert key == "sit_clip"                                    # the file name up to its first dot


def test_phc_and_smplsim_motion_libs_load_the_export(run, tmp_path):
    """ZhengyiLuo/PHC phc/utils/motion_lib_smpl.py MotionLibSMPL.load_motion_with_skeleton and
    phc/utils/motion_lib_base.py MotionLibBase.load_data / load_motions; ZhengyiLuo/SMPLSim
    smpl_sim/smpllib/motion_lib_smpl.py MotionLibSMPL.load_motion_with_skeleton with
    smpl_sim/smpllib/torch_smpl_humanoid_batch.py Humanoid_Batch.fk_batch (tests/consumers/phc_motion_lib.py)."""
    python = torch_python()
    if python is None:
        pytest.skip("no interpreter with torch, joblib and scipy (Debian: apt-get install python3-torch "
                    "python3-joblib python3-scipy)")
    got = phc_consumer(run, export_run(run, "phc", tmp_path / "motion_phc.pkl"), python)
    assert got["loaded"], got.get("error")
    assert got["keys"] == ["motion_phc"]
    assert got["types"]["root_trans_offset"] == "Tensor" and got["dtypes"]["root_trans_offset"] == "torch.float64"
    for k in ("pose_aa", "pose_quat_global", "pose_quat", "trans", "beta"):
        assert got["dtypes"][k] == "float64", k
    assert got["fps"] == 30 and got["motion_aa_shape"] == (run.motion.num_frames, 72)
    # PHC's skeleton forward kinematics from pose_quat_global (MuJoCo order) lands on our bodies (turned by
    # its heading randomisation); SMPLSim's from trans + J0 and the SMPL-order pose_aa does too.
    assert got["phc_pos_err"] < 1e-6 and got["phc_rot_err"] < 1e-6
    assert got["smplsim_pos_err"] < 2e-5 and got["smplsim_rot_err"] < 2e-5           # SMPLSim casts to float32


def test_amass_keys_load_in_phcs_amass_converter(run, tmp_path):
    """ZhengyiLuo/PHC scripts/data_process/convert_amass_data.py, its __main__ loop (tests/trainer_checks.py)."""
    got = amass_consumer(run, export_run(run, "npz", tmp_path / "motion_smplx.npz"))
    assert got["loaded"], got.get("error")
    assert got["frames"] == run.motion.num_frames and got["betas_shape"] == (16,) and got["gender"] == "neutral"
    assert got["up_axis"] == "z" and got["framerate"] == 30.0 and got["trans_j0"] == list(SMPL_NEUTRAL_J0)
    assert got["pelvis_err"] < 1e-9 and got["rot_err"] < 1e-6 and got["beyond_body_zero"]


def test_beyondmimic_csv_to_npz_frame_range_and_fps(run, tmp_path):
    """HybridRobotics/whole_body_tracking scripts/csv_to_npz.py MotionLoader._load_motion (tests/trainer_checks.py)."""
    path = export_run(run, "csv", tmp_path / "motion.csv")
    meta = json.loads(sidecar_path(path).read_text())
    got = beyondmimic_consumer(run, path, meta, 5, 10)
    assert (got["rows"], got["cols"]) == (6, 70)                 # frames 5..10, 1-based and inclusive
    assert got["pos_err"] < 1e-6 and got["quat_err"] < 1e-6 and got["dof_err"] < 1e-6
    assert got["all_rows"] == run.motion.num_frames and got["duration_err"] < 1e-12
    assert f"--input_fps {got['input_fps']}" in got["csv_to_npz_args"]
    # a fractional rate is resampled to the integer rate csv_to_npz can be told, over the same duration
    T = run.motion.num_frames
    out = write_csv(dataclasses.replace(export_data(run), fps=29.97), tmp_path / "ntsc.csv")
    meta = json.loads(sidecar_path(out).read_text())
    rows = np.loadtxt(out, delimiter=",")
    assert meta["fps"] == 30 and meta["resampled"] and meta["frames"] == len(rows)
    assert abs((len(rows) - 1) / meta["fps"] - (T - 1) / 29.97) < 1 / 30
    np.testing.assert_allclose(rows[0], np.loadtxt(path, delimiter=",")[0], atol=1e-12)
