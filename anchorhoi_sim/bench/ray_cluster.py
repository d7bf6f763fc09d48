"""A real multi-node Ray cluster on this machine, on loopback, for the batch's tests and benchmark.

:func:`local_cluster` runs ``ray start --head --block`` and then ``ray start --address HEAD --block``
for each further node (each with its own ``--num-cpus``), every one in a session of its own, waits
until all nodes are alive, yields the head's address for ``anchorhoi-sim batch --address`` and, on
the way out, stops exactly the processes it started: SIGTERM to each node's process group (``ray
start --block`` begins shutting its raylet, workers and services down), SIGKILL to each group after
:data:`STOP_GRACE`. Nodes bind to 127.0.0.1 (``--node-ip-address``); ports are picked free, the session files go
to a temporary directory of their own, removed afterwards.

Ray 2.61 and later require a token on every cluster (``RAY_AUTH_MODE=token`` by default). The
cluster gets a fresh random token of its own, passed to its nodes in their environment and to this
process's Ray clients (``RAY_AUTH_TOKEN`` set in ``os.environ`` while the cluster is up, restored
after): nothing is written to the user's ``~/.ray``. Older Ray versions ignore the variable.
"""

from __future__ import annotations

import contextlib
import os
import secrets
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import time
from collections.abc import Iterator
from pathlib import Path


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def ray_command() -> list[str]:
    """The ``ray`` command of this interpreter's environment."""
    exe = Path(sys.executable).with_name("ray")
    return [str(exe)] if exe.is_file() else [sys.executable, "-m", "ray.scripts.scripts"]


def alive_nodes(address: str, env: dict) -> int:
    """How many nodes ``ray status`` reports active at ``address`` (0 when it cannot tell)."""
    r = subprocess.run([*ray_command(), "status", "--address", address], capture_output=True, text=True, env=env,
                       timeout=120)
    if r.returncode != 0:
        return 0
    active = r.stdout.split("Active:", 1)[-1].split("Pending:", 1)[0]
    return sum(line.strip().split(" ", 1)[-1].startswith("node_") for line in active.splitlines())


#: s: how long the nodes get to exit on SIGTERM before their process groups are killed. A ``ray start
#: --block`` node takes about 30 s to exit on SIGTERM here; killing its group (raylet, GCS, workers,
#: agents: the node runs in a session of its own) leaves nothing behind, and the batch's outputs are
#: written by the driver, not by the nodes.
STOP_GRACE = 3.0
#: Prefix of the temporary directory holding a cluster's session files (every node's processes name it).
SESSION_PREFIX = "ahs_ray_"


def _stop(procs: list[subprocess.Popen], grace: float = STOP_GRACE) -> None:
    for p in reversed(procs):
        with contextlib.suppress(ProcessLookupError):
            os.killpg(p.pid, signal.SIGTERM)
    deadline = time.monotonic() + grace
    for p in reversed(procs):
        try:
            p.wait(timeout=max(0.1, deadline - time.monotonic()))
        except subprocess.TimeoutExpired:
            pass
    for p in procs:                       # whatever of each node's group outlived the shutdown
        with contextlib.suppress(ProcessLookupError, PermissionError):
            os.killpg(p.pid, signal.SIGKILL)
        with contextlib.suppress(subprocess.TimeoutExpired):
            p.wait(timeout=10)


@contextlib.contextmanager
def local_cluster(cpus: tuple[int, ...] = (1, 1), timeout: float = 240.0) -> Iterator[str]:
    """A Ray cluster of ``len(cpus)`` nodes on loopback (node i with ``cpus[i]`` CPUs); yields
    ``"127.0.0.1:PORT"``. Raises ``RuntimeError`` when the nodes are not all up within ``timeout`` s."""
    tmp = tempfile.mkdtemp(prefix=SESSION_PREFIX)         # short: Ray's socket paths must stay < 108 bytes
    # a raylet on a busy machine can take longer than Ray's default wait to register
    token = secrets.token_hex(32)
    env = {**os.environ, "RAY_USAGE_STATS_ENABLED": "0", "OMP_NUM_THREADS": "1", "RAY_AUTH_TOKEN": token,
           "RAY_raylet_start_wait_time_s": os.environ.get("RAY_raylet_start_wait_time_s", "120")}
    saved = os.environ.get("RAY_AUTH_TOKEN")
    port = free_port()
    address = f"127.0.0.1:{port}"
    common = ["--block", "--node-ip-address", "127.0.0.1", "--disable-usage-stats"]
    procs: list[subprocess.Popen] = []
    try:
        for i, n in enumerate(cpus):
            if i == 0:
                args = ["--head", "--port", str(port), "--include-dashboard=false", "--temp-dir", tmp,
                        "--ray-client-server-port", str(free_port()), "--dashboard-agent-listen-port", str(free_port())]
            else:
                args = ["--address", address, "--dashboard-agent-listen-port", str(free_port())]
            log = open(Path(tmp) / f"node{i}.log", "w")
            procs.append(subprocess.Popen([*ray_command(), "start", *args, *common, "--num-cpus", str(n)], env=env,
                                          stdout=log, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL,
                                          start_new_session=True))
            log.close()
            deadline = time.monotonic() + timeout
            while alive_nodes(address, env) < i + 1:
                if any(p.poll() is not None for p in procs):
                    raise RuntimeError(f"ray start exited: {(Path(tmp) / f'node{i}.log').read_text()[-2000:]}")
                if time.monotonic() > deadline:
                    raise RuntimeError(f"the Ray cluster's node {i} was not up within {timeout:.0f} s")
                time.sleep(1.0)
        os.environ["RAY_AUTH_TOKEN"] = token          # this process's clients (ray.init(address=...))
        yield address
    finally:
        if saved is None:
            os.environ.pop("RAY_AUTH_TOKEN", None)
        else:
            os.environ["RAY_AUTH_TOKEN"] = saved
        _stop(procs)
        shutil.rmtree(tmp, ignore_errors=True)
