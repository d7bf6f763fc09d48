"""User-facing errors.

Every problem with a user's input is an :class:`InputError` naming the file and the problem in one line.
The CLI prints it as ``anchorhoi-sim: error: <file>: <problem>`` and exits with status 2.
"""

from __future__ import annotations

from os import PathLike


class InputError(Exception):
    """Bad user input: ``str(err)`` is one line, ``<source>: <problem>``."""

    def __init__(self, source: str | PathLike[str], problem: str) -> None:
        self.source = str(source)
        self.problem = " ".join(str(problem).split())  # always one line
        super().__init__(f"{self.source}: {self.problem}")
