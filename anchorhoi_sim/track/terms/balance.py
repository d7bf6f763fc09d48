"""Balance: standing on both feet with nothing else bearing weight, the centre of mass stays over
the feet (:mod:`~anchorhoi_sim.track.balance`, where the frames come from).

Row, on frames with ``w_t > 0``: ``e = max(0, |c - s| - radius)`` (m, horizontal; ``c`` the centre
of mass of the human, with the object's mass where it is held off the floor; ``s`` the mean of both
feet's ankle and toe joints) as the Geman-McClure square root ``sqrt(weight w_t) sigma e / sqrt(sigma^2
+ e^2)``: a lean the evidence really shows costs a bounded amount. Jacobians: ``mj_jacSubtreeCom``
of the human root, ``mj_jacBodyCom`` of the object, ``mj_jacBody`` of the stance joints.
"""

from __future__ import annotations

from dataclasses import dataclass

import mujoco
import numpy as np
from numpy.typing import NDArray

from anchorhoi_sim.track.feet import stance_body_ids
from anchorhoi_sim.track.settings import BalanceSettings
from anchorhoi_sim.track.terms.base import Needs, Sweep, Term


@dataclass(frozen=True)
class Balance(Term):
    """Rows on frames with ``frames`` ``(T,)`` > 0; ``carry`` ``(T,)`` (or ``None``): the centre of
    mass includes the object's. ``human``: the human tree's bodies, ``mass`` their masses, ``root``
    its root body; ``object_body`` / ``object_mass``; ``feet``: the four stance joint bodies."""

    name = "balance"
    needs = Needs()
    robust = "gmof"

    settings: BalanceSettings
    frames: NDArray[np.float64]
    carry: NDArray[np.bool_] | None
    human: NDArray[np.int_]
    mass: NDArray[np.float64]
    root: int
    object_body: int
    object_mass: float
    feet: NDArray[np.int_]

    def frame(self, state, sweep: Sweep, t: int) -> list:
        r, J = self.rows(sweep.model, sweep.data, t, sweep.jac)
        return [(r, J, 0.5 * float(r @ r))] if len(r) else []

    def rows(self, m: mujoco.MjModel, d: mujoco.MjData, t: int, jac: bool
             ) -> tuple[NDArray[np.float64], NDArray[np.float64] | None]:
        """Frame ``t``'s row ``(0|1,)`` and Jacobian ``(0|1, nv)`` in ``d`` (kinematics done;
        ``mj_comPos`` too if ``jac``)."""
        w = self.settings
        lam = w.weight * float(self.frames[t])
        if lam <= 0.0 or not len(self.feet):
            return np.zeros(0), (np.zeros((0, m.nv)) if jac else None)
        human, mass, ob, m_obj, feet = self.human, self.mass, self.object_body, self.object_mass, self.feet
        carry = ob >= 0 and self.carry is not None and bool(self.carry[t])
        M = float(mass.sum())
        c = mass @ d.xipos[human]
        if carry:
            c = (c + m_obj * d.xipos[ob]) / (M + m_obj)
        else:
            c = c / M
        s = d.xpos[feet].mean(axis=0)
        v = (c - s)[:2]
        dist = float(np.hypot(v[0], v[1]))
        e = dist - w.radius
        if e <= 0.0:
            return np.zeros(1), (np.zeros((1, m.nv)) if jac else None)
        sig, sl = w.sigma, np.sqrt(lam)
        den = np.sqrt(sig * sig + e * e)
        r = np.array([sl * sig * e / den])
        if not jac:
            return r, None
        jp, jb = np.zeros((3, m.nv)), np.zeros((3, m.nv))
        mujoco.mj_jacSubtreeCom(m, d, jp, self.root)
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


def balance(settings: BalanceSettings, model: mujoco.MjModel, object_body: int, frames: NDArray[np.float64],
            carry: NDArray[np.bool_] | None) -> Balance:
    """The :class:`Balance` term of ``model`` (no rows if it lacks the ankle and toe bodies)."""
    feet = stance_body_ids(model).ravel()
    if (feet < 0).any():
        feet = feet[:0]
    root = int(model.body_rootid[feet[0]]) if len(feet) else 1   # the human tree's root (the pelvis)
    human = np.flatnonzero(model.body_rootid == root)
    m_obj = float(model.body_mass[object_body]) if object_body >= 0 else 0.0
    return Balance(settings, frames, carry, human, model.body_mass[human], root, object_body, m_obj, feet)
