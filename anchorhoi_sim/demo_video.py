"""``anchorhoi-sim demo-video``: the demo with a real detector in the loop, video -> keypoints -> track -> check.

The ``sit`` scenario (the 1.75 m mannequin stands up from the bundled chair and sits down again) is
rendered offscreen to a 1280x720 video through the scene camera, standing in for the generated video of
the seed; MediaPipe Pose detects its keypoints (:func:`~anchorhoi_sim.keypoints.detect.detect_video`);
frame 0 is composed from the static HOI, the contacts extracted, the keypoints tracked (with the
detector's sites and the consistency filter, :mod:`~anchorhoi_sim.keypoints.detector_sites`) and the
physics checked. The run directory is complete or absent; ``inputs/`` holds the video and what was
detected from it.
"""

from __future__ import annotations

import json
import shutil
import time
from pathlib import Path


def run_demo_video(out: str | Path, overwrite: bool = False, frames: int = 150) -> int:
    """Run video -> keypoints -> track -> check into ``out``; 0 when the physics report passes, 1 when not."""
    from anchorhoi_sim.bench.report import body_positions, pose_errors
    from anchorhoi_sim.bench.scenarios import make_scenario
    from anchorhoi_sim.bench.video import render_clip
    from anchorhoi_sim.compose import compose_static_hoi, read_static_hoi
    from anchorhoi_sim.contacts import write_contacts
    from anchorhoi_sim.demo import DEMO_COLLISION, DEMO_INTERACTION, DEMO_SCENARIO, _stage
    from anchorhoi_sim.keypoints.camera import write_camera
    from anchorhoi_sim.keypoints.detect import detect_video, load_mediapipe
    from anchorhoi_sim.motion import load_motion
    from anchorhoi_sim.outputs import (_target_state, check_writable_target, commit_directory, make_staging_dir,
                                       read_manifest, refresh_manifest)
    from anchorhoi_sim.physics import check_run, write_report
    from anchorhoi_sim.physics.report import summary_table
    from anchorhoi_sim.run_dir import open_run
    from anchorhoi_sim.track.run import run_track

    out = check_writable_target(out, overwrite, kind="run")
    load_mediapipe()                                  # the extra's one-line error before any work
    t_start = time.perf_counter()
    n = 5
    prior = _target_state(out, "run", overwrite)
    work = make_staging_dir(out)
    inputs = work / "inputs"
    try:
        t = _stage(1, n, f"scripting the '{DEMO_SCENARIO}' scenario ({frames} frames) and rendering its video")
        inputs.mkdir()
        sc = make_scenario(DEMO_SCENARIO, work / "ground_truth", frames=frames, collision=DEMO_COLLISION)
        video = render_clip(sc.model, sc.qpos, inputs / "video.mp4", width=sc.camera.width,
                            height=sc.camera.height, fps=sc.fps, progress=True)
        (inputs / "static_hoi.json").write_text(json.dumps(sc.static_hoi(), indent=1) + "\n")
        sc.asset.mesh.export(inputs / "object.obj")
        write_camera(sc.camera, inputs / "camera.json")
        print(f"      {time.perf_counter() - t:.1f} s, {sc.camera.width}x{sc.camera.height}")

        t = _stage(2, n, "detecting the keypoints in the video (MediaPipe Pose -> OpenPose COCO-18)")
        det = detect_video(video, inputs / "keypoints", progress=True)
        print(f"      {time.perf_counter() - t:.1f} s, person on {int(det.found.sum())} of {det.frames} frames, "
              f"{det.frames / max(det.seconds, 1e-9):.1f} frames/s")

        t = _stage(3, n, "composing frame 0 from the static HOI and extracting its contact keypoints")
        _, contacts = compose_static_hoi(read_static_hoi(inputs / "static_hoi.json"), sc.asset, work / "scene",
                                         interaction=DEMO_INTERACTION, camera=sc.camera)
        write_contacts(contacts, inputs / "contacts.json")
        print(f"      {time.perf_counter() - t:.1f} s, {len(contacts.pairs)} contact pairs")

        t = _stage(4, n, "tracking the detected keypoints")
        run = work / "run"
        result = run_track(work / "scene", inputs / "keypoints", inputs / "camera.json", run,
                           contacts=inputs / "contacts.json", progress=True)
        for w in result.warnings:
            if w.startswith("keypoint"):
                print(f"      {w}")
        motion = load_motion(run / "motion.npz")
        bodies = list(result.problem.layout.human_bodies)
        mpjpe, _ = pose_errors(body_positions(sc.model, motion.qpos, bodies)[0],
                               body_positions(sc.model, sc.qpos, bodies)[0])
        print(f"      {result.seconds:.1f} s, root-aligned MPJPE {mpjpe:.1f} mm against the rendered motion")

        t = _stage(5, n, "checking the physics")
        opened = open_run(run)
        report = dict(check_run(opened, progress=True), run=str(out))   # where the run is once complete
        write_report(run, report)
        print(f"      {time.perf_counter() - t:.1f} s")

        shutil.move(str(inputs), str(run / "inputs"))
        manifest = dict(read_manifest(run) or {})
        manifest.update(scene="scene/scene.xml", keypoints="inputs/keypoints", camera="inputs/camera.json",
                        contacts="inputs/contacts.json",
                        demo={"scenario": DEMO_SCENARIO, "frames": frames, "video": "inputs/video.mp4",
                              "mpjpe_mm": mpjpe, "frames_with_person": int(det.found.sum())})
        refresh_manifest(run, **{k: v for k, v in manifest.items() if k != "files"})
        commit_directory(run, out, prior, "run")
    finally:
        shutil.rmtree(work, ignore_errors=True)
    print(f"\nrun directory: {out} (inputs/video.mp4, inputs/keypoints/, motion.npz, report.html)")
    print("\nphysics report:\n" + summary_table(report))
    print(f"\n{'PASS' if report['passed'] else 'FAIL'} in {time.perf_counter() - t_start:.0f} s")
    return 0 if report["passed"] else 1
