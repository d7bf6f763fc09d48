"""``anchorhoi-sim demo``: the embedded default, end to end, on the built-in mannequin and the bundled
chair (no licensed assets, no downloads).

Stages: script the ``sit`` benchmark scenario (the mannequin seated on the bundled chair stands up
and sits down again, feet planted) as the hidden ground truth; hand its frame 0 over as a static HOI
(``static_hoi.json``: 3D joints and the object pose, what a static-HOI generator produces) and render
its anchor keypoints through a camera (3 px noise, occlusion, dropped frames); compose frame 0 from
the static HOI into a scene with convex-hull collision per body and extract the contact keypoints
from it; track the keypoints, check the physics, export every format and render the replay video.
Everything lands in one run directory that is complete or absent; ``inputs/`` holds what the
pipeline read, so the same run can be redone with the ``compose``, ``contacts`` and ``track``
commands.
"""

from __future__ import annotations

import json
import shutil
import time
from importlib import resources
from pathlib import Path

from anchorhoi_sim.errors import InputError

DEMO_SCENARIO = "sit"
DEMO_FRAMES = 150
#: Human collision shapes of the demo scene: convex hulls follow the skin the check measures to
#: within millimetres (capsules sit inside tapered limbs by centimetres).
DEMO_COLLISION = "hull"
#: Contact regions of the demo's interaction (``contacts --interaction``).
DEMO_INTERACTION = "sit"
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
    from anchorhoi_sim.compose import compose_static_hoi, jsonable, read_static_hoi
    from anchorhoi_sim.contacts import write_contacts
    from anchorhoi_sim.export import export_run
    from anchorhoi_sim.keypoints.camera import write_camera
    from anchorhoi_sim.outputs import (_target_state, check_writable_target, commit_directory, make_staging_dir,
                                       read_manifest, refresh_manifest)
    from anchorhoi_sim.physics import check_run, write_report
    from anchorhoi_sim.run_dir import open_run
    from anchorhoi_sim.track.run import run_track
    from anchorhoi_sim.viewer import render_video

    out = check_writable_target(out, overwrite, kind="run")
    t_start = time.perf_counter()
    n = 7
    prior = _target_state(out, "run", overwrite)
    work = make_staging_dir(out)
    inputs = work / "inputs"
    try:
        t = _stage(1, n, f"scripting the '{DEMO_SCENARIO}' scenario: 1.75 m mannequin + bundled chair, "
                         f"{frames} frames at 30 fps (the hidden ground truth)")
        inputs.mkdir()
        sc = make_scenario(DEMO_SCENARIO, work / "ground_truth", frames=frames, collision=DEMO_COLLISION)
        print(f"      {time.perf_counter() - t:.1f} s")

        t = _stage(2, n, "handing over the anchors: static HOI (frame 0), OpenPose COCO-18 keypoints "
                         "(3 px noise, occlusion, dropped frames), camera")
        (inputs / "static_hoi.json").write_text(json.dumps(sc.static_hoi(), indent=1) + "\n")
        sc.asset.mesh.export(inputs / "object.obj")
        seq, info = render_keypoints(sc.model, sc.qpos, sc.camera)
        write_keypoints(seq, inputs / "keypoints")
        write_camera(sc.camera, inputs / "camera.json")
        print(f"      {time.perf_counter() - t:.1f} s, {100 * info['occluded_fraction']:.0f}% keypoints occluded")

        t = _stage(3, n, f"composing frame 0 from the static HOI ({DEMO_COLLISION} collision) and "
                         "extracting its contact keypoints")
        comp, contacts = compose_static_hoi(read_static_hoi(inputs / "static_hoi.json"), sc.asset, work / "scene",
                                            interaction=DEMO_INTERACTION, camera=sc.camera)
        write_contacts(contacts, inputs / "contacts.json")
        regions = sorted({p.region for p in contacts.pairs})
        print(f"      {time.perf_counter() - t:.1f} s, joint error {comp.metrics['joint_error_mm_mean']:.2f} mm, "
              f"{len(contacts.pairs)} contact pairs ({', '.join(regions) or 'none'})")

        t = _stage(4, n, "tracking (whole-sequence Levenberg-Marquardt)")
        run = work / "run"
        result = run_track(work / "scene", inputs / "keypoints", inputs / "camera.json", run,
                           contacts=inputs / "contacts.json", progress=True)
        shutil.copy(inputs / "contacts.json", run / "contacts.json")
        print(f"      {result.seconds:.2f} s ({frames / max(result.seconds, 1e-9):.0f} frames/s)")

        t = _stage(5, n, "rendering the replay video (offscreen, CPU)")
        opened = open_run(run)
        render_video(opened, run / "replay.mp4", width=640, height=360, overlay=True, progress=True, fast=True)
        print(f"      {time.perf_counter() - t:.1f} s")

        t = _stage(6, n, "checking the physics")
        report = dict(check_run(opened, progress=True), run=str(out))   # where the run is once complete
        write_report(run, report)
        print(f"      {time.perf_counter() - t:.1f} s")

        t = _stage(7, n, "exporting robotics and graphics formats")
        (run / "exports").mkdir()
        for fmt, name in EXPORT_NAMES.items():
            export_run(opened, fmt, run / "exports" / name)
        print(f"      {time.perf_counter() - t:.1f} s")

        shutil.move(str(inputs), str(run / "inputs"))
        manifest = dict(read_manifest(run) or {})
        manifest.update(scene="scene/scene.xml", keypoints="inputs/keypoints", camera="inputs/camera.json",
                        contacts="inputs/contacts.json",      # where the inputs now are, inside the run
                        demo={"scenario": DEMO_SCENARIO, "frames": frames, "collision": DEMO_COLLISION,
                              "interaction": DEMO_INTERACTION, "static_hoi": "inputs/static_hoi.json",
                              "object": "inputs/object.obj", "compose": jsonable(comp.metrics),
                              "contact_pairs": len(contacts.pairs)})
        refresh_manifest(run, **{k: v for k, v in manifest.items() if k != "files"})
        commit_directory(run, out, prior, "run")
    finally:
        shutil.rmtree(work, ignore_errors=True)

    print(f"\nrun directory: {out}")
    for rel, what in (("scene/scene.xml", "MuJoCo scene (keyframe 'static')"), ("motion.npz", "tracked motion"),
                      ("report.html", "physics report (report.json beside it)"), ("replay.mp4", "replay video"),
                      ("exports/", "exports: " + ", ".join(EXPORT_NAMES)),
                      ("inputs/", "what the pipeline read: static HOI, object mesh, keypoints, camera, contacts")):
        print(f"  {rel:<18} {what}")
    from anchorhoi_sim.physics.report import summary_table

    print("\nphysics report:\n" + summary_table(report))
    print(f"\n{'PASS' if report['passed'] else 'FAIL'} in {time.perf_counter() - t_start:.0f} s")
    return 0 if report["passed"] else 1
