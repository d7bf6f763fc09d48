"""An object that stood on the floor stays level: carried upright, and at rest flat on the face it
stood on.

Body keypoints never see the object, so nothing observes its tilt: two hands at a box's sides leave
its swing about the line through them free while it is carried (the box took whatever pitch the
start gave it, 8 degrees on the carry scenario), and once the hands let go it would keep that tilt
and rest on an edge, which no object does. People carry what they picked up from the floor about
level, and an object at rest on the floor lies on a face. So on frames where an object that starts
on the floor has been moved (free: held, or resting after being moved), the direction that points up
at the static pose (where it stands on the floor) points up again: ``e`` = the horizontal part of
``R u0`` (``|e|`` = sine of the tilt), robustly (Geman-McClure, scale ``object_level_sigma``), so an
object tipped on purpose or put down on another face costs a bounded amount (at most
``lambda sigma^2 / 2`` per frame) that object masks showing it can outweigh
(:mod:`~anchorhoi_sim.track.silhouette`).

``d (R u0) = omega x (R u0)`` for the object's world angular velocity ``omega = jacr dq``
(``mj_jacBody``).
"""

from __future__ import annotations

import mujoco
import numpy as np
from numpy.typing import NDArray

from anchorhoi_sim.track.problem import TrackProblem
from anchorhoi_sim.track.robust import gmof_vector


#: World up (+z): the direction a resting object's static-pose up keeps.
_UP = np.array([0.0, 0.0, 1.0])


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


def level_rows(problem: TrackProblem, t: int, jac: bool, scratch: dict
               ) -> tuple[NDArray[np.float64], NDArray[np.float64] | None]:
    """The two rows of frame ``t`` (kinematics done): ``sqrt(lambda w_t) sigma e / sqrt(sigma^2 +
    |e|^2)`` with ``w_t = problem.object_level[t]``, none where that is 0 (or unset).
    Returns ``(r (0|2,), J (0|2, nv))``."""
    m, d = problem.model, problem.data
    w = problem.object_level
    lam = problem.weights.get("object_level", 0.0) * (0.0 if w is None else float(w[t]))
    if lam <= 0.0:
        return np.zeros(0), (np.zeros((0, m.nv)) if jac else None)
    ctx = scratch.get("level")
    if ctx is None:
        ctx = scratch["level"] = (problem.static_object_direction(_UP), np.zeros((3, m.nv)))
    up, jacr = ctx
    ob = problem.layout.object_body
    v = d.xmat[ob].reshape(3, 3) @ up
    r, dr = gmof_vector(v[:2], problem.weights.get("object_level_sigma", 0.25), np.sqrt(lam))
    if not jac:
        return r, None
    mujoco.mj_jacBody(m, d, None, jacr, ob)
    return r, dr @ horizontal_rate(v, jacr)
