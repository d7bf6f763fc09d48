"""Conservative broad phase of the penetration pairs, for every frame of a sequence at once.

A pair contributes a nonzero penetration row only where its geoms are closer than its margin, so a
pair is handed to the narrow phase (``mj_geomDistance``) unless it is certainly farther apart than
``margin + BROADPHASE_SLACK``:

1. bounding spheres (``geom_rbound`` about the geom origins; a plane against a geom: the height of
   the geom origin above the plane minus the geom's radius);
2. for the pairs the spheres keep, the geoms' oriented bounding boxes (``geom_aabb``, in the geom
   frame): the largest separation of two boxes along their 15 separating axes (unit axes: each
   separation is a lower bound on the distance); a plane against a box: the height of its lowest
   corner. Boxes are grown by :data:`BOX_TOL` (mesh vertices are single precision).

Planes are the floor: horizontal with normal +z. Geoms of other types than the primitives and meshes
(whose boxes hold the convex hull that ``mj_geomDistance`` uses) are kept by the second stage.
"""

from __future__ import annotations

import mujoco
import numpy as np
from numpy.typing import NDArray

#: Extra broad-phase slack (m) beyond the bounds; any pair farther apart contributes exactly 0.
BROADPHASE_SLACK = 0.01
#: m added to every box half-size (rounding of single-precision mesh vertices and of the bounds).
BOX_TOL = 1e-6
#: Geom types whose ``geom_aabb`` bounds the geom (sphere, capsule, ellipsoid, cylinder, box, mesh).
BOXED_TYPES = tuple(int(t) for t in (mujoco.mjtGeom.mjGEOM_SPHERE, mujoco.mjtGeom.mjGEOM_CAPSULE,
                                     mujoco.mjtGeom.mjGEOM_ELLIPSOID, mujoco.mjtGeom.mjGEOM_CYLINDER,
                                     mujoco.mjtGeom.mjGEOM_BOX, mujoco.mjtGeom.mjGEOM_MESH))
_NEXT, _PREV = np.array([1, 2, 0]), np.array([2, 0, 1])


def near_pairs(model: mujoco.MjModel, pairs: NDArray[np.int_], margin: NDArray[np.float64],
               geom_xpos: NDArray[np.float64], geom_xmat: NDArray[np.float64]) -> list[list[int]]:
    """Per frame, the ascending indices of the ``pairs`` ``(G, 2)`` that may be closer than
    ``margin + BROADPHASE_SLACK`` (m, ``(G,)``), from geom poses ``(T, ngeom, 3)`` and ``(T, ngeom, 9)``."""
    T = len(geom_xpos)
    if not len(pairs):
        return [[] for _ in range(T)]
    limit = margin + BROADPHASE_SLACK
    t, k = _sphere_candidates(model, pairs, limit, geom_xpos)
    keep = _boxes_near(model, pairs[k], limit[k], t, geom_xpos, geom_xmat)
    t, k = t[keep], k[keep]
    ends = np.cumsum(np.bincount(t, minlength=T))
    return [k[i:j].tolist() for i, j in zip(np.concatenate([[0], ends[:-1]]), ends, strict=True)]


def _sphere_candidates(model: mujoco.MjModel, pairs: NDArray[np.int_], limit: NDArray[np.float64],
                       geom_xpos: NDArray[np.float64]) -> tuple[NDArray[np.int_], NDArray[np.int_]]:
    """Frames and pair indices (sorted by frame, then pair) whose bounding spheres are closer than
    ``limit`` (a plane against a geom: the geom origin's height minus its radius)."""
    g1, g2 = pairs[:, 0], pairs[:, 1]
    plane1 = model.geom_type[g1] == int(mujoco.mjtGeom.mjGEOM_PLANE)
    dx = geom_xpos[:, g2] - geom_xpos[:, g1]                                     # (T, G, 3)
    rb1, rb2 = model.geom_rbound[g1], model.geom_rbound[g2]
    gap = np.where(plane1, dx[..., 2] - rb2, np.sqrt(np.einsum("tgi,tgi->tg", dx, dx)) - rb1 - rb2)
    return np.nonzero(gap < limit)


def _boxes_near(model: mujoco.MjModel, pairs: NDArray[np.int_], limit: NDArray[np.float64], t: NDArray[np.int_],
                geom_xpos: NDArray[np.float64], geom_xmat: NDArray[np.float64]) -> NDArray[np.bool_]:
    """``(n,)`` whether the geom boxes of ``pairs`` ``(n, 2)`` on frames ``t`` may be closer than
    ``limit``; pairs of other geom types are kept."""
    a, b = pairs[:, 0], pairs[:, 1]
    boxed = np.isin(model.geom_type, BOXED_TYPES)
    plane = model.geom_type == int(mujoco.mjtGeom.mjGEOM_PLANE)
    centre, axes = _box_frames(model, geom_xpos, geom_xmat)
    half = model.geom_aabb[:, 3:] + BOX_TOL
    keep = np.ones(len(pairs), bool)
    sel = np.flatnonzero(plane[a] & boxed[b])
    if len(sel):
        ts, bs = t[sel], b[sel]
        lowest = centre[ts, bs, 2] - np.einsum("ni,ni->n", np.abs(axes[ts, bs, 2, :]), half[bs])
        keep[sel] = lowest - geom_xpos[ts, a[sel], 2] < limit[sel]
    sel = np.flatnonzero(boxed[a] & boxed[b])
    if len(sel):
        ts, as_, bs = t[sel], a[sel], b[sel]
        keep[sel] = _box_box_near(centre[ts, as_], axes[ts, as_], half[as_], centre[ts, bs], axes[ts, bs],
                                  half[bs], limit[sel])
    return keep


def _box_frames(model: mujoco.MjModel, geom_xpos: NDArray[np.float64], geom_xmat: NDArray[np.float64]
                ) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """World centres ``(T, ngeom, 3)`` and axes ``(T, ngeom, 3, 3)`` (columns) of the geoms' boxes."""
    axes = geom_xmat.reshape(*geom_xmat.shape[:2], 3, 3)
    return geom_xpos + np.einsum("tgij,gj->tgi", axes, model.geom_aabb[:, :3]), axes


def _box_box_near(ca: NDArray[np.float64], Ra: NDArray[np.float64], a: NDArray[np.float64],
                  cb: NDArray[np.float64], Rb: NDArray[np.float64], b: NDArray[np.float64],
                  limit: NDArray[np.float64]) -> NDArray[np.bool_]:
    """``(n,)`` whether boxes (centres ``(n, 3)``, axes ``(n, 3, 3)``, half-sizes ``(n, 3)``) may be
    closer than ``limit`` ``(n,)``: no separating axis (face normals of either box, then, for the
    pairs those leave, cross products of edges) separates them by ``limit`` or more."""
    C = np.matmul(Ra.transpose(0, 2, 1), Rb)                 # C[i, j] = A_i . B_j
    absC = np.abs(C)
    d = np.einsum("nki,nk->ni", Ra, cb - ca)                  # centre offset in box-a coordinates
    gap = np.maximum((np.abs(d) - a - np.einsum("nij,nj->ni", absC, b)).max(axis=1),
                     (np.abs(np.einsum("ni,nij->nj", d, C)) - np.einsum("ni,nij->nj", a, absC) - b).max(axis=1))
    near = gap < limit
    idx = np.flatnonzero(near)
    C, absC, d, a, b = C[idx], absC[idx], d[idx], a[idx], b[idx]
    gap = np.full(len(idx), -np.inf)
    for i, i1, i2 in ((0, 1, 2), (1, 2, 0), (2, 0, 1)):    # axes A_i x B_j, j = 0..2 (in box-a coordinates)
        proj = np.abs(d[:, i2, None] * C[:, i1] - d[:, i1, None] * C[:, i2])
        ra = a[:, i1, None] * absC[:, i2] + a[:, i2, None] * absC[:, i1]
        rb = b[:, _NEXT] * absC[:, i, _PREV] + b[:, _PREV] * absC[:, i, _NEXT]
        norm = np.sqrt(C[:, i1] ** 2 + C[:, i2] ** 2)
        with np.errstate(divide="ignore", invalid="ignore"):
            gap = np.maximum(gap, np.where(norm > 1e-6, (proj - ra - rb) / norm, -np.inf).max(axis=1))
    near[idx] = gap < limit[idx]
    return near
