"""How much the real capture's score moves under rounding-level noise on its static HOI.

    python examples/real_sensitivity.py [--draws 9] [--noise 1e-12] [--real DIR]

Each draw adds N(0, noise) metres to every joint of ``static_hoi.json`` (what another machine's
arithmetic can make of the same file), then scores the capture exactly as ``bench --real`` does
(compose, contact-free track, first-touch contact pair, track). Draw 0 is the file as it is. Prints
one row per draw and the spread: MPJPE and object position error (mm), the first-touch frame.
"""

from __future__ import annotations

import argparse
import dataclasses
import re
import sys
import time
from pathlib import Path

import numpy as np

import anchorhoi_sim.compose as compose
from anchorhoi_sim.bench.real import DEFAULT_REAL, bench_real


def noisy_reader(read, noise: float, seed: int | None):
    """``read`` (``compose.read_static_hoi``) with ``N(0, noise)`` m added to every joint (none for
    ``seed`` None)."""
    def read_noisy(path):
        hoi = read(path)
        if seed is None:
            return hoi
        rng = np.random.default_rng(seed)
        return dataclasses.replace(hoi, joints3d={n: np.asarray(p, float) + rng.normal(0.0, noise, 3)
                                                  for n, p in hoi.joints3d.items()})
    return read_noisy


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--draws", type=int, default=9, help="noisy draws after the unchanged file (default 9)")
    ap.add_argument("--noise", type=float, default=1e-12, help="joint noise, metres (default 1e-12)")
    ap.add_argument("--real", type=Path, default=DEFAULT_REAL, help=f"capture directory (default {DEFAULT_REAL})")
    args = ap.parse_args(argv)
    if args.draws < 0 or not args.noise >= 0.0:
        print(f"real_sensitivity: --draws must be >= 0 and --noise >= 0 (got {args.draws}, {args.noise})",
              file=sys.stderr)
        return 2
    if not (args.real / "static_hoi.json").is_file():
        print(f"real_sensitivity: {args.real}: no real capture there (static_hoi.json missing)", file=sys.stderr)
        return 2
    read = compose.read_static_hoi
    rows = []
    print(f"{'draw':>4}  {'MPJPE mm':>8}  {'object mm':>9}  {'touch frame':>11}  {'s':>4}")
    try:
        for draw in range(args.draws + 1):
            compose.read_static_hoi = noisy_reader(read, args.noise, None if draw == 0 else draw)
            t0 = time.perf_counter()
            row = bench_real(args.real, progress=False)
            touch = re.search(r"from frame (\d+)", row["notes"])
            rows.append((row["mpjpe"], row["obj_pos"]))
            print(f"{draw:>4}  {row['mpjpe']:8.1f}  {row['obj_pos']:9.1f}  {touch.group(1) if touch else '-':>11}  "
                  f"{time.perf_counter() - t0:4.0f}", flush=True)
    finally:
        compose.read_static_hoi = read
    mp, obj = np.array(rows).T
    print(f"MPJPE {mp.min():.1f}-{mp.max():.1f} mm; object {obj.min():.1f}-{obj.max():.1f} mm (median "
          f"{np.median(obj):.1f}); {int((obj <= 50.0).sum())} of {len(obj)} runs within 50 mm")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
