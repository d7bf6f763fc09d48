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

Convex hulls lose the shape inside the outline: a chair's hull is nearly a box, and a chair turned a
quarter-turn about the vertical fits its mask's hull within the mask's ragged edge, 30-40 cm off. So
a second set of rows keeps the object's *surface* inside the mask itself (:func:`inside_terms`):
points sampled on the visual mesh (:func:`surface_points`), projected, pay their distance (px) to the
nearest mask pixel, read from the mask's distance transform (:class:`MaskDistance`), one-sided (inside
the mask they cost nothing, wherever they are) and Geman-McClure robust (a hand covering the object
hides part of its mask). Every surface point projects inside the object's true silhouette, hidden
ones included, so no visibility test is needed. Where the person stands in front of the object, the
mask has a hole the object is behind: the distance maps count the person's region as the object's
(:func:`with_person`, from the frame's keypoints), so a box held against the body is not pulled out
from behind it.

OpenCV is imported by the functions that use it: a track without masks never loads it.
"""

from __future__ import annotations

import os
import re
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, replace
from functools import cached_property
from pathlib import Path

import mujoco
import numpy as np
from numpy.typing import NDArray

from anchorhoi_sim.errors import InputError, check_input_file, read_bytes_file
from anchorhoi_sim.model.object import hull_vertices

#: Minimum mask area (px) for a frame to count as observed.
MIN_MASK_PIXELS = 30
_FRAME_NUMBER = re.compile(r"(\d+)(?!.*\d)")


#: px: the distance maps cover the mask's bounding box grown by this much (past it, they extrapolate).
DISTANCE_PAD = 48
#: px: a surface point this close to the mask costs nothing (the mask's edge is ragged by 0-2 px).
INSIDE_DEAD_ZONE = 1.0


@dataclass(frozen=True)
class MaskDistance:
    """Distance (px) from each pixel to the nearest mask pixel (0 on the mask), in the undistorted
    image, over a crop whose top-left pixel is ``origin`` ``(x, y)``: ``free`` ``(h, w)`` uint8 is 0 on
    the mask, 1 elsewhere; :attr:`values` its distance transform, computed on first use (so a map
    that :func:`with_person` replaces is never computed, and a pickle, e.g. to the tracker's worker
    process, carries a quarter of the bytes: the receiver computes the same values again)."""

    origin: tuple[int, int]
    free: NDArray[np.uint8]

    @cached_property
    def values(self) -> NDArray[np.float32]:
        """``(h, w)`` float32: the distance (px) of each pixel of the crop to the nearest mask pixel."""
        import cv2

        return cv2.distanceTransform(self.free, cv2.DIST_L2, cv2.DIST_MASK_PRECISE).astype(np.float32)

    def __reduce__(self):
        return MaskDistance, (self.origin, self.free)

    def sample(self, u: NDArray[np.float64]) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """Distance ``(N,)`` px at image points ``u`` ``(N, 2)`` px (bilinear) and its gradient
        ``(N, 2)``; past the crop, the value at its edge plus the distance to it."""
        h, w = self.values.shape
        local = np.asarray(u, float) - np.asarray(self.origin, float)
        clamped = np.clip(local, 0.0, [w - 1.000001, h - 1.000001])
        beyond = local - clamped
        extra = np.linalg.norm(beyond, axis=1)
        i = clamped.astype(int)
        f = clamped - i
        v = self.values
        v00, v01 = v[i[:, 1], i[:, 0]], v[i[:, 1], i[:, 0] + 1]
        v10, v11 = v[i[:, 1] + 1, i[:, 0]], v[i[:, 1] + 1, i[:, 0] + 1]
        fx, fy = f[:, 0], f[:, 1]
        top, bottom = v00 + fx * (v01 - v00), v10 + fx * (v11 - v10)
        d = top + fy * (bottom - top)
        grad = np.stack([(1 - fy) * (v01 - v00) + fy * (v11 - v10), bottom - top], axis=1)
        grad[beyond != 0] = 0.0                        # along a clamped axis the edge value is constant
        out = extra > 0
        grad[out] += beyond[out] / extra[out, None]
        return d + extra, grad


def mask_distance(mask: NDArray, undistort: tuple[NDArray, NDArray] | None = None) -> MaskDistance | None:
    """:class:`MaskDistance` of the nonzero pixels of ``mask`` ``(H, W)``, remapped first into the
    undistorted image by ``undistort`` (OpenCV ``initUndistortRectifyMap`` maps) when given; ``None``
    below :data:`MIN_MASK_PIXELS` pixels."""
    import cv2

    binary = (np.asarray(mask) > 0).astype(np.uint8)
    if undistort is not None:
        binary = cv2.remap(binary, undistort[0], undistort[1], cv2.INTER_NEAREST)
    if cv2.countNonZero(binary) < MIN_MASK_PIXELS:
        return None
    x, y, w, h = cv2.boundingRect(binary)
    H, W = binary.shape
    x0, y0 = max(x - DISTANCE_PAD, 0), max(y - DISTANCE_PAD, 0)
    x1, y1 = min(x + w + DISTANCE_PAD, W), min(y + h + DISTANCE_PAD, H)
    return MaskDistance((x0, y0), (binary[y0:y1, x0:x1] == 0).astype(np.uint8))


#: OpenPose keypoint pairs whose segments the person's body covers (limbs, shoulders, torso sides).
PERSON_SEGMENTS = (("neck", "rshoulder"), ("neck", "lshoulder"), ("rshoulder", "relbow"), ("relbow", "rwrist"),
                   ("lshoulder", "lelbow"), ("lelbow", "lwrist"), ("rshoulder", "rhip"), ("lshoulder", "lhip"),
                   ("rhip", "lhip"), ("rhip", "rknee"), ("rknee", "rankle"), ("lhip", "lknee"), ("lknee", "lankle"),
                   ("neck", "nose"))
#: m: half a limb's thickness, and the reach of a hand past its wrist keypoint.
LIMB_RADIUS, HAND_RADIUS = 0.07, 0.12
#: m: the neck-to-hips length that sets a frame's pixels per metre from its keypoints.
TORSO_LENGTH = 0.5
#: keypoints below this confidence are not drawn.
PERSON_MIN_CONF = 0.2


def person_region(xy: NDArray[np.float64], conf: NDArray[np.float64], names: list[str], origin: tuple[int, int],
                  shape: tuple[int, int]) -> NDArray[np.bool_] | None:
    """Pixels ``shape`` ``(h, w)`` (top-left at ``origin``) the person covers, from one frame's OpenPose
    keypoints ``xy`` ``(K, 2)`` px (undistorted image) with confidences ``(K,)``: thick segments along the
    limbs and torso, a disc at each wrist, the torso's quadrilateral, at the scale of the neck-to-hips
    length; ``None`` when the frame shows no torso."""
    import cv2

    at = {n: xy[i] - origin for i, n in enumerate(names) if conf[i] >= PERSON_MIN_CONF}
    hips = [at[n] for n in ("rhip", "lhip") if n in at]
    if "neck" not in at or not hips:
        return None
    ppm = float(np.linalg.norm(at["neck"] - np.mean(hips, axis=0))) / TORSO_LENGTH
    if ppm <= 0:
        return None
    canvas = np.zeros(shape, np.uint8)
    pt = lambda p: (int(round(p[0])), int(round(p[1])))                  # noqa: E731
    for a, b in PERSON_SEGMENTS:
        if a in at and b in at:
            cv2.line(canvas, pt(at[a]), pt(at[b]), 1, max(1, int(round(2 * LIMB_RADIUS * ppm))))
    for w in ("rwrist", "lwrist"):
        if w in at:
            cv2.circle(canvas, pt(at[w]), max(1, int(round(HAND_RADIUS * ppm))), 1, -1)
    quad = [at[n] for n in ("rshoulder", "lshoulder", "lhip", "rhip") if n in at]
    if len(quad) == 4:
        cv2.fillConvexPoly(canvas, np.round(cv2.convexHull(np.float32(quad))).astype(np.int32).reshape(-1, 2), 1)
    return canvas.astype(bool)


def with_person(masks: "ObjectMasks", kp_xy: NDArray[np.float64], kp_conf: NDArray[np.float64],
                names: list[str]) -> "ObjectMasks":
    """``masks`` whose distance maps count the person's region (:func:`person_region` of each frame's
    keypoints ``(T, K, 2)`` px in the undistorted image, ``(T, K)``) as the object's: the object may be
    behind the person there, so its surface is not pulled out of it. Outlines are unchanged."""
    if not masks.distances:
        return masks
    out = []
    for t, dist in enumerate(masks.distances):
        if dist is None or t >= len(kp_xy):
            out.append(dist)
            continue
        person = person_region(kp_xy[t], kp_conf[t], names, dist.origin, dist.free.shape)
        if person is None:
            out.append(dist)
            continue
        out.append(MaskDistance(dist.origin, ((dist.free > 0) & ~person).astype(np.uint8)))
    return replace(masks, distances=tuple(out))


@dataclass(frozen=True)
class ObjectMasks:
    """Per-frame object masks: convex outlines, and distance maps for the surface rows.

    Attributes:
        polygons: ``T`` entries, each the convex mask outline ``(K, 2)`` px in the undistorted
            (ideal pinhole) image, positive signed area, or ``None`` where the frame has no mask.
        source: where they came from (directory), for messages and logs.
        image_size: ``(width, height)`` px: outline vertices past it are not measured.
        distances: ``T`` :class:`MaskDistance` entries (``None`` where the frame has no mask), or empty
            when only the outlines are known (then there are no surface rows).
    """

    polygons: tuple[NDArray[np.float64] | None, ...]
    source: str = ""
    image_size: tuple[int, int] | None = None
    distances: tuple[MaskDistance | None, ...] = ()

    def frame(self, t: int) -> "ObjectMasks":
        """Frame ``t``'s masks alone, as a one-frame :class:`ObjectMasks`."""
        return self.select([t])

    def select(self, frames) -> "ObjectMasks":
        """The masks of ``frames`` (indices, in that order; a ``range`` for a slice)."""
        return ObjectMasks(tuple(self.polygons[i] for i in frames), self.source, self.image_size,
                           tuple(self.distances[i] for i in frames) if self.distances else ())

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
    import cv2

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
    import cv2

    try:
        cv2.utils.logging.setLogLevel(cv2.utils.logging.LOG_LEVEL_SILENT)
    except AttributeError:  # pragma: no cover - older OpenCV
        pass


def read_object_masks(directory: str | Path, frames: int, camera, first: int = 0) -> ObjectMasks:
    """Object masks from ``directory``: one 8-bit image per frame (PNG, nonzero = object), the frame
    index being the last number in the file name (``frame_000000000012_mask.png``) minus ``first`` (the
    keypoints' first frame number); frames without a file have no mask. Sizes must match the camera's.
    Only regular files are read. Errors are one-line :class:`InputError`."""
    import cv2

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

    undistort = None
    if np.any(np.asarray(camera.dist) != 0):
        undistort = cv2.initUndistortRectifyMap(np.asarray(camera.K, float), np.asarray(camera.dist, float), None,
                                                np.asarray(camera.K, float), (int(camera.width), int(camera.height)),
                                                cv2.CV_32FC1)

    def outline_of(path: Path) -> tuple[NDArray[np.float64] | None, MaskDistance | None]:
        data = read_bytes_file(path, "mask")
        _quiet_opencv()
        image = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_GRAYSCALE) if data else None
        if image is None:
            raise InputError(path, "is not a readable image")
        if image.shape != (camera.height, camera.width):
            raise InputError(path, f"mask is {image.shape[1]}x{image.shape[0]}, the camera is "
                                   f"{camera.width}x{camera.height}")
        return mask_outline(image, camera), mask_distance(image, undistort)

    polygons: list[NDArray[np.float64] | None] = [None] * frames
    distances: list[MaskDistance | None] = [None] * frames
    # PNG decoding dominates and OpenCV releases the GIL: one thread per core (errors in file order)
    with ThreadPoolExecutor(max_workers=os.cpu_count() or 1) as pool:
        for path, (poly, dist) in zip(frame_of, pool.map(outline_of, frame_of)):
            polygons[frame_of[path]], distances[frame_of[path]] = poly, dist
    return ObjectMasks(tuple(polygons), str(root), (int(camera.width), int(camera.height)), tuple(distances))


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


def surface_points(model: mujoco.MjModel, body: int, count: int = 256) -> NDArray[np.float64]:
    """``(count, 3)`` m (body frame) points spread over the object's visual mesh (geom ``object_visual``;
    the vertices of its collision hulls without one): farthest-point samples of the mesh's vertices and
    of points drawn on its faces by area (a fixed seed: the same model gives the same points)."""
    from anchorhoi_sim.model.object import hull_vertices
    from anchorhoi_sim.physics.surfaces import mesh_geom_piece

    gid = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_GEOM, "object_visual")
    if gid >= 0 and model.geom_bodyid[gid] == body and model.geom_type[gid] == mujoco.mjtGeom.mjGEOM_MESH:
        piece = mesh_geom_piece(model, gid)
        verts = piece.vertices
        tri = verts[piece.faces]                                                  # (F, 3, 3)
        area = 0.5 * np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), axis=1)
        rng = np.random.default_rng(0)
        pick = rng.choice(len(tri), 8 * count, p=area / area.sum())
        w = rng.dirichlet(np.ones(3), 8 * count)
        verts = np.concatenate([verts, np.einsum("nk,nkc->nc", w, tri[pick])])
    else:
        verts = hull_vertices(model, body).astype(np.float64)
    if len(verts) <= count:
        return verts
    x, y, z = (np.ascontiguousarray(verts[:, k]) for k in range(3))

    def distance(p: NDArray[np.float64]) -> NDArray[np.float64]:
        """``np.linalg.norm(verts - p, axis=1)``, the same sums in the same order, on the columns."""
        dx, dy, dz = x - p[0], y - p[1], z - p[2]
        return np.sqrt(dx * dx + dy * dy + dz * dz)

    chosen = [int(np.argmax(distance(verts.mean(axis=0))))]
    gap = distance(verts[chosen[0]])
    for _ in range(count - 1):
        chosen.append(int(np.argmax(gap)))
        gap = np.minimum(gap, distance(verts[chosen[-1]]))
    return verts[chosen]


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


def _project(points: NDArray[np.float64], body_pos: NDArray[np.float64], body_mat: NDArray[np.float64],
             K: NDArray[np.float64], R: NDArray[np.float64], t: NDArray[np.float64]):
    """World ``(T, N, 3)``, camera ``(T, N, 3)`` points, depth ``(T, N)`` (1 behind the camera), pixels
    ``(T, N, 2)`` and in-front mask ``(T, N)`` of body-frame ``points`` at body poses ``(T, 3)``, ``(T, 9)``."""
    T = len(body_pos)
    xw = body_pos[:, None] + np.einsum("tij,nj->tni", body_mat.reshape(T, 3, 3), points)
    xc = xw @ R.T + t
    front = xc[..., 2] > 1e-3
    z = np.where(front, xc[..., 2], 1.0)
    u = (xc[..., :2] / z[..., None]) @ K[:2, :2].T + K[:2, 2]
    return xw, xc, z, u, front


def _robust_rows(d: NDArray[np.float64], grad: NDArray[np.float64], xw, xc, z, body_pos, K, R, scale: float,
                 sigma: float, jac: bool):
    """Geman-McClure square-root rows ``r = scale sigma d / sqrt(d^2 + sigma^2)`` of pixel distances
    ``d`` ``(T, M)`` with image gradients ``grad`` ``(T, M, 2)``, and their world and rotational factors
    ``(T, M, 3)`` through the pinhole projection (``None`` without ``jac``)."""
    s2 = sigma * sigma
    denom = d * d + s2
    r = scale * sigma * d / np.sqrt(denom)                             # GMoF-sqrt: r^2 = s^2 rho_GM(d)
    if not jac:
        return r, None, None
    dr_dd = scale * sigma * s2 / denom ** 1.5
    x, y = xc[..., 0], xc[..., 1]
    gx, gy = grad[..., 0], grad[..., 1]
    g_cam = np.stack([gx * K[0, 0] / z, (gx * K[0, 1] + gy * K[1, 1]) / z,
                      -(gx * (K[0, 0] * x + K[0, 1] * y) + gy * K[1, 1] * y) / (z * z)], axis=-1)
    g_world = (dr_dd[..., None] * g_cam) @ R
    return r, g_world, cross(xw - body_pos[:, None], g_world)


def cross(a: NDArray[np.float64], b: NDArray[np.float64]) -> NDArray[np.float64]:
    """``np.cross(a, b)`` of 3-vectors along the last axis (broadcast): the same products and
    differences, without ``np.cross``'s axis handling, which costs more than the arithmetic on the
    one-frame arrays of the per-frame mask fits."""
    a0, a1, a2 = a[..., 0], a[..., 1], a[..., 2]
    b0, b1, b2 = b[..., 0], b[..., 1], b[..., 2]
    return np.stack([a1 * b2 - a2 * b1, a2 * b0 - a0 * b2, a0 * b1 - a1 * b0], axis=-1)


def _in_image(u: NDArray[np.float64], image_size: tuple[int, int] | None) -> NDArray[np.bool_]:
    """``u.shape[:-1]`` whether pixels ``u`` (..., 2) lie inside an image of ``image_size`` ``(width,
    height)`` (edges included; all, when the size is unknown)."""
    if image_size is None:
        return np.ones(u.shape[:-1], bool)
    W, H = image_size
    return (u[..., 0] >= 0) & (u[..., 0] <= W) & (u[..., 1] >= 0) & (u[..., 1] <= H)


def _gather(idx: list[NDArray[np.int_]], *arrays):
    """``arrays`` ``(T, N, ...)`` gathered at each frame's ``idx`` into ``(T, M, ...)`` (``M`` the longest;
    padding repeats point 0, never read)."""
    T = len(idx)
    M = max((len(i) for i in idx), default=0)
    sel = np.zeros((T, max(M, 1)), dtype=int)
    for f, i in enumerate(idx):
        sel[f, :len(i)] = i
    rows_t = np.arange(T)[:, None]
    return [a[rows_t, sel] for a in arrays]


def outline_terms(points: NDArray[np.float64], masks: ObjectMasks, body_pos: NDArray[np.float64],
                  body_mat: NDArray[np.float64], K: NDArray[np.float64], R: NDArray[np.float64],
                  t: NDArray[np.float64], scale: float, sigma: float, jac: bool) -> OutlineTerms:
    """:class:`OutlineTerms` of the object ``points`` ``(N, 3)`` (body frame) at body poses ``(T, 3)``,
    ``(T, 9)``, against ``masks``; ``K, R, t``: pinhole camera (world -> camera);
    ``scale = sqrt(lambda_mask)``; ``sigma`` px. Only the outline vertices are measured."""
    import cv2

    T = len(body_pos)
    xw, xc, z, u, front = _project(points, body_pos, body_mat, K, R, t)
    idx: list[NDArray[np.int_]] = []
    for f in range(T):
        keep = np.flatnonzero(front[f])
        if masks.polygons[f] is None or len(keep) < 3:
            idx.append(np.zeros(0, dtype=int))
            continue
        hull = keep[cv2.convexHull(u[f, keep].astype(np.float32), returnPoints=False).reshape(-1)]
        idx.append(hull[_in_image(u[f, hull], masks.image_size)])   # past the edge the mask is cut off
    xw, xc, z, u = _gather(idx, xw, xc, z, u)
    d, grad = batched_sdf(masks.edges if len(masks.polygons) == T else polygon_edges(masks.polygons[:T]), u)
    return OutlineTerms(idx, *_robust_rows(d, grad, xw, xc, z, body_pos, K, R, scale, sigma, jac))


def inside_terms(points: NDArray[np.float64], masks: ObjectMasks, body_pos: NDArray[np.float64],
                 body_mat: NDArray[np.float64], K: NDArray[np.float64], R: NDArray[np.float64],
                 t: NDArray[np.float64], scale: float, sigma: float, jac: bool,
                 dead_zone: float = INSIDE_DEAD_ZONE) -> OutlineTerms:
    """Surface rows (module docstring) of the object's surface ``points`` ``(N, 3)`` (body frame) at body
    poses ``(T, 3)``, ``(T, 9)``: each point in front of the camera and inside the image pays its
    distance to frame t's mask beyond ``dead_zone`` px, robust with scale ``sigma`` px, times ``scale``.
    Frames without a distance map (or all frames, when ``masks`` has none) have no rows."""
    T = len(body_pos)
    xw, xc, z, u, front = _project(points, body_pos, body_mat, K, R, t)
    seen = front & _in_image(u, masks.image_size)
    maps = masks.distances[:T] if masks.distances else (None,) * T
    idx = [np.flatnonzero(seen[f]) if maps[f] is not None else np.zeros(0, dtype=int) for f in range(T)]
    xw, xc, z, u = _gather(idx, xw, xc, z, u)
    d, grad = np.zeros(u.shape[:2]), np.zeros(u.shape)
    for f, i in enumerate(idx):
        if len(i):
            d[f, :len(i)], grad[f, :len(i)] = maps[f].sample(u[f, :len(i)])
    grad[d <= dead_zone] = 0.0
    d = np.maximum(d - dead_zone, 0.0)
    return OutlineTerms(idx, *_robust_rows(d, grad, xw, xc, z, body_pos, K, R, scale, sigma, jac))


def positive_area(poly: NDArray[np.float64]) -> NDArray[np.float64]:
    """``poly`` ordered with positive signed (shoelace) area in its raw ``(x, y)`` coordinates, so that
    ``(e_y, -e_x)`` is the outward normal of every edge ``e``."""
    x, y = poly[:, 0], poly[:, 1]
    area = 0.5 * float((x * np.roll(y, -1) - np.roll(x, -1) * y).sum())
    return poly if area > 0 else poly[::-1].copy()
