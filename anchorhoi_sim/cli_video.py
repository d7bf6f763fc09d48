"""``anchorhoi-sim keypoints VIDEO`` and ``anchorhoi-sim demo-video``: anchor keypoints from a video."""

from __future__ import annotations

import argparse
import sys


def _cmd_keypoints(args: argparse.Namespace) -> int:
    from anchorhoi_sim.keypoints.detect import detect_video

    det = detect_video(args.video, args.out, fmt=args.format, hands=args.hands, overwrite=args.overwrite,
                       progress=True)
    for w in det.warnings:
        print(f"anchorhoi-sim: warning: {w}", file=sys.stderr)
    print(f"wrote {args.out}: {det.frames} frames ({det.width}x{det.height}), person on {int(det.found.sum())}, "
          f"{det.format}{' + hands' if args.hands else ''}, {det.frames / max(det.seconds, 1e-9):.1f} frames/s")
    return 0


def _cmd_demo_video(args: argparse.Namespace) -> int:
    from anchorhoi_sim.demo_video import run_demo_video
    from anchorhoi_sim.errors import InputError

    if not 10 <= args.frames <= 3000:
        raise InputError("--frames", f"must be between 10 and 3000, got {args.frames}")
    return run_demo_video(args.out, overwrite=args.overwrite, frames=args.frames)


def register(subparsers) -> None:
    k = subparsers.add_parser(
        "keypoints", help="detect anchor keypoints in a video (MediaPipe Pose -> OpenPose JSON)",
        description="Detect one person's 2D keypoints on every frame of VIDEO with MediaPipe Pose (pip install "
        "'anchorhoi-sim[video]'; its models ship in the wheel, nothing is downloaded) and write them in OpenPose's "
        "JSON layout, OUT/<video>_<frame:012d>_keypoints.json, which 'track --keypoints OUT' reads, plus "
        "OUT/anchorhoi_sim.json naming the detector (track then uses its keypoint sites and drops keypoints that "
        "disagree with the body's motion). Neck and mid-hip are the shoulders' and hips' midpoints, visibility "
        "is the confidence, points outside the image and frames without the person have confidence 0. Exit 2 "
        "with nothing written when the video cannot be read or shows nobody.")
    k.add_argument("video", metavar="VIDEO", help="video file OpenCV can read (mp4, avi, ...)")
    k.add_argument("--out", required=True, metavar="DIR", help="keypoints directory to write (new or empty)")
    k.add_argument("--format", choices=("coco18", "body25"), default="coco18",
                   help="OpenPose keypoint set (default coco18; body25 adds mid-hip, heels and big toes)")
    k.add_argument("--hands", action="store_true",
                   help="also detect 21-point hands (MediaPipe Hands) into hand_left/right_keypoints_2d")
    k.add_argument("--overwrite", action="store_true", help="replace DIR if it is an earlier anchorhoi-sim output")
    k.set_defaults(func=_cmd_keypoints)

    d = subparsers.add_parser(
        "demo-video", help="the demo with a detector in the loop: video -> keypoints -> track -> check",
        description="Render the demo's 'sit' scenario to a 1280x720 video, detect its keypoints with MediaPipe "
        "Pose, compose frame 0 from the static HOI, track the detected keypoints and check the physics, into one "
        "run directory (inputs/ holds the video and the keypoints). Exit 0 when the physics report passes, 1 "
        "when it fails, 2 on bad input or without the 'video' extra.")
    d.add_argument("--out", default="anchorhoi_demo_video", metavar="DIR",
                   help="run directory (default ./anchorhoi_demo_video)")
    d.add_argument("--frames", type=int, default=150, help="length of the scenario in frames at 30 fps (default 150)")
    d.add_argument("--overwrite", action="store_true", help="replace an earlier demo-video output in DIR")
    d.set_defaults(func=_cmd_demo_video)
