"""Where a benchmark run puts its files: a directory the caller names (kept), else a scratch one."""

from __future__ import annotations

import contextlib
import tempfile
from collections.abc import Iterator
from pathlib import Path


@contextlib.contextmanager
def work_directory(workdir: str | Path | None, prefix: str) -> Iterator[Path]:
    """``workdir`` (made if missing, kept afterwards), or when it is empty a temporary directory named
    ``prefix...`` that is removed on exit."""
    if workdir:
        path = Path(workdir)
        path.mkdir(parents=True, exist_ok=True)
        yield path
        return
    with tempfile.TemporaryDirectory(prefix=prefix) as scratch:
        yield Path(scratch)
