"""Exact distances between a contact region of the human and the object (``mj_geomDistance``)."""

from __future__ import annotations

from collections.abc import Sequence

import mujoco
import numpy as np
from numpy.typing import NDArray

from anchorhoi_sim.model.object import OBJECT_BODY


def region_geoms(model: mujoco.MjModel, region: str) -> list[int]:
    """Collision geoms (contype or conaffinity set) of the bodies of a contact region
    (``data/contact_regions.json``)."""
    from anchorhoi_sim.contacts import load_contact_table

    bodies = load_contact_table()["regions"][region]["bodies"]
    ids = {mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, b) for b in bodies} - {-1}
    return [g for g in range(model.ngeom) if int(model.geom_bodyid[g]) in ids
            and (model.geom_contype[g] or model.geom_conaffinity[g])]


def object_hull_geoms(model: mujoco.MjModel) -> list[int]:
    """The object's collision geoms."""
    obj = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, OBJECT_BODY)
    return [g for g in range(model.ngeom) if model.geom_bodyid[g] == obj
            and (model.geom_contype[g] or model.geom_conaffinity[g])]


def closest_points(model: mujoco.MjModel, data: mujoco.MjData, geoms: Sequence[int], hulls: Sequence[int],
                   distmax: float = 0.5) -> tuple[float, NDArray[np.float64], NDArray[np.float64], int]:
    """The smallest signed distance (m) between ``geoms`` and ``hulls`` at ``data``'s kinematics, the
    nearest points on the geom and on the hull (world, ``(3,)`` each) and the geom; ``distmax`` and
    zeros (geom -1) where all are farther."""
    best, pa, pb, which = distmax, np.zeros(3), np.zeros(3), -1
    ft = np.zeros(6)
    for g in geoms:
        for h in hulls:
            dist = mujoco.mj_geomDistance(model, data, g, h, distmax, ft)
            if dist < best:
                best, pa, pb, which = dist, ft[:3].copy(), ft[3:].copy(), g
    return float(best), pa, pb, which


def region_distances(model: mujoco.MjModel, qpos: NDArray[np.float64], geoms: Sequence[int],
                     hulls: Sequence[int], distmax: float = 0.5) -> NDArray[np.float64]:
    """``(T,)`` m: the smallest signed distance between ``geoms`` and ``hulls`` on each frame of ``qpos``
    ``(T, nq)`` (``distmax`` where farther)."""
    d = mujoco.MjData(model)
    out = np.full(len(qpos), distmax)
    for t, q in enumerate(qpos):
        d.qpos[:] = q
        mujoco.mj_kinematics(model, d)
        out[t] = closest_points(model, d, geoms, hulls, distmax)[0]
    return out
