"""Last-resort watertight surface for scans nothing else can close: a thickened, cavity-filled shell.

The unsigned distance ``d(p)`` to the input triangles is sampled on a grid; the solid is
``{p : d(p) <= t}`` (every sheet becomes a wall of thickness ``2 t``) plus every pocket of free space
that a ball of radius ``R`` (default 4 grid cells) cannot reach from outside (so a closed scan with
holes narrower than ``2 R`` comes out solid, while an open container stays open; concave corners get
fillets of about ``R``). The surface is extracted by marching tetrahedra (the zero set of a piecewise-linear field with no
zeros at the nodes is a closed 2-manifold) and validated and simplified by manifold3d. The result is inflated by ``t`` (default 1.5 grid cells, about
0.6 % of the bounding-box diagonal), which the repair log states.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import trimesh
from scipy import ndimage
from scipy.spatial import cKDTree

from .meshops import FloatArray, IntArray, from_manifold, to_manifold


@dataclass(frozen=True)
class Solidified:
    """Result of :func:`solidify`: the mesh and the parameters used (metres)."""

    mesh: trimesh.Trimesh
    grid_step: float
    half_thickness: float
    sealed_cells: int


def _surface_samples(vertices: FloatArray, faces: IntArray, spacing: float) -> FloatArray:
    """Points ``(N, 3)`` on the triangles, no point on the surface farther than ~``spacing`` from one."""
    tri = vertices[faces]
    edge = np.linalg.norm(tri - np.roll(tri, 1, axis=1), axis=2).max(axis=1)
    n_sub = np.maximum(np.ceil(edge / spacing), 1).astype(np.int64)
    out = [vertices]
    for n in np.unique(n_sub):
        sel = tri[n_sub == n]
        i, j = np.meshgrid(np.arange(n + 1), np.arange(n + 1), indexing="ij")
        keep = (i + j) <= n
        u = (i[keep] / n)[:, None]
        w = (j[keep] / n)[:, None]
        bary = np.hstack([1.0 - u - w, u, w])  # (k, 3)
        for chunk in range(0, len(sel), max(1, 2_000_000 // len(bary))):
            part = sel[chunk : chunk + max(1, 2_000_000 // len(bary))]
            out.append(np.einsum("kb,tbc->tkc", bary, part).reshape(-1, 3))
    return np.concatenate(out)


def _distance_grid(
    vertices: FloatArray, faces: IntArray, origin: FloatArray, dims: np.ndarray, h: float, cap: float
) -> tuple[np.ndarray, np.ndarray]:
    """Unsigned distance (m) from each grid node to the surface, clipped at ``cap``; shape ``dims``.

    Also returns the unclipped voxel-level approximation (error below ``h``) used for topology.

    Exact to about ``h / 5`` within the band ``d < cap`` (nearest of dense surface samples); a Euclidean
    distance transform finds the band so only band nodes are queried.
    """
    samples = _surface_samples(vertices, faces, h / 2.5)
    cell = np.rint((samples - origin) / h).astype(np.int64)
    cell = np.clip(cell, 0, dims - 1)
    occupied = np.zeros(tuple(dims), dtype=bool)
    occupied[cell[:, 0], cell[:, 1], cell[:, 2]] = True
    approx = ndimage.distance_transform_edt(~occupied) * h  # within h*sqrt(3)/2 of the true distance
    band = approx < cap + h
    idx = np.nonzero(band)
    pts = origin + h * np.column_stack(idx).astype(np.float64)
    # sliding-midpoint, non-compact tree: the balanced/compact default degrades badly on scans whose
    # samples lie on axis-aligned planes (measured 100x slower)
    tree = cKDTree(samples, balanced_tree=False, compact_nodes=False)
    d, _ = tree.query(pts, k=1, distance_upper_bound=cap, workers=-1)
    dist = np.full(tuple(dims), cap)
    dist[idx] = np.minimum(d, cap)
    return dist, approx


def solidify(
    vertices: FloatArray,
    faces: IntArray,
    *,
    cells_per_diagonal: int = 250,
    max_grid_points: int = 4_000_000,
    half_thickness_cells: float = 1.5,
    seal_radius_cells: float = 4.0,
) -> Solidified | None:
    """Watertight solid around an arbitrary triangle soup, or ``None`` if the result is empty.

    ``cells_per_diagonal`` sets the grid step ``h`` = bounding-box diagonal / cells (coarsened until the
    grid holds at most ``max_grid_points``); sheets are thickened to ``2 * half_thickness_cells * h``.
    """
    lo, hi = vertices.min(axis=0), vertices.max(axis=0)
    diag = float(np.linalg.norm(hi - lo))
    if not diag > 0:
        return None
    h = diag / cells_per_diagonal
    while True:
        t = half_thickness_cells * h
        pad = max(t, seal_radius_cells * h) + 3.0 * h
        g_lo, g_hi = lo - pad, hi + pad
        dims = np.ceil((g_hi - g_lo) / h).astype(np.int64) + 1
        if int(np.prod(dims)) <= max_grid_points:
            break
        h *= 1.15
    dist, approx = _distance_grid(vertices, faces, g_lo, dims, h, cap=t + 2.0 * h)

    # outside = the union of balls of radius R that reach in from the grid border (a morphological
    # opening of free space); free space no such ball covers is sealed, i.e. interior
    radius = seal_radius_cells * h
    core = approx > radius
    labels, _ = ndimage.label(core)
    border = np.unique(np.concatenate([
        labels[0].ravel(), labels[-1].ravel(), labels[:, 0].ravel(), labels[:, -1].ravel(),
        labels[:, :, 0].ravel(), labels[:, :, -1].ravel(),
    ]))
    outside_core = np.isin(labels, border[border > 0])
    reach = ndimage.distance_transform_edt(~outside_core) * h <= radius
    free = dist > t
    sealed = free & ~reach
    phi = t - dist
    phi[sealed] = t
    small = np.abs(phi) < 1e-9 * h  # keep grid values off the level
    phi[small] = np.where(phi[small] >= 0, 1e-9 * h, -1e-9 * h)
    verts, tris = _marching_tetrahedra(phi, g_lo, h)
    man = to_manifold(verts, tris)
    if man is None:
        return None
    man = man.simplify(0.1 * h)
    if man.status().name != "NoError" or man.is_empty() or not man.volume() > 0:
        return None
    return Solidified(from_manifold(man), h, t, int(sealed.sum()))


# Kuhn triangulation of the unit cube: six tetrahedra along the 000 -> 111 diagonal, one per axis order.
# Corners are numbered by bits (x = 4, y = 2, z = 1). Neighbouring cubes share face diagonals, so the
# tetrahedra form a conforming mesh and the extracted surface is watertight.
def _kuhn_tets() -> np.ndarray:
    tets = []
    for order in ((0, 1, 2), (0, 2, 1), (1, 0, 2), (1, 2, 0), (2, 0, 1), (2, 1, 0)):
        corner = np.zeros(3, dtype=int)
        path = [0]
        for ax in order:
            corner[ax] = 1
            path.append(corner[0] * 4 + corner[1] * 2 + corner[2])
        pos = np.array([[(c >> 2) & 1, (c >> 1) & 1, c & 1] for c in path], dtype=float)
        if np.linalg.det(pos[1:] - pos[0]) < 0:  # make every tetrahedron positively oriented
            path[2], path[3] = path[3], path[2]
        tets.append(path)
    return np.array(tets, dtype=np.int64)


def _parity(perm: tuple[int, ...]) -> int:
    perm = list(perm)
    swaps = 0
    for i in range(len(perm)):
        while perm[i] != i:
            j = perm[i]
            perm[i], perm[j] = perm[j], perm[i]
            swaps += 1
    return swaps % 2


def _case_table() -> dict[int, list[tuple[tuple[int, int], ...]]]:
    """Triangles (as tetrahedron edges) for each inside-pattern of a positively oriented tetrahedron.

    Bit ``i`` of the case is set when local vertex ``i`` is inside. Normals point from inside to out.
    """
    table: dict[int, list[tuple[tuple[int, int], ...]]] = {}
    for case in range(16):
        inside = [i for i in range(4) if case >> i & 1]
        outside = [i for i in range(4) if not case >> i & 1]
        tris: list[tuple[tuple[int, int], ...]] = []
        if len(inside) in (1, 3):
            lone = (inside if len(inside) == 1 else outside)[0]
            rest = [i for i in range(4) if i != lone]
            if _parity((lone, *rest)):
                rest[1], rest[2] = rest[2], rest[1]
            a, b, c = rest
            tri = ((lone, a), (lone, b), (lone, c))  # normal points away from ``lone``
            if len(inside) == 3:
                tri = (tri[0], tri[2], tri[1])
            tris.append(tri)
        elif len(inside) == 2:
            a, b = inside
            c, d = outside
            if _parity((a, b, c, d)):
                c, d = d, c
            tris.append(((a, c), (a, d), (b, d)))
            tris.append(((a, c), (b, d), (b, c)))
        table[case] = tris
    return table


_TETS = _kuhn_tets()
_CASES = _case_table()


def _marching_tetrahedra(phi: np.ndarray, origin: FloatArray, h: float) -> tuple[FloatArray, IntArray]:
    """Triangles of ``phi = 0`` (positive inside, no zeros) on a regular grid; outward winding."""
    nx, ny, nz = phi.shape
    corners = [(dx, dy, dz) for dx in (0, 1) for dy in (0, 1) for dz in (0, 1)]  # bit order x4 y2 z1
    views = [phi[dx : nx - 1 + dx, dy : ny - 1 + dy, dz : nz - 1 + dz] for dx, dy, dz in corners]
    cmin = np.minimum.reduce(views)
    cmax = np.maximum.reduce(views)
    ci, cj, ck = np.nonzero((cmin < 0) & (cmax > 0))
    base = (ci * ny + cj) * nz + ck
    offsets = np.array([(dx * ny + dy) * nz + dz for dx, dy, dz in corners], dtype=np.int64)
    nodes = base[:, None] + offsets[None, :]  # (cubes, 8) global node ids
    tet_nodes = nodes[:, _TETS].reshape(-1, 4)  # (cubes * 6, 4)
    flat = phi.ravel()
    inside = flat[tet_nodes] > 0
    case = (inside * np.array([1, 2, 4, 8])).sum(axis=1)

    edge_p: list[np.ndarray] = []
    edge_q: list[np.ndarray] = []
    for code, tris in _CASES.items():
        if not tris:
            continue
        sel = tet_nodes[case == code]
        if len(sel) == 0:
            continue
        for tri in tris:
            for p, q in tri:
                edge_p.append(sel[:, p])
                edge_q.append(sel[:, q])
    if not edge_p:
        return np.zeros((0, 3)), np.zeros((0, 3), dtype=np.int64)
    # edge_p/edge_q come in groups of three (one triangle corner each) per (case, triangle)
    P = np.concatenate([np.stack(edge_p[i : i + 3], axis=1) for i in range(0, len(edge_p), 3)])
    Q = np.concatenate([np.stack(edge_q[i : i + 3], axis=1) for i in range(0, len(edge_q), 3)])
    lo_n, hi_n = np.minimum(P, Q).ravel(), np.maximum(P, Q).ravel()
    key = lo_n * flat.size + hi_n
    uniq, inv = np.unique(key, return_inverse=True)
    a, b = uniq // flat.size, uniq % flat.size
    fa, fb = flat[a], flat[b]
    w = fa / (fa - fb)

    def node_xyz(n: np.ndarray) -> FloatArray:
        i, rem = np.divmod(n, ny * nz)
        j, k = np.divmod(rem, nz)
        return origin + h * np.column_stack([i, j, k]).astype(np.float64)

    xa, xb = node_xyz(a), node_xyz(b)
    verts = xa + w[:, None] * (xb - xa)
    faces = inv.reshape(-1, 3).astype(np.int64)
    return verts, faces
