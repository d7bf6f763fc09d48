"""Physics checks of a run (``anchorhoi-sim check``).

:func:`check_run` opens ``RUN/``, measures penetration (human-object on the full meshes, floor, self,
volume), contact (anchor pairs, ratio, labels), foot skating (OMOMO), joint limits, jitter and
dynamics (inverse-dynamics residuals, forward simulation of the object), compares each with the
thresholds of :mod:`.config` (a check with nothing to measure on the run is "not evaluated", never a
pass: rules in :mod:`.checks`) and returns the report dict; :func:`write_report` writes
``RUN/report.json`` and ``RUN/report.html``.

Modules: :mod:`.surfaces` (kinematics, meshes), :mod:`.kernels` (warp signed distance),
:mod:`.penetration`, :mod:`.floor`, :mod:`.contact`, :mod:`.skating`, :mod:`.dynamics`,
:mod:`.simulate`, :mod:`.checks` (orchestration), :mod:`.report` (JSON/HTML), :mod:`.config`.
"""

from __future__ import annotations

from pathlib import Path

from anchorhoi_sim.physics.config import DEFAULTS, Thresholds, load_thresholds, thresholds_from_dict
from anchorhoi_sim.physics.report import render_html, write_report


def check_run(run, thresholds: Thresholds = DEFAULTS, progress: bool = False) -> dict:
    """The physics report of ``run`` (a path or an opened :class:`~anchorhoi_sim.run_dir.Run`)."""
    from anchorhoi_sim.physics.checks import run_checks
    from anchorhoi_sim.run_dir import open_run

    if isinstance(run, (str, Path)):
        run = open_run(run)
    return run_checks(run, thresholds, progress=progress)


__all__ = ["DEFAULTS", "Thresholds", "load_thresholds", "thresholds_from_dict", "check_run", "write_report",
           "render_html"]
