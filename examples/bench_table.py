"""Run the scripted benchmark and write its tables to ``docs/benchmarks.md`` (and the README's table).

    python examples/bench_table.py [--repeat 3] [--frames 150] [--baselines] [--masks] [--real [DIR]]
                                   [--out docs/benchmarks.md] [--readme README.md | --no-readme]

Every scenario of :data:`anchorhoi_sim.bench.scenarios.SCENARIOS` is scripted, rendered to OpenPose
files with keypoint noise draw 0 and tracked by ``run_track`` (what ``anchorhoi-sim bench`` does;
:func:`anchorhoi_sim.bench.runner.bench_scenario`). The page it writes starts with what the numbers
were measured on: the commit (``git rev-parse --short HEAD``, ``+dirty`` with uncommitted changes),
the date, the CPU model and core count, the load average before and after the run (times on a busy
machine are longer; accuracy does not depend on the load), and the MuJoCo, Warp and NumPy versions.

With ``--readme`` (the default: the repository's README.md) the tracking table also replaces the
block between ``<!-- bench:begin -->`` and ``<!-- bench:end -->`` in that file; a README without the
two markers is left unchanged (with a warning).
"""

from __future__ import annotations

import argparse
import datetime
import os
import platform
import subprocess
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
BEGIN, END = "<!-- bench:begin -->", "<!-- bench:end -->"

#: (key, header, format) of the README / docs tracking table.
TRACK = [("scenario", "scenario", "{}"), ("frames", "frames", "{:d}"), ("mpjpe", "MPJPE mm", "{:.1f}"),
         ("pa_mpjpe", "PA-MPJPE mm", "{:.1f}"), ("obj_pos", "object mm", "{:.1f}"),
         ("obj_rot", "object deg", "{:.2f}"), ("pen", "max pen. mm", "{:.2f}"),
         ("contact_ok", "contact <= 10 mm %", "{:.1f}"), ("label_f1", "label F1", "{:.3f}"),
         ("solve_seconds", "solve s", "{:.2f}"), ("seconds", "wall s", "{:.2f}"), ("seconds_min", "best s", "{:.2f}")]
BASELINES = [("scenario", "scenario", "{}"), ("frames", "frames", "{:d}"), ("method", "method", "{}"),
             ("cost", "final cost", "{:.1f}"), ("seconds", "s", "{:.2f}"), ("speedup", "time / LM time", "{:.1f}"),
             ("loss_ratio", "cost / LM cost", "{:.3f}"), ("mpjpe", "MPJPE mm", "{:.1f}"),
             ("obj_pos", "object mm", "{:.1f}")]
REAL = [("scenario", "capture", "{}"), ("masks", "masks", "{}"), ("frames", "frames", "{:d}"),
        ("mpjpe", "MPJPE mm", "{:.1f}"), ("pa_mpjpe", "PA-MPJPE mm", "{:.1f}"), ("g_mpjpe", "global mm", "{:.1f}"),
        ("obj_pos", "object mm", "{:.1f}"), ("obj_rot", "object deg", "{:.2f}"), ("f1", "contact F1", "{:.3f}"),
        ("pen", "max pen. mm", "{:.1f}"), ("seconds", "track s", "{:.2f}")]


def real_suite_section(path: Path) -> list[str]:
    """The real-clip suite's rows (``examples/real_suite.py --json``) and medians as Markdown lines."""
    import json

    from anchorhoi_sim.bench.real_suite import COLUMNS, medians

    rows = json.loads(path.read_text())
    out = list(rows)
    for masks in ("yes", "no"):
        for setting, seed in (("seed", True), ("open", False)):
            sel = [r for r in rows if r["masks"] == masks and r["case"].endswith("_seed") == seed]
            if sel:
                out.append(medians(sel, f"median {setting} ({len(sel)})"))
    return ["", "## Real clips", "",
            "Every case of `../shared/real` through the commands a user runs (`compose --interaction`, "
            "`contacts --keypoints`, `track`, `check`), with and without the object masks; `gt.npz` is read only "
            f"to score (`python examples/real_suite.py --json {path.name}`, rows read from that file).", "",
            markdown_table(out, COLUMNS)]


def markdown_table(rows: list[dict], columns: list[tuple[str, str, str]]) -> str:
    """A GitHub-flavoured Markdown table; a missing or non-numeric cell prints as given (``-`` if absent)."""
    def cell(row: dict, key: str, fmt: str) -> str:
        v = row.get(key)
        if isinstance(v, bool) or v is None:
            return "-" if v is None else str(v)
        try:
            return fmt.format(v)
        except (ValueError, TypeError):
            return str(v)

    out = ["| " + " | ".join(h for _, h, _ in columns) + " |", "|" + "---|" * len(columns)]
    out += ["| " + " | ".join(cell(r, k, f) for k, _, f in columns) + " |" for r in rows]
    return "\n".join(out)


def commit() -> str:
    """Short commit of the working tree, ``+dirty`` when tracked files differ from it."""
    def git(*a: str) -> str:
        return subprocess.run(["git", *a], cwd=REPO, capture_output=True, text=True, check=True).stdout.strip()
    try:
        head = git("rev-parse", "--short", "HEAD")
        return head + ("+dirty" if git("status", "--porcelain", "--untracked-files=no") else "")
    except (OSError, subprocess.CalledProcessError):
        return "unknown (not a git checkout)"


def cpu_model() -> str:
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


def load_average() -> str:
    try:
        return " / ".join(f"{x:.2f}" for x in os.getloadavg()) + " (1 / 5 / 15 min)"
    except OSError:
        return "unavailable"


def versions() -> str:
    import mujoco
    import numpy
    import warp

    return f"Python {platform.python_version()}, MuJoCo {mujoco.__version__}, Warp {warp.__version__}, NumPy {numpy.__version__}"


def machine_lines(load_before: str, load_after: str) -> list[str]:
    return [f"- commit: `{commit()}`",
            f"- date: {datetime.datetime.now(datetime.timezone.utc):%Y-%m-%d %H:%M} UTC",
            f"- machine: {os.cpu_count()} cores, {cpu_model()}, {platform.system()} {platform.release()}",
            f"- load average: {load_before} before the run, {load_after} after it",
            f"- software: {versions()}; OMP_NUM_THREADS={os.environ.get('OMP_NUM_THREADS', 'unset')}, "
            f"ANCHORHOI_WORKERS={os.environ.get('ANCHORHOI_WORKERS', 'unset')}"]


def replace_block(text: str, block: str) -> str | None:
    """``text`` with the lines between the bench markers replaced by ``block``; None without the markers."""
    i, j = text.find(BEGIN), text.find(END)
    if i < 0 or j < i:
        return None
    return text[:i + len(BEGIN)] + "\n" + block.rstrip("\n") + "\n" + text[j:]


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--frames", type=int, default=150, help="frames per scenario at 30 fps (default 150)")
    p.add_argument("--repeat", type=int, default=3, help="tracks per scenario; median and best wall time (default 3)")
    p.add_argument("--baselines", action="store_true",
                   help="also run the baselines on the final objective (LM from the truth, Adam, scipy; slow)")
    p.add_argument("--masks", action="store_true", help="also track each scenario with rendered object masks")
    p.add_argument("--real", metavar="DIR", nargs="?", const="",
                   help="also score a real capture (default ../shared/real/plasticbox_000; skipped if absent)")
    p.add_argument("--real-suite-json", type=Path, metavar="FILE",
                   help="add the real-clip suite's table from the rows examples/real_suite.py --json FILE wrote")
    p.add_argument("--out", type=Path, default=REPO / "docs" / "benchmarks.md", help="page to write")
    p.add_argument("--readme", type=Path, default=REPO / "README.md", help="README whose marked table is replaced")
    p.add_argument("--no-readme", action="store_true", help="leave the README alone")
    args = p.parse_args(argv)

    from anchorhoi_sim.bench.runner import bench_scenario
    from anchorhoi_sim.bench.scenarios import SCENARIOS

    load_before = load_average()
    rows, masked, base = [], [], []
    for name in SCENARIOS:
        print(f"tracking {name} ...", flush=True)
        r, b = bench_scenario(name, args.frames, baselines=args.baselines, repeat=args.repeat, progress=False)
        rows.append(r)
        base.extend(b)
        if args.masks:
            print(f"tracking {name} with object masks ...", flush=True)
            masked.append(bench_scenario(name, args.frames, baselines=False, repeat=args.repeat, masks=True,
                                         progress=False)[0])
    real_row = None
    if args.real is not None:
        from anchorhoi_sim.bench.real import DEFAULT_REAL, bench_real

        real = Path(args.real) if args.real else DEFAULT_REAL
        if (real / "camera.json").is_file():
            print(f"tracking the real capture {real} ...", flush=True)
            real_row = bench_real(real, progress=False)
        else:
            print(f"real capture: {real} is absent, skipped")
    load_after = load_average()

    from anchorhoi_sim.track.worker import describe

    setup = (f"{args.frames} frames per scenario at 30 fps, one 1280x720 view, keypoint noise draw 0 (3 px, "
             f"occlusion by ray casting, dropped frames); wall time is `run_track` (read the inputs, solve, write "
             f"the run directory), " + (f"the median of {args.repeat} runs, with the best beside it" if args.repeat > 1
                                         else "one run") + "; solve is the time of the solve alone (median).")
    stage_cols = [("scenario", "scenario", "{}")] + [(k, k[2:].replace("_", " ") + " s", "{:.2f}")
                                                      for k in rows[0] if k.startswith("t_")]
    page = ["# Benchmarks", "",
            "Generated by `python examples/bench_table.py`; do not edit by hand. The scenarios are scripted "
            "ground truth (`anchorhoi_sim/bench/scenarios.py`); [tracker.md](tracker.md) describes the objective.", "",
            *machine_lines(load_before, load_after), "",
            "## Tracking", "", setup, "", markdown_table(rows, TRACK), "",
            "## Stage timings", "", markdown_table(rows, stage_cols), "", f"{describe()}."]
    if masked:
        page += ["", "## With object masks", "",
                 "The same scenarios tracked with rendered object masks (`bench --masks`: MuJoCo segmentation, "
                 "5 % of the masks missing), which adds the silhouette term.", "", markdown_table(masked, TRACK)]
    if base:
        page += ["", "## Baselines on the same objective", "",
                 "The tracker's final solve (LM, ours) against the same objective started at the ground truth, "
                 "Adam from the same start, and `scipy.optimize.least_squares` with finite differences on the "
                 "first frames (reduced).", "", markdown_table(base, BASELINES)]
    if real_row is not None:
        page += ["", "## Real capture", "", markdown_table([real_row], REAL), "", f"Notes: {real_row.get('notes', '')}"]
    if args.real_suite_json is not None:
        page += real_suite_section(args.real_suite_json)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text("\n".join(page) + "\n")
    print(f"wrote {args.out}")

    if not args.no_readme:
        short = (f"Commit `{commit()}`, {os.cpu_count()} cores ({cpu_model()}), load average {load_before} "
                 f"before the run; {setup} More tables and the machine: [docs/benchmarks.md](docs/benchmarks.md).")
        block = short + "\n\n" + markdown_table(rows, TRACK)
        text = args.readme.read_text() if args.readme.is_file() else ""
        new = replace_block(text, block)
        if new is None:
            print(f"warning: {args.readme} has no {BEGIN} / {END} block; left unchanged", file=sys.stderr)
        else:
            args.readme.write_text(new)
            print(f"updated the table in {args.readme}")
    return 0


if __name__ == "__main__":
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    sys.exit(main())
