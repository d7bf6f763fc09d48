"""What the worker process buys: the same tracks with the second half of each solve in this process
and in the worker, alternating, in one process.

    python examples/split_speed.py [--scenario sit|carry|push|all] [--frames 150] [--repeat 5]

For each scenario (ground truth and keypoints as in ``bench``) the whole ``track`` runs ``--repeat``
times each way (``ANCHORHOI_WORKERS=0`` and on), alternating so that both see the same spells of the
machine. Prints the median wall time of the track and of its final solve each way, their ratio, and
whether both ways gave the same motion bit for bit.
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
import time
from pathlib import Path

os.environ.setdefault("OMP_NUM_THREADS", "1")

import numpy as np  # noqa: E402


def _track_once(sc, seq, one_process: bool):
    from anchorhoi_sim.track.run import build_problem, track
    from anchorhoi_sim.track.worker import WORKERS_ENV

    saved = os.environ.get(WORKERS_ENV)
    os.environ[WORKERS_ENV] = "0" if one_process else ""
    try:
        problem = build_problem(sc.model, sc.camera, "COCO18", seq.xy, seq.conf, sc.contacts)
        t0 = time.perf_counter()
        res = track(problem, progress=False)
        return time.perf_counter() - t0, res.stages["final solve"], res.qpos
    finally:
        if saved is None:
            os.environ.pop(WORKERS_ENV, None)
        else:
            os.environ[WORKERS_ENV] = saved


def main(argv: list[str] | None = None) -> int:
    from anchorhoi_sim.bench.render import render_keypoints
    from anchorhoi_sim.bench.report import format_table
    from anchorhoi_sim.bench.scenarios import SCENARIOS, make_scenario
    from anchorhoi_sim.track import worker

    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--scenario", choices=(*SCENARIOS, "all"), default="all")
    ap.add_argument("--frames", type=int, default=150)
    ap.add_argument("--repeat", type=int, default=5)
    args = ap.parse_args(argv)
    if not worker.workers_enabled():
        print("one usable core (or ANCHORHOI_WORKERS=0): there is no worker to compare with", file=sys.stderr)
        return 2
    names = SCENARIOS if args.scenario == "all" else (args.scenario,)
    rows = []
    with tempfile.TemporaryDirectory(prefix="split_speed_") as tmp:
        for name in names:
            sc = make_scenario(name, Path(tmp) / name, frames=args.frames)
            seq, _ = render_keypoints(sc.model, sc.qpos, sc.camera)
            _track_once(sc, seq, one_process=False)             # boots the worker, loads the kernels
            times = {True: [], False: []}
            motions = {}
            for _ in range(args.repeat):
                for one in (True, False):
                    wall, final, q = _track_once(sc, seq, one)
                    times[one].append((wall, final))
                    motions[one] = q
            (w1, f1), (w2, f2) = (np.median(np.array(times[k]), axis=0) for k in (True, False))
            rows.append({"scenario": name, "frames": args.frames, "one": w1, "worker": w2, "speedup": w1 / w2,
                         "final_one": f1, "final_worker": f2, "final_speedup": f1 / f2,
                         "same": "yes" if np.array_equal(motions[True], motions[False]) else "NO"})
    cols = [("scenario", "scenario", "{}"), ("frames", "T", "{}"), ("one", "one process s", "{:.2f}"),
            ("worker", "with worker s", "{:.2f}"), ("speedup", "speed-up", "{:.2f}x"),
            ("final_one", "final solve, one s", "{:.2f}"), ("final_worker", "final solve, worker s", "{:.2f}"),
            ("final_speedup", "final speed-up", "{:.2f}x"), ("same", "same motion", "{}")]
    print(format_table(rows, cols))
    print(f"median of {args.repeat} runs each way, alternating; {worker.describe()}")
    return 0 if all(r["same"] == "yes" for r in rows) else 1


if __name__ == "__main__":
    sys.exit(main())
