"""Retarget tracked runs onto the two test robots and print the acceptance numbers (one row per run x robot).

    python examples/retarget_numbers.py RUN [RUN ...]           # runs written by 'track' (or the demo)
    python examples/retarget_numbers.py --track plasticbox_001_seed largebox_001_seed --demo --work /tmp/rt

``--track CASE`` tracks ``../shared/real/CASE`` through the user's commands (compose, contacts and track
with object masks, :func:`anchorhoi_sim.bench.real_suite.case_commands`); ``--demo`` runs
``anchorhoi-sim demo`` (its run directory is retargeted). Robots: ``../shared/robots`` (the Unitree G1
URDF and InterMimic's SMPL-X humanoid). Each (run, robot) is retargeted twice in this process; the
second call's solve is timed (frames/s by wall clock and by CPU time, the machine's load inflating the
first). Acceptance per row: ``quality``: contact gap <= 10 mm, penetration <= 2 % of frames and <= 10 mm
deep, no joint limit or velocity violation, foot sliding no worse than the human's (holosoma's sliding
duration with floor contact by height, on both motions; ``slide_mm``: mean horizontal toe step per
floor-contact frame); ``100fps``: the solve's wall-clock rate (``fps_cpu``: frames per CPU second, less
inflated by a loaded machine).
"""

from __future__ import annotations

import argparse
import shutil
import sys
import tempfile
from pathlib import Path

SHARED = Path(__file__).resolve().parents[1].parent / "shared"
ROBOTS = {"g1": SHARED / "robots" / "g1_29dof" / "g1_29dof_with_hand.urdf",
          "smplx": SHARED / "robots" / "intermimic_smplx" / "omomo.xml"}
HEAD = ("run", "robot", "frames", "gap_mm", "pen_%", "pen_mm", "self_%", "preserve", "slide_%", "human_slide_%",
        "slide_mm", "human_slide_mm", "limits", "vel", "fps", "fps_cpu", "quality", "100fps")


def track_case(case: Path, work: Path) -> Path:
    from anchorhoi_sim.bench.real_suite import case_commands, interaction_of, run_command

    cmds = case_commands(case, work, True, interaction_of(case))
    for step in ("compose", "contacts", "track"):
        r = run_command(cmds[step])
        if r.code != 0:
            raise SystemExit(f"{case.name}: {step} exit {r.code}: {r.stderr.strip().splitlines()[-1:]}")
    return Path(cmds["track"][-1])


def row(run: Path, name: str, robot: Path, work: Path) -> list[str]:
    from anchorhoi_sim.retarget.run import retarget

    out = work / f"{run.parent.name}_{run.name}_{name}"
    for _ in range(2):                  # the second call is the one timed
        shutil.rmtree(out, ignore_errors=True)
        res = retarget(run, robot, out, progress=False)
    m = res.metrics
    ok = (m["contact_gap_m"] <= 0.01 and m["penetration_duration"] <= 0.02 and m["penetration_max_depth_m"] <= 0.01
          and m["joint_limit_violations"] == 0 and m["joint_velocity_violations"] == 0
          and m["foot_sliding"] <= m["human_foot_sliding"] + 1e-12)
    return [f"{run.parent.name}/{run.name}", name, str(m["frames"]), f"{1000 * m['contact_gap_m']:.1f}",
            f"{100 * m['penetration_duration']:.1f}", f"{1000 * m['penetration_max_depth_m']:.1f}",
            f"{100 * m['self_penetration_duration']:.1f}", f"{m['contact_preservation']:.3f}",
            f"{100 * m['foot_sliding']:.1f}", f"{100 * m['human_foot_sliding']:.1f}", f"{m['foot_slide_mm']:.2f}",
            f"{m['human_foot_slide_mm']:.2f}", str(m["joint_limit_violations"]),
            str(m["joint_velocity_violations"]), f"{m['frames_per_second']:.0f}", f"{m['frames_per_cpu_second']:.0f}",
            "yes" if ok else "NO", "yes" if m["frames_per_second"] >= 100 else "NO"]


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("runs", nargs="*", help="run directories written by 'track'")
    ap.add_argument("--track", nargs="*", default=[], metavar="CASE", help="../shared/real cases to track first")
    ap.add_argument("--demo", action="store_true", help="run 'anchorhoi-sim demo' and retarget its run")
    ap.add_argument("--work", help="keep the tracked and retargeted runs here (default: a temporary directory)")
    args = ap.parse_args(argv)
    missing = [str(p) for p in ROBOTS.values() if not p.is_file()]
    if missing:
        print(f"retarget_numbers: {missing[0]}: not found (../shared/robots)", file=sys.stderr)
        return 2
    with tempfile.TemporaryDirectory(prefix="retarget_numbers_") as tmp:
        work = Path(args.work).absolute() if args.work else Path(tmp)
        work.mkdir(parents=True, exist_ok=True)
        runs = [Path(r).absolute() for r in args.runs]
        if args.demo:
            from anchorhoi_sim.bench.real_suite import run_command

            demo = work / "anchorhoi_demo"
            if not (demo / "motion.npz").is_file():
                run_command(["demo", "--out", str(demo)])
            runs.append(demo)
        for case in args.track:
            cw = work / case
            cw.mkdir(exist_ok=True)
            run = cw / "run_masks"
            runs.append(run if (run / "motion.npz").is_file() else track_case(SHARED / "real" / case, cw))
        rows = [row(run, name, robot, work) for run in runs for name, robot in ROBOTS.items()]
    widths = [max(len(h), *(len(r[i]) for r in rows)) for i, h in enumerate(HEAD)]
    print("  ".join(h.ljust(w) for h, w in zip(HEAD, widths)))
    for r in rows:
        print("  ".join(c.ljust(w) for c, w in zip(r, widths)))
    return 0 if all(r[-1] == r[-2] == "yes" for r in rows) else 1


if __name__ == "__main__":
    sys.exit(main())
