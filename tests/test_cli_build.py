"""``anchorhoi-sim build``: success, one-line errors with exit 2, and no partial output."""

from __future__ import annotations

import argparse
import json
import subprocess
import sys

import mujoco
import numpy as np
import pytest
import trimesh

from anchorhoi_sim.cli import main
from anchorhoi_sim.demo import bundled_object
from anchorhoi_sim.outputs import MANIFEST_NAME


def _build(tmp_path, *extra: str) -> int:
    return main(["build", "--object", str(bundled_object("box")), *extra])


def test_build_writes_loadable_scene(tmp_path, capsys):
    out = tmp_path / "scene"
    assert _build(tmp_path, "--avatar", "mannequin:height=1.8", "--out", str(out)) == 0
    model = mujoco.MjModel.from_xml_path(str(out / "scene.xml"))
    assert model.nbody == 24
    assert "wrote" in capsys.readouterr().out
    assert json.loads((out / MANIFEST_NAME).read_text())["kind"] == "scene"


def test_skeleton_option_sets_bone_lengths(tmp_path):
    from anchorhoi_sim.avatar.mannequin import mannequin

    long_legs = {n: list(p) for n, p in zip(mannequin().joint_names, mannequin().joints)}
    long_legs["left_knee"][2] -= 0.05
    long_legs["left_ankle"][2] -= 0.05
    skel = tmp_path / "skel.json"
    skel.write_text(json.dumps({"human": {"joints3d": long_legs}}))
    out = tmp_path / "scene"
    assert _build(tmp_path, "--skeleton", str(skel), "--out", str(out)) == 0
    model = mujoco.MjModel.from_xml_path(str(out / "scene.xml"))
    data = mujoco.MjData(model)
    mujoco.mj_forward(model, data)
    thigh = np.linalg.norm(model.body("left_knee").pos)
    expect = np.linalg.norm(np.subtract(long_legs["left_knee"], long_legs["left_hip"]))
    assert thigh == pytest.approx(expect, abs=1e-6)
    assert thigh > np.linalg.norm(mannequin().joints[4] - mannequin().joints[1]) + 0.04


def test_a_posed_skeleton_keeps_its_hip_width_and_later_commands_rebuild_it(tmp_path):
    """A skeleton in any pose (here turned 90 degrees, hips 40 mm closer than nominal): the scene's
    hips are as far apart as the skeleton's, and ``contacts`` rebuilds that avatar from the manifest."""
    from anchorhoi_sim.avatar.mannequin import mannequin
    from anchorhoi_sim.cli_anchors import _DEFAULT_AVATAR, _scene_avatar

    base = mannequin()
    names = list(base.joint_names)
    turn = np.array([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])
    joints = base.joints.copy()
    for side in ("left_hip", "right_hip"):
        i = names.index(side)
        joints[i, 1] -= np.sign(joints[i, 1]) * 0.02
    skel = tmp_path / "skel.json"
    skel.write_text(json.dumps({"human": {"joints3d": {n: list(turn @ p) for n, p in zip(names, joints)}}}))
    out = tmp_path / "scene"
    assert _build(tmp_path, "--skeleton", str(skel), "--out", str(out)) == 0
    model = mujoco.MjModel.from_xml_path(str(out / "scene.xml"))
    width = np.linalg.norm(model.body("left_hip").pos - model.body("right_hip").pos)
    expect = np.linalg.norm(joints[names.index("left_hip")] - joints[names.index("right_hip")])
    assert width == pytest.approx(expect, abs=1e-6)
    assert width < np.linalg.norm(base.joints[names.index("left_hip")] - base.joints[names.index("right_hip")]) - 0.03
    no_options = argparse.Namespace(avatar=_DEFAULT_AVATAR, skeleton=None, bone_lengths=None, smplx_model=None,
                                    betas=None)
    rebuilt = _scene_avatar(out, no_options)
    assert np.allclose(rebuilt.joints, mannequin(skeleton={n: list(turn @ p) for n, p in zip(names, joints)}).joints)


@pytest.mark.parametrize("case", ["missing_mesh", "mm_mesh", "bad_camera", "bad_avatar", "user_dir"])
def test_bad_input_exits_2_with_one_line_and_no_output(tmp_path, capsys, case):
    out = tmp_path / "scene"
    args = ["--out", str(out)]
    obj = str(bundled_object("box"))
    if case == "missing_mesh":
        obj = str(tmp_path / "nope.obj")
    elif case == "mm_mesh":
        obj = str(tmp_path / "mm.stl")
        trimesh.creation.box((400.0, 300.0, 200.0)).export(obj)
    elif case == "bad_camera":
        cam = tmp_path / "cam.json"
        cam.write_text('{"K": [[1, 0, 0]], "width": 10}')
        args += ["--camera", str(cam)]
    elif case == "bad_avatar":
        args += ["--avatar", "robot"]
    elif case == "user_dir":
        out.mkdir()
        (out / "notes.txt").write_text("mine")
    code = main(["build", "--object", obj, *args])
    err = capsys.readouterr().err.strip()
    assert code == 2
    assert len(err.splitlines()) == 1 and "error" in err
    if case == "user_dir":
        assert (out / "notes.txt").read_text() == "mine" and len(list(out.iterdir())) == 1
    else:
        assert not out.exists()
    assert not [p for p in tmp_path.iterdir() if ".partial-" in p.name]


def test_overwrite_only_replaces_our_own_output(tmp_path):
    out = tmp_path / "scene"
    assert _build(tmp_path, "--out", str(out)) == 0
    assert _build(tmp_path, "--out", str(out)) == 2          # refuses without --overwrite
    assert _build(tmp_path, "--out", str(out), "--overwrite") == 0


def test_console_script_help_runs():
    out = subprocess.run([sys.executable, "-m", "anchorhoi_sim.cli", "build", "--help"],
                         capture_output=True, text=True, timeout=120)
    assert out.returncode == 0
    for option in ("--avatar", "--object", "--scale", "--density", "--mass", "--camera", "--out", "--skeleton",
                   "--smplx-model"):
        assert option in out.stdout
