"""A stand-in for :func:`anchorhoi_sim.batch.clip.run_clip` whose process dies on the clip named ``crash``
(as a segfault or the OOM killer ends it); imported by the process pool's spawned workers."""

from __future__ import annotations

import os
import signal


def run_or_die(clip, out: str) -> dict:
    if clip.clip == "crash":
        os.kill(os.getpid(), signal.SIGKILL)
    return {"clip": clip.clip, "status": "done", "pid": os.getpid()}
