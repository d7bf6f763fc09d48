"""Motion tracking as constrained least squares over the whole sequence.

``problem`` (variables, tangent updates), ``kernels`` (warp reprojection kernels), ``residuals``
(blocks with analytic Jacobians), ``solver`` (banded Levenberg-Marquardt with bounds), ``labels``
(engaged / released contacts), ``run`` (a run directory end to end).
"""

from anchorhoi_sim.track.problem import DEFAULT_WEIGHTS, ContactPair, TrackProblem
from anchorhoi_sim.track.run import build_problem, run_track, track

__all__ = ["DEFAULT_WEIGHTS", "ContactPair", "TrackProblem", "build_problem", "run_track", "track"]
