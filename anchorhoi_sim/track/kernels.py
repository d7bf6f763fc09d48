"""Warp kernels (CPU device): per-keypoint robust reprojection residuals and their Jacobians.

One launch covers all frames x keypoints. For a keypoint with world position ``x``, observation
``o`` (px) and weight ``w = lambda_J * confidence``:

* projection (OpenCV, distortion k1, k2, p1, p2, k3, skew ``s``):
  ``xc = R x + t``, ``a = xc_x / xc_z``, ``b = xc_y / xc_z``, ``r2 = a^2 + b^2``,
  ``rad = 1 + k1 r2 + k2 r2^2 + k3 r2^3``,
  ``ad = a rad + 2 p1 a b + p2 (r2 + 2 a^2)``, ``bd = b rad + p1 (r2 + 2 b^2) + 2 p2 a b``,
  ``uv = (fx ad + s bd + cx, fy bd + cy)``; ``e = uv - o``.
* Geman-McClure ``rho(s) = sigma^2 s / (sigma^2 + s)`` of ``s = |e|^2`` (px^2) becomes least squares
  through its square root: the residual ``r = sqrt(w) * sigma * e / sqrt(sigma^2 + s)`` has
  ``|r|^2 = w rho(s)`` exactly, and its exact Jacobian is
  ``dr/dx = sqrt(w) sigma / sqrt(sigma^2 + s) * (I - e e^T / (sigma^2 + s)) * duv/dx``
  (a smooth 2x2 factor with eigenvalues 1 and sigma^2 / (sigma^2 + s)), so LM sees the true robust
  cost and a consistent Jacobian; large outliers get a bounded residual (``|r| -> sqrt(w) sigma``).
* points behind the camera (``xc_z <= 1 mm``) give zero residual and Jacobian.

Outputs: ``res`` ``(N, 2)`` and ``jac`` ``(N, 6)`` (row-major 2x3: d r / d x_world).
"""

from __future__ import annotations

import numpy as np
import warp as wp
from numpy.typing import NDArray

from anchorhoi_sim.warp_runtime import DEVICE, init_warp


@wp.kernel
def robust_reprojection(points: wp.array(dtype=wp.vec3d), obs: wp.array(dtype=wp.vec2d),
                        weight: wp.array(dtype=wp.float64), intr: wp.array(dtype=wp.float64),
                        rot: wp.array(dtype=wp.float64), trans: wp.vec3d, sigma: wp.float64,
                        res: wp.array(dtype=wp.vec2d), jac: wp.array2d(dtype=wp.float64)):
    i = wp.tid()
    x = points[i]
    X = rot[0] * x[0] + rot[1] * x[1] + rot[2] * x[2] + trans[0]
    Y = rot[3] * x[0] + rot[4] * x[1] + rot[5] * x[2] + trans[1]
    Z = rot[6] * x[0] + rot[7] * x[1] + rot[8] * x[2] + trans[2]
    w = weight[i]
    zero = wp.float64(0.0)
    one = wp.float64(1.0)
    two = wp.float64(2.0)
    if Z <= wp.float64(1.0e-3) or w <= zero:
        res[i] = wp.vec2d(zero, zero)
        for k in range(6):
            jac[i, k] = zero
        return
    fx = intr[0]
    fy = intr[1]
    cx = intr[2]
    cy = intr[3]
    sk = intr[4]
    k1 = intr[5]
    k2 = intr[6]
    p1 = intr[7]
    p2 = intr[8]
    k3 = intr[9]
    iz = one / Z
    a = X * iz
    b = Y * iz
    r2 = a * a + b * b
    rad = one + k1 * r2 + k2 * r2 * r2 + k3 * r2 * r2 * r2
    drad = k1 + two * k2 * r2 + wp.float64(3.0) * k3 * r2 * r2   # d rad / d r2
    ad = a * rad + two * p1 * a * b + p2 * (r2 + two * a * a)
    bd = b * rad + p1 * (r2 + two * b * b) + two * p2 * a * b
    # d(ad, bd) / d(a, b)
    daa = rad + a * drad * two * a + two * p1 * b + wp.float64(6.0) * p2 * a
    dab = a * drad * two * b + two * p1 * a + two * p2 * b
    dba = b * drad * two * a + two * p1 * a + two * p2 * b
    dbb = rad + b * drad * two * b + wp.float64(6.0) * p1 * b + two * p2 * a
    u = fx * ad + sk * bd + cx
    v = fy * bd + cy
    # d(u, v) / d(a, b)
    ua = fx * daa + sk * dba
    ub = fx * dab + sk * dbb
    va = fy * dba
    vb = fy * dbb
    # d(a, b) / d(X, Y, Z): a = X/Z, b = Y/Z
    # d(u, v)/d(X, Y, Z)
    uX = ua * iz
    uY = ub * iz
    uZ = -(ua * a + ub * b) * iz
    vX = va * iz
    vY = vb * iz
    vZ = -(va * a + vb * b) * iz
    # chain with R (camera from world)
    j00 = uX * rot[0] + uY * rot[3] + uZ * rot[6]
    j01 = uX * rot[1] + uY * rot[4] + uZ * rot[7]
    j02 = uX * rot[2] + uY * rot[5] + uZ * rot[8]
    j10 = vX * rot[0] + vY * rot[3] + vZ * rot[6]
    j11 = vX * rot[1] + vY * rot[4] + vZ * rot[7]
    j12 = vX * rot[2] + vY * rot[5] + vZ * rot[8]
    o = obs[i]
    e0 = u - o[0]
    e1 = v - o[1]
    s2 = sigma * sigma
    den = s2 + e0 * e0 + e1 * e1
    g = wp.sqrt(w) * sigma / wp.sqrt(den)
    res[i] = wp.vec2d(g * e0, g * e1)
    m00 = g * (one - e0 * e0 / den)
    m01 = -g * e0 * e1 / den
    m11 = g * (one - e1 * e1 / den)
    jac[i, 0] = m00 * j00 + m01 * j10
    jac[i, 1] = m00 * j01 + m01 * j11
    jac[i, 2] = m00 * j02 + m01 * j12
    jac[i, 3] = m01 * j00 + m11 * j10
    jac[i, 4] = m01 * j01 + m11 * j11
    jac[i, 5] = m01 * j02 + m11 * j12


def camera_intrinsics(K: NDArray[np.float64], dist: NDArray[np.float64]) -> NDArray[np.float64]:
    """``(10,)`` kernel intrinsics ``fx, fy, cx, cy, skew, k1, k2, p1, p2, k3``."""
    d = np.zeros(5)
    d[: min(5, len(dist))] = np.asarray(dist, float)[:5]
    return np.array([K[0, 0], K[1, 1], K[0, 2], K[1, 2], K[0, 1], *d], dtype=np.float64)


class Reprojector:
    """Robust reprojection of ``n`` points, launched repeatedly with a fixed camera and GMoF scale.

    The warp arrays alias persistent numpy buffers and the launch is recorded once, so a call only
    copies its inputs and re-runs the kernel (a plain launch spends ~0.1 ms wrapping arrays, which
    dominates for the ~20 keypoints of one frame).
    """

    def __init__(self, n: int, intr: NDArray[np.float64], R: NDArray[np.float64], t: NDArray[np.float64],
                 sigma: float) -> None:
        init_warp()
        self.n = n
        self._points = np.zeros((n, 3))
        self._obs = np.zeros((n, 2))
        self._weight = np.zeros(n)
        self._intr = np.array(intr, dtype=np.float64)
        self._rot = np.array(np.ravel(R), dtype=np.float64)
        self._res = np.empty((n, 2))        # the kernel writes every output
        self._jac = np.empty((n, 6))

        def view(a: NDArray, dtype) -> wp.array:
            return wp.array(a, dtype=dtype, device=DEVICE, copy=False)

        self._launch = wp.launch(robust_reprojection, dim=n, device=DEVICE, record_cmd=True, inputs=[
            view(self._points, wp.vec3d), view(self._obs, wp.vec2d), view(self._weight, wp.float64),
            view(self._intr, wp.float64), view(self._rot, wp.float64), wp.vec3d(*np.asarray(t, np.float64)),
            wp.float64(sigma), view(self._res, wp.vec2d), view(self._jac, wp.float64)])

    def __call__(self, points: NDArray[np.float64], obs: NDArray[np.float64], weight: NDArray[np.float64]
                 ) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """Residuals ``(n, 2)`` and Jacobians ``(n, 2, 3)`` for world points ``(n, 3)`` (m), observations
        ``(n, 2)`` px and weights ``(n,)`` (new arrays, not views of the buffers)."""
        self._points[:] = points
        self._obs[:] = obs
        self._weight[:] = weight
        self._launch.launch()
        return self._res.copy(), self._jac.reshape(self.n, 2, 3).copy()


def reproject(points: NDArray[np.float64], obs: NDArray[np.float64], weight: NDArray[np.float64],
              intr: NDArray[np.float64], R: NDArray[np.float64], t: NDArray[np.float64],
              sigma: float) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Robust residuals ``(N, 2)`` and Jacobians ``(N, 2, 3)`` w.r.t. world points ``(N, 3)`` (m).

    ``obs`` ``(N, 2)`` px, ``weight`` ``(N,)`` (lambda_J x confidence), ``sigma`` px (GMoF scale).
    """
    return Reprojector(len(points), intr, R, t, sigma)(points, obs, weight)
