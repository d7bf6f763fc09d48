"""Motion tracking as constrained least squares over the whole sequence.

``problem`` (variables, tangent updates), ``settings`` (every weight, threshold and stopping rule),
``terms`` (the residual terms, one module each, with analytic Jacobians), ``residuals`` (one
evaluation of them: the kinematics sweep), ``normal`` (their normal equations as banded blocks),
``banded`` (block-pentadiagonal Cholesky, whole or in two halves), ``partition`` (a solver trial in
two halves of the sequence), ``worker`` (the process that runs the second half), ``solver``
(Levenberg-Marquardt with bounds), ``labels`` (engaged / released contacts), ``run`` (a run
directory end to end).

The names below load on first use, so that importing a light submodule (``worker``, ``split``)
does not load the solver (MuJoCo, warp, scipy).
"""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING, Any

_EXPORTS = {"ContactPair": "anchorhoi_sim.track.problem", "TrackProblem": "anchorhoi_sim.track.problem",
            "TrackSettings": "anchorhoi_sim.track.settings", "build_problem": "anchorhoi_sim.track.run",
            "run_track": "anchorhoi_sim.track.run", "track": "anchorhoi_sim.track.run"}

__all__ = ["ContactPair", "TrackProblem", "TrackSettings", "build_problem", "run_track", "track"]

if TYPE_CHECKING:
    from anchorhoi_sim.track.problem import ContactPair as ContactPair, TrackProblem as TrackProblem
    from anchorhoi_sim.track.run import build_problem as build_problem, run_track as run_track, track as track
    from anchorhoi_sim.track.settings import TrackSettings as TrackSettings


def __getattr__(name: str) -> Any:
    module = _EXPORTS.get(name)
    if module is None:
        raise AttributeError(f"module 'anchorhoi_sim.track' has no attribute {name!r}")
    value = getattr(importlib.import_module(module), name)
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(_EXPORTS))
