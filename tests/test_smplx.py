"""SMPL-X model loading (numpy only) and the SMPL-X rigged avatar, on synthetic official-layout files."""

from __future__ import annotations

import os
import pickle
import sys
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

sys.path.insert(0, str(Path(__file__).resolve().parent))
from smplx_synth import (synth_joints, synth_mesh, synth_model,  # noqa: E402
                         write_npz, write_pkl)

from anchorhoi_sim.avatar.rig import forward_kinematics, skin  # noqa: E402
from anchorhoi_sim.avatar.skeleton import (BODY_JOINT_NAMES, BODY_PARENTS, SMPLX_JOINT_NAMES,  # noqa: E402
                                           SMPLX_PARENTS)
from anchorhoi_sim.avatar.smplx import (SMPLXModel, load_smplx_model, pose_corrective_offsets,  # noqa: E402
                                        shaped_rest, smplx_avatar)
from anchorhoi_sim.conventions import R_YUP_FROM_ZUP, R_ZUP_FROM_YUP, yup_to_zup  # noqa: E402
from anchorhoi_sim.errors import InputError  # noqa: E402

HEAD, L_WRIST, R_WRIST = 15, 20, 21


@pytest.fixture(scope="module")
def synth() -> dict[str, Any]:
    """The official-layout model dict (10 shape components)."""
    return synth_model(10)


@pytest.fixture(scope="module")
def files(synth: dict[str, Any], tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    d = tmp_path_factory.mktemp("smplx")
    return {"npz": write_npz(d / "SMPLX_NEUTRAL.npz", synth), "pkl": write_pkl(d / "SMPLX_NEUTRAL.pkl", synth)}


@pytest.fixture(scope="module")
def small() -> dict[str, Any]:
    """A coarser model (V ~ 500) for the bad-file tests, which write many files."""
    return synth_model(10, segments=8)


@pytest.fixture(scope="module")
def small_files(small: dict[str, Any], tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    d = tmp_path_factory.mktemp("smplx_small")
    return {"npz": write_npz(d / "small.npz", small), "pkl": write_pkl(d / "small.pkl", small)}


@pytest.fixture(scope="module")
def model(files: dict[str, Path]) -> SMPLXModel:
    return load_smplx_model(files["npz"])


def _expect_input_error(path: Path, *words: str) -> InputError:
    with pytest.raises(InputError) as info:
        load_smplx_model(path)
    msg = str(info.value)
    assert str(path) in msg and "\n" not in msg
    for w in words:
        assert w in msg, msg
    return info.value


# --------------------------------------------------------------------------------------------------
# The helper itself
# --------------------------------------------------------------------------------------------------

def test_synthetic_model_is_a_closed_human_shaped_body(synth: dict[str, Any]) -> None:
    import trimesh

    v, f = synth_mesh()
    mesh = trimesh.Trimesh(v, f, process=False)
    assert mesh.is_watertight and mesh.is_winding_consistent and mesh.volume > 0.03  # m^3
    assert 1500 < len(v) < 5000
    assert -1.05 < v[:, 1].min() < -0.9 and 0.7 < v[:, 1].max() < 0.9  # Y-up, pelvis near 0
    assert np.allclose(synth["weights"].sum(axis=1), 1.0) and synth["weights"].min() >= 0.0
    assert np.allclose(synth["J_regressor"].sum(axis=1), 1.0) and synth["J_regressor"].min() >= 0.0
    body_err = np.abs(synth["J_regressor"] @ v - synth_joints())[:22].max()
    assert body_err < 1e-3  # the regressor reproduces the designed body joints
    assert synth["kintree_table"][0, 0] == 2**32 - 1 and synth["shapedirs"].shape == (len(v), 3, 10)


# --------------------------------------------------------------------------------------------------
# Loading and shaping
# --------------------------------------------------------------------------------------------------

@pytest.mark.parametrize("kind", ["npz", "pkl"])
def test_shaped_rest_matches_independent_blend(kind: str, files: dict[str, Path], synth: dict[str, Any]) -> None:
    m = load_smplx_model(files[kind])
    assert m.parents.tolist() == [-1, *SMPLX_PARENTS[1:]] and m.num_shape_components == 10
    rng = np.random.default_rng(7)
    for n in (10, 4):
        betas = rng.normal(0.0, 2.0, n)
        v_ref = synth["v_template"] + np.einsum("vcs,s->vc", synth["shapedirs"][:, :, :n], betas)
        j_ref = np.einsum("jv,vc->jc", synth["J_regressor"], v_ref)
        v, j = shaped_rest(m, betas)
        assert np.abs(v - v_ref).max() < 1e-6 and np.abs(j - j_ref).max() < 1e-6
        assert np.abs(j - synth["J_regressor"] @ synth["v_template"]).max() > 1e-3  # betas matter
    v0, j0 = shaped_rest(m)
    assert np.array_equal(v0, synth["v_template"])


def test_npz_and_pkl_load_the_same_arrays(files: dict[str, Path]) -> None:
    a, b = load_smplx_model(files["npz"]), load_smplx_model(files["pkl"])
    for key in ("v_template", "shapedirs", "posedirs", "J_regressor", "weights", "parents", "faces"):
        x, y = getattr(a, key), getattr(b, key)
        assert x.shape == y.shape and np.array_equal(x, y), key
    assert a.J_regressor.dtype == np.float64 and a.faces.dtype == np.int64
    assert b.path == str(files["pkl"]) and a.gender is None


def test_pkl_loads_without_chumpy_and_with_python2_protocol(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    small = synth_model(10, segments=8)
    p0 = write_pkl(tmp_path / "p0.pkl", small, protocol=0, chumpy_keys=("shapedirs", "v_template"))
    assert p0.read_bytes()[:1] != b"\x80" and b"chumpy.ch" in p0.read_bytes()  # protocol 0, chumpy inside
    monkeypatch.setitem(sys.modules, "chumpy", None)  # any import of chumpy now fails
    m = load_smplx_model(p0)
    assert np.array_equal(m.shapedirs, small["shapedirs"]) and np.array_equal(m.v_template, small["v_template"])
    assert np.array_equal(m.J_regressor, small["J_regressor"])


def test_posedirs_flat_layout_and_root_minus_one(synth: dict[str, Any], model: SMPLXModel, tmp_path: Path) -> None:
    data = dict(synth)
    data["kintree_table"] = synth["kintree_table"].copy()
    data["kintree_table"][0, 0] = -1
    m = load_smplx_model(write_pkl(tmp_path / "flat.pkl", data, posedirs_flat=True, sparse_regressor=False))
    assert np.array_equal(m.posedirs, model.posedirs) and m.parents[0] == -1


def test_restricted_unpickler_runs_no_code(tmp_path: Path) -> None:
    victim = tmp_path / "victim.txt"
    victim.write_text("still here")

    class Evil:
        def __reduce__(self) -> tuple:
            return (os.remove, (str(victim),))

    bad = tmp_path / "evil.pkl"
    keys = ("v_template", "shapedirs", "posedirs", "J_regressor", "weights", "kintree_table", "f")
    bad.write_bytes(pickle.dumps({k: Evil() for k in keys}, protocol=2))
    _expect_input_error(bad, "v_template", "unsupported")
    assert victim.read_text() == "still here"


# --------------------------------------------------------------------------------------------------
# Betas
# --------------------------------------------------------------------------------------------------

def test_betas_list_array_and_limits(model: SMPLXModel) -> None:
    betas = [0.5, -1.0, 0.25]
    v_list, _ = shaped_rest(model, betas)
    v_arr, _ = shaped_rest(model, np.array(betas))
    v_2d, _ = shaped_rest(model, np.array([betas]))  # (1, n) as in SMPL-X parameter files
    assert np.array_equal(v_list, v_arr) and np.array_equal(v_list, v_2d)
    a = smplx_avatar(model, betas)
    assert a.source["betas"] == betas and a.source["model"] == model.path
    for bad in (np.zeros(11), [0.0, float("nan")], [[1.0, 2.0], [3.0, 4.0]]):
        with pytest.raises(InputError) as info:
            smplx_avatar(model, bad)
        assert str(info.value).startswith("betas:")
    with pytest.raises(InputError, match="11 values given.*only 10 shape components"):
        shaped_rest(model, list(range(11)))


@pytest.mark.parametrize(("S", "n_shape"), [(400, 300), (20, 10)])
def test_expression_components_are_not_shape(S: int, n_shape: int, tmp_path: Path) -> None:
    data = synth_model(S, segments=8)
    m = load_smplx_model(write_npz(tmp_path / "m.npz", data))
    assert m.num_shape_components == n_shape
    betas = np.random.default_rng(3).normal(size=n_shape)
    v, _ = shaped_rest(m, betas)
    assert np.abs(v - data["v_template"] - data["shapedirs"][:, :, :n_shape] @ betas).max() < 1e-9
    with pytest.raises(InputError, match="shape components"):
        shaped_rest(m, np.zeros(n_shape + 1))


# --------------------------------------------------------------------------------------------------
# The avatar
# --------------------------------------------------------------------------------------------------

def test_avatar_body_only_skeleton_and_frame(model: SMPLXModel, synth: dict[str, Any]) -> None:
    betas = [1.0, -0.5]
    a = smplx_avatar(model, betas)
    assert a.name == "smplx" and a.joint_names == BODY_JOINT_NAMES and a.num_joints == 22
    assert a.parents.tolist() == [-1, *BODY_PARENTS[1:]]
    assert np.allclose(a.weights.sum(axis=1), 1.0, atol=1e-12) and a.weights.min() >= 0.0
    assert abs(a.vertices[:, 2].min()) < 1e-9 and np.abs(a.joints[0, :2]).max() < 1e-12
    # Y-up (x left, y up, z forward) -> Z-up (x forward, y left, z up), written out independently.
    v_y, j_y = shaped_rest(model, betas)
    expect_v = np.stack([v_y[:, 2], v_y[:, 0], v_y[:, 1]], axis=1) + a.rest_offset
    assert np.abs(a.vertices - expect_v).max() < 1e-12
    assert np.abs(a.joints - (np.stack([j_y[:22, 2], j_y[:22, 0], j_y[:22, 1]], 1) + a.rest_offset)).max() < 1e-12
    assert np.allclose(a.rest_offset, [-j_y[0, 2], -j_y[0, 0], -v_y[:, 1].min()])
    J = {n: a.joints[i] for i, n in enumerate(a.joint_names)}
    assert J["left_hip"][1] > 0.05 > -0.05 > J["right_hip"][1]
    assert J["left_wrist"][1] > 0.5 and J["right_wrist"][1] < -0.5
    assert max(a.joint_names, key=lambda n: J[n][2]) == "head"
    assert J["left_foot"][0] > J["left_ankle"][0] + 0.05 and J["right_foot"][0] > J["right_ankle"][0] + 0.05
    assert 1.6 < a.height < 2.0 and a.source["gender"] == "neutral" and a.source["gender_from"] == "filename"
    assert np.array_equal(a.faces, synth["f"].astype(np.int64))


def test_body_only_folds_face_and_finger_weights(model: SMPLXModel) -> None:
    W = model.weights
    a = smplx_avatar(model)
    assert W[:, 22:25].sum() > 1.0 and W[:, 25:].sum() > 1.0  # the folding has something to fold
    assert np.allclose(a.weights[:, HEAD], W[:, HEAD] + W[:, 22:25].sum(axis=1))
    assert np.allclose(a.weights[:, L_WRIST], W[:, L_WRIST] + W[:, 25:40].sum(axis=1))
    assert np.allclose(a.weights[:, R_WRIST], W[:, R_WRIST] + W[:, 40:55].sum(axis=1))
    others = [j for j in range(22) if j not in (HEAD, L_WRIST, R_WRIST)]
    assert np.allclose(a.weights[:, others], W[:, others], rtol=0, atol=1e-12)
    full = smplx_avatar(model, body_only=False)
    assert full.joint_names == SMPLX_JOINT_NAMES and full.parents.tolist() == [-1, *SMPLX_PARENTS[1:]]
    assert np.allclose(full.weights, W) and np.array_equal(full.joints[:22], a.joints)


def _smplx_lbs_yup(model: SMPLXModel, betas: np.ndarray, R_local: np.ndarray, transl: np.ndarray) -> np.ndarray:
    """Reference SMPL-X linear blend skinning in the model's Y-up frame (no pose correctives)."""
    v, j = shaped_rest(model, betas)
    G_R, G_t = np.empty_like(R_local), np.empty((len(j), 3))
    for k, p in enumerate(model.parents):
        if p < 0:
            G_R[k], G_t[k] = R_local[k], j[k]
        else:
            G_R[k] = G_R[p] @ R_local[k]
            G_t[k] = G_R[p] @ (j[k] - j[p]) + G_t[p]
    moved = np.einsum("kab,kvb->kva", G_R, v[None] - j[:, None]) + G_t[:, None]
    return np.einsum("vk,kva->va", model.weights, moved) + transl


def test_world_pose_maps_to_smplx_transl_and_rotations(model: SMPLXModel) -> None:
    """The docstring's recipe: posing the Z-up avatar equals SMPL-X LBS with the recovered params."""
    betas = np.array([0.8, -0.3, 0.5])
    a = smplx_avatar(model, betas)
    rng = np.random.default_rng(11)
    R_world_local = Rotation.from_rotvec(rng.normal(0.0, 0.4, (22, 3))).as_matrix()
    p_root = np.array([0.4, -1.2, 0.15]) + a.joints[0]
    Rw, pw = forward_kinematics(a.parents, a.joints, R_world_local, p_root - a.joints[0])
    posed_world = skin(a, Rw, pw)

    transl = R_YUP_FROM_ZUP @ (p_root - a.joints[0])               # = zup_to_yup(p_root - avatar.joints[0])
    R_y = np.tile(np.eye(3), (55, 1, 1))                          # fingers, jaw, eyes at rest
    R_y[:22] = R_YUP_FROM_ZUP @ R_world_local @ R_ZUP_FROM_YUP
    posed_y = _smplx_lbs_yup(model, betas, R_y, transl)
    assert np.abs(yup_to_zup(posed_y) + a.rest_offset - posed_world).max() < 1e-9
    assert np.abs(posed_world).max() > 0.5  # really moved


def test_pose_corrective_offsets(model: SMPLXModel) -> None:
    V = model.num_vertices
    assert np.array_equal(pose_corrective_offsets(model, np.tile(np.eye(3), (55, 1, 1))), np.zeros((V, 3)))
    R = Rotation.from_rotvec(np.random.default_rng(5).normal(0, 0.5, (55, 3))).as_matrix()
    feature = np.concatenate([(R[j] - np.eye(3)).ravel() for j in range(1, 55)])
    ref = np.einsum("vcp,p->vc", model.posedirs, feature)
    out = pose_corrective_offsets(model, R)
    assert out.shape == (V, 3) and np.abs(out - ref).max() < 1e-12 and np.abs(out).max() > 1e-4
    R22 = R.copy()
    R22[22:] = np.eye(3)
    assert np.allclose(pose_corrective_offsets(model, R[:22]), pose_corrective_offsets(model, R22))
    with pytest.raises(ValueError):
        pose_corrective_offsets(model, R[:30])


# --------------------------------------------------------------------------------------------------
# Bad files
# --------------------------------------------------------------------------------------------------

def test_missing_key(small: dict[str, Any], tmp_path: Path) -> None:
    data = {k: v for k, v in small.items() if k != "weights"}
    _expect_input_error(write_npz(tmp_path / "m.npz", data), "missing key 'weights'")
    data = {k: v for k, v in small.items() if k != "f"}
    _expect_input_error(write_pkl(tmp_path / "m.pkl", data), "missing key 'f'")


@pytest.mark.parametrize(("key", "value", "words"), [
    ("weights", lambda s: s["weights"].T, ("'weights'", "shape")),
    ("shapedirs", lambda s: s["shapedirs"][:-1], ("'shapedirs'", "shape")),
    ("posedirs", lambda s: s["posedirs"][:, :, :200], ("'posedirs'", "shape")),
    ("J_regressor", lambda s: s["J_regressor"][:24], ("'J_regressor'", "shape")),
    ("kintree_table", lambda s: s["kintree_table"][:, :24], ("'kintree_table'", "24 joints", "SMPL")),
    ("f", lambda s: s["f"] + 10**6, ("'f'",)),
    ("weights", lambda s: 2.0 * s["weights"], ("'weights'", "sums to 2")),
])
def test_wrong_shape_or_content(key: str, value: Any, words: tuple[str, ...], small: dict[str, Any],
                                tmp_path: Path) -> None:
    data = dict(small)
    data[key] = value(small)
    _expect_input_error(write_npz(tmp_path / "m.npz", data), *words)


@pytest.mark.parametrize("key", ["v_template", "shapedirs", "J_regressor"])
def test_nan(key: str, small: dict[str, Any], tmp_path: Path) -> None:
    data = dict(small)
    data[key] = small[key].copy()
    data[key].flat[17] = np.nan
    _expect_input_error(write_npz(tmp_path / "m.npz", data), f"'{key}'", "NaN")
    _expect_input_error(write_pkl(tmp_path / "m.pkl", data), f"'{key}'", "NaN")


def test_not_a_model_file(tmp_path: Path) -> None:
    text = tmp_path / "notes.npz"
    text.write_text("v 0 0 0\nv 1 0 0\n")
    _expect_input_error(text, "not an SMPL-X model file")
    obj = tmp_path / "body.obj"
    obj.write_text("v 0 0 0\n")
    _expect_input_error(obj, "not an SMPL-X model file")
    other = tmp_path / "other.npz"
    np.savez(other, a=np.zeros(3))
    _expect_input_error(other, "missing key 'v_template'")
    lst = tmp_path / "list.pkl"
    lst.write_bytes(pickle.dumps([1, 2, 3], protocol=2))
    _expect_input_error(lst, "not an SMPL-X model dict")
    _expect_input_error(tmp_path / "absent.npz", "no such")
    _expect_input_error(tmp_path, "directory")
    empty = tmp_path / "empty.pkl"
    empty.write_bytes(b"")
    _expect_input_error(empty, "empty")


@pytest.mark.parametrize("kind", ["npz", "pkl"])
@pytest.mark.parametrize("fraction", [0.5, 0.999])
def test_truncated_file(kind: str, fraction: float, small_files: dict[str, Path], tmp_path: Path) -> None:
    blob = small_files[kind].read_bytes()
    cut = tmp_path / f"cut.{kind}"
    cut.write_bytes(blob[: int(len(blob) * fraction)])
    _expect_input_error(cut, "truncated")


def test_corrupt_npz_member(small_files: dict[str, Path], tmp_path: Path) -> None:
    blob = bytearray(small_files["npz"].read_bytes())
    blob[len(blob) // 2] ^= 0xFF  # inside a stored array: the zip index is intact, the CRC is not
    bad = tmp_path / "corrupt.npz"
    bad.write_bytes(bytes(blob))
    _expect_input_error(bad, "corrupt")


def test_unevaluable_chumpy_expression(small: dict[str, Any], tmp_path: Path,
                                       monkeypatch: pytest.MonkeyPatch) -> None:
    import types

    mod = types.ModuleType("chumpy.ch_ops")

    class add:  # a chumpy expression node (a + b), not a plain Ch holding its value
        pass

    add.__module__, add.__qualname__ = "chumpy.ch_ops", "add"
    mod.add = add  # type: ignore[attr-defined]
    monkeypatch.setitem(sys.modules, "chumpy", types.ModuleType("chumpy"))
    monkeypatch.setitem(sys.modules, "chumpy.ch_ops", mod)
    node = add()
    node.__dict__.update({"a": small["shapedirs"], "b": 0.0})
    data = dict(small)
    data["shapedirs"] = node
    path = tmp_path / "expr.pkl"
    path.write_bytes(pickle.dumps(data, protocol=2))
    monkeypatch.delitem(sys.modules, "chumpy.ch_ops")
    monkeypatch.delitem(sys.modules, "chumpy")
    _expect_input_error(path, "'shapedirs'", "chumpy.ch_ops.add", "without chumpy")


def test_gender_from_the_file_wins_over_the_name(small: dict[str, Any], tmp_path: Path) -> None:
    data = dict(small)
    data["gender"] = np.array("female")
    a = smplx_avatar(load_smplx_model(write_npz(tmp_path / "SMPLX_MALE.npz", data)))
    assert a.source["gender"] == "female" and a.source["gender_from"] == "file"
    b = smplx_avatar(write_npz(tmp_path / "body.npz", small))
    assert "gender" not in b.source
