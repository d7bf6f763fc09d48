"""``anchorhoi-sim export``: every format round-trips (write, read, equal to 1e-6), the SMPL-X / PHC
parameters reproduce the body poses, the MJCF keyframes load in MuJoCo, and bad input is one line."""

from __future__ import annotations


import mujoco
import numpy as np
import pytest

import anchorhoi_sim.cli as cli
from anchorhoi_sim.avatar.skeleton import BODY_JOINT_NAMES, BODY_PARENTS
from anchorhoi_sim.conventions import R_YUP_FROM_ZUP, R_ZUP_FROM_YUP, axis_angle_to_mat, quat_to_mat
from anchorhoi_sim.export import FORMATS, export_run, read_export
from anchorhoi_sim.run_dir import open_run
from runs import MALFORMED, assert_keys_follow_motion, make_scripted_run, malformed_run, tree_state

TOL = 1e-6
OUT_NAMES = {"npz": "motion.npz", "mjcf-keyframes": "keyframes.xml", "csv": "motion.csv", "phc": "motion.pkl",
             "intermimic": "hoi.npz", "obj": "meshes", "gltf": "motion.glb"}



@pytest.fixture(scope="module")
def run_path(tmp_path_factory, hull_cache):
    return make_scripted_run(tmp_path_factory.mktemp("export") / "run", hull_cache=hull_cache, frames=20)


@pytest.fixture(scope="module")
def run(run_path):
    return open_run(run_path)


def _qpos_from(run, root_pos, root_quat, hinges, obj_pos=None, obj_quat=None) -> np.ndarray:
    """Rebuild MuJoCo qpos from exported human (and object) columns."""
    m = run.model
    q = run.motion.qpos.copy()
    r = m.joint("root").qposadr[0]
    q[:, r:r + 3], q[:, r + 3:r + 7] = root_pos, root_quat
    cols = [m.joint(j).qposadr[0] for j in range(m.njnt) if m.jnt_type[j] == mujoco.mjtJoint.mjJNT_HINGE]
    q[:, cols] = hinges
    if obj_pos is not None:
        o = m.joint("object_root").qposadr[0]
        q[:, o:o + 3], q[:, o + 3:o + 7] = obj_pos, obj_quat
    return q


def _same_rotation(qa: np.ndarray, qb: np.ndarray, tol: float = TOL) -> None:
    np.testing.assert_allclose(quat_to_mat(qa), quat_to_mat(qb), atol=tol)


def test_every_format_is_listed():
    assert set(FORMATS) == set(OUT_NAMES)


def test_format_table_matches_its_modules():
    """The format table (read without importing the writers) says what each writer module says."""
    for fmt, spec in FORMATS.items():
        assert spec.suffixes == getattr(spec.code, "SUFFIXES", ()), fmt
        assert spec.read is spec.code.read


@pytest.mark.parametrize("fmt", list(OUT_NAMES))
def test_round_trip(run, tmp_path, fmt):
    m = run.motion
    path = export_run(run, fmt, tmp_path / OUT_NAMES[fmt])
    got = read_export(fmt, path)
    T = m.num_frames
    if fmt == "npz":
        np.testing.assert_allclose(got["qpos"], m.qpos, atol=TOL)
        np.testing.assert_allclose(got["body_pos"], m.body_pos, atol=TOL)
        np.testing.assert_allclose(got["body_quat"], m.body_quat, atol=TOL)
        np.testing.assert_allclose(got["object_pos"], m.object_pos, atol=TOL)
        assert got["qvel"].shape == (T, run.model.nv) and float(got["fps"]) == m.fps
        assert str(got["quat_order"]) == "wxyz" and "Y-up" in str(got["conventions"])
        np.testing.assert_array_equal(got["contact_labels"], m.contact_labels)
    elif fmt == "mjcf-keyframes":
        assert_keys_follow_motion(run.model, got["qpos"], m.qpos)
        np.testing.assert_allclose(got["time"], np.arange(T) / m.fps, atol=TOL)
    elif fmt == "csv":
        np.testing.assert_allclose(_qpos_from(run, got["root_pos"], got["root_quat"], got["hinge_qpos"]), m.qpos,
                                   atol=TOL)
        assert got["fps"] == m.fps and got["columns"][3:7] == ["root_qx", "root_qy", "root_qz", "root_qw"]
        assert np.loadtxt(path, delimiter=",").shape == (T, 7 + 63)     # BeyondMimic's loader skips '#' lines
    elif fmt == "phc":
        q = _qpos_from(run, got["root_trans_offset"], got["root_quat"], got["dof"], got["object_pos"],
                       got["object_quat"])
        np.testing.assert_allclose(q, m.qpos, atol=TOL)
        assert got["pose_aa"].shape == (T, 72) and got["fps"] == 30
    elif fmt == "intermimic":
        b = got["blocks"]
        q = _qpos_from(run, b["root_pos"], b["root_rot"][:, [3, 0, 1, 2]], b["dof_pos"], b["obj_pos"],
                       b["obj_rot"][:, [3, 0, 1, 2]])
        np.testing.assert_allclose(q, m.qpos, atol=TOL)
        idx = [m.body_names.index(n) for n in BODY_JOINT_NAMES]
        np.testing.assert_allclose(b["body_pos"].reshape(T, -1, 3), m.body_pos[:, idx], atol=TOL)
        assert got["hoi_data"].shape == (T, len(got["columns"])) == (T, 261)
        np.testing.assert_array_equal(b["contact_human"][:, BODY_JOINT_NAMES.index("left_wrist")], 1.0)
    elif fmt == "obj":
        data = mujoco.MjData(run.model)
        for t in (0, T - 1):
            data.qpos[:] = m.qpos[t]
            mujoco.mj_kinematics(run.model, data)
            g = run.model.geom("object_visual").id
            mid = run.model.geom_dataid[g]
            v = run.model.mesh_vert[run.model.mesh_vertadr[mid]:run.model.mesh_vertadr[mid] + run.model.mesh_vertnum[mid]]
            np.testing.assert_allclose(got["object"][t], data.geom_xpos[g] + v @ data.geom_xmat[g].reshape(3, 3).T,
                                       atol=TOL)
        assert len(got["human"]) == T and got["human"][0].shape[0] > 10000
        assert got["human_faces"].max() < got["human"][0].shape[0]
    elif fmt == "gltf":
        nodes = got["nodes"]
        np.testing.assert_allclose(got["times"], np.arange(T) / m.fps, atol=TOL)
        for b, name in enumerate(m.body_names):
            np.testing.assert_allclose(nodes[name]["translation"], m.body_pos[:, b], atol=TOL)
            _same_rotation(nodes[name]["rotation"], m.body_quat[:, b])
        np.testing.assert_allclose(nodes["object"]["translation"], m.object_pos, atol=TOL)
        _same_rotation(nodes["object"]["rotation"], m.object_quat)
        np.testing.assert_allclose(quat_to_mat(got["world_rotation"]), R_YUP_FROM_ZUP, atol=TOL)


def _fk(local: np.ndarray) -> np.ndarray:
    """World rotations (T, 22, 3, 3) from local joint rotations (world axes)."""
    out = local.copy()
    for j, p in enumerate(BODY_PARENTS):
        if p >= 0:
            out[:, j] = out[:, p] @ local[:, j]
    return out


def test_smplx_parameters_reproduce_the_body_poses(run, tmp_path):
    got = read_export("npz", export_run(run, "npz", tmp_path / "m.npz"))
    m = run.motion
    T = m.num_frames
    local_y = axis_angle_to_mat(np.concatenate([got["global_orient"][:, None], got["body_pose"].reshape(T, 21, 3)], 1))
    world = _fk(R_ZUP_FROM_YUP @ local_y @ R_YUP_FROM_ZUP)       # back to the Z-up world
    for j, name in enumerate(BODY_JOINT_NAMES):
        np.testing.assert_allclose(world[:, j], quat_to_mat(m.body_quat[:, m.body_names.index(name)]), atol=1e-6)
    pelvis = m.body_pos[:, m.body_names.index("pelvis")]
    rest = run.model.body("pelvis").pos
    np.testing.assert_allclose(R_ZUP_FROM_YUP @ got["transl"].T, (pelvis - rest).T, atol=1e-9)


def test_phc_pose_aa_reproduces_the_body_poses(run, tmp_path):
    got = read_export("phc", export_run(run, "phc", tmp_path / "m.pkl"))
    m = run.motion
    T = m.num_frames
    aa = np.asarray(got["pose_aa"], float).reshape(T, 24, 3)
    R = axis_angle_to_mat(aa[:, :22])
    local = R_ZUP_FROM_YUP @ R @ R_YUP_FROM_ZUP
    local[:, 0] = R[:, 0] @ R_YUP_FROM_ZUP                           # root maps SMPL's Y-up body into the world
    world = _fk(local)
    for j, name in enumerate(BODY_JOINT_NAMES):                      # float32 file: 1e-5 after 7-deep chains
        np.testing.assert_allclose(world[:, j], quat_to_mat(m.body_quat[:, m.body_names.index(name)]), atol=1e-5)
    assert np.all(aa[:, 22:] == 0)


def test_mjcf_keyframes_are_a_model_file_that_loads_where_it_is_written(run, tmp_path):
    out = tmp_path / "elsewhere" / "keyframes.xml"
    out.parent.mkdir()
    export_run(run, "mjcf-keyframes", out)
    model = mujoco.MjModel.from_xml_path(str(out))                   # the scene's meshes found from there
    T = run.motion.num_frames
    assert model.nkey == T and (model.nq, model.nu, model.nbody) == (run.model.nq, run.model.nu, run.model.nbody)
    k = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_KEY, "frame_00005")
    assert_keys_follow_motion(model, model.key_qpos[k], run.motion.qpos[5])
    data = mujoco.MjData(model)
    mujoco.mj_resetDataKeyframe(model, data, k)
    mujoco.mj_step(model, data)
    assert np.all(np.isfinite(data.qpos))


def test_cli_export_and_overwrite_policy(run_path, tmp_path, capsys):
    out = tmp_path / "m.csv"
    assert cli.main(["export", str(run_path), "--format", "csv", "--out", str(out)]) == 0
    first = out.read_bytes()
    assert "wrote" in capsys.readouterr().out
    assert cli.main(["export", str(run_path), "--format", "csv", "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "--overwrite" in err
    assert out.read_bytes() == first
    assert cli.main(["export", str(run_path), "--format", "csv", "--out", str(out), "--overwrite"]) == 0
    assert cli.main(["export", str(run_path), "--format", "csv", "--out", str(tmp_path / "m.txt")]) == 2
    assert "ending in .csv" in capsys.readouterr().err
    user_dir = tmp_path / "mine"
    user_dir.mkdir()
    (user_dir / "notes.txt").write_text("keep me")
    assert cli.main(["export", str(run_path), "--format", "obj", "--out", str(user_dir)]) == 2
    assert [p.name for p in user_dir.iterdir()] == ["notes.txt"]
    assert cli.main(["export", str(run_path), "--format", "fbx", "--out", str(tmp_path / "x.fbx")]) == 2


@pytest.mark.parametrize("case", MALFORMED)
def test_malformed_run_is_one_line_error_and_nothing_written(run_path, tmp_path, capsys, case):
    bad = malformed_run(run_path, tmp_path / case, case)
    before = tree_state(bad)
    out = tmp_path / "out.npz"
    assert cli.main(["export", str(bad), "--format", "npz", "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and err.startswith("anchorhoi-sim: error: ")
    assert not out.exists() and not list(tmp_path.glob(".out*"))
    assert tree_state(bad) == before
