"""PinholeCamera: JSON round trip, validation, projection, and MuJoCo camera conversion (rendered)."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import cv2
import numpy as np
import pytest

from anchorhoi_sim.errors import InputError
from anchorhoi_sim.keypoints.camera import (
    PinholeCamera,
    add_mujoco_camera,
    mujoco_camera_params,
    read_camera,
    validate,
    write_camera,
)

REAL_CAMERA = Path("/work/shared/real/plasticbox_000/camera.json")


def look_at(eye, target, up=(0.0, 0.0, 1.0)) -> tuple[np.ndarray, np.ndarray]:
    """World-to-camera (R, t) of an OpenCV camera at ``eye`` looking at ``target`` (Z-up world)."""
    eye = np.asarray(eye, float)
    z = np.asarray(target, float) - eye
    z /= np.linalg.norm(z)
    x = np.cross(z, up)
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    R = np.stack([x, y, z])
    return R, -R @ eye


def make_camera(dist=None, **kw) -> PinholeCamera:
    R, t = look_at([2.5, -1.5, 1.2], [0.2, 0.1, 0.5])
    args = dict(
        K=[[610.0, 0.0, 290.0], [0.0, 540.0, 265.0], [0.0, 0.0, 1.0]],
        dist=np.zeros(5) if dist is None else dist,
        R=R, t=t, width=640, height=480,
    )
    args.update(kw)
    return PinholeCamera(**args)


def random_camera(rng: np.random.Generator, ndist: int) -> PinholeCamera:
    from scipy.spatial.transform import Rotation

    R = Rotation.random(random_state=int(rng.integers(1 << 31))).as_matrix()
    w, h = int(rng.integers(64, 4000)), int(rng.integers(64, 4000))
    K = [[rng.uniform(100, 5000), 0.0, rng.uniform(0, w)], [0.0, rng.uniform(100, 5000), rng.uniform(0, h)],
         [0.0, 0.0, 1.0]]
    return PinholeCamera(K=K, dist=rng.normal(0, 0.1, ndist), R=R, t=rng.normal(0, 3, 3), width=w, height=h,
                         extras={"world_up": "z", "note": [1, 2.5, None]})


# -- round trip -----------------------------------------------------------------------------------
@pytest.mark.parametrize("ndist", [0, 4, 5, 8, 12, 14])
def test_round_trip_bit_exact(tmp_path: Path, ndist: int) -> None:
    rng = np.random.default_rng(ndist)
    for i in range(20):
        cam = random_camera(rng, ndist)
        p = tmp_path / f"cam{i}.json"
        write_camera(cam, p)
        back = read_camera(p)
        assert back == cam
        for key in ("K", "dist", "R", "t"):
            a, b = getattr(cam, key), getattr(back, key)
            assert a.dtype == b.dtype == np.float64 and a.shape == b.shape
            assert a.tobytes() == b.tobytes(), key
        assert (back.width, back.height, back.extras) == (cam.width, cam.height, cam.extras)


def test_real_camera_round_trip(tmp_path: Path) -> None:
    if not REAL_CAMERA.exists():
        pytest.skip(f"{REAL_CAMERA} not present")
    cam = read_camera(REAL_CAMERA)
    raw = json.loads(REAL_CAMERA.read_text())
    assert np.array_equal(cam.K, raw["K"]) and np.array_equal(cam.R, raw["R"]) and np.array_equal(cam.t, raw["t"])
    assert cam.extras == {"world_up": "z"}
    write_camera(cam, tmp_path / "c.json")
    back = read_camera(tmp_path / "c.json")
    assert back == cam and back.R.tobytes() == cam.R.tobytes() and back.t.tobytes() == cam.t.tobytes()


def test_camera_is_immutable() -> None:
    cam = make_camera()
    with pytest.raises(ValueError):
        cam.K[0, 0] = 1.0
    with pytest.raises(Exception):
        cam.width = 3  # type: ignore[misc]


# -- validation -----------------------------------------------------------------------------------
def _good_dict() -> dict:
    cam = make_camera()
    return {"K": cam.K.tolist(), "dist": [0, 0, 0, 0, 0], "R": cam.R.tolist(), "t": cam.t.tolist(),
            "width": 640, "height": 480}


def _mutate(**changes):
    d = _good_dict()
    for k, v in changes.items():
        if v is _DELETE:
            del d[k]
        else:
            d[k] = v
    return json.dumps(d)


_DELETE = object()
_R = _good_dict()["R"]
_BAD_CASES = {
    "non_orthonormal_R": (_mutate(R=[[1.0, 0.1, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]]), "orthonormal"),
    "scaled_R": (_mutate(R=(1.01 * np.array(_R)).tolist()), "orthonormal"),
    "reflection_R": (_mutate(R=(np.diag([1.0, 1.0, -1.0]) @ np.array(_R)).tolist()), "det"),
    "negative_focal": (_mutate(K=[[-610.0, 0, 290.0], [0, 540.0, 265.0], [0, 0, 1]]), "focal"),
    "zero_focal_y": (_mutate(K=[[610.0, 0, 290.0], [0, 0.0, 265.0], [0, 0, 1]]), "focal"),
    "principal_outside": (_mutate(K=[[610.0, 0, 900.0], [0, 540.0, 265.0], [0, 0, 1]]), "principal"),
    "bad_last_row": (_mutate(K=[[610.0, 0, 290.0], [0, 540.0, 265.0], [0, 0, 2]]), "last row"),
    "zero_width": (_mutate(width=0), "width"),
    "huge_height": (_mutate(height=100000), "height"),
    "float_width": (_mutate(width=640.5), "width"),
    "bool_width": (_mutate(width=True), "width"),
    "nan_in_t": (_mutate(t=[0.0, float("nan"), 1.0]), "NaN"),
    "inf_in_dist": (_mutate(dist=[0, float("inf"), 0, 0, 0]), "NaN"),
    "string_in_K": (_mutate(K=[[610.0, "x", 290.0], [0, 540.0, 265.0], [0, 0, 1]]), "numbers"),
    "K_shape": (_mutate(K=[[610.0, 0, 290.0], [0, 540.0, 265.0]]), "shape"),
    "ragged_R": (_mutate(R=[[1.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]]), "shape"),
    "dist_length": (_mutate(dist=[0, 0, 0]), "dist"),
    "t_scalar": (_mutate(t=3.0), "t"),
    "missing_key": (_mutate(R=_DELETE), "missing"),
    "missing_two": (_mutate(width=_DELETE, height=_DELETE), "missing"),
    "not_json": ("{not json", "not valid JSON"),
    "truncated": (_mutate()[:40], "not valid JSON"),
    "empty_file": ("", "not valid JSON"),
    "list_top": ("[1, 2, 3]", "object"),
}


@pytest.mark.parametrize("case", sorted(_BAD_CASES))
def test_validation_errors(tmp_path: Path, case: str) -> None:
    text, needle = _BAD_CASES[case]
    p = tmp_path / f"{case}.json"
    p.write_text(text)
    with pytest.raises(InputError) as info:
        read_camera(p)
    msg = str(info.value)
    assert "\n" not in msg and msg.startswith(f"{p}: "), msg
    assert needle.lower() in msg.lower(), msg


def test_validation_errors_misc(tmp_path: Path) -> None:
    with pytest.raises(InputError, match="not found"):
        read_camera(tmp_path / "nope.json")
    with pytest.raises(InputError, match="directory"):
        read_camera(tmp_path)
    (tmp_path / "bin.json").write_bytes(b"\xff\xfe\x00garbage")
    with pytest.raises(InputError):
        read_camera(tmp_path / "bin.json")
    # validate() on a constructed camera names the given source
    bad = make_camera(K=[[610.0, 0, 290.0], [0, -1.0, 265.0], [0, 0, 1]])
    with pytest.raises(InputError, match=r"^my\.json: "):
        validate(bad, "my.json")
    with pytest.raises(InputError):
        write_camera(bad, tmp_path / "out.json")
    assert not (tmp_path / "out.json").exists()
    validate(make_camera())  # a good camera passes
    # a rotation within 1e-6 of orthonormal passes
    R = make_camera().R * (1 + 2e-7)
    validate(make_camera(R=R))


def _garbage(rng: np.random.Generator, depth: int = 0):
    r = rng.integers(0, 8 if depth < 3 else 5)
    if r == 0:
        return None
    if r == 1:
        return bool(rng.integers(2))
    if r == 2:
        return float(rng.normal() * 10 ** rng.integers(0, 300))
    if r == 3:
        return int(rng.integers(-1000, 1000)) * 10 ** int(rng.integers(0, 400))
    if r == 4:
        return ["x", "", "1.0", "nan"][rng.integers(4)]
    if r in (5, 6):
        return [_garbage(rng, depth + 1) for _ in range(rng.integers(0, 4))]
    return {"K": _garbage(rng, depth + 1)}


def test_fuzz_camera_files_only_raise_input_error(tmp_path: Path) -> None:
    rng = np.random.default_rng(11)
    good = _good_dict()
    outcomes = {"ok": 0, "InputError": 0}
    for i in range(400):
        d = json.loads(json.dumps(good))
        for key in rng.choice(list(d) + ["world_up"], size=rng.integers(1, 3), replace=False):
            d[str(key)] = _garbage(rng)
        if i % 7 == 0:
            # perturb one number of a valid array instead
            d = json.loads(json.dumps(good))
            key = ["K", "R", "t", "dist"][i % 4]
            flat = np.array(d[key], float)
            flat.reshape(-1)[rng.integers(flat.size)] = rng.choice([np.nan, np.inf, -1.0, 1e308, 0.0])
            d[key] = flat.tolist()
        p = tmp_path / f"c{i}.json"
        p.write_text(json.dumps(d))
        try:
            read_camera(p)
            outcomes["ok"] += 1
        except InputError as exc:
            assert str(exc).startswith(f"{p}: ") and "\n" not in str(exc)
            outcomes["InputError"] += 1
    assert outcomes["InputError"] > 300, outcomes


# -- projection -----------------------------------------------------------------------------------
def _points(rng: np.random.Generator, n: int = 200) -> np.ndarray:
    return rng.uniform([-0.5, -0.5, 0.0], [1.0, 1.0, 1.5], size=(n, 3))


@pytest.mark.parametrize("dist", [
    [0.1, -0.05, 0.001, -0.002, 0.01],
    [-0.2, 0.05, 0.0, 0.0],
    [0.1, -0.05, 0.001, -0.002, 0.01, 0.02, -0.01, 0.005],
    [0.1, -0.05, 0.001, -0.002, 0.01, 0.02, -0.01, 0.005, 0.001, -0.001, 0.002, 0.0005],
    [0.1, -0.05, 0.001, -0.002, 0.01, 0.02, -0.01, 0.005, 0.001, -0.001, 0.002, 0.0005, 0.01, -0.02],
])
def test_projection_matches_cv2(dist) -> None:
    cam = make_camera(dist=np.array(dist))
    X = _points(np.random.default_rng(1))
    rvec, _ = cv2.Rodrigues(cam.R)
    ref, _ = cv2.projectPoints(X, rvec, cam.t, cam.K, cam.dist)
    got = cam.project(X)
    assert got.shape == (len(X), 2)
    np.testing.assert_allclose(got, ref.reshape(-1, 2), atol=1e-6)
    assert np.abs(got - cam.project_undistorted(X)).max() > 0.1  # distortion does something


def test_projection_pinhole_zero_distortion() -> None:
    cam = make_camera()
    X = _points(np.random.default_rng(2))
    Xc = X @ cam.R.T + cam.t
    manual = np.stack([cam.fx * Xc[:, 0] / Xc[:, 2] + cam.cx, cam.fy * Xc[:, 1] / Xc[:, 2] + cam.cy], 1)
    np.testing.assert_allclose(cam.project(X), manual, atol=1e-9)
    np.testing.assert_allclose(cam.project_undistorted(X), manual, atol=1e-9)
    np.testing.assert_allclose(cam.world_to_camera(X), Xc, atol=1e-12)
    np.testing.assert_allclose(cam.world_to_camera(cam.center[None]), 0.0, atol=1e-12)


def test_points_behind_camera_are_nan() -> None:
    cam = make_camera(dist=np.array([0.1, 0.0, 0.0, 0.0]))
    behind = cam.center - 1.0 * cam.R[2]  # one metre behind, along -optical axis
    front = cam.center + 2.0 * cam.R[2]
    for fn in (cam.project, cam.project_undistorted):
        uv = fn(np.stack([behind, front, cam.center + cam.R[0] - 1e-6 * cam.R[2]]))
        assert np.isnan(uv[0]).all() and np.isnan(uv[2]).all()
        np.testing.assert_allclose(uv[1], [cam.cx, cam.cy], atol=1e-9)
    assert cam.project(np.zeros((0, 3))).shape == (0, 2)


def test_mujoco_params_pose() -> None:
    import mujoco

    cam = make_camera()
    spec = mujoco.MjSpec()
    add_mujoco_camera(spec, cam, name="c0")
    m = spec.compile()
    d = mujoco.MjData(m)
    mujoco.mj_forward(m, d)
    np.testing.assert_allclose(d.cam_xpos[0], cam.center, atol=1e-9)
    np.testing.assert_allclose(d.cam_xmat[0].reshape(3, 3), cam.R.T @ np.diag([1.0, -1.0, -1.0]), atol=1e-9)
    np.testing.assert_allclose(m.cam_resolution[0], [640, 480])
    prm = mujoco_camera_params(cam)
    assert set(prm) >= {"pos", "quat", "resolution", "sensorsize", "focalpixel", "principalpixel", "fovy"}
    assert m.vis.global_.offwidth >= 640 and m.vis.global_.offheight >= 480
    skewed = make_camera(K=[[610.0, 3.0, 290.0], [0, 540.0, 265.0], [0, 0, 1]])
    with pytest.raises(InputError, match="skew"):
        mujoco_camera_params(skewed)


# -- rendering ------------------------------------------------------------------------------------
# Rendering runs in a subprocess so MUJOCO_GL is set before mujoco (and its GL backend) is imported,
# whatever other test modules imported first.
_RENDER_SCRIPT = r"""
import json, sys
import numpy as np
import mujoco
from anchorhoi_sim.keypoints.camera import read_camera, add_mujoco_camera
cam_path, point = sys.argv[1], np.array(json.loads(sys.argv[2]), float)
radius = float(sys.argv[3])
cam = read_camera(cam_path)
spec = mujoco.MjSpec()
spec.visual.headlight.ambient = [1, 1, 1]
spec.visual.headlight.diffuse = [0, 0, 0]
spec.visual.headlight.specular = [0, 0, 0]
spec.worldbody.add_geom(type=mujoco.mjtGeom.mjGEOM_PLANE, size=[20, 20, 0.1], rgba=[0.05, 0.05, 0.05, 1])
spec.worldbody.add_geom(type=mujoco.mjtGeom.mjGEOM_SPHERE, size=[radius, 0, 0], pos=point.tolist(),
                        rgba=[1, 1, 1, 1], contype=0, conaffinity=0)
add_mujoco_camera(spec, cam, name="anchor_cam")
m = spec.compile()
d = mujoco.MjData(m)
mujoco.mj_forward(m, d)
with mujoco.Renderer(m, cam.height, cam.width) as r:
    r.update_scene(d, camera="anchor_cam")
    img = r.render().astype(float).mean(-1)
w = np.where(img > 128, img, 0.0)
ys, xs = np.mgrid[: img.shape[0], : img.shape[1]]
s = w.sum()
print(json.dumps({"shape": list(img.shape), "pixels": int((w > 0).sum()),
                  "centroid": [float((w * xs).sum() / s), float((w * ys).sum() / s)] if s > 0 else None}))
"""

_PROBE_SCRIPT = r"""
import mujoco
m = mujoco.MjModel.from_xml_string('<mujoco><worldbody><geom type="sphere" size=".1"/></worldbody></mujoco>')
d = mujoco.MjData(m); mujoco.mj_forward(m, d)
with mujoco.Renderer(m, 32, 32) as r:
    r.update_scene(d); assert r.render().shape == (32, 32, 3)
print("ok")
"""


def _run(script: str, args: list[str], backend: str) -> subprocess.CompletedProcess:
    env = dict(os.environ, MUJOCO_GL=backend)
    env.pop("PYOPENGL_PLATFORM", None)
    return subprocess.run([sys.executable, "-c", script, *args], env=env, capture_output=True, text=True,
                          timeout=120)


@pytest.fixture(scope="module")
def gl_backend() -> str:
    """The first working offscreen backend among $MUJOCO_GL, egl, osmesa; skip if none works."""
    tried: list[str] = []
    candidates = [b for b in (os.environ.get("MUJOCO_GL", ""), "egl", "osmesa") if b]
    for backend in dict.fromkeys(candidates):
        res = _run(_PROBE_SCRIPT, [], backend)
        if res.returncode == 0 and "ok" in res.stdout:
            return backend
        tail = (res.stderr.strip().splitlines() or ["?"])[-1]
        tried.append(f"{backend}: {tail}")
    pytest.skip("no MuJoCo offscreen GL backend works (" + "; ".join(tried) + ")")


def _render_centroid(backend: str, cam: PinholeCamera, point: np.ndarray, radius: float, tmp: Path):
    p = tmp / "render_cam.json"
    write_camera(cam, p)
    res = _run(_RENDER_SCRIPT, [str(p), json.dumps(point.tolist()), repr(radius)], backend)
    assert res.returncode == 0, res.stderr
    out = json.loads(res.stdout.strip().splitlines()[-1])
    assert out["shape"] == [cam.height, cam.width]
    assert out["centroid"] is not None and out["pixels"] > 10, out
    return np.array(out["centroid"])


@pytest.mark.parametrize("point", [[0.45, 0.3, 0.7], [0.2, 0.1, 0.5], [-0.3, 0.9, 0.2]])
def test_render_matches_projection(tmp_path: Path, gl_backend: str, point) -> None:
    cam = make_camera()  # fx != fy, principal point off-centre
    assert cam.fx != cam.fy and (cam.cx, cam.cy) != (319.5, 239.5)
    X = np.array(point, float)
    centroid = _render_centroid(gl_backend, cam, X, 0.02, tmp_path)
    expected = cam.project(X[None])[0]
    err = float(np.linalg.norm(centroid - expected))
    assert err < 1.0, (centroid, expected)


def test_render_real_camera(tmp_path: Path, gl_backend: str) -> None:
    if not REAL_CAMERA.exists():
        pytest.skip(f"{REAL_CAMERA} not present")
    cam = read_camera(REAL_CAMERA)
    # a point 3 m in front of the camera, off-axis
    X = cam.center + 3.0 * cam.R[2] + 0.6 * cam.R[0] - 0.3 * cam.R[1]
    centroid = _render_centroid(gl_backend, cam, X, 0.03, tmp_path)
    expected = cam.project(X[None])[0]
    assert float(np.linalg.norm(centroid - expected)) < 1.0, (centroid, expected)
