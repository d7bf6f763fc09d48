"""The worker process's side of :mod:`~anchorhoi_sim.track.worker`: the loop that runs the second
half of a split sequence (:class:`~anchorhoi_sim.track.partition.SequenceHalf`) on the caller's
messages."""

from __future__ import annotations

import dataclasses
import importlib
import mmap
import os
import pickle
import traceback
from multiprocessing.connection import Connection

import mujoco

from anchorhoi_sim.track.arrays import ArrayBundle
from anchorhoi_sim.track.partition import SequenceHalf

#: Modules the tracker imports where it uses them (OpenCV: the masks' rows), loaded while the worker
#: boots rather than in its first job.
PRELOAD = ("cv2",)
for _name in PRELOAD:
    importlib.import_module(_name)


def main(fd: int) -> None:
    """Answer :class:`Worker` messages on the socket ``fd`` until told to quit (or the caller's side
    closes), then end the process at once: it holds nothing to flush, and the interpreter's teardown
    of MuJoCo and warp would keep the caller waiting at its exit."""
    try:
        _serve(fd)
    except BaseException:
        traceback.print_exc()
        os._exit(1)
    os._exit(0)


def _serve(fd: int) -> None:
    """The worker's loop: answer :class:`Worker` messages on the socket ``fd`` until told to quit."""
    conn = Connection(fd)
    conn.send(("ok", "ready"))
    shared, model, second = None, None, None
    while True:
        try:
            message = conn.recv()
        except EOFError:
            return
        op = message[0]
        try:
            if op == "quit":
                return
            if op == "map":
                with open(message[1], "r+b") as f:
                    shared = mmap.mmap(f.fileno(), message[2])
                reply = None
            elif op == "model":
                model = pickle.loads(message[1])
                reply = None
            elif op == "session":
                state, T, specs = pickle.loads(message[1]), message[2], message[3]
                problem = dataclasses.replace(state, model=model, data=mujoco.MjData(model))
                second = SequenceHalf(problem, T, ArrayBundle(specs, buffer=shared))
                reply = None
            elif op == "run":
                module, name, args, kwargs = pickle.loads(message[1])
                if not module.startswith("anchorhoi_sim."):
                    raise ValueError(f"not a function of this package: {module}.{name}")
                function = importlib.import_module(module)
                for part in name.split("."):
                    function = getattr(function, part)
                reply = function(*args, **kwargs)
            elif op == "call":
                reply = getattr(second, message[1])(*message[2])
            else:
                raise ValueError(f"unknown message {op!r}")
            conn.send(("ok", reply))
        except Exception as e:                  # the caller re-raises it
            conn.send(("error", e))
