"""Acceptance numbers of ``anchorhoi-sim batch`` on the real cases, printed as a table.

    python examples/batch_bench.py                       # all twenty cases of ../shared/real (a quiet machine)
    python examples/batch_bench.py --cases 4             # an evenly spread subset
    python examples/batch_bench.py --parts throughput    # only some parts (throughput, kill, cluster)

Every run is the command a user types (``python -m anchorhoi_sim batch MANIFEST --out DIR ...``) on a
manifest made by ``batch --make-manifest``:

* throughput: the cases with Ray on ``--jobs`` cores against one process running them in sequence
  (``--backend process --jobs 1``), and whether both wrote the same motions;
* kill: a Ray batch killed with SIGKILL once half its clips are finished, then rerun: how many clips
  the rerun redid (it should be exactly the unfinished ones) and what the killed run left running;
* cluster: two cases plus a row whose mesh is broken, on a two-node Ray cluster on loopback
  (``ray start --head`` + ``ray start --address``, one CPU each), against the local Ray run's outputs;
  the broken row must end as an error row while the others finish.

The object meshes are repaired and decomposed once before anything is timed (the hull cache the
commands use), so no run pays that for the others.
"""

from __future__ import annotations

import argparse
import csv
import json
import os
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from anchorhoi_sim.batch.clip import finished_record
from anchorhoi_sim.batch.manifest import Clip, make_manifest, manifest_csv
from anchorhoi_sim.bench.real_suite import INTERACTIONS

DEFAULT_ROOT = Path(__file__).resolve().parents[1].parent / "shared" / "real"
PARTS = ("throughput", "kill", "cluster")


def batch(manifest: Path, out: Path, *extra: str) -> tuple[int, float, dict[str, dict]]:
    """Run ``anchorhoi-sim batch``: exit status, wall time (s, process start included), summary rows."""
    env = {**os.environ, "ANCHORHOI_PROGRESS": "0", "OMP_NUM_THREADS": "1"}
    t0 = time.perf_counter()
    p = subprocess.run([sys.executable, "-m", "anchorhoi_sim", "batch", str(manifest), "--out", str(out), *extra],
                       env=env, capture_output=True, text=True)
    wall = time.perf_counter() - t0
    if p.returncode == 2:
        raise SystemExit(f"batch failed: {p.stderr.strip()}")
    return p.returncode, wall, read_summary(out)


def read_summary(out: Path) -> dict[str, dict]:
    with open(out / "summary.csv", newline="") as fh:
        return {r["clip"]: r for r in csv.DictReader(fh)}


def same_outputs(a: Path, b: Path, clips: list[str]) -> str:
    """Largest |qpos difference| over ``clips`` of two batch outputs, and whether every check value matches."""
    worst, checks = 0.0, True
    for c in clips:
        if not (a / c / "motion.npz").is_file() or not (b / c / "motion.npz").is_file():
            return f"{c} missing"
        with np.load(a / c / "motion.npz") as x, np.load(b / c / "motion.npz") as y:
            worst = max(worst, float(np.abs(x["qpos"] - y["qpos"]).max()))
        ra, rb = (json.loads((d / c / "report.json").read_text())["checks"] for d in (a, b))
        checks &= {k: v["value"] for k, v in ra.items()} == {k: v["value"] for k, v in rb.items()}
    return f"max |dqpos| {worst:.3g}, check values {'equal' if checks else 'DIFFER'}"


def warm_object_cache(clips: list[Clip]) -> float:
    """Repair and decompose each distinct object once, as compose's defaults do (s)."""
    from anchorhoi_sim.objects import load_object

    t0 = time.perf_counter()
    for mesh in sorted({c.object for c in clips}):
        load_object(mesh, max_hulls=16, max_hull_vertices=64, progress=False)
    return time.perf_counter() - t0


def session_processes(sid: int) -> dict[int, str]:
    """``{pid: command}`` of the live processes still in session ``sid`` (what a killed run left running)."""
    r = subprocess.run(["ps", "-o", "pid=,stat=,comm=", "-s", str(sid)], capture_output=True, text=True)
    rows = (line.split(None, 2) for line in r.stdout.splitlines())
    return {int(pid): comm for pid, stat, comm in rows if not stat.startswith("Z")}


def kill_midway(manifest: Path, out: Path, clips: list[str], jobs: int) -> dict:
    """Start a Ray batch, SIGKILL it once half the clips are finished, rerun it; what happened."""
    env = {**os.environ, "ANCHORHOI_PROGRESS": "0", "OMP_NUM_THREADS": "1"}
    p = subprocess.Popen([sys.executable, "-m", "anchorhoi_sim", "batch", str(manifest), "--out", str(out),
                          "--backend", "ray", "--jobs", str(jobs)], env=env, stdout=subprocess.DEVNULL,
                         stderr=subprocess.DEVNULL, start_new_session=True)
    want = max(1, len(clips) // 2)
    while sum(finished_record(out / c) is not None for c in clips) < want and p.poll() is None:
        time.sleep(0.5)
    os.kill(p.pid, signal.SIGKILL)
    p.wait()
    finished = {c for c in clips if finished_record(out / c) is not None}
    time.sleep(10)
    left = session_processes(p.pid)
    for pid in left:                         # what the killed run started and left behind: ours to stop
        try:
            os.kill(pid, signal.SIGKILL)
        except ProcessLookupError:
            pass
    finished_after = {c for c in clips if finished_record(out / c) is not None}
    code, wall, rows = batch(manifest, out, "--backend", "ray", "--jobs", str(jobs))
    redone = {c for c, r in rows.items() if r["status"] == "done"}
    skipped = {c for c, r in rows.items() if r["status"] == "skipped"}
    return {"finished_at_kill": len(finished), "finished_before_rerun": len(finished_after),
            "left_running": ", ".join(sorted(left.values())) or "none",
            "redone": len(redone), "skipped": len(skipped), "unfinished": len(clips) - len(finished_after),
            "only_unfinished": redone == set(clips) - finished_after and skipped == finished_after,
            "errors": sum(r["status"] == "error" for r in rows.values()), "rerun_s": wall}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("root", nargs="?", default=str(DEFAULT_ROOT), help="directory of case directories")
    ap.add_argument("--cases", type=int, default=0, help="an evenly spread subset of this many cases (default all)")
    ap.add_argument("--jobs", type=int, default=2, help="cores of the Ray runs (default 2)")
    ap.add_argument("--parts", default=",".join(PARTS), help=f"comma-separated subset of {','.join(PARTS)}")
    ap.add_argument("--work", help="keep the manifests and batch outputs here (default: a temporary directory)")
    args = ap.parse_args(argv)
    parts = [p for p in args.parts.split(",") if p]
    if not set(parts) <= set(PARTS) or not Path(args.root).is_dir():
        ap.error(f"--parts from {PARTS}; root {args.root} must be a directory of cases")
    clips = make_manifest(args.root, ",".join(f"{k}={v}" for k, v in INTERACTIONS.items()))
    if args.cases:
        idx = np.unique(np.linspace(0, len(clips) - 1, min(args.cases, len(clips))).round().astype(int))
        clips = [clips[i] for i in idx]
    names = [c.clip for c in clips]
    tmp = tempfile.TemporaryDirectory(prefix="batch_bench_")
    work = Path(args.work).absolute() if args.work else Path(tmp.name)
    work.mkdir(parents=True, exist_ok=True)
    manifest = work / "manifest.csv"
    manifest.write_text(manifest_csv(clips))
    print(f"{len(clips)} cases: {', '.join(names)}", flush=True)
    print(f"object cache warmed in {warm_object_cache(clips):.1f} s", flush=True)
    table: list[tuple[str, str, str]] = []

    if "throughput" in parts or "cluster" in parts:
        _, ray_s, ray_rows = batch(manifest, work / "ray", "--backend", "ray", "--jobs", str(args.jobs))
        print(f"Ray, {args.jobs} cores: {ray_s:.1f} s", flush=True)
    if "throughput" in parts:
        _, seq_s, seq_rows = batch(manifest, work / "sequential", "--backend", "process", "--jobs", "1")
        print(f"one process in sequence: {seq_s:.1f} s", flush=True)
        ok = sum(r["status"] == "done" for r in ray_rows.values())
        table += [("one process, in sequence", f"{seq_s:.1f} s ({60 * len(clips) / seq_s:.2f} clips/min)", ""),
                  (f"Ray on {args.jobs} cores", f"{ray_s:.1f} s ({60 * len(clips) / ray_s:.2f} clips/min), "
                                               f"{ok}/{len(clips)} done", ""),
                  ("throughput ratio", f"{seq_s / ray_s:.2f}x", ">= 1.7x"),
                  ("Ray vs sequential outputs", same_outputs(work / "ray", work / "sequential", names), "identical")]
    if "kill" in parts:
        k = kill_midway(manifest, work / "killed", names, args.jobs)
        print(f"kill -9: {k}", flush=True)
        table += [("kill -9 mid-way, rerun",
                   f"{k['finished_at_kill']} finished at the kill ({k['finished_before_rerun']} before the rerun); "
                   f"rerun redid {k['redone']}, skipped {k['skipped']}, {k['errors']} errors, in {k['rerun_s']:.1f} s",
                   "redo only the unfinished: " + ("yes" if k["only_unfinished"] else "NO")),
                  ("processes the killed run left", f"{k['left_running']} (10 s after the kill; then killed)", "none")]
    if "cluster" in parts:
        from anchorhoi_sim.bench.ray_cluster import local_cluster

        two = clips[:2]
        broken = work / "broken.obj"
        lines = Path(two[0].object).read_text().splitlines()[:2000]
        broken.write_text("\n".join(lines + ["f 1 2 99999999"]) + "\n")
        bad = Clip(**{**two[0].spec(), "clip": "broken_mesh", "object": str(broken)})
        m2 = work / "manifest_cluster.csv"
        m2.write_text(manifest_csv([*two, bad]))
        t0 = time.perf_counter()
        with local_cluster((1, 1)) as address:
            up = time.perf_counter() - t0
            _, cl_s, cl_rows = batch(m2, work / "cluster", "--address", address)
        nodes = {cl_rows[c.clip].get("node") for c in two}
        table += [("broken-mesh row", f"{cl_rows['broken_mesh']['status']}: {cl_rows['broken_mesh'].get('error', '')[:90]}",
                   "error row"),
                  ("its two other rows", ", ".join(f"{c.clip} {cl_rows[c.clip]['status']} check "
                                                   f"{cl_rows[c.clip]['check'] or '-'}" for c in two), "done"),
                  ("two-node cluster vs local Ray", same_outputs(work / "cluster", work / "ray", [c.clip for c in two])
                   + f"; {len(nodes)} nodes ran them; cluster up in {up:.0f} s, batch {cl_s:.1f} s", "identical")]

    width = max(len(a) for a, _, _ in table)
    print("\n" + f"{'acceptance':<{width}}  measured  [target]")
    for a, m, t in table:
        print(f"{a:<{width}}  {m}" + (f"  [{t}]" if t else ""))
    return 0


if __name__ == "__main__":
    sys.exit(main())
