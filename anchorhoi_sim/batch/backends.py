"""Where a batch's clips run: Ray tasks, or a local process pool when Ray is not installed.

Both run :func:`anchorhoi_sim.batch.clip.run_clip` once per clip, one clip per CPU, with
:data:`~anchorhoi_sim.batch.clip.TASK_ENV` in the clip's environment (one BLAS thread, no track worker
process), and yield each clip's summary row as it finishes, in completion order.

* ``ray``: one task per clip declaring ``num_cpus=1`` (``runtime_env`` sets the variables).
  ``ray.init()`` starts a local instance with ``jobs`` CPUs, or joins the cluster at ``address``
  (``ray start --head`` on one machine, ``ray start --address HEAD:PORT`` on the others), where every
  node must see the manifest's files and ``--out`` at the same paths (a shared file system).
* ``process``: ``jobs`` worker processes of this machine (spawned, so nothing this process loaded is
  shared); a worker that dies (a crash, the OOM killer) costs only the clips it was running, which
  become error rows, and the rest go on in a fresh pool.

A process that dies with ``kill -9`` takes its clips with it: pool workers get SIGKILL when their
parent dies (Linux), Ray ends a dead driver's tasks; their staging directories are removed by the
next run of the same clips.
"""

from __future__ import annotations

import os
from collections.abc import Iterator
from pathlib import Path

from anchorhoi_sim.batch.clip import TASK_ENV, run_clip
from anchorhoi_sim.batch.manifest import Clip
from anchorhoi_sim.errors import InputError

BACKENDS = ("auto", "ray", "process")


def ray_available() -> bool:
    import importlib.util

    return importlib.util.find_spec("ray") is not None


def resolve_backend(name: str, address: str | None) -> str:
    """``auto`` -> ``ray`` when Ray is importable, else ``process``; an explicit ``ray`` without it (or
    ``--address`` without Ray) is an :class:`InputError` naming the extra."""
    if name not in BACKENDS:
        raise InputError("--backend", f"unknown backend {name!r}; one of {', '.join(BACKENDS)}")
    have = ray_available()
    if (name == "ray" or address) and not have:
        raise InputError("--backend ray" if name == "ray" else "--address",
                         'needs Ray: pip install "anchorhoi-sim[batch]" (or pip install "ray[default]")')
    if address and name == "process":
        raise InputError("--address", "goes with the Ray backend, not --backend process")
    return "ray" if name == "ray" or (name == "auto" and have) else "process"


def usable_cpus() -> int:
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:
        return os.cpu_count() or 1


def error_row(clip: Clip, message: str) -> dict:
    return {"clip": clip.clip, "status": "error", "error": " ".join(message.split())[:300]}


# --------------------------------------------------------------------------- process pool

def _worker_init() -> None:
    """In each pool worker, before any clip: the task environment, and death with the parent (Linux)."""
    os.environ.update(TASK_ENV)
    try:
        import ctypes
        import signal

        ctypes.CDLL("libc.so.6", use_errno=True).prctl(1, signal.SIGKILL)     # PR_SET_PDEATHSIG
    except (OSError, AttributeError):
        pass


def run_process_pool(clips: list[Clip], out: Path, jobs: int) -> Iterator[dict]:
    """Summary rows of ``clips`` run by ``jobs`` local worker processes (see the module docstring)."""
    import multiprocessing
    from concurrent.futures import ProcessPoolExecutor, as_completed
    from concurrent.futures.process import BrokenProcessPool

    ctx = multiprocessing.get_context("spawn")
    pending = list(clips)
    suspects: set[str] = set()      # clips lost with a pool that broke: each then runs in a pool of its own
    while pending:
        solo = [c for c in pending if c.clip in suspects][:1]
        running = solo or pending
        lost: list[Clip] = []
        with ProcessPoolExecutor(max_workers=1 if solo else jobs, mp_context=ctx, initializer=_worker_init) as ex:
            futures = {ex.submit(run_clip, c, str(out)): c for c in running}
            for f in as_completed(futures):
                clip = futures[f]
                try:
                    yield f.result()
                except BrokenProcessPool:
                    lost.append(clip)
                except Exception as exc:          # noqa: BLE001 -- e.g. a result that cannot be sent back
                    yield error_row(clip, f"{type(exc).__name__}: {exc}")
        if solo:                                  # alone in its pool: it is the clip whose process died
            if lost:
                yield error_row(solo[0], "the process running this clip died (a crash or the out-of-memory "
                                         "killer); see logs/ for how far it got")
            pending.remove(solo[0])
        else:
            pending = lost
            suspects = {c.clip for c in lost}


# --------------------------------------------------------------------------- Ray

def run_ray(clips: list[Clip], out: Path, jobs: int, address: str | None) -> Iterator[dict]:
    """Summary rows of ``clips`` run as Ray tasks (see the module docstring)."""
    import logging

    import ray

    started = False
    if not ray.is_initialized():
        kwargs = dict(include_dashboard=False, log_to_driver=False, logging_level=logging.WARNING,
                      configure_logging=True)
        try:
            if address:
                ray.init(address=address, **kwargs)
            else:
                ray.init(num_cpus=jobs, **kwargs)
        except Exception as err:          # Ray raises bare Exceptions for a node that does not come up
            from anchorhoi_sim.errors import InputError

            reason = (str(err).strip().splitlines() or [type(err).__name__])[0]
            raise InputError(f"--address {address}" if address else "ray",
                             f"could not start Ray ({reason}); --backend process runs the clips without it") from None
        started = True
    try:
        task = ray.remote(run_clip).options(num_cpus=1, max_retries=0, runtime_env={"env_vars": dict(TASK_ENV)})
        refs = {task.remote(c, str(out)): c for c in clips}
        while refs:
            done, _ = ray.wait(list(refs), num_returns=1)
            for ref in done:
                clip = refs.pop(ref)
                try:
                    yield ray.get(ref)
                except ray.exceptions.RayError as exc:        # the worker died, or the task could not run
                    first = (str(exc).strip().splitlines() or [type(exc).__name__])[0]
                    yield error_row(clip, f"Ray: {type(exc).__name__}: {first}")
    finally:
        if started:
            ray.shutdown()


def run_clips(clips: list[Clip], out: Path, backend: str, jobs: int, address: str | None = None) -> Iterator[dict]:
    """Summary rows of ``clips`` on ``backend`` (``ray`` or ``process``), as they finish."""
    if backend == "ray":
        return run_ray(clips, out, jobs, address)
    return run_process_pool(clips, out, jobs)
