"""The pose fitter: Levenberg-Marquardt (mujoco.minimize) over scale, root pose and hinge angles with analytic Jacobians."""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import mujoco
import mujoco.minimize
import numpy as np
from numpy.typing import NDArray
from scipy.spatial.transform import Rotation

from anchorhoi_sim.compose.constants import DISTANCE_CUTOFF, MAX_ITER, OBJECT_BODY, PENETRATION_MARGIN, REPROJ_SIGMA_PX
from anchorhoi_sim.conventions import mat_to_quat, quat_to_mat
from anchorhoi_sim.keypoints.mapping import Blend


def _skew(w: NDArray[np.float64]) -> NDArray[np.float64]:
    return np.array([[0.0, -w[2], w[1]], [w[2], 0.0, -w[0]], [-w[1], w[0], 0.0]])


def right_jacobian_so3(w: NDArray[np.float64]) -> NDArray[np.float64]:
    """``(3, 3)`` right Jacobian of ``exp``: ``exp(w + dw) ~ exp(w) exp(Jr(w) dw)``."""
    th = float(np.linalg.norm(w))
    K = _skew(w)
    if th < 1e-6:
        return np.eye(3) - 0.5 * K + K @ K / 6.0
    return np.eye(3) - (1 - math.cos(th)) / th ** 2 * K + (th - math.sin(th)) / th ** 3 * K @ K


@dataclass
class _Layout:
    """Index bookkeeping of the human in a scene model."""

    body_ids: NDArray[np.int_]          # (22,) avatar joint order
    hinge_qadr: NDArray[np.int_]        # (63,)
    hinge_dadr: NDArray[np.int_]        # (63,)
    lo: NDArray[np.float64]             # (63,)
    hi: NDArray[np.float64]
    hinge_names: tuple[str, ...]
    capsule_geoms: NDArray[np.int_]       # human collision geoms (capsules / boxes)
    object_geoms: NDArray[np.int_]
    floor_geom: int


def _layout(model: mujoco.MjModel, joint_names: Sequence[str]) -> _Layout:
    body_ids = np.array([model.body(n).id for n in joint_names])
    human = set(body_ids.tolist())
    hinges = [j for j in range(model.njnt) if model.jnt_type[j] == mujoco.mjtJoint.mjJNT_HINGE
              and model.jnt_bodyid[j] in human]
    caps = [g for g in range(model.ngeom) if model.geom_bodyid[g] in human
            and (model.geom_contype[g] != 0 or model.geom_conaffinity[g] != 0)]
    obj = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, OBJECT_BODY)
    hulls = [g for g in range(model.ngeom) if model.geom_bodyid[g] == obj and model.geom_contype[g] != 0]
    return _Layout(body_ids, model.jnt_qposadr[hinges].copy(), model.jnt_dofadr[hinges].copy(),
                   model.jnt_range[hinges, 0].copy(), model.jnt_range[hinges, 1].copy(),
                   tuple(model.joint(j).name for j in hinges), np.array(caps), np.array(hulls),
                   mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_GEOM, "floor"))


class PoseFitter:
    """Least-squares fit of the human part of a scene model's qpos.

    Parameters ``x = [s?] + t (3) + w (3) + q (63)``: optional scale, root translation, root
    rotation vector (``R = R_ref exp(w)``), hinge angles. Residual terms are appended with the
    ``add_*`` methods and :meth:`solve` runs Levenberg–Marquardt.
    """

    def __init__(self, model: mujoco.MjModel, qpos: NDArray[np.float64], joint_names: Sequence[str],
                 fit_scale: bool = False, scale: float = 1.0) -> None:
        self.m = model
        self.d = mujoco.MjData(model)
        self.L = _layout(model, joint_names)
        self.qpos = np.asarray(qpos, dtype=float).copy()
        self.fit_scale = fit_scale
        self.R_ref = quat_to_mat(self.qpos[3:7])
        self.scale = float(scale)
        self.terms: list = []
        self.nx = (1 if fit_scale else 0) + 6 + len(self.L.hinge_qadr)
        self._jacp = np.zeros((3, model.nv))
        self._cache_key: bytes | None = None
        self._cache: tuple[NDArray, NDArray] | None = None
        self.iterations = 0

    # -- parameters ------------------------------------------------------------------------------
    @property
    def _o(self) -> int:
        return 1 if self.fit_scale else 0

    def x0(self) -> NDArray[np.float64]:
        x = np.zeros(self.nx)
        if self.fit_scale:
            x[0] = self.scale
        x[self._o:self._o + 3] = self.qpos[:3] * (self.scale if self.fit_scale else 1.0)
        x[self._o + 6:] = self.qpos[self.L.hinge_qadr]
        return x

    def bounds(self) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        lo, hi = np.full(self.nx, -50.0), np.full(self.nx, 50.0)
        o = self._o
        if self.fit_scale:
            lo[0], hi[0] = 0.5, 1.5
        lo[o + 3:o + 6], hi[o + 3:o + 6] = -2 * np.pi, 2 * np.pi
        lo[o + 6:], hi[o + 6:] = self.L.lo, self.L.hi
        return lo, hi

    def s_of(self, x: NDArray[np.float64]) -> float:
        return float(x[0]) if self.fit_scale else 1.0

    def apply(self, x: NDArray[np.float64]) -> None:
        """Set ``data`` from ``x`` and run kinematics (positions in the base model scale)."""
        x = np.asarray(x, dtype=float).reshape(-1)
        o, s = self._o, self.s_of(x)
        q = self.qpos.copy()
        q[:3] = x[o:o + 3] / s
        q[3:7] = mat_to_quat(self.R_ref @ Rotation.from_rotvec(x[o + 3:o + 6]).as_matrix())
        q[self.L.hinge_qadr] = x[o + 6:]
        self.d.qpos[:] = q
        mujoco.mj_kinematics(self.m, self.d)
        mujoco.mj_comPos(self.m, self.d)

    def qpos_of(self, x: NDArray[np.float64]) -> NDArray[np.float64]:
        """Full qpos for ``x`` with the root translation in world metres (scale applied)."""
        self.apply(x)
        q = self.d.qpos.copy()
        q[:3] = np.asarray(x).reshape(-1)[self._o:self._o + 3]
        return q

    def recenter(self, x: NDArray[np.float64]) -> NDArray[np.float64]:
        """Fold the root rotation vector into ``R_ref`` (keeps ``w`` small); returns the new ``x``."""
        x = np.asarray(x, dtype=float).reshape(-1).copy()
        o = self._o
        self.R_ref = self.R_ref @ Rotation.from_rotvec(x[o + 3:o + 6]).as_matrix()
        x[o + 3:o + 6] = 0.0
        self.qpos = self.qpos_of(x)
        if self.fit_scale:
            self.qpos[:3] = x[o:o + 3] / x[0]
            self.scale = float(x[0])
        return x

    # -- point Jacobians -------------------------------------------------------------------------
    def point(self, body: int, p_base: NDArray[np.float64], x: NDArray[np.float64], site: int | None = None
              ) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """World point ``(3,)`` (scaled) and its Jacobian ``(3, nx)`` for a point rigidly attached to
        ``body`` at base-model world position ``p_base`` (after :meth:`apply`); for a site give its id
        (``mj_jacSite``), else ``mj_jac`` at the point."""
        o, s = self._o, self.s_of(x)
        if site is not None:
            mujoco.mj_jacSite(self.m, self.d, self._jacp, None, site)
        else:
            mujoco.mj_jac(self.m, self.d, self._jacp, None, p_base, body)
        J = np.zeros((3, self.nx))
        t_base = np.asarray(x).reshape(-1)[o:o + 3] / s
        if self.fit_scale:
            J[:, 0] = p_base - t_base
        J[:, o:o + 3] = self._jacp[:, 0:3]
        J[:, o + 3:o + 6] = s * self._jacp[:, 3:6] @ right_jacobian_so3(np.asarray(x).reshape(-1)[o + 3:o + 6])
        J[:, o + 6:] = s * self._jacp[:, self.L.hinge_dadr]
        return s * p_base, J

    # -- residual terms --------------------------------------------------------------------------
    def add_point_targets(self, targets: NDArray[np.float64], weights: NDArray[np.float64], *,
                          bodies: NDArray[np.int_] | None = None, sites: NDArray[np.int_] | None = None,
                          sigma: float | None = None) -> None:
        """3D targets ``(K, 3)`` (m) for body origins (``bodies``) or sites (``sites``), weighted
        ``(K,)``; quadratic, or Geman–McClure with scale ``sigma`` (m)."""
        if (bodies is None) == (sites is None):
            raise ValueError("give either bodies or sites")
        self.terms.append(("points", bodies, sites, np.asarray(targets, float), np.sqrt(weights), sigma))

    def add_reprojection(self, site_ids: NDArray[np.int_], cameras: Sequence, uv: NDArray[np.float64],
                         weights: NDArray[np.float64], sigma_px: float = REPROJ_SIGMA_PX,
                         blends: Sequence[Blend] = ()) -> None:
        """2D keypoints: ``uv`` ``(V, K, 2)`` undistorted pixels, ``weights`` ``(V, K)`` (0 = unused);
        ``blends``: keypoints that are the mean of others' sites (OpenPose's neck)."""
        self.terms.append(("reproj", site_ids, list(cameras), np.asarray(uv, float), np.asarray(weights, float),
                           sigma_px, tuple(blends)))

    def add_prior(self, weight: float, center: NDArray[np.float64] | None = None) -> None:
        c = np.zeros(len(self.L.hinge_qadr)) if center is None else np.asarray(center, float)
        self.terms.append(("prior", weight, c))

    def add_penetration(self, weight: float, margin: float = PENETRATION_MARGIN, floor: bool = True) -> None:
        """Residual ``weight * (d - margin)`` for each capsule / hull (and floor) pair with ``d < margin``."""
        if self.fit_scale:
            raise ValueError("penetration terms need a fixed scale (the object does not scale with the human)")
        pairs = [(int(g), int(h)) for g in self.L.capsule_geoms for h in self.L.object_geoms]
        if floor and self.L.floor_geom >= 0:
            pairs += [(int(g), self.L.floor_geom) for g in self.L.capsule_geoms]
        self.terms.append(("pen", pairs, weight, margin))

    def _eval_term(self, term, x) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        kind = term[0]
        nx = self.nx
        if kind == "points":
            _, bodies, sites, targets, sw, sigma = term
            r, J = np.zeros(3 * len(targets)), np.zeros((3 * len(targets), nx))
            for k in range(len(targets)):
                if sites is None:
                    p, Jp = self.point(int(bodies[k]), self.d.xpos[bodies[k]].copy(), x)
                else:
                    sid = int(sites[k])
                    p, Jp = self.point(int(self.m.site_bodyid[sid]), self.d.site_xpos[sid].copy(), x, site=sid)
                e = p - targets[k]
                if sigma is None:
                    r[3 * k:3 * k + 3], J[3 * k:3 * k + 3] = sw[k] * e, sw[k] * Jp
                else:
                    rr, dr = _gm_residual(e, sigma)
                    r[3 * k:3 * k + 3], J[3 * k:3 * k + 3] = sw[k] * rr, sw[k] * dr @ Jp
            return r, J
        if kind == "reproj":
            _, sites, cams, uv, w, sigma, blends = term
            obs = np.argwhere(w > 0)
            r, J = np.zeros(2 * len(obs)), np.zeros((2 * len(obs), nx))
            pts: dict[int, tuple[NDArray, NDArray]] = {}
            mean_of = {b.index: b.of for b in blends}

            def site_point(k: int) -> tuple[NDArray, NDArray]:
                if k not in pts:
                    if k in mean_of:
                        src = [site_point(j) for j in mean_of[k]]
                        pts[k] = (np.mean([p for p, _ in src], axis=0), np.mean([J for _, J in src], axis=0))
                    else:
                        sid = int(sites[k])
                        pts[k] = self.point(int(self.m.site_bodyid[sid]), self.d.site_xpos[sid].copy(), x, site=sid)
                return pts[k]

            for n, (v, k) in enumerate(obs):
                p, Jp = site_point(int(k))
                cam = cams[v]
                pc = cam.R @ p + cam.t
                if pc[2] < 1e-3:
                    continue     # behind the camera: no information
                K = cam.K
                u = K[0, 0] * pc[0] / pc[2] + K[0, 1] * pc[1] / pc[2] + K[0, 2]
                vv = K[1, 1] * pc[1] / pc[2] + K[1, 2]
                z = pc[2]
                dproj = np.array([[K[0, 0] / z, K[0, 1] / z, -(K[0, 0] * pc[0] + K[0, 1] * pc[1]) / z ** 2],
                                  [0.0, K[1, 1] / z, -K[1, 1] * pc[1] / z ** 2]])
                e = np.array([u, vv]) - uv[v, k]
                rr, dr = _gm_residual(e, sigma)
                sw = math.sqrt(w[v, k])
                r[2 * n:2 * n + 2] = sw * rr
                J[2 * n:2 * n + 2] = sw * dr @ dproj @ cam.R @ Jp
            return r, J
        if kind == "prior":
            _, weight, c = term
            rng = self.L.hi - self.L.lo
            q = np.asarray(x).reshape(-1)[self._o + 6:]
            J = np.zeros((len(q), nx))
            J[:, self._o + 6:] = np.diag(weight / rng)
            return weight * (q - c) / rng, J
        if kind == "pen":
            _, pairs, weight, margin = term
            r, J = np.zeros(len(pairs)), np.zeros((len(pairs), nx))
            ft = np.zeros(6)
            for n, (g1, g2) in enumerate(pairs):
                dist = mujoco.mj_geomDistance(self.m, self.d, g1, g2, DISTANCE_CUTOFF, ft)
                if dist >= margin:
                    continue
                vec = ft[3:] - ft[:3]
                norm = float(np.linalg.norm(vec))
                r[n] = weight * (dist - margin)
                if norm < 1e-9:
                    continue
                nrm = vec / norm * (1.0 if dist >= 0 else -1.0)   # d(dist)/d(p2 - p1)
                _, Jp = self.point(int(self.m.geom_bodyid[g1]), ft[:3].copy(), x)
                J[n] = -weight * nrm @ Jp                       # the object and floor are fixed
            return r, J
        raise AssertionError(kind)

    def evaluate(self, x: NDArray[np.float64]) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """Stacked residual ``(m,)`` and Jacobian ``(m, nx)`` at ``x``."""
        x = np.asarray(x, dtype=float).reshape(-1)
        key = x.tobytes()
        if key == self._cache_key and self._cache is not None:
            return self._cache
        self.apply(x)
        parts = [self._eval_term(t, x) for t in self.terms]
        r = np.concatenate([p[0] for p in parts])
        J = np.vstack([p[1] for p in parts])
        self._cache_key, self._cache = key, (r, J)
        return r, J

    def solve(self, max_iter: int = MAX_ITER) -> NDArray[np.float64]:
        """Run LM from the current state; returns the solution ``x`` (also stored in the state)."""
        x0 = self.x0()
        lo, hi = self.bounds()
        x0 = np.clip(x0, lo, hi)
        x, trace = mujoco.minimize.least_squares(
            x0, lambda x: self.evaluate(x)[0].reshape(-1, 1), bounds=(lo, hi),
            jacobian=lambda x, r: self.evaluate(x)[1], max_iter=max_iter, verbose=0, x_scale="jac",
            xtol=1e-10, gtol=1e-10)
        self.iterations += len(trace)
        return self.recenter(np.asarray(x).reshape(-1))

    def clear_terms(self) -> None:
        self.terms = []
        self._cache_key = None


def _gm_residual(e: NDArray[np.float64], sigma: float) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Geman–McClure as a residual: ``r = sigma e / sqrt(|e|^2 + sigma^2)`` (``|r|^2 = sigma^2 rho``)
    and ``dr/de``."""
    s2 = float(e @ e) + sigma * sigma
    a = sigma / math.sqrt(s2)
    return a * e, a * (np.eye(len(e)) - np.outer(e, e) / s2)
