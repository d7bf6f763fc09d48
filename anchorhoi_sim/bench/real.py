"""Score the tracker on one real capture directory, through the commands a user runs.

A capture directory holds ``camera.json``, ``keypoints/``, ``static_hoi.json``, ``object.obj``,
``gt.npz`` and optionally ``masks/``. It runs as one case of the real-clip suite
(:mod:`anchorhoi_sim.bench.real_suite`: ``compose --interaction``, ``contacts --keypoints``, ``track``,
``check``, each a separate process), and ``gt.npz`` is read only afterwards, to score.
"""

from __future__ import annotations

import os
from pathlib import Path

from anchorhoi_sim.bench.workdir import work_directory
from anchorhoi_sim.errors import InputError

#: Default capture, relative to the repository (present on developer machines only).
DEFAULT_REAL = Path(__file__).resolve().parents[2].parent / "shared" / "real" / "plasticbox_000"


def bench_real(real_dir: str | Path = DEFAULT_REAL, *, workdir: str | Path | None = None, masks: bool = False,
               cache_dir: str | Path | None = None, interaction: str | None = None, progress: bool = True) -> dict:
    """Track the capture with the user's commands and score it: a row of
    :data:`~anchorhoi_sim.bench.real_suite.COLUMNS` (mm, degrees, s) with ``scenario``, ``seconds``
    (the track command's wall time) and ``notes`` (where each hand's pairs were found).

    ``masks``: track with the capture's object masks. ``workdir``: where the scene, contacts and run go
    (kept); default a temporary directory, removed. ``cache_dir``: the object pipeline's cache
    (``XDG_CACHE_HOME`` of the commands; default the user's). ``progress`` is accepted for the
    callers' signature; the commands run without progress bars."""
    import json

    from anchorhoi_sim.bench.real_suite import CASE_FILES, run_case

    real = Path(real_dir)
    for f in CASE_FILES + (("masks",) if masks else ()):
        if not (real / f).exists():
            raise InputError(real, f"is not a real capture directory (no {f})")
    saved = os.environ.get("XDG_CACHE_HOME")
    if cache_dir is not None:
        os.environ["XDG_CACHE_HOME"] = str(cache_dir)
    try:
        with work_directory(workdir, "bench_real_") as tmp:
            res = run_case(real, tmp, masks, interaction)
            row = dict(res.row, scenario=f"real:{real.name}", seconds=res.row["track_s"])
            contacts = tmp / f"contacts_{'masks' if masks else 'nomasks'}.json"
            pairs = json.loads(contacts.read_text())["pairs"] if contacts.is_file() else []
            found = {}
            for p in pairs:
                found.setdefault(p["body"], set()).add(int(p.get("frame", 0)))
            row["notes"] = "; ".join(f"{b}: {sum(q['body'] == b for q in pairs)} pairs from frame "
                                     f"{min(frames)}" for b, frames in found.items()) or "no contact pairs"
            if row["status"] != "ok":
                row["notes"] += f"; {row['status']}"
            return row
    finally:
        if cache_dir is not None:
            if saved is None:
                os.environ.pop("XDG_CACHE_HOME", None)
            else:
                os.environ["XDG_CACHE_HOME"] = saved
