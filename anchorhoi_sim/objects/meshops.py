"""Small numpy mesh operations shared by the object pipeline.

Meshes are passed as ``vertices`` ``(V, 3)`` float64 (metres) and ``faces`` ``(F, 3)`` int64 arrays.
None of these functions need networkx (trimesh's winding/hole repairs do, and it is not a dependency).
"""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp
import trimesh
from numpy.typing import NDArray
from scipy.sparse.csgraph import breadth_first_order, connected_components

try:  # manifold3d >= 3.1 has a float64 mesh; fall back to the float32 one
    from manifold3d import Manifold, Mesh, OpType

    try:  # manifold3d >= 4 raises on a bad mesh; older versions return an empty Manifold with a status
        from manifold3d import ManifoldError as _ManifoldError
    except ImportError:  # pragma: no cover - older manifold3d
        _ManifoldError = ()

    try:
        from manifold3d import Mesh64 as _Mesh64
    except ImportError:  # pragma: no cover - older manifold3d
        _Mesh64 = None
except ImportError as exc:  # pragma: no cover - declared dependency
    raise ImportError("anchorhoi_sim.objects needs manifold3d (pip install manifold3d)") from exc

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.int64]


# ----------------------------------------------------------------------------------------- manifold3d
def to_manifold(vertices: FloatArray, faces: IntArray) -> Manifold | None:
    """A :class:`manifold3d.Manifold` from a triangle mesh, or ``None`` if manifold3d rejects it.

    Older manifold3d builds a silently empty Manifold from a bad mesh and 4.x raises, so both the
    exception and the status are checked, and the result must enclose a positive volume.
    """
    if len(faces) == 0:
        return None
    # plain, writable C arrays: the bindings reject ndarray subclasses such as trimesh's TrackedArray
    verts = np.array(vertices, dtype=np.float64, order="C")
    if _Mesh64 is not None:
        mesh = _Mesh64(vert_properties=verts, tri_verts=np.array(faces, dtype=np.uint64, order="C"))
    else:  # pragma: no cover
        mesh = Mesh(vert_properties=verts.astype(np.float32), tri_verts=np.array(faces, dtype=np.uint32, order="C"))
    try:
        man = Manifold(mesh)
    except _ManifoldError:
        return None
    if man.status().name != "NoError" or man.is_empty() or not man.volume() > 0.0:
        return None
    return man


def from_manifold(man: Manifold) -> trimesh.Trimesh:
    """The triangle surface of a Manifold as a (float64) Trimesh."""
    mesh = man.to_mesh64() if hasattr(man, "to_mesh64") else man.to_mesh()
    verts = np.asarray(mesh.vert_properties, dtype=np.float64)[:, :3]
    faces = np.asarray(mesh.tri_verts, dtype=np.int64)
    out = trimesh.Trimesh(verts, faces, process=False)
    out.remove_unreferenced_vertices()
    return out


def union(manifolds: list[Manifold]) -> Manifold:
    """Boolean union of several manifolds (identity for one)."""
    if len(manifolds) == 1:
        return manifolds[0]
    return Manifold.batch_boolean(list(manifolds), OpType.Add)


def difference(a: Manifold, b: list[Manifold]) -> Manifold:
    """``a`` minus the union of ``b``."""
    if not b:
        return a
    return Manifold.batch_boolean([a, *b], OpType.Subtract)


# ---------------------------------------------------------------------------------------- topology
def edge_counts(faces: IntArray) -> tuple[IntArray, IntArray]:
    """Unique undirected edges ``(E, 2)`` and how many faces use each ``(E,)``."""
    e = np.sort(faces[:, [0, 1, 1, 2, 2, 0]].reshape(-1, 2), axis=1)
    uniq, counts = np.unique(e, axis=0, return_counts=True)
    return uniq, counts


def vertex_components(n_vertices: int, faces: IntArray) -> list[IntArray]:
    """Face-index arrays of the pieces connected through shared vertices, largest first."""
    if len(faces) == 0:
        return []
    rows = np.repeat(np.arange(len(faces)), 3)
    graph = sp.coo_matrix((np.ones(rows.size), (rows, faces.ravel())), shape=(len(faces), n_vertices)).tocsr()
    # faces are connected when they share a vertex: components of the bipartite face-vertex graph
    big = sp.bmat([[None, graph], [graph.T, None]]).tocsr()
    _, labels = connected_components(big, directed=False)
    face_labels = labels[: len(faces)]
    groups = [np.nonzero(face_labels == lab)[0] for lab in np.unique(face_labels)]
    return sorted(groups, key=len, reverse=True)


def fix_winding(faces: IntArray) -> tuple[IntArray, int]:
    """Make face winding consistent across every manifold edge.

    Breadth-first over faces joined by edges used by exactly two faces; a neighbour that traverses the
    shared edge in the same direction is flipped. Returns the new faces and how many were flipped.
    Orientation (inside/out) is left to the caller.
    """
    faces = np.array(faces, dtype=np.int64, copy=True)
    n = len(faces)
    if n == 0:
        return faces, 0
    directed = faces[:, [0, 1, 1, 2, 2, 0]].reshape(-1, 2)
    owner = np.repeat(np.arange(n), 3)
    undirected = np.sort(directed, axis=1)
    _, inv, counts = np.unique(undirected, axis=0, return_inverse=True, return_counts=True)
    inv = inv.ravel()
    manifold_edge = counts[inv] == 2
    idx = np.nonzero(manifold_edge)[0]
    order = idx[np.argsort(inv[idx], kind="stable")]
    a, b = order[0::2], order[1::2]  # the two half-edges of each manifold edge
    fa, fb = owner[a], owner[b]
    keep = fa != fb
    a, b, fa, fb = a[keep], b[keep], fa[keep], fb[keep]
    # the same direction on both faces means the pair is inconsistently wound
    same = directed[a, 0] == directed[b, 0]
    # symmetric adjacency, so breadth_first_order can run "directed" without re-converting per call
    graph = sp.coo_matrix((np.ones(2 * len(fa)), (np.concatenate([fa, fb]), np.concatenate([fb, fa]))),
                          shape=(n, n)).tocsr()
    _, labels = connected_components(graph, directed=False)
    # look-up of "inconsistent" per ordered face pair
    keys = np.concatenate([fa * n + fb, fb * n + fa])
    vals = np.concatenate([same, same])
    srt = np.argsort(keys, kind="stable")
    keys, vals = keys[srt], vals[srt]
    flip = np.zeros(n, dtype=bool)
    roots = np.unique(labels, return_index=True)[1]
    for root in roots:
        order_, pred = breadth_first_order(graph, int(root), directed=True, return_predecessors=True)
        if len(order_) < 2:
            continue
        child = order_[1:]
        parent = pred[child]
        inc = vals[np.searchsorted(keys, parent * n + child)]
        # parents precede children in breadth-first order
        for c, p, x in zip(child.tolist(), parent.tolist(), inc.tolist()):
            flip[c] = flip[p] ^ x
    faces[flip] = faces[flip][:, ::-1]
    return faces, int(flip.sum())


def signed_volume(vertices: FloatArray, faces: IntArray) -> float:
    """Signed enclosed volume (m^3) by the divergence theorem; positive for outward winding."""
    if len(faces) == 0:
        return 0.0
    tri = vertices[faces]
    return float(np.einsum("ij,ij->i", tri[:, 0], np.cross(tri[:, 1], tri[:, 2])).sum() / 6.0)


def winding_number(points: FloatArray, vertices: FloatArray, faces: IntArray) -> FloatArray:
    """Generalised winding number ``(P,)`` of ``points`` ``(P, 3)`` w.r.t. a triangle surface.

    ~1 inside a closed outward surface, ~0 outside (Van Oosterom-Strackee solid angles).
    """
    points = np.atleast_2d(points)
    tri = vertices[faces]
    out = np.empty(len(points))
    for i, p in enumerate(points):
        a, b, c = tri[:, 0] - p, tri[:, 1] - p, tri[:, 2] - p
        la, lb, lc = (np.linalg.norm(x, axis=1) for x in (a, b, c))
        num = np.einsum("ij,ij->i", a, np.cross(b, c))
        den = la * lb * lc + np.einsum("ij,ij->i", a, b) * lc + np.einsum("ij,ij->i", b, c) * la
        den += np.einsum("ij,ij->i", c, a) * lb
        out[i] = np.arctan2(num, den).sum() * 2.0 / (4.0 * np.pi)
    return out


# ------------------------------------------------------------------------------------- simplification
def cluster_vertices(vertices: FloatArray, faces: IntArray, cell: float) -> tuple[FloatArray, IntArray]:
    """Vertex-clustering decimation on a grid of ``cell`` metres.

    Vertices in one grid cell collapse to their mean; collapsed and repeated faces are dropped
    (a face and its reverse are both kept, so double-sided sheets stay double-sided).
    """
    lo = vertices.min(axis=0)
    keys = np.floor((vertices - lo) / cell).astype(np.int64)
    _, inv = np.unique(keys, axis=0, return_inverse=True)
    inv = inv.ravel()
    counts = np.bincount(inv)
    new_v = np.zeros((len(counts), 3))
    np.add.at(new_v, inv, vertices)
    new_v /= counts[:, None]
    f = inv[faces]
    ok = (f[:, 0] != f[:, 1]) & (f[:, 1] != f[:, 2]) & (f[:, 2] != f[:, 0])
    f = f[ok]
    # canonical rotation (smallest index first) keeps orientation in the key
    roll = np.argmin(f, axis=1)
    rows = np.arange(len(f))[:, None]
    canon = f[rows, (roll[:, None] + np.arange(3)) % 3]
    _, first = np.unique(canon, axis=0, return_index=True)
    f = f[np.sort(first)]
    used = np.unique(f)
    remap = np.full(len(new_v), -1, dtype=np.int64)
    remap[used] = np.arange(len(used))
    return new_v[used], remap[f]


def decimate_to(vertices: FloatArray, faces: IntArray, max_faces: int) -> tuple[FloatArray, IntArray, float]:
    """Vertex-cluster ``(vertices, faces)`` to at most ``max_faces`` faces (bisection on the cell size).

    Returns the decimated vertices, faces and the cell size used (m). Meshes already small enough are
    returned unchanged with cell size 0.
    """
    if len(faces) <= max_faces:
        return vertices, faces, 0.0
    ext = float(np.ptp(vertices, axis=0).max())
    lo, hi = ext * 1e-6, ext  # hi always collapses to (almost) nothing
    best: tuple[FloatArray, IntArray, float] | None = None
    for _ in range(30):
        mid = np.sqrt(lo * hi)
        v, f = cluster_vertices(vertices, faces, mid)
        if len(f) <= max_faces:
            best, hi = (v, f, mid), mid
            if len(f) >= 0.95 * max_faces:
                break
        else:
            lo = mid
        if hi / lo < 1.01:
            break
    if best is None:  # pragma: no cover - hi collapses everything
        v, f = cluster_vertices(vertices, faces, hi)
        best = (v, f, hi)
    return best
