"""Benchmark with the detector in the loop: render -> detect (MediaPipe Pose) -> track -> score against the truth.

Each case is a motion on the mannequin whose truth is known:

* the scripted scenarios (sit, carry, push; ``anchorhoi_sim/bench/scenarios.py``), and
* real clips of ``../shared/real`` (``*_seed`` cases, frame 0 an interaction pose) replayed on the
  mannequin: the scene composed from the case's static HOI as ``compose`` does it, then every frame's
  captured joints fitted by IK (``PoseFitter``), the object at its captured pose.

Each is rendered offscreen (the replay renderer, 1280x720 through the case camera), then tracked twice
with the same scene, camera and contacts: from **projected** keypoints (the ``kp_*`` sites plus 3 px noise,
occlusion and dropped frames: what ``bench`` does) and from **detected** keypoints (``anchorhoi-sim
keypoints`` on the video; ``track`` takes the detector's sites from the keypoints' metadata and runs the
static-HOI check, the 3D twist check and the consistency filter). Printed: the bench's tracking table for both, and per case the detection rate,
detection frames/s, PCK@10px against the rendered truth's keypoint sites (OpenPose's, and the detector's
fitted ones: ``data/detector_sites.json``), the keypoints the checks and the filter
dropped / down-weighted, detection CPU time per frame, the MPJPE and object ratios detected / projected, the checks that pass with
projected keypoints and fail with detected ones, and the issue's acceptance.

    MUJOCO_GL=egl python examples/video_bench.py [--frames 150] [--scenarios sit,carry,push]
        [--real largebox_001_seed,largetable_000_seed,plasticbox_000_seed] [--keep DIR]
"""

from __future__ import annotations

import argparse
import copy
import json
import os
import shutil
import tempfile
import time
from pathlib import Path

import mujoco
import numpy as np

REAL = Path(__file__).resolve().parents[1] / ".." / "shared" / "real"
DEFAULT_REAL = ("largebox_001_seed", "largetable_000_seed", "plasticbox_000_seed")
VERB = {"plasticbox": "carry", "largebox": "carry", "largetable": "lift", "woodchair": "lift"}


def scripted_case(name: str, frames: int, work: Path) -> dict:
    from anchorhoi_sim.bench.scenarios import make_scenario
    from anchorhoi_sim.track.run import contact_pairs_to_json

    sc = make_scenario(name, work / "scene", frames=frames)
    (work / "contacts.json").write_text(json.dumps(contact_pairs_to_json(sc.contacts)))
    return {"name": name, "model": sc.model, "qpos": sc.qpos, "camera": sc.camera, "scene": work / "scene",
            "contacts": work / "contacts.json", "fps": sc.fps, "labels": sc.labels}


def real_case(case: Path, frames: int, work: Path) -> dict:
    """The case's clip replayed on the mannequin fitted to its captured joints."""
    from anchorhoi_sim.compose import compose_static_hoi, read_static_hoi
    from anchorhoi_sim.compose.fitter import PoseFitter
    from anchorhoi_sim.contacts import write_contacts
    from anchorhoi_sim.keypoints.camera import read_camera
    from anchorhoi_sim.objects import load_object

    cam = read_camera(case / "camera.json")
    asset = load_object(case / "object.obj", cache_dir=work.parent / "hull_cache")
    comp, contacts = compose_static_hoi(read_static_hoi(case / "static_hoi.json"), asset, work / "scene",
                                        interaction=VERB[case.name.split("_")[0]], camera=cam)
    write_contacts(contacts, work / "contacts.json")
    model = mujoco.MjModel.from_xml_path(str(work / "scene" / "scene.xml"))
    gt = np.load(case / "gt.npz")
    T = min(frames, len(gt["joints"]))
    names = [str(n) for n in gt["joint_names"]]
    bodies = np.array([mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, n) for n in names])
    use = bodies >= 0
    q = np.array(model.key_qpos[mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_KEY, "static")])
    qpos = np.zeros((T, model.nq))
    for t in range(T):
        fitter = PoseFitter(model, q, comp.avatar.joint_names)
        fitter.add_point_targets(gt["joints"][t][use], np.ones(int(use.sum())), bodies=bodies[use])
        fitter.add_prior(1e-3)
        q = fitter.qpos_of(fitter.solve())
        q[-7:-4], q[-4:] = gt["obj_pos"][t], gt["obj_quat_wxyz"][t]
        qpos[t] = q
    return {"name": case.name, "model": model, "qpos": qpos, "camera": cam, "scene": work / "scene",
            "contacts": work / "contacts.json", "fps": float(gt["fps"]), "labels": None}


def track_and_score(c: dict, keypoints: Path, run: Path) -> dict:
    from anchorhoi_sim.bench.runner import score
    from anchorhoi_sim.keypoints.camera import write_camera
    from anchorhoi_sim.motion import load_motion
    from anchorhoi_sim.physics import check_run
    from anchorhoi_sim.track.run import run_track

    cam_file = run.parent / "camera.json"
    if not cam_file.is_file():
        write_camera(c["camera"], cam_file)
    t0 = time.perf_counter()
    res = run_track(c["scene"], keypoints, cam_file, run, contacts=c["contacts"], fps=c["fps"], progress=False)
    wall = time.perf_counter() - t0
    motion = load_motion(run / "motion.npz")
    row = {"frames": len(c["qpos"]), "seconds": wall, "solve_seconds": res.seconds,
           "fps": len(c["qpos"]) / wall, "seconds_min": wall,
           **score(res.problem, c["model"], motion.qpos, c["qpos"], res.labels, c["labels"])}
    report = check_run(run)
    row["passing"] = sorted(n for n, ch in report["checks"].items() if ch["status"] == "pass")
    row["notes"] = [w for w in res.warnings if w.startswith("keypoint")]
    return row


def bench_case(c: dict, work: Path) -> tuple[dict, dict, dict]:
    from anchorhoi_sim.bench.render import render_keypoints, write_keypoints
    from anchorhoi_sim.bench.video import pck, projected_sites, render_clip
    from anchorhoi_sim.keypoints.consistency import filter_keypoints
    from anchorhoi_sim.keypoints.detect import DETECTOR, detect_video
    from anchorhoi_sim.keypoints.detector_sites import apply_detector_sites
    from anchorhoi_sim.keypoints.openpose import read_openpose_dir
    from anchorhoi_sim.keypoints.static_check import check_static_frame
    from anchorhoi_sim.keypoints.twist_check import check_twist

    cam = c["camera"]
    t0 = time.perf_counter()
    video = render_clip(c["model"], c["qpos"], work / f"{c['name']}.mp4", width=cam.width, height=cam.height,
                        fps=c["fps"])
    render_s = time.perf_counter() - t0
    seq, _ = render_keypoints(c["model"], c["qpos"], cam)
    write_keypoints(seq, work / "projected")
    det = detect_video(video, work / "detected", progress=False)
    detected = read_openpose_dir(work / "detected", width=cam.width, height=cam.height)
    truth = projected_sites(c["model"], c["qpos"], cam)
    moved = copy.deepcopy(c["model"])
    apply_detector_sites(moved, DETECTOR)
    static = check_static_frame(detected, moved, cam)          # what track does with the keypoints
    turned = check_twist(static.seq, det.twist)
    filt = filter_keypoints(turned.seq)
    truth_det = projected_sites(moved, c["qpos"], cam)
    proj = track_and_score(c, work / "projected", work / "run_projected")
    dete = track_and_score(c, work / "detected", work / "run_detected")
    found = det.found
    drow = {"case": c["name"], "frames": det.frames, "found": 100.0 * float(found.mean()),
            "det_fps": det.frames / det.seconds, "det_cpu_ms": 1000 * det.cpu_seconds / det.frames, "render_s": render_s,
            "pck_raw": pck(det.xy, det.conf, truth, cam), "pck": pck(det.xy, det.conf, truth_det, cam),
            "dropped": filt.counts[0] + static.dropped + turned.dropped, "downweighted": filt.counts[1],
            "mpjpe_ratio": dete["mpjpe"] / proj["mpjpe"], "obj_ratio": dete["obj_pos"] / max(proj["obj_pos"], 1e-9),
            "lost_checks": ",".join(sorted(set(proj["passing"]) - set(dete["passing"]))) or "-"}
    return proj, dete, drow


TABLE = [("case", "case", "{}"), ("frames", "T", "{:d}"), ("found", "found %", "{:.1f}"),
         ("det_fps", "detect frames/s", "{:.1f}"), ("det_cpu_ms", "detect CPU ms/frame", "{:.0f}"), ("pck_raw", "PCK@10 %", "{:.1f}"),
         ("pck", "PCK@10 det. sites %", "{:.1f}"), ("dropped", "dropped", "{:d}"), ("downweighted", "down-weighted", "{:d}"),
         ("mpjpe_p", "MPJPE proj mm", "{:.1f}"), ("mpjpe_d", "MPJPE det mm", "{:.1f}"),
         ("mpjpe_ratio", "ratio", "{:.2f}"), ("obj_p", "obj proj mm", "{:.1f}"), ("obj_d", "obj det mm", "{:.1f}"),
         ("obj_ratio", "ratio", "{:.2f}"), ("lost_checks", "checks lost", "{}"), ("accept", "accept", "{}")]


def main() -> None:
    from anchorhoi_sim.bench.report import TRACK_COLUMNS, format_table

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=150, help="frames per case (default 150)")
    ap.add_argument("--scenarios", default="sit,carry,push", help="scripted scenarios ('' for none)")
    ap.add_argument("--real", default=",".join(DEFAULT_REAL), help="real cases of ../shared/real ('' for none)")
    ap.add_argument("--keep", metavar="DIR", help="keep the videos, keypoints and runs under DIR")
    args = ap.parse_args()
    os.environ.setdefault("MUJOCO_GL", "egl")
    work = Path(args.keep).absolute() if args.keep else Path(tempfile.mkdtemp(prefix="video_bench_"))
    work.mkdir(parents=True, exist_ok=True)
    cases = [("scripted", n) for n in args.scenarios.split(",") if n]
    cases += [("real", n) for n in args.real.split(",") if n]
    rows_p, rows_d, rows = [], [], []
    try:
        for kind, name in cases:
            if kind == "real" and not (REAL / name / "gt.npz").is_file():
                print(f"{name}: {REAL / name} is absent, skipped")
                continue
            w = work / name
            w.mkdir(exist_ok=True)
            c = scripted_case(name, args.frames, w) if kind == "scripted" else real_case(REAL / name, args.frames, w)
            np.save(w / "truth_qpos.npy", c["qpos"])
            p, d, r = bench_case(c, w)
            limit = 1.5 if kind == "scripted" else 2.0
            r.update(mpjpe_p=p["mpjpe"], mpjpe_d=d["mpjpe"], obj_p=p["obj_pos"], obj_d=d["obj_pos"])
            ok = (r["found"] >= 90 and r["mpjpe_ratio"] <= limit and r["obj_ratio"] <= 1.5 and r["lost_checks"] == "-")
            r["accept"] = "yes" if ok else "no"
            rows_p.append({"scenario": f"{name} projected", **p})
            rows_d.append({"scenario": f"{name} detected", **d})
            rows.append(r)
            print(format_table([r], TABLE), flush=True)
            for note in d["notes"]:
                print(f"  {note}")
    finally:
        if not args.keep:
            shutil.rmtree(work, ignore_errors=True)
    if not rows:
        return
    cols = [c for c in TRACK_COLUMNS if c[0] not in ("seconds_min",)]
    print("\ntracking (the bench's table): projected keypoints, then detected keypoints\n"
          + format_table([x for pair in zip(rows_p, rows_d) for x in pair], cols))
    print("\ndetector in the loop (acceptance: found >= 90 %, MPJPE ratio <= 1.5 scripted / 2.0 real, object "
          "ratio <= 1.5, no check lost)\n" + format_table(rows, TABLE))
    import mediapipe

    print(f"\nMediaPipe {mediapipe.__version__}, {os.cpu_count()} cores, OMP_NUM_THREADS="
          f"{os.environ.get('OMP_NUM_THREADS', '')}; frames/s is detection alone at 1280x720")


if __name__ == "__main__":
    main()
