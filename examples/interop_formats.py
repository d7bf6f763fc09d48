"""Do the trainer formats, the report's video and the web viewer work in their real clients? Prints one
table: per trainer format, whether it loads with the consumer's own access pattern (PHC, SMPLSim,
AMASS converters, BeyondMimic's csv_to_npz) and its errors against the run; the report video's state
in headless Chromium; the web viewer's screenshot check before and after scrubbing.

    python examples/interop_formats.py [--frames 24] [--json]

Needs what the tests need: Debian's chromium (and python3-torch, python3-joblib, python3-scipy for
PHC / SMPLSim, or torch in this interpreter), viser, websockets. Rows it cannot measure say why.
"""

from __future__ import annotations

import argparse
import contextlib
import io
import json
import shutil
import sys
import tempfile
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO / "tests"))

import anchorhoi_sim.cli as cli  # noqa: E402
from anchorhoi_sim.export import export_run  # noqa: E402
from anchorhoi_sim.export.beyondmimic import sidecar_path  # noqa: E402
from anchorhoi_sim.run_dir import open_run  # noqa: E402
from browser import Chromium, find_chromium, report_video, web_viewer_check  # noqa: E402
from runs import add_contacts, make_scripted_run  # noqa: E402
from trainer_checks import amass_consumer, beyondmimic_consumer, move_whole_body, phc_consumer, torch_python  # noqa: E402


def mm(x: float) -> str:
    return f"{x:.1e} m"


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=24)
    ap.add_argument("--json", action="store_true", help="also print the raw numbers as JSON")
    args = ap.parse_args()
    rows: list[tuple[str, str, str]] = []
    raw: dict[str, dict] = {}
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        base = make_scripted_run(tmp / "run", frames=args.frames)
        add_contacts(base)
        moving = tmp / "moving"
        shutil.copytree(base, moving)
        move_whole_body(moving)
        run = open_run(moving)
        T = run.motion.num_frames

        python = torch_python()
        if python is None:
            rows.append(("PHC MotionLibSMPL", "not measured", "no interpreter with torch, joblib, scipy"))
        else:
            got = raw["phc"] = phc_consumer(run, export_run(run, "phc", tmp / "motion_phc.pkl"), python)
            ok = got["loaded"] and got["keys"] == ["motion_phc"] and got["dtypes"].get("root_trans_offset") == \
                "torch.float64"
            rows.append(("PHC MotionLibSMPL", "yes" if ok else "NO",
                         f"key {got.get('keys')}, root_trans_offset {got['dtypes'].get('root_trans_offset')}, "
                         f"FK max err {mm(got['phc_pos_err'])}, rot {got['phc_rot_err']:.1e}" if got["loaded"]
                         else got["error"]))
            if got["loaded"]:
                rows.append(("SMPLSim fk_batch (trans + J0)", "yes",
                             f"FK max err {mm(got['smplsim_pos_err'])} (float32), rot {got['smplsim_rot_err']:.1e}"))
        got = raw["amass"] = amass_consumer(run, export_run(run, "npz", tmp / "motion_smplx.npz"))
        rows.append(("AMASS npz (PHC convert_amass_data)", "yes" if got["loaded"] else "NO",
                     f"{got['frames']} frames at {got['framerate']:g} fps, up {got['up_axis']}, pelvis err "
                     f"{mm(got['pelvis_err'])}, rot {got['rot_err']:.1e}" if got["loaded"] else got["error"]))
        path = export_run(run, "csv", tmp / "motion.csv")
        got = raw["beyondmimic"] = beyondmimic_consumer(run, path, json.loads(sidecar_path(path).read_text()), 5, 10)
        ok = got["rows"] == 6 and max(got["pos_err"], got["quat_err"], got["dof_err"]) < 1e-6
        rows.append(("BeyondMimic csv_to_npz --frame_range 5 10", "yes" if ok else "NO",
                     f"{got['rows']} rows, max err pos {got['pos_err']:.1e} quat {got['quat_err']:.1e} dof "
                     f"{got['dof_err']:.1e}, --input_fps {got['input_fps']}, duration err {got['duration_err']:.1e} s"))

        exe = find_chromium()
        if exe is None:
            rows.append(("report video (Chromium)", "not measured", "no chromium"))
        else:
            with contextlib.redirect_stdout(io.StringIO()):
                cli.main(["check", str(base), "--video"])
            browser = Chromium(exe, 1280, 720)
            try:
                v = raw["video"] = report_video(browser, base / "report.html")
                want = T / run.motion.fps
                links_ok = bool(v["linked"]) and all(p.is_file() for p in v["linked"])
                rows.append(("report video (Chromium)", "plays" if v["readyState"] >= 2 and not v["error"] else "NO",
                             f"readyState {v['readyState']}, duration {v['duration']:.3f} s (frames/fps "
                             f"{want:.3f} s), links exist: {links_ok}"))
                v["linked"] = [str(p) for p in v["linked"]]
                try:
                    from anchorhoi_sim.viewer.web import WebReplay

                    with contextlib.redirect_stdout(io.StringIO()):
                        replay = WebReplay(open_run(base), port=0)
                    try:
                        w = raw["web"] = web_viewer_check(browser, open_run(base), replay)
                    finally:
                        replay.close()
                    ok = w["skin_inside"] > 2000 and w["changed"] > 500 and w["frame_after"] == T - 1
                    rows.append(("web viewer screenshot (Chromium)", "yes" if ok else "NO",
                                 f"human px in expected box {w['skin_inside']} of {w['skin_total']}; after End on "
                                 f"the slider: frame {w['frame_after']}, {w['changed']} px changed"))
                except ImportError:
                    rows.append(("web viewer screenshot (Chromium)", "not measured", "viser not installed"))
            finally:
                browser.close()
    width = max(len(r[0]) for r in rows)
    print(f"{'client':<{width}}  {'loads':<12}  numbers")
    print("-" * (width + 80))
    for name, ok, numbers in rows:
        print(f"{name:<{width}}  {ok:<12}  {numbers}")
    if args.json:
        print(json.dumps(raw, indent=1, default=str))
    return 0 if all(r[1] in ("yes", "plays") for r in rows) else 1


if __name__ == "__main__":
    raise SystemExit(main())
