"""Fit MediaPipe Pose's keypoint sites on renders where the truth is known -> anchorhoi_sim/data/detector_sites.json.

For each scripted scenario (sit, carry, push) the motion is rendered on the mannequin through two cameras
the benchmark does not use (the scenarios' camera mirrored to the person's other side, and a front one), MediaPipe Pose
detects it (``anchorhoi-sim keypoints``' code path, BODY_25), the consistency filter runs, and for each
keypoint the offset ``d`` of its site in its body's frame that minimises the robust (soft-L1, 4 px)
reprojection error ``|project(x_b + R_b (p + d)) - uv|`` over every frame, plus a small pull toward
``d = 0``, is solved for (kept only if it lowers the median error). The offsets are
stored in the canonical rest frame for the nominal 1.75 m avatar (``keypoints/detector_sites.py``).

    MUJOCO_GL=egl python examples/fit_detector_sites.py [--frames 90] [--write]

Each keypoint's noise after the fit (the Rayleigh sigma of its errors, in torso lengths) is stored too: ``track``
scales the detector's confidences by ``(reference / noise)^2`` (at most 1), the reference being the 3 px
of the projected keypoints the tracker's weights are set for, so a keypoint weighs by its measured noise.

Prints the per-keypoint median error before and after; ``--write`` updates the data file.
"""

from __future__ import annotations

import argparse
import json
import os
import tempfile
from pathlib import Path

import mujoco
import numpy as np
from scipy.optimize import least_squares

from anchorhoi_sim.bench.scenarios import SCENARIOS, make_scenario
from anchorhoi_sim.bench.video import render_clip
from anchorhoi_sim.keypoints.camera import look_at_camera, mujoco_camera_params
from anchorhoi_sim.keypoints.consistency import filter_keypoints, torso_scale
from anchorhoi_sim.keypoints.detect import DETECTOR, detect_video
from anchorhoi_sim.keypoints.detector_sites import rest_frames, torso_length
from anchorhoi_sim.keypoints.mapping import keypoint_names, site_names
from anchorhoi_sim.keypoints.openpose import read_openpose_dir

DATA = Path(__file__).resolve().parents[1] / "anchorhoi_sim" / "data" / "detector_sites.json"
#: The fitting cameras, none the benchmark's (3.0, -2.2, 1.4): that one mirrored to the person's other side, and
#: one in front; two directions pin the offsets along each camera's rays.
FIT_EYES, FIT_TARGET = ([3.0, 2.2, 1.4], [3.6, 0.0, 1.2]), [0.3, 0.0, 0.75]
#: px per (m / PRIOR_M) and observation: offsets the images do not call for stay near the OpenPose site.
PRIOR_PX, PRIOR_M = 3.0, 0.03
#: px, the keypoint noise the tracker's weights are set for (the bench's projected keypoints).
REFERENCE_NOISE_PX = 3.0


def set_scene_camera(model: mujoco.MjModel, camera) -> None:
    """Point the scene's ``anchor_cam`` like ``camera`` (same intrinsics as the scenarios')."""
    cid = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_CAMERA, "anchor_cam")
    p = mujoco_camera_params(camera)
    model.cam_pos[cid] = p["pos"]
    model.cam_quat[cid] = p["quat"]


def collect(frames: int, work: Path):
    """Per scenario: (model, qpos, camera, keypoints sequence)."""
    out = []
    for name in SCENARIOS:
        (work / name).mkdir(parents=True)
        sc = make_scenario(name, work / name / "scene", frames=frames)
        for i, eye in enumerate(FIT_EYES):
            cam = look_at_camera(eye, FIT_TARGET)
            set_scene_camera(sc.model, cam)
            video = render_clip(sc.model, sc.qpos, work / name / f"{name}_{i}.mp4", width=cam.width,
                                height=cam.height)
            det = detect_video(video, work / name / f"keypoints_{i}", fmt="BODY25", progress=False)
            seq = filter_keypoints(read_openpose_dir(det.out, width=cam.width, height=cam.height)).seq
            seq.torso = torso_scale(seq)
            found = det.found.mean() * 100
            print(f"{name} camera {eye}: {det.frames} frames, person on {found:.0f} %, "
                  f"{det.frames / det.seconds:.1f} frames/s")
            out.append((sc.model, sc.qpos, cam, seq))
    return out


def fit(cases) -> tuple[dict[str, list[float]], list[tuple[str, float, float, int]]]:
    model0 = cases[0][0]
    names = keypoint_names("BODY25")
    sids = [mujoco.mj_name2id(model0, mujoco.mjtObj.mjOBJ_SITE, s) for s in site_names("BODY25")]
    R_rest = rest_frames(model0)
    scale = torso_length(model0)
    # per case and frame: body poses of each keypoint's body
    obs = {k: [] for k in range(len(names))}
    for model, qpos, cam, seq in cases:
        d = mujoco.MjData(model)
        for t, q in enumerate(qpos):
            d.qpos[:] = q
            mujoco.mj_kinematics(model, d)
            for k, sid in enumerate(sids):
                if seq.conf[t, k] < 0.5:
                    continue
                b = model.site_bodyid[sid]
                obs[k].append((d.xpos[b].copy(), d.xmat[b].reshape(3, 3).copy(), model.site_pos[sid].copy(),
                               seq.xy[t, k].copy(), cam, seq.torso[t]))
    offsets, noise, rows = {}, {}, []
    for k, name in enumerate(names):
        if len(obs[k]) < 20:
            offsets[name] = [0.0, 0.0, 0.0]
            noise[name] = None
            rows.append((name, float("nan"), float("nan"), len(obs[k])))
            continue
        xb = np.array([o[0] for o in obs[k]])
        Rb = np.array([o[1] for o in obs[k]])
        p = np.array([o[2] for o in obs[k]])
        uv = np.array([o[3] for o in obs[k]])
        cams = [o[4] for o in obs[k]]
        torso = np.array([o[5] for o in obs[k]])

        def pixels(dl):
            pts = xb + np.einsum("nij,nj->ni", Rb, p + dl)
            proj = np.concatenate([c.project(pts[i:i + 1]) for i, c in enumerate(cams)])
            return (proj - uv).ravel()

        def residual(dl):
            return np.concatenate([pixels(dl), np.sqrt(len(uv)) * PRIOR_PX * dl / PRIOR_M])

        before = np.median(np.linalg.norm(pixels(np.zeros(3)).reshape(-1, 2), axis=1))
        sol = least_squares(residual, np.zeros(3), loss="soft_l1", f_scale=4.0, bounds=(-0.1, 0.1))
        after = np.median(np.linalg.norm(pixels(sol.x).reshape(-1, 2), axis=1))
        if not after < before:                  # no better than the OpenPose site: keep it
            sol.x[:] = 0.0
            after = before
        err = np.linalg.norm(pixels(sol.x).reshape(-1, 2), axis=1) / torso
        noise[name] = round(float(1.4826 * np.median(err) / np.sqrt(2 * np.log(2))), 4)   # Rayleigh sigma
        b = model0.site_bodyid[sids[k]]
        canon = R_rest[b] @ sol.x          # the scenarios' mannequin is the nominal one
        offsets[name] = [round(float(v), 4) for v in canon]
        rows.append((name, float(before), float(after), len(obs[k])))
    torso_px = float(np.median(np.concatenate([c[3].torso for c in cases])))
    return offsets, noise, rows, scale, torso_px


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=90, help="frames per scenario (default 90)")
    ap.add_argument("--write", action="store_true", help=f"write {DATA.name}")
    args = ap.parse_args()
    os.environ.setdefault("MUJOCO_GL", "egl")
    with tempfile.TemporaryDirectory(prefix="fit_sites_") as tmp:
        cases = collect(args.frames, Path(tmp))
        offsets, noise, rows, torso, torso_px = fit(cases)
    import mediapipe

    print(f"\n{'keypoint':10s} {'before px':>9s} {'after px':>9s} {'frames':>6s}  {'noise':>6s}  offset m (nominal, canonical)")
    for (name, b, a, n) in rows:
        print(f"{name:10s} {b:9.1f} {a:9.1f} {n:6d}  {noise[name] or float('nan'):6.3f}  {offsets[name]}")
    print(f"median torso {torso_px:.0f} px; the projected keypoints' 3 px are {3.0 / torso_px:.4f} torso lengths")
    if args.write:
        table = json.loads(DATA.read_text()) if DATA.is_file() else {}
        table["_doc"] = ("Per-detector keypoint sites: each keypoint's offset from its OpenPose site "
                         "(openpose_sites.json), metres for the nominal 1.75 m avatar in the canonical rest frame "
                         "(Z-up, facing +X, left +Y), scaled by the avatar's torso length / nominal_torso_m. "
                         "Fitted by examples/fit_detector_sites.py on renders of the scripted scenarios.")
        table["nominal_torso_m"] = round(torso, 4)
        table.setdefault("detectors", {})[DETECTOR] = {
            "detector": f"MediaPipe Pose {mediapipe.__version__} (legacy solution, model_complexity 1)",
            "fitted_on": f"scenarios {', '.join(SCENARIOS)} x {args.frames} frames, 1280x720, cameras at "
                         f"{' and '.join(map(str, FIT_EYES))} looking at {FIT_TARGET}",
            "offsets": offsets,
            "noise_torso": noise,
            "reference_noise_torso": round(REFERENCE_NOISE_PX / torso_px, 4)}
        DATA.write_text(json.dumps(table, indent=1) + "\n")
        print(f"wrote {DATA}")


if __name__ == "__main__":
    main()
