"""``anchorhoi-sim track`` and ``anchorhoi-sim bench``."""

from __future__ import annotations

import argparse


def _cmd_track(args: argparse.Namespace) -> int:
    from anchorhoi_sim.track.run import run_track

    res = run_track(args.scene, args.keypoints, args.camera, args.out, contacts=args.contacts,
                    weights=args.weights, fps=args.fps, iterations=args.iterations, overwrite=args.overwrite)
    for w in res.warnings:
        print(f"warning: {w}")
    last = res.passes[-1]
    print(f"wrote {args.out}: {len(res.qpos)} frames in {res.seconds:.2f} s "
          f"({len(res.passes)} pass(es), final cost {last.cost:.4g}, stopped: {last.reason})")
    return 0


def _cmd_bench(args: argparse.Namespace) -> int:
    from anchorhoi_sim.bench.report import BASELINE_COLUMNS, TRACK_COLUMNS, format_table
    from anchorhoi_sim.bench.runner import bench_scenario
    from anchorhoi_sim.bench.scenarios import SCENARIOS

    if args.real:
        from anchorhoi_sim.errors import InputError

        raise InputError(args.real, "--real is not implemented yet (real-capture scoring is pending)")
    names = SCENARIOS if args.scenario == "all" else (args.scenario,)
    rows, base = [], []
    for n in names:
        r, b = bench_scenario(n, args.frames, baselines=not args.no_baselines)
        rows.append(r)
        base.extend(b)
        print(format_table([r], TRACK_COLUMNS), flush=True)
    print("\ntracking\n" + format_table(rows, TRACK_COLUMNS))
    if base:
        print("\nbaselines (same objective)\n" + format_table(base, BASELINE_COLUMNS))
    return 0


def register(subparsers) -> None:
    t = subparsers.add_parser("track", help="track anchor keypoints into a physically checked motion",
                              description="Whole-sequence constrained least squares: writes RUN/motion.npz, "
                              "RUN/scene/ and RUN/solver_log.json (complete or absent).")
    t.add_argument("--scene", required=True, metavar="DIR", help="scene bundle from 'anchorhoi-sim build'")
    t.add_argument("--keypoints", required=True, metavar="DIR", help="OpenPose JSON directory (COCO-18 or BODY_25)")
    t.add_argument("--camera", required=True, metavar="CAM.json", help="OpenCV camera file")
    t.add_argument("--out", required=True, metavar="RUN", help="run directory to write")
    t.add_argument("--contacts", metavar="contacts.json", help="anchor contact pairs")
    t.add_argument("--masks", metavar="DIR", help="person/object masks (not supported yet: rejected)")
    t.add_argument("--weights", metavar="k=v,...", help="objective weights, e.g. keypoints=1,contact=1e5")
    t.add_argument("--fps", type=float, default=30.0, help="frames per second (default 30)")
    t.add_argument("--iterations", type=int, default=6, help="whole-sequence LM iterations after the warm start (default 6)")
    t.add_argument("--overwrite", action="store_true", help="replace RUN if it is an earlier anchorhoi-sim run")
    t.set_defaults(func=_track_entry)
    b = subparsers.add_parser("bench", help="tracking benchmark with ground truth and baselines")
    b.add_argument("--scenario", choices=("sit", "carry", "push", "all"), default="all")
    b.add_argument("--frames", type=int, default=150)
    b.add_argument("--real", metavar="DIR", help="score a real capture directory (not implemented yet: rejected)")
    b.add_argument("--no-baselines", action="store_true", help="skip Adam / scipy baselines")
    b.set_defaults(func=_cmd_bench)


def _track_entry(args: argparse.Namespace) -> int:
    from anchorhoi_sim.errors import InputError

    if args.masks:
        raise InputError(args.masks, "--masks is not supported yet (silhouette term not implemented)")
    return _cmd_track(args)
