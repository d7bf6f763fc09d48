"""``anchorhoi-sim check``: a clean scripted run passes, deliberately broken runs fail for the right
reason, thresholds are configurable, and malformed run directories are one-line errors with nothing written."""

from __future__ import annotations

import json
import re
import xml.etree.ElementTree as ET

import numpy as np
import pytest

import anchorhoi_sim.cli as cli
from anchorhoi_sim.errors import InputError
from anchorhoi_sim.physics import check_run, thresholds_from_dict
from anchorhoi_sim.physics.checks import joint_limit_violation
from anchorhoi_sim.physics.kernels import MeshDistance
from anchorhoi_sim.physics.skating import foot_skating, omomo_foot_sliding
from anchorhoi_sim.run_dir import open_run
from runs import BREAKS, MALFORMED, add_contacts, break_run, make_scripted_run, malformed_run, save_run, tree_state



@pytest.fixture(scope="module")
def clean_run(tmp_path_factory, hull_cache):
    return make_scripted_run(tmp_path_factory.mktemp("check") / "run", hull_cache=hull_cache)


@pytest.fixture(scope="module")
def clean_report(clean_run):
    return check_run(clean_run)


def test_clean_scripted_run_passes(clean_report):
    r = clean_report
    assert r["passed"], r["failed"]
    assert r["checks"]["human_object_penetration"]["value"] <= 5.0
    drift = r["checks"]["object_drift"]
    assert drift["value"] is not None and 0.0 <= drift["value"] < 10.0
    assert len(r["per_frame"]["object_drift_cm"]) == r["frames"]
    # the box rests on the forearms: the contact groups touch and agree with the labels
    assert r["checks"]["contact_labels"]["value"] == pytest.approx(1.0)
    assert r["metrics"]["contact_ratio"] == pytest.approx(1.0)
    # standing still: the floor carries the weight, nothing is left over
    assert r["checks"]["root_residual"]["value"] < 0.02
    assert r["checks"]["root_residual"]["detail"]["mean_required_root_force_frac"] == pytest.approx(1.0, abs=0.05)


@pytest.mark.parametrize("kind,reason", [("object_into_body", "human_object_penetration"),
                                         ("feet_into_floor", "human_floor_penetration"),
                                         ("object_teleport", "object_jitter")])
def test_broken_motion_fails_for_the_right_reason(clean_run, tmp_path, kind, reason):
    assert kind in BREAKS
    report = check_run(break_run(clean_run, tmp_path / kind, kind))
    assert not report["passed"]
    assert reason in report["failed"]
    c = report["checks"][reason]
    assert c["value"] > c["threshold"]
    if kind == "object_into_body":
        assert c["value"] > 20.0                       # the 5 cm shift minus the resting gap and contact
        assert "penetration_volume" in report["failed"]
    elif kind == "feet_into_floor":
        assert c["value"] == pytest.approx(30.0, abs=2.0)
        assert report["failed"] == ["human_floor_penetration"]   # nothing else moved relative to anything
    else:
        assert c["frame"] == report["frames"] // 2
        assert report["checks"]["object_drift"]["value"] > 15.0   # the simulated box does not jump


def test_anchor_contacts_from_contacts_json(clean_run, tmp_path):
    """Pairs extracted at frame 0 keep their distance in the rigid carry; a teleported box breaks them."""
    import shutil

    from anchorhoi_sim.contacts import read_contacts

    run = tmp_path / "with_contacts"
    shutil.copytree(clean_run, run)
    pairs = read_contacts(add_contacts(run)).pairs
    assert len(pairs) >= 2 and {p.body for p in pairs} <= {"left_wrist", "right_wrist"}
    loose = thresholds_from_dict({"max_anchor_distance_mm": 50.0})
    c = check_run(run, loose)["checks"]["anchor_contacts"]
    assert c["passed"] and c["detail"]["pairs"] == len(pairs)
    assert c["value"] == pytest.approx(1000 * np.mean([p.distance for p in pairs]), abs=1.0)
    broken = check_run(break_run(run, tmp_path / "teleport", "object_teleport"), loose)["checks"]["anchor_contacts"]
    assert broken["detail"]["max_engaged_mm"] > 150.0


def test_cli_check_writes_report_json_and_html(clean_run, capsys):
    assert cli.main(["check", str(clean_run)]) == 0
    out = capsys.readouterr().out
    assert "PASS" in out
    report = json.loads((clean_run / "report.json").read_text())
    assert report["format"] == "anchorhoi_sim.report" and report["passed"]
    page = (clean_run / "report.html").read_text()
    assert page.count("<svg") >= 4 and "object_drift" in page and "<script" not in page
    for svg in re.findall(r"<svg.*?</svg>", page, flags=re.S):
        ET.fromstring(svg)                                           # every plot is well-formed SVG
    assert "http://" not in page.replace('xmlns="http://www.w3.org/2000/svg"', "")   # self-contained
    assert not list(clean_run.glob(".*partial*"))


def test_config_overrides_thresholds_and_rejects_unknown_keys(clean_run, tmp_path, capsys):
    strict = tmp_path / "strict.json"
    strict.write_text(json.dumps({"max_object_drift_cm": 0.01}))
    assert cli.main(["check", str(clean_run), "--config", str(strict)]) == 1
    assert json.loads((clean_run / "report.json").read_text())["failed"] == ["object_drift"]
    capsys.readouterr()
    before = tree_state(clean_run)
    bad = tmp_path / "bad.json"
    bad.write_text(json.dumps({"max_penetration_mm": 3}))
    assert cli.main(["check", str(clean_run), "--config", str(bad)]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "unknown threshold" in err and "bad.json" in err
    assert tree_state(clean_run) == before
    with pytest.raises(InputError, match="fraction"):
        thresholds_from_dict({"max_skate_ratio_frac": 2.0})
    with pytest.raises(InputError, match=">= 0"):
        thresholds_from_dict({"max_object_drift_cm": -1})
    with pytest.raises(InputError, match="finite number"):
        thresholds_from_dict({"max_object_drift_cm": "10"})


@pytest.mark.parametrize("case", MALFORMED)
def test_malformed_run_is_one_line_error_and_nothing_written(clean_run, tmp_path, capsys, case):
    bad = malformed_run(clean_run, tmp_path / case, case)
    for f in ("report.json", "report.html"):
        (bad / f).unlink(missing_ok=True)
    before = tree_state(bad)
    assert cli.main(["check", str(bad)]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and err.startswith("anchorhoi-sim: error: ")
    assert ("scene" in err) if case in ("missing_scene", "broken_scene") else ("motion.npz" in err)
    assert tree_state(bad) == before


def test_missing_run_directory_and_bad_quaternion(clean_run, tmp_path):
    import shutil

    with pytest.raises(InputError, match="run directory not found"):
        open_run(tmp_path / "nope")
    dst = tmp_path / "badquat"
    shutil.copytree(clean_run, dst)
    run = open_run(dst)
    q = run.motion.qpos.copy()
    q[3, run.model.joint("object_root").qposadr[0] + 3:][:4] *= 2.0
    (dst / "motion.npz").unlink()
    save_run(dst, run.model, q, run.motion.fps)
    with pytest.raises(InputError, match="object_root.*frame 3"):
        open_run(dst)


# --------------------------------------------------------------------------- units of the checks

def test_signed_distance_inside_outside_and_open_mesh():
    import trimesh

    box = trimesh.creation.box(extents=(0.4, 0.2, 0.1))
    pts = np.array([[0.0, 0.0, 0.0], [0.19, 0.0, 0.0], [0.3, 0.0, 0.0], [0.0, 0.0, 0.08]])
    d, closest, face = MeshDistance(box.vertices, box.faces).query(pts)
    assert d == pytest.approx([-0.05, -0.01, 0.1, 0.03], abs=1e-6)
    assert closest[2] == pytest.approx([0.2, 0.0, 0.0], abs=1e-6) and np.all(face >= 0)
    # an open scan (top face missing) still classifies the inside by its winding number
    top = np.flatnonzero(box.face_normals[:, 2] > 0.9)
    open_box = trimesh.Trimesh(box.vertices, np.delete(box.faces, top, axis=0), process=False)
    d_open, _, _ = MeshDistance(open_box.vertices, open_box.faces).query(pts[:1] + [0, 0, -0.02])
    assert d_open[0] < 0


def test_omomo_foot_sliding_and_skating_ratio():
    T, fps = 31, 30.0
    planted = np.zeros((T, 3))
    planted[:, 2] = 0.02
    sliding = planted.copy()
    sliding[:, 0] = np.arange(T) * 0.01                                   # 1 cm per frame = 0.3 m/s
    # OMOMO: sum of displacement * (2 - 2^(h/H)) over frames below H, / T, in mm
    expected = (T - 1) * 0.01 * (2 - 2 ** (0.02 / 0.04)) / T * 1000
    assert omomo_foot_sliding(sliding, 0.04) == pytest.approx(expected)
    assert omomo_foot_sliding(planted, 0.04) == 0.0
    high = sliding.copy()
    high[:, 2] = 0.3                                                      # swinging foot: not sliding
    assert omomo_foot_sliding(high, 0.04) == 0.0
    sk = foot_skating({"left_foot": sliding, "right_foot": planted}, fps, ankle_height=0.08, toe_height=0.04,
                      skate_height=0.05, skate_speed=0.1)
    assert sk.ratio == pytest.approx(1.0) and sk.mean_speed == pytest.approx(0.3)
    calm = foot_skating({"left_foot": planted, "right_foot": planted}, fps, ankle_height=0.08, toe_height=0.04,
                        skate_height=0.05, skate_speed=0.1)
    assert calm.ratio == 0.0 and calm.omomo_sliding_mm == 0.0


def test_joint_limit_violation_names_the_joint(clean_run):
    run = open_run(clean_run)
    q = run.motion.qpos[:3].copy()
    j = run.model.joint("left_knee_y")
    q[1, j.qposadr[0]] = j.range[1] + np.deg2rad(5.0)
    worst, names = joint_limit_violation(run.model, q)
    assert np.rad2deg(worst) == pytest.approx([0.0, 5.0, 0.0], abs=1e-9)
    assert names[1] == "left_knee_y"


@pytest.mark.parametrize("flight", ["hover", "ballistic"])
def test_object_residual_is_its_weight_when_hovering_and_zero_in_free_fall(clean_run, tmp_path, flight):
    """Inverse dynamics of the object alone: a box hanging in the air needs its full weight from
    nowhere; a box falling at g needs nothing."""
    import shutil

    import mujoco

    dst = tmp_path / flight
    shutil.copytree(clean_run, dst)
    run = open_run(dst)
    q = run.motion.qpos.copy()
    a = run.model.joint("object_root").qposadr[0]
    t = np.arange(len(q)) / run.motion.fps
    q[:, a:a + 3] = [1.5, 1.0, 12.0]                                    # far from the human and the floor
    q[:, a + 3:a + 7] = [1, 0, 0, 0]
    if flight == "ballistic":
        q[:, a + 2] -= 0.5 * 9.81 * t ** 2
    (dst / "motion.npz").unlink()
    save_run(dst, run.model, q, run.motion.fps, (), np.zeros((len(q), 0), np.uint8))
    r = check_run(dst)
    frac = r["checks"]["object_residual"]["value"]
    if flight == "hover":
        assert frac == pytest.approx(1.0, abs=1e-3) and "object_residual" in r["failed"]
        assert r["checks"]["object_drift"]["value"] > 0.9 * 100 * 0.5 * 9.81 * t[-1] ** 2   # it falls in the sim
    else:
        assert frac < 0.05 and "object_residual" not in r["failed"]
        assert r["checks"]["object_drift"]["value"] < 2.0
    assert mujoco.mj_name2id(run.model, mujoco.mjtObj.mjOBJ_BODY, "object") >= 0
