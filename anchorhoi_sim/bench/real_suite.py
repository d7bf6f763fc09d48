"""The real-clip suite: every captured case through the commands a user runs, scored against ``gt.npz``.

A case directory (``../shared/real/NAME``) holds ``camera.json``, ``keypoints/`` (OpenPose JSON),
``masks/`` (object masks), ``static_hoi.json``, ``object.obj`` and ``gt.npz``. Each case runs as a
user runs it, each command a separate ``python -m anchorhoi_sim`` process::

    compose  --static-hoi static_hoi.json --object object.obj --camera camera.json --interaction VERB
             --out scene/
    contacts --scene scene/ --interaction VERB --keypoints keypoints/ --camera camera.json
             [--object-masks masks/] --out contacts.json
    track    --scene scene/ --keypoints keypoints/ --camera camera.json --contacts contacts.json
             [--object-masks masks/] --out run/
    check    run/

``gt.npz`` is read only afterwards, to score ``run/motion.npz`` and ``run/report.json``:

* ``mpjpe``: root-aligned MPJPE over the 22 SMPL-X joints (mm; pelvis subtracted per frame);
  ``pa_mpjpe`` after a per-frame similarity Procrustes fit;
* ``g_mpjpe``: global MPJPE (mm, no alignment);
* ``obj_pos`` / ``obj_rot``: mean object position (mm) and rotation (deg) error; ``obj_far``: % of
  frames with the object more than 100 mm off;
* ``f1``: contact F1 of the tracked per-hand labels (a hand is engaged when any contact group on
  that hand is) against the capture's ``contact_hands`` over frames x {left, right};
* ``pen``: the check's maximum human-object penetration (mm); ``track_s``: the track command's wall
  time (process start included).
"""

from __future__ import annotations

import json
import math
import os
import subprocess
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from anchorhoi_sim.batch.manifest import Clip, pipeline_commands
from anchorhoi_sim.bench.report import format_table, pose_errors, rotation_error_deg

#: Interaction verb per object kind (every captured case is a two-hand interaction).
INTERACTIONS = {"plasticbox": "carry", "largebox": "carry", "largetable": "lift", "woodchair": "lift"}
CASE_FILES = ("camera.json", "keypoints", "static_hoi.json", "object.obj", "gt.npz")
#: mm: an object frame this far off counts as lost.
FAR_MM = 100.0

COLUMNS = [("case", "case", "{}"), ("masks", "masks", "{}"), ("frames", "frames", "{:d}"),
           ("pairs", "pairs", "{}"), ("mpjpe", "MPJPE mm", "{:.1f}"), ("pa_mpjpe", "PA mm", "{:.1f}"),
           ("g_mpjpe", "global mm", "{:.1f}"),
           ("obj_pos", "object mm", "{:.1f}"), ("obj_rot", "object deg", "{:.1f}"),
           ("obj_far", "obj >100mm %", "{:.0f}"), ("f1", "contact F1", "{:.3f}"), ("pen", "max pen mm", "{:.1f}"),
           ("track_s", "track s", "{:.2f}"), ("status", "status", "{}")]
SUMMARY_KEYS = ("mpjpe", "pa_mpjpe", "g_mpjpe", "obj_pos", "obj_rot", "obj_far", "f1", "pen", "track_s")


def find_cases(root: str | Path) -> list[Path]:
    """Case directories under ``root`` (those holding every file of :data:`CASE_FILES`), sorted."""
    root = Path(root)
    return sorted(p for p in root.iterdir() if p.is_dir() and all((p / f).exists() for f in CASE_FILES))


def interaction_of(case: Path) -> str:
    """The interaction verb of a case from its object kind (the name before the first ``_``)."""
    return INTERACTIONS.get(case.name.split("_")[0], "hold")


@dataclass
class CommandRun:
    """One command's outcome: exit status, wall time (s) and its stderr."""

    argv: list[str]
    code: int
    seconds: float
    stderr: str
    stdout: str = ""

    @property
    def traceback(self) -> bool:
        return "Traceback (most recent call last)" in self.stderr


def run_command(args: list[str], cwd: Path | None = None) -> CommandRun:
    """Run ``python -m anchorhoi_sim ARGS`` in a fresh process; never raises on a failing command."""
    argv = [sys.executable, "-m", "anchorhoi_sim", *args]
    env = {**os.environ, "ANCHORHOI_PROGRESS": "0"}
    t0 = time.perf_counter()
    p = subprocess.run(argv, cwd=cwd, capture_output=True, text=True, env=env)
    return CommandRun(argv, p.returncode, time.perf_counter() - t0, p.stderr, p.stdout)


def case_clip(case: Path, masks: bool, interaction: str) -> Clip:
    """A case as a batch manifest row (:mod:`anchorhoi_sim.batch.manifest`), with or without its masks."""
    return Clip(clip=case.name, static_hoi=str(case / "static_hoi.json"), object=str(case / "object.obj"),
                camera=str(case / "camera.json"), keypoints=str(case / "keypoints"), interaction=interaction,
                object_masks=str(case / "masks") if masks else None)


def case_commands(case: Path, work: Path, masks: bool, interaction: str) -> dict[str, list[str]]:
    """The user's command lines for one case (``compose`` writes ``work/scene``, shared by both mask
    settings): the batch's per-clip commands (:func:`~anchorhoi_sim.batch.manifest.pipeline_commands`)."""
    tag = "masks" if masks else "nomasks"
    return pipeline_commands(case_clip(case, masks, interaction), work / "scene", work / f"contacts_{tag}.json",
                             work / f"run_{tag}")


def contact_f1(labels: np.ndarray, names: list[str], truth: np.ndarray) -> float:
    """F1 of per-hand engagement from contact-group ``labels`` ``(T, C)`` named ``names`` against
    ``truth`` ``(T, 2)`` (left, right); 1.0 when neither says any hand is engaged."""
    T = min(len(labels), len(truth))
    pred = np.zeros((T, 2), bool)
    for c, n in enumerate(names):
        side = 0 if n.startswith("left") else 1 if n.startswith("right") else None
        if side is not None:
            pred[:, side] |= labels[:T, c].astype(bool)
    gt = np.asarray(truth[:T], bool)
    tp, fp, fn = (pred & gt).sum(), (pred & ~gt).sum(), (~pred & gt).sum()
    return 1.0 if tp + fp + fn == 0 else float(2 * tp / (2 * tp + fp + fn))


def score_run(case: Path, run: Path) -> dict:
    """Scores of ``run`` (``motion.npz``, ``report.json``) against ``case/gt.npz``."""
    gt = np.load(case / "gt.npz")
    m = np.load(run / "motion.npz")
    body = [str(b) for b in m["body_names"]]
    names = [str(n) for n in gt["joint_names"]]
    T = min(len(m["qpos"]), len(gt["joints"]))
    P = m["body_pos"][:T][:, [body.index(n) for n in names]]
    G = np.asarray(gt["joints"][:T], float)
    pel = names.index("pelvis")
    root_aligned = np.linalg.norm((P - P[:, pel:pel + 1]) - (G - G[:, pel:pel + 1]), axis=2).mean()
    obj = np.linalg.norm(m["object_pos"][:T] - gt["obj_pos"][:T], axis=1)
    rot = rotation_error_deg(m["object_quat"][:T], np.asarray(gt["obj_quat_wxyz"][:T], float))
    report = json.loads((run / "report.json").read_text()) if (run / "report.json").is_file() else {}
    pen = report.get("checks", {}).get("human_object_penetration", {}).get("value", math.nan)
    order = [pel] + [i for i in range(len(names)) if i != pel]       # pose_errors aligns on column 0
    _, pa = pose_errors(P[:, order], G[:, order])
    return {"frames": T, "mpjpe": 1000 * float(root_aligned), "pa_mpjpe": pa,
            "g_mpjpe": 1000 * float(np.linalg.norm(P - G, axis=2).mean()),
            "obj_pos": 1000 * float(obj.mean()), "obj_rot": float(rot.mean()),
            "obj_far": 100 * float((obj > FAR_MM / 1000).mean()),
            "f1": contact_f1(m["contact_labels"], [str(n) for n in m["contact_names"]], gt["contact_hands"]),
            "pen": float(pen) if pen is not None else math.nan}


@dataclass
class CaseResult:
    """Scores and command outcomes of one case in one mask setting."""

    row: dict
    commands: dict[str, CommandRun] = field(default_factory=dict)


def run_case(case: Path, work: Path, masks: bool, interaction: str | None = None,
             compose: CommandRun | None = None) -> CaseResult:
    """Run one case (``compose`` already run when given) and score it; a failing command ends the case
    with its status and the last line of its stderr."""
    cmds = case_commands(case, work, masks, interaction or interaction_of(case))
    runs: dict[str, CommandRun] = {}
    row: dict = {"case": case.name, "masks": "yes" if masks else "no", "frames": 0, "pairs": "",
                 **{k: math.nan for k in SUMMARY_KEYS}, "status": "ok"}
    for step in ("compose", "contacts", "track", "check"):
        r = compose if step == "compose" and compose is not None else run_command(cmds[step])
        runs[step] = r
        if step == "check" and r.code == 1:           # the physics report failed a check: still scored
            continue
        if r.code != 0:
            last = (r.stderr.strip().splitlines() or ["(no message)"])[-1]
            row["status"] = f"{step} exit {r.code}{' TRACEBACK' if r.traceback else ''}: {last[:120]}"
            return CaseResult(row, runs)
    contacts = Path(cmds["contacts"][-1])
    row["pairs"] = len(json.loads(contacts.read_text()).get("pairs", []))
    row.update(score_run(case, Path(cmds["check"][-1])))
    row["track_s"] = runs["track"].seconds
    if any(r.traceback for r in runs.values()):
        row["status"] = "TRACEBACK"
    return CaseResult(row, runs)


def medians(rows: list[dict], label: str) -> dict:
    """A summary row: the median of every score over ``rows`` (NaN where none is finite)."""
    out: dict = {"case": label, "masks": rows[0]["masks"] if rows else "", "frames": "", "pairs": "", "status": ""}
    for k in SUMMARY_KEYS:
        v = np.array([r[k] for r in rows], float)
        out[k] = float(np.median(v[np.isfinite(v)])) if np.isfinite(v).any() else math.nan
    return out


def suite_table(rows: list[dict]) -> str:
    """Per-case rows, then the medians per setting (seed / open) and mask choice."""
    out = list(rows)
    for masks in ("yes", "no"):
        for setting, pick in (("seed", lambda n: n.endswith("_seed")), ("open", lambda n: not n.endswith("_seed"))):
            sel = [r for r in rows if r["masks"] == masks and pick(r["case"])]
            if sel:
                out.append(medians(sel, f"median {setting} ({len(sel)})"))
    return format_table(out, COLUMNS)


def run_suite(root: str | Path, work: Path, *, masks: tuple[bool, ...] = (True, False), only: str | None = None,
              interaction: str | None = None, echo=print) -> list[dict]:
    """Every case under ``root`` (names containing ``only``), each mask setting in ``masks``; case
    outputs go to ``work/NAME/``. ``echo`` receives one table line per finished case."""
    import shutil

    rows: list[dict] = []
    cases = [c for c in find_cases(root) if only is None or only in c.name]
    if not cases:
        raise FileNotFoundError(f"{root}: no real case directory (each needs {', '.join(CASE_FILES)})")
    for case in cases:
        cw = work / case.name
        if cw.exists():
            shutil.rmtree(cw)
        cw.mkdir(parents=True)
        compose = run_command(case_commands(case, cw, True, interaction or interaction_of(case))["compose"])
        for m in masks:
            res = run_case(case, cw, m, interaction, compose=compose)
            rows.append(res.row)
            echo(format_table([res.row], COLUMNS).splitlines()[-1])
    return rows
