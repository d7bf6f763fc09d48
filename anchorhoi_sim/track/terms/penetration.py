"""Penetration: human collision geoms against the object's hulls and the floor, the object's hulls
against the floor, and human self pairs, kept at least ``margin`` apart.

Rows ``sqrt(weight) max(0, margin - d)`` m per pair closer than its margin (``d``: signed distance
of ``mj_geomDistance``, capped at :data:`DISTMAX`); Jacobian ``-n . (J2 - J1)`` at the two nearest
points (``n`` the unit normal from geom 1 to geom 2). Only the pairs a conservative broad phase keeps
(:mod:`~anchorhoi_sim.track.broadphase`) are measured; the others have residual 0.
"""

from __future__ import annotations

from dataclasses import dataclass

import mujoco
import numpy as np
from numpy.typing import NDArray

from anchorhoi_sim.model.object import OBJECT_BODY
from anchorhoi_sim.track.broadphase import BROADPHASE_SLACK, near_pairs
from anchorhoi_sim.track.terms.base import Needs, Sweep, Term

#: Distance cap passed to ``mj_geomDistance`` (m).
DISTMAX = 0.05


@dataclass
class PenetrationState:
    """One evaluation's broad phase (``near``: per frame, ascending pair indices) and the deepest
    human-object penetration of every frame ``(T,)`` m."""

    near: list[list[int]]
    depth: NDArray[np.float64]


@dataclass(frozen=True)
class Penetration(Term):
    """Rows of the geom ``pairs`` ``(G, 2)`` with margins ``margin`` ``(G,)`` m and kinds ``kind``
    ``(G,)`` (0 human-object, 1 floor, 2 self, -1 unknown); ``dense``: one row per pair on every frame (zeros
    included; a residual vector of fixed length for finite-difference baselines)."""

    name = "penetration"
    needs = Needs(geoms=True)

    weight: float
    pairs: NDArray[np.int_]
    margin: NDArray[np.float64]
    kind: NDArray[np.int_]
    geom_body: tuple[int, ...]
    dense: bool = False
    # the same as Python scalars, for the pair loop
    geoms: tuple[tuple[int, ...], tuple[int, ...]] = ((), ())
    margins: tuple[float, ...] = ()
    human_object: frozenset[int] = frozenset()
    # the single-frame broad phase's constants: plane-vs-geom pairs, sum of the bounding radii,
    # geom 2's radius, the distance limit
    spheres: tuple[NDArray[np.bool_], NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]] | None = None

    def begin(self, sweep: Sweep) -> PenetrationState:
        p = sweep.poses
        return PenetrationState(near_pairs(sweep.model, self.pairs, self.margin, p.geom_xpos, p.geom_xmat),
                                np.zeros(sweep.T))

    def frame(self, s: PenetrationState, sweep: Sweep, t: int) -> list:
        r, J, s.depth[t] = self.rows(sweep.model, sweep.data, s.near[t], sweep.jac)
        return [(r, J, 0.5 * float(r @ r))] if len(r) else []

    def measures(self, s: PenetrationState) -> dict[str, NDArray[np.float64]]:
        return {"pen_depth": s.depth}

    def sphere_near(self, model: mujoco.MjModel, data: mujoco.MjData) -> list[int]:
        """Ascending indices of the pairs whose bounding spheres (a plane against a geom: its height
        minus its radius) are closer than ``margin + BROADPHASE_SLACK`` in ``data`` (kinematics done):
        the broad phase of a single frame."""
        g1, g2 = self.pairs[:, 0], self.pairs[:, 1]
        plane1, rsum, rb2, limit = self.spheres
        dx = data.geom_xpos[g2] - data.geom_xpos[g1]
        gap = np.where(plane1, dx[:, 2] - rb2, np.sqrt(np.einsum("ij,ij->i", dx, dx)) - rsum)
        return np.flatnonzero(gap < limit).tolist()

    def rows(self, model: mujoco.MjModel, data: mujoco.MjData, near: list[int], jac: bool,
             points: list | None = None, approach: tuple[list, float] | None = None
             ) -> tuple[NDArray[np.float64], NDArray[np.float64] | None, float]:
        """Rows ``(m,)``, Jacobian ``(m, nv)`` and the deepest human-object penetration (m, >= 0) of
        the pairs ``near`` in ``data`` (kinematics done; ``mj_comPos`` too if ``jac``). ``points``:
        a list that receives ``(geom1, geom2, fromto (6,), dist)`` of every row, for
        :meth:`jacobian` later (a caller that rejects most trial points needs no Jacobian for them).
        ``approach``: ``(list, delta)``, the list receives ``(geom1, geom2, fromto, dist, margin)``
        of the measured pairs within ``delta`` m outside their margin (rows a step may switch on)."""
        nv = model.nv
        s = np.sqrt(self.weight)
        fromto, jp = np.zeros(6), np.zeros((3, nv))
        (g1, g2), margin, human_object = self.geoms, self.margins, self.human_object
        rs, Js = [], []
        dense_r = np.zeros(len(self.pairs)) if self.dense else None
        deepest = 0.0
        geomdist = mujoco.mj_geomDistance
        for k in near:
            a, b = g1[k], g2[k]
            dist = geomdist(model, data, a, b, DISTMAX, fromto)
            if k in human_object and -dist > deepest:
                deepest = -dist
            mk = margin[k]
            if dist >= mk:
                if approach is not None and dist < mk + approach[1]:
                    approach[0].append((a, b, fromto.copy(), dist, mk))
                continue
            rs.append(s * (mk - dist))
            if self.dense:
                dense_r[k] = rs[-1]
            if points is not None:
                points.append((a, b, fromto.copy(), dist))
            if jac:
                Js.append(-s * self.distance_gradient(model, data, a, b, fromto, dist, jp))
        if self.dense:
            return dense_r, None, deepest
        return np.array(rs), (np.array(Js).reshape(len(rs), nv) if jac else None), deepest

    def jacobian(self, model: mujoco.MjModel, data: mujoco.MjData, points: list, held_body: int = 0
                 ) -> NDArray[np.float64]:
        """``(len(points), nv)``: the Jacobian of the rows whose ``points`` :meth:`rows` recorded, in
        the same ``data`` (``mj_comPos`` done). ``held_body``: a body whose dofs the caller does not
        solve for (its columns are left 0)."""
        s = np.sqrt(self.weight)
        J, jp = np.zeros((len(points), model.nv)), np.zeros((3, model.nv))
        for i, (a, b, fromto, dist, *_) in enumerate(points):
            J[i] = -s * self.distance_gradient(model, data, a, b, fromto, dist, jp, held_body)
        return J

    def distance_gradient(self, model: mujoco.MjModel, data: mujoco.MjData, a: int, b: int,
                           fromto: NDArray[np.float64], dist: float, jp: NDArray[np.float64],
                           held_body: int = 0) -> NDArray[np.float64]:
        """``(nv,)``: d(dist)/dq of geoms ``a``, ``b`` at their nearest points ``fromto``, ``n . (J2 - J1)``
        (``jp`` a ``(3, nv)`` scratch buffer; the world and ``held_body`` do not move)."""
        p1, p2 = fromto[:3], fromto[3:]
        n = np.zeros(3) if abs(dist) < 1e-9 else (p2 - p1) / dist
        row = np.zeros(model.nv)
        for body, p, sign in ((self.geom_body[b], p2, 1.0), (self.geom_body[a], p1, -1.0)):
            if body and body != held_body:
                mujoco.mj_jac(model, data, jp, None, p, body)
                row += sign * (n @ jp)
        return row


def penetration(weight: float, pairs: NDArray[np.int_], margin: NDArray[np.float64], kind: NDArray[np.int_] | None,
                model: mujoco.MjModel, dense: bool = False) -> Penetration:
    """A :class:`Penetration` term (``kind`` ``None``: unknown, -1, no human-object depth is measured)."""
    kind = np.full(len(pairs), -1) if kind is None else np.asarray(kind, int)
    pairs = np.asarray(pairs, int).reshape(-1, 2)
    margin = np.asarray(margin, float)
    g1, g2 = pairs[:, 0], pairs[:, 1]
    spheres = (model.geom_type[g1] == int(mujoco.mjtGeom.mjGEOM_PLANE), model.geom_rbound[g1] + model.geom_rbound[g2],
               model.geom_rbound[g2], margin + BROADPHASE_SLACK)
    return Penetration(weight, pairs, margin, kind, tuple(model.geom_bodyid.tolist()), dense,
                       (tuple(g1.tolist()), tuple(g2.tolist())), tuple(margin.tolist()),
                       frozenset(np.flatnonzero(kind == 0).tolist()), spheres)


def penetration_pairs(model: mujoco.MjModel) -> tuple[NDArray[np.int_], NDArray[np.int_]]:
    """Geom pairs of the penetration term: human collision geoms vs object hulls and vs the floor,
    object hulls vs the floor, and non-excluded human self pairs (no parent-child).

    Returns ``(pairs (G, 2), kind (G,) 0=human-object 1=floor 2=self)``; the caller sets the margins.
    """
    obj = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, OBJECT_BODY)
    floor = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_GEOM, "floor")
    human = [g for g in range(model.ngeom) if model.geom(g).name.endswith("_col") and model.geom_bodyid[g] != obj]
    hulls = [g for g in range(model.ngeom) if model.geom(g).name.startswith("object_hull_")]
    excluded = set()
    for sig in np.asarray(model.exclude_signature).ravel():
        excluded.add((int(sig) >> 16, int(sig) & 0xFFFF))
    pairs, kind = [], []
    for h in human:
        for o in hulls:
            pairs.append((h, o))
            kind.append(0)
    if floor >= 0:
        for g in human + hulls:
            pairs.append((floor, g))
            kind.append(1)
    for i, a in enumerate(human):
        for b in human[i + 1:]:
            ba, bb = int(model.geom_bodyid[a]), int(model.geom_bodyid[b])
            if (ba, bb) in excluded or (bb, ba) in excluded:
                continue
            if model.body_parentid[ba] == bb or model.body_parentid[bb] == ba:
                continue
            pairs.append((a, b))
            kind.append(2)
    return np.array(pairs, dtype=int).reshape(-1, 2), np.array(kind, dtype=int)
