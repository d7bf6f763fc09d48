"""The batch driver: which clips still need running, running them, and the summary.

The output directory ``OUT`` holds one run directory per finished clip (``OUT/CLIP``), ``OUT/logs/``
(each attempted clip's commands and what they printed) and ``OUT/summary.csv``; its manifest
(``anchorhoi_sim.json``, kind ``batch``) marks it as a batch output. ``OUT`` is new, empty, or an
earlier batch output, which a rerun resumes: a clip whose run directory is finished and was made
from the same row is skipped; a clip that is absent (never run, failed, or killed part-way) runs; an
``OUT/CLIP`` that is not a finished clip of the same row is left untouched and becomes an error row.
"""

from __future__ import annotations

import json
import os
import secrets
import time
from collections.abc import Callable
from pathlib import Path

from anchorhoi_sim.batch.clip import clip_target, finished_record
from anchorhoi_sim.batch.manifest import Clip
from anchorhoi_sim.errors import InputError

BATCH_KIND = "batch"


def prepare_out(out: str | os.PathLike[str]) -> Path:
    """``out`` made absolute and ready: created (its parent must exist) with a batch manifest, or an
    empty directory given one, or an earlier batch output; anything else is an :class:`InputError`."""
    from anchorhoi_sim.outputs import MANIFEST_NAME, WRITER, read_manifest

    out = Path(os.path.abspath(out))
    if out.is_symlink() or (os.path.lexists(out) and not out.is_dir()):
        raise InputError(out, "exists and is not a directory; give a directory for the batch's runs")
    if out.is_dir():
        info = read_manifest(out)
        if info is not None and info.get("kind") == BATCH_KIND:
            return out
        if info is not None or any(out.iterdir()):
            raise InputError(out, "exists and is not an anchorhoi-sim batch output (nothing in it is touched); "
                                  "give a new or empty directory, or the --out of an earlier batch to resume it")
    else:
        if not out.parent.is_dir():
            raise InputError(out, f"parent directory {out.parent} does not exist")
        try:
            out.mkdir()
        except OSError as exc:
            raise InputError(out, f"cannot create it ({exc.strerror})") from None
    info = {"writer": WRITER, "kind": BATCH_KIND, "id": secrets.token_hex(16), "files": []}
    tmp = out / f".{MANIFEST_NAME}.partial-{os.getpid()}"
    try:
        tmp.write_text(json.dumps(info, indent=1, sort_keys=True) + "\n", encoding="utf-8")
        os.replace(tmp, out / MANIFEST_NAME)
    except OSError as exc:
        raise InputError(out, f"cannot write in it ({exc.strerror})") from None
    return out


def _differs(old: dict, new: dict) -> str:
    keys = sorted(set(old) | set(new))
    k = next(k for k in keys if old.get(k) != new.get(k))
    return f"{k}: {old.get(k)!r} then, {new.get(k)!r} now"


def plan(clips: list[Clip], out: Path) -> tuple[list[Clip], dict[str, dict]]:
    """``(clips to run, {clip: row} of those settled already)``: finished earlier (``skipped``, the row
    it recorded) or blocked by something else at ``OUT/CLIP`` (``error``)."""
    todo, settled = [], {}
    for c in clips:
        target = clip_target(out, c)
        record = finished_record(target)
        if record is not None:
            if record["clip"] == c.spec():
                settled[c.clip] = {**record.get("row", {}), "clip": c.clip, "status": "skipped"}
            else:
                settled[c.clip] = {"clip": c.clip, "status": "error",
                                   "error": f"{target}: finished from other inputs ({_differs(record['clip'], c.spec())}); "
                                            "left untouched: remove it to redo the clip, or use another --out"}
        elif os.path.lexists(target):
            settled[c.clip] = {"clip": c.clip, "status": "error",
                               "error": f"{target}: exists and is not a finished clip of a batch; left untouched"}
        else:
            todo.append(c)
    return todo, settled


def run_batch(clips: list[Clip], out: Path, *, backend: str, jobs: int, address: str | None = None,
              progress: bool = True, echo: Callable[[str], None] = print) -> tuple[list[dict], float]:
    """Run the unfinished ``clips`` into ``out`` (prepared by :func:`prepare_out`) on ``backend``;
    returns the summary rows in manifest order and the wall time (s). ``echo`` gets one line per clip
    as it finishes."""
    from anchorhoi_sim.batch.backends import run_clips
    from anchorhoi_sim.progress import progress_bar

    t0 = time.perf_counter()
    todo, rows = plan(clips, out)
    if rows:
        skipped = sum(r["status"] == "skipped" for r in rows.values())
        echo(f"{skipped} clip(s) finished earlier, skipped; {len(todo)} to run")
    if todo:
        bar = progress_bar(total=len(todo), enabled=progress, desc="batch", unit="clip", leave=True)
        with bar:
            for row in run_clips(todo, out, backend, jobs, address):
                rows[row["clip"]] = row
                what = (f"error: {row.get('error', '')}" if row["status"] == "error"
                        else f"{row.get('frames', 0)} frames, check {row.get('check', '-')}")
                line = f"{row['clip']}: {row['status']} in {row.get('total_s', 0.0):.1f} s ({what})"
                (echo if bar.disable else bar.write)(line)
                bar.update(1)
    return [rows[c.clip] for c in clips], time.perf_counter() - t0
