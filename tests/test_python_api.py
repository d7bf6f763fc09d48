"""The Python API (``import anchorhoi_sim as ahs``): the example end to end, what a saved result is to the
CLI, round trips of the result objects, and bad input as InputError."""

from __future__ import annotations

import json
import os
import pkgutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

import anchorhoi_sim as ahs

# the example runs the whole pipeline (about 90 s on 2 cores): in the full suite, not the fast lane
pytestmark = pytest.mark.slow

REPO = Path(__file__).resolve().parents[1]
EXAMPLE = REPO / "examples" / "python_api.py"
FRAMES = 24


def _run(args: list[str], env: dict | None = None, timeout: float = 600) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, *args], capture_output=True, text=True, timeout=timeout,
                          env=env if env is not None else dict(os.environ))


# --------------------------------------------------------------------------- import

def test_import_has_no_side_effects():
    """Importing the package leaves the environment alone (no MUJOCO_GL on a headless machine) and
    loads neither MuJoCo nor warp; the first API name used loads them."""
    env = {k: v for k, v in os.environ.items() if k not in ("MUJOCO_GL", "PYOPENGL_PLATFORM", "DISPLAY",
                                                            "WAYLAND_DISPLAY")}
    code = ("import os, sys, json; before = dict(os.environ); import anchorhoi_sim as ahs\n"
            "print(json.dumps({'env_same': dict(os.environ) == before, 'gl': os.environ.get('MUJOCO_GL'),\n"
            "  'mujoco': 'mujoco' in sys.modules, 'warp': 'warp' in sys.modules, 'trimesh': 'trimesh' in sys.modules}))\n"
            "ahs.Scene\n"
            "print(json.dumps({'mujoco': 'mujoco' in sys.modules, 'gl': os.environ.get('MUJOCO_GL')}))\n")
    proc = _run(["-c", code], env=env, timeout=120)
    assert proc.returncode == 0, proc.stderr[-2000:]
    first, second = (json.loads(line) for line in proc.stdout.splitlines())
    assert first == {"env_same": True, "gl": None, "mujoco": False, "warp": False, "trimesh": False}
    assert second == {"mujoco": True, "gl": None}          # using the API does not pick a GL backend either


def test_the_track_command_loads_only_what_it_uses_before_solving():
    """Parsing any command line and reading contacts.json load neither trimesh nor scipy's spatial or
    sparse modules (the tracker uses none of them), nor OpenCV (only masks need it), nor the export
    formats' writers (the parser lists the formats only), and the worker's module loads no solver
    (the command starts the worker before the solver's modules load)."""
    code = ("import sys, json\n"
            "import anchorhoi_sim.track.worker\n"
            "light = not any(m in sys.modules for m in ('mujoco', 'warp', 'scipy'))\n"
            "from anchorhoi_sim.cli import build_parser; build_parser()\n"
            "from anchorhoi_sim.contacts import read_contacts\n"
            "import anchorhoi_sim.track.run\n"
            "print(json.dumps({'worker_light': light, 'loaded': sorted(m for m in ('trimesh', 'scipy.spatial', "
            "'scipy.sparse', 'networkx', 'cv2', 'anchorhoi_sim.export.npz', 'anchorhoi_sim.export.gltf') "
            "if m in sys.modules)}))\n")
    proc = _run(["-c", code], timeout=120)
    assert proc.returncode == 0, proc.stderr[-2000:]
    assert json.loads(proc.stdout) == {"worker_light": True, "loaded": []}


def test_public_names_resolve_and_do_not_collide_with_submodules():
    """Every name in ``__all__`` is the API object, also after the subpackages that share a stage's
    name (track, compose, export) are imported: an attribute named like a subpackage would be replaced
    by the module on its first import."""
    import anchorhoi_sim.compose  # noqa: F401
    import anchorhoi_sim.export  # noqa: F401
    import anchorhoi_sim.track.run  # noqa: F401

    submodules = {m.name for m in pkgutil.iter_modules(ahs.__path__)}
    assert not submodules & set(ahs.__all__)
    for name in ahs.__all__:
        assert getattr(ahs, name) is not None and name in dir(ahs)
    assert callable(ahs.track_motion) and callable(ahs.compose_hoi) and callable(ahs.export_motion)
    assert ahs.ContactSet is __import__("anchorhoi_sim.contacts", fromlist=["ContactSet"]).ContactSet
    with pytest.raises(AttributeError):
        ahs.no_such_name  # noqa: B018


# --------------------------------------------------------------------------- the example, end to end

@pytest.fixture(scope="module")
def example_out(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("python_api")
    proc = _run([str(EXAMPLE), str(out), "--frames", str(FRAMES)])
    assert proc.returncode == 0, proc.stdout[-2000:] + proc.stderr[-3000:]
    for stage in ("build", "compose", "contacts", "track", "check", "export", "saved"):
        assert any(line.startswith(stage) for line in proc.stdout.splitlines()), proc.stdout
    return out


def test_example_run_directory_is_what_the_cli_reads(example_out):
    """``anchorhoi-sim check`` reads the saved run and measures what ``ahs.check`` measured in memory."""
    run = example_out / "run"
    api_report = json.loads((run / "report.json").read_text())
    assert api_report["run"] == str(run) and api_report["frames"] == FRAMES
    assert {"human_object_penetration", "anchor_contacts", "foot_skating", "joint_limits"} <= set(api_report["checks"])
    contacts = json.loads((run / "contacts.json").read_text())
    assert len(contacts["pairs"]) > 0 and contacts["interaction"] == "sit"
    proc = _run(["-m", "anchorhoi_sim.cli", "check", str(run)])
    assert proc.returncode in (0, 1), proc.stderr[-2000:]      # 1 = a check fails: still a valid run
    cli_report = json.loads((run / "report.json").read_text())
    assert cli_report["checks"].keys() == api_report["checks"].keys()
    for name, c in cli_report["checks"].items():
        assert c["passed"] == api_report["checks"][name]["passed"], name
        assert c["value"] == pytest.approx(api_report["checks"][name]["value"], rel=1e-6, abs=1e-9), name
    assert proc.returncode == (0 if api_report["passed"] else 1)


def test_cli_track_on_the_same_inputs_gives_the_same_motion(example_out, tmp_path):
    """``anchorhoi-sim track`` on the example's scene, keypoints, camera and contacts (as files) solves
    the same problem as ``ahs.track_motion`` did in memory."""
    run, inputs = example_out / "run", example_out / "inputs"
    proc = _run(["-m", "anchorhoi_sim.cli", "track", "--scene", str(run / "scene"), "--keypoints",
                 str(inputs / "keypoints"), "--camera", str(inputs / "camera.json"), "--contacts",
                 str(run / "contacts.json"), "--out", str(tmp_path / "cli_run")])
    assert proc.returncode == 0, proc.stderr[-2000:]
    cli, api = np.load(tmp_path / "cli_run" / "motion.npz"), np.load(run / "motion.npz")
    assert cli["qpos"].shape == api["qpos"].shape == (FRAMES, 77)
    np.testing.assert_allclose(cli["qpos"], api["qpos"], atol=1e-6)
    np.testing.assert_array_equal(cli["contact_labels"], api["contact_labels"])


def test_example_export_has_every_frame(example_out):
    from anchorhoi_sim.export import read_export

    data = read_export("npz", example_out / "motion_smplx.npz")
    motion = np.load(example_out / "run" / "motion.npz")
    assert data["qpos"].shape == motion["qpos"].shape == (FRAMES, 77)
    np.testing.assert_allclose(data["qpos"], motion["qpos"])


def test_saved_run_round_trips(example_out, tmp_path, monkeypatch):
    run = example_out / "run"
    monkeypatch.chdir(example_out)
    result = ahs.TrackResult.load("run")                    # a path relative to the working directory
    assert result.scene.model.nq == 77
    np.testing.assert_array_equal(result.qpos, np.load(run / "motion.npz")["qpos"])
    assert result.contacts is not None and len(result.contacts.pairs) == len(
        json.loads((run / "contacts.json").read_text())["pairs"])
    assert result.solver_log["passes"] and result.seconds > 0
    again = ahs.TrackResult.load(result.save(tmp_path / "again"))
    np.testing.assert_array_equal(again.qpos, result.qpos)
    assert dict(again.scene.files) == dict(result.scene.files)
    assert again.motion.contact_names == result.motion.contact_names
    np.testing.assert_array_equal(again.motion.contact_labels, result.motion.contact_labels)
    # the same run exported through the API from the directory and from memory
    a = ahs.export_motion(run, "csv", tmp_path / "from_dir.csv")
    b = ahs.export_motion(again, "csv", tmp_path / "from_memory.csv")
    assert a.read_text() == b.read_text() and len(a.read_text().splitlines()) >= FRAMES


def test_scene_save_load_and_contacts_round_trip(example_out, tmp_path):
    scene = ahs.TrackResult.load(example_out / "run").scene
    assert scene.avatar is None            # a run's scene/ carries no manifest: the avatar is unknown
    with pytest.raises(ahs.InputError, match="no avatar"):
        ahs.extract_contacts(scene, "sit")
    saved = scene.save(tmp_path / "scene")
    assert (saved / "anchorhoi_sim.json").is_file()
    with pytest.raises(ahs.InputError, match="overwrite"):
        scene.save(tmp_path / "scene")
    loaded = ahs.Scene.load(saved, avatar=ahs.mannequin())
    assert dict(loaded.files) == dict(scene.files)
    np.testing.assert_array_equal(loaded.static_qpos, scene.static_qpos)
    cs = ahs.extract_contacts(loaded, "sit")               # sampled on the scene's own object mesh
    assert cs.pairs and set(cs.bodies) <= {"pelvis", "left_hip", "right_hip", "spine1", "spine2", "spine3"}
    back = ahs.ContactSet.load(cs.save(tmp_path / "contacts.json"))
    assert len(back.pairs) == len(cs.pairs)
    np.testing.assert_allclose(back.arrays()["human_point"], cs.arrays()["human_point"])
    with pytest.raises(ahs.InputError, match="differs from the avatar by .* pass the avatar it was built with"):
        ahs.Scene.load(saved, avatar=ahs.mannequin(height=1.5))


def test_render_video_picks_the_gl_backend_only_when_it_renders(example_out, tmp_path):
    """A fresh headless process: loading and checking set no MUJOCO_GL; the first render picks a
    working offscreen backend (after mujoco was imported) and writes every frame."""
    env = {k: v for k, v in os.environ.items() if k not in ("MUJOCO_GL", "PYOPENGL_PLATFORM", "DISPLAY",
                                                            "WAYLAND_DISPLAY")}
    out = tmp_path / "replay.mp4"
    code = ("import os, sys, json, anchorhoi_sim as ahs\n"
            f"result = ahs.TrackResult.load({str(example_out / 'run')!r})\n"
            "before = os.environ.get('MUJOCO_GL'), 'mujoco' in sys.modules\n"
            f"info = ahs.render_video(result, {str(out)!r}, width=96, height=64, overlay=True, fast=True)\n"
            "print(json.dumps({'before': before, 'after': os.environ.get('MUJOCO_GL'), 'frames': info.frames,\n"
            "                  'size': [info.width, info.height]}))\n")
    proc = _run(["-c", code], env=env, timeout=300)
    assert proc.returncode == 0, proc.stderr[-2000:]
    got = json.loads(proc.stdout.splitlines()[-1])
    assert got["before"] == [None, True] and got["after"] in ("egl", "osmesa")
    assert got["frames"] == FRAMES and got["size"] == [96, 64]
    import cv2

    video = cv2.VideoCapture(str(out))
    frames = []
    while True:
        ok, frame = video.read()
        if not ok:
            break
        frames.append(frame)
    assert len(frames) == FRAMES and frames[0].shape[:2] == (64, 96) and float(frames[0].std()) > 5.0
    with pytest.raises(ahs.InputError, match="already exists"):
        ahs.render_video(example_out / "run", out)


# --------------------------------------------------------------------------- bad input

def test_bad_input_is_input_error(example_out, tmp_path):
    result = ahs.TrackResult.load(example_out / "run")
    scene = result.scene
    with pytest.raises(ahs.InputError, match="collision"):
        ahs.build_scene("/nonexistent/chair.obj", collision="spheres")
    with pytest.raises(ahs.InputError):
        ahs.build_scene(tmp_path / "missing.obj")
    with pytest.raises(ahs.InputError, match="static HOI"):
        ahs.compose_hoi(42, scene)
    rest = ahs.mannequin()
    joints = {"human": {"joints3d": {n: [float(v) for v in rest.joints[i]] for i, n in enumerate(rest.joint_names)}}}
    with pytest.raises(ahs.InputError, match="no ObjectAsset"):
        ahs.compose_hoi(joints, scene)
    with pytest.raises(ahs.InputError, match="interaction"):
        ahs.extract_contacts(scene)
    with pytest.raises(ahs.InputError, match="Scene"):
        ahs.track_motion("scene/", "keypoints/")
    cam = ahs.look_at_camera([3.0, -2.2, 1.4], [0.3, 0.0, 0.75])
    names = tuple(f"k{i}" for i in range(18))
    bad = ahs.KeypointSequence("COCO18", names, np.zeros((0, 18, 2)), np.zeros((0, 18)), ())
    with pytest.raises(ahs.InputError, match="no frames"):
        ahs.track_motion(scene, bad, cam)
    with pytest.raises(ahs.InputError, match="unknown keypoint format"):
        ahs.track_motion(scene, ahs.KeypointSequence("COCO19", names, np.zeros((1, 18, 2)), np.zeros((1, 18)),
                                                     ("f0",)), cam)
    with pytest.raises(ahs.InputError, match="camera"):
        ahs.track_motion(scene, bad)                        # a loaded scene has no OpenCV camera
    one = ahs.KeypointSequence("COCO18", names, np.zeros((1, 18, 2)), np.zeros((1, 18)), ("f0",))
    with pytest.raises(ahs.InputError, match="unknown weight"):
        ahs.track_motion(scene, one, cam, weights={"no_such_term": 1.0})
    with pytest.raises(ahs.InputError, match="fps"):
        ahs.track_motion(scene, one, cam, fps=0.0)
    with pytest.raises(ahs.InputError):
        ahs.check(result, thresholds={"no_such_threshold": 1.0})
    with pytest.raises(ahs.InputError, match="format"):
        ahs.export_motion(result, "fbx", tmp_path / "x.fbx")
    with pytest.raises(ahs.InputError, match=r"\.npz"):
        ahs.export_motion(result, "npz", tmp_path / "x.txt")
    with pytest.raises(ahs.InputError, match="TrackResult"):
        ahs.check(object())
    with pytest.raises(ahs.InputError, match="not a directory"):
        ahs.Report({"passed": True, "failed": [], "checks": {}}).save(tmp_path / "absent")
    with pytest.raises(ahs.InputError, match="scene.xml"):
        ahs.Scene({"human.xml": b""})
    mine = tmp_path / "mine"
    mine.mkdir()
    (mine / "notes.txt").write_text("the user's")
    with pytest.raises(ahs.InputError, match="not written by anchorhoi-sim"):
        result.save(mine)
    assert sorted(p.name for p in mine.iterdir()) == ["notes.txt"]
    assert not list(tmp_path.glob(".mine*"))
