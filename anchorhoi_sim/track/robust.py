"""Geman-McClure robust residuals: ``|r|^2 = scale^2 rho_GM(|v|)`` with ``rho_GM(x) = sigma^2 x^2 /
(sigma^2 + x^2)``, quadratic near 0 and bounded by ``sigma^2`` far off, so one wrong cue costs a bounded
amount."""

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
