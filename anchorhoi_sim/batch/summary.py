"""The batch summary: one row per clip, printed as a table and written as ``OUT/summary.csv``.

Columns (:data:`COLUMNS`): the clip, its status (``done``: ran now; ``skipped``: finished by an earlier
run, numbers read from its ``batch.json``; ``error``: the one-line reason in ``error``), the node that
ran it (the Ray node id, or the host name of a process pool's machine), frames and
anchor contact pairs, the wall time of each stage and of the whole clip (s), and the physics check:
PASS/FAIL, the failed checks, the deepest human-object and human-floor penetration (mm) and the foot
skating value (as ``report.json`` has it: the fraction of planted-foot frames that slide).
"""

from __future__ import annotations

import csv
import io
import math
import os
from pathlib import Path

#: (key, header, format) of the printed table; the CSV has the keys as its header.
COLUMNS: list[tuple[str, str, str]] = [
    ("clip", "clip", "{}"), ("status", "status", "{}"), ("node", "node", "{}"), ("frames", "frames", "{:d}"), ("pairs", "pairs", "{:d}"),
    ("compose_s", "compose s", "{:.1f}"), ("contacts_s", "contacts s", "{:.1f}"), ("track_s", "track s", "{:.1f}"),
    ("check_s", "check s", "{:.1f}"), ("total_s", "total s", "{:.1f}"), ("check", "check", "{}"),
    ("human_object_penetration", "obj pen mm", "{:.1f}"), ("human_floor_penetration", "floor pen mm", "{:.1f}"),
    ("foot_skating", "skating", "{:.2f}"), ("failed", "failed checks", "{}"), ("error", "error", "{}"),
]
SUMMARY_FILE = "summary.csv"
SUMMARY_KIND = "batch-summary"


def _cell(row: dict, key: str, fmt: str) -> str:
    v = row.get(key)
    if v is None or (isinstance(v, float) and math.isnan(v)):
        return ""
    if isinstance(v, (int, float)) and not isinstance(v, bool):
        return fmt.format(v)
    return str(v)


def format_summary(rows: list[dict], width: int = 80) -> str:
    """The plain-text table of ``rows`` (an error is cut to ``width`` characters; the CSV has it whole)."""
    head = [h for _, h, _ in COLUMNS]
    body = [[_cell(r, k, f)[:width] for k, _, f in COLUMNS] for r in rows]
    widths = [max(len(h), *(len(b[i]) for b in body)) if body else len(h) for i, h in enumerate(head)]

    def line(cells: list[str]) -> str:
        return "  ".join(c.ljust(w) if i in (0, 1, 2, len(cells) - 1) else c.rjust(w)
                         for i, (c, w) in enumerate(zip(cells, widths))).rstrip()

    return "\n".join([line(head), line(["-" * w for w in widths]), *(line(b) for b in body)])


def totals_line(rows: list[dict], wall: float) -> str:
    """``N clips: a done, b skipped, c errors; d check failures; wall W s``."""
    n = {s: sum(r.get("status") == s for r in rows) for s in ("done", "skipped", "error")}
    fails = sum(r.get("check") == "FAIL" for r in rows)
    return (f"{len(rows)} clips: {n['done']} done, {n['skipped']} skipped (finished earlier), {n['error']} "
            f"error(s); {fails} failed a physics check; {wall:.1f} s")


def summary_csv(rows: list[dict]) -> str:
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow([k for k, _, _ in COLUMNS])
    for r in rows:
        w.writerow([("" if r.get(k) is None or (isinstance(r.get(k), float) and math.isnan(r[k]))
                     else (f"{r[k]:.4f}" if isinstance(r[k], float) else r[k])) for k, _, _ in COLUMNS])
    return buf.getvalue()


def write_summary(out: str | os.PathLike[str], rows: list[dict]) -> Path:
    """Write ``OUT/summary.csv`` (replacing the one an earlier run of the batch wrote, nothing else)."""
    from anchorhoi_sim.outputs import staged_file

    path = Path(out) / SUMMARY_FILE
    with staged_file(path, SUMMARY_KIND, overwrite=True) as tmp:
        tmp.write_text(summary_csv(rows), encoding="utf-8")
    return path
