"""Real captured clips (``../shared/real``) through the commands a user runs; skipped where absent."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from anchorhoi_sim.bench.real_suite import case_commands, interaction_of, run_command, score_run

REAL = Path(__file__).resolve().parents[1].parent / "shared" / "real"


def _case(name: str) -> Path:
    case = REAL / name
    if not (case / "gt.npz").is_file():
        pytest.skip(f"{case} is absent (only on developer machines)")
    return case


@pytest.mark.slow
def test_a_seed_setting_clip_tracks_through_the_users_commands(tmp_path):
    """compose -> contacts --keypoints --object-masks -> track --object-masks -> check on a table lifted by
    two hands: both hands get pairs, the labels engage them, the object follows its masks, no traceback."""
    case = _case("largetable_000_seed")
    cmds = case_commands(case, tmp_path, masks=True, interaction="lift")
    runs = {k: run_command(v) for k, v in cmds.items()}
    for step, r in runs.items():
        assert not r.traceback, f"{step}: {r.stderr}"
        assert r.code in ((0, 1) if step == "check" else (0,)), f"{step} exit {r.code}: {r.stderr}"
    pairs = json.loads(Path(cmds["contacts"][-1]).read_text())["pairs"]
    assert {p["body"] for p in pairs} == {"left_wrist", "right_wrist"}
    run = Path(cmds["check"][-1])
    labels = np.load(run / "motion.npz")["contact_labels"]
    assert labels.mean(axis=0).min() > 0.5                  # both hands hold the table most of the clip
    scores = score_run(case, run)
    assert scores["obj_pos"] < 80.0 and scores["f1"] > 0.85
    report = json.loads((run / "report.json").read_text())
    assert report["checks"]["anchor_contacts"]["status"] != "not_evaluated"


@pytest.mark.slow
def test_a_static_hoi_from_the_middle_of_the_clip_is_its_frame_k(tmp_path):
    """The seed-setting clip's static HOI is frame 17 of the open clip: composed from it, contacts and
    track with --static-frame 17 on the open clip pin frame 17 to it and track both ways from there."""
    seed, case = _case("plasticbox_001_seed"), _case("plasticbox_001")
    k = len(np.load(case / "gt.npz")["joints"]) - len(np.load(seed / "gt.npz")["joints"])
    assert k == 17
    scene, contacts, run = tmp_path / "scene", tmp_path / "contacts.json", tmp_path / "run"
    kp, cam = str(case / "keypoints"), str(case / "camera.json")
    steps = [["compose", "--static-hoi", str(seed / "static_hoi.json"), "--object", str(seed / "object.obj"),
              "--camera", cam, "--out", str(scene)],
             ["contacts", "--scene", str(scene), "--interaction", "carry", "--keypoints", kp, "--camera", cam,
              "--static-frame", str(k), "--out", str(contacts)],
             ["track", "--scene", str(scene), "--keypoints", kp, "--camera", cam, "--contacts", str(contacts),
              "--static-frame", str(k), "--out", str(run)]]
    for args in steps:
        r = run_command(args)
        assert r.code == 0 and not r.traceback, r.stderr
    m = np.load(run / "motion.npz")
    import mujoco

    model = mujoco.MjModel.from_xml_path(str(scene / "scene.xml"))
    static = model.key_qpos[mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_KEY, "static")]
    assert len(m["qpos"]) == len(np.load(case / "gt.npz")["joints"])
    assert np.abs(m["qpos"][k, :3] - static[:3]).max() < 0.01           # frame K is the static HOI
    gt = np.load(case / "gt.npz")
    pelvis = gt["joints"][:, [str(n) for n in gt["joint_names"]].index("pelvis")]
    walked = np.linalg.norm(pelvis[0] - pelvis[k])                       # the person walks up: 0.19 m
    assert walked > 0.15
    assert np.linalg.norm(m["qpos"][0, :3] - pelvis[0]) < 0.75 * walked  # tracked back toward where they started
    scores = score_run(case, run)
    assert scores["mpjpe"] < 120.0
    r = run_command(["track", "--scene", str(scene), "--keypoints", kp, "--camera", cam, "--static-frame", "999",
                     "--out", str(tmp_path / "bad")])
    assert r.code == 2 and "--static-frame" in r.stderr and not (tmp_path / "bad").exists()


def _object_errors(case: Path, run: Path) -> tuple[np.ndarray, np.ndarray]:
    """Per-frame object position (mm) and rotation (deg) errors of ``run`` against ``gt.npz``."""
    from scipy.spatial.transform import Rotation

    gt, m = np.load(case / "gt.npz"), np.load(run / "motion.npz")
    T = min(len(gt["obj_pos"]), len(m["object_pos"]))
    pos = 1000 * np.linalg.norm(m["object_pos"][:T] - gt["obj_pos"][:T], axis=1)
    quat = lambda q: Rotation.from_quat(np.asarray(q)[:, [1, 2, 3, 0]])          # noqa: E731 (w,x,y,z)
    rot = np.degrees((quat(m["object_quat"][:T]) * quat(gt["obj_quat_wxyz"][:T]).inv()).magnitude())
    return pos, rot


def _track_case(case: Path, tmp_path: Path, interaction: str) -> Path:
    """``RUN/`` of the case through the commands a user runs, with its object masks."""
    cmds = case_commands(case, tmp_path, masks=True, interaction=interaction)
    for step, cmd in cmds.items():
        r = run_command(cmd)
        assert not r.traceback and r.code in ((0, 1) if step == "check" else (0,)), f"{step}: {r.stderr}"
    return Path(cmds["check"][-1])


@pytest.mark.slow
def test_a_chair_lifted_and_turned_follows_its_masks_shape(tmp_path):
    """woodchair_003_seed: one hand lifts the chair and turns it 85 degrees about the vertical. Its convex
    hull fits the mask's hull a quarter-turn off; its surface inside the mask keeps the true turn."""
    case = _case("woodchair_003_seed")
    pos, rot = _object_errors(case, _track_case(case, tmp_path, interaction_of(case)))
    assert np.median(rot) < 10.0 and rot.max() < 30.0, rot.round(0)
    assert pos.mean() < 80.0


@pytest.mark.slow
def test_a_chair_stays_put_until_its_masks_show_it_move(tmp_path):
    """woodchair_001: the hands are on the chair from frame 45, it leaves the floor at frame 80. Until
    its masks show it move, the hands on it do not drag it."""
    case = _case("woodchair_001")
    pos, _ = _object_errors(case, _track_case(case, tmp_path, interaction_of(case)))
    gt = np.load(case / "gt.npz")["obj_pos"]
    still = np.flatnonzero(np.linalg.norm(gt - gt[0], axis=1) < 0.02)
    before = still[still < np.argmax(np.linalg.norm(gt - gt[0], axis=1) >= 0.02)]
    assert len(before) > 60
    assert pos[before].max() < 50.0, pos[before].round(0)
