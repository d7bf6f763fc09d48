"""Check that a change to the tracker leaves its results unchanged.

    python examples/refactor_equivalence.py --write-reference DIR   # outputs of the code as it is now
    python examples/refactor_equivalence.py --compare DIR           # recompute, compare with DIR

The cases: the bench scenarios sit, carry and push (150 frames, keypoint noise draw 0, no baselines,
one repeat) through :func:`~anchorhoi_sim.bench.runner.bench_scenario`, and the user's command path
on a real capture (``compose``, ``contacts --interaction carry``, ``track --object-masks``) through the
installed ``anchorhoi-sim`` command. Each case keeps its ``motion.npz`` and its bench row
(``row.json``); ``--compare`` prints, per case, the largest qpos difference, whether ``motion.npz``
is byte-identical, and the bench metrics and wall times before and after. Exit status 1 when a
motion differs and a metric moves by more than ``--tolerance`` (relative).
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

SCENARIOS = ("sit", "carry", "push")
REAL = Path("/work/shared/real/plasticbox_000_seed")
METRICS = ("mpjpe", "pa_mpjpe", "obj_pos", "obj_rot", "pen", "contact_ok", "label_f1", "label_macro_f1")
TIMES = ("seconds", "solve_seconds")


def run_scenario(name: str, out: Path, frames: int) -> None:
    """Bench scenario ``name`` into ``out/`` (run dir kept); its row goes to ``out/row.json``."""
    from anchorhoi_sim.bench.runner import bench_scenario

    row, _ = bench_scenario(name, frames, workdir=out, baselines=False, repeat=1, progress=False, noise_seed=0)
    (out / "row.json").write_text(json.dumps({k: v for k, v in row.items() if isinstance(v, (int, float, str))},
                                             indent=1))


def run_real(case: Path, out: Path) -> None:
    """``compose``, ``contacts`` and ``track`` on the real capture ``case`` into ``out/``, as a user
    types them; the track wall time goes to ``out/row.json``."""
    cli = str(Path(sys.executable).parent / "anchorhoi-sim")
    out.mkdir(parents=True, exist_ok=True)
    steps = [
        [cli, "compose", "--static-hoi", str(case / "static_hoi.json"), "--object", str(case / "object.obj"),
         "--camera", str(case / "camera.json"), "--out", str(out / "scene"), "--overwrite"],
        [cli, "contacts", "--scene", str(out / "scene"), "--interaction", "carry", "--out",
         str(out / "contacts.json"), "--overwrite"],
        [cli, "track", "--scene", str(out / "scene"), "--keypoints", str(case / "keypoints"), "--camera",
         str(case / "camera.json"), "--contacts", str(out / "contacts.json"), "--object-masks", str(case / "masks"),
         "--out", str(out / "run"), "--overwrite"],
    ]
    seconds = 0.0
    for cmd in steps:
        t0 = time.perf_counter()
        subprocess.run(cmd, check=True, stdout=subprocess.DEVNULL)
        seconds = time.perf_counter() - t0                      # the last one, track, is kept
    (out / "row.json").write_text(json.dumps({"scenario": case.name, "seconds": seconds}, indent=1))


def produce(root: Path, frames: int, cases: list[str]) -> None:
    """Every case of ``cases`` into ``root/<case>/``."""
    for name in cases:
        t0 = time.perf_counter()
        if name in SCENARIOS:
            run_scenario(name, root / name, frames)
        else:
            run_real(REAL, root / name)
        print(f"{name}: {time.perf_counter() - t0:.1f} s", flush=True)


def compare_case(ref: Path, new: Path) -> dict:
    """One table row: the two ``motion.npz`` of a case and their bench rows."""
    a, b = (d / "run" / "motion.npz" for d in (ref, new))
    qa, qb = np.load(a)["qpos"], np.load(b)["qpos"]
    ra, rb = (json.loads((d / "row.json").read_text()) for d in (ref, new))
    dq = float(np.abs(qa - qb).max()) if qa.shape == qb.shape else float("inf")
    worst = 0.0
    for k in METRICS:
        if k in ra and np.isfinite(ra[k]) and np.isfinite(rb.get(k, np.nan)):
            worst = max(worst, abs(rb[k] - ra[k]) / max(abs(ra[k]), 1e-9))
    return {"case": ref.name, "dq": dq, "identical": a.read_bytes() == b.read_bytes(), "worst": worst,
            "before": ra, "after": rb}


def print_table(rows: list[dict]) -> None:
    """The comparison table, then the metrics and wall times before / after."""
    print(f"{'case':<22} {'max |dqpos|':>12} {'byte-identical':>15} {'worst metric change':>20}")
    for r in rows:
        print(f"{r['case']:<22} {r['dq']:>12.3g} {'yes' if r['identical'] else 'no':>15} {100 * r['worst']:>19.4f}%")
    print()
    keys = [k for k in METRICS + TIMES if any(k in r["before"] for r in rows)]
    print(f"{'case':<22} {'':<7}" + "".join(f"{k:>15}" for k in keys))
    for r in rows:
        for tag in ("before", "after"):
            vals = "".join(f"{r[tag][k]:>15.4f}" if k in r[tag] else f"{'-':>15}" for k in keys)
            print(f"{r['case'] if tag == 'before' else '':<22} {tag:<7}{vals}")
    tb = sum(r["before"]["seconds"] for r in rows)
    ta = sum(r["after"]["seconds"] for r in rows)
    print(f"\ntotal track wall time: before {tb:.2f} s, after {ta:.2f} s ({100 * (ta / tb - 1):+.1f} %)")


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    g = p.add_mutually_exclusive_group(required=True)
    g.add_argument("--write-reference", metavar="DIR", type=Path, help="write the current outputs to DIR")
    g.add_argument("--compare", metavar="DIR", type=Path, help="recompute and compare with the outputs in DIR")
    p.add_argument("--workdir", type=Path, help="where --compare puts its outputs (kept; default a scratch dir)")
    p.add_argument("--frames", type=int, default=150, help="frames per bench scenario (default 150)")
    p.add_argument("--cases", default=",".join(SCENARIOS + ("real",)), help="comma-separated subset")
    p.add_argument("--tolerance", type=float, default=1e-3, help="relative metric change allowed (default 0.1 %%)")
    a = p.parse_args(argv)
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    cases = [c for c in a.cases.split(",") if c]
    if a.write_reference:
        produce(a.write_reference, a.frames, cases)
        return 0
    with tempfile.TemporaryDirectory(prefix="equivalence_") as scratch:
        root = a.workdir or Path(scratch)
        produce(root, a.frames, cases)
        rows = [compare_case(a.compare / c, root / c) for c in cases]
    print_table(rows)
    bad = [r["case"] for r in rows if not r["identical"] and r["worst"] > a.tolerance]
    return 1 if bad else 0


if __name__ == "__main__":
    sys.exit(main())
