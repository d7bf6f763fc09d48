"""Turn any triangle mesh into a watertight, outward-oriented solid (metres, object frame).

Steps, each recorded in the repair log when it changes something:

1. clean: merge duplicate vertices, drop degenerate and duplicate faces (including the reversed twins
   of double-sided sheets), drop unreferenced vertices, make winding consistent, orient outward;
2. manifold3d: every connected piece must be accepted by manifold3d (status checked, volume > 0);
   overlapping pieces are unioned and pieces nested inside an odd number of others are subtracted
   as cavities, so the result never double-counts volume;
3. hole filling for pieces manifold3d rejects (small boundary loops only; trimesh's filler needs
   networkx, which is not a dependency, so this is a numpy fan filler); tiny open debris is dropped;
4. pytetwild: tetrahedralise the whole surface and keep the boundary of the tet mesh (only for
   surfaces that are not double-sided sheets, where TetWild's winding-number filter is meaningful;
   the input is vertex-clustered to at most ``TETWILD_MAX_FACES`` faces, and it runs in a child
   process stopped after ``REPAIR_BUDGET_S`` seconds (``ANCHORHOI_REPAIR_BUDGET`` overrides): a
   triangle soup can keep fTetWild busy for hours, so past the budget the repair is an
   :class:`~anchorhoi_sim.errors.InputError` saying what to do);
5. solidify (:mod:`.solidify`): thicken the surface into walls and fill sealed cavities;

and if nothing yields a valid manifold, :class:`~anchorhoi_sim.errors.InputError`.
"""

from __future__ import annotations

import os
import time
from dataclasses import dataclass

import numpy as np
import trimesh

from ..errors import InputError
from .meshops import (
    FloatArray,
    IntArray,
    Manifold,
    decimate_to,
    difference,
    edge_counts,
    fix_winding,
    from_manifold,
    signed_volume,
    to_manifold,
    union,
    vertex_components,
    winding_number,
)
from .solidify import solidify

#: pytetwild input cap (faces); ~3 s on 2 cores for a closed 20k-face mesh (measured).
TETWILD_MAX_FACES = 20_000
#: Seconds the repair may take before it gives up (a closed 20k-face mesh takes ~3 s in pytetwild; a
#: 300-triangle soup keeps pytetwild busy for more than 300 s). ``ANCHORHOI_REPAIR_BUDGET=SECONDS``
#: overrides it.
REPAIR_BUDGET_S = 30.0
#: pytetwild is skipped when more than this fraction of the faces form double-sided sheets (a face
#: plus its reversed twin); measured on the real box scan: 54-97 s and a shattered, open result.
TETWILD_MAX_SHEET_FRACTION = 0.01
#: holes whose perimeter exceeds this fraction of the piece's bounding-box diagonal stay open.
HOLE_MAX_PERIMETER = 0.5
#: open pieces below this fraction of the total area are dropped as scan debris.
DEBRIS_AREA_FRACTION = 0.01


@dataclass(frozen=True)
class Repaired:
    """A watertight mesh plus how it was obtained."""

    mesh: trimesh.Trimesh  # watertight, outward, metres
    repairs: tuple[str, ...]  # human-readable log, in order
    method: str  # "manifold3d", "hole filling", "pytetwild" or "solidify"


@dataclass
class _Cleaned:
    vertices: FloatArray
    faces: IntArray
    repairs: list[str]
    double_sided: int
    input_faces: int


# ------------------------------------------------------------------------------------------- clean
def clean(vertices: FloatArray, faces: IntArray) -> _Cleaned:
    """Merge duplicate vertices, drop degenerate/duplicate faces, fix winding and orientation."""
    v = np.asarray(vertices, dtype=np.float64)
    f = np.asarray(faces, dtype=np.int64)
    repairs: list[str] = []
    n_in = len(f)
    diag = float(np.linalg.norm(np.ptp(v, axis=0))) or 1.0

    # duplicate vertices: identical to 1e-9 of the diagonal
    q = diag * 1e-9
    keys = np.round(v / q).astype(np.int64)
    _, first, inv = np.unique(keys, axis=0, return_index=True, return_inverse=True)
    inv = inv.ravel()
    if len(first) < len(v):
        repairs.append(f"merged {len(v) - len(first)} duplicate vertices")
    v = v[first]
    f = inv[f]

    # degenerate faces: repeated vertex (after merging) or zero area
    area2 = np.linalg.norm(np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]]), axis=1)
    degenerate = (f[:, 0] == f[:, 1]) | (f[:, 1] == f[:, 2]) | (f[:, 2] == f[:, 0]) | (area2 <= (diag * 1e-12) ** 2)
    if degenerate.any():
        repairs.append(f"removed {int(degenerate.sum())} degenerate faces")
    f = f[~degenerate]

    # duplicate faces (same vertex set); a reversed twin makes a zero-thickness double-sided sheet
    srt = np.sort(f, axis=1)
    _, first_face, inv_face, counts = np.unique(srt, axis=0, return_index=True, return_inverse=True,
                                                return_counts=True)
    double_sided = 0
    if len(first_face) < len(f):
        roll = np.argmin(f, axis=1)
        canon = f[np.arange(len(f))[:, None], (roll[:, None] + np.arange(3)) % 3]
        n_oriented = len(np.unique(canon, axis=0))
        double_sided = n_oriented - len(first_face)
        note = f" ({double_sided} were reversed twins: double-sided sheets)" if double_sided else ""
        repairs.append(f"removed {len(f) - len(first_face)} duplicate faces{note}")
        f = f[np.sort(first_face)]

    used = np.unique(f)
    if len(used) < len(v):
        remap = np.full(len(v), -1, dtype=np.int64)
        remap[used] = np.arange(len(used))
        v, f = v[used], remap[f]

    f, n_flipped = fix_winding(f)
    if n_flipped:
        repairs.append(f"re-wound {n_flipped} faces for consistent orientation")
    return _Cleaned(v, f, repairs, double_sided, n_in)


# ------------------------------------------------------------------------------------- manifold3d
def _submesh(vertices: FloatArray, faces: IntArray) -> tuple[FloatArray, IntArray]:
    used, inv = np.unique(faces, return_inverse=True)
    return vertices[used], inv.reshape(-1, 3).astype(np.int64)


def _orient_outward(vertices: FloatArray, faces: IntArray) -> tuple[IntArray, bool]:
    if signed_volume(vertices, faces) < 0:
        return faces[:, ::-1].copy(), True
    return faces, False


def _combine(pieces: list[tuple[FloatArray, IntArray, Manifold]]) -> tuple[Manifold, np.ndarray]:
    """Union the closed pieces, subtracting those nested inside an odd number of others (cavities).

    Returns the manifold and each piece's nesting depth (odd = cavity).
    """
    if len(pieces) == 1:
        return pieces[0][2], np.zeros(1, dtype=int)
    depth = np.zeros(len(pieces), dtype=int)
    if len(pieces) <= 256:  # nesting depth of each piece = winding number of the others at its vertex
        offsets = np.cumsum([0] + [len(pv) for pv, _, _ in pieces])
        all_v = np.concatenate([pv for pv, _, _ in pieces])
        all_f = np.concatenate([pf + o for (_, pf, _), o in zip(pieces, offsets)])
        owner = np.concatenate([np.full(len(pf), i) for i, (_, pf, _) in enumerate(pieces)])
        for i, (pv, _, _) in enumerate(pieces):
            w = winding_number(pv[:1], all_v, all_f[owner != i])[0]
            depth[i] = int(round(w))
    result: Manifold | None = None
    for d in range(int(depth.max()) + 1):
        level = [m for (_, _, m), dd in zip(pieces, depth) if dd == d]
        if not level:
            continue
        if result is None:
            result = union(level)
        elif d % 2:
            result = difference(result, level)
        else:
            result = union([result, *level])
    assert result is not None
    return result, depth


def _fill_holes(vertices: FloatArray, faces: IntArray, max_perimeter: float) -> tuple[FloatArray, IntArray, int]:
    """Close simple boundary loops no longer than ``max_perimeter`` (m) with a fan around their centroid.

    Returns the new vertices, faces and the number of holes filled.
    """
    directed = faces[:, [0, 1, 1, 2, 2, 0]].reshape(-1, 2)
    uniq, counts = edge_counts(faces)
    if not (counts == 1).any():
        return vertices, faces, 0
    single = {tuple(e) for e in uniq[counts == 1].tolist()}
    boundary = [(a, b) for a, b in directed.tolist() if (min(a, b), max(a, b)) in single]
    nxt: dict[int, list[int]] = {}
    for a, b in boundary:
        nxt.setdefault(a, []).append(b)
    visited: set[int] = set()
    new_v = [vertices]
    new_f = [faces]
    n_v = len(vertices)
    filled = 0
    for start in list(nxt):
        if start in visited:
            continue
        loop = [start]
        members = {start}
        ok = len(nxt[start]) == 1
        while ok:
            succ = nxt.get(loop[-1], [])
            if len(succ) != 1:  # pinched boundary: not a simple loop
                ok = False
            elif succ[0] == start:
                break
            elif succ[0] in members or succ[0] in visited:
                ok = False
            else:
                loop.append(succ[0])
                members.add(succ[0])
        visited.update(members)
        if not ok or len(loop) < 3:
            continue
        pts = vertices[loop]
        perimeter = float(np.linalg.norm(pts - np.roll(pts, -1, axis=0), axis=1).sum())
        if perimeter > max_perimeter:
            continue
        nb = np.array(loop[1:] + loop[:1])
        na = np.array(loop)
        if len(loop) == 3:
            new_f.append(np.array([[loop[2], loop[1], loop[0]]]))
        else:
            new_v.append(pts.mean(axis=0, keepdims=True))
            c = np.full(len(loop), n_v)
            n_v += 1
            new_f.append(np.column_stack([nb, na, c]))  # boundary edge a->b becomes b->a in the patch
        filled += 1
    return np.concatenate(new_v), np.concatenate(new_f).astype(np.int64), filled


class _Budget:
    """The repair's deadline: :meth:`check` raises the budget's :class:`InputError` once it has passed."""

    def __init__(self, source: object, seconds: float) -> None:
        self.source, self.seconds, self.start = source, seconds, time.monotonic()

    def left(self) -> float:
        return self.seconds - (time.monotonic() - self.start)

    def check(self, cleaned: _Cleaned, step: str) -> None:
        if self.left() < 0:
            raise self.error(cleaned, step)

    def error(self, cleaned: _Cleaned, step: str) -> InputError:
        pieces = len(vertex_components(len(cleaned.vertices), cleaned.faces))
        return InputError(self.source, f"mesh repair stopped after its {self.seconds:g} s budget ({step}): the "
                                       f"surface is open or not manifold ({len(cleaned.faces)} faces in {pieces} "
                                       "pieces); close it in a mesh editor (e.g. MeshLab: merge close vertices, "
                                       "close holes) or export a closed surface, or allow more time with "
                                       "ANCHORHOI_REPAIR_BUDGET=SECONDS")


def _manifold_pieces(
    cleaned: _Cleaned, fill: bool, budget: _Budget | None = None
) -> tuple[Manifold | None, list[str]]:
    """Steps 2-3: per-piece manifold3d acceptance, optional hole filling and debris removal."""
    v, f = cleaned.vertices, cleaned.faces
    notes: list[str] = []
    comps = vertex_components(len(v), f)
    total_area = float(np.linalg.norm(np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]]), axis=1).sum())
    closed: list[tuple[FloatArray, IntArray, Manifold]] = []
    was_inverted: list[bool] = []
    open_area = 0.0
    n_filled = n_debris = 0
    for comp in comps:
        if budget is not None:
            budget.check(cleaned, "closing its pieces")
        pv, pf = _submesh(v, f[comp])
        pf, inverted = _orient_outward(pv, pf)
        man = to_manifold(pv, pf)
        if man is None and fill:
            diag = float(np.linalg.norm(np.ptp(pv, axis=0)))
            fv, ff, k = _fill_holes(pv, pf, HOLE_MAX_PERIMETER * diag)
            if k:
                ff, _ = fix_winding(ff)
                ff, inverted = _orient_outward(fv, ff)
                man = to_manifold(fv, ff)
                if man is not None:
                    pv, pf = fv, ff
                    n_filled += k
        if man is None:
            area = float(np.linalg.norm(np.cross(pv[pf[:, 1]] - pv[pf[:, 0]], pv[pf[:, 2]] - pv[pf[:, 0]]), axis=1).sum())
            open_area += area
            n_debris += 1
            continue
        was_inverted.append(inverted)
        closed.append((pv, pf, man))
    if not closed:
        return None, notes
    if n_debris:
        if not fill or open_area > DEBRIS_AREA_FRACTION * total_area:
            return None, notes
        notes.append(f"dropped {n_debris} open fragments ({100 * open_area / total_area:.2g}% of the surface area)")
    if n_filled:
        notes.append(f"filled {n_filled} holes")
    man, depth = _combine(closed)
    cavity = depth % 2 == 1
    n_inverted = int((np.array(was_inverted) & ~cavity).sum())
    if n_inverted:
        notes.append(f"turned {n_inverted} inside-out pieces outward")
    if len(closed) > 1:
        n_cav = int(cavity.sum())
        notes.append(f"manifold3d union of {len(closed) - n_cav} solid pieces"
                     + (f" minus {n_cav} enclosed cavities" if n_cav else ""))
    if man.status().name != "NoError" or man.is_empty() or not man.volume() > 0:
        return None, notes
    return man, notes


# ---------------------------------------------------------------------------------------- pytetwild
def _tet_boundary(points: FloatArray, tets: IntArray) -> Manifold | None:
    """The outward boundary surface of a tetrahedral mesh as a Manifold (slivers and specks removed)."""
    P = points[tets]
    vol = np.einsum("ij,ij->i", P[:, 1] - P[:, 0], np.cross(P[:, 2] - P[:, 0], P[:, 3] - P[:, 0])) / 6.0
    keep = np.abs(vol) > 1e-12 * float(np.median(np.abs(vol))) if len(vol) else np.zeros(0, dtype=bool)
    tets, vol = tets[keep], vol[keep]
    if len(tets) == 0:
        return None
    # faces opposite each vertex, outward for a positively oriented tetrahedron
    local = np.array([[1, 2, 3], [0, 3, 2], [0, 1, 3], [0, 2, 1]])
    for _ in range(12):
        faces = tets[:, local].reshape(-1, 3)
        neg = np.repeat(vol < 0, 4)
        faces[neg] = faces[neg][:, ::-1]
        srt = np.sort(faces, axis=1)
        _, inv, counts = np.unique(srt, axis=0, return_inverse=True, return_counts=True)
        bnd = faces[counts[inv.ravel()] == 1]
        pv, pf = _submesh(points, bnd)
        comps = vertex_components(len(pv), pf)
        mans: list[Manifold] | None = []
        total = float(np.abs(vol).sum())
        for comp in comps:
            cv, cf = _submesh(pv, pf[comp])
            m = to_manifold(cv, cf)
            if m is None:
                if abs(signed_volume(cv, cf)) < 1e-6 * total:
                    continue  # a sliver speck: drop it
                mans = None
                break
            mans.append(m)
        if mans:
            vols = np.array([m.volume() for m in mans])
            mans = [m for m, vv in zip(mans, vols) if vv > 1e-4 * vols.sum()]
            return union(mans)
        # a non-manifold boundary edge is where tetrahedra touch only along that edge: drop the smallest
        # tetrahedron on each such edge and retry
        uniq, ecount = edge_counts(bnd)
        bad = uniq[ecount > 2]
        if len(bad) == 0:
            return None
        n_pts = len(points)
        te = np.sort(tets[:, [0, 1, 0, 2, 0, 3, 1, 2, 1, 3, 2, 3]].reshape(-1, 6, 2), axis=2)
        ekey = (te[:, :, 0] * n_pts + te[:, :, 1]).ravel()
        tet_of = np.repeat(np.arange(len(tets)), 6)
        on_bad = np.isin(ekey, bad[:, 0] * n_pts + bad[:, 1])
        ek, tt = ekey[on_bad], tet_of[on_bad]
        order = np.lexsort((np.abs(vol[tt]), ek))  # per edge, the smallest tetrahedron first
        ek, tt = ek[order], tt[order]
        first = np.ones(len(ek), dtype=bool)
        first[1:] = ek[1:] != ek[:-1]
        drop = np.zeros(len(tets), dtype=bool)
        drop[tt[first]] = True
        tets, vol = tets[~drop], vol[~drop]
        if len(tets) == 0:
            return None
    return None


def repair_budget() -> float:
    """Seconds pytetwild may run: ``ANCHORHOI_REPAIR_BUDGET`` if set to a positive number, else
    :data:`REPAIR_BUDGET_S`."""
    text = os.environ.get("ANCHORHOI_REPAIR_BUDGET", "")
    try:
        value = float(text)
    except ValueError:
        return REPAIR_BUDGET_S
    return value if np.isfinite(value) and value > 0 else REPAIR_BUDGET_S


def _tetwild(cleaned: _Cleaned, budget: _Budget, status=None) -> tuple[Manifold | None, str]:
    from anchorhoi_sim._compat import TetwildTimeout, tetrahedralize

    v, f, cell = decimate_to(cleaned.vertices, cleaned.faces, TETWILD_MAX_FACES)
    budget.check(cleaned, "before pytetwild")

    def shown(elapsed: float) -> None:
        if status is not None:
            status(f"repair: pytetwild, {budget.seconds - budget.left():.0f} s of the {budget.seconds:g} s budget")

    try:
        points, tets = tetrahedralize(  # a child process in a scratch directory (fTetWild writes into its cwd)
            np.ascontiguousarray(v, dtype=np.float64),
            np.ascontiguousarray(f, dtype=np.int32),
            budget_s=max(budget.left(), 0.5),
            progress=shown,
            edge_length_fac=0.05,
            epsilon=1e-3,
            optimize=False,
            num_threads=max(1, os.cpu_count() or 1),
            quiet=True,
        )
    except TetwildTimeout:
        raise budget.error(cleaned, "pytetwild did not finish") from None
    except Exception as exc:  # noqa: BLE001 - any failure of the external tool means "next step"
        return None, f"pytetwild failed ({type(exc).__name__})"
    man = _tet_boundary(np.asarray(points, dtype=np.float64), np.asarray(tets, dtype=np.int64))
    if man is None:
        return None, "pytetwild output had no valid boundary"
    # drop slivers and specks (TetWild leaves a few zero-volume bits), then refuse shattered output
    pieces = man.decompose()
    vols = np.array([p.volume() for p in pieces])
    keep = vols > 1e-3 * vols.clip(min=0).sum()
    if keep.sum() < len(pieces):
        man = union([p for p, k in zip(pieces, keep) if k])
    n_in = len(vertex_components(len(v), f))
    n_out = int(keep.sum())
    if n_out > max(n_in, 1):
        return None, f"pytetwild split the object into {n_out} pieces"
    note = f"pytetwild remesh (edge 5% of diagonal, envelope 0.1%) of {len(f)} faces"
    if cell:
        note += f" (vertex-clustered at {cell * 1000:.3g} mm first)"
    return man, note


# ---------------------------------------------------------------------------------------- pipeline
def repair_mesh(mesh: trimesh.Trimesh, source: object, status=None) -> Repaired:
    """Watertight, outward-oriented version of ``mesh`` (same frame and units).

    Raises :class:`InputError` (naming ``source``) when no step produces a valid solid, or pytetwild
    exceeds :func:`repair_budget`. ``status(text)``: called with what the repair is doing (progress).
    """
    cleaned = clean(np.asarray(mesh.vertices), np.asarray(mesh.faces))
    if len(cleaned.faces) == 0:
        raise InputError(source, "mesh has no non-degenerate faces")
    repairs = list(cleaned.repairs)

    budget = _Budget(source, repair_budget())
    man, notes = _manifold_pieces(cleaned, fill=False, budget=budget)
    method = "manifold3d"
    if man is None:
        man, notes = _manifold_pieces(cleaned, fill=True, budget=budget)
        method = "hole filling"
    if man is not None:
        repairs.extend(notes)
        return Repaired(_finish(from_manifold(man)), tuple(repairs), method)

    sheet = 2 * cleaned.double_sided / max(cleaned.input_faces, 1)  # faces in double-sided sheets
    if sheet <= TETWILD_MAX_SHEET_FRACTION:
        man, note = _tetwild(cleaned, budget, status)
        repairs.append(note)
        if man is not None:
            return Repaired(_finish(from_manifold(man)), tuple(repairs), "pytetwild")
    else:
        repairs.append(f"skipped pytetwild: {100 * sheet:.0f}% of the faces form double-sided sheets, "
                       "which its winding-number filter removes")

    budget.check(cleaned, "before solidifying")
    solid = solidify(cleaned.vertices, cleaned.faces)
    if solid is None:
        raise InputError(source, "mesh cannot be made watertight (manifold3d, hole filling, pytetwild and "
                                 "solidify all failed); export it as a closed surface")
    repairs.append(
        f"solidified: surface thickened to {2000 * solid.half_thickness:.3g} mm walls on a "
        f"{1000 * solid.grid_step:.3g} mm grid (outer surface offset by {1000 * solid.half_thickness:.3g} mm), "
        f"{solid.sealed_cells} sealed grid cells filled"
    )
    return Repaired(_finish(solid.mesh), tuple(repairs), "solidify")


def _finish(out: trimesh.Trimesh) -> trimesh.Trimesh:
    """Final checks shared by every path: watertight, outward (positive volume)."""
    out = trimesh.Trimesh(out.vertices, out.faces, process=False)
    if signed_volume(np.asarray(out.vertices), np.asarray(out.faces)) < 0:
        out.invert()
    return out
