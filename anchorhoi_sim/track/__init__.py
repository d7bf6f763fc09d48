"""Motion tracking as constrained least squares over the whole sequence.

``problem`` (variables, tangent updates), ``kernels`` (warp reprojection kernels), ``residuals``
(blocks with analytic Jacobians), ``normal`` (their normal equations as banded blocks), ``banded``
(block-pentadiagonal Cholesky, whole or in two halves), ``partition`` (a solver trial in two halves of
the sequence), ``worker`` (the process that runs the second half), ``solver`` (Levenberg-Marquardt
with bounds), ``labels`` (engaged / released contacts), ``run`` (a run directory end to end).
"""

from anchorhoi_sim.track.problem import DEFAULT_WEIGHTS, ContactPair, TrackProblem
from anchorhoi_sim.track.run import build_problem, run_track, track

__all__ = ["DEFAULT_WEIGHTS", "ContactPair", "TrackProblem", "build_problem", "run_track", "track"]
