"""Geman-McClure robust residuals: ``|r|^2 = scale^2 rho_GM(|v|)`` with ``rho_GM(x) = sigma^2 x^2 /
(sigma^2 + x^2)``, quadratic near 0 and bounded by ``sigma^2`` far off, so one wrong cue costs a bounded
amount.

Two Gauss-Newton models of the same cost ``1/2 scale^2 rho_GM(|v|)``, with the same (exact) gradient:

* :func:`gmof_vector`: the square root ``r(v)`` and its exact Jacobian. Its curvature along ``v``
  falls as ``sigma^6 / (sigma^2 + |v|^2)^3``, so a row well past ``sigma`` is modelled as nearly
  flat and LM creeps it back in small steps.
* :func:`gmof_reweighted`: iteratively reweighted rows ``w v`` with the weight ``w = scale
  sqrt(rho')`` held, ``rho' = sigma^4 / (sigma^2 + |v|^2)^2`` the derivative of ``rho_GM`` with
  respect to ``|v|^2`` (Ceres' corrector where ``rho'' < 0``, as it is everywhere for Geman-McClure):
  a plain quadratic pull of curvature ``scale^2 rho'`` in every direction. The rows are a model,
  not the cost's square root: the cost is ``1/2 |gmof_vector(v)|^2``.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray


def gmof_vector(v: NDArray[np.float64], sigma: float, scale: NDArray[np.float64]
                ) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Geman-McClure square root of vectors ``v`` ``(..., k)``: ``r = scale sigma v / sqrt(sigma^2 +
    |v|^2)`` (``|r|^2 = scale^2 rho_GM(|v|)``) and ``d r / d v`` ``(..., k, k)``; ``scale``
    broadcasts against ``v``."""
    den = np.sqrt(sigma * sigma + np.einsum("...i,...i->...", v, v))[..., None]
    r = scale * sigma * v / den
    dr = scale[..., None] * sigma * (np.eye(v.shape[-1]) / den[..., None] - v[..., :, None] * v[..., None, :]
                                     / den[..., None] ** 3)
    return r, dr


def gmof_reweighted(v: NDArray[np.float64], sigma: float, scale: NDArray[np.float64]
                    ) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Reweighted model rows of ``1/2 scale^2 rho_GM(|v|)`` for vectors ``v`` ``(..., k)``: ``r = w v``
    and the weight ``w = scale sigma^2 / (sigma^2 + |v|^2)`` ``(..., 1)`` (``scale`` broadcasts against
    ``v``). The model Jacobian is ``w dv/dq`` (weight held), so ``J^T r`` is the exact gradient
    ``scale^2 rho' (dv/dq)^T v``."""
    w = scale * sigma * sigma / (sigma * sigma + np.einsum("...i,...i->...", v, v))[..., None]
    return w * v, w
