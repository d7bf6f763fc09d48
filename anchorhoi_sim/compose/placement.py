"""Object placement for frame 0: from contact keypoints, pushed out of the human, or in front of it."""

from __future__ import annotations

import math
from collections.abc import Sequence

import mujoco
import numpy as np
from numpy.typing import NDArray

from anchorhoi_sim.avatar.rig import RiggedAvatar
from anchorhoi_sim.compose.constants import DISTANCE_CUTOFF, FRONT_GAP, PENETRATION_MARGIN, PENETRATION_TOL
from anchorhoi_sim.compose.fitter import _Layout, _layout
from anchorhoi_sim.conventions import mat_to_quat, quat_to_mat
from anchorhoi_sim.errors import InputError


def place_object_from_contacts(model: mujoco.MjModel, qpos: NDArray[np.float64], contacts
                               ) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Object pose from contact keypoints: Kabsch of the object contact points (and, for stability, the
    object normals against the reversed human normals) to the human contact points moved to the world
    by ``qpos`` and offset by each pair's ``signed_gap`` along the human normal."""
    pairs = contacts.pairs
    if len(pairs) < 1:
        raise InputError("contacts", "has no contact pairs; cannot place the object from it")
    d = mujoco.MjData(model)
    d.qpos[:] = qpos
    mujoco.mj_kinematics(model, d)
    ph, nh, po, no = [], [], [], []
    for p in pairs:
        bid = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, p.body)
        if bid < 0:
            raise InputError("contacts", f"names body {p.body!r}, which the scene does not have")
        R = d.xmat[bid].reshape(3, 3)
        n = R @ p.human_normal
        # The object point sat signed_gap along the (antiparallel) normal from the human point.
        ph.append(R @ p.human_point + d.xpos[bid] + p.signed_gap * n)
        nh.append(n)
        po.append(p.object_point)
        no.append(p.object_normal)
    ph, nh, po, no = map(np.asarray, (ph, nh, po, no))
    c_h, c_o = ph.mean(0), po.mean(0)
    spread = float(np.sqrt(np.mean(np.sum((po - c_o) ** 2, axis=1))))
    lam = max(spread, 0.02) ** 2       # normals count like points at the contact patch's own scale
    H = (po - c_o).T @ (ph - c_h) + lam * no.T @ (-nh)
    U, _, Vt = np.linalg.svd(H)
    D = np.diag([1.0, 1.0, np.sign(np.linalg.det(Vt.T @ U.T)) or 1.0])
    R = Vt.T @ D @ U.T
    t = c_h - R @ c_o
    return t, mat_to_quat(R)


def _object_pairs_penetration(model: mujoco.MjModel, d: mujoco.MjData, L: _Layout
                              ) -> tuple[float, list[NDArray[np.float64]], list[float]]:
    """Deepest penetration (m) of the object hulls into the human / floor, and the linear constraints
    ``row . delta >= rhs`` on an object translation ``delta`` that bring every close pair to the margin."""
    ft = np.zeros(6)
    deepest, rows, rhs = 0.0, [], []
    for h in L.object_geoms:
        for g in list(L.capsule_geoms) + ([L.floor_geom] if L.floor_geom >= 0 else []):
            dist = mujoco.mj_geomDistance(model, d, int(h), int(g), DISTANCE_CUTOFF, ft)
            deepest = max(deepest, -dist)
            if dist >= PENETRATION_MARGIN:
                continue
            vec = ft[3:] - ft[:3]
            nrm = float(np.linalg.norm(vec))
            if nrm < 1e-9:
                continue
            n = vec / nrm * (1.0 if dist >= 0 else -1.0)     # d(dist)/d(p_other - p_object)
            rows.append(-n)                                   # moving the object by delta: d += -n . delta
            rhs.append(PENETRATION_MARGIN - dist)
    return deepest, rows, rhs


def push_object_out(model: mujoco.MjModel, qpos: NDArray[np.float64], joint_names: Sequence[str],
                    max_rounds: int = 20) -> NDArray[np.float64]:
    """Translate the object (qpos ``[-7:-4]``) out of the human's collision geoms and the floor.

    Each round takes the least-squares translation that brings the penetrating pairs to the margin
    along their normals (at most as long as the deepest penetration) and keeps it only if the deepest
    penetration shrinks; opposing contacts (a box squeezed between two hands) stop the push and are
    left to the human refit. Returns the new qpos.
    """
    q = np.asarray(qpos, dtype=float).copy()
    d = mujoco.MjData(model)
    L = _layout(model, joint_names)

    def measure(qq):
        d.qpos[:] = qq
        mujoco.mj_kinematics(model, d)
        return _object_pairs_penetration(model, d, L)

    deepest, rows, rhs = measure(q)
    for _ in range(max_rounds):
        if not rows or deepest <= PENETRATION_TOL:
            break
        delta, *_ = np.linalg.lstsq(np.array(rows), np.array(rhs), rcond=None)
        length = float(np.linalg.norm(delta))
        cap = max(rhs) + 1e-4
        if not np.isfinite(length) or length < 1e-6:
            break
        if length > cap:
            delta *= cap / length
        trial = q.copy()
        trial[-7:-4] += delta
        new_deepest, new_rows, new_rhs = measure(trial)
        if new_deepest >= deepest - 1e-5:
            break
        q, deepest, rows, rhs = trial, new_deepest, new_rows, new_rhs
    return q


def object_in_front(avatar: RiggedAvatar, model: mujoco.MjModel, qpos: NDArray[np.float64], asset
                    ) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Upright object standing on the floor in front of the posed human (along its facing), clear of it."""
    from anchorhoi_sim.contacts import posed_human_surface

    d = mujoco.MjData(model)
    d.qpos[:] = qpos
    mujoco.mj_kinematics(model, d)
    verts, _ = posed_human_surface(model, d, avatar)
    fwd = quat_to_mat(qpos[3:7])[:, 0]
    fwd = np.array([fwd[0], fwd[1], 0.0])
    fwd = fwd / np.linalg.norm(fwd) if np.linalg.norm(fwd) > 1e-6 else np.array([1.0, 0, 0])
    yaw = math.atan2(fwd[1], fwd[0])
    quat = np.array([math.cos(yaw / 2), 0.0, 0.0, math.sin(yaw / 2)])
    lo, hi = asset.mesh.bounds
    root = qpos[:3]
    reach = float(np.max((verts - root) @ fwd))
    center = 0.5 * (lo + hi)
    pos = root + fwd * (reach + FRONT_GAP - lo[0]) - quat_to_mat(quat) @ np.array([0.0, center[1], 0.0])
    pos[2] = -lo[2]
    return pos, quat
