"""``check``, ``export`` and ``replay --video`` given relative paths, started from another working
directory: they read the run under the caller's directory and nothing else (never a same-named run
under ``$TMPDIR``), and write where the relative output path points."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from runs import make_scripted_run, read_video

CLI = [sys.executable, "-m", "anchorhoi_sim.cli"]


@pytest.fixture(scope="module")
def work(tmp_path_factory, hull_cache) -> Path:
    """``work/run``: a short scripted run, opened below only through relative paths."""
    root = tmp_path_factory.mktemp("relative")
    make_scripted_run(root / "work" / "run", hull_cache=hull_cache, frames=8)
    (root / "elsewhere").mkdir()
    return root


def _cli(args: list[str], cwd: Path, tmpdir: Path | None = None) -> subprocess.CompletedProcess:
    env = dict(os.environ, OMP_NUM_THREADS="1")
    if tmpdir is not None:
        env["TMPDIR"] = str(tmpdir)
    return subprocess.run(CLI + args, cwd=cwd, env=env, capture_output=True, text=True, timeout=600)


def test_check_with_a_relative_run_from_its_parent_and_from_elsewhere(work):
    run = work / "work" / "run"
    for cwd, rel in ((work / "work", "run"), (work / "elsewhere", "../work/run")):
        (run / "report.json").unlink(missing_ok=True)
        out = _cli(["check", rel], cwd)
        assert out.returncode in (0, 1), out.stderr
        report = json.loads((run / "report.json").read_text())
        assert report["run"] == str(run) and report["frames"] == 8
        assert (run / "report.html").is_file()
        assert not (cwd / "report.json").exists()


def test_export_with_relative_run_and_out(work):
    out = _cli(["export", "../work/run", "--format", "npz", "--out", "exported.npz"], work / "elsewhere")
    assert out.returncode == 0, out.stderr
    target = work / "elsewhere" / "exported.npz"
    with np.load(target, allow_pickle=False) as data:
        assert len(data.files) > 0
    target.unlink()


def test_replay_video_with_relative_run_and_video(work):
    out = _cli(["replay", "run", "--video", "../elsewhere/replay.mp4", "--fast", "--width", "160",
                "--height", "120"], work / "work")
    assert out.returncode == 0, out.stderr
    video = work / "elsewhere" / "replay.mp4"
    frames = read_video(video)
    assert len(frames) == 8 and frames[0].shape[:2] == (120, 160)
    video.unlink()


def test_a_run_planted_under_tmpdir_is_never_read(work, tmp_path):
    """``$TMPDIR/run/scene`` holds a scene that cannot load; a relative ``run`` must not reach it."""
    planted = tmp_path / "tmpdir"
    shutil.copytree(work / "work" / "run", planted / "run")
    (planted / "run" / "scene" / "scene.xml").write_text("<mujoco><planted/></mujoco>\n")
    for args in (["export", "run", "--format", "npz", "--out", "../elsewhere/planted_test.npz"],
                 ["check", "run"]):
        out = _cli(args, work / "work", tmpdir=planted)
        assert out.returncode in (0, 1), out.stderr
        assert str(planted) not in out.stdout + out.stderr
    (work / "elsewhere" / "planted_test.npz").unlink()



def test_build_compose_contacts_track_with_relative_paths_from_another_directory(hostile_kit, tmp_path, monkeypatch):
    """Every command that reads user files, given paths relative to a working directory that is neither
    the inputs' nor the outputs': each path is made absolute once, at the boundary, and nothing changes
    the working directory (which would change what a relative path means)."""
    import shutil

    from anchorhoi_sim import cli

    inputs = tmp_path / "inputs"
    shutil.copytree(hostile_kit.root, inputs, symlinks=True)
    here = tmp_path / "elsewhere"
    (here / "out").mkdir(parents=True)
    monkeypatch.chdir(here)
    monkeypatch.setenv("ANCHORHOI_WORKERS", "0")
    rel = "../inputs/"
    assert cli.main(["compose", "--static-hoi", rel + "static_hoi.json", "--object", rel + "box.obj", "--camera",
                     rel + "camera.json", "--out", "out/composed"]) == 0       # build reads --object/--camera alike
    assert (here / "out" / "composed" / "scene.xml").is_file() and os.getcwd() == str(here)
    assert cli.main(["contacts", "--scene", rel + "scene", "--interaction", "carry", "--out", "out/c.json"]) == 0
    assert json.loads((here / "out" / "c.json").read_text())["format"] == "anchorhoi_sim.contacts"
    assert cli.main(["track", "--scene", rel + "scene", "--keypoints", rel + "keypoints", "--camera",
                     rel + "camera.json", "--contacts", "out/c.json", "--out", "out/run", "--iterations", "1"]) == 0
    manifest = json.loads((here / "out" / "run" / "anchorhoi_sim.json").read_text())
    assert manifest["scene"] == str(inputs / "scene" / "scene.xml")          # recorded absolute
    assert manifest["contacts"] == str(here / "out" / "c.json")
    assert os.getcwd() == str(here) and sorted(p.name for p in here.iterdir()) == ["out"]
