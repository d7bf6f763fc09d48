"""Skin clearance: a last pass that lifts the human's skin out of the object's visual mesh.

The solves keep the human's collision hulls out of the object's collision hulls. Neither is the
surface a user sees: the skin (the visual pieces, full resolution) bulges past its body's hull where
two pieces meet (the ring round a knee or a hip), and the object's visual mesh has concave corners
its hulls bridge or cut. Where the hulls just touch, a few millimetres of skin can end inside the
object's mesh, and the check (:mod:`anchorhoi_sim.physics.checks`, ``human_object_penetration``)
measures exactly that.

This pass measures every skin vertex against the object's visual mesh with the check's own signed
distance (winding number, :class:`~anchorhoi_sim.physics.kernels.MeshDistance`). On each frame where
a vertex is inside by more than ``tolerance``, it takes a few Gauss-Newton steps on the human's joints
(the object does not move): every vertex inside is pushed along the surface's outward direction to
``margin`` outside, while every human body origin is kept near where the solve put it (weight
``keep``), so the joints next to the contact move and the rest of the pose stays. Steps respect the
joint limits. Frames without penetration are returned unchanged, bit for bit.
"""

from __future__ import annotations

from dataclasses import dataclass

import mujoco
import numpy as np
from numpy.typing import NDArray

from anchorhoi_sim.physics.kernels import MeshDistance
from anchorhoi_sim.progress import progress_bar
from anchorhoi_sim.physics.surfaces import HumanSurface, human_pieces, object_surface, to_local, trajectory
from anchorhoi_sim.track.problem import Layout
from anchorhoi_sim.track.settings import ClearanceSettings

#: Frames per signed-distance launch when screening the sequence.
FRAMES_PER_QUERY = 32



@dataclass(frozen=True)
class ClearanceReport:
    """What the pass did (depths in metres, deepest skin vertex inside the object per frame)."""

    frames: tuple[int, ...]               # frames it moved
    depth_before: NDArray[np.float64]     # (T,) m, >= 0
    depth_after: NDArray[np.float64]      # (T,) m, >= 0

    def summary(self) -> str:
        if not self.frames:
            return "skin clearance: no skin inside the object beyond the tolerance"
        return (f"skin clearance: {len(self.frames)} frame(s) moved, deepest skin in the object "
                f"{1000 * self.depth_before.max():.1f} -> {1000 * self.depth_after.max():.1f} mm")


class SkinClearance:
    """The human's skin and the object's visual mesh of one scene, ready to measure and clear poses."""

    def __init__(self, model: mujoco.MjModel, layout: Layout) -> None:
        self.model, self.layout = model, layout
        self.data = mujoco.MjData(model)
        self.surface = HumanSurface.from_pieces(human_pieces(model, list(layout.human_bodies)))
        obj = object_surface(model)
        self.sdf = MeshDistance(obj.vertices, obj.faces)
        #: object frame box round the mesh: a point outside it by more than the query's reach is outside
        self.box = (obj.vertices.min(axis=0), obj.vertices.max(axis=0)) if len(obj.vertices) else None
        self.bodies = np.array([p.body for p in self.surface.pieces], dtype=np.int64)
        self.vertex_body = self.bodies[self.surface.owner] if self.surface.num_vertices else np.zeros(0, np.int64)
        self.local = (np.concatenate([p.vertices for p in self.surface.pieces]) if self.surface.pieces
                      else np.zeros((0, 3)))

    # ------------------------------------------------------------------ measuring
    def depths(self, qpos: NDArray[np.float64]) -> NDArray[np.float64]:
        """``(T,)`` m: the deepest skin vertex inside the object at every row of ``qpos`` (0 when none)."""
        T = len(qpos)
        out = np.zeros(T)
        if not self.surface.num_vertices:
            return out
        traj = trajectory(self.model, qpos, 30.0)
        ob, V = self.layout.object_body, self.surface.num_vertices
        for t0 in range(0, T, FRAMES_PER_QUERY):
            frames = range(t0, min(T, t0 + FRAMES_PER_QUERY))
            pts = np.stack([to_local(self.surface.world_vertices(traj, t), traj.xpos[t, ob], traj.xmat[t, ob])
                            for t in frames])
            d = self._signed(pts.reshape(-1, 3), 0.0)[0].reshape(len(frames), V)
            out[t0:t0 + len(frames)] = np.maximum(-d.min(axis=1), 0.0)
        return out

    def _signed(self, local: NDArray[np.float64], reach: float):
        """Signed distances ``(N,)``, closest points ``(N, 3)`` and faces ``(N,)`` of object-frame points;
        points outside the mesh's box by more than ``reach`` are not queried (distance +inf, face -1)."""
        n = len(local)
        dist, closest, face = np.full(n, np.inf), np.zeros((n, 3)), np.full(n, -1, np.int64)
        if self.box is None or not n:
            return dist, closest, face
        lo, hi = self.box
        near = np.flatnonzero(np.all((local >= lo - reach) & (local <= hi + reach), axis=1))
        if len(near):
            dist[near], closest[near], face[near] = self.sdf.query(local[near])
        return dist, closest, face

    def _near_skin(self, q: NDArray[np.float64], near: float, among: NDArray[np.int_] | None = None):
        """At pose ``q`` (kinematics and ``mj_comPos`` run on ``self.data``): the skin vertices (of
        ``among``, default all) with a signed distance below ``near``: their indices, world points,
        outward unit directions to the closest surface point (world) and signed distances (m,
        negative inside)."""
        m, d = self.model, self.data
        d.qpos[:] = q
        mujoco.mj_kinematics(m, d)
        mujoco.mj_comPos(m, d)                               # the Jacobians read what this fills
        idx = np.arange(len(self.vertex_body)) if among is None else among
        body = self.vertex_body[idx]
        xmat = d.xmat.reshape(-1, 3, 3)
        world = np.einsum("bij,bj->bi", xmat[body], self.local[idx]) + d.xpos[body]
        R, p = self._object_pose()
        local = (world - p) @ R
        dist, closest, face = self._signed(local, near)
        keep = np.flatnonzero(dist < near)
        sel, world, local, dist, closest, face = idx[keep], world[keep], local[keep], dist[keep], closest[keep], face[keep]
        out = closest - local                                  # object frame, towards the surface
        norm = np.linalg.norm(out, axis=1, keepdims=True)
        toward = np.where(dist[:, None] < 0, out, -out) / np.maximum(norm, 1e-12)
        flat = norm[:, 0] < 1e-9                               # on the surface: the face's normal
        toward[flat] = self.sdf.face_normals[np.maximum(face[flat], 0)]
        return sel, world, toward @ R.T, dist

    def _object_pose(self) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        ob = self.layout.object_body
        return self.data.xmat[ob].reshape(3, 3).copy(), self.data.xpos[ob].copy()

    # ------------------------------------------------------------------ clearing
    def clear_frame(self, q: NDArray[np.float64], settings: ClearanceSettings) -> NDArray[np.float64]:
        """One pose ``(nq,)`` with its skin pushed out of the object (a copy).

        Gauss-Newton from ``q`` on ``sum (margin - d_i)^2`` over the skin vertices nearer than
        ``margin`` (``d`` signed, negative inside; each moves along its outward direction to the
        closest surface point) plus ``keep * sum |x_b - x_b(q)|^2`` over the human body origins, so
        the joints next to the skin move and the rest of the pose stays. A step that does not lower
        it is halved (up to four times), else the descent stops: a limb across a part thinner than
        it is deep has vertices nearer either face, and the pass leaves it rather than jump it."""
        m, d, lay = self.model, self.data, self.layout
        dofs, bodies = lay.human_dofs, lay.human_bodies
        reg = np.full(len(dofs), settings.damping)
        jt, jr = np.zeros((3, m.nv)), np.zeros((3, m.nv))
        x0 = None
        # no body moves farther than max_move, so skin farther than that now cannot come near
        among = self._near_skin(q, settings.margin + settings.max_move)[0]

        def evaluate(qq):
            sel, pts, n, dist = self._near_skin(qq, settings.margin, among)
            x = d.xpos[bodies].copy()
            need = settings.margin - dist
            cost = float(np.sum(need ** 2)) + (settings.keep * float(np.sum((x - x0) ** 2)) if x0 is not None else 0.0)
            return cost, (sel, pts, n, need, dist, x)

        q = np.array(q, dtype=float, copy=True)
        cost, state = evaluate(q)
        x0 = state[-1]
        # the descent lowers the sum of squares; a step may still take the deepest vertex deeper:
        # the pose kept is the one whose deepest vertex is least deep (the start if none is better)
        best, best_deepest = q, float(state[4].min(initial=0.0))
        for _ in range(settings.iterations):
            sel, pts, n, need, dist, x = state
            if not len(sel) or dist.min() >= 0.0:              # no skin inside
                break
            if len(sel) > settings.max_vertices:                 # the deepest ones
                pick = np.argsort(dist)[:settings.max_vertices]
                sel, pts, n, need = sel[pick], pts[pick], n[pick], need[pick]
            d.qpos[:] = q                                         # the Jacobians at q
            mujoco.mj_kinematics(m, d)
            mujoco.mj_comPos(m, d)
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
            H = rows.T @ rows + settings.keep * keep_rows.T @ keep_rows + np.diag(reg)
            g = rows.T @ need - settings.keep * keep_rows.T @ (x - x0).reshape(-1)
            step = np.linalg.solve(H, g)
            step *= min(1.0, settings.max_step / max(float(np.abs(step).max()), 1e-12))
            for _halving in range(5):
                trial = q.copy()
                v = np.zeros(m.nv)
                v[dofs] = step
                mujoco.mj_integratePos(m, trial, v, 1.0)
                trial[lay.hinge_qpos] = np.clip(trial[lay.hinge_qpos], lay.hinge_lo, lay.hinge_hi)
                trial_cost, trial_state = evaluate(trial)
                moved = float(np.linalg.norm(trial_state[-1] - x0, axis=1).max())
                if trial_cost < cost and moved <= settings.max_move:
                    break
                step = step / 2
            else:
                break                                             # no step lowers it: done
            q, cost, state = trial, trial_cost, trial_state
            if (deepest := float(state[4].min(initial=0.0))) > best_deepest:
                best, best_deepest = q, deepest
        return best

    def clear(self, qpos: NDArray[np.float64], settings: ClearanceSettings,
              progress: bool = False) -> tuple[NDArray[np.float64], ClearanceReport]:
        """``qpos`` ``(T, nq)`` with the skin pushed out of the object on every frame deeper than the
        tolerance, and what was done."""
        before = self.depths(qpos)
        frames = np.flatnonzero(before > settings.tolerance) if settings.iterations > 0 else np.zeros(0, int)
        out = np.array(qpos, dtype=float, copy=True)
        for t in progress_bar(frames, desc="skin clearance", unit="frame", enabled=progress):
            out[t] = self.clear_frame(out[t], settings)
        after = before.copy()
        if len(frames):
            after[frames] = self.depths(out[frames])
        moved = tuple(int(t) for t in frames if np.any(out[t] != qpos[t]))
        return out, ClearanceReport(moved, before, after)


def clear_skin(model: mujoco.MjModel, layout: Layout, qpos: NDArray[np.float64], settings: ClearanceSettings,
               progress: bool = False) -> tuple[NDArray[np.float64], ClearanceReport | None]:
    """:meth:`SkinClearance.clear` on a scene; ``qpos`` as it is (and no report) when the pass is off
    or the scene has no human skin or no object mesh to measure."""
    has_mesh = any(model.geom_type[g] == mujoco.mjtGeom.mjGEOM_MESH and model.geom_bodyid[g] == layout.object_body
                   for g in range(model.ngeom))
    if settings.iterations == 0 or not has_mesh:
        return qpos, None
    clearance = SkinClearance(model, layout)
    if not clearance.surface.num_vertices:
        return qpos, None
    return clearance.clear(qpos, settings, progress)
