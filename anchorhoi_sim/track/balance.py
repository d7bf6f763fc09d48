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

import mujoco
import numpy as np
from numpy.typing import NDArray

from anchorhoi_sim.track.problem import TrackProblem


#: frames (half a second at 30 fps) on either side of a change of support without balance rows:
#: rising from a seat or sitting down passes through poses that only momentum holds up
SETTLE_FRAMES = 15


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


def _context(problem: TrackProblem, scratch: dict) -> tuple:
    """Per-problem constants: the human tree's bodies and their masses, its root, the object body and
    its mass, the stance joints (left / right ankle and toe), Jacobian buffers."""
    from anchorhoi_sim.track.residuals import stance_body_ids

    m, ob = problem.model, problem.layout.object_body
    feet = stance_body_ids(m).ravel()
    if (feet < 0).any():
        feet = feet[:0]
    root = int(m.body_rootid[feet[0]]) if len(feet) else 1   # the human tree's root (the pelvis)
    human = np.flatnonzero(m.body_rootid == root)
    ctx = (human, m.body_mass[human], root, ob, float(m.body_mass[ob]) if ob >= 0 else 0.0, feet,
           np.zeros((3, m.nv)), np.zeros((3, m.nv)))
    scratch["balance"] = ctx
    return ctx


def balance_rows(problem: TrackProblem, t: int, jac: bool, scratch: dict
                 ) -> tuple[NDArray[np.float64], NDArray[np.float64] | None]:
    """The row of frame ``t`` (kinematics done; ``mj_comPos`` too if ``jac``):
    ``sqrt(lambda w_t) sigma e / sqrt(sigma^2 + e^2)`` with ``e = max(0, |c - s| - radius)`` (m,
    horizontal), none where ``problem.balance[t]`` is 0 (or unset). ``c`` counts the object's mass
    where ``problem.balance_object[t]``. Returns ``(r (0|1,), J (0|1, nv))``."""
    m, d, w = problem.model, problem.data, problem.weights
    lam = w.get("balance", 0.0) * (0.0 if problem.balance is None else float(problem.balance[t]))
    if lam <= 0.0:
        return np.zeros(0), (np.zeros((0, m.nv)) if jac else None)
    human, mass, root, ob, m_obj, feet, jp, jb = scratch.get("balance") or _context(problem, scratch)
    if not len(feet):                                   # a model without ankle and toe bodies
        return np.zeros(0), (np.zeros((0, m.nv)) if jac else None)
    carry = ob >= 0 and problem.balance_object is not None and bool(problem.balance_object[t])
    M = float(mass.sum())
    c = mass @ d.xipos[human]
    if carry:
        c = (c + m_obj * d.xipos[ob]) / (M + m_obj)
    else:
        c = c / M
    s = d.xpos[feet].mean(axis=0)
    v = (c - s)[:2]
    dist = float(np.hypot(v[0], v[1]))
    e = dist - w.get("balance_radius", 0.07)
    if e <= 0.0:
        return np.zeros(1), (np.zeros((1, m.nv)) if jac else None)
    sig, sl = w.get("balance_sigma", 0.05), np.sqrt(lam)
    den = np.sqrt(sig * sig + e * e)
    r = np.array([sl * sig * e / den])
    if not jac:
        return r, None
    mujoco.mj_jacSubtreeCom(m, d, jp, root)
    Jc = jp.copy()
    if carry:
        mujoco.mj_jacBodyCom(m, d, jb, None, ob)
        Jc = (M * Jc + m_obj * jb) / (M + m_obj)
    Js = np.zeros((3, m.nv))
    for b in feet:
        mujoco.mj_jacBody(m, d, jb, None, int(b))
        Js += jb
    Js /= len(feet)
    u = v / dist
    de = u @ (Jc - Js)[:2]
    return r, (sl * sig ** 3 / den ** 3 * de)[None, :]
