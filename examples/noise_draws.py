"""How much the benchmark's scores move with the keypoint noise draw.

    python examples/noise_draws.py [--scenario all] [--draws 5] [--frames 150]

``anchorhoi-sim bench`` renders each scenario's keypoints with one draw of pixel noise, occlusion
confidences and dropped frames (``--noise-seed``, default 0). This script tracks each scenario on draws
0 .. N-1 (no baselines, one track per draw) and prints one row per draw, then per scenario the spread
and how many draws meet each accuracy target of the tracker issue (MPJPE <= 50 mm, object <= 30 mm,
penetration <= 5 mm, contact <= 10 mm on >= 95 % of engaged frames, label F1 >= 0.9).
"""

from __future__ import annotations

import argparse
import sys

import numpy as np

from anchorhoi_sim.bench.report import TRACK_COLUMNS, format_table
from anchorhoi_sim.bench.runner import bench_scenario
from anchorhoi_sim.bench.scenarios import SCENARIOS

#: (row key, label, passes, format) per accuracy target
TARGETS = (("mpjpe", "MPJPE <= 50", lambda v: v <= 50.0, "{:.1f}"),
           ("obj_pos", "object <= 30", lambda v: v <= 30.0, "{:.1f}"),
           ("pen", "pen <= 5", lambda v: v <= 5.0, "{:.2f}"),
           ("contact_ok", "contact >= 95 %", lambda v: v >= 95.0, "{:.1f}"),
           ("label_f1", "F1 >= 0.9", lambda v: v >= 0.9, "{:.3f}"))


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--scenario", choices=(*SCENARIOS, "all"), default="all", help="scenario(s) (default all)")
    ap.add_argument("--draws", type=int, default=5, help="noise draws 0 .. N-1 (default 5)")
    ap.add_argument("--frames", type=int, default=150, help="frames per scenario (default 150)")
    args = ap.parse_args(argv)
    if args.draws < 1 or args.frames < 10:
        print(f"noise_draws: --draws must be >= 1 and --frames >= 10 (got {args.draws}, {args.frames})",
              file=sys.stderr)
        return 2
    names = SCENARIOS if args.scenario == "all" else (args.scenario,)
    cols = [("scenario", "scenario", "{}"), ("draw", "draw", "{:d}")] + [
        c for c in TRACK_COLUMNS if c[0] in ("mpjpe", "pa_mpjpe", "obj_pos", "obj_rot", "pen", "contact_ok",
                                              "label_f1", "seconds")]
    rows = []
    for name in names:
        for draw in range(args.draws):
            row, _ = bench_scenario(name, args.frames, baselines=False, repeat=1, progress=False, noise_seed=draw)
            row["draw"] = draw
            rows.append(row)
            print(f"{name} draw {draw}: MPJPE {row['mpjpe']:.1f} mm, object {row['obj_pos']:.1f} mm, "
                  f"contact {row.get('contact_ok', float('nan')):.1f} %, "
                  f"label F1 {row.get('label_f1', float('nan')):.3f} ({row['seconds']:.1f} s)", flush=True)
    print("\nper draw\n" + format_table(rows, cols))
    summary = []
    for name in names:
        mine = [r for r in rows if r["scenario"] == name]
        out = {"scenario": name}
        for key, label, ok, fmt in TARGETS:
            v = np.array([r[key] for r in mine], float)
            span = f"{fmt.format(np.min(v))}-{fmt.format(np.max(v))}"
            out[label] = f"{int(sum(ok(x) for x in v))}/{len(v)} ({span})"
        summary.append(out)
    print("\ndraws meeting each target (range over draws)\n"
          + format_table(summary, [("scenario", "scenario", "{}")] + [(t[1], t[1], "{}") for t in TARGETS]))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
