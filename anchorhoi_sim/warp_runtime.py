"""Warp start-up, once for the whole package: CPU device, no banner on stdout.

Warp prints its cache/module banner at INFO level and, on CPU-only machines, a native "no CUDA
driver" notice on stderr. Neither is news to a CPU user; anything else warp says is kept.
"""

from __future__ import annotations

import logging
import os
import sys
import tempfile

import warp as wp

DEVICE = "cpu"
#: Native start-up notice printed on CPU-only machines; filtered out of stderr (not an error).
_CPU_ONLY_NOTICE = "Could not find or load the NVIDIA CUDA driver"
_initialised = False

wp.config.log_level = logging.WARNING
wp.config.quiet = True  # older warp releases


def init_warp() -> None:
    """Initialise warp once; idempotent and cheap after the first call."""
    global _initialised
    if _initialised:
        return
    sys.stderr.flush()
    saved = os.dup(2)
    with tempfile.TemporaryFile(mode="w+b") as capture:
        os.dup2(capture.fileno(), 2)
        try:
            wp.init()
        finally:
            os.dup2(saved, 2)
            os.close(saved)
        capture.seek(0)
        text = capture.read().decode("utf-8", "replace")
    kept = [line for line in text.splitlines() if _CPU_ONLY_NOTICE not in line]
    if kept:
        print("\n".join(kept), file=sys.stderr)
    _initialised = True
