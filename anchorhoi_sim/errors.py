"""User-facing errors.

Every problem with a user's input is an :class:`InputError` naming the file and the problem in one line.
The CLI prints it as ``anchorhoi-sim: error: <file>: <problem>`` and exits with status 2.
"""

from __future__ import annotations

import json
import zipfile
from os import PathLike
from pathlib import Path

import numpy as np


class InputError(Exception):
    """Bad user input: ``str(err)`` is one line, ``<source>: <problem>``."""

    def __init__(self, source: str | PathLike[str], problem: str) -> None:
        self.source = str(source)
        self.problem = " ".join(str(problem).split())  # always one line
        super().__init__(f"{self.source}: {self.problem}")


def read_json_file(path: str | PathLike[str], what: str) -> object:
    """Parse the JSON file ``path`` (``what`` names it in errors: "contacts", "skeleton", ...)."""
    p = Path(path)
    if not p.is_file():
        raise InputError(p, f"{what} file not found")
    try:
        return json.loads(p.read_text(encoding="utf-8"))
    except (UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise InputError(p, f"not valid JSON ({exc.__class__.__name__}: {exc})") from None


def read_npz_file(path: str | PathLike[str], what: str = "array") -> dict[str, np.ndarray]:
    """All arrays of the ``.npz`` at ``path`` (no pickled objects), loaded into memory."""
    p = Path(path)
    if not p.is_file():
        raise InputError(p, f"{what} file not found")
    try:
        with np.load(p, allow_pickle=False) as z:
            return {k: z[k] for k in z.files}
    except (OSError, ValueError, EOFError, zipfile.BadZipFile) as exc:
        raise InputError(p, f"not a readable .npz ({exc.__class__.__name__})") from None
