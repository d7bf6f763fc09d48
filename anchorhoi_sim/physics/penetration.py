"""Penetration measures: human skin in the object (full mesh), human self-penetration (capsules),
and human ∩ object volume (manifold3d).

* **Human–object depth**: every human skin vertex (the visual pieces, full resolution) is moved into
  the object frame and queried against the object's visual mesh with a winding-number signed
  distance (:mod:`.kernels`); a vertex inside the object is penetrating by its distance to the
  object surface. Per frame we keep the deepest vertex, the closest approach of every body, and the
  vertices within ``support_distance`` of the surface (contact candidates for the dynamics check).
  Only those need exact distances, so the search is bounded (:func:`skin_distances`): the result is
  the same as querying every vertex without bound, in a fraction of the time.
* **Self-penetration**: every pair of human collision geoms MuJoCo would collide (contype/conaffinity,
  not excluded, not parent-child) gets an exact ``mj_geomDistance``; negative = overlap.
* **Volume**: convex hull of each human skin piece (watertight) ∩ union of the object's convex
  collision hulls, measured with manifold3d on sampled frames.
"""

from __future__ import annotations

from dataclasses import dataclass

import manifold3d
import mujoco
import numpy as np
from numpy.typing import NDArray
from anchorhoi_sim.progress import progress_bar

from anchorhoi_sim.physics.kernels import MAX_QUERY_DISTANCE, MeshDistance
from anchorhoi_sim.physics.surfaces import HumanSurface, Piece, Trajectory, to_local

#: Frames per warp launch (bounds the memory of long clips).
FRAMES_PER_LAUNCH = 32
#: m: the first search radius of every skin vertex (at least the support distance).
NEAR_SEARCH = 0.05
#: Every this-many-th vertex of a skin piece with nothing within :data:`NEAR_SEARCH` is searched
#: without bound, to bound the piece's closest approach for the search of its other vertices.
PIECE_SAMPLE = 32


@dataclass(frozen=True)
class NearPoints:
    """Human skin points within the support distance of the object at one frame (world frame)."""

    points: NDArray[np.float64]        # (K, 3) m, human vertex
    surface: NDArray[np.float64]       # (K, 3) m, closest object surface point
    normals: NDArray[np.float64]       # (K, 3) outward object normal at that point
    bodies: NDArray[np.int_]           # (K,) MuJoCo body id of the human vertex
    distance: NDArray[np.float64]      # (K,) m, signed (negative inside)


@dataclass(frozen=True)
class HumanObjectDistances:
    """Per-frame human–object distance summary."""

    depth: NDArray[np.float64]             # (T,) m, deepest human vertex inside the object (>= 0)
    deepest_body: tuple[str, ...]          # (T,) body of that vertex ("" when none is inside)
    body_names: tuple[str, ...]            # (P,) body of each skin piece
    body_distance: NDArray[np.float64]     # (T, P) m, closest signed distance of each piece
    near: tuple[NearPoints, ...]           # (T,) contact candidates

    @property
    def min_distance(self) -> NDArray[np.float64]:
        """(T,) m, closest signed human–object distance (negative = penetrating)."""
        return self.body_distance.min(axis=1) if self.body_distance.size else np.full(len(self.depth), np.inf)


def skin_distances(sdf: MeshDistance, points: NDArray[np.float64], group: NDArray[np.int_], near: float
                   ) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.int_]]:
    """Signed distances ``(N,)`` m, closest surface points ``(N, 3)`` and faces ``(N,)`` of skin vertices
    ``points`` ``(N, 3)`` (the mesh's frame), in groups ``group`` ``(N,)`` (a skin piece on one frame,
    consecutive), exact where the checks read them: every vertex within ``near`` m of the surface or
    inside the mesh, and the closest vertex of every group. The others report ``inf`` and face -1; they
    are farther than ``near`` and than their group's closest.

    1. every vertex, searched within ``near``;
    2. those inside the mesh's box with nothing that close, without bound (they may be deep inside;
       outside the box nothing is inside: :attr:`~anchorhoi_sim.physics.kernels.MeshDistance.box`);
    3. in groups with nothing within ``near``, every :data:`PIECE_SAMPLE`-th vertex without bound
       (outside the box, unsigned), then the rest within the closest distance found so far.
    """
    d, c, f = sdf.query(points, near)
    lo, hi = sdf.box
    deep = (f < 0) & np.all((points >= lo) & (points <= hi), axis=1)
    if deep.any():
        d[deep], c[deep], f[deep] = sdf.query(points[deep])
    d[f < 0] = np.inf
    if not len(d):
        return d, c, f
    start = np.flatnonzero(np.r_[True, group[1:] != group[:-1]])      # groups are consecutive
    size = np.diff(np.r_[start, len(group)])
    closest = np.repeat(np.minimum.reduceat(d, start), size)          # (N,) the group's closest so far
    left = np.flatnonzero((f < 0) & (closest >= near))
    if len(left):
        sample = (left - np.repeat(start, size)[left]) % PIECE_SAMPLE == 0
        s_idx, rest = left[sample], left[~sample]
        d[s_idx], c[s_idx], f[s_idx] = sdf.query(points[s_idx], signed=False)
        closest = np.repeat(np.minimum.reduceat(d, start), size)
        bound = closest[rest]
        d[rest], c[rest], f[rest] = sdf.query(points[rest], np.minimum(bound, MAX_QUERY_DISTANCE), signed=False)
        d[rest[f[rest] < 0]] = np.inf
    return d, c, f


def human_object_distances(model: mujoco.MjModel, traj: Trajectory, human: HumanSurface, obj: Piece,
                           support_distance: float, progress: bool = False, bounded: bool = True
                           ) -> HumanObjectDistances:
    """Signed distances of all human skin vertices to the object's full mesh, every frame
    (``bounded=False``: every vertex searched without bound, the reference :func:`skin_distances`
    reproduces)."""
    T, P = traj.num_frames, len(human.pieces)
    sdf = MeshDistance(obj.vertices, obj.faces)
    starts = np.cumsum([0] + [len(p.vertices) for p in human.pieces[:-1]]) if P else np.zeros(0, np.int64)
    piece_body = np.array([p.body for p in human.pieces], dtype=np.int64)
    names = tuple(model.body(int(b)).name for b in piece_body)
    depth = np.zeros(T)
    deepest: list[str] = [""] * T
    body_distance = np.full((T, P), np.inf)
    near: list[NearPoints] = []
    bar = progress_bar(total=T, desc="penetration (mesh)", unit="frame", enabled=progress)
    for t0 in range(0, T, FRAMES_PER_LAUNCH):
        frames = range(t0, min(T, t0 + FRAMES_PER_LAUNCH))
        world = [human.world_vertices(traj, t) for t in frames]
        local = [to_local(w, traj.xpos[t, obj.body], traj.xmat[t, obj.body]) for w, t in zip(world, frames)]
        V = human.num_vertices
        if not V:                                                   # no skin (a robot of primitives)
            d, c, f = np.zeros(0), np.zeros((0, 3)), np.zeros(0, np.int64)
        elif bounded:
            group = (np.arange(len(frames))[:, None] * P + human.owner[None, :]).ravel()   # piece on a frame
            d, c, f = skin_distances(sdf, np.concatenate(local), group, max(NEAR_SEARCH, support_distance))
        else:
            d, c, f = sdf.query(np.concatenate(local))
        for k, t in enumerate(frames):
            dt, ct, ft = d[k * V:(k + 1) * V], c[k * V:(k + 1) * V], f[k * V:(k + 1) * V]
            if V:
                body_distance[t] = np.minimum.reduceat(dt, starts)
                i = int(np.argmin(dt))
                if dt[i] < 0:
                    depth[t] = -dt[i]
                    deepest[t] = names[human.owner[i]]
            sel = np.flatnonzero((dt <= support_distance) & (ft >= 0))
            R, p = traj.xmat[t, obj.body], traj.xpos[t, obj.body]
            near.append(NearPoints(world[k][sel], ct[sel] @ R.T + p, sdf.face_normals[ft[sel]] @ R.T,
                                   piece_body[human.owner[sel]], dt[sel]))
        bar.update(len(frames))
    bar.close()
    return HumanObjectDistances(depth, tuple(deepest), names, body_distance, tuple(near))


# --------------------------------------------------------------------------- self-penetration

def collidable_human_pairs(model: mujoco.MjModel, human_bodies: list[int]) -> list[tuple[int, int]]:
    """Pairs of human collision geoms (``*_col``) MuJoCo's broadphase filters would let collide."""
    bodies = set(human_bodies)
    geoms = [g for g in range(model.ngeom) if model.geom_bodyid[g] in bodies and model.geom(g).name.endswith("_col")]
    excluded = set()
    for s in model.exclude_signature:
        excluded.add((int(s) >> 16, int(s) & 0xFFFF))
    filter_parent = not (model.opt.disableflags & mujoco.mjtDisableBit.mjDSBL_FILTERPARENT)
    pairs = []
    for i, g1 in enumerate(geoms):
        for g2 in geoms[i + 1:]:
            b1, b2 = int(model.geom_bodyid[g1]), int(model.geom_bodyid[g2])
            if b1 == b2 or (b1, b2) in excluded or (b2, b1) in excluded:
                continue
            if not ((model.geom_contype[g1] & model.geom_conaffinity[g2]) or
                    (model.geom_contype[g2] & model.geom_conaffinity[g1])):
                continue
            w1, w2 = int(model.body_weldid[b1]), int(model.body_weldid[b2])
            p1, p2 = int(model.body_weldid[model.body_parentid[w1]]), int(model.body_weldid[model.body_parentid[w2]])
            if filter_parent and ((p1 == w2 and w2 != 0) or (p2 == w1 and w1 != 0)):
                continue
            pairs.append((g1, g2))
    return pairs


@dataclass(frozen=True)
class SelfPenetration:
    depth: NDArray[np.float64]        # (T,) m, deepest capsule overlap (>= 0)
    pair: tuple[str, ...]             # (T,) "geom1/geom2" of that overlap ("" when none)
    num_pairs: int                    # pairs tested per frame


def self_penetration(model: mujoco.MjModel, qpos: NDArray[np.float64], human_bodies: list[int],
                     progress: bool = False) -> SelfPenetration:
    """Deepest overlap of collidable human collision geoms per frame (exact ``mj_geomDistance``)."""
    pairs = collidable_human_pairs(model, human_bodies)
    data = mujoco.MjData(model)
    T = len(qpos)
    depth = np.zeros(T)
    which = [""] * T
    for t in progress_bar(range(T), desc="self-penetration", unit="frame", enabled=progress):
        data.qpos[:] = qpos[t]
        mujoco.mj_kinematics(model, data)
        for g1, g2 in pairs:
            dist = mujoco.mj_geomDistance(model, data, g1, g2, 0.01, None)
            if -dist > depth[t]:
                depth[t] = -dist
                which[t] = f"{model.geom(g1).name}/{model.geom(g2).name}"
    return SelfPenetration(depth, tuple(which), len(pairs))


# --------------------------------------------------------------------------- volume

def _affine(pos: NDArray[np.float64], mat: NDArray[np.float64]) -> NDArray[np.float64]:
    return np.hstack([mat, pos.reshape(3, 1)])


def _aabb(points: NDArray[np.float64]) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    return points.min(axis=0), points.max(axis=0)


def penetration_volume(traj: Trajectory, human: HumanSurface, hulls: list[Piece], frames: list[int],
                       progress: bool = False) -> NDArray[np.float64]:
    """``(len(frames),)`` m^3: union of the human pieces' convex hulls ∩ union of the object hulls."""
    if not hulls or not human.pieces:
        return np.zeros(len(frames))
    obj_body = hulls[0].body
    obj_local = manifold3d.Manifold.batch_boolean(
        [manifold3d.Manifold.hull_points(h.vertices) for h in hulls], manifold3d.OpType.Add)
    obj_pts = np.concatenate([h.vertices for h in hulls])
    piece_hulls = [manifold3d.Manifold.hull_points(p.vertices) for p in human.pieces]
    out = np.zeros(len(frames))
    for k, t in enumerate(progress_bar(frames, desc="penetration volume", unit="frame", enabled=progress)):
        po, Ro = traj.xpos[t, obj_body], traj.xmat[t, obj_body]
        lo, hi = _aabb(obj_pts @ Ro.T + po)
        selected = []
        for piece, hull in zip(human.pieces, piece_hulls):
            pw = piece.vertices @ traj.xmat[t, piece.body].T + traj.xpos[t, piece.body]
            plo, phi = _aabb(pw)
            if np.all(plo <= hi) and np.all(phi >= lo):
                selected.append(hull.transform(_affine(traj.xpos[t, piece.body], traj.xmat[t, piece.body])))
        if not selected:
            continue
        body = manifold3d.Manifold.batch_boolean(selected, manifold3d.OpType.Add) if len(selected) > 1 else selected[0]
        inter = body ^ obj_local.transform(_affine(po, Ro))
        out[k] = max(0.0, float(inter.volume()))
    return out
