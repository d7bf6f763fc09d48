"""A person standing on both feet keeps the centre of mass over them.

Single-view keypoints leave the depth of a standing body weakly observed where the legs are nearly
straight (rising from a squat): the pelvis can slide forward over the planted feet, the trunk and
arms leaning with it, and all of it projects alike. Statics rules that out: with both feet planted
and nothing else bearing weight, the centre of mass of the body (and of an object it holds off the
floor) lies over the feet. So on such frames the horizontal distance ``e`` of that centre of mass
from the middle of the feet (the mean of both ankle and toe joints) beyond ``balance_radius`` is
pulled in, robustly (Geman-McClure, scale ``balance_sigma``): a lean the evidence really shows costs
a bounded amount.

Jacobians: ``mj_jacSubtreeCom`` of the human root (body centre of mass), ``mj_jacBodyCom`` of a held
object, ``mj_jacBody`` of the four stance joints.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from anchorhoi_sim.track.settings import LabelSettings



#: frames (half a second at 30 fps) on either side of a change of support without balance rows:
#: rising from a seat or sitting down passes through poses that only momentum holds up
SETTLE_FRAMES = LabelSettings.settle_frames


def balance_frames(stance: NDArray[np.float64], supported: NDArray[np.bool_],
                   settle: int = SETTLE_FRAMES) -> NDArray[np.float64]:
    """``(T,)`` 1 on frames where both feet are planted on the intervals on either side (``stance``
    ``(T-1, 2)``), nothing else bears weight (``supported`` ``(T,)`` False: no contact with the
    object except hands holding it off the floor) and that has not changed within ``settle`` frames,
    else 0."""
    supported = np.asarray(supported, bool)
    T = len(supported)
    both = (np.asarray(stance) > 0).all(axis=1) if len(stance) else np.zeros(0, bool)
    planted = np.zeros(T, bool)
    if T >= 2:
        planted[1:-1] = both[:-1] & both[1:]
        planted[0], planted[-1] = both[0], both[-1]
    settled = np.ones(T, bool)
    for c in np.flatnonzero(supported[1:] != supported[:-1]) + 1:     # first frame after each change
        settled[max(c - settle, 0):c + settle] = False
    return (planted & ~supported & settled).astype(float)
