"""Progress bars for long work: tqdm on stderr, shown when asked for and stderr is a terminal.

Logs and pipes (CI, ``2> file``) stay free of carriage-return noise; set ``ANCHORHOI_PROGRESS=1``
to force bars on anyway.
"""

from __future__ import annotations

import os
import sys
from collections.abc import Iterable

from tqdm import tqdm


def show_progress(enabled: bool = True) -> bool:
    """Whether a bar requested with ``enabled`` is actually drawn."""
    if not enabled:
        return False
    if os.environ.get("ANCHORHOI_PROGRESS") == "1":
        return True
    return bool(getattr(sys.stderr, "isatty", lambda: False)())


def progress_bar(iterable: Iterable | None = None, *, enabled: bool = True, **kwargs) -> tqdm:
    """A tqdm bar on stderr (``leave=False`` by default), drawn only if :func:`show_progress`."""
    kwargs.setdefault("leave", False)
    kwargs.setdefault("file", sys.stderr)
    return tqdm(iterable, disable=not show_progress(enabled), **kwargs)
