"""User-facing errors.

Every problem with a user's input is an :class:`InputError` naming the file and the problem in one line.
The CLI prints it as ``anchorhoi-sim: error: <file>: <problem>`` and exits with status 2.
"""

from __future__ import annotations

import json
import math
import os
import stat
import struct
import zipfile
import zlib
from os import PathLike
from pathlib import Path

import numpy as np


class InputError(Exception):
    """Bad user input: ``str(err)`` is one line, ``<source>: <problem>``."""

    def __init__(self, source: str | PathLike[str], problem: str) -> None:
        self.source = str(source)
        self.problem = " ".join(str(problem).split())  # always one line
        super().__init__(f"{self.source}: {self.problem}")


#: Largest JSON input read (bytes): keypoint frames, cameras, contacts, settings are far smaller.
MAX_JSON_BYTES = 64 << 20
#: Largest binary input read (bytes): meshes, masks, ``.npz``/``.pkl`` files (an SMPL-X model is ~100 MB).
MAX_BINARY_BYTES = 1 << 30
#: Largest total uncompressed size of the arrays of an ``.npz`` read (bytes).
MAX_NPZ_UNCOMPRESSED = 2 << 30


def _mb(n: int) -> str:
    return f"{n / (1 << 20):.0f} MB"


def check_input_file(path: str | PathLike[str], what: str, max_bytes: int = MAX_BINARY_BYTES) -> Path:
    """``path`` after checking, before reading a byte, that it is a regular file (not a directory,
    FIFO, device or socket, which could block or never end) of at most ``max_bytes``."""
    p = Path(path)
    try:
        st = os.stat(p)
    except FileNotFoundError:
        raise InputError(p, f"{what} file not found") from None
    except OSError as exc:
        raise InputError(p, f"cannot read the {what} file ({exc.strerror or exc})") from None
    if stat.S_ISDIR(st.st_mode):
        raise InputError(p, f"is a directory; expected a {what} file")
    if not stat.S_ISREG(st.st_mode):
        raise InputError(p, f"is not a regular file (a FIFO, device or socket); expected a {what} file")
    if st.st_size > max_bytes:
        raise InputError(p, f"is {_mb(st.st_size)}, more than the {_mb(max_bytes)} a {what} file may have")
    return p


def read_bytes_file(path: str | PathLike[str], what: str, max_bytes: int = MAX_BINARY_BYTES) -> bytes:
    """The bytes of the regular file ``path`` (:func:`check_input_file`), read errors as InputError."""
    p = check_input_file(path, what, max_bytes)
    try:
        with open(p, "rb") as fh:
            data = fh.read(max_bytes + 1)
    except OSError as exc:
        raise InputError(p, f"cannot read the {what} file ({exc.strerror or exc})") from None
    if len(data) > max_bytes:
        raise InputError(p, f"is more than the {_mb(max_bytes)} a {what} file may have")
    return data


def json_number(value: object) -> float | None:
    """A number read from JSON (or a setting) as a finite float; None for anything else: a bool, a
    string, NaN or infinity, an integer beyond float range. Callers word their own error."""
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        return None
    try:
        x = float(value)
    except OverflowError:
        return None
    return x if math.isfinite(x) else None


def parse_json_text(text: str | bytes, source: str | PathLike[str], what: str) -> object:
    """``json.loads`` whose every failure (syntax, encoding, absurd nesting, integer literals over
    Python's 4300-digit limit) is an :class:`InputError` naming ``source``."""
    try:
        if isinstance(text, bytes):
            text = text.decode("utf-8")
        return json.loads(text)
    except UnicodeDecodeError:
        raise InputError(source, f"{what} file is not UTF-8 text (not a JSON file)") from None
    except json.JSONDecodeError as exc:
        raise InputError(source, f"not valid JSON ({exc.__class__.__name__}: {exc})") from None
    except RecursionError:
        raise InputError(source, "not valid JSON (nested too deeply)") from None
    except ValueError as exc:  # e.g. "Exceeds the limit (4300 digits) for integer string conversion"
        raise InputError(source, f"not valid JSON ({exc.__class__.__name__}: {exc})") from None


def read_json_file(path: str | PathLike[str], what: str, max_bytes: int = MAX_JSON_BYTES) -> object:
    """Parse the JSON file ``path`` (``what`` names it in errors: "contacts", "skeleton", ...)."""
    return parse_json_text(read_bytes_file(path, what, max_bytes), Path(path), what)


def read_npz_file(path: str | PathLike[str], what: str = "array") -> dict[str, np.ndarray]:
    """All arrays of the ``.npz`` at ``path`` (no pickled objects), loaded into memory; a truncated or
    corrupt archive, or one that would decompress past :data:`MAX_NPZ_UNCOMPRESSED`, is an InputError."""
    p = check_input_file(path, what)
    try:
        with zipfile.ZipFile(p) as zf:
            total = sum(i.file_size for i in zf.infolist())
        if total > MAX_NPZ_UNCOMPRESSED:
            raise InputError(p, f"its arrays would take {_mb(total)} uncompressed, more than the "
                                f"{_mb(MAX_NPZ_UNCOMPRESSED)} a {what} file may have")
        with np.load(p, allow_pickle=False) as z:
            return {k: z[k] for k in z.files}
    except InputError:
        raise
    except (OSError, ValueError, EOFError, zipfile.BadZipFile, zlib.error, TypeError, KeyError,
            RecursionError, MemoryError, struct.error, SyntaxError) as exc:
        raise InputError(p, f"not a readable .npz ({exc.__class__.__name__})") from None
