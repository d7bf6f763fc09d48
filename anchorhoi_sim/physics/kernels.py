"""Warp kernels (CPU device) of the physics check: signed distance of points to a triangle mesh.

The sign comes from the mesh's generalised winding number (``wp.mesh_query_point_sign_winding_number``,
threshold 0.5), which is robust for open or badly oriented scanned meshes; the magnitude is the exact
distance to the closest surface point. Negative = inside.

A query is bounded by a distance per point: the BVH search skips every node farther than it, so a
bound near the answer costs a small fraction of an unbounded one, and a point with nothing within its
bound reports the bound and face -1. The unsigned query leaves out the winding number.
"""

from __future__ import annotations

import numpy as np
import warp as wp
from numpy.typing import NDArray

from anchorhoi_sim.warp_runtime import init_warp

#: Query radius, metres: farther points report this distance (and "outside").
MAX_QUERY_DISTANCE = 100.0


@wp.kernel
def signed_distance(mesh: wp.uint64, points: wp.array(dtype=wp.vec3), max_dist: wp.array(dtype=float),
                    dist: wp.array(dtype=float), closest: wp.array(dtype=wp.vec3), face: wp.array(dtype=int)):
    i = wp.tid()
    p = points[i]
    q = wp.mesh_query_point_sign_winding_number(mesh, p, max_dist[i], 2.0, 0.5)
    if q.result:
        c = wp.mesh_eval_position(mesh, q.face, q.u, q.v)
        dist[i] = q.sign * wp.length(p - c)
        closest[i] = c
        face[i] = q.face
    else:
        dist[i] = max_dist[i]
        closest[i] = p
        face[i] = -1


@wp.kernel
def unsigned_distance(mesh: wp.uint64, points: wp.array(dtype=wp.vec3), max_dist: wp.array(dtype=float),
                      dist: wp.array(dtype=float), closest: wp.array(dtype=wp.vec3), face: wp.array(dtype=int)):
    i = wp.tid()
    p = points[i]
    q = wp.mesh_query_point_no_sign(mesh, p, max_dist[i])
    if q.result:
        c = wp.mesh_eval_position(mesh, q.face, q.u, q.v)
        dist[i] = wp.length(p - c)
        closest[i] = c
        face[i] = q.face
    else:
        dist[i] = max_dist[i]
        closest[i] = p
        face[i] = -1


class MeshDistance:
    """Signed distances to one triangle mesh ``(V, 3)`` / ``(F, 3)`` (metres, the mesh's own frame)."""

    def __init__(self, vertices: NDArray[np.float64], faces: NDArray[np.int_]) -> None:
        init_warp()
        self.vertices = np.asarray(vertices, dtype=np.float64)
        self.faces = np.asarray(faces, dtype=np.int64)
        tri = self.vertices[self.faces]
        n = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
        self.face_normals = n / np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-18)
        #: the mesh's axis-aligned bounds ``(3,)``, ``(3,)`` m. A point outside them is outside the
        #: convex hull, where the winding number stays below 0.5: it is outside the mesh.
        self.box: tuple[NDArray[np.float64], NDArray[np.float64]] = (self.vertices.min(axis=0),
                                                                     self.vertices.max(axis=0))
        self._mesh = wp.Mesh(points=wp.array(self.vertices.astype(np.float32), dtype=wp.vec3, device="cpu"),
                             indices=wp.array(self.faces.astype(np.int32).reshape(-1), dtype=int, device="cpu"),
                             support_winding_number=True)

    def query(self, points: NDArray[np.float64], max_dist: float | NDArray[np.float64] = MAX_QUERY_DISTANCE,
              signed: bool = True) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.int_]]:
        """Signed distance ``(N,)`` m (negative inside; ``signed=False``: unsigned), closest surface point
        ``(N, 3)`` and its face ``(N,)``, searching within ``max_dist`` m (scalar or ``(N,)``) of each
        point: a point with no surface that close reports ``max_dist``, itself and face -1."""
        pts = np.ascontiguousarray(np.asarray(points, dtype=np.float32).reshape(-1, 3))
        n = len(pts)
        if n == 0:
            return np.zeros(0), np.zeros((0, 3)), np.zeros(0, np.int64)
        bound = np.ascontiguousarray(np.broadcast_to(np.asarray(max_dist, dtype=np.float32), (n,)))
        p = wp.array(pts, dtype=wp.vec3, device="cpu")
        r = wp.array(bound, dtype=float, device="cpu")
        d = wp.zeros(n, dtype=float, device="cpu")
        c = wp.zeros(n, dtype=wp.vec3, device="cpu")
        f = wp.zeros(n, dtype=int, device="cpu")
        wp.launch(signed_distance if signed else unsigned_distance, dim=n, inputs=[self._mesh.id, p, r],
                  outputs=[d, c, f], device="cpu")
        return d.numpy().astype(np.float64), c.numpy().astype(np.float64), f.numpy().astype(np.int64)
