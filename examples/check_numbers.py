"""Print the numbers of the physics check, the exports and the replay (issue: physics check, robotics
export, replay viewer).

    python examples/check_numbers.py [--run RUN | --frames 150] [--keep DIR]

Takes a tracked run (``--run``, e.g. one written by ``anchorhoi-sim demo``; by default the demo is run
first), checks it and its three deliberately broken variants (object 5 cm vertically into the body,
feet 3 cm into the floor, object teleported 20 cm at one frame), exports every format and measures its
round-trip error, and renders the replay video offscreen. Timings are wall-clock on this machine.
"""

from __future__ import annotations

import argparse
import os
import shutil
import sys
import tempfile
import time
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "egl")
os.environ.setdefault("OMP_NUM_THREADS", "1")

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO / "tests"))

import cv2  # noqa: E402

from anchorhoi_sim.export import FORMATS, export_run  # noqa: E402
from anchorhoi_sim.export.verify import round_trip_error  # noqa: E402
from anchorhoi_sim.physics import check_run  # noqa: E402
from anchorhoi_sim.run_dir import open_run  # noqa: E402
from anchorhoi_sim.viewer.replay import render_video  # noqa: E402
from anchorhoi_sim.demo import run_demo  # noqa: E402
from runs import BREAKS, break_run  # noqa: E402

EXPECTED = {"object_into_body": "human_object_penetration", "feet_into_floor": "human_floor_penetration",
            "object_teleport": "object_jitter"}
NAMES = {"npz": "motion.npz", "mjcf-keyframes": "keyframes.xml", "csv": "motion.csv", "phc": "motion.pkl",
         "intermimic": "hoi.npz", "obj": "meshes", "gltf": "motion.glb"}


def _size(path: Path) -> int:
    return sum(p.stat().st_size for p in path.rglob("*") if p.is_file()) if path.is_dir() else path.stat().st_size


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--run", metavar="RUN", help="an existing tracked run directory (left unchanged; the broken "
                                                 "variants and exports go to the work directory)")
    ap.add_argument("--frames", type=int, default=150, help="frames of the demo run made without --run")
    ap.add_argument("--keep", metavar="DIR", help="write everything here instead of a temporary directory")
    args = ap.parse_args()
    work = Path(args.keep) if args.keep else Path(tempfile.mkdtemp(prefix="check_numbers-"))
    work.mkdir(parents=True, exist_ok=True)

    if args.run:
        run_dir = Path(args.run)
        print(f"tracked run: {run_dir}\n")
    else:
        t0 = time.perf_counter()
        run_dir = work / "demo"
        run_demo(run_dir, overwrite=True, frames=args.frames)
        print(f"\ntracked run: {run_dir} (anchorhoi-sim demo, {args.frames} frames) in {time.perf_counter() - t0:.1f} s\n")

    print("== physics check")
    t0 = time.perf_counter()
    report = check_run(run_dir)
    t_check = time.perf_counter() - t0
    print(f"{'check (unit)':<36} {'clean':>12}", *(f"{k:>22}" for k in BREAKS))
    broken = {}
    for kind in BREAKS:
        dst = work / f"broken_{kind}"
        if dst.exists():
            shutil.rmtree(dst)
        broken[kind] = check_run(break_run(run_dir, dst, kind))
    for name, c in report["checks"].items():
        cells = []
        for r in [report] + [broken[k] for k in BREAKS]:
            cc = r["checks"][name]
            v = "n/a" if cc["value"] is None else f"{cc['value']:.4g}"
            cells.append(f"{v}{'' if cc['passed'] else ' FAIL'}")
        print(f"{name + ' (' + c['unit'] + ')':<36} {cells[0]:>12}", *(f"{x:>22}" for x in cells[1:]))
    print(f"{'verdict':<36} {'PASS' if report['passed'] else 'FAIL':>12}",
          *(f"{'PASS' if broken[k]['passed'] else 'FAIL':>22}" for k in BREAKS))
    for kind in BREAKS:
        ok = EXPECTED[kind] in broken[kind]["failed"]
        print(f"  {kind}: fails {', '.join(broken[kind]['failed'])}  -> expected {EXPECTED[kind]}: "
              f"{'yes' if ok else 'NO'}")
    print(f"  contact ratio {report['metrics']['contact_ratio']:.3f}; OMOMO foot sliding "
          f"{report['metrics']['omomo_foot_sliding_mm']:.3g} mm; object drift final "
          f"{report['metrics']['object_drift_final_cm']:.3g} cm")
    print(f"  check time {t_check:.2f} s  (stages: " + ", ".join(f"{k} {v:.2f}" for k, v in report["timings_s"].items())
          + ")\n")

    print("== exports (write + read back)")
    run = open_run(run_dir)
    out = work / "exports"
    if out.exists():
        shutil.rmtree(out)
    out.mkdir()
    print(f"{'format':<16} {'file':<16} {'bytes':>10} {'write s':>8} {'round-trip max |err|':>22}")
    for fmt in FORMATS:
        t0 = time.perf_counter()
        path = export_run(run, fmt, out / NAMES[fmt])
        dt = time.perf_counter() - t0
        err = round_trip_error(run, fmt, path)
        print(f"{fmt:<16} {NAMES[fmt]:<16} {_size(path):>10} {dt:>8.2f} {err:>22.3g}  {'<= 1e-6' if err <= 1e-6 else 'FAIL'}")

    print("\n== replay video (offscreen)")
    t0 = time.perf_counter()
    info = render_video(run, work / "replay.mp4", overlay=True, overwrite=True)
    dt = time.perf_counter() - t0
    cap = cv2.VideoCapture(str(info.path))
    frames = []
    while True:
        ok, f = cap.read()
        if not ok:
            break
        frames.append(f)
    skin = [int(((f[..., 2].astype(int) - f[..., 0]) > 40).sum()) for f in frames]
    print(f"{info.path.name}: {len(frames)} frames read back (wrote {info.frames}), {info.width}x{info.height}, "
          f"{info.fps:g} fps, backend {info.backend}, {dt:.1f} s ({info.frames / dt:.1f} frames/s)")
    print(f"  pixel std min {min(float(f.std()) for f in frames):.1f}; skin pixels min {min(skin)} "
          f"({100 * min(skin) / (info.width * info.height):.1f} % of the frame)")
    print(f"everything under {work}")


if __name__ == "__main__":
    main()
