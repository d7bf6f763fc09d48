"""Write the README's pictures from a run directory (e.g. the demo's):

    python examples/readme_media.py anchorhoi_demo [--out examples/media] [--at 0.25]

- ``replay_frame.png``: the frame of ``RUN/replay.mp4`` at ``--at`` (a fraction of the clip, default 0.25);
- ``report_penetration.svg`` and ``report_drift.svg``: plots of ``RUN/report.json`` as drawn in report.html.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import cv2

from anchorhoi_sim.physics.report import svg_plot


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("run", type=Path)
    ap.add_argument("--out", type=Path, default=Path(__file__).parent / "media")
    ap.add_argument("--at", type=float, default=0.25, help="which frame to show, as a fraction of the clip")
    args = ap.parse_args()
    args.out.mkdir(parents=True, exist_ok=True)

    cap = cv2.VideoCapture(str(args.run / "replay.mp4"))
    n = int(cap.get(cv2.CAP_PROP_FRAME_COUNT))
    cap.set(cv2.CAP_PROP_POS_FRAMES, min(max(0, int(args.at * n)), max(n - 1, 0)))
    ok, frame = cap.read()
    cap.release()
    if not ok:
        raise SystemExit(f"{args.run / 'replay.mp4'}: no frame could be read")
    cv2.imwrite(str(args.out / "replay_frame.png"), frame)

    report = json.loads((args.run / "report.json").read_text())
    pf, th, fps = report["per_frame"], report["thresholds"], float(report["fps"])
    (args.out / "report_penetration.svg").write_text(svg_plot(
        {"human-object depth": pf["human_object_penetration_mm"], "self": pf["self_penetration_mm"],
         "human-floor": pf["human_floor_penetration_mm"], "object-floor": pf["object_floor_penetration_mm"]},
        "Penetration per frame", "mm", fps, th["max_human_object_penetration_mm"]))
    (args.out / "report_drift.svg").write_text(svg_plot(
        {"object drift": pf["object_drift_cm"]}, "Object drift: forward simulation vs track", "cm", fps,
        th["max_object_drift_cm"]))
    print(f"wrote {args.out}/replay_frame.png, report_penetration.svg, report_drift.svg")


if __name__ == "__main__":
    main()
