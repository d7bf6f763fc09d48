"""Motion tracking as constrained least squares over the whole sequence.

``problem`` (variables, tangent updates), ``settings`` (every weight, threshold and stopping rule),
``terms`` (the residual terms, one module each, with analytic Jacobians), ``residuals`` (one
evaluation of them: the kinematics sweep), ``normal`` (their normal equations as banded blocks),
``banded`` (block-pentadiagonal Cholesky, whole or in two halves), ``partition`` (a solver trial in
two halves of the sequence), ``worker`` (the process that runs the second half), ``solver``
(Levenberg-Marquardt with bounds), ``labels`` (engaged / released contacts), ``run`` (a run
directory end to end).
"""

from anchorhoi_sim.track.problem import ContactPair, TrackProblem
from anchorhoi_sim.track.run import build_problem, run_track, track
from anchorhoi_sim.track.settings import TrackSettings

__all__ = ["ContactPair", "TrackProblem", "TrackSettings", "build_problem", "run_track", "track"]
