"""Per-frame contact labels (engaged / released) from the evidence of an object-unconstrained pass.

Evidence per contact group g (a human body carrying anchor contacts) at frame t, from a solve in
which contacts do not pull (the object then stays where it is, damped):

* touch: the group's human contact points lie within ``tau_touch`` of their object points on the
  object as it currently is (hand on a resting box, buttocks on the seat);
* rigid grasp: the object pose implied by the group's body, ``X_g(t) X_g(static)^-1 O(static)``,
  agrees (object contact points within ``tau_rigid``) with the pose implied by another group, and
  that implied object does not sink below the floor by more than ``tau_floor`` (two hands that keep
  their grip geometry are carrying or pushing the object; hands that open or drop are not).

A group is engaged when touch or rigid grasp holds; labels are then median-filtered over
``window`` frames. A single-group contact that moves the object cannot be told from a hand leaving
it without object observations (masks): such a group is labelled by touch only.
"""

from __future__ import annotations

import mujoco
import numpy as np
from numpy.typing import NDArray
from scipy.ndimage import median_filter

from anchorhoi_sim.track.problem import TrackProblem


def _pose(d: mujoco.MjData, body: int) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    return d.xmat[body].reshape(3, 3).copy(), d.xpos[body].copy()


def _hull_vertices(model: mujoco.MjModel, obj: int) -> NDArray[np.float64]:
    """Collision-hull vertices of the object in its body frame, ``(N, 3)`` m."""
    pts = []
    for g in range(model.ngeom):
        if model.geom_bodyid[g] != obj or model.geom_type[g] != mujoco.mjtGeom.mjGEOM_MESH:
            continue
        if not model.geom(g).name.startswith("object_hull_"):
            continue
        mid = int(model.geom_dataid[g])
        a, n = int(model.mesh_vertadr[mid]), int(model.mesh_vertnum[mid])
        v = model.mesh_vert[a:a + n]
        R = np.zeros(9)
        mujoco.mju_quat2Mat(R, model.geom_quat[g])
        pts.append(v @ R.reshape(3, 3).T + model.geom_pos[g])
    return np.concatenate(pts) if pts else np.zeros((1, 3))


def estimate_contact_labels(problem: TrackProblem, qpos: NDArray[np.float64], *, tau_touch: float = 0.03,
                            tau_rigid: float = 0.04, tau_floor: float = 0.03, window: int = 7
                            ) -> tuple[NDArray[np.uint8], dict[str, NDArray[np.float64]]]:
    """Labels ``(T, C)`` (1 = engaged) per contact group and the evidence arrays (m)."""
    m, d, lay = problem.model, problem.data, problem.layout
    groups = problem.contact_groups
    T, C = len(qpos), len(groups)
    obj = lay.object_body
    gbody = [mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, g) for g in groups]
    members = [[p for p, c in enumerate(problem.contacts) if c.body == g] for g in groups]
    hp = np.array([c.human_point for c in problem.contacts]).reshape(-1, 3)
    op = np.array([c.object_point for c in problem.contacts]).reshape(-1, 3)
    verts = _hull_vertices(m, obj)

    d.qpos[:] = problem.static_qpos
    mujoco.mj_kinematics(m, d)
    Ro0, po0 = _pose(d, obj)
    rel = []                                     # object pose in each group body's frame, static HOI
    for b in gbody:
        Rb, pb = _pose(d, b)
        rel.append((Rb.T @ Ro0, Rb.T @ (po0 - pb)))

    touch = np.zeros((T, C))
    rigid = np.full((T, C), np.inf)
    floor = np.zeros((T, C))
    for t in range(T):
        d.qpos[:] = qpos[t]
        mujoco.mj_kinematics(m, d)
        Ro, po = _pose(d, obj)
        implied = []
        for c, b in enumerate(gbody):
            Rb, pb = _pose(d, b)
            ps = members[c]
            xh = hp[ps] @ Rb.T + pb
            xo = op[ps] @ Ro.T + po
            touch[t, c] = float(np.linalg.norm(xh - xo, axis=1).mean())
            Ri, pi = Rb @ rel[c][0], Rb @ rel[c][1] + pb
            implied.append((Ri, pi))
            floor[t, c] = float((verts @ Ri.T + pi)[:, 2].min())
        for c in range(C):
            for k in range(C):
                if k == c:
                    continue
                a = op @ implied[c][0].T + implied[c][1]
                b = op @ implied[k][0].T + implied[k][1]
                rigid[t, c] = min(rigid[t, c], float(np.linalg.norm(a - b, axis=1).max()))
    # grip: the groups' contact points keep their static separation (hands around the object) and do
    # not sink below their static height (the held object would go into the floor). Wrist rotations are
    # not observed by body keypoints, so this uses positions only; it is informative only when the
    # separation actually varies over the sequence (not fixed by the skeleton, e.g. both thighs).
    grip = np.zeros((T, C), bool)
    if C >= 2:
        cen = np.zeros((T, C, 3))
        cen0 = np.zeros((C, 3))
        for t in range(-1, T):
            d.qpos[:] = problem.static_qpos if t < 0 else qpos[t]
            mujoco.mj_kinematics(m, d)
            for c, b in enumerate(gbody):
                Rb, pb = _pose(d, b)
                x = (hp[members[c]] @ Rb.T + pb).mean(axis=0)
                if t < 0:
                    cen0[c] = x
                else:
                    cen[t, c] = x
        for c in range(C):
            others = [k for k in range(C) if k != c]
            sep = np.stack([np.linalg.norm(cen[:, c] - cen[:, k], axis=1) for k in others], 1)
            sep0 = np.array([np.linalg.norm(cen0[c] - cen0[k]) for k in others])
            dev = np.abs(sep - sep0).min(axis=1)
            if np.ptp(sep) > 3 * tau_rigid:
                grip[:, c] = (dev < tau_rigid) & (cen[:, c, 2] > cen0[c, 2] - tau_floor)
        rigid = np.minimum(rigid, np.where(grip, 0.0, np.inf))
    engaged = (touch < tau_touch) | grip
    if window > 1 and T >= window:
        engaged = median_filter(engaged.astype(np.uint8), size=(window, 1), mode="nearest").astype(bool)
    return engaged.astype(np.uint8), {"touch": touch, "rigid": rigid, "floor": floor}
