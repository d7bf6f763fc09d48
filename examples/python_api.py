"""The whole pipeline from Python: build -> compose -> contacts -> track -> check -> export, in one process.

    python examples/python_api.py [OUT_DIR] [--frames N]

Inputs are the demo's (``anchorhoi-sim demo``): the built-in mannequin seated on the bundled chair stands
up and sits down again; its frame 0 is the static HOI and its rendered OpenPose keypoints are what is
tracked. Everything stays in memory until the end, where the run directory (``OUT_DIR/run``: readable by
``anchorhoi-sim check/export/replay``), its physics report, an export and the tracked keypoints and
camera (``OUT_DIR/inputs``) are saved. OUT_DIR defaults to a new temporary directory. Exit status 0 when
the run was written (whether or not the checks pass).
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
import time

os.environ.setdefault("OMP_NUM_THREADS", "1")   # the tracker's small dense blocks run best single-threaded

import numpy as np  # noqa: E402

import anchorhoi_sim as ahs  # noqa: E402


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("out", nargs="?", help="output directory (default: a new temporary directory)")
    parser.add_argument("--frames", type=int, default=24, help="frames of the demo scenario at 30 fps (default 24)")
    args = parser.parse_args(argv)
    out = args.out or tempfile.mkdtemp(prefix="anchorhoi_python_api-")
    os.makedirs(out, exist_ok=True)
    t0 = time.perf_counter()

    inputs = ahs.demo_inputs(frames=args.frames)                        # object, static HOI, keypoints, camera
    scene = ahs.build_scene(inputs.object, camera=inputs.camera)        # mannequin (1.75 m) + chair, rest pose
    print(f"build    nq={scene.model.nq}, human {scene.human_mass_kg:.1f} kg, object {scene.object_mass_kg:.2f} kg")

    hoi = ahs.compose_hoi(inputs.static_hoi, scene)                     # frame 0 fitted to the static HOI
    print(f"compose  joint error {hoi.metrics['joint_error_mm_mean']:.2f} mm, "
          f"penetration {hoi.metrics['penetration_mm']['object']:.1f} mm")

    contacts = ahs.extract_contacts(hoi, inputs.interaction)            # anchor pairs of the static HOI
    print(f"contacts {len(contacts.pairs)} pairs on {', '.join(contacts.bodies) or 'no body'}")

    result = ahs.track_motion(hoi.scene, inputs.keypoints, contacts=contacts, fps=inputs.fps)
    pelvis = result.motion.body_pos[:, result.motion.body_names.index("pelvis")]      # (T, 3) m
    print(f"track    {result.num_frames} frames in {result.seconds:.2f} s; pelvis height "
          f"{np.ptp(pelvis[:, 2]) * 100:.0f} cm range, {len(result.motion.contact_names)} contact groups")

    report = ahs.check(result)
    print(f"check    {sum(c['passed'] for c in report.checks.values())}/{len(report.checks)} checks pass"
          f"{'' if report.passed else ' (failed: ' + ', '.join(report.failed) + ')'}")

    run = result.save(os.path.join(out, "run"), overwrite=True)
    report.save(run)
    exported = ahs.export_motion(result, "npz", os.path.join(out, "motion_smplx.npz"), overwrite=True)
    print(f"export   {exported}")
    ahs.write_openpose_dir(inputs.keypoints, os.path.join(out, "inputs", "keypoints"))   # what was tracked,
    ahs.write_camera(inputs.camera, os.path.join(out, "inputs", "camera.json"))         # for anchorhoi-sim track
    print(f"saved    {run} (anchorhoi-sim check/export/replay read it) in {time.perf_counter() - t0:.0f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
