"""OpenCV pinhole cameras: JSON I/O, validation, projection and conversion to MuJoCo cameras.

Convention (see :mod:`anchorhoi_sim.conventions`): ``x_cam = R @ x_world + t`` with the camera
frame x right, y down, z forward; pixels ``(u, v)`` with the centre of the top-left pixel at
``(0, 0)`` (OpenCV).

File format (``camera.json``)::

    {"K": [[fx, s, cx], [0, fy, cy], [0, 0, 1]], "dist": [k1, k2, p1, p2, k3, ...],
     "R": [[...], [...], [...]], "t": [tx, ty, tz], "width": W, "height": H, ...extras}

``dist`` holds 0, 4, 5, 8, 12 or 14 OpenCV coefficients. Any other keys (e.g. ``"world_up"``) are
kept verbatim in :attr:`PinholeCamera.extras` and written back. Floats are written with ``repr``
precision, so ``read_camera(write_camera(c)) == c`` bit for bit.

MuJoCo conversion: MuJoCo cameras look down their local -z with +y up, so the camera-to-world
rotation is ``R.T @ diag(1, -1, -1)``. Intrinsics use MuJoCo's calibrated-camera attributes
(``resolution``, ``sensorsize``, ``focalpixel``, ``principalpixel``), which honour ``fx != fy``
and an off-centre principal point. MuJoCo's ``principalpixel`` is the offset of the *sensor
centre* from the optical axis, measured in image directions, so (checked by rendering)
``principalpixel = (W/2 - 0.5 - cx, H/2 - 0.5 - cy)``; the 0.5 converts OpenCV pixel-centre
coordinates to OpenGL pixel-edge coordinates. MuJoCo renders no lens distortion and no skew.
Render at ``width x height`` (the aspect ratio of the viewport must match the sensor).
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, field
from os import PathLike
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from anchorhoi_sim.conventions import mat_to_quat
from anchorhoi_sim.errors import InputError

__all__ = [
    "PinholeCamera",
    "read_camera",
    "write_camera",
    "validate",
    "mujoco_camera_params",
    "add_mujoco_camera",
    "look_at_camera",
    "MAX_IMAGE_SIZE",
    "DIST_LENGTHS",
]

#: Largest accepted image side, pixels.
MAX_IMAGE_SIZE = 16384
#: Accepted numbers of OpenCV distortion coefficients (0 = no distortion).
DIST_LENGTHS = (0, 4, 5, 8, 12, 14)
#: Tolerance for ``R`` orthonormality and ``det(R) = 1``.
ROTATION_TOL = 1e-6
#: Nominal pixel pitch (metres) used for MuJoCo's ``sensorsize``; only ratios matter.
PIXEL_PITCH = 1e-5
_CORE_KEYS = ("K", "dist", "R", "t", "width", "height")


def _frozen_array(a: ArrayLike, shape: tuple[int, ...] | None, name: str) -> NDArray[np.float64]:
    arr = np.array(a, dtype=np.float64, copy=True)
    if shape is not None and arr.shape != shape:
        raise ValueError(f"{name} must have shape {shape}, got {arr.shape}")
    arr.setflags(write=False)
    return arr


@dataclass(frozen=True, eq=False)
class PinholeCamera:
    """An OpenCV pinhole camera.

    Attributes:
        K: ``(3, 3)`` intrinsics, pixels.
        dist: ``(k,)`` OpenCV distortion coefficients, ``k`` in :data:`DIST_LENGTHS`.
        R: ``(3, 3)`` world-to-camera rotation.
        t: ``(3,)`` world-to-camera translation, metres: ``x_cam = R @ x_world + t``.
        width, height: image size, pixels.
        name: MuJoCo camera name.
        extras: other keys of the JSON file, written back verbatim.
        source: where the camera was read from (for error messages; not compared).

    Arrays are read-only float64 copies. Equality is bit-for-bit on arrays (``np.array_equal``).
    Construction checks shapes only (``ValueError``); :func:`validate` checks the values.
    """

    K: NDArray[np.float64]
    dist: NDArray[np.float64]
    R: NDArray[np.float64]
    t: NDArray[np.float64]
    width: int
    height: int
    name: str = "anchor_cam"
    extras: dict[str, Any] = field(default_factory=dict)
    source: str | None = field(default=None, compare=False)

    def __post_init__(self) -> None:
        object.__setattr__(self, "K", _frozen_array(self.K, (3, 3), "K"))
        dist = _frozen_array(self.dist, None, "dist").reshape(-1)
        dist.setflags(write=False)
        object.__setattr__(self, "dist", dist)
        object.__setattr__(self, "R", _frozen_array(self.R, (3, 3), "R"))
        object.__setattr__(self, "t", _frozen_array(self.t, None, "t").reshape(3))
        object.__setattr__(self, "width", int(self.width))
        object.__setattr__(self, "height", int(self.height))
        object.__setattr__(self, "extras", dict(self.extras))

    def __eq__(self, other: object) -> bool:
        if not isinstance(other, PinholeCamera):
            return NotImplemented
        return (
            all(np.array_equal(getattr(self, k), getattr(other, k)) for k in ("K", "dist", "R", "t"))
            and self.dist.shape == other.dist.shape
            and (self.width, self.height, self.name) == (other.width, other.height, other.name)
            and self.extras == other.extras
        )

    __hash__ = None  # type: ignore[assignment]

    # -- geometry ---------------------------------------------------------------------------------
    @property
    def fx(self) -> float:
        return float(self.K[0, 0])

    @property
    def fy(self) -> float:
        return float(self.K[1, 1])

    @property
    def cx(self) -> float:
        return float(self.K[0, 2])

    @property
    def cy(self) -> float:
        return float(self.K[1, 2])

    @property
    def center(self) -> NDArray[np.float64]:
        """``(3,)`` camera centre in world coordinates, metres: ``-R.T @ t``."""
        return -self.R.T @ self.t

    def world_to_camera(self, points_world: ArrayLike) -> NDArray[np.float64]:
        """``(N, 3)`` world points (metres) -> ``(N, 3)`` camera-frame points (metres)."""
        p = np.asarray(points_world, dtype=np.float64).reshape(-1, 3)
        return p @ self.R.T + self.t

    def project_undistorted(self, points_world: ArrayLike) -> NDArray[np.float64]:
        """``(N, 3)`` world points -> ``(N, 2)`` pixels with the ideal pinhole (no distortion).

        Points with camera depth ``z <= 0`` (behind or on the camera plane) give ``nan``.
        """
        pc = self.world_to_camera(points_world)
        out = np.full((len(pc), 2), np.nan)
        ok = pc[:, 2] > 0
        if ok.any():
            x = pc[ok, 0] / pc[ok, 2]
            y = pc[ok, 1] / pc[ok, 2]
            out[ok, 0] = self.K[0, 0] * x + self.K[0, 1] * y + self.K[0, 2]
            out[ok, 1] = self.K[1, 1] * y + self.K[1, 2]
        return out

    def project(self, points_world: ArrayLike) -> NDArray[np.float64]:
        """``(N, 3)`` world points -> ``(N, 2)`` distorted pixels via ``cv2.projectPoints``.

        Points with camera depth ``z <= 0`` give ``nan``.
        """
        pc = self.world_to_camera(points_world)
        out = np.full((len(pc), 2), np.nan)
        ok = pc[:, 2] > 0
        if not ok.any():
            return out
        if not self.dist.any():
            return self.project_undistorted(points_world)
        import cv2

        zero = np.zeros(3)
        K0 = np.array(self.K)
        K0[0, 1] = 0.0  # OpenCV ignores skew; apply it after distortion, as in the full model
        uv, _ = cv2.projectPoints(pc[ok].reshape(-1, 1, 3), zero, zero, K0, self.dist)
        uv = uv.reshape(-1, 2)
        if self.K[0, 1] != 0:
            uv[:, 0] += self.K[0, 1] * (uv[:, 1] - self.K[1, 2]) / self.K[1, 1]
        out[ok] = uv
        return out


def undistort_pixels(camera, uv: NDArray[np.float64]) -> NDArray[np.float64]:
    """Pixels ``(N, 2)`` of ``camera`` without lens distortion (ideal pinhole with the same ``K``)."""
    uv = np.asarray(uv, dtype=float).reshape(-1, 2)
    if not np.any(camera.dist):
        return uv.copy()
    import cv2

    K = np.array(camera.K)
    skew = K[0, 1]
    K0 = K.copy()
    K0[0, 1] = 0.0
    pts = uv.copy()
    pts[:, 0] -= skew * (pts[:, 1] - K[1, 2]) / K[1, 1]
    out = cv2.undistortPoints(pts.reshape(-1, 1, 2), K0, np.asarray(camera.dist), P=K0).reshape(-1, 2)
    out[:, 0] += skew * (out[:, 1] - K[1, 2]) / K[1, 1]
    return out


# -- validation -----------------------------------------------------------------------------------
#: Plausibility bounds: focal length / skew (px), camera translation (m), distortion coefficients.
MAX_FOCAL_PX = 1e6
MAX_CAMERA_DISTANCE_M = 1e4
MAX_DIST_COEFF = 1e4


def validate(camera: PinholeCamera, source: str | PathLike[str] | None = None) -> None:
    """Check a camera's values; raise :class:`InputError` ``(source, problem)`` on the first problem.

    Rules: all numbers finite; ``fx, fy > 0``; ``K[1,0] == 0``; ``K[2] == [0, 0, 1]`` (skew
    ``K[0,1]`` may be any finite value, but MuJoCo cannot render it); principal point inside the
    image (``0 <= cx <= width``, ``0 <= cy <= height``); ``R`` orthonormal with ``det(R) = +1``
    within :data:`ROTATION_TOL`; ``0 < width, height <= MAX_IMAGE_SIZE``; ``len(dist)`` in
    :data:`DIST_LENGTHS`; plausible magnitudes (:data:`MAX_FOCAL_PX`, :data:`MAX_CAMERA_DISTANCE_M`,
    :data:`MAX_DIST_COEFF`).
    """
    src = str(source) if source is not None else (camera.source or f"<camera {camera.name}>")

    def bad(problem: str) -> InputError:
        return InputError(src, problem)

    for key in ("K", "dist", "R", "t"):
        if not np.all(np.isfinite(getattr(camera, key))):
            raise bad(f"camera {key} contains NaN or infinite values")
    K = camera.K
    if not (K[0, 0] > 0 and K[1, 1] > 0):
        raise bad(f"camera K must have positive focal lengths, got fx={K[0, 0]!r}, fy={K[1, 1]!r}")
    if max(K[0, 0], K[1, 1], abs(K[0, 1])) > MAX_FOCAL_PX:
        raise bad(f"camera K focal lengths / skew must be at most {MAX_FOCAL_PX:g} px, got fx={K[0, 0]:.6g}, "
                  f"fy={K[1, 1]:.6g}, skew={K[0, 1]:.6g}")
    if float(np.abs(camera.t).max()) > MAX_CAMERA_DISTANCE_M:
        raise bad(f"camera t must be within {MAX_CAMERA_DISTANCE_M:g} m, got {camera.t.tolist()}")
    if camera.dist.size and float(np.abs(camera.dist).max()) > MAX_DIST_COEFF:
        raise bad(f"camera dist coefficients must be within +-{MAX_DIST_COEFF:g}, got {camera.dist.tolist()}")
    if K[1, 0] != 0:
        raise bad(f"camera K[1][0] must be 0, got {K[1, 0]!r}")
    if not np.array_equal(K[2], [0.0, 0.0, 1.0]):
        raise bad(f"camera K last row must be [0, 0, 1], got {K[2].tolist()}")
    w, h = camera.width, camera.height
    if not (0 < w <= MAX_IMAGE_SIZE and 0 < h <= MAX_IMAGE_SIZE):
        raise bad(f"camera width and height must be in 1..{MAX_IMAGE_SIZE}, got {w}x{h}")
    if not (0 <= K[0, 2] <= w and 0 <= K[1, 2] <= h):
        raise bad(f"camera principal point ({K[0, 2]!r}, {K[1, 2]!r}) is outside the {w}x{h} image")
    R = camera.R
    with np.errstate(over="ignore", invalid="ignore"):
        err = float(np.abs(R @ R.T - np.eye(3)).max())
    if not err <= ROTATION_TOL:
        raise bad(f"camera R is not orthonormal (max |R R^T - I| = {err:.3g} > {ROTATION_TOL:g})")
    det = float(np.linalg.det(R))
    if abs(det - 1.0) > ROTATION_TOL:
        raise bad(f"camera R must be a rotation with det +1, got det {det:.6g}")
    if camera.dist.size not in DIST_LENGTHS:
        raise bad(f"camera dist must have one of {list(DIST_LENGTHS)} coefficients, got {camera.dist.size}")


# -- JSON I/O -------------------------------------------------------------------------------------
def _is_number(x: Any) -> bool:
    return isinstance(x, (int, float)) and not isinstance(x, bool)


def _number_array(value: Any, shape: tuple[int, ...] | None, key: str, src: str) -> NDArray[np.float64]:
    """Strictly parse a (nested) list of JSON numbers with the given shape (``None``: any 1-D)."""

    def check(v: Any, depth: int) -> None:
        if depth == 0:
            if not _is_number(v):
                raise InputError(src, f"camera {key} must contain only numbers, found {type(v).__name__}")
            return
        if not isinstance(v, list):
            raise InputError(src, f"camera {key} must be a nested list of shape {shape or '(k,)'}")
        for x in v:
            check(x, depth - 1)

    check(value, len(shape) if shape is not None else 1)
    try:
        arr = np.array(value, dtype=np.float64)
    except (ValueError, OverflowError) as exc:  # ragged lists, int too large
        raise InputError(src, f"camera {key} is not a numeric array: {exc}") from None
    if shape is not None and arr.shape != shape:
        raise InputError(src, f"camera {key} must have shape {shape}, got {arr.shape}")
    return arr


def _int_value(value: Any, key: str, src: str) -> int:
    try:
        ok = _is_number(value) and math.isfinite(value) and float(value).is_integer()
    except OverflowError:  # an integer beyond float range
        ok = False
    if ok:
        return int(value)
    raise InputError(src, f"camera {key} must be a positive integer, got {value!r}")


def _camera_from_dict(data: Any, src: str, name: str) -> PinholeCamera:
    if not isinstance(data, dict):
        raise InputError(src, f"camera file must hold a JSON object, got {type(data).__name__}")
    missing = [k for k in _CORE_KEYS if k not in data]
    if missing:
        raise InputError(src, f"camera file is missing key(s) {', '.join(missing)}")
    K = _number_array(data["K"], (3, 3), "K", src)
    dist = _number_array(data["dist"], None, "dist", src)
    R = _number_array(data["R"], (3, 3), "R", src)
    t = _number_array(data["t"], (3,), "t", src)
    width = _int_value(data["width"], "width", src)
    height = _int_value(data["height"], "height", src)
    extras = {k: v for k, v in data.items() if k not in _CORE_KEYS}
    cam = PinholeCamera(K, dist, R, t, width, height, name=name, extras=extras, source=src)
    validate(cam, src)
    return cam


def read_camera(path: str | PathLike[str], name: str = "anchor_cam") -> PinholeCamera:
    """Read and validate a ``camera.json``; every problem is an :class:`InputError` naming the file."""
    from anchorhoi_sim.errors import MAX_JSON_BYTES, parse_json_text, read_bytes_file

    src = str(path)
    data = parse_json_text(read_bytes_file(path, "camera", MAX_JSON_BYTES), src, "camera")
    return _camera_from_dict(data, src, name)


def camera_to_dict(camera: PinholeCamera) -> dict[str, Any]:
    """The JSON-ready dict of a camera (core keys first, then ``extras``)."""
    d: dict[str, Any] = {
        "K": camera.K.tolist(),
        "dist": camera.dist.tolist(),
        "R": camera.R.tolist(),
        "t": camera.t.tolist(),
        "width": int(camera.width),
        "height": int(camera.height),
    }
    for k, v in camera.extras.items():
        if k not in d:
            d[k] = v
    return d


def write_camera(camera: PinholeCamera, path: str | PathLike[str]) -> None:
    """Validate and write ``camera`` as JSON (``repr``-precision floats: exact round trip)."""
    validate(camera, path)
    text = json.dumps(camera_to_dict(camera), indent=1, allow_nan=False)
    Path(path).write_text(text + "\n", encoding="utf-8")


# -- MuJoCo ---------------------------------------------------------------------------------------
def mujoco_camera_params(camera: PinholeCamera) -> dict[str, Any]:
    """MuJoCo ``<camera>`` attributes reproducing ``camera`` (without distortion).

    Returns a dict with:
        ``pos`` ``(3,)`` camera centre, metres; ``quat`` ``(4,)`` w,x,y,z camera-to-world rotation
        (``R.T @ diag(1, -1, -1)``); ``resolution`` ``(2,)`` ``[width, height]`` pixels;
        ``sensorsize`` ``(2,)`` metres (nominal :data:`PIXEL_PITCH` per pixel); ``focalpixel``
        ``(2,)`` ``[fx, fy]`` pixels; ``principalpixel`` ``(2,)`` pixels (see module docstring);
        ``fovy`` degrees (informative: MuJoCo ignores it once ``sensorsize`` is set).

    Raises :class:`InputError` if ``K`` has skew, which MuJoCo cannot represent.
    """
    K = camera.K
    if abs(K[0, 1]) > 1e-9 * K[0, 0]:
        raise InputError(camera.source or f"<camera {camera.name}>",
                         f"camera K has skew {K[0, 1]!r}; MuJoCo cameras cannot represent skew")
    R_c2w = camera.R.T @ np.diag([1.0, -1.0, -1.0])
    w, h = camera.width, camera.height
    return {
        "pos": camera.center,
        "quat": mat_to_quat(R_c2w),
        "resolution": np.array([w, h], dtype=np.int64),
        "sensorsize": np.array([w, h], dtype=np.float64) * PIXEL_PITCH,
        "focalpixel": np.array([K[0, 0], K[1, 1]]),
        "principalpixel": np.array([w / 2.0 - 0.5 - K[0, 2], h / 2.0 - 0.5 - K[1, 2]]),
        "fovy": float(np.degrees(2.0 * np.arctan2(h / 2.0, K[1, 1]))),
    }


def add_mujoco_camera(spec: Any, camera: PinholeCamera, name: str | None = None) -> Any:
    """Add ``camera`` to ``spec.worldbody`` as a fixed calibrated camera; return the ``MjsCamera``.

    Also raises ``spec.visual.global_.offwidth/offheight`` to at least the image size so that
    ``mujoco.Renderer(model, height, width)`` can render it offscreen.
    """
    prm = mujoco_camera_params(camera)
    cam = spec.worldbody.add_camera()
    cam.name = name or camera.name
    cam.pos = prm["pos"].tolist()
    cam.quat = prm["quat"].tolist()
    cam.fovy = prm["fovy"]
    cam.resolution = prm["resolution"].tolist()
    cam.sensor_size = prm["sensorsize"].tolist()
    cam.focal_pixel = prm["focalpixel"].tolist()
    cam.principal_pixel = prm["principalpixel"].tolist()
    glob = spec.visual.global_
    glob.offwidth = max(int(glob.offwidth), camera.width)
    glob.offheight = max(int(glob.offheight), camera.height)
    return cam


def look_at_camera(eye: ArrayLike, target: ArrayLike, width: int = 1280, height: int = 720,
                   focal: float = 1000.0, name: str = "anchor_cam") -> PinholeCamera:
    """An undistorted camera at ``eye`` (m) looking at ``target`` (m), image x level with the Z-up
    floor, principal point at the image centre, square pixels of focal length ``focal`` (px)."""
    eye, target = np.asarray(eye, float), np.asarray(target, float)
    z = target - eye
    z /= np.linalg.norm(z)
    x = np.cross(z, [0.0, 0.0, 1.0])
    if np.linalg.norm(x) < 1e-9:
        raise ValueError("look_at_camera: the viewing direction is vertical; the image x axis is undefined")
    x /= np.linalg.norm(x)
    R = np.stack([x, np.cross(z, x), z])
    K = np.array([[focal, 0.0, (width - 1) / 2.0], [0.0, focal, (height - 1) / 2.0], [0.0, 0.0, 1.0]])
    return PinholeCamera(K, np.zeros(5), R, -R @ eye, int(width), int(height), name=name)
