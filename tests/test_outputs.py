"""Output ownership (:mod:`anchorhoi_sim.outputs`): what a user made is never replaced or deleted, a
target that appears while we write is left alone, ``kill -9`` at any point leaves nothing a rerun
trips over, and stale staging siblings are cleaned up by the next run."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from anchorhoi_sim import cli
from anchorhoi_sim.errors import InputError
from anchorhoi_sim.outputs import (MANIFEST_NAME, check_output_file, clean_stale_siblings, list_files, read_manifest,
                                   sidecar, staged_directory, staged_file)


@pytest.fixture()
def run_path(hostile_kit) -> Path:
    """A 4-frame run (read-only: these tests only read it and check it is left as it was)."""
    return hostile_kit.run


def _siblings(d: Path) -> list[str]:
    return [p.name for p in d.iterdir() if ".partial-" in p.name or ".old-" in p.name]


def test_manifest_lists_kind_random_id_and_every_file(tmp_path):
    with staged_directory(tmp_path / "o", "run") as s:
        (s / "a.txt").write_text("1")
        (s / "sub").mkdir()
        (s / "sub" / "b.txt").write_text("2")
    info = json.loads((tmp_path / "o" / MANIFEST_NAME).read_text())
    assert info["kind"] == "run" and info["writer"] == "anchorhoi-sim" and len(info["id"]) == 32
    assert info["files"] == ["a.txt", "sub/b.txt"]
    with staged_directory(tmp_path / "p", "run"):
        pass
    assert read_manifest(tmp_path / "p")["id"] != info["id"]


def test_a_fake_manifest_never_lets_overwrite_wipe_a_users_directory(tmp_path):
    """Regression: ``anchorhoi_sim.json`` = ``{}`` beside ``thesis.tex`` was enough to have it wiped."""
    out = tmp_path / "out"
    out.mkdir()
    (out / MANIFEST_NAME).write_text("{}")
    (out / "thesis.tex").write_text("years of work")
    with pytest.raises(InputError, match="not written by anchorhoi-sim"):
        with staged_directory(out, "scene", overwrite=True):
            pass
    assert (out / "thesis.tex").read_text() == "years of work" and not _siblings(tmp_path)


def test_overwrite_refuses_a_users_file_inside_our_output_and_another_kind(tmp_path, run_path, capsys):
    """Regressions: a user's file inside an earlier output was deleted; ``export --format obj --out RUN
    --overwrite`` replaced a whole run directory."""
    out = tmp_path / "scene"
    with staged_directory(out, "scene") as s:
        (s / "scene.xml").write_text("<mujoco/>")
    (out / "notes.txt").write_text("mine")
    with pytest.raises(InputError, match=r"did not write \(e.g. notes.txt\)"):
        with staged_directory(out, "scene", overwrite=True):
            pass
    assert (out / "notes.txt").read_text() == "mine"
    before = sorted(list_files(run_path))
    assert cli.main(["export", str(run_path), "--format", "obj", "--out", str(run_path), "--overwrite"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "run output, not a export-obj" in err[0]
    assert sorted(list_files(run_path)) == before


def test_single_file_outputs_replace_only_our_own_unchanged_file(tmp_path, run_path, capsys):
    """Regression: ``--format csv|npz``, ``replay --video`` and ``contacts --out`` overwrote any file of the name."""
    mine = tmp_path / "motion.csv"
    mine.write_text("a user's spreadsheet\n")
    assert cli.main(["export", str(run_path), "--format", "csv", "--out", str(mine), "--overwrite"]) == 2
    assert "not written by anchorhoi-sim" in capsys.readouterr().err and mine.read_text() == "a user's spreadsheet\n"
    ours = tmp_path / "ours.csv"
    assert cli.main(["export", str(run_path), "--format", "csv", "--out", str(ours)]) == 0
    assert json.loads(sidecar(ours).read_text())["kind"] == "export"
    assert cli.main(["export", str(run_path), "--format", "csv", "--out", str(ours), "--overwrite"]) == 0
    ours.write_text(ours.read_text() + "edited by the user\n")           # changed since: no longer only ours
    assert cli.main(["export", str(run_path), "--format", "csv", "--out", str(ours), "--overwrite"]) == 2
    assert ours.read_text().endswith("edited by the user\n")
    assert not _siblings(tmp_path)


def test_a_directory_created_at_out_while_writing_is_left_alone(tmp_path, run_path, monkeypatch, capsys):
    """Regression (race): a directory made at ``--out`` during the write was moved aside and deleted."""
    from anchorhoi_sim.export import meshes

    out = tmp_path / "frames"
    real = meshes._obj_text

    def racing(groups):
        if not out.exists():
            out.mkdir()
            (out / "thesis.tex").write_text("made meanwhile")
        return real(groups)

    monkeypatch.setattr(meshes, "_obj_text", racing)
    assert cli.main(["export", str(run_path), "--format", "obj", "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "created or changed by something else" in err[0]
    assert [p.name for p in out.iterdir()] == ["thesis.tex"] and not _siblings(tmp_path)
    # and an earlier output of ours, swapped for a user's directory during an --overwrite, is not replaced
    monkeypatch.setattr(meshes, "_obj_text", real)
    out2 = tmp_path / "frames2"
    assert cli.main(["export", str(run_path), "--format", "obj", "--out", str(out2)]) == 0

    def swapping(groups):
        if read_manifest(out2) is not None:
            os.rename(out2, tmp_path / "moved")
            out2.mkdir()
            (out2 / "thesis.tex").write_text("made meanwhile")
        return real(groups)

    monkeypatch.setattr(meshes, "_obj_text", swapping)
    assert cli.main(["export", str(run_path), "--format", "obj", "--out", str(out2), "--overwrite"]) == 2
    assert [p.name for p in out2.iterdir()] == ["thesis.tex"] and not _siblings(tmp_path)


def test_a_file_created_at_out_while_writing_is_left_alone(tmp_path):
    out = tmp_path / "m.csv"
    with pytest.raises(InputError, match="created or changed by something else"):
        with staged_file(out, "export") as tmp:
            tmp.write_text("ours")
            out.write_text("theirs")
    assert out.read_text() == "theirs" and not _siblings(tmp_path) and not sidecar(out).exists()


def test_stale_siblings_of_dead_processes_are_removed_and_an_interrupted_replacement_restored(tmp_path):
    out = tmp_path / "run"
    dead = 2 ** 22 + 12345                     # above the default pid_max: no such process
    (tmp_path / f".run.partial-{dead}-aa11").mkdir()
    (tmp_path / f".m.csv.partial-{dead}-bb22.csv").write_text("half")
    old = tmp_path / f".run.old-{dead}-cc33"
    with staged_directory(old, "run") as s:     # the earlier output, moved aside by a killed replacement
        (s / "motion.npz").write_text("x")
    notes = clean_stale_siblings(out)
    assert out.is_dir() and (out / "motion.npz").read_text() == "x" and any("restored" in n for n in notes)
    assert _siblings(tmp_path) == [f".m.csv.partial-{dead}-bb22.csv"]
    check_output_file(tmp_path / "m.csv", False, (".csv",))
    assert not _siblings(tmp_path)
    alive = tmp_path / f".run.partial-{os.getppid()}-dd44"   # a running writer's staging is left alone
    alive.mkdir()
    assert any("still running" in n for n in clean_stale_siblings(out)) and alive.is_dir()


def _export_argv(run_path: Path, out: Path) -> list[str]:
    return [sys.executable, "-m", "anchorhoi_sim.cli", "export", str(run_path), "--format", "obj", "--out", str(out),
            "--overwrite"]


def _export_obj(run_path: Path, out: Path) -> subprocess.Popen:
    return subprocess.Popen(_export_argv(run_path, out), env=dict(os.environ, OMP_NUM_THREADS="1"),
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)


def _wait_for(pred, proc: subprocess.Popen, timeout: float = 120.0) -> bool:
    end = time.monotonic() + timeout
    while time.monotonic() < end and proc.poll() is None:
        if pred():
            return True
        time.sleep(0.002)
    return False


@pytest.mark.slow
def test_sigkill_while_staging_then_a_rerun_succeeds_and_leaves_no_stray_sibling(tmp_path, run_path):
    """``kill -9`` when the staging directory appears (mid-write) and after the replacement (old output being
    deleted): the output is there after each kill, and a rerun replaces it and leaves nothing named
    ``.frames.partial-*`` / ``.frames.old-*``."""
    out = tmp_path / "frames"
    assert subprocess.run(_export_argv(run_path, out), capture_output=True).returncode == 0
    first_id = read_manifest(out)["id"]

    def staging() -> list[Path]:
        return [p for p in tmp_path.iterdir() if p.name.startswith(".frames.partial-")]

    points = {
        "staging appears": lambda: bool(staging()),
        "replaced": lambda: read_manifest(out) is not None and read_manifest(out)["id"] != first_id,
    }
    killed = 0
    for name, point in points.items():
        proc = _export_obj(run_path, out)
        _wait_for(point, proc)
        if proc.poll() is None:
            proc.send_signal(signal.SIGKILL)
            killed += 1
        proc.wait()
        assert out.is_dir() and read_manifest(out) is not None, f"after kill at '{name}' the output is gone"
    assert killed >= 1                    # a kill landed while the command ran
    rerun = subprocess.run(_export_argv(run_path, out), capture_output=True, text=True, timeout=300)
    assert rerun.returncode == 0, rerun.stderr
    assert not _siblings(tmp_path), _siblings(tmp_path)
    info = read_manifest(out)
    assert sorted(info["files"]) == list_files(out) and len(info["files"]) == 4
