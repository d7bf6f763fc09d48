"""Object silhouette term: the object's projected outline on the object mask of each frame.

A per-frame object mask (e.g. Grounded-SAM's, the seed's frame term) is reduced to the convex hull of
its pixels, undistorted once into the ideal pinhole image the model projects into. The model side is
the object's own convex hull (the vertices of its collision hulls' hull, object frame): projected, the
vertices on the hull of that projection are its outline. Each outline vertex ``u_i`` (px) gives one
residual, its signed distance to the mask polygon (negative inside), robust Geman-McClure::

    r_i = sqrt(lambda_mask) * GMoF-sqrt(sdf(u_i), sigma),   d r_i / d dq = psi'(sdf) grad sdf . du/dx . J_i

with ``J_i`` = ``mj_jac`` of the object body at the vertex. The outline on the mask boundary fixes
the object's image position and its apparent size, hence its depth; both directions are constrained
(a too-small object has outline vertices inside the mask, pushed out; a too-large one, outside).
Convex hulls on both sides keep the comparison consistent for non-convex objects and make a hand
occluding part of the object move the mask outline only where the hand crosses it.
"""

from __future__ import annotations

import re
from dataclasses import dataclass
from pathlib import Path

import cv2
import mujoco
import numpy as np
from numpy.typing import NDArray

from anchorhoi_sim.errors import InputError

#: Minimum mask area (px) for a frame to count as observed.
MIN_MASK_PIXELS = 30
_FRAME_NUMBER = re.compile(r"(\d+)(?!.*\d)")


@dataclass(frozen=True)
class ObjectMasks:
    """Per-frame object mask outlines.

    Attributes:
        polygons: ``T`` entries, each the convex mask outline ``(K, 2)`` px in the undistorted
            (ideal pinhole) image, positive signed area, or ``None`` where the frame has no mask.
        source: where they came from (directory), for messages and logs.
    """

    polygons: tuple[NDArray[np.float64] | None, ...]
    source: str = ""

    @property
    def observed(self) -> NDArray[np.bool_]:
        """``(T,)`` frames with a mask outline."""
        return np.array([p is not None for p in self.polygons], dtype=bool)


def mask_outline(mask: NDArray, camera=None) -> NDArray[np.float64] | None:
    """Convex outline ``(K, 2)`` px (positive signed area) of the nonzero pixels of
    ``mask`` ``(H, W)``, undistorted with ``camera`` (OpenCV pinhole with ``K``, ``dist``) when given;
    ``None`` below :data:`MIN_MASK_PIXELS` pixels."""
    binary = (np.asarray(mask) > 0).astype(np.uint8)
    if cv2.countNonZero(binary) < MIN_MASK_PIXELS:
        return None
    contours, _ = cv2.findContours(binary, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_SIMPLE)
    hull = cv2.convexHull(np.concatenate(contours)).reshape(-1, 2).astype(np.float64)
    # the outline runs through pixel centres, half a pixel inside the mask's edge: move it out
    hull = hull + 0.5 * np.sign(hull - hull.mean(axis=0))
    if camera is not None and np.any(np.asarray(camera.dist) != 0):
        hull = cv2.undistortPoints(hull.reshape(-1, 1, 2), camera.K, np.asarray(camera.dist, float),
                                   P=camera.K).reshape(-1, 2)
        hull = cv2.convexHull(hull.astype(np.float32)).reshape(-1, 2).astype(np.float64)
    return _positive_area(hull)


def read_object_masks(directory: str | Path, frames: int, camera) -> ObjectMasks:
    """Object masks from ``directory``: one 8-bit image per frame (PNG, nonzero = object), the frame
    index being the last number in the file name (``frame_000000000012_mask.png``); frames without a
    file have no mask. Sizes must match the camera's. Errors are one-line :class:`InputError`."""
    root = Path(directory)
    if not root.is_dir():
        raise InputError(root, "is not a directory of object masks")
    files = sorted(p for p in root.iterdir() if p.suffix.lower() == ".png")
    if not files:
        raise InputError(root, "holds no .png object masks")
    polygons: list[NDArray[np.float64] | None] = [None] * frames
    for path in files:
        m = _FRAME_NUMBER.search(path.stem)
        if m is None:
            raise InputError(path, "mask file name has no frame number")
        t = int(m.group(1))
        if t >= frames:
            continue
        image = cv2.imread(str(path), cv2.IMREAD_GRAYSCALE)
        if image is None:
            raise InputError(path, "is not a readable image")
        if image.shape != (camera.height, camera.width):
            raise InputError(path, f"mask is {image.shape[1]}x{image.shape[0]}, the camera is "
                                   f"{camera.width}x{camera.height}")
        polygons[t] = mask_outline(image, camera)
    return ObjectMasks(tuple(polygons), str(root))


def convex_sdf(poly: NDArray[np.float64], pts: NDArray[np.float64]
               ) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Signed distance (px, negative inside) of ``pts`` ``(N, 2)`` to the convex polygon
    (positive signed area) ``poly`` ``(K, 2)`` and its gradient ``(N, 2)`` (exact; unit length)."""
    a = poly
    e = np.roll(poly, -1, axis=0) - a                                  # (K, 2) edges
    n = np.stack([e[:, 1], -e[:, 0]], axis=1)                          # outward (positive area)
    n = n / np.linalg.norm(n, axis=1, keepdims=True)
    rel = pts[:, None, :] - a[None]                                    # (N, K, 2)
    side = (rel * n[None]).sum(axis=2)                                 # (N, K) signed edge distances
    inside = (side <= 0).all(axis=1)
    k_in = side.argmax(axis=1)
    d = side[np.arange(len(pts)), k_in]
    grad = n[k_in].copy()
    s = np.clip((rel * e[None]).sum(axis=2) / (e * e).sum(axis=1)[None], 0.0, 1.0)
    closest = a[None] + s[..., None] * e[None]                         # (N, K, 2)
    gap = pts[:, None, :] - closest
    dist = np.linalg.norm(gap, axis=2)
    k_out = dist.argmin(axis=1)
    out = ~inside
    if out.any():
        rows = np.flatnonzero(out)
        d[rows] = dist[rows, k_out[rows]]
        g = gap[rows, k_out[rows]]
        grad[rows] = g / np.maximum(d[rows], 1e-12)[:, None]
    return d, grad


def convex_points(model: mujoco.MjModel, body: int) -> NDArray[np.float64]:
    """Vertices ``(N, 3)`` m (body frame) of the convex hull of the object's collision hulls."""
    from scipy.spatial import ConvexHull

    from anchorhoi_sim.track.labels import hull_vertices

    pts = hull_vertices(model, body).astype(np.float64)
    return pts[ConvexHull(pts).vertices] if len(pts) >= 4 else pts


def outline_rows(model: mujoco.MjModel, data: mujoco.MjData, body: int, points: NDArray[np.float64],
                 poly: NDArray[np.float64], K: NDArray[np.float64], R: NDArray[np.float64],
                 t: NDArray[np.float64], scale: float, sigma: float, jac: bool
                 ) -> tuple[NDArray[np.float64], NDArray[np.float64] | None]:
    """Silhouette residuals of one frame (module docstring): ``(n,)`` and ``(n, nv)`` (or None).

    ``points``: :func:`convex_points` of ``body``; ``data`` holds kinematics and ``mj_comPos`` of the
    frame; ``K, R, t``: pinhole camera (world -> camera); ``scale = sqrt(lambda_mask)``; ``sigma`` px.
    """
    Rb, pb = data.xmat[body].reshape(3, 3), data.xpos[body]
    xw = pb + points @ Rb.T                                            # (N, 3) world
    xc = xw @ R.T + t
    front = xc[:, 2] > 1e-3
    if front.sum() < 3:
        return np.zeros(0), (np.zeros((0, model.nv)) if jac else None)
    idx = np.flatnonzero(front)
    u = (xc[idx, :2] / xc[idx, 2:3]) @ K[:2, :2].T + K[:2, 2]
    hull = cv2.convexHull(u.astype(np.float32), returnPoints=False).reshape(-1)
    idx, u = idx[hull], u[hull]
    d, grad = convex_sdf(poly, u)
    s2 = sigma * sigma
    denom = d * d + s2
    r = scale * sigma * d / np.sqrt(denom)                             # GMoF-sqrt: r^2 = s^2 rho_GM(d)
    if not jac:
        return r, None
    dr_dd = scale * sigma * s2 / denom ** 1.5
    J = np.zeros((len(idx), model.nv))
    jp = np.zeros((3, model.nv))
    for row, i in enumerate(idx):
        x, y, z = xc[i]
        du_dxc = np.array([[K[0, 0] / z, K[0, 1] / z, -(K[0, 0] * x + K[0, 1] * y) / (z * z)],
                           [0.0, K[1, 1] / z, -K[1, 1] * y / (z * z)]])
        mujoco.mj_jac(model, data, jp, None, xw[i], body)
        J[row] = dr_dd[row] * (grad[row] @ du_dxc @ R @ jp)
    return r, J


def _positive_area(poly: NDArray[np.float64]) -> NDArray[np.float64]:
    """``poly`` ordered with positive signed (shoelace) area in its raw ``(x, y)`` coordinates, so that
    ``(e_y, -e_x)`` is the outward normal of every edge ``e``."""
    x, y = poly[:, 0], poly[:, 1]
    area = 0.5 * float((x * np.roll(y, -1) - np.roll(x, -1) * y).sum())
    return poly if area > 0 else poly[::-1].copy()
