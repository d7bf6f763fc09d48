"""What a user sees in a browser: the report's replay video plays in headless Chromium, and the web
replay viewer (``replay RUN --web``) shows the human where the camera sees it and follows the timeline
when the user scrubs it. One Chromium for the module, driven over the DevTools protocol (tests/browser.py);
the browser tests skip when no Chromium is installed (Debian: ``apt-get install chromium``)."""

from __future__ import annotations

import json
import socket
from pathlib import Path

import pytest

import anchorhoi_sim.cli as cli
from anchorhoi_sim.run_dir import open_run
from browser import Chromium, find_chromium, report_video, web_viewer_check

W, H = 1280, 720


@pytest.fixture(scope="module")
def browser():
    exe = find_chromium()
    if exe is None:
        pytest.skip("no Chromium (Debian: apt-get install chromium)")
    b = Chromium(exe, W, H)
    yield b
    b.close()


@pytest.fixture(scope="module")
def checked_run(checked_run_dir) -> Path:
    """A run after ``anchorhoi-sim check RUN --video`` (report.json, report.html, replay.mp4; conftest)."""
    return checked_run_dir[0]


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_report_video_plays_in_chromium(browser, checked_run):
    state = report_video(browser, checked_run / "report.html")
    motion = open_run(checked_run).motion
    assert state["error"] is None, state
    assert state["readyState"] >= 2 and state["width"] > 0                  # HAVE_CURRENT_DATA: it decodes
    assert abs(state["duration"] - motion.num_frames / motion.fps) <= 1.01 / motion.fps
    # every file the page links is there after the run, and so is the run it names
    assert state["linked"] and all(f.is_file() for f in state["linked"]), state["linked"]
    assert Path(json.loads((checked_run / "report.json").read_text())["run"]).is_dir()


def test_web_viewer_shows_the_human_and_scrubbing_moves_it(browser, checked_run):
    pytest.importorskip("viser")
    from anchorhoi_sim.viewer.web import WebReplay

    run = open_run(checked_run)
    replay = WebReplay(run, port=_free_port())
    try:
        got = web_viewer_check(browser, run, replay)
    finally:
        replay.close()
    assert got["skin_inside"] > 2000, "the human is not drawn where the camera sees it"
    assert got["skin_inside"] > 0.8 * got["skin_total"]                  # (the panel and a toast are elsewhere)
    assert got["frame_after"] == got["slider_after"] == run.motion.num_frames - 1
    assert got["changed"] > 500, "scrubbing to the last frame did not change the human"
    assert got["skin_inside_after"] > 2000


def test_web_port_in_use_is_a_one_line_error(checked_run, capsys):
    pytest.importorskip("viser")
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        s.listen(1)
        port = s.getsockname()[1]
        assert cli.main(["replay", str(checked_run), "--web", "--port", str(port)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "--port" in err[0], err


def test_without_h264_the_video_falls_back_to_mp4v_with_a_warning(tmp_path, monkeypatch):
    import numpy as np

    from anchorhoi_sim.viewer import video_writer
    from runs import read_video

    monkeypatch.setattr(video_writer, "_ffmpeg_has_x264", lambda: None)
    with pytest.warns(video_writer.VideoCodecWarning, match="browsers do not play"):
        writer = video_writer.Mp4Writer(tmp_path / "old.mp4", 96, 64, 30.0)
    for k in range(5):
        writer.write(np.full((64, 96, 3), 40 * k, np.uint8))
    writer.close()
    assert writer.codec == "mp4v" and len(read_video(tmp_path / "old.mp4")) == 5


def test_web_without_viser_is_a_one_line_error_naming_the_extra(checked_run, monkeypatch, capsys):
    monkeypatch.setitem(__import__("sys").modules, "viser", None)          # as if the extra were not installed
    assert cli.main(["replay", str(checked_run), "--web"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "anchorhoi-sim[web]" in err[0], err
