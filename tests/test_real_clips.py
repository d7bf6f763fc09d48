"""Real captured clips (``../shared/real``) through the commands a user runs; skipped where absent."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from anchorhoi_sim.bench.real_suite import case_commands, run_command, score_run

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
