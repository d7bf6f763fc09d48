"""Convex collision hulls for a watertight mesh: CoACD, capped and cached.

* Already-convex meshes (volume within 2 % of their convex hull) get one hull, without CoACD.
* Otherwise CoACD (fixed seed, so deterministic) runs on the mesh, simplified by manifold3d to within
  :data:`SIMPLIFY_TOLERANCE` of the bounding-box diagonal when it has more than
  :data:`COACD_MAX_FACES` faces (CoACD's run time grows with the face count: the solidified real box
  scan took 55 s at 47k faces, 13-35 s at 3.5k faces on 2 cores, depending on the search depth).
* Every hull is re-hulled with qhull; hulls over ``max_hull_vertices`` keep the support points of a
  spread of directions; beyond ``max_hulls`` the pair whose merged hull adds least volume is merged.
* The result is cached by a hash of the mesh bytes and the parameters (:mod:`.cache`).
"""

from __future__ import annotations

import importlib.metadata
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import trimesh
from scipy.spatial import ConvexHull, QhullError

from . import cache
from .meshops import from_manifold, to_manifold

#: Volume ratio mesh / convex hull above which the mesh is treated as convex.
CONVEX_RATIO = 0.98
#: CoACD input face cap above which the mesh is simplified first.
COACD_MAX_FACES = 5000
#: manifold3d simplification tolerance, as a fraction of the bounding-box diagonal.
SIMPLIFY_TOLERANCE = 0.0025
#: CoACD concavity threshold (its default): lower = more, tighter hulls.
COACD_THRESHOLD = 0.05
COACD_SEED = 0
#: CoACD tree-search iterations: its default (150) for small meshes, fewer for big ones (the search
#: dominates the run time: on the simplified 3.7k-face box scan, 2 cores, 100 take 23 s, 150 take 35 s).
COACD_MCTS_ITERATIONS = 150
COACD_MCTS_ITERATIONS_LARGE = 100
COACD_LARGE_FACES = 2000


@dataclass
class Decomposition:
    """Hulls (object frame, metres) and how they were obtained."""

    hulls: list[trimesh.Trimesh]
    from_cache: bool
    method: str  # "convex" or "coacd"
    cache_path: str | None = None
    notes: list[str] = field(default_factory=list)
    seconds: float = 0.0


def _hull(points: np.ndarray) -> trimesh.Trimesh | None:
    """Outward convex hull of ``points`` ``(N, 3)``, or ``None`` if they are (nearly) flat."""
    pts = np.unique(np.asarray(points, dtype=np.float64), axis=0)
    if len(pts) < 4:
        return None
    try:
        hull = ConvexHull(pts)
    except (QhullError, ValueError):
        return None
    if not hull.volume > 0:
        return None
    used = np.unique(hull.simplices)
    remap = np.full(len(pts), -1)
    remap[used] = np.arange(len(used))
    faces = remap[hull.simplices]
    verts = pts[used]
    # qhull's simplices are not consistently wound: orient each face away from the centroid
    c = verts.mean(axis=0)
    tri = verts[faces]
    n = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    flip = np.einsum("ij,ij->i", n, tri[:, 0] - c) < 0
    faces[flip] = faces[flip][:, ::-1]
    return trimesh.Trimesh(verts, faces, process=False)


def _fibonacci_directions(n: int) -> np.ndarray:
    i = np.arange(n) + 0.5
    phi = np.arccos(1 - 2 * i / n)
    theta = np.pi * (1 + 5**0.5) * i
    return np.column_stack([np.cos(theta) * np.sin(phi), np.sin(theta) * np.sin(phi), np.cos(phi)])


def limit_vertices(hull: trimesh.Trimesh, max_vertices: int) -> trimesh.Trimesh:
    """Re-hull a subset of at most ``max_vertices`` hull vertices: the support points of evenly spread
    directions (the most directions whose distinct support points still fit)."""
    verts = np.asarray(hull.vertices)
    if len(verts) <= max_vertices:
        return hull
    centred = verts - verts.mean(axis=0)
    best = None
    lo, hi = 4, 8 * max_vertices
    while lo <= hi:
        n = (lo + hi) // 2
        idx = np.unique(np.argmax(centred @ _fibonacci_directions(n).T, axis=0))
        if len(idx) <= max_vertices:
            best, lo = idx, n + 1
        else:
            hi = n - 1
    out = _hull(verts[best]) if best is not None else None
    return out if out is not None else hull


def _merge_to(hulls: list[trimesh.Trimesh], max_hulls: int, max_vertices: int) -> list[trimesh.Trimesh]:
    """Greedily merge the pair whose joint hull adds the least volume until ``max_hulls`` remain."""
    hulls = list(hulls)
    while len(hulls) > max_hulls:
        best = None
        for i in range(len(hulls)):
            for j in range(i + 1, len(hulls)):
                merged = _hull(np.vstack([hulls[i].vertices, hulls[j].vertices]))
                if merged is None:
                    continue
                cost = merged.volume - hulls[i].volume - hulls[j].volume
                if best is None or cost < best[0]:
                    best = (cost, i, j, merged)
        if best is None:  # pragma: no cover - hulls always have volume
            break
        _, i, j, merged = best
        hulls = [h for k, h in enumerate(hulls) if k not in (i, j)] + [limit_vertices(merged, max_vertices)]
    return hulls


def is_convex(mesh: trimesh.Trimesh) -> bool:
    """Whether the mesh volume is within 2 % of its convex hull's."""
    hull = _hull(np.asarray(mesh.vertices))
    return hull is not None and mesh.volume >= CONVEX_RATIO * hull.volume


def _coacd(mesh: trimesh.Trimesh, max_hulls: int, max_vertices: int) -> tuple[list[trimesh.Trimesh], list[str]]:
    import coacd

    notes: list[str] = []
    verts, faces = np.asarray(mesh.vertices), np.asarray(mesh.faces)
    if len(faces) > COACD_MAX_FACES:
        man = to_manifold(verts, faces)
        if man is not None:
            tol = SIMPLIFY_TOLERANCE * float(np.linalg.norm(np.ptp(verts, axis=0)))
            simple = from_manifold(man.simplify(tol))
            if len(simple.faces) >= 4:
                notes.append(f"CoACD input simplified from {len(faces)} to {len(simple.faces)} faces "
                             f"(within {tol * 1000:.3g} mm)")
                verts, faces = np.asarray(simple.vertices), np.asarray(simple.faces)
    iterations = COACD_MCTS_ITERATIONS if len(faces) <= COACD_LARGE_FACES else COACD_MCTS_ITERATIONS_LARGE
    coacd.set_log_level("error")
    parts = coacd.run_coacd(
        coacd.Mesh(np.ascontiguousarray(verts, dtype=np.float64), np.ascontiguousarray(faces, dtype=np.int32)),
        threshold=COACD_THRESHOLD,
        max_convex_hull=max_hulls,
        preprocess_mode="off",  # the input is already a valid manifold
        max_ch_vertex=max_vertices,
        decimate=True,  # enforce max_ch_vertex inside CoACD
        seed=COACD_SEED,
        mcts_iterations=iterations,
    )
    hulls = [h for h in (_hull(v) for v, _ in parts) if h is not None]
    return hulls, notes


def decompose(
    mesh: trimesh.Trimesh,
    *,
    max_hulls: int = 16,
    max_hull_vertices: int = 64,
    cache_dir: str | Path | None = None,
) -> Decomposition:
    """Convex hulls approximating the watertight ``mesh``: at most ``max_hulls``, each with at most
    ``max_hull_vertices`` vertices (>= 4)."""
    t0 = time.perf_counter()
    if is_convex(mesh):
        hull = limit_vertices(_hull(np.asarray(mesh.vertices)), max_hull_vertices)
        return Decomposition([hull], False, "convex", seconds=time.perf_counter() - t0)

    params = {
        "max_hulls": int(max_hulls),
        "max_hull_vertices": int(max_hull_vertices),
        "threshold": COACD_THRESHOLD,
        "seed": COACD_SEED,
        "coacd_max_faces": COACD_MAX_FACES,
        "simplify_tolerance": SIMPLIFY_TOLERANCE,
        "mcts_iterations": [COACD_MCTS_ITERATIONS, COACD_MCTS_ITERATIONS_LARGE, COACD_LARGE_FACES],
        "coacd": importlib.metadata.version("coacd"),
    }
    key = cache.cache_key(np.asarray(mesh.vertices), np.asarray(mesh.faces), params)
    directory = Path(cache_dir) if cache_dir is not None else cache.default_cache_dir()
    path = directory / f"{key}.npz"
    cached = cache.load_hulls(path, key)
    if cached is not None:
        return Decomposition(cached, True, "coacd", str(path), seconds=time.perf_counter() - t0)

    hulls, notes = _coacd(mesh, max_hulls, max_hull_vertices)
    if not hulls:  # CoACD gave nothing usable: fall back to the convex hull
        notes.append("CoACD returned no hulls; using the convex hull")
        hulls = [_hull(np.asarray(mesh.vertices))]
    hulls = [limit_vertices(h, max_hull_vertices) for h in hulls]
    if len(hulls) > max_hulls:
        notes.append(f"merged {len(hulls)} CoACD hulls down to {max_hulls}")
        hulls = _merge_to(hulls, max_hulls, max_hull_vertices)
    try:
        cache.save_hulls(path, key, hulls)
    except OSError as exc:
        notes.append(f"hull cache not written ({exc.strerror or exc})")
        path = None  # type: ignore[assignment]
    return Decomposition(hulls, False, "coacd", str(path) if path else None, notes,
                         seconds=time.perf_counter() - t0)
