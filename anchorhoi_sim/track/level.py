"""Which frames keep the object level: once an object that stood on the floor has been moved.

Body keypoints never see the object, so nothing observes its tilt: two hands at a box's sides leave
its swing about the line through them free while it is carried, and once the hands let go it would
keep that tilt and rest on an edge, which no object does. People carry what they picked up from the
floor about level, and an object at rest on the floor lies on a face. So on frames where such an
object has been moved (free: held, or resting after being moved) the object-level rows
(:mod:`~anchorhoi_sim.track.terms.object_level`) hold its static-pose up direction up.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

#: World up (+z): the direction a resting object's static-pose up keeps.
UP = np.array([0.0, 0.0, 1.0])


def horizontal_rate(v: NDArray[np.float64], jacr: NDArray[np.float64]) -> NDArray[np.float64]:
    """``(2, nv)`` derivative of the horizontal part ``(v_x, v_y)`` of a body-fixed world direction
    ``v`` ``(3,)`` with respect to ``dq``, from the body's rotational Jacobian ``jacr`` ``(3, nv)``
    (``d v = omega x v``)."""
    vx, vy, vz = v
    return np.array([[0.0, vz, -vy], [-vz, 0.0, vx]]) @ jacr


def level_frames(object_fixed: NDArray[np.bool_], object_on_floor: bool) -> NDArray[np.float64]:
    """``(T,)`` 1 on frames where an object that starts on the floor (``object_on_floor``) has been
    moved: it is not held at its static pose (``object_fixed`` ``(T,)`` False), whether a hand holds
    it or it rests where it was put; 0 elsewhere."""
    return (object_on_floor & ~np.asarray(object_fixed, bool)).astype(float)
