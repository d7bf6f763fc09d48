"""``anchorhoi-sim demo``: one complete run directory from the embedded default."""

from __future__ import annotations

import json

import mujoco
import numpy as np
import pytest

from anchorhoi_sim.demo import EXPORT_NAMES, run_demo
from anchorhoi_sim.export import read_export
from anchorhoi_sim.physics import check_run
from runs import break_run, read_video

#: The demo tracks 150 frames, checks, exports and renders them: the whole module is the slow lane.
pytestmark = pytest.mark.slow


@pytest.fixture(scope="module")
def demo_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("demo") / "run"
    code = run_demo(out)                        # the default: 150 frames, as a user runs it
    return out, code


def test_demo_writes_a_complete_run(demo_run):
    out, code = demo_run
    assert code in (0, 1)
    for rel in ("scene/scene.xml", "motion.npz", "report.json", "report.html", "replay.mp4", "solver_log.json",
                "contacts.json", "inputs/keypoints", "anchorhoi_sim.json"):
        assert (out / rel).exists(), rel
    assert not [p for p in out.parent.iterdir() if ".partial-" in p.name]


def test_demo_composes_frame_0_and_takes_contacts_from_it(demo_run):
    from anchorhoi_sim.compose import read_static_hoi
    from anchorhoi_sim.contacts import read_contacts

    out, _ = demo_run
    hoi = read_static_hoi(out / "inputs" / "static_hoi.json")
    model = mujoco.MjModel.from_xml_path(str(out / "scene" / "scene.xml"))
    d = mujoco.MjData(model)
    d.qpos[:] = model.key("static").qpos
    mujoco.mj_kinematics(model, d)
    err = [np.linalg.norm(d.xpos[model.body(n).id] - x) for n, x in hoi.joints3d.items()]
    assert max(err) < 0.01                                   # the scene's static keyframe is the composed HOI
    manifest = json.loads((out / "anchorhoi_sim.json").read_text())
    assert manifest["demo"]["compose"]["joint_error_mm_max"] < 10.0
    for key in ("scene", "keypoints", "camera", "contacts"):          # recorded inside the run
        assert (out / manifest[key]).exists(), key
    contacts = read_contacts(out / "inputs" / "contacts.json")
    assert contacts.interaction == "sit" and contacts.pairs
    assert {p.region for p in contacts.pairs} <= {"buttocks", "thighs", "back"}
    assert (out / "inputs" / "object.obj").is_file()


def test_demo_scene_and_keyframes_load(demo_run):
    out, _ = demo_run
    model = mujoco.MjModel.from_xml_path(str(out / "scene" / "scene.xml"))
    assert model.nkey >= 1
    keys = out / "exports" / EXPORT_NAMES["mjcf-keyframes"]
    frames = read_export("mjcf-keyframes", keys)
    assert np.asarray(frames["qpos"]).shape[1] == model.nq


def test_demo_report_reports_drift_and_penetration(demo_run):
    out, code = demo_run
    report = json.loads((out / "report.json").read_text())
    assert "object_drift" in report["checks"] and report["checks"]["object_drift"]["value"] is not None
    assert "human_object_penetration" in report["checks"]
    assert (code == 0) == report["passed"]


def test_demo_report_passes(demo_run):
    out, code = demo_run
    report = json.loads((out / "report.json").read_text())
    failed = [name for name, c in report["checks"].items() if not c["passed"]]
    assert report["passed"] and code == 0, failed
    assert report["checks"]["human_object_penetration"]["value"] <= 5.0


def test_demo_video_is_valid_and_not_blank(demo_run):
    out, _ = demo_run
    frames = read_video(out / "replay.mp4")
    assert len(frames) == 150
    assert frames[0].shape[:2] == (360, 640)
    assert all(float(f.std()) > 5.0 for f in frames)


@pytest.mark.parametrize("kind,reason", [("object_into_body", "human_object_penetration"),
                                         ("feet_into_floor", "human_floor_penetration"),
                                         ("object_teleport", "object_jitter")])
def test_breaking_the_tracked_demo_motion_fails_for_the_right_reason(demo_run, tmp_path, kind, reason):
    out, _ = demo_run
    report = check_run(break_run(out, tmp_path / kind, kind))
    assert not report["passed"]
    assert reason in report["failed"], report["failed"]
    c = report["checks"][reason]
    assert c["value"] > c["threshold"]
