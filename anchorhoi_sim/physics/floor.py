"""Floor penetration: how far the lowest human skin vertex and the lowest object vertex dip below z = 0."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from anchorhoi_sim.physics.surfaces import HumanSurface, Piece, Trajectory, to_world


@dataclass(frozen=True)
class FloorPenetration:
    human_lowest: NDArray[np.float64]    # (T,) m, height of the lowest human skin vertex
    object_lowest: NDArray[np.float64]   # (T,) m, height of the lowest object vertex
    human_lowest_body: tuple[str, ...]   # (T,) body owning that vertex

    @property
    def human_depth(self) -> NDArray[np.float64]:
        """(T,) m below the floor (0 when above)."""
        return np.maximum(0.0, -self.human_lowest)

    @property
    def object_depth(self) -> NDArray[np.float64]:
        return np.maximum(0.0, -self.object_lowest)


def floor_penetration(traj: Trajectory, human: HumanSurface, obj: Piece, body_names: list[str]) -> FloorPenetration:
    """Lowest vertex heights per frame (floor plane z = 0). ``body_names`` names MuJoCo body ids."""
    T = traj.num_frames
    h = np.full(T, np.inf)
    o = np.full(T, np.inf)
    who = [""] * T
    for t in range(T):
        if human.num_vertices:
            z = human.world_vertices(traj, t)[:, 2]
            i = int(np.argmin(z))
            h[t] = z[i]
            who[t] = body_names[human.pieces[human.owner[i]].body]
        if len(obj.vertices):
            o[t] = to_world(obj.vertices, traj.xpos[t, obj.body], traj.xmat[t, obj.body])[:, 2].min()
    return FloorPenetration(h, o, tuple(who))
