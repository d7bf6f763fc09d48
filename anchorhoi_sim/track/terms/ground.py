"""Grounding: some foot stands on the floor, and each foot the image shows still stands on it.

Rows, per frame: the signed distance ``d`` (m) of the lowest foot geom to the floor, and with per-foot
weights ``foot_ground`` ``(T, 2)`` also of each still foot's lowest geom, as the Geman-McClure square
root ``sqrt(weight w_t) sigma d / sqrt(sigma^2 + d^2)``: a foot floating a few cm is pulled down, a
jump costs a bounded amount (``|r|^2 -> weight w_t sigma^2``). Jacobian ``psi'(d) n . J(point)``
(``mj_jac`` at the geom's nearest point, ``n`` the floor-to-geom unit normal).
"""

from __future__ import annotations

from dataclasses import dataclass

import mujoco
import numpy as np
from numpy.typing import NDArray

from anchorhoi_sim.track.settings import Robust
from anchorhoi_sim.track.terms.base import Needs, Sweep, Term

FOOT_BODIES = ("left_ankle", "left_foot", "right_ankle", "right_foot")
#: Distance cap of the grounding query (m); a foot farther above the floor counts as this far.
GROUND_DISTMAX = 1.0


def foot_geoms(model: mujoco.MjModel) -> NDArray[np.int_]:
    """Collision geoms (``<body>_col``) of the ankle and foot bodies present in ``model``."""
    ids = [mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_GEOM, f"{b}_col") for b in FOOT_BODIES]
    return np.array([g for g in ids if g >= 0], dtype=int)


def lowest_geom(model: mujoco.MjModel, data: mujoco.MjData, floor: int, geoms: list[int], jac: bool
                ) -> tuple[float, NDArray[np.float64] | None]:
    """Signed distance (m) of the lowest of ``geoms`` to the ``floor`` geom (``mj_geomDistance``, capped
    at :data:`GROUND_DISTMAX`) and its gradient ``n . J(point)`` ``(nv,)`` (zeros when capped)."""
    ft = np.zeros(6)
    best, best_g, best_ft = np.inf, -1, None
    for g in geoms:
        dist = mujoco.mj_geomDistance(model, data, floor, g, GROUND_DISTMAX, ft)
        if dist < best:
            best, best_g, best_ft = dist, g, ft.copy()
    if not jac:
        return best, None
    if best >= GROUND_DISTMAX:              # capped: no gradient information
        return best, np.zeros(model.nv)
    # d(dist) = n . (dp_geom - dp_floor), floor static; n = unit normal from floor point to geom point
    p1, p2 = best_ft[:3], best_ft[3:]
    n = (p2 - p1) / best if abs(best) > 1e-9 else np.array([0.0, 0.0, 1.0])
    jp = np.zeros((3, model.nv))
    mujoco.mj_jac(model, data, jp, None, p2, int(model.geom_bodyid[best_g]))
    return best, n @ jp


@dataclass(frozen=True)
class Ground(Term):
    """Rows of the geom ``groups``: all foot geoms first, then (with ``foot_ground``) one group per
    foot; ``lowest_of_feet``: the first row takes the lower of the two feet's distances (the default
    foot geoms) instead of measuring its own group; ``frame_weight`` ``(T,)`` in [0, 1] or ``None``
    (1: every frame)."""

    name = "ground"
    needs = Needs()
    robust = "gmof"

    settings: Robust
    floor: int
    groups: tuple[tuple[int, ...], ...]
    lowest_of_feet: bool
    frame_weight: NDArray[np.float64] | None
    foot_ground: NDArray[np.float64] | None

    def frame(self, state, sweep: Sweep, t: int) -> list:
        r, J = self.rows(sweep.model, sweep.data, t, sweep.jac)
        return [(r, J, 0.5 * float(r @ r))] if len(r) else []

    def rows(self, m: mujoco.MjModel, d: mujoco.MjData, t: int, jac: bool
             ) -> tuple[NDArray[np.float64], NDArray[np.float64] | None]:
        """Frame ``t``'s rows ``(n,)`` and Jacobian ``(n, nv)`` in ``d`` (kinematics [+ comPos] done)."""
        wt = 1.0 if self.frame_weight is None else float(self.frame_weight[t])
        lam = self.settings.weight * wt
        groups, fg = self.groups, self.foot_ground
        if not groups or lam <= 0.0:
            return np.zeros(0), (np.zeros((0, m.nv)) if jac else None)
        sig = self.settings.sigma
        s = np.sqrt(lam)
        rs, Js = [], []
        per_foot = [lowest_geom(m, d, self.floor, list(geoms), jac) for geoms in groups[1:]]
        for k, geoms in enumerate(groups):
            if k and fg[t, k - 1] <= 0:
                continue
            if k:
                best, grad = per_foot[k - 1]
            elif per_foot and self.lowest_of_feet:              # the lowest foot is the lower of the two
                best, grad = min(per_foot, key=lambda bg: bg[0])
            else:
                best, grad = lowest_geom(m, d, self.floor, list(geoms), jac)
            sk = s if k == 0 else s * np.sqrt(fg[t, k - 1])
            den = np.sqrt(sig * sig + best * best)
            rs.append(sk * sig * best / den)
            if jac:
                Js.append(sk * sig ** 3 / den ** 3 * grad)
        return np.array(rs), (np.array(Js).reshape(len(rs), m.nv) if jac else None)


def ground(settings: Robust, model: mujoco.MjModel, geoms: NDArray[np.int_] | None,
           frame_weight: NDArray[np.float64] | None, foot_ground: NDArray[np.float64] | None) -> Ground:
    """The :class:`Ground` term of ``model`` (``geoms``: the first group's geoms, default the ankle
    and foot collision geoms)."""
    floor = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_GEOM, "floor")
    first = foot_geoms(model) if geoms is None else np.asarray(geoms, int)
    groups = [tuple(int(g) for g in first)] if len(first) else []
    if foot_ground is not None:
        for side in ("left", "right"):
            ids = [mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_GEOM, f"{side}_{b}_col") for b in ("ankle", "foot")]
            groups.append(tuple(g for g in ids if g >= 0))
    return Ground(settings, floor, tuple(groups) if floor >= 0 else (), geoms is None, frame_weight, foot_ground)
