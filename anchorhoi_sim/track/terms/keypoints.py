"""Keypoint reprojection: each keypoint site projected through the OpenCV camera onto its 2D
observation, robust (Geman-McClure square root, scale ``sigma`` px), weighted by ``weight`` (1 / px^2)
times the observation's confidence.

Rows ``(T, 2K)`` px; Jacobian: the projection's derivative (one Warp launch over all frames and
keypoints, :mod:`~anchorhoi_sim.track.kernels`) times ``mj_jacSite``. A blended keypoint (OpenPose's
neck: the shoulders' midpoint) projects the mean of its sources' sites, with the mean of their Jacobians
(:func:`~anchorhoi_sim.keypoints.mapping.blend_keypoints`).
"""

from __future__ import annotations

from dataclasses import dataclass

import mujoco
import numpy as np
from numpy.typing import NDArray

from anchorhoi_sim.keypoints.mapping import Blend, blend_keypoints
from anchorhoi_sim.track.kernels import camera_intrinsics, reproject
from anchorhoi_sim.track.settings import Robust
from anchorhoi_sim.track.terms.base import FrameBatch, Needs, Sweep, Term


@dataclass(frozen=True)
class Keypoints(Term):
    """Rows of every frame and keypoint site ``site_ids`` ``(K,)`` against ``xy`` ``(T, K, 2)`` px
    with confidences ``conf`` ``(T, K)``; camera ``K``, ``dist`` (5), ``R``, ``t`` (world -> camera);
    ``blends``: keypoints that are means of others' sites."""

    name = "keypoints"
    needs = Needs(sites=True, per_frame=False)
    robust = "gmof"

    settings: Robust
    site_ids: NDArray[np.int_]
    xy: NDArray[np.float64]
    conf: NDArray[np.float64]
    K: NDArray[np.float64]
    dist: NDArray[np.float64]
    R: NDArray[np.float64]
    t: NDArray[np.float64]
    blends: tuple[Blend, ...] = ()

    def begin(self, sweep: Sweep) -> tuple[NDArray[np.float64], list[int]] | None:
        return (np.zeros((sweep.T, len(self.site_ids), 3, sweep.nv)), self.site_ids.tolist()) if sweep.jac else None

    def frame(self, state, sweep: Sweep, t: int) -> list:
        if state is not None:
            site_J, sites = state
            m, d, J = sweep.model, sweep.data, site_J[t]
            for k, sid in enumerate(sites):
                mujoco.mj_jacSite(m, d, J[k], None, sid)
        return []

    def finish(self, state, sweep: Sweep) -> FrameBatch:
        T, nv, K = sweep.T, sweep.nv, len(self.site_ids)
        if not K:
            return FrameBatch(np.zeros((T, 0)), np.zeros((T, 0, nv)) if sweep.jac else None)
        site_pos = blend_keypoints(sweep.poses.site_xpos[:, self.site_ids], self.blends)
        wts = self.settings.weight * self.conf[:T]
        res, dres = reproject(site_pos.reshape(-1, 3), self.xy[:T].reshape(-1, 2), wts.ravel(),
                              camera_intrinsics(self.K, self.dist), self.R, self.t, self.settings.sigma)
        r = res.reshape(T, 2 * K)
        J = None
        if sweep.jac:
            site_J = blend_keypoints(state[0], self.blends, axis=-3, in_place=True)
            J = np.matmul(dres.reshape(T * K, 2, 3), site_J.reshape(T * K, 3, nv)).reshape(T, 2 * K, nv)
        return FrameBatch(r, J, 0.5 * float((r ** 2).sum()))
