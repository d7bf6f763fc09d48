"""One clip of a batch, in the process that runs it: the single-clip commands, staged, then committed.

The clip's stages are the ``anchorhoi-sim`` commands of :func:`~anchorhoi_sim.batch.manifest.pipeline_commands`,
run in this process through the CLI's own parser and command functions (the same validation, the same
files), with their output captured. Everything is written under a staging directory beside the clip's
output (``OUT/.CLIP.partial-PID-RANDOM``, :mod:`anchorhoi_sim.outputs`)::

    .CLIP.partial-PID-RANDOM/scene/          compose
    .CLIP.partial-PID-RANDOM/contacts.json   contacts
    .CLIP.partial-PID-RANDOM/run/            track, then check (report.json, report.html), batch.json

and only then is ``run/`` renamed (atomically, never over anything) to ``OUT/CLIP``: the run directory
``track`` writes, which ``check``, ``export`` and ``replay`` open. ``OUT/CLIP`` therefore exists only when
the clip is finished; its ``batch.json`` records the clip's inputs and stage results, listed in the
run's manifest. A clip killed part-way leaves only its staging directory, which the next write of
that clip removes (its process no longer runs).

A failing stage ends the clip with one line: the :class:`InputError` message of the command, or the
exception's type and message (the traceback goes to ``OUT/logs/CLIP.log``).
"""

from __future__ import annotations

import contextlib
import io
import json
import math
import os
import shutil
import sys
import time
import traceback
from pathlib import Path

from anchorhoi_sim.batch.manifest import Clip, pipeline_commands
from anchorhoi_sim.errors import InputError

#: The clip record inside a finished run directory.
BATCH_FILE = "batch.json"
LOG_DIR = "logs"
STAGES = ("compose", "contacts", "track", "check")
#: The checks whose values the summary shows (mm).
MAIN_CHECKS = ("human_object_penetration", "human_floor_penetration", "foot_skating")
#: What every batch process sets before anything imports numpy: one BLAS thread, and no track worker
#: process (the batch already runs one clip per core).
TASK_ENV = {"OMP_NUM_THREADS": "1", "ANCHORHOI_WORKERS": "0"}


class StageFailed(Exception):
    """A stage of a clip failed: ``line`` is the one-line reason, ``log`` what it printed."""

    def __init__(self, stage: str, line: str, log: str) -> None:
        super().__init__(f"{stage}: {line}")
        self.stage, self.line, self.log = stage, line, log


def run_stage(stage: str, argv: list[str]) -> tuple[int, float, str]:
    """Run ``anchorhoi-sim ARGV`` in this process: ``(exit status, seconds, what it printed)``; a failure
    raises :class:`StageFailed` (``check`` exiting 1, a failed physics check, is a result, not a failure)."""
    from anchorhoi_sim.cli import _parser

    buf = io.StringIO()
    t0 = time.perf_counter()
    try:
        with contextlib.redirect_stdout(buf), contextlib.redirect_stderr(buf):
            try:
                args = _parser().parse_args(argv)
            except SystemExit:
                lines = buf.getvalue().strip().splitlines() or ["(no message)"]
                raise StageFailed(stage, lines[-1], buf.getvalue()) from None
            code = int(args.func(args) or 0)
    except StageFailed:
        raise
    except InputError as err:
        raise StageFailed(stage, str(err), buf.getvalue()) from None
    except OSError as err:
        raise StageFailed(stage, f"{err.filename or 'output'}: {err.strerror or err}",
                          buf.getvalue() + traceback.format_exc()) from None
    except Exception as err:             # noqa: BLE001 -- one clip's bug must not end the batch
        line = " ".join(f"{type(err).__name__}: {err}".split())[:300]
        raise StageFailed(stage, line, buf.getvalue() + traceback.format_exc()) from None
    if code not in (0, 1) or (code == 1 and stage != "check"):
        raise StageFailed(stage, f"exit status {code}", buf.getvalue())
    return code, time.perf_counter() - t0, buf.getvalue()


def node_name() -> str:
    """The Ray node id (12 hex digits) when this runs as a Ray task, else the host name."""
    ray = sys.modules.get("ray")
    if ray is not None and ray.is_initialized():
        return ray.get_runtime_context().get_node_id()[:12]
    return os.uname().nodename


def clip_target(out: Path, clip: Clip) -> Path:
    return Path(out) / clip.clip


def finished_record(target: Path) -> dict | None:
    """The ``batch.json`` record of a finished clip at ``target`` (our run manifest listing it and every
    file it lists present), else None."""
    from anchorhoi_sim.outputs import read_manifest

    info = read_manifest(target)
    if info is None or info.get("kind") != "run" or BATCH_FILE not in info["files"]:
        return None
    if not all((target / f).is_file() or (target / f).is_symlink() for f in info["files"]):
        return None
    try:
        record = json.loads((target / BATCH_FILE).read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return None
    return record if isinstance(record, dict) and isinstance(record.get("clip"), dict) else None


def _check_numbers(run: Path, target: Path) -> dict:
    """``check``: PASS/FAIL, ``failed``: failed check names, and the values of :data:`MAIN_CHECKS`. The
    report is rewritten naming ``target``, where the run is about to be renamed, not its staging path."""
    from anchorhoi_sim.physics.report import write_report

    report = json.loads((run / "report.json").read_text(encoding="utf-8"))
    report["run"] = str(target)
    write_report(run, report)
    out: dict = {"check": "PASS" if report.get("passed") else "FAIL", "failed": ";".join(report.get("failed", []))}
    for name in MAIN_CHECKS:
        c = report.get("checks", {}).get(name, {})
        v = c.get("value")
        out[name] = float(v) if isinstance(v, (int, float)) else math.nan
    return out


def run_clip(clip: Clip, out: str | os.PathLike[str]) -> dict:
    """Run ``clip`` into ``OUT/CLIP`` (see the module docstring) and return its summary row: ``status``
    ``done`` or ``error`` (with ``error``, one line), ``frames``, ``pairs``, per-stage seconds
    (``compose_s`` ...), ``total_s``, the check's numbers. Never raises for a clip's own problem."""
    from anchorhoi_sim.outputs import clean_stale_siblings, make_staging_dir, record_files, rename_noreplace

    for k, v in TASK_ENV.items():
        os.environ[k] = v
    out = Path(out)
    target = clip_target(out, clip)
    row: dict = {"clip": clip.clip, "status": "error", "node": node_name()}
    log = io.StringIO()
    t_start = time.perf_counter()
    staging = None
    try:
        with contextlib.redirect_stderr(log):
            clean_stale_siblings(target)
        staging = make_staging_dir(target)
        scene, contacts, run = staging / "scene", staging / "contacts.json", staging / "run"
        commands = pipeline_commands(clip, scene, contacts, run)
        stages = {}
        for stage in STAGES:
            log.write(f"$ anchorhoi-sim {' '.join(commands[stage])}\n")
            code, seconds, printed = run_stage(stage, commands[stage])
            log.write(printed)
            stages[stage] = {"exit": code, "seconds": seconds}
            row[f"{stage}_s"] = seconds
        with np_load(run / "motion.npz") as m:
            row["frames"] = int(len(m["qpos"]))
        row["pairs"] = len(json.loads(contacts.read_text(encoding="utf-8")).get("pairs", []))
        row.update(_check_numbers(run, target))
        row["total_s"] = time.perf_counter() - t_start
        record = {"clip": clip.spec(), "row": {k: v for k, v in row.items() if k != "status"}, "stages": stages}
        (run / BATCH_FILE).write_text(json.dumps(record, indent=1) + "\n", encoding="utf-8")
        record_files(run, [BATCH_FILE], "batch")
        try:
            rename_noreplace(run, target)
        except FileExistsError:
            if finished_record(target) is None:
                raise InputError(target, "appeared while the clip ran and is not a finished clip of this batch; "
                                         "left untouched") from None
            log.write(f"{target} was finished meanwhile by another process; kept that one\n")
        row["status"] = "done"
    except StageFailed as exc:
        log.write(exc.log)
        row["error"] = f"{exc.stage}: {exc.line}"
    except InputError as err:
        row["error"] = str(err)
    except OSError as err:
        row["error"] = f"{err.filename or target}: {err.strerror or err}"
        log.write(traceback.format_exc())
    finally:
        if staging is not None:
            shutil.rmtree(staging, ignore_errors=True)
    row.setdefault("total_s", time.perf_counter() - t_start)
    _write_log(out, clip, log.getvalue(), row)
    return row


@contextlib.contextmanager
def np_load(path: Path):
    import numpy as np

    with np.load(path, allow_pickle=False) as z:
        yield z


def _write_log(out: Path, clip: Clip, text: str, row: dict) -> None:
    """``OUT/logs/CLIP.log``: every command line and what it printed (replaced on each attempt)."""
    logs = out / LOG_DIR
    try:
        logs.mkdir(exist_ok=True)
        path = logs / f"{clip.clip}.log"
        tmp = logs / f".{clip.clip}.log.{os.getpid()}"
        tmp.write_text(text + f"\n{row['status']}{': ' + row['error'] if 'error' in row else ''}\n", encoding="utf-8")
        os.replace(tmp, path)
    except OSError:
        pass                                     # the log is a convenience; the summary has the verdict
