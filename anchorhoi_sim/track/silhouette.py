"""Object silhouette term: the object's projected outline on the object mask of each frame.

A per-frame object mask (e.g. Grounded-SAM's, the seed's frame term) is reduced to the convex hull of
its pixels, undistorted once into the ideal pinhole image the model projects into. The model side is
the object's own convex hull (the vertices of its collision hulls' hull, object frame): projected, the
vertices on the hull of that projection are its outline. Each outline vertex ``u_i`` (px) gives one
residual, its signed distance to the mask polygon (negative inside), robust Geman-McClure::

    r_i = sqrt(lambda_mask) * GMoF-sqrt(sdf(u_i), sigma),   d r_i / d dq = psi'(sdf) grad sdf . du/dx . J_i

with ``J_i = jacp - [x_i - x_body]_x jacr`` from ``mj_jacBody`` of the object. The outline on the mask boundary fixes
the object's image position and its apparent size, hence its depth; both directions are constrained
(a too-small object has outline vertices inside the mask, pushed out; a too-large one, outside).
Convex hulls on both sides keep the comparison consistent for non-convex objects and make a hand
occluding part of the object move the mask outline only where the hand crosses it. Outline vertices
that project past the image's edge are not measured: there the mask is cut off by the frame.
"""

from __future__ import annotations

import os
import re
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from functools import cached_property
from pathlib import Path

import cv2
import mujoco
import numpy as np
from numpy.typing import NDArray

from anchorhoi_sim.errors import InputError, check_input_file, read_bytes_file
from anchorhoi_sim.model.object import hull_vertices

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
    image_size: tuple[int, int] | None = None      # (width, height) px: outline vertices outside are unseen

    @property
    def observed(self) -> NDArray[np.bool_]:
        """``(T,)`` frames with a mask outline."""
        return np.array([p is not None for p in self.polygons], dtype=bool)

    @cached_property
    def edges(self) -> PolygonEdges:
        """The outlines' edges, all frames at once (:func:`polygon_edges`)."""
        return polygon_edges(self.polygons)


@dataclass(frozen=True)
class PolygonEdges:
    """Edges of ``T`` convex polygons, padded to ``K`` edges by repeating each polygon's first edge
    (a repeated edge changes neither the largest edge distance nor the nearest edge).

    Attributes: start ``(T, K, 2)`` px; vec ``(T, K, 2)`` edge vectors; normal ``(T, K, 2)`` unit
    outward normals; length2 ``(T, K)`` squared lengths (1 on frames without a polygon).
    """

    start: NDArray[np.float64]
    vec: NDArray[np.float64]
    normal: NDArray[np.float64]
    length2: NDArray[np.float64]


def polygon_edges(polygons) -> PolygonEdges:
    """:class:`PolygonEdges` of convex polygons (positive signed area) or ``None`` entries."""
    T = len(polygons)
    K = max((len(p) for p in polygons if p is not None), default=3)
    start, vec = np.zeros((T, K, 2)), np.zeros((T, K, 2))
    vec[:, :, 0] = 1.0
    for t, poly in enumerate(polygons):
        if poly is None:
            continue
        e = np.roll(poly, -1, axis=0) - poly
        pad = K - len(poly)
        start[t] = np.concatenate([poly, np.repeat(poly[:1], pad, axis=0)])
        vec[t] = np.concatenate([e, np.repeat(e[:1], pad, axis=0)])
    normal = np.stack([vec[..., 1], -vec[..., 0]], axis=-1)
    normal /= np.linalg.norm(normal, axis=-1, keepdims=True)
    return PolygonEdges(start, vec, normal, (vec * vec).sum(axis=-1))


def mask_outline(mask: NDArray, camera=None) -> NDArray[np.float64] | None:
    """Convex outline ``(K, 2)`` px (positive signed area) of the nonzero pixels of
    ``mask`` ``(H, W)``, undistorted with ``camera`` (OpenCV pinhole with ``K``, ``dist``) when given;
    ``None`` below :data:`MIN_MASK_PIXELS` pixels."""
    mask = np.asarray(mask)
    binary = mask if mask.dtype == np.uint8 else (mask > 0).astype(np.uint8)   # OpenCV: nonzero = 1
    if cv2.countNonZero(binary) < MIN_MASK_PIXELS:
        return None
    x, y, w, h = cv2.boundingRect(binary)                # trace the contours in the mask's box only
    contours, _ = cv2.findContours(np.ascontiguousarray(binary[y:y + h, x:x + w]), cv2.RETR_EXTERNAL,
                                   cv2.CHAIN_APPROX_SIMPLE, offset=(x, y))
    hull = cv2.convexHull(np.concatenate(contours)).reshape(-1, 2).astype(np.float64)
    # the outline runs through pixel centres, half a pixel inside the mask's edge: move it out
    hull = hull + 0.5 * np.sign(hull - hull.mean(axis=0))
    if camera is not None and np.any(np.asarray(camera.dist) != 0):
        hull = cv2.undistortPoints(hull.reshape(-1, 1, 2), camera.K, np.asarray(camera.dist, float),
                                   P=camera.K).reshape(-1, 2)
        hull = cv2.convexHull(hull.astype(np.float32)).reshape(-1, 2).astype(np.float64)
    return positive_area(hull)


def _quiet_opencv() -> None:
    """OpenCV's own log lines (e.g. a corrupt PNG's header) go to stderr beside our one-line error: off."""
    try:
        cv2.utils.logging.setLogLevel(cv2.utils.logging.LOG_LEVEL_SILENT)
    except AttributeError:  # pragma: no cover - older OpenCV
        pass


def read_object_masks(directory: str | Path, frames: int, camera, first: int = 0) -> ObjectMasks:
    """Object masks from ``directory``: one 8-bit image per frame (PNG, nonzero = object), the frame
    index being the last number in the file name (``frame_000000000012_mask.png``) minus ``first`` (the
    keypoints' first frame number); frames without a file have no mask. Sizes must match the camera's.
    Only regular files are read. Errors are one-line :class:`InputError`."""
    root = Path(directory)
    if not root.is_dir():
        raise InputError(root, "is not a directory of object masks")
    files = sorted(p for p in root.iterdir() if p.suffix.lower() == ".png")
    if not files:
        raise InputError(root, "holds no .png object masks")
    frame_of = {}
    for path in files:
        m = _FRAME_NUMBER.search(path.stem)
        if m is None:
            raise InputError(path, "mask file name has no frame number")
        if 0 <= int(m.group(1)) - first < frames:
            frame_of[path] = int(m.group(1)) - first
            check_input_file(path, "mask")

    def outline_of(path: Path) -> NDArray[np.float64] | None:
        data = read_bytes_file(path, "mask")
        _quiet_opencv()
        image = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_GRAYSCALE) if data else None
        if image is None:
            raise InputError(path, "is not a readable image")
        if image.shape != (camera.height, camera.width):
            raise InputError(path, f"mask is {image.shape[1]}x{image.shape[0]}, the camera is "
                                   f"{camera.width}x{camera.height}")
        return mask_outline(image, camera)

    polygons: list[NDArray[np.float64] | None] = [None] * frames
    # PNG decoding dominates and OpenCV releases the GIL: one thread per core (errors in file order)
    with ThreadPoolExecutor(max_workers=os.cpu_count() or 1) as pool:
        for path, poly in zip(frame_of, pool.map(outline_of, frame_of)):
            polygons[frame_of[path]] = poly
    return ObjectMasks(tuple(polygons), str(root), (int(camera.width), int(camera.height)))


def batched_sdf(edges: PolygonEdges, pts: NDArray[np.float64]) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Signed distance ``(T, N)`` px of points ``(T, N, 2)`` to frame t's polygon, and its gradient
    ``(T, N, 2)``: inside, the largest edge-line distance (its edge's normal); outside, the distance to
    the nearest point of the boundary."""
    rel = pts[:, :, None, :] - edges.start[:, None]                              # (T, N, K, 2)
    side = np.einsum("tnkc,tkc->tnk", rel, edges.normal)
    inside = (side <= 0).all(axis=2)
    k_in = side.argmax(axis=2)
    s = np.clip(np.einsum("tnkc,tkc->tnk", rel, edges.vec) / edges.length2[:, None], 0.0, 1.0)
    gap = rel - s[..., None] * edges.vec[:, None]                                 # point - nearest
    dist = np.linalg.norm(gap, axis=3)
    k_out = dist.argmin(axis=2)
    tt, nn = np.indices(k_in.shape)
    d = np.where(inside, side[tt, nn, k_in], dist[tt, nn, k_out])
    g_out = gap[tt, nn, k_out] / np.maximum(dist[tt, nn, k_out], 1e-12)[..., None]
    grad = np.where(inside[..., None], edges.normal[tt, k_in], g_out)
    return d, grad


def convex_points(model: mujoco.MjModel, body: int) -> NDArray[np.float64]:
    """Vertices ``(N, 3)`` m (body frame) of the convex hull of the object's collision hulls."""
    from scipy.spatial import ConvexHull

    pts = hull_vertices(model, body).astype(np.float64)
    return pts[ConvexHull(pts).vertices] if len(pts) >= 4 else pts


@dataclass
class OutlineTerms:
    """Silhouette rows of every frame (module docstring), vectorised over frames.

    Attributes: idx per frame the outline vertices (indices into the object points; empty where the
    frame has no mask); r ``(T, M)`` the residuals of frame t's outline vertices in its first
    ``len(idx[t])`` columns (``M`` the longest outline; the rest is padding); g_world ``(T, M, 3)``
    ``d r / d x`` (world) and g_rot ``(T, M, 3)`` ``(x - x_body) x g_world``, the factor of the
    body's rotational Jacobian (both ``None`` without Jacobians).
    """

    idx: list[NDArray[np.int_]]
    r: NDArray[np.float64]
    g_world: NDArray[np.float64] | None
    g_rot: NDArray[np.float64] | None

    def rows(self, model: mujoco.MjModel, data: mujoco.MjData, body: int, t: int, jac: bool
             ) -> tuple[NDArray[np.float64], NDArray[np.float64] | None]:
        """Frame ``t``'s residuals ``(n,)`` and Jacobian ``(n, nv)`` (``data``: that frame's kinematics
        and ``mj_comPos``). A point's Jacobian is ``jacp - [x - x_body]_x jacr`` of the body."""
        n = len(self.idx[t])
        if not jac:
            return self.r[t, :n], None
        jacp, jacr = np.zeros((3, model.nv)), np.zeros((3, model.nv))
        mujoco.mj_jacBody(model, data, jacp, jacr, body)
        return self.r[t, :n], self.g_world[t, :n] @ jacp + self.g_rot[t, :n] @ jacr


def outline_terms(points: NDArray[np.float64], masks: ObjectMasks, body_pos: NDArray[np.float64],
                  body_mat: NDArray[np.float64], K: NDArray[np.float64], R: NDArray[np.float64],
                  t: NDArray[np.float64], scale: float, sigma: float, jac: bool) -> OutlineTerms:
    """:class:`OutlineTerms` of the object ``points`` ``(N, 3)`` (body frame) at body poses ``(T, 3)``,
    ``(T, 9)``, against ``masks``; ``K, R, t``: pinhole camera (world -> camera);
    ``scale = sqrt(lambda_mask)``; ``sigma`` px. Only the outline vertices are measured."""
    T = len(body_pos)
    xw = body_pos[:, None] + np.einsum("tij,nj->tni", body_mat.reshape(T, 3, 3), points)
    xc = xw @ R.T + t
    front = xc[..., 2] > 1e-3
    z = np.where(front, xc[..., 2], 1.0)
    u = (xc[..., :2] / z[..., None]) @ K[:2, :2].T + K[:2, 2]
    idx: list[NDArray[np.int_]] = []
    for f in range(T):
        keep = np.flatnonzero(front[f])
        if masks.polygons[f] is None or len(keep) < 3:
            idx.append(np.zeros(0, dtype=int))
            continue
        hull = keep[cv2.convexHull(u[f, keep].astype(np.float32), returnPoints=False).reshape(-1)]
        if masks.image_size is not None:     # past the image's edge the mask is cut off: not measured
            W, H = masks.image_size
            seen = (u[f, hull, 0] >= 0) & (u[f, hull, 0] <= W) & (u[f, hull, 1] >= 0) & (u[f, hull, 1] <= H)
            hull = hull[seen]
        idx.append(hull)
    M = max((len(i) for i in idx), default=0)
    sel = np.zeros((T, max(M, 1)), dtype=int)              # padding repeats point 0, never read
    for f, i in enumerate(idx):
        sel[f, :len(i)] = i
    rows_t = np.arange(T)[:, None]
    xw, xc, z, u = xw[rows_t, sel], xc[rows_t, sel], z[rows_t, sel], u[rows_t, sel]
    d, grad = batched_sdf(masks.edges if len(masks.polygons) == T else polygon_edges(masks.polygons[:T]), u)
    s2 = sigma * sigma
    denom = d * d + s2
    r = scale * sigma * d / np.sqrt(denom)                             # GMoF-sqrt: r^2 = s^2 rho_GM(d)
    g_world = g_rot = None
    if jac:
        dr_dd = scale * sigma * s2 / denom ** 1.5
        x, y = xc[..., 0], xc[..., 1]
        gx, gy = grad[..., 0], grad[..., 1]
        g_cam = np.stack([gx * K[0, 0] / z, (gx * K[0, 1] + gy * K[1, 1]) / z,
                          -(gx * (K[0, 0] * x + K[0, 1] * y) + gy * K[1, 1] * y) / (z * z)], axis=-1)
        g_world = (dr_dd[..., None] * g_cam) @ R
        g_rot = np.cross(xw - body_pos[:, None], g_world)
    return OutlineTerms(idx, r, g_world, g_rot)


def positive_area(poly: NDArray[np.float64]) -> NDArray[np.float64]:
    """``poly`` ordered with positive signed (shoelace) area in its raw ``(x, y)`` coordinates, so that
    ``(e_y, -e_x)`` is the outward normal of every edge ``e``."""
    x, y = poly[:, 0], poly[:, 1]
    area = 0.5 * float((x * np.roll(y, -1) - np.roll(x, -1) * y).sum())
    return poly if area > 0 else poly[::-1].copy()
