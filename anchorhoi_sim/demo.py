"""``anchorhoi-sim demo``: the embedded default, end to end, on the built-in mannequin and the bundled
chair (no licensed assets, no downloads).

Stages: build the scripted ``sit`` benchmark scenario (the mannequin seated on the bundled chair
stands up and sits down again, feet planted; scene with convex-hull collision per body and the static
HOI as keyframe), render its anchor keypoints through a camera (3 px noise, occlusion, dropped
frames) and its anchor contacts, track them, check the physics, export every format and render the
replay video. Everything lands in one run directory that is complete or absent.
"""

from __future__ import annotations

import json
import os
import shutil
import tempfile
import time
from importlib import resources
from pathlib import Path

from anchorhoi_sim.errors import InputError

DEMO_SCENARIO = "sit"
DEMO_FRAMES = 150
#: Human collision shapes of the demo scene: convex hulls follow the skin the check measures to
#: within millimetres (capsules sit inside tapered limbs by centimetres).
DEMO_COLLISION = "hull"
EXPORT_NAMES = {"npz": "motion_smplx.npz", "mjcf-keyframes": "keyframes.xml", "csv": "motion.csv",
                "phc": "motion_phc.pkl", "intermimic": "hoi_intermimic.npz", "obj": "meshes",
                "gltf": "motion.glb"}


def bundled_object(name: str = "box") -> Path:
    """Path of a mesh shipped with the package (``box`` or ``chair``), metres."""
    path = Path(str(resources.files("anchorhoi_sim.data").joinpath("objects", f"{name}.obj")))
    if not path.is_file():
        raise InputError(path, "bundled object is missing from the installation")
    return path


def _stage(i: int, n: int, text: str) -> float:
    print(f"[{i}/{n}] {text}", flush=True)
    return time.perf_counter()


def run_demo(out: str | Path, overwrite: bool = False, frames: int = DEMO_FRAMES) -> int:
    """Run the whole pipeline into ``out``; print where everything is and the pass/fail summary.

    Returns 0 when the physics report passes, 1 when it fails (the run is written either way).
    """
    from anchorhoi_sim.bench.render import render_keypoints, write_keypoints
    from anchorhoi_sim.bench.scenarios import make_scenario
    from anchorhoi_sim.export import export_run
    from anchorhoi_sim.keypoints.camera import write_camera
    from anchorhoi_sim.outputs import MANIFEST_NAME, check_writable_target
    from anchorhoi_sim.physics import check_run, write_report
    from anchorhoi_sim.run_dir import open_run
    from anchorhoi_sim.track.run import contact_pairs_to_json, run_track
    from anchorhoi_sim.viewer import render_video

    out = Path(out).absolute()
    check_writable_target(out, overwrite)
    t_start = time.perf_counter()
    n = 6
    work = Path(tempfile.mkdtemp(prefix=f".{out.name}.partial-", dir=out.parent))
    try:
        t = _stage(1, n, f"building the '{DEMO_SCENARIO}' scenario: 1.75 m mannequin + bundled chair, "
                         f"{frames} frames at 30 fps (scripted ground truth, {DEMO_COLLISION} collision)")
        (work / "inputs").mkdir()
        sc = make_scenario(DEMO_SCENARIO, work / "inputs" / "scene", frames=frames, collision=DEMO_COLLISION)
        print(f"      {time.perf_counter() - t:.1f} s")
        t = _stage(2, n, "rendering anchor keypoints (OpenPose COCO-18, 3 px noise, occlusion) and contacts")
        seq, info = render_keypoints(sc.model, sc.qpos, sc.camera)
        write_keypoints(seq, work / "inputs" / "keypoints")
        write_camera(sc.camera, work / "inputs" / "camera.json")
        (work / "inputs" / "contacts.json").write_text(json.dumps(contact_pairs_to_json(sc.contacts), indent=1))
        print(f"      {time.perf_counter() - t:.1f} s, {100 * info['occluded_fraction']:.0f}% keypoints occluded")

        t = _stage(3, n, "tracking (whole-sequence Levenberg-Marquardt)")
        run = work / "run"
        result = run_track(work / "inputs" / "scene", work / "inputs" / "keypoints", work / "inputs" / "camera.json",
                           run, contacts=work / "inputs" / "contacts.json", progress=True)
        shutil.copy(work / "inputs" / "contacts.json", run / "contacts.json")
        print(f"      {result.seconds:.2f} s ({frames / max(result.seconds, 1e-9):.0f} frames/s)")

        t = _stage(4, n, "rendering the replay video (offscreen, CPU)")
        opened = open_run(run)
        render_video(opened, run / "replay.mp4", width=640, height=360, overlay=True, progress=True, fast=True)
        print(f"      {time.perf_counter() - t:.1f} s")

        t = _stage(5, n, "checking the physics")
        report = check_run(opened, progress=True)
        write_report(run, report)
        print(f"      {time.perf_counter() - t:.1f} s")

        t = _stage(6, n, "exporting robotics and graphics formats")
        (run / "exports").mkdir()
        for fmt, name in EXPORT_NAMES.items():
            export_run(opened, fmt, run / "exports" / name)
        print(f"      {time.perf_counter() - t:.1f} s")

        shutil.move(str(work / "inputs"), str(run / "inputs"))
        manifest = json.loads((run / MANIFEST_NAME).read_text())
        manifest.update(demo={"scenario": DEMO_SCENARIO, "frames": frames, "collision": DEMO_COLLISION})
        (run / MANIFEST_NAME).write_text(json.dumps(manifest, indent=1, sort_keys=True) + "\n")
        if out.exists():
            shutil.rmtree(out)
        os.replace(run, out)
    finally:
        shutil.rmtree(work, ignore_errors=True)

    print(f"\nrun directory: {out}")
    for rel, what in (("scene/scene.xml", "MuJoCo scene (keyframe 'static')"), ("motion.npz", "tracked motion"),
                      ("report.html", "physics report (report.json beside it)"), ("replay.mp4", "replay video"),
                      ("exports/", "exports: " + ", ".join(EXPORT_NAMES)), ("inputs/", "the demo's inputs")):
        print(f"  {rel:<18} {what}")
    print("\nphysics report:")
    for name, c in report["checks"].items():
        value = c.get("value")
        shown = f"{value:.4g}" if isinstance(value, (int, float)) else str(value)
        print(f"  {'PASS' if c['passed'] else 'FAIL'}  {name:<26} {shown:>10} {c.get('unit', '')}")
    print(f"\n{'PASS' if report['passed'] else 'FAIL'} in {time.perf_counter() - t_start:.0f} s")
    return 0 if report["passed"] else 1
