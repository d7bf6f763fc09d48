"""Measured numbers for the keypoint stage: camera I/O, MuJoCo camera rendering, OpenPose robustness.

Run from the repository root::

    MUJOCO_GL=egl python examples/keypoint_numbers.py

Prints the camera JSON round-trip error, the pixel error between a sphere rendered through the
converted MuJoCo camera and the OpenCV projection of its centre, the OpenPose fuzz outcome counts
(the same fuzz as ``tests/test_openpose.py``), and a summary of the real example sequence if
``/work/shared/real/plasticbox_000`` exists.
"""

from __future__ import annotations

import os

os.environ.setdefault("MUJOCO_GL", "egl")  # before mujoco is imported

import importlib.util  # noqa: E402
import sys  # noqa: E402
import tempfile  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402

from anchorhoi_sim.keypoints.camera import PinholeCamera, add_mujoco_camera, read_camera, write_camera  # noqa: E402
from anchorhoi_sim.keypoints.openpose import read_openpose_dir  # noqa: E402

REAL = Path("/work/shared/real/plasticbox_000")
REPO = Path(__file__).resolve().parents[1]


def look_at(eye, target, up=(0.0, 0.0, 1.0)) -> tuple[np.ndarray, np.ndarray]:
    """World-to-camera ``(R, t)`` of an OpenCV camera at ``eye`` (metres) looking at ``target``."""
    eye = np.asarray(eye, float)
    z = np.asarray(target, float) - eye
    z /= np.linalg.norm(z)
    x = np.cross(z, up)
    x /= np.linalg.norm(x)
    return np.stack([x, np.cross(z, x), z]), -np.stack([x, np.cross(z, x), z]) @ eye


def synthetic_camera() -> PinholeCamera:
    R, t = look_at([2.5, -1.5, 1.2], [0.2, 0.1, 0.5])
    K = [[610.0, 0.0, 290.0], [0.0, 540.0, 265.0], [0.0, 0.0, 1.0]]  # fx != fy, off-centre
    return PinholeCamera(K=K, dist=np.zeros(5), R=R, t=t, width=640, height=480)


def camera_round_trip(tmp: Path) -> float:
    """Max |read(write(c)) - c| over the arrays of 100 random cameras (+ the real one)."""
    from scipy.spatial.transform import Rotation

    rng = np.random.default_rng(0)
    cams = []
    for i in range(100):
        w, h = int(rng.integers(64, 4000)), int(rng.integers(64, 4000))
        K = [[rng.uniform(100, 5000), 0, rng.uniform(0, w)], [0, rng.uniform(100, 5000), rng.uniform(0, h)], [0, 0, 1]]
        cams.append(PinholeCamera(K=K, dist=rng.normal(0, 0.1, [4, 5, 8, 12, 14][i % 5]),
                                  R=Rotation.random(random_state=i).as_matrix(), t=rng.normal(0, 3, 3),
                                  width=w, height=h))
    if (REAL / "camera.json").exists():
        cams.append(read_camera(REAL / "camera.json"))
    err = 0.0
    for i, c in enumerate(cams):
        write_camera(c, tmp / f"c{i}.json")
        b = read_camera(tmp / f"c{i}.json")
        assert b == c
        err = max(err, *(float(np.abs(getattr(b, k) - getattr(c, k)).max(initial=0.0)) for k in ("K", "dist", "R", "t")))
    return err


def render_error(cam: PinholeCamera, point: np.ndarray, radius: float) -> float:
    """Pixel distance between the rendered sphere centroid and ``cam.project(point)``."""
    import mujoco

    spec = mujoco.MjSpec()
    spec.visual.headlight.ambient = [1, 1, 1]
    spec.visual.headlight.diffuse = [0, 0, 0]
    spec.visual.headlight.specular = [0, 0, 0]
    spec.worldbody.add_geom(type=mujoco.mjtGeom.mjGEOM_PLANE, size=[20, 20, 0.1], rgba=[0.05, 0.05, 0.05, 1])
    spec.worldbody.add_geom(type=mujoco.mjtGeom.mjGEOM_SPHERE, size=[radius, 0, 0], pos=point.tolist(),
                            rgba=[1, 1, 1, 1])
    add_mujoco_camera(spec, cam, name="anchor_cam")
    m = spec.compile()
    d = mujoco.MjData(m)
    mujoco.mj_forward(m, d)
    with mujoco.Renderer(m, cam.height, cam.width) as r:
        r.update_scene(d, camera="anchor_cam")
        img = r.render().astype(float).mean(-1)
    w = np.where(img > 128, img, 0.0)
    ys, xs = np.mgrid[: img.shape[0], : img.shape[1]]
    c = np.array([(w * xs).sum(), (w * ys).sum()]) / w.sum()
    return float(np.linalg.norm(c - cam.project(point[None])[0]))


def fuzz_counts() -> tuple[int, dict[str, int]] | str:
    path = REPO / "tests" / "test_openpose.py"
    if not path.exists():
        return "skipped (tests/test_openpose.py not found)"
    spec = importlib.util.spec_from_file_location("_fuzz_tests", path)
    mod = importlib.util.module_from_spec(spec)  # type: ignore[arg-type]
    try:
        spec.loader.exec_module(mod)  # type: ignore[union-attr]
    except ImportError as exc:
        return f"skipped ({exc})"
    with tempfile.TemporaryDirectory() as tmp:
        counts = mod.run_fuzz(Path(tmp))
    return mod.FUZZ_CASES, counts


def main() -> None:
    with tempfile.TemporaryDirectory() as tmp:
        print(f"camera round trip: max abs error {camera_round_trip(Path(tmp)):.3g} (bit-exact if 0)")

    cam = synthetic_camera()
    points = [np.array(p) for p in ([0.45, 0.3, 0.7], [0.2, 0.1, 0.5], [-0.3, 0.9, 0.2])]
    try:
        errs = [render_error(cam, p, 0.02) for p in points]
        print(f"render vs projection ({os.environ['MUJOCO_GL']}, 640x480, fx=610 fy=540 cx=290 cy=265): "
              f"max {max(errs):.3f} px, mean {np.mean(errs):.3f} px over {len(errs)} spheres")
        if (REAL / "camera.json").exists():
            real = read_camera(REAL / "camera.json")
            X = real.center + 3.0 * real.R[2] + 0.6 * real.R[0] - 0.3 * real.R[1]
            print(f"render vs projection (real camera.json, 1280x720): {render_error(real, X, 0.03):.3f} px")
    except Exception as exc:  # noqa: BLE001 - report, don't fail, when no GL backend works
        print(f"render vs projection: unavailable ({type(exc).__name__}: {exc})")

    t0 = time.perf_counter()
    res = fuzz_counts()
    if isinstance(res, str):
        print(f"openpose fuzz: {res}")
    else:
        n, counts = res
        print(f"openpose fuzz: {n} cases in {time.perf_counter() - t0:.1f} s, no exception other than InputError; "
              + ", ".join(f"{k} {v}" for k, v in counts.items()))

    if (REAL / "keypoints").is_dir():
        real = read_camera(REAL / "camera.json") if (REAL / "camera.json").exists() else None
        kw = dict(width=real.width, height=real.height) if real else {}
        seq = read_openpose_dir(REAL / "keypoints", **kw)
        print(f"real sequence: {seq.num_frames} frames, {seq.format}, {seq.num_keypoints} keypoints, "
              f"{seq.valid.mean() * 100:.1f}% valid, mean conf {seq.conf[seq.valid].mean():.3f}, "
              f"{len(seq.warnings)} warnings, frames {seq.frame_names[0]} .. {seq.frame_names[-1]}")
    else:
        print(f"real sequence: {REAL} not present")


if __name__ == "__main__":
    sys.exit(main())
