"""How much the bounded skin search saves the physics check: the human-object distances of tracked
runs measured both ways in one process, alternating.

    python examples/check_speed.py [RUN ...] [--repeat 3]

RUN: run directories (``anchorhoi-sim track`` output; e.g. the ``run_masks`` / ``run_nomasks`` of an
``examples/real_suite.py --work DIR``); without any, the demo is tracked first. For each run the
distances of every skin vertex to the object's mesh (``physics.penetration.human_object_distances``)
are taken ``--repeat`` times with every vertex searched without bound (the reference) and with the
bounded search, alternating, and compared. Prints per run the median seconds of each, their ratio,
and whether depth, closest approach per body and contact candidates are identical.
"""

from __future__ import annotations

import argparse
import os
import statistics
import sys
import tempfile
import time
from pathlib import Path

os.environ.setdefault("OMP_NUM_THREADS", "1")

import numpy as np  # noqa: E402


def _same(a, b) -> bool:
    """Whether two :class:`~anchorhoi_sim.physics.penetration.HumanObjectDistances` agree exactly."""
    return (np.array_equal(a.depth, b.depth) and a.deepest_body == b.deepest_body
            and np.array_equal(a.body_distance, b.body_distance) and len(a.near) == len(b.near)
            and all(np.array_equal(x.points, y.points) and np.array_equal(x.distance, y.distance)
                    and np.array_equal(x.normals, y.normals) for x, y in zip(a.near, b.near)))


def measure(run_dir: Path, repeat: int) -> dict:
    """Median seconds of both searches on ``run_dir`` and whether they agree."""
    from anchorhoi_sim.physics.config import Thresholds
    from anchorhoi_sim.physics.penetration import human_object_distances
    from anchorhoi_sim.physics.surfaces import HumanSurface, human_pieces, object_surface, trajectory
    from anchorhoi_sim.run_dir import open_run

    run = open_run(run_dir)
    traj = trajectory(run.model, run.motion.qpos, run.motion.fps)
    human = HumanSurface.from_pieces(human_pieces(run.model, run.human_bodies))
    obj = object_surface(run.model)
    support = Thresholds().support_distance_m
    times: dict[bool, list[float]] = {False: [], True: []}
    out = {}
    for _ in range(repeat):
        for bounded in (False, True):
            t0 = time.perf_counter()
            out[bounded] = human_object_distances(run.model, traj, human, obj, support, bounded=bounded)
            times[bounded].append(time.perf_counter() - t0)
    full, bnd = statistics.median(times[False]), statistics.median(times[True])
    return {"run": str(run_dir), "frames": traj.num_frames, "vertices": human.num_vertices,
            "faces": len(obj.faces), "full_s": full, "bounded_s": bnd, "ratio": full / bnd,
            "same": _same(out[False], out[True])}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("runs", nargs="*", type=Path, help="tracked run directories (default: the demo's)")
    ap.add_argument("--repeat", type=int, default=3, help="measurements of each search per run (median)")
    args = ap.parse_args(argv)
    if args.repeat < 1:
        ap.error(f"--repeat must be at least 1, got {args.repeat}")
    runs = list(args.runs)
    from anchorhoi_sim.errors import InputError
    from anchorhoi_sim.run_dir import open_run

    for run in runs:                                   # every run readable before any is measured
        try:
            open_run(run)
        except InputError as exc:
            ap.exit(2, f"{ap.prog}: error: {exc}\n")
    if not runs:
        from anchorhoi_sim.demo import run_demo

        out = Path(tempfile.mkdtemp(prefix="check_speed_")) / "demo"
        run_demo(out)
        runs = [p.parent for p in out.rglob("motion.npz")][:1]
    head = f"{'run':<44} {'frames':>6} {'skin verts':>10} {'obj faces':>9} {'unbounded s':>11} {'bounded s':>9} {'ratio':>6}  same"
    print(head)
    print("-" * len(head), flush=True)
    rows = []
    for run in runs:                                   # a row as each run is measured
        r = measure(run, args.repeat)
        rows.append(r)
        name = r["run"] if len(r["run"]) <= 44 else "..." + r["run"][-41:]
        print(f"{name:<44} {r['frames']:>6} {r['vertices']:>10} {r['faces']:>9} {r['full_s']:>11.2f} "
              f"{r['bounded_s']:>9.2f} {r['ratio']:>5.1f}x  {'yes' if r['same'] else 'NO'}", flush=True)
    if len(rows) > 1:
        print(f"median ratio {statistics.median(r['ratio'] for r in rows):.1f}x; "
              f"total {sum(r['full_s'] for r in rows):.1f} s -> {sum(r['bounded_s'] for r in rows):.1f} s")
    return 0 if all(r["same"] for r in rows) else 1


if __name__ == "__main__":
    sys.exit(main())
