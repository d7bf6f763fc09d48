"""``anchorhoi-sim track`` and ``anchorhoi-sim bench``."""

from __future__ import annotations

import argparse
import sys


def _cmd_track(args: argparse.Namespace) -> int:
    from anchorhoi_sim.track.worker import start_for_keypoints

    start_for_keypoints(args.keypoints, args.static_frame)    # boots while the solver's modules load
    from anchorhoi_sim.track.run import run_track

    res = run_track(args.scene, args.keypoints, args.camera, args.out, contacts=args.contacts,
                    weights=args.weights, fps=args.fps, iterations=args.iterations, overwrite=args.overwrite,
                    object_masks=args.object_masks, static_frame=args.static_frame, config=args.config)
    for w in res.warnings:
        print(f"anchorhoi-sim: warning: {w}", file=sys.stderr)
    last = res.passes[-1]
    print(f"wrote {args.out}: {len(res.qpos)} frames in {res.seconds:.2f} s "
          f"({len(res.passes)} pass(es), final cost {last.cost:.4g}, stopped: {last.reason})")
    return 0


def _cmd_bench(args: argparse.Namespace) -> int:
    from anchorhoi_sim.bench.report import BASELINE_COLUMNS, TRACK_COLUMNS, format_table
    from anchorhoi_sim.bench.runner import bench_scenario
    from anchorhoi_sim.bench.scenarios import SCENARIOS

    names = SCENARIOS if args.scenario == "all" else (args.scenario,)
    if args.scenario == "none":
        names = ()
    rows, base = [], []
    if names and args.noise_seed:
        print(f"keypoint noise draw {args.noise_seed} (the default is draw 0)")
    for n in names:
        r, b = bench_scenario(n, args.frames, baselines=not args.no_baselines, collision=args.collision,
                              repeat=args.repeat, masks=args.masks, noise_seed=args.noise_seed)
        rows.append(r)
        base.extend(b)
        print(format_table([r], TRACK_COLUMNS), flush=True)
    if rows:
        print("\ntracking\n" + format_table(rows, TRACK_COLUMNS))
        stage_cols = [("scenario", "scenario", "{}")] + [(k, k[2:].replace("_", " ") + " s", "{:.2f}")
                                                          for k in rows[0] if k.startswith("t_")]
        print("\nstage timings\n" + format_table(rows, stage_cols))
    if base:
        print("\nbaselines (same objective)\n" + format_table(base, BASELINE_COLUMNS))
    if args.real is not None:
        from pathlib import Path

        from anchorhoi_sim.bench.real import DEFAULT_REAL, bench_real

        real = Path(args.real) if args.real else DEFAULT_REAL
        if not args.real and not (real / "camera.json").is_file():
            print(f"real capture: {real} is absent, skipped")
        else:
            from anchorhoi_sim.bench.real_suite import COLUMNS

            rows = [bench_real(real, masks=m) for m in (False, True) if m is False or (real / "masks").is_dir()]
            print("\nreal capture (compose -> contacts -> track -> check)\n" + format_table(rows, COLUMNS)
                  + "".join(f"\nnotes ({'with' if r['masks'] == 'yes' else 'without'} masks): {r['notes']}"
                            for r in rows))
    if args.real_suite:
        _bench_real_suite(args.real_suite, args.real_suite_masks)
    from anchorhoi_sim.track.worker import describe

    print(f"\n{describe()}")
    return 0


def _bench_real_suite(root: str, masks: str) -> None:
    """Every case under ``root`` through the user's commands (:mod:`anchorhoi_sim.bench.real_suite`)."""
    import tempfile
    from pathlib import Path

    from anchorhoi_sim.bench.real_suite import COLUMNS, run_suite, suite_table
    from anchorhoi_sim.errors import InputError

    if not Path(root).is_dir():
        raise InputError(root, "is not a directory of real cases")
    print("\nreal suite (compose -> contacts -> track -> check per case)")
    print("  ".join(h for _, h, _ in COLUMNS), flush=True)
    with tempfile.TemporaryDirectory(prefix="real_suite_") as tmp:
        try:
            rows = run_suite(root, Path(tmp), masks={"yes": (True,), "no": (False,), "both": (True, False)}[masks],
                             echo=lambda line: print(line, flush=True))
        except FileNotFoundError as exc:
            raise InputError(root, str(exc).split(": ", 1)[-1]) from None
    print("\n" + suite_table(rows))


def register(subparsers) -> None:
    from anchorhoi_sim.cli import bounded
    from anchorhoi_sim.model.bodyfit import COLLISION_KINDS, DEFAULT_COLLISION

    t = subparsers.add_parser("track", help="track anchor keypoints into a physically checked motion",
                              description="Whole-sequence constrained least squares (Levenberg-Marquardt): "
                              "robust keypoint reprojection, anchor contacts with per-frame engaged/released "
                              "labels, MuJoCo penetration (object, floor, self), planted feet flat on the floor, a resting or "
                              "supported object (a put-down object lies flat), an object one hand drags turning with the "
                              "person's heading, smoothness, hinge limits as bounds; with --object-masks the object's outline on "
                              "its masks. The solves run from two per-frame warm starts (one carries each frame's "
                              "motion on, one holds what the keypoints do not see: depth along the camera rays) and "
                              "keep the motion whose keypoint cost ends lower; '{\"solver\": {\"warm_starts\": 1}}' "
                              "in --config runs the first alone, in about half the time. Writes RUN/motion.npz, "
                              "RUN/scene/ and RUN/solver_log.json (complete or absent). Sequences of 32 frames or "
                              "more are solved in two halves, the second in a worker process when there is a second "
                              "core (same result; ANCHORHOI_WORKERS=0 keeps one process).")
    t.add_argument("--scene", required=True, metavar="DIR", help="scene bundle from 'anchorhoi-sim build'")
    t.add_argument("--keypoints", required=True, metavar="DIR", help="OpenPose JSON directory (COCO-18 or BODY_25)")
    t.add_argument("--camera", required=True, metavar="CAM.json", help="OpenCV camera file")
    t.add_argument("--out", required=True, metavar="RUN", help="run directory to write")
    t.add_argument("--contacts", metavar="contacts.json", help="anchor contact pairs")
    t.add_argument("--object-masks", metavar="DIR",
                   help="per-frame object masks (8-bit PNG, nonzero = object, frame index = the last number in "
                        "the file name, e.g. frame_000000000012_mask.png; frames without a file are unobserved): "
                        "adds the silhouette term, the object's projected outline on the mask's")
    t.add_argument("--static-frame", type=bounded(int, 0), default=0, metavar="K",
                   help="the frame of the clip the scene's static HOI shows (default 0, the first): frames K.. are "
                        "tracked forward from it and K..0 backward")
    t.add_argument("--config", metavar="track.json",
                   help="settings over the defaults: term weights and scales, label thresholds, solver stopping "
                        "rules (sections terms, labels, solver, clearance; anchorhoi_sim/track/settings.py)")
    t.add_argument("--weights", metavar="k=v,...", help="term weights and scales over the defaults (and --config), e.g. "
                   "keypoints=1,contact=1e5,held_sigma=0.02 (names and units: WEIGHT_KEYS in "
                   "anchorhoi_sim/track/settings.py)")
    t.add_argument("--fps", type=float, default=30.0, help="frames per second (default 30)")
    t.add_argument("--iterations", type=int, help="maximum whole-sequence LM iterations of the final solve (default 25; "
                   "stops earlier on a relative cost decrease < 5e-3 by a well-predicted step or one the "
                   "model itself said would gain < 5e-3)")
    t.add_argument("--overwrite", action="store_true", help="replace RUN if it is an earlier anchorhoi-sim run")
    t.set_defaults(func=_cmd_track)
    b = subparsers.add_parser("bench", help="tracking benchmark with ground truth and baselines")
    b.add_argument("--scenario", choices=("sit", "carry", "push", "all", "none"), default="all",
                   help="synthetic scenario(s) to run ('none' with --real: only the capture)")
    b.add_argument("--frames", type=bounded(int, 10, 3000), default=150, help="frames per scenario at 30 fps (default 150)")
    b.add_argument("--real", metavar="DIR", nargs="?", const="",
                   help="also score a real capture through the user's commands, without and (if it has masks/) with "
                        "its object masks (default ../shared/real/plasticbox_000; skipped if absent)")
    b.add_argument("--real-suite", metavar="DIR",
                   help="also run every case directory under DIR (e.g. ../shared/real) through the commands a user "
                        "runs (compose, contacts --keypoints, track, check) and score it against its gt.npz: one row "
                        "per case and the medians (examples/real_suite.py is the same with more options)")
    b.add_argument("--real-suite-masks", choices=("yes", "no", "both"), default="both",
                   help="with --real-suite: track with the cases' object masks, without, or both (default both)")
    b.add_argument("--no-baselines", action="store_true",
                   help="skip the baselines on the final objective: Adam, scipy least_squares, and our LM started "
                        "at the ground truth (its loss ratio above 1: the objective, not the optimiser, prefers "
                        "what the tracker found)")
    b.add_argument("--masks", action="store_true",
                   help="also render the object's masks (MuJoCo segmentation, 5%% of frames missing) and track "
                        "with the silhouette term (track --object-masks)")
    b.add_argument("--repeat", type=bounded(int, 1, 100), default=3,
                   help="track each scenario this many times; the table shows the median and the best wall time")
    b.add_argument("--noise-seed", type=bounded(int, 0), default=0, metavar="N",
                   help="seed of the rendered keypoints' pixel noise, occlusion confidences and dropped frames "
                        "(default 0); other draws show how much the scores move with the noise "
                        "(examples/noise_draws.py runs several)")
    b.add_argument("--collision", choices=COLLISION_KINDS, default=DEFAULT_COLLISION,
                   help=f"human collision shapes of the scenario scenes (see 'build --collision'; default {DEFAULT_COLLISION})")
    b.set_defaults(func=_cmd_bench)
