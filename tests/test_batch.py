"""``anchorhoi-sim batch``: a manifest of tiny clips (the hostile kit's 4-frame clip: the mannequin with the
bundled box) through compose -> contacts -> track -> check on a process pool and on a two-node Ray cluster.

The process-pool run is made once per module (:func:`batch_run`) and read by the tests after it (the
resume test works on a copy); those tests and the Ray cluster's are slow (each clip's compose builds
the mannequin scene in a fresh worker process), the manifest tests are not.
"""

from __future__ import annotations

import contextlib
import csv
import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

import anchorhoi_sim.cli as cli
from anchorhoi_sim.batch.manifest import read_manifest
from anchorhoi_sim.outputs import read_manifest as read_output_manifest

ROWS = [("lift_a", "lift"), ("hold_b", "hold")]


def write_manifest(folder: Path, kit, rows=ROWS, broken: bool = True) -> Path:
    """A CSV manifest in ``folder`` naming the kit's files by paths relative to ``folder``."""
    folder.mkdir(parents=True, exist_ok=True)
    rel = os.path.relpath(kit.root, folder)
    lines = ["clip,static_hoi,object,camera,keypoints,interaction"]
    lines += [f"{n},{rel}/static_hoi.json,{rel}/box.obj,{rel}/camera.json,{rel}/keypoints,{v}" for n, v in rows]
    if broken:
        (folder / "broken.obj").write_text("v 0 0 0\nv 1 0 0\nf 1 2 9\nnot an obj line\n")
        lines.append(f"broken_mesh,{rel}/static_hoi.json,broken.obj,{rel}/camera.json,{rel}/keypoints,lift")
    path = folder / "clips.csv"
    path.write_text("\n".join(lines) + "\n")
    return path


def summary(out: Path) -> dict[str, dict]:
    with open(out / "summary.csv", newline="") as fh:
        return {r["clip"]: r for r in csv.DictReader(fh)}


def qpos(run: Path) -> np.ndarray:
    with np.load(run / "motion.npz") as z:
        return z["qpos"]


@pytest.fixture(scope="module")
def batch_run(tmp_path_factory, hostile_kit):
    """``(manifest, out, exit status, stdout)`` of a process-pool batch (2 workers) over two good clips and a
    broken mesh, run from another directory with a relative manifest path and --out."""
    root = tmp_path_factory.mktemp("batch")
    manifest = write_manifest(root / "data", hostile_kit)
    (root / "cwd").mkdir()
    with pytest.MonkeyPatch.context() as mp:
        mp.chdir(root / "cwd")
        import io

        buf = io.StringIO()
        with contextlib.redirect_stdout(buf):
            code = cli.main(["batch", "../data/clips.csv", "--out", "../out", "--backend", "process", "--jobs", "2"])
    return manifest, root / "out", code, buf.getvalue()


@pytest.mark.slow
def test_process_pool_runs_each_clip_and_isolates_the_broken_mesh(batch_run):
    manifest, out, code, printed = batch_run
    assert code == 1                                     # one clip is an error row
    rows = summary(out)
    assert list(rows) == ["lift_a", "hold_b", "broken_mesh"]
    for name in ("lift_a", "hold_b"):
        r = rows[name]
        assert r["status"] == "done" and r["frames"] == "4" and r["check"] == "PASS", r
        assert float(r["track_s"]) > 0 and float(r["total_s"]) >= float(r["compose_s"])
    bad = rows["broken_mesh"]
    assert bad["status"] == "error" and bad["frames"] == ""
    assert bad["error"].startswith("compose: ") and str(manifest.parent / "broken.obj") in bad["error"]
    assert "\n" not in bad["error"]
    assert not (out / "broken_mesh").exists()           # no partial output
    assert not [p for p in out.iterdir() if p.name.startswith(".") and "partial" in p.name]
    assert "broken_mesh" in printed and "1 error(s)" in printed
    assert "compose --static-hoi" in (out / "logs" / "lift_a.log").read_text()


@pytest.mark.slow
def test_a_batch_clip_is_the_run_directory_check_and_export_open(batch_run, tmp_path):
    _, out, _, _ = batch_run
    run = out / "lift_a"
    info = read_output_manifest(run)
    assert info["kind"] == "run" and {"motion.npz", "report.json", "batch.json", "scene/scene.xml"} <= set(info["files"])
    assert json.loads((run / "report.json").read_text())["run"] == str(run)
    assert cli.main(["export", str(run), "--format", "npz", "--out", str(tmp_path / "m.npz")]) == 0
    assert qpos(run).shape[0] == 4


@pytest.mark.slow
def test_resume_skips_finished_clips_and_redoes_a_partial_one(batch_run, tmp_path):
    manifest, out0, _, _ = batch_run
    out = tmp_path / "out"
    shutil.copytree(out0, out, symlinks=True)
    before_a = (out / "lift_a" / "motion.npz").stat().st_mtime_ns
    # hold_b as a kill -9 leaves it: no run directory, its staging directory from a process now gone
    shutil.rmtree(out / "hold_b")
    gone = subprocess.Popen(["true"])
    gone.wait()
    stale = out / f".hold_b.partial-{gone.pid}-0badc0de"
    shutil.copytree(out0 / "hold_b" / "scene", stale / "scene")
    code = cli.main(["batch", str(manifest), "--out", str(out), "--backend", "process", "--jobs", "1"])
    assert code == 1
    rows = summary(out)
    assert [rows[n]["status"] for n in ("lift_a", "hold_b", "broken_mesh")] == ["skipped", "done", "error"]
    assert rows["lift_a"]["frames"] == "4" and rows["lift_a"]["check"] == "PASS"     # its recorded numbers
    assert (out / "lift_a" / "motion.npz").stat().st_mtime_ns == before_a
    assert not stale.exists()
    np.testing.assert_array_equal(qpos(out / "hold_b"), qpos(out0 / "hold_b"))


@pytest.mark.slow
def test_a_changed_row_does_not_reuse_or_replace_the_finished_clip(batch_run, tmp_path, hostile_kit):
    manifest, out0, _, _ = batch_run
    out = tmp_path / "out"
    shutil.copytree(out0, out, symlinks=True)
    changed = write_manifest(tmp_path / "m", hostile_kit, rows=[("lift_a", "carry")], broken=False)
    before = {p: p.stat().st_mtime_ns for p in (out / "lift_a").rglob("*")}
    assert cli.main(["batch", str(changed), "--out", str(out), "--backend", "process"]) == 1
    r = summary(out)["lift_a"]
    assert r["status"] == "error" and "interaction" in r["error"] and "left untouched" in r["error"]
    assert {p: p.stat().st_mtime_ns for p in (out / "lift_a").rglob("*")} == before


# --------------------------------------------------------------------------- manifests and bad input

def test_manifest_paths_resolve_against_its_directory_and_json_reads_the_same(tmp_path, hostile_kit):
    csv_path = write_manifest(tmp_path / "a", hostile_kit, broken=False)
    clips = read_manifest(csv_path)
    assert [c.clip for c in clips] == ["lift_a", "hold_b"]
    assert clips[0].static_hoi == str(hostile_kit.static_hoi) and clips[0].keypoints == str(hostile_kit.keypoints)
    rows = [{"clip": c.clip, "static_hoi": os.path.relpath(c.static_hoi, tmp_path), "object": c.object,
             "camera": c.camera, "keypoints": c.keypoints, "interaction": c.interaction, "static_frame": 0,
             "fps": 25} for c in clips]
    (tmp_path / "m.json").write_text(json.dumps({"clips": rows}))
    again = read_manifest(tmp_path / "m.json")
    assert [c.static_hoi for c in again] == [c.static_hoi for c in clips]
    assert again[0].fps == 25.0 and again[0].static_frame == 0


@pytest.mark.parametrize("row, problem", [
    ("clip,object,camera,keypoints,interaction,colour\na,o.obj,c.json,k,lift,red", "unknown column 'colour'"),
    ("clip,static_hoi,object,camera,keypoints\na,s.json,o.obj,c.json,k", "give an interaction"),
    ("clip,static_hoi,object,camera,interaction\na,s.json,o.obj,c.json,lift", "no 'keypoints'"),
    ("clip,static_hoi,object,camera,keypoints,interaction\na,s.json,o.obj,c.json,k,lift\na,s.json,o.obj,c.json,k,lift",
     "names must be unique"),
    ("clip,static_hoi,object,camera,keypoints,interaction\n../x,s.json,o.obj,c.json,k,lift", "not a plain directory name"),
    ("clip,static_hoi,object,camera,keypoints,interaction\na,s.json,o.obj,c.json,k,juggle", "unknown interaction"),
    ("clip,static_hoi,object,camera,keypoints,interaction,fps\na,s.json,o.obj,c.json,k,lift,-3", "fps must be a number > 0"),
    ("clip,object,camera,keypoints,interaction\na,o.obj,c.json,k,lift", "exactly one of static_hoi and smplx_params"),
])
def test_a_malformed_manifest_is_one_line_naming_the_file_and_nothing_is_written(tmp_path, capsys, row, problem):
    m = tmp_path / "m.csv"
    m.write_text(row + "\n")
    assert cli.main(["batch", str(m), "--out", str(tmp_path / "out"), "--backend", "process"]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith(f"anchorhoi-sim: error: {m}") and problem in err and "\n" not in err
    assert not (tmp_path / "out").exists()


def test_out_that_is_not_a_batch_output_is_refused_untouched(tmp_path, capsys, hostile_kit):
    m = write_manifest(tmp_path / "m", hostile_kit, broken=False)
    mine = tmp_path / "mine"
    mine.mkdir()
    (mine / "notes.txt").write_text("keep")
    assert cli.main(["batch", str(m), "--out", str(mine), "--backend", "process"]) == 2
    assert "is not an anchorhoi-sim batch output" in capsys.readouterr().err
    assert [p.name for p in mine.iterdir()] == ["notes.txt"]


def test_make_manifest_lists_each_clip_directory(tmp_path, capsys, hostile_kit):
    for name in ("plasticbox_000", "woodchair_001"):
        d = tmp_path / "clips" / name
        d.mkdir(parents=True)
        for src, dst in ((hostile_kit.static_hoi, "static_hoi.json"), (hostile_kit.mesh, "object.obj"),
                         (hostile_kit.camera, "camera.json"), (hostile_kit.keypoints, "keypoints")):
            (d / dst).symlink_to(src)
    (tmp_path / "clips" / "notes").mkdir()                # not a clip: skipped
    assert cli.main(["batch", "--make-manifest", str(tmp_path / "clips"),
                     "--interaction", "plasticbox=carry,lift"]) == 0
    (tmp_path / "m.csv").write_text(capsys.readouterr().out)
    clips = read_manifest(tmp_path / "m.csv")
    assert [(c.clip, c.interaction) for c in clips] == [("plasticbox_000", "carry"), ("woodchair_001", "lift")]
    assert clips[1].keypoints == str(tmp_path / "clips" / "woodchair_001" / "keypoints")


def test_backend_choice_without_ray(monkeypatch, capsys, tmp_path, hostile_kit):
    from anchorhoi_sim.batch import backends

    monkeypatch.setattr(backends, "ray_available", lambda: False)
    assert backends.resolve_backend("auto", None) == "process"
    m = write_manifest(tmp_path / "m", hostile_kit, broken=False)
    assert cli.main(["batch", str(m), "--out", str(tmp_path / "out"), "--backend", "ray"]) == 2
    assert 'pip install "anchorhoi-sim[batch]"' in capsys.readouterr().err
    assert not (tmp_path / "out").exists()


def test_ray_that_does_not_start_is_one_line_and_leaves_no_output(monkeypatch, capsys, tmp_path, hostile_kit):
    ray = pytest.importorskip("ray")

    def fail(*args, **kwargs):
        raise Exception("The current node timed out during startup.\nmore detail")

    monkeypatch.setattr(ray, "is_initialized", lambda: False)
    monkeypatch.setattr(ray, "init", fail)
    m = write_manifest(tmp_path / "m", hostile_kit, broken=False)
    assert cli.main(["batch", str(m), "--out", str(tmp_path / "out"), "--backend", "ray"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "could not start Ray (The current node timed out during startup.)" in err[0], err
    assert not (tmp_path / "out").exists()


# --------------------------------------------------------------------------- Ray

def cluster_processes() -> list[str]:
    """Pids of the processes naming a local cluster's session directory (raylets, GCS, workers, agents)."""
    from anchorhoi_sim.bench.ray_cluster import SESSION_PREFIX

    found = []
    for proc in Path("/proc").iterdir():
        with contextlib.suppress(OSError):
            if proc.name.isdigit() and SESSION_PREFIX.encode() in (proc / "cmdline").read_bytes():
                found.append(proc.name)
    return found


@pytest.mark.slow
def test_two_node_ray_cluster_gives_the_local_runs_outputs(batch_run, tmp_path):
    pytest.importorskip("ray")
    from anchorhoi_sim.bench.ray_cluster import local_cluster

    manifest, local, _, _ = batch_run
    out = tmp_path / "cluster"
    with local_cluster((1, 1)) as address:
        up = cluster_processes()
        code = cli.main(["batch", str(manifest), "--out", str(out), "--address", address])
    assert code == 1
    assert len(up) >= 4 and cluster_processes() == []     # nothing of the cluster outlives it
    rows = summary(out)
    assert [rows[n]["status"] for n in ("lift_a", "hold_b", "broken_mesh")] == ["done", "done", "error"]
    assert rows["lift_a"]["node"] != rows["hold_b"]["node"]           # one clip on each node
    for name in ("lift_a", "hold_b"):
        np.testing.assert_array_equal(qpos(out / name), qpos(local / name))
        a, b = (json.loads((d / name / "report.json").read_text())["checks"] for d in (out, local))
        assert {k: v["value"] for k, v in a.items()} == {k: v["value"] for k, v in b.items()}


def test_the_command_line_does_not_import_ray():
    code = ("import sys, anchorhoi_sim.cli as c; c.build_parser(); "
            "assert not [m for m in sys.modules if m == 'ray' or m.startswith('ray.')]; print('ok')")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert r.stdout.strip() == "ok", r.stderr


def test_a_worker_that_dies_costs_only_its_clip(monkeypatch, tmp_path):
    from batch_crash import run_or_die

    from anchorhoi_sim.batch import backends
    from anchorhoi_sim.batch.manifest import Clip

    monkeypatch.setattr(backends, "run_clip", run_or_die)
    clips = [Clip(clip=n, object="o.obj", camera="c.json", keypoints="k") for n in ("a", "crash", "b", "c")]
    rows = {r["clip"]: r for r in backends.run_process_pool(clips, tmp_path, jobs=2)}
    assert sorted(rows) == ["a", "b", "c", "crash"]
    assert rows["crash"]["status"] == "error" and "died" in rows["crash"]["error"]
    assert all(rows[n]["status"] == "done" for n in "abc")
