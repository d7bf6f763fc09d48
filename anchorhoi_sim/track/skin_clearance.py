"""Skin clearance: a last pass that lifts the human's skin out of the object's visual mesh.

The solves keep the human's collision hulls out of the object's collision hulls. Neither is the
surface a user sees: the skin (the visual pieces, full resolution) bulges past its body's hull where
two pieces meet (the band round a knee or a hip), and a scanned object's visual mesh has concave
parts its hulls bridge or cut. Where the hulls just touch, a few millimetres of skin can end inside
the object's mesh, and the check (:mod:`anchorhoi_sim.physics.checks`, ``human_object_penetration``)
measures exactly that.

This pass measures every skin vertex against the object's visual mesh with the check's own signed
distance (winding number, :class:`~anchorhoi_sim.physics.kernels.MeshDistance`). On each frame where
a vertex is inside by more than ``tolerance``, it takes damped Gauss-Newton steps on the human's
dofs (the object does not move): every vertex inside is pushed along its outward direction to
``margin`` outside, while every human body origin is kept near where the solve put it (weight
``keep``, at most ``max_move`` away), so the joints next to the contact move and the rest of the pose
stays; the engaged contacts' human points stay, and no skin sinks lower into the floor than the
solve had it. Steps respect the joint limits. The corrections then ease over two frames either side
(:meth:`SkinClearance._eased`); frames farther from a corrected one come back bit for bit.

A signed distance changes no faster than its point moves, so a vertex's distance at one pose, less
how far it has moved since, bounds it at the next: the sweep over the frames and each frame's
descent query only the vertices that may be near (most of the skin of a body that carries a chair
is inside the chair's box but nowhere near its slats).
"""

from __future__ import annotations

from dataclasses import dataclass

import mujoco
import numpy as np
from numpy.typing import NDArray

from anchorhoi_sim.physics.kernels import MeshDistance
from anchorhoi_sim.physics.surfaces import HumanSurface, human_pieces, object_surface
from anchorhoi_sim.progress import progress_bar
from anchorhoi_sim.track.problem import Layout
from anchorhoi_sim.track.settings import ClearanceSettings

#: m: a frame whose deepest skin vertex is no deeper than this is done.
DONE_DEPTH = 1e-4
#: Weight of keeping the skin above the floor (or no lower than the solve had it), the pushes out
#: of the object weighing 1.
FLOOR_WEIGHT = 10.0
#: m: no step may take the skin this much lower than that.
FLOOR_SLACK = 5e-4
#: Weights by which a frame's correction reaches the frames 2 and 1 before it, itself, and 1 and 2
#: after it (:meth:`SkinClearance._eased`).
EASE = (0.25, 0.5, 1.0, 0.5, 0.25)
#: Halvings of a step that does not lower the cost before a frame's descent stops.
HALVINGS = 4


@dataclass(frozen=True)
class ClearanceReport:
    """What the pass did (depths in metres, deepest skin vertex inside the object per frame)."""

    frames: tuple[int, ...]               # frames it moved
    depth_before: NDArray[np.float64]     # (T,) m, >= 0
    depth_after: NDArray[np.float64]      # (T,) m, >= 0


@dataclass
class DistanceBound:
    """Lower bounds of every skin vertex's signed distance (m): ``low[i]`` is exact (or the distance
    to the object's box) with the vertex at ``at[i]`` (object frame); at another position it is at
    least ``low[i]`` less how far the vertex is from ``at[i]``."""

    low: NDArray[np.float64]              # (V,) m
    at: NDArray[np.float64]               # (V, 3) m, object frame

    def may_be_below(self, local: NDArray[np.float64], level: float) -> NDArray[np.int_]:
        """Vertices (object-frame positions ``local`` ``(V, 3)``) whose distance may be below ``level``."""
        return np.flatnonzero(self.low - np.linalg.norm(local - self.at, axis=1) < level)


@dataclass(frozen=True)
class Pushes:
    """The rows of one pose: vertex ``sel[i]`` at world point ``pts[i]`` should move ``need[i]`` (m)
    along ``n[i]`` (weights folded into both)."""

    sel: NDArray[np.int_]                 # (K,)
    pts: NDArray[np.float64]              # (K, 3) m, world
    n: NDArray[np.float64]                # (K, 3)
    need: NDArray[np.float64]             # (K,) m
    deepest: float                        # m, deepest skin inside the object (>= 0)
    sink: float                           # m, deepest skin below the floor height (>= 0)
    x: NDArray[np.float64]                # (B, 3) m, human body origins
    held: NDArray[np.float64]             # (A, 3) m, the engaged contacts' human points

    def cost(self, x0: NDArray[np.float64], held0: NDArray[np.float64], keep: float, hold: float) -> float:
        """The pushes' squares, ``keep`` times the squared body-origin moves from ``x0`` and ``hold``
        times the squared contact-point moves from ``held0``."""
        return float(np.sum(self.need ** 2) + keep * np.sum((self.x - x0) ** 2)
                     + hold * np.sum((self.held - held0) ** 2))


@dataclass(frozen=True)
class EngagedContacts:
    """Anchor contacts' human points (body ids ``(P,)``, points in their bodies' frames ``(P, 3)``) and
    the frames each is engaged on (``weight`` ``(T, P)``, engaged where > 0)."""

    bodies: NDArray[np.int_]
    points: NDArray[np.float64]
    weight: NDArray[np.float64]

    def at(self, t: int) -> list[tuple[int, NDArray[np.float64]]]:
        """(body id, point) of the contacts engaged at frame ``t``."""
        return [(int(b), p) for b, p, w in zip(self.bodies, self.points, self.weight[t]) if w > 0]


class SkinClearance:
    """The human's skin and the object's visual mesh of one scene, ready to measure and clear poses."""

    def __init__(self, model: mujoco.MjModel, layout: Layout) -> None:
        self.model, self.layout = model, layout
        self.data = mujoco.MjData(model)
        self.surface = HumanSurface.from_pieces(human_pieces(model, list(layout.human_bodies)))
        obj = object_surface(model)
        self.sdf = MeshDistance(obj.vertices, obj.faces)
        pieces = self.surface.pieces
        piece_bodies = np.array([p.body for p in pieces], dtype=np.int64)
        self.vertex_body = piece_bodies[self.surface.owner] if pieces else np.zeros(0, np.int64)
        ends = np.cumsum([len(p.vertices) for p in pieces]).tolist()
        #: (body, first vertex, end) of each piece's run in the stacked vertices
        self.runs = [(int(b), e - len(p.vertices), e) for b, p, e in zip(piece_bodies, pieces, ends)]
        #: (V, 3) m, every skin vertex in its body's frame, stacked piece by piece
        self.body_vertices = np.concatenate([p.vertices for p in pieces]) if pieces else np.zeros((0, 3))

    # ------------------------------------------------------------------ measuring
    def depths(self, qpos: NDArray[np.float64]) -> NDArray[np.float64]:
        """``(T,)`` m: the deepest skin vertex inside the object at every row of ``qpos`` (0 when none)."""
        out = np.zeros(len(qpos))
        bound = None
        for t, q in enumerate(qpos):
            out[t], bound = self._depth(q, bound)
        return out

    def _depth(self, q: NDArray[np.float64], bound: DistanceBound | None) -> tuple[float, DistanceBound | None]:
        """The deepest skin vertex inside the object at pose ``q`` (m, >= 0), and ``bound`` updated
        with the vertices it had to query (a new one from every vertex when None)."""
        if not self.surface.num_vertices:
            return 0.0, bound
        local = self._skin_local(q)
        if bound is None:
            bound = DistanceBound(self._signed(local, 0.0)[0], local)
        else:
            ask = bound.may_be_below(local, DONE_DEPTH)
            if len(ask):
                bound.low[ask], bound.at[ask] = self._signed(local[ask], 0.0)[0], local[ask]
        inside = bound.may_be_below(local, 0.0)               # exact where it matters: just queried
        return max(0.0, -float(bound.low[inside].min(initial=0.0))), bound

    def _signed(self, local: NDArray[np.float64], reach: float):
        """Signed distances ``(N,)``, closest points ``(N, 3)`` and faces ``(N,)`` of object-frame points.
        Points outside the mesh's box by more than ``reach`` are not queried: their distance is their
        distance to the box (a lower bound), their face -1."""
        n = len(local)
        dist, closest, face = np.full(n, np.inf), np.zeros((n, 3)), np.full(n, -1, np.int64)
        if not n:
            return dist, closest, face
        lo, hi = self.sdf.box                                  # skin outside it is outside the object
        dist = np.linalg.norm(np.maximum(np.maximum(lo - local, local - hi), 0.0), axis=1)
        near = np.flatnonzero(dist <= reach)
        if len(near):
            dist[near], closest[near], face[near] = self.sdf.query(local[near])
        return dist, closest, face

    def _skin_local(self, q: NDArray[np.float64]) -> NDArray[np.float64]:
        """``(V, 3)`` skin vertices in the object's frame at pose ``q`` (kinematics and ``mj_comPos`` run
        on ``self.data``, for the Jacobians)."""
        m, d = self.model, self.data
        d.qpos[:] = q
        mujoco.mj_kinematics(m, d)
        mujoco.mj_comPos(m, d)
        xmat = d.xmat.reshape(-1, 3, 3)
        ob = self.layout.object_body
        out = np.empty((len(self.vertex_body), 3))
        for (b, start, end), piece in zip(self.runs, self.surface.pieces):
            R = xmat[ob].T @ xmat[b]                          # body frame -> object frame
            out[start:end] = piece.vertices @ R.T + xmat[ob].T @ (d.xpos[b] - d.xpos[ob])
        return out

    def _near_skin(self, q: NDArray[np.float64], near: float, bound: DistanceBound):
        """At pose ``q``: the skin vertices with a signed distance below ``near`` (those ``bound`` leaves
        possible are queried): their indices, world points, outward unit directions to the closest
        surface point (world) and signed distances (m, negative inside)."""
        local = self._skin_local(q)
        idx = bound.may_be_below(local, near)
        local = local[idx]
        dist, closest, face = self._signed(local, near)
        keep = dist < near
        idx, local, dist, closest, face = idx[keep], local[keep], dist[keep], closest[keep], face[keep]
        out = closest - local                                  # object frame, towards the surface
        norm = np.linalg.norm(out, axis=1, keepdims=True)
        toward = np.where(dist[:, None] < 0, out, -out) / np.maximum(norm, 1e-12)
        flat = norm[:, 0] < 1e-9                               # on the surface: the face's normal
        toward[flat] = self.sdf.face_normals[np.maximum(face[flat], 0)]
        ob = self.layout.object_body
        R, p = self.data.xmat[ob].reshape(3, 3), self.data.xpos[ob]
        return idx, local @ R.T + p, toward @ R.T, dist

    def _below(self, level: float):
        """At the pose in ``self.data``: the skin vertices below the floor height ``level`` (world z, m):
        their indices, world points and how far they are below it (m)."""
        d = self.data
        xmat = d.xmat.reshape(-1, 3, 3)
        z = np.empty(len(self.vertex_body))
        for (b, start, end), piece in zip(self.runs, self.surface.pieces):
            z[start:end] = piece.vertices @ xmat[b][2] + d.xpos[b][2]
        idx = np.flatnonzero(z < level)
        b = self.vertex_body[idx]
        pts = np.einsum("vij,vj->vi", xmat[b], self.body_vertices[idx]) + d.xpos[b]
        return idx, pts, level - z[idx]

    # ------------------------------------------------------------------ clearing
    def clear_frame(self, q: NDArray[np.float64], settings: ClearanceSettings, bound: DistanceBound | None = None,
                    contacts: list[tuple[int, NDArray[np.float64]]] = ()) -> tuple[NDArray[np.float64], float]:
        """One pose ``(nq,)`` with its skin pushed out of the object (a copy), and its deepest skin
        vertex inside the object after (m, >= 0). ``bound`` (valid at any pose) spares queries;
        ``contacts``: (body id, point in its frame) of the contacts engaged at this frame, held.

        Gauss-Newton from ``q`` on ``sum (margin - d_i)^2`` over the skin vertices nearer than
        ``margin`` (``d`` signed, negative inside; each moves along its outward direction to the
        closest surface point) plus ``keep * sum |x_b - x_b(q)|^2`` over the human body origins, and
        the floor: no skin lower than at ``q`` (or than z = 0 if higher; :data:`FLOOR_WEIGHT`). A
        step that does not lower it, with every body within ``max_move`` of its start and no skin
        more than :data:`FLOOR_SLACK` below that floor, is halved (up to :data:`HALVINGS` times),
        else the descent stops: a limb across a part thinner than it is
        deep has vertices nearer either face, and the pass leaves it rather than jump it. The pose
        kept is the one whose deepest vertex is least deep (a step may lower the sum and still take
        the deepest vertex deeper)."""
        m, d, lay = self.model, self.data, self.layout
        dofs, bodies = lay.human_dofs, lay.human_bodies
        jt, jr = np.zeros((3, m.nv)), np.zeros((3, m.nv))
        if bound is None:
            local = self._skin_local(q)
            bound = DistanceBound(self._signed(local, 0.0)[0], local)

        q = np.array(q, dtype=float, copy=True)
        self._skin_local(q)
        floor = min(0.0, float(np.min(self._below(np.inf)[1][:, 2], initial=0.0)))   # the solve's lowest skin
        state = self._pushes(q, settings.margin, bound, floor, contacts)
        x0, held0 = state.x, state.held
        cost = state.cost(x0, held0, settings.keep, settings.hold)
        jp = np.zeros((3, m.nv))
        best, best_deepest = q, state.deepest
        for _ in range(settings.iterations):
            if state.deepest <= DONE_DEPTH:
                break
            sel, pts, n, need = state.sel, state.pts, state.n, state.need
            if len(sel) > settings.max_vertices:                 # the farthest from where they must be
                pick = np.argsort(-need)[:settings.max_vertices]
                sel, pts, n, need = sel[pick], pts[pick], n[pick], need[pick]
            self._skin_local(q)                                   # the Jacobians at q
            owner = self.vertex_body[sel]
            rows = np.empty((len(sel), len(dofs)))
            keep_rows = np.empty((3 * len(bodies), len(dofs)))
            for k, b in enumerate(bodies):
                mujoco.mj_jacBody(m, d, jt, jr, int(b))
                keep_rows[3 * k:3 * k + 3] = jt[:, dofs]
                mine = owner == b
                if mine.any():                                    # n . (v_b + w x r)
                    r = pts[mine] - d.xpos[b]
                    rows[mine] = n[mine] @ jt[:, dofs] + np.cross(r, n[mine]) @ jr[:, dofs]
            hold_rows = np.zeros((3 * len(contacts), len(dofs)))
            for k, ((b, _), point) in enumerate(zip(contacts, state.held)):
                mujoco.mj_jac(m, d, jp, None, point, b)
                hold_rows[3 * k:3 * k + 3] = jp[:, dofs]
            H = (rows.T @ rows + settings.keep * keep_rows.T @ keep_rows
                 + settings.hold * hold_rows.T @ hold_rows + settings.damping * np.eye(len(dofs)))
            g = (rows.T @ need - settings.keep * keep_rows.T @ (state.x - x0).reshape(-1)
                 - settings.hold * hold_rows.T @ (state.held - held0).reshape(-1))
            step = np.linalg.solve(H, g)
            step *= min(1.0, settings.max_step / max(float(np.abs(step).max()), 1e-12))
            for _halving in range(HALVINGS + 1):
                trial = q.copy()
                v = np.zeros(m.nv)
                v[dofs] = step
                mujoco.mj_integratePos(m, trial, v, 1.0)
                trial[lay.hinge_qpos] = np.clip(trial[lay.hinge_qpos], lay.hinge_lo, lay.hinge_hi)
                trial_state = self._pushes(trial, settings.margin, bound, floor, contacts)
                trial_cost = trial_state.cost(x0, held0, settings.keep, settings.hold)
                moved = float(np.linalg.norm(trial_state.x - x0, axis=1).max())
                if trial_cost < cost and moved <= settings.max_move and trial_state.sink <= FLOOR_SLACK:
                    break
                step = step / 2
            else:
                break
            q, cost, state = trial, trial_cost, trial_state
            if state.deepest < best_deepest:
                best, best_deepest = q, state.deepest
        return best, best_deepest

    def _pushes(self, q: NDArray[np.float64], margin: float, bound: DistanceBound, floor: float,
                contacts: list[tuple[int, NDArray[np.float64]]] = ()) -> "Pushes":
        """At pose ``q``: every skin vertex nearer the object than ``margin`` pushed along its outward
        direction to ``margin`` outside, and every vertex below the floor height ``floor`` pushed up
        to it (weight :data:`FLOOR_WEIGHT`)."""
        sel, pts, n, dist = self._near_skin(q, margin, bound)
        low, low_pts, low_need = self._below(floor)
        firm = np.sqrt(FLOOR_WEIGHT)
        return Pushes(np.concatenate([sel, low]), np.concatenate([pts, low_pts]),
                      np.concatenate([n, np.tile([0.0, 0.0, firm], (len(low), 1))]),
                      np.concatenate([margin - dist, firm * low_need]),
                      max(0.0, -float(dist.min(initial=0.0))), float(low_need.max(initial=0.0)),
                      self.data.xpos[self.layout.human_bodies].copy(),
                      np.array([self.data.xmat[b].reshape(3, 3) @ v + self.data.xpos[b] for b, v in contacts])
                      .reshape(-1, 3))


    def clear(self, qpos: NDArray[np.float64], settings: ClearanceSettings, progress: bool = False,
              contacts: "EngagedContacts | None" = None) -> tuple[NDArray[np.float64], ClearanceReport]:
        """``qpos`` ``(T, nq)`` with the skin pushed out of the object on every frame deeper than the
        tolerance (holding the ``contacts`` engaged there), and what was done."""
        T = len(qpos)
        cleared = np.array(qpos, dtype=float, copy=True)
        before = np.zeros(T)
        bound = None
        for t in progress_bar(range(T), desc="skin clearance", unit="frame", enabled=progress):
            before[t], bound = self._depth(qpos[t], bound)
            if before[t] > settings.tolerance and settings.iterations > 0:
                held = contacts.at(t) if contacts is not None else []
                cleared[t] = self.clear_frame(qpos[t], settings, bound, held)[0]
        out = self._eased(qpos, cleared)
        moved = np.flatnonzero(np.any(out != qpos, axis=1))
        after = before.copy()
        after[moved] = self.depths(out[moved])
        for t in moved[after[moved] > settings.tolerance]:    # easing took back too much: once more
            held = contacts.at(t) if contacts is not None else []
            out[t], after[t] = self.clear_frame(out[t], settings, None, held)
        return out, ClearanceReport(tuple(int(t) for t in moved), before, after)

    def _eased(self, qpos: NDArray[np.float64], cleared: NDArray[np.float64]) -> NDArray[np.float64]:
        """``qpos`` with the frames' corrections (``cleared - qpos``, in the tangent space) spread over
        their neighbours by :data:`EASE` and divided by the weight of the corrected frames that
        reach each frame (at least 1): a stretch of corrected frames keeps about its corrections, a
        lone one keeps its own and its neighbours ease in and out of it, and frame-to-frame
        differences between corrections are smoothed (each frame's descent stops where it stops)."""
        m, dofs = self.model, self.layout.human_dofs
        T = len(qpos)
        step = np.zeros((T, m.nv))
        for t in np.flatnonzero(np.any(cleared != qpos, axis=1)):
            mujoco.mj_differentiatePos(m, step[t], 1.0, qpos[t], cleared[t])
        if not step.any():
            return cleared
        corrected = np.any(step != 0, axis=1).astype(float)
        k = len(EASE) // 2
        spread = np.zeros_like(step)
        weight = np.zeros(T)
        for j, w in enumerate(EASE):
            shift = j - k
            src = slice(max(0, -shift), T - max(0, shift))
            dst = slice(max(0, shift), T - max(0, -shift))
            spread[dst] += w * step[src]
            weight[dst] += w * corrected[src]
        spread /= np.maximum(weight, 1.0)[:, None]
        out = np.array(qpos, dtype=float, copy=True)
        for t in np.flatnonzero(np.any(spread != 0, axis=1)):
            v = np.zeros(m.nv)
            v[dofs] = spread[t, dofs]
            mujoco.mj_integratePos(m, out[t], v, 1.0)
        lay = self.layout
        out[:, lay.hinge_qpos] = np.where(np.any(spread != 0, axis=1)[:, None],
                                          np.clip(out[:, lay.hinge_qpos], lay.hinge_lo, lay.hinge_hi),
                                          out[:, lay.hinge_qpos])
        return out


def clear_skin(model: mujoco.MjModel, layout: Layout, qpos: NDArray[np.float64], settings: ClearanceSettings,
               progress: bool = False, contacts: EngagedContacts | None = None
               ) -> tuple[NDArray[np.float64], ClearanceReport | None]:
    """:meth:`SkinClearance.clear` on a scene; ``qpos`` as it is (and no report) when the pass is off
    or the scene has no human skin or no object mesh to measure."""
    has_mesh = any(model.geom_type[g] == mujoco.mjtGeom.mjGEOM_MESH and model.geom_bodyid[g] == layout.object_body
                   for g in range(model.ngeom))
    if settings.iterations == 0 or not has_mesh:
        return qpos, None
    clearance = SkinClearance(model, layout)
    if not clearance.surface.num_vertices:
        return qpos, None
    return clearance.clear(qpos, settings, progress, contacts)
