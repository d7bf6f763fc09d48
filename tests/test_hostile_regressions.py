"""Regression tests of the hostile-input defects the generated suite does not pin by name: a run tracked
from inside its own scene, the mesh-repair time budget and its scratch files, capped contact pairs, a
non-UTF-8 OBJ, errors naming the file, the SMPL-X pickle that asked for 2 GB."""

from __future__ import annotations

import io
import json
import os
import tempfile
from pathlib import Path

import numpy as np
import pytest
import trimesh

from anchorhoi_sim import cli
from anchorhoi_sim.errors import InputError


@pytest.fixture()
def kit(hostile_kit):
    return hostile_kit


def test_track_from_inside_the_scene_does_not_copy_itself(kit, tmp_path, monkeypatch, capsys):
    """Regression: ``track --scene . --out run`` run inside the scene copied the run into itself until the
    file names were too long."""
    import shutil

    scene = tmp_path / "scene"
    shutil.copytree(kit.scene, scene)
    monkeypatch.chdir(scene)
    monkeypatch.setenv("ANCHORHOI_WORKERS", "0")
    rc = cli.main(["track", "--scene", ".", "--keypoints", str(kit.keypoints), "--camera", str(kit.camera),
                   "--out", "run", "--iterations", "1"])
    assert rc == 0, capsys.readouterr().err
    assert (scene / "run" / "scene" / "scene.xml").is_file()
    assert not (scene / "run" / "scene" / "run").exists()
    assert not [p for p in scene.iterdir() if ".partial-" in p.name]


def _soup(path: Path, n: int, seed: int = 0) -> Path:
    rng = np.random.default_rng(seed)
    v = rng.random((3 * n, 3)) * 0.4
    trimesh.Trimesh(v, np.arange(3 * n).reshape(-1, 3), process=False).export(path)
    return path


def test_mesh_repair_stops_at_its_budget_with_advice_and_leaves_no_scratch(tmp_path, monkeypatch, capsys):
    """Regression: a 3,000-triangle soup PLY kept ``build`` busy for over 900 s (3.9 GB, no progress) and left
    a ``/tmp/anchorhoi_tetwild-*`` behind. Now pytetwild runs in a child process stopped at the budget."""
    monkeypatch.setenv("ANCHORHOI_REPAIR_BUDGET", "2")
    scratch = Path(tempfile.gettempdir())
    dead = scratch / f"anchorhoi_tetwild-{2 ** 22 + 4321}-stale"        # left by a killed process
    dead.mkdir(exist_ok=True)
    mine = {p.name for p in scratch.glob("anchorhoi_tetwild-*")} - {dead.name}
    mesh = _soup(tmp_path / "soup.ply", 300)
    rc = cli.main(["compose", "--static-hoi", str(_static_hoi(tmp_path)), "--object", str(mesh), "--out",
                   str(tmp_path / "scene")])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2 and len(err) == 1
    assert "soup.ply" in err[0] and "2 s budget" in err[0] and "ANCHORHOI_REPAIR_BUDGET" in err[0]
    assert not (tmp_path / "scene").exists()
    assert {p.name for p in scratch.glob("anchorhoi_tetwild-*")} <= mine     # ours and the stale one removed


def _static_hoi(tmp_path: Path) -> Path:
    from anchorhoi_sim.avatar.mannequin import mannequin
    from anchorhoi_sim.avatar.skeleton import BODY_JOINT_NAMES
    from anchorhoi_sim.compose.inputs import static_hoi_to_dict

    av = mannequin()
    p = tmp_path / "static_hoi.json"
    p.write_text(json.dumps(static_hoi_to_dict(dict(zip(BODY_JOINT_NAMES, av.joints)), None)))
    return p


def test_contact_pairs_beyond_the_maximum_are_subsampled_with_a_note():
    """Regression: 2,200 pairs took 25 s and 1.5 GB, 10,500 over 600 s and ~10 GB."""
    from anchorhoi_sim.track.problem import ContactPair
    from anchorhoi_sim.track.run import MAX_TRACK_PAIRS, cap_pairs

    pairs = [ContactPair("pelvis", np.zeros(3), np.full(3, i, float), 0) for i in range(2200)]
    kept, notes = cap_pairs(pairs, "c.json")
    assert len(kept) == MAX_TRACK_PAIRS and kept[0] is pairs[0] and kept[-1] is pairs[-1]
    assert len(notes) == 1 and "c.json: 2200 contact pairs subsampled" in notes[0]
    assert cap_pairs(pairs[:10]) == (pairs[:10], [])


def test_a_latin1_obj_loads_and_a_one_triangle_obj_is_one_line(tmp_path):
    """Regressions: a non-UTF-8 OBJ reported "No module named 'charset_normalizer'"; a one-triangle OBJ
    was a MuJoCo traceback."""
    from anchorhoi_sim.objects.reader import read_mesh

    tet = "v 0 0 0\nv 0.1 0 0\nv 0 0.1 0\nv 0 0 0.1\nf 1 3 2\nf 1 2 4\nf 1 4 3\nf 2 3 4\n"
    latin = tmp_path / "chaise.obj"
    latin.write_bytes(("# chaise en bois, " + "\n").encode() + "# caf\xe9\n".encode("latin-1") + tet.encode())
    mesh, _ = read_mesh(latin)
    assert len(mesh.faces) == 4
    one = tmp_path / "one.obj"
    one.write_text("v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\n")
    with pytest.raises(InputError, match="one.obj.*1 triangle"):
        read_mesh(one)


def test_errors_about_a_skeleton_or_a_view_name_the_file(kit, tmp_path, capsys):
    """Regression: some errors named no file (``skeleton: ...``, ``view 0: ...``)."""
    bad = tmp_path / "skeleton.json"
    data = json.loads(kit.static_hoi.read_text())
    data["human"]["joints3d"].pop("left_knee")
    bad.write_text(json.dumps(data))
    assert cli.main(["build", "--object", str(kit.mesh), "--skeleton", str(bad), "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and str(bad) in err[0]
    assert cli.main(["compose", "--views", str(kit.keypoints), "--cameras", str(kit.camera), "--frame", "99",
                     "--object", str(kit.mesh), "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and str(kit.keypoints) in err[0] and not (tmp_path / "o").exists()


def test_a_tiny_pickle_cannot_allocate_gigabytes():
    """Regression: a 55-byte SMPL-X pickle (``bytearray(2**31)``) took 2 GB."""
    import pickle

    from anchorhoi_sim.avatar.smplx import _RestrictedUnpickler

    for data in (b"\x80\x02cbuiltins\nbytearray\nJ\x00\x00\x00\x7f\x85R.",
                 b"\x80\x02cbuiltins\nbytes\nJ\x00\x00\x00\x7f\x85R."):
        assert len(data) < 60
        with pytest.raises(pickle.UnpicklingError, match="too much memory"):
            _RestrictedUnpickler(io.BytesIO(data), encoding="latin1").load()


def test_report_json_that_is_a_directory_and_huge_qpos_are_one_line(kit, tmp_path, capsys):
    """Regressions: ``report.json`` a directory and qpos 1e308 in ``check`` were tracebacks."""
    import shutil

    from anchorhoi_sim.motion import load_motion, save_motion

    run = tmp_path / "run"
    shutil.copytree(kit.run, run)
    (run / "report.json").mkdir()
    assert cli.main(["check", str(run)]) == 2
    assert "report.json" in capsys.readouterr().err and not (run / "report.html").exists()
    (run / "report.json").rmdir()
    m = load_motion(run / "motion.npz")
    m.qpos[:, 0] = 1e308
    os.unlink(run / "motion.npz")
    save_motion(m, run / "motion.npz")
    assert cli.main(["check", str(run)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "motion.npz" in err[0] and "plausible" in err[0]
