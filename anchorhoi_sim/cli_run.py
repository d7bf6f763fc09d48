"""``anchorhoi-sim check | export | replay RUN``: commands that read a run directory.

* ``check RUN [--config thresholds.json] [--video]``: physics report -> RUN/report.json, RUN/report.html
  (and RUN/replay.mp4 with ``--video``). Exit 0 when every evaluated check passes, 1 when one fails; a
  check with nothing to measure on the run is printed NOT EVALUATED and counts neither way.
* ``export RUN --format FMT --out PATH``: robotics / graphics formats (see :mod:`anchorhoi_sim.export`).
* ``replay RUN [--video out.mp4] [--overlay] [--width W --height H] [--camera NAME]``: interactive
  viewer (needs a display), or an offscreen mp4; ``replay RUN --web [--port P] [--host H]``: a browser
  viewer served from this machine (:mod:`anchorhoi_sim.viewer.web`).

Bad input (malformed run, unknown threshold, bad target path) is one line and exit 2, with nothing written.
A relative path means the same file for the whole command: ``RUN`` is made absolute once, by
:func:`~anchorhoi_sim.run_dir.open_run`, output paths by the check of the target before any work, and
nothing changes the working directory.
"""

from __future__ import annotations

import argparse

from anchorhoi_sim.cli import bounded

_positive_int = bounded(int, 1)
_port = bounded(int, 0, 65535)


def cmd_check(args: argparse.Namespace) -> int:
    from anchorhoi_sim.physics import load_thresholds, write_report
    from anchorhoi_sim.physics.checks import run_checks
    from anchorhoi_sim.physics.report import summary_table
    from anchorhoi_sim.run_dir import REPLAY_VIDEO, REPORT_HTML, REPORT_JSON, check_run_file, open_run

    thresholds = load_thresholds(args.config)
    run = open_run(args.run)
    for name in (REPORT_JSON, REPORT_HTML) + ((REPLAY_VIDEO,) if args.video else ()):
        check_run_file(run.path / name)           # before any work
    report = run_checks(run, thresholds, progress=True)
    if args.video:
        from anchorhoi_sim.viewer.replay import render_video

        info = render_video(run, run.path / REPLAY_VIDEO, overlay=True, overwrite=True, progress=True)
        print(f"wrote {info.path} ({info.frames} frames, {info.width}x{info.height})")
    j, h = write_report(run.path, report)
    print(summary_table(report))
    print(f"wrote {j}\nwrote {h}")
    return 0 if report["passed"] else 1


def cmd_export(args: argparse.Namespace) -> int:
    from anchorhoi_sim.export import check_target, export_run
    from anchorhoi_sim.run_dir import open_run

    check_target(args.format, args.out, args.overwrite)
    run = open_run(args.run)
    path = export_run(run, args.format, args.out, overwrite=args.overwrite, progress=True)
    print(f"wrote {path} ({args.format}, {run.motion.num_frames} frames at {run.motion.fps:g} fps)")
    if args.format == "csv":
        from anchorhoi_sim.export.beyondmimic import sidecar_path

        print(f"wrote {sidecar_path(path)} (the CSV's fps, columns and csv_to_npz arguments)")
    return 0


def cmd_replay(args: argparse.Namespace) -> int:
    from anchorhoi_sim.run_dir import open_run
    from anchorhoi_sim.viewer.replay import has_display, launch_viewer, render_video
    from anchorhoi_sim.errors import InputError

    if args.web and args.video:
        raise InputError("--web", "give --web or --video, not both")
    if args.web:
        from anchorhoi_sim.viewer.web import require_viser, serve

        require_viser()                                  # the one-line error before reading the run
        serve(open_run(args.run), host=args.host, port=args.port, camera=args.camera)
        return 0
    if args.video:
        from anchorhoi_sim.outputs import check_output_file
        from anchorhoi_sim.viewer.replay import VIDEO_KIND

        check_output_file(args.video, args.overwrite, (".mp4",), kind=VIDEO_KIND)   # before any work
    run = open_run(args.run)
    if args.video:
        info = render_video(run, args.video, width=args.width, height=args.height, camera=args.camera,
                            overlay=args.overlay, overwrite=args.overwrite, progress=True, fast=args.fast)
        print(f"wrote {info.path} ({info.frames} frames, {info.width}x{info.height}, {info.fps:g} fps, "
              f"{info.codec}, {info.backend})")
        return 0
    if not has_display():
        raise InputError("$DISPLAY", "no display for the interactive viewer; pass --video OUT.mp4 to render offscreen")
    launch_viewer(run, camera=args.camera, overlay=args.overlay)
    return 0


def register(subparsers) -> None:
    from anchorhoi_sim.export import FORMATS

    c = subparsers.add_parser("check", help="physics report of a run (penetration, contact, skating, dynamics)",
                              description="Measure a run's physical plausibility and write RUN/report.json and "
                              "RUN/report.html. Exit status 0 = every evaluated check passes, 1 = a check fails, "
                              "2 = bad input; a check with nothing to measure on the run is NOT EVALUATED and "
                              "counts neither way.")
    c.add_argument("run", metavar="RUN", help="run directory (motion.npz + scene/)")
    c.add_argument("--config", metavar="THRESHOLDS.json",
                   help="JSON object overriding pass/fail thresholds (see anchorhoi_sim/physics/config.py)")
    c.add_argument("--video", action="store_true", help="also render RUN/replay.mp4 (offscreen) and link it")
    c.set_defaults(func=cmd_check)

    e = subparsers.add_parser("export", help="export a run's motion for robotics / graphics tools",
                              description="Formats: " + "; ".join(f"{k}: {f.description}" for k, f in FORMATS.items()))
    e.add_argument("run", metavar="RUN", help="run directory (motion.npz + scene/)")
    e.add_argument("--format", required=True, choices=list(FORMATS), help="output format")
    e.add_argument("--out", required=True, metavar="PATH", help="output file (a directory for 'obj')")
    e.add_argument("--overwrite", action="store_true", help="replace PATH if it exists (our outputs only)")
    e.set_defaults(func=cmd_export)

    r = subparsers.add_parser("replay", help="play a run in the MuJoCo viewer, a web browser, or render it to mp4",
                              description="Interactive viewer (space: play/pause, left/right: step, Home: rewind); "
                              "with --web, a browser viewer served from this machine (for headless servers: open "
                              "http://localhost:PORT, through 'ssh -L PORT:localhost:PORT HOST' when remote; needs "
                              "the web extra, viser); with --video, an offscreen H.264 mp4 rendered on the CPU "
                              "(EGL, else OSMesa).")
    r.add_argument("run", metavar="RUN", help="run directory (motion.npz + scene/)")
    r.add_argument("--video", metavar="OUT.mp4", help="render offscreen to this mp4 instead of opening a window")
    r.add_argument("--overlay", action="store_true", help="show keypoint sites, contact points and anchor pairs")
    r.add_argument("--fast", action="store_true",
                   help="no shadows or floor reflections: several times faster on a software (CPU) renderer")
    r.add_argument("--width", type=_positive_int, help="video width in pixels (default 640 or the camera's)")
    r.add_argument("--height", type=_positive_int, help="video height in pixels (default 480 or the camera's)")
    r.add_argument("--camera", metavar="NAME", help="scene camera (default anchor_cam; 'free' = MuJoCo's default free camera)")
    r.add_argument("--overwrite", action="store_true", help="replace OUT.mp4 if it exists")
    r.add_argument("--web", action="store_true",
                   help="serve a browser viewer (human, object, floor, contact pairs, keypoint rays, timeline)")
    r.add_argument("--port", type=_port, default=8080, help="--web: TCP port (default 8080; 0 = any free port)")
    r.add_argument("--host", default="127.0.0.1",
                   help="--web: address to listen on (default 127.0.0.1, this machine only; 0.0.0.0 = every interface)")
    r.set_defaults(func=cmd_replay)
