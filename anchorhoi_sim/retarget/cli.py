"""The ``retarget`` subcommand (registered by :mod:`anchorhoi_sim.cli`)."""

from __future__ import annotations

import argparse


def cmd_retarget(args: argparse.Namespace) -> int:
    from anchorhoi_sim.retarget.run import retarget
    from anchorhoi_sim.retarget.targets import OBJECT_TOLERANCE

    res = retarget(args.run, args.robot, args.out, map_file=args.map, overwrite=args.overwrite, progress=True,
                   pt=args.pt, intermimic_name=args.intermimic_name)
    m = res.metrics
    print(f"wrote {res.out}: {m['frames']} frames onto {args.robot} (map {res.map_name}, scale {res.scale:.3f}) "
          f"in {res.stats.seconds:.2f} s ({m['frames_per_second']:.0f} frames/s)")
    print(f"  contact gap {1000 * m['contact_gap_m']:.1f} mm on {m['engaged_samples']} engaged samples, "
          f"contact preservation {m['contact_preservation']:.3f}")
    print(f"  penetration {100 * m['penetration_duration']:.1f} % of frames (max {1000 * m['penetration_max_depth_m']:.1f} mm), "
          f"self {100 * m['self_penetration_duration']:.1f} %")
    print(f"  foot sliding {100 * m['foot_sliding']:.1f} % of floor-contact frames "
          f"(human {100 * m['human_foot_sliding']:.1f} %), "
          f"joint limit violations {m['joint_limit_violations']}, velocity {m['joint_velocity_violations']}")
    print(f"  object moved up to {1000 * m['object_offset_max_m']:.0f} mm horizontally from its tracked trajectory "
          f"(tolerance {1000 * OBJECT_TOLERANCE:.0f} mm, towards the robot's hands while held)")
    print(f"  exports: {', '.join(f'exports/{f}' for f in res.exports.values())}")
    if "intermimic" in res.exports and abs(res.motion.fps - 30.0) > 1e-9:
        print(f"  note: InterMimic's loader assumes 30 fps; this motion is {res.motion.fps:g} fps")
    return 0


def register(subparsers) -> None:
    r = subparsers.add_parser(
        "retarget", help="retarget a tracked run onto a robot (MJCF or URDF), with the object",
        description="Retarget the tracked human of RUN onto a robot, with the object: the robot's mapped bodies "
        "follow the human's (positions scaled to the robot's proportions, orientations), engaged hand-object "
        "contacts stay in contact, robot-object, robot-floor and self penetration are pushed out (MuJoCo signed "
        "distances), joint position and velocity limits are bounds, planted feet stay planted. The object keeps "
        "its tracked height and rotation; while a hand holds it, it moves horizontally towards the robot's "
        "scaled hands by at most 10 cm (a smaller robot cannot reach where the human held it). Writes RUN_ROBOT/ (scene with the robot and the object, motion.npz: "
        "check, replay and export open it), retarget.json (metrics) and exports/ (GMR pkl; BeyondMimic CSV for "
        "robots whose map gives its joint order, e.g. the G1; the InterMimic [T, 591] tensor for a 52-body, "
        "153-hinge SMPL-X humanoid). Exit 2 on bad input, nothing written.")
    r.add_argument("run", metavar="RUN", help="a run directory written by 'track'")
    r.add_argument("--robot", required=True, metavar="MODEL",
                   help="robot model: MJCF .xml (root body with a free joint) or .urdf (mesh paths resolved "
                        "relative to the file or package://; the root link becomes a free-floating base)")
    r.add_argument("--map", metavar="MAP.json",
                   help="robot bodies -> SMPL-X joints (docs/formats.md); default: the built-in map that fits "
                        "(Unitree G1 29-DoF, InterMimic's SMPL-X humanoid)")
    r.add_argument("--out", required=True, metavar="RUN_ROBOT", help="output run directory (must not exist or be empty)")
    r.add_argument("--pt", action="store_true",
                   help="also write the InterMimic tensor as exports/NAME.pt (torch's file format: torch.load, as "
                        "InterMimic's loader calls it, returns the tensor; written without torch)")
    r.add_argument("--intermimic-name", default="sub1_object_000", metavar="NAME",
                   help="file name of the .pt, as InterMimic's loader parses it: subN_OBJECT_NNN, OBJECT its "
                        "object asset's name (default sub1_object_000)")
    r.add_argument("--overwrite", action="store_true",
                   help="replace RUN_ROBOT if it holds an earlier anchorhoi-sim output (never anything else)")
    r.set_defaults(func=cmd_retarget)
