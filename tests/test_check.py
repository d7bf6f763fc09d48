"""``anchorhoi-sim check``: a clean scripted run passes, deliberately broken runs fail for the right
reason, a check with nothing to measure is "not evaluated" (never PASS), thresholds are configurable,
and malformed run directories are one-line errors with nothing written."""

from __future__ import annotations

import json
import re
import shutil
import xml.etree.ElementTree as ET
from pathlib import Path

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
    assert r["version"] == 2
    # everything is measured except the anchor pairs: the scripted run has no contacts.json
    assert r["not_evaluated"] == ["anchor_contacts"]
    assert {n: c["status"] for n, c in r["checks"].items() if n != "anchor_contacts"} == \
        {n: "pass" for n in r["checks"] if n != "anchor_contacts"}
    assert all(c["passed"] is True and c["reason"] is None for n, c in r["checks"].items() if n != "anchor_contacts")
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
    from anchorhoi_sim.contacts import read_contacts

    run = tmp_path / "with_contacts"
    shutil.copytree(clean_run, run)
    pairs = read_contacts(add_contacts(run)).pairs
    assert len(pairs) >= 2 and {p.body for p in pairs} <= {"left_wrist", "right_wrist"}
    loose = thresholds_from_dict({"max_anchor_distance_mm": 50.0})
    c = check_run(run, loose)["checks"]["anchor_contacts"]
    assert c["status"] == "pass" and c["passed"] is True and c["detail"]["pairs"] == len(pairs)
    assert c["value"] == pytest.approx(1000 * np.mean([p.distance for p in pairs]), abs=1.0)
    broken = check_run(break_run(run, tmp_path / "teleport", "object_teleport"), loose)["checks"]["anchor_contacts"]
    assert broken["detail"]["max_engaged_mm"] > 150.0


def _rewrite_motion(run_dir: Path, qpos=None, contact_names=None, labels=None) -> None:
    """Replace ``run_dir/motion.npz`` by one with new qpos / contact groups / labels (others kept)."""
    run = open_run(run_dir)
    m = run.motion
    names = m.contact_names if contact_names is None else contact_names
    (run_dir / "motion.npz").unlink()
    save_run(run_dir, run.model, m.qpos if qpos is None else qpos, m.fps, names,
             m.contact_labels if labels is None else labels)


@pytest.fixture(scope="module")
def idle_run(clean_run, tmp_path_factory):
    """Nothing happens: the box rests on the floor 1.5 m away, every contact label is 0, and
    contacts.json holds the carry's anchor pairs (extracted before the box was moved)."""
    from anchorhoi_sim.physics.surfaces import object_surface

    dst = tmp_path_factory.mktemp("idle") / "run"
    shutil.copytree(clean_run, dst)
    for f in ("report.json", "report.html"):
        (dst / f).unlink(missing_ok=True)
    add_contacts(dst)
    run = open_run(dst)
    q = run.motion.qpos.copy()
    a = run.model.joint("object_root").qposadr[0]
    q[:, a:a + 3] = [1.2, 0.8, 0.0005 - object_surface(run.model).vertices[:, 2].min()]
    q[:, a + 3:a + 7] = [1, 0, 0, 0]
    _rewrite_motion(dst, q, labels=np.zeros_like(run.motion.contact_labels))
    return dst


def test_nothing_happened_is_not_evaluated_in_table_json_and_html(idle_run, capsys):
    assert cli.main(["check", str(idle_run)]) == 0            # every evaluated check passes
    out = capsys.readouterr().out
    skipped = ("contact_labels", "anchor_contacts")
    rows = {line.split()[0]: line for line in out.splitlines() if line.split() and line.split()[0] in skipped}
    assert set(rows) == set(skipped)
    for name in skipped:
        assert "NOT EVALUATED" in rows[name] and "PASS" not in rows[name]
    assert "no frame is labelled in contact and none is measured touching" in rows["contact_labels"]
    assert "no frame engages a pair" in rows["anchor_contacts"]
    assert "PASS; not evaluated: contact_labels, anchor_contacts" in out.splitlines()

    report = json.loads((idle_run / "report.json").read_text())
    assert report["passed"] and report["failed"] == [] and report["not_evaluated"] == list(skipped)
    for name in skipped:
        c = report["checks"][name]
        assert c["status"] == "not_evaluated" and c["passed"] is None and c["value"] is None and c["reason"]
    # the resting box is still simulated: being supported is measured, not assumed
    assert report["checks"]["object_drift"]["status"] == "pass"
    assert report["checks"]["object_drift"]["value"] < 1.0

    page = (idle_run / "report.html").read_text()
    for name in skipped:
        row = re.search(rf'<tr class="([^"]+)"><td>{name}</td><td>([^<]+)</td>', page)
        assert row.groups() == ("not-evaluated", "NOT EVALUATED")
    assert "tr.not-evaluated" in page
    assert re.search(r"Not evaluated[^<]*: contact_labels, anchor_contacts</p>", page)


def test_contact_checks_are_evaluated_once_something_is_labelled(idle_run, tmp_path):
    """The same idle run with the wrist labels at 1: the labels now claim contacts that never happen."""
    dst = tmp_path / "claimed"
    shutil.copytree(idle_run, dst)
    m = open_run(dst).motion
    labels = np.zeros_like(m.contact_labels)
    labels[:, [m.contact_names.index("left_wrist"), m.contact_names.index("right_wrist")]] = 1
    _rewrite_motion(dst, labels=labels)
    r = check_run(dst)
    assert r["checks"]["contact_labels"]["status"] == "fail"
    assert r["checks"]["contact_labels"]["value"] == pytest.approx(0.5)
    assert r["checks"]["anchor_contacts"]["status"] == "fail"
    assert r["checks"]["anchor_contacts"]["value"] > 1000.0                 # the box is 1.5 m away
    assert not r["passed"] and r["failed"] == ["contact_labels", "anchor_contacts"] and r["not_evaluated"] == []


def test_no_contact_groups_and_no_planted_foot_are_not_evaluated(clean_run, tmp_path, capsys):
    """Contact groups removed, and the whole interaction lifted 20 cm: no foot is ever near the floor."""
    dst = tmp_path / "lifted"
    shutil.copytree(clean_run, dst)
    run = open_run(dst)
    q = run.motion.qpos.copy()
    q[:, run.model.joint("root").qposadr[0] + 2] += 0.2
    q[:, run.model.joint("object_root").qposadr[0] + 2] += 0.2
    _rewrite_motion(dst, q, (), np.zeros((len(q), 0), np.uint8))
    assert cli.main(["check", str(dst)]) == 1
    out = capsys.readouterr().out
    r = json.loads((dst / "report.json").read_text())
    assert r["not_evaluated"] == ["contact_labels", "anchor_contacts", "foot_skating"]
    assert r["checks"]["contact_labels"]["reason"] == "the motion has no contact groups"
    assert "no planted foot" in r["checks"]["foot_skating"]["reason"]
    assert "root_residual" in r["failed"]                    # a floating human is measured, and fails
    assert out.splitlines()[-3].startswith("FAIL: ") and \
        out.splitlines()[-3].endswith("; not evaluated: contact_labels, anchor_contacts, foot_skating")


def test_too_few_frames_for_differences_are_not_evaluated(clean_run, tmp_path):
    """2 frames: no second difference (jitter) and no acceleration (residuals); 1 frame: nothing moves either."""
    dst = tmp_path / "short"
    shutil.copytree(clean_run, dst)
    m = open_run(dst).motion
    _rewrite_motion(dst, m.qpos[:2], labels=m.contact_labels[:2])
    r = check_run(dst)
    assert r["not_evaluated"] == ["anchor_contacts", "human_jitter", "object_jitter", "root_residual",
                                  "object_residual"]
    assert r["checks"]["object_drift"]["status"] == "pass" and r["checks"]["foot_skating"]["status"] == "pass"
    _rewrite_motion(dst, m.qpos[:1], labels=m.contact_labels[:1])
    r = check_run(dst)
    assert {"foot_skating", "object_drift"} <= set(r["not_evaluated"])
    assert r["checks"]["human_object_penetration"]["status"] == "pass"


def test_unmeasurable_contact_group_is_left_out_of_the_agreement(clean_run, tmp_path):
    """A group naming no body of the scene has no touch state; it is not counted as "not touching"."""
    dst = tmp_path / "unknown_group"
    shutil.copytree(clean_run, dst)
    m = open_run(dst).motion
    names = m.contact_names + ("tail",)
    _rewrite_motion(dst, contact_names=names, labels=np.ones((m.num_frames, len(names)), np.uint8))
    c = check_run(dst)["checks"]["contact_labels"]
    assert c["status"] == "pass" and c["value"] == pytest.approx(1.0)
    assert c["detail"]["unmeasured_groups"] == ["tail"]
    _rewrite_motion(dst, contact_names=("tail",), labels=np.ones((m.num_frames, 1), np.uint8))
    c = check_run(dst)["checks"]["contact_labels"]
    assert c["status"] == "not_evaluated" and "names a human body" in c["reason"]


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


def test_object_without_a_mesh_is_an_input_error(clean_run, tmp_path, capsys):
    """Penetration, floor and contact checks measure the object's mesh: a scene whose object has none
    is not a run, rather than a run on which they are quietly skipped."""
    dst = tmp_path / "no_mesh"
    shutil.copytree(clean_run, dst)
    xml = dst / "scene" / "object.xml"
    text, n = re.subn(r'<geom name="object_[^>]*/>', "", xml.read_text())
    assert n >= 2
    xml.write_text(text.replace("</body>", '<geom name="lump" type="box" size="0.1 0.1 0.1"/></body>', 1))
    assert cli.main(["check", str(dst)]) == 2
    err = capsys.readouterr().err
    assert "scene.xml" in err and "no object_visual or object_hull_NN mesh geom" in err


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


@pytest.mark.parametrize("open_top", [False, True])
def test_bounded_skin_search_gives_what_an_unbounded_one_gives_where_the_check_reads_it(open_top):
    """Deep inside, near the surface, far away, beyond 100 m: every vertex within the near radius or
    inside has its exact signed distance, and every group (a skin piece on a frame) its exact closest."""
    import trimesh

    from anchorhoi_sim.physics.penetration import skin_distances

    box = trimesh.creation.icosphere(subdivisions=3, radius=0.3)
    faces = box.faces[box.vertices[box.faces].mean(axis=1)[:, 2] < 0.25] if open_top else box.faces
    sdf = MeshDistance(box.vertices, faces)
    rng = np.random.default_rng(3)
    centres = [[0, 0, 0], [0.25, 0, 0], [0.31, 0.05, 0], [0.8, 0.1, 0.2], [2.0, -1.0, 0.5], [150.0, 0, 0],
               [0, 0, 0.29]]
    pts = np.concatenate([c + rng.normal(0, 0.03, (100, 3)) for c in centres])
    group = np.repeat(np.arange(len(centres)), 100)
    d, c, f = skin_distances(sdf, pts, group, near=0.05)
    ref, ref_c, ref_f = sdf.query(pts)
    exact = (np.abs(ref) <= 0.05) | (ref < 0)
    assert exact.sum() > 100 and (ref < 0).sum() > 100
    np.testing.assert_array_equal(d[exact], ref[exact])
    np.testing.assert_array_equal(f[exact], ref_f[exact])
    np.testing.assert_array_equal(c[exact], ref_c[exact])
    for g in range(len(centres)):
        sel = group == g
        assert d[sel].min() == ref[sel].min()
    skipped = ~np.isfinite(d)
    assert skipped.sum() > 150 and (ref[skipped] > 0.05).all() and (f[skipped] == -1).all()
    assert (ref[skipped] >= np.array([ref[group == g].min() for g in group[skipped]])).all()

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
