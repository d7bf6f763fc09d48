"""A helper process that runs the second half of a split sequence (:mod:`~anchorhoi_sim.track.partition`).

The solver's work per trial is per-frame MuJoCo queries and a banded factorisation, both split in
two halves (:class:`~anchorhoi_sim.track.partition.SplitSequence`); with a second core, this process
takes the second half. It is started as a fresh interpreter that runs
:func:`~anchorhoi_sim.track.worker_main.main` on a socket
(:data:`WORKER_COMMAND`: nothing of the caller's script runs in it), talks over that socket, and shares the
halves' arrays through one memory-mapped file (unlinked as soon as both sides have mapped it).

The caller's side is :class:`Worker` and :func:`placement`: the first split solve starts the worker
and runs its second half in-process while the worker boots; later solves hand it to the worker. Set
``ANCHORHOI_WORKERS=0`` to never start one. Results are the same either way (the second half's
arithmetic does not depend on where it runs).

The ``track`` command starts the worker before the solver's modules load
(:func:`start_for_keypoints`), and :class:`Job` runs one function of this package there while the
caller does other work (the masks' object path during the warm start).
"""

from __future__ import annotations

import atexit
import dataclasses
import mmap
import os
import pickle
import socket
import subprocess
import sys
import tempfile
import threading
from multiprocessing.connection import Connection

from anchorhoi_sim.track.arrays import ArrayBundle, array_layout

#: Environment variable: ``0`` keeps every solve in one process.
WORKERS_ENV = "ANCHORHOI_WORKERS"

#: What the worker's interpreter runs (``python -c WORKER_COMMAND FD``). Not ``-m``: running a module of
#: this package as ``__main__`` imports it twice (the package imports it first) and Python warns so.
WORKER_COMMAND = "import sys; from anchorhoi_sim.track.worker_main import main; main(int(sys.argv[1]))"


def _usable_cpus() -> int:
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:                      # not Linux
        return os.cpu_count() or 1


def workers_enabled() -> bool:
    """Whether split solves may use a worker process: two or more usable cores and
    ``ANCHORHOI_WORKERS`` not ``0``."""
    return os.environ.get(WORKERS_ENV, "").strip() != "0" and _usable_cpus() >= 2


def _free_bytes(folder: str) -> int:
    try:
        st = os.statvfs(folder)
    except (AttributeError, OSError):
        return 0
    return st.f_bavail * st.f_frsize


class _SharedFile:
    """A memory-mapped scratch file both processes map: in ``/dev/shm`` if it has room (containers
    often give it 64 MB), else in the temporary directory. Its blocks are allocated up front, so a
    full file system fails here (``OSError``) rather than in a later write to the mapping."""

    def __init__(self, size: int) -> None:
        shm = "/dev/shm"
        folder = shm if os.path.isdir(shm) and _free_bytes(shm) > 2 * size else tempfile.gettempdir()
        fd, self.path = tempfile.mkstemp(prefix="anchorhoi_", dir=folder)
        try:
            if hasattr(os, "posix_fallocate"):
                os.posix_fallocate(fd, 0, size)
            else:
                os.ftruncate(fd, size)
            self.map = mmap.mmap(fd, size)
        except BaseException:
            os.close(fd)
            self.unlink()
            raise
        os.close(fd)
        self.size = size

    def unlink(self) -> None:
        if self.path is not None:
            try:
                os.unlink(self.path)
            except FileNotFoundError:
                pass
            self.path = None


#: s a worker may take to answer one call before it counts as hung (its first call after a boot
#: can load compiled kernels).
REPLY_TIMEOUT = 300.0


class WorkerGone(RuntimeError):
    """The worker process exited, hung or could not be reached (the caller carries on without it)."""


class _Reply:
    def __init__(self, worker: "Worker", error: WorkerGone | None = None) -> None:
        self.worker, self.error = worker, error

    def result(self):
        if self.error is not None:
            raise self.error
        return self.worker._receive()


class _RemoteRunner:
    """Submits :class:`~anchorhoi_sim.track.partition.SequenceHalf` calls to the worker (one at a
    time: each reply is collected before the next call); holds the worker until :meth:`close`."""

    def __init__(self, worker: "Worker") -> None:
        self.worker = worker

    def submit(self, method: str, *args) -> _Reply:
        try:
            self.worker._send(("call", method, args))
        except WorkerGone as e:
            return _Reply(self.worker, e)
        return _Reply(self.worker)

    def close(self) -> None:
        self.worker.release()


class Worker:
    """The caller's handle on one worker process (started at construction, ready once it has
    imported the tracker)."""

    def __init__(self) -> None:
        import anchorhoi_sim

        # the worker imports this very package, wherever the caller got it from
        root = os.path.dirname(os.path.dirname(os.path.abspath(anchorhoi_sim.__file__)))
        env = {**os.environ, "PYTHONPATH": os.pathsep.join(filter(None, [root, os.environ.get("PYTHONPATH")])),
               # it never renders: without a GL backend to pick, importing MuJoCo skips loading GLFW
               # (whose import runs a Python subprocess per library candidate to read its version)
               "MUJOCO_GL": "disable"}
        ours, theirs = socket.socketpair()
        try:
            self.process = subprocess.Popen(
                [sys.executable, "-c", WORKER_COMMAND, str(theirs.fileno())],
                pass_fds=(theirs.fileno(),), stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL,
                close_fds=True, env=env)
        except BaseException:
            ours.close()
            raise
        finally:
            theirs.close()
        self.conn = Connection(ours.detach())
        self._ready = False
        self._outstanding = 0                   # messages sent whose reply has not been read
        self._lock = threading.Lock()           # held by the solve using the worker
        self._model = None                      # the model the worker holds (kept alive: its id is the key)
        self._file: _SharedFile | None = None

    def ready(self) -> bool:
        """Whether the worker has started (non-blocking)."""
        if not self._ready and self.alive() and self.conn.poll():
            try:
                self._ready = self.conn.recv() == ("ok", "ready")
            except (EOFError, OSError):
                self._ready = False
        return self._ready

    def alive(self) -> bool:
        return self.process.poll() is None

    def reserve(self) -> bool:
        """Take the worker for one solve (non-blocking; ``False`` if another solve holds it)."""
        return self._lock.acquire(blocking=False)

    def release(self) -> None:
        if self._lock.locked():
            self._lock.release()

    def _send(self, message) -> None:
        while self._outstanding:                # a reply left unread (an interrupted call): drop it
            try:
                self._receive()
            except WorkerGone:
                raise
            except Exception:
                pass
        try:
            self.conn.send(message)
        except OSError as e:
            self._fail(f"cannot be reached ({e})")
        self._outstanding += 1

    def _receive(self):
        try:
            if not self.conn.poll(REPLY_TIMEOUT):
                self._fail(f"did not answer within {REPLY_TIMEOUT:.0f} s")
            kind, value = self.conn.recv()
        except (EOFError, OSError) as e:
            self._fail(f"exited (status {self.process.poll()}: {e})")
        self._outstanding -= 1
        if kind == "error":
            raise value
        return value

    def _fail(self, why: str):
        self._outstanding = 0
        if self.alive():
            self.process.kill()
        raise WorkerGone(f"tracker worker process {why}")

    def place(self, second_problem, T: int, specs: dict):
        """Put a :class:`~anchorhoi_sim.track.partition.SequenceHalf` of ``second_problem`` in the worker
        (reserved with :meth:`reserve`): returns ``(runner, ArrayBundle)`` over shared memory; raises
        :class:`WorkerGone` if the worker cannot take it."""
        try:
            nbytes = array_layout(specs)[1]
            if self._file is None or self._file.size < nbytes:
                try:
                    self._file = _SharedFile(nbytes)
                except OSError as e:
                    raise WorkerGone(f"no room for the shared arrays ({e})") from e
                self._send(("map", self._file.path, self._file.size))
                self._receive()
                self._file.unlink()             # both sides have it mapped
            if self._model is not second_problem.model:
                self._model = None
                self._send(("model", pickle.dumps(second_problem.model, protocol=pickle.HIGHEST_PROTOCOL)))
                self._receive()
                self._model = second_problem.model
            state = dataclasses.replace(second_problem, model=None, data=None)
            self._send(("session", pickle.dumps(state, protocol=pickle.HIGHEST_PROTOCOL), T, specs))
            self._receive()
        except BaseException:
            self.release()
            raise
        return _RemoteRunner(self), ArrayBundle(specs, buffer=self._file.map)

    def run(self, function, *args, **kwargs) -> _Reply:
        """Start ``function(*args, **kwargs)`` in the worker (reserved with :meth:`reserve`; a function
        of this package, its arguments and result picklable); the reply's ``result()`` returns what it
        returned, re-raises what it raised, or raises :class:`WorkerGone`."""
        try:
            self._send(("run", pickle.dumps((function.__module__, function.__qualname__, args, kwargs),
                                            protocol=pickle.HIGHEST_PROTOCOL)))
        except WorkerGone as e:
            return _Reply(self, e)
        return _Reply(self)

    def close(self) -> None:
        if self.alive() and not self.ready():   # still booting (e.g. the inputs were bad): nothing to keep
            self.process.kill()
            self.process.wait()
        if self.alive():
            try:
                self.conn.send(("quit",))
            except OSError:
                pass
            try:
                self.process.wait(timeout=2)
            except subprocess.TimeoutExpired:
                self.process.kill()
        self.conn.close()
        if self._file is not None:
            self._file.unlink()


_worker: Worker | None = None
_exit_hook = False
_boot_failed = False                            # a worker exited before it was ready: do not retry


def _close_worker() -> None:
    global _worker
    if _worker is not None:
        _worker.close()
        _worker = None


def start() -> None:
    """Start the worker now (if :func:`workers_enabled` and none runs), so that it has booted by the
    time the first split solve needs it."""
    global _worker, _exit_hook, _boot_failed
    if not workers_enabled() or _boot_failed or (_worker is not None and _worker.alive()):
        return
    if _worker is not None and not _worker._ready:
        _boot_failed = True                     # it died while booting: it would again
        _close_worker()
        return
    _close_worker()
    try:
        _worker = Worker()
    except (OSError, ValueError):               # no subprocesses here: stay in one process
        return
    if not _exit_hook:
        atexit.register(_close_worker)
        _exit_hook = True


def start_for_keypoints(keypoints: str | os.PathLike[str], static_frame: int = 0) -> None:
    """Start the worker now, while the command reads its inputs and loads the solver's modules, when
    the keypoints (a directory of one ``*.json`` file per frame) make a sequence whose solves split
    (:func:`~anchorhoi_sim.track.split.splits`). The worker boots (imports MuJoCo, warp, scipy) on the
    other core meanwhile; a worker that no solve uses just exits with the process."""
    from anchorhoi_sim.track.split import splits

    if not workers_enabled() or not os.path.isdir(keypoints):
        return
    with os.scandir(keypoints) as entries:
        frames = sum(1 for e in entries if e.name.lower().endswith(".json"))
    if splits(frames, static_frame):
        start()


def placement():
    """Where a split solve's second half runs: the worker's :meth:`Worker.place` once it is ready and
    free (reserved for the caller, released when its runner closes), else ``None`` (this process).
    The first call starts the worker (if :func:`workers_enabled`)."""
    if not workers_enabled():
        return None
    if _worker is None or not _worker.alive():
        start()
        return None
    return _worker.place if _worker.ready() and _worker.reserve() else None


class _LocalReply:
    def __init__(self, function, args, kwargs) -> None:
        self.call = (function, args, kwargs)

    def result(self):
        function, args, kwargs = self.call
        return function(*args, **kwargs)


class Job:
    """One function call, started in the worker when it is ready and free (else run here when its
    result is asked for): the caller goes on with other work meanwhile. The result is the same
    wherever it ran; a worker lost on the way means the call runs here."""

    def __init__(self, function, *args, **kwargs) -> None:
        self._call = (function, args, kwargs)
        self._worker = _worker if _worker is not None and workers_enabled() and _worker.alive() \
            and _worker.ready() and _worker.reserve() else None
        self._reply = self._worker.run(function, *args, **kwargs) if self._worker is not None \
            else _LocalReply(function, args, kwargs)

    @property
    def remote(self) -> bool:
        """Whether the call went to the worker."""
        return self._worker is not None

    def result(self):
        """The call's result (blocks until the worker answers; releases it)."""
        try:
            return self._reply.result()
        except WorkerGone:
            function, args, kwargs = self._call
            return function(*args, **kwargs)
        finally:
            if self._worker is not None:
                self._worker.release()
                self._worker = None


def describe() -> str:
    """One line on where this process's split solves run their second half."""
    if not workers_enabled():
        return "split solves: both halves in this process (one usable core, or ANCHORHOI_WORKERS=0)"
    if _worker is not None and _worker.alive() and _worker.ready():
        return f"split solves: second half in worker process {_worker.process.pid}"
    return "split solves: both halves in this process (the worker process has not started)"
