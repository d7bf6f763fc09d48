"""``anchorhoi-sim replay``: offscreen video (frame count, size, not blank, human visible), the
no-display error, viewer key handling, ``check --video`` linking the replay, and malformed runs."""

from __future__ import annotations

import shutil

import numpy as np
import pytest

import anchorhoi_sim.cli as cli
from anchorhoi_sim.viewer.replay import KEY_LEFT, KEY_RIGHT, KEY_SPACE, _Player
from runs import MALFORMED, malformed_run, read_video, tree_state

W, H = 160, 120



@pytest.fixture(scope="module")
def run_path(tmp_path_factory, scripted_run_dir):
    run = tmp_path_factory.mktemp("replay") / "run"
    shutil.copytree(scripted_run_dir, run)                     # 12 frames, with the anchor pairs the overlay draws
    return run


def skin_pixels(frame_bgr: np.ndarray) -> int:
    """Pixels of the mannequin's skin tone (red well above blue); floor, sky and box are bluish."""
    b, r = frame_bgr[..., 0].astype(int), frame_bgr[..., 2].astype(int)
    return int(((r - b) > 40).sum())


def test_video_has_every_frame_and_shows_the_human(run_path, tmp_path, capsys):
    out = tmp_path / "replay.mp4"
    assert cli.main(["replay", str(run_path), "--video", str(out), "--width", str(W), "--height", str(H),
                     "--overlay"]) == 0
    assert "12 frames" in capsys.readouterr().out
    frames = read_video(out)
    assert len(frames) == 12
    assert all(f.shape == (H, W, 3) for f in frames)
    for f in (frames[0], frames[-1]):
        assert f.std() > 10.0                                  # not a blank frame
        assert skin_pixels(f) > 100                            # the human is in view
    # the arms rise: skin moves up in the image between the first and the last frame
    rows = [np.nonzero(((f[..., 2].astype(int) - f[..., 0]) > 40).any(axis=1))[0].min() for f in (frames[0], frames[-1])]
    assert rows[1] <= rows[0]
    assert not list(tmp_path.glob(".replay*partial*"))
    assert (tmp_path / ".replay.mp4.anchorhoi_sim.json").is_file()   # our ownership record


def test_existing_video_needs_overwrite_and_unknown_camera(run_path, tmp_path, capsys):
    out = tmp_path / "v.mp4"
    out.write_bytes(b"user data")
    assert cli.main(["replay", str(run_path), "--video", str(out)]) == 2
    assert "--overwrite" in capsys.readouterr().err and out.read_bytes() == b"user data"
    assert cli.main(["replay", str(run_path), "--video", str(tmp_path / "w.mp4"), "--camera", "nope"]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "anchor_cam" in err
    assert not (tmp_path / "w.mp4").exists()
    assert cli.main(["replay", str(run_path), "--video", str(tmp_path / "w.avi")]) == 2


def test_no_display_without_video_is_a_one_line_error(run_path, monkeypatch, capsys):
    monkeypatch.delenv("DISPLAY", raising=False)
    monkeypatch.delenv("WAYLAND_DISPLAY", raising=False)
    assert cli.main(["replay", str(run_path)]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "--video" in err and "display" in err


def test_viewer_keys_play_pause_and_scrub():
    p = _Player(5)
    assert p.playing
    p.key(KEY_SPACE)
    assert not p.playing
    p.key(KEY_LEFT)
    assert p.frame == 4                                        # wraps to the last frame
    p.key(KEY_RIGHT)
    p.key(KEY_RIGHT)
    assert p.frame == 1 and not p.playing
    p.key(KEY_SPACE)
    assert p.playing


def test_check_video_is_linked_from_the_report(checked_run_dir):
    import json

    run_path, rc = checked_run_dir                             # after `check RUN --video` (conftest)
    assert rc == (0 if json.loads((run_path / "report.json").read_text())["passed"] else 1)
    frames = read_video(run_path / "replay.mp4")
    assert len(frames) == 12 and skin_pixels(frames[0]) > 100
    page = (run_path / "report.html").read_text()
    assert 'src="replay.mp4"' in page


@pytest.mark.parametrize("case", MALFORMED)
def test_malformed_run_is_one_line_error_and_nothing_written(run_path, tmp_path, capsys, case):
    bad = malformed_run(run_path, tmp_path / case, case)
    before = tree_state(bad)
    out = tmp_path / "out.mp4"
    assert cli.main(["replay", str(bad), "--video", str(out)]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and err.startswith("anchorhoi-sim: error: ")
    assert not out.exists() and not list(tmp_path.glob(".out*"))
    assert tree_state(bad) == before


def test_headless_video_without_mujoco_gl(run_path, tmp_path):
    """A user on a headless machine who never heard of MUJOCO_GL still gets a video (EGL/OSMesa)."""
    import os
    import subprocess
    import sys

    env = {k: v for k, v in os.environ.items() if k not in ("MUJOCO_GL", "PYOPENGL_PLATFORM", "DISPLAY",
                                                            "WAYLAND_DISPLAY")}
    out = tmp_path / "headless.mp4"
    proc = subprocess.run([sys.executable, "-m", "anchorhoi_sim.cli", "replay", str(run_path), "--video", str(out),
                           "--width", "160", "--height", "120", "--fast"],
                          capture_output=True, text=True, timeout=300, env=env)
    assert proc.returncode == 0, proc.stderr[-2000:]
    frame = read_video(out)[0]
    assert frame.shape[:2] == (120, 160) and float(frame.std()) > 5.0
