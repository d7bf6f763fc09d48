"""Output directories that are complete or absent.

Everything the package writes goes into a staging directory beside the target and is renamed into
place only when the whole job succeeded. A directory the user made is never overwritten: an existing
non-empty target is refused unless it is a previous anchorhoi_sim output and ``overwrite`` is set.
"""

from __future__ import annotations

import contextlib
import json
import os
import shutil
import tempfile
from collections.abc import Iterator
from pathlib import Path

from anchorhoi_sim.errors import InputError

#: Marker file every anchorhoi_sim output directory carries (also a small manifest for humans).
MANIFEST_NAME = "anchorhoi_sim.json"


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


def _is_ours(path: Path) -> bool:
    return (path / MANIFEST_NAME).is_file()


def check_writable_target(out: Path, overwrite: bool = False) -> None:
    """Raise :class:`InputError` if writing ``out`` would clobber something the user made."""
    out = Path(out)
    if out.exists() and not out.is_dir():
        raise InputError(out, "exists and is not a directory; choose another --out")
    if out.is_dir() and any(out.iterdir()):
        if not _is_ours(out):
            raise InputError(out, "exists, is not empty and was not written by anchorhoi-sim; choose another --out")
        if not overwrite:
            raise InputError(out, "already holds an anchorhoi-sim output; pass --overwrite to replace it")
    if not out.parent.exists():
        raise InputError(out, f"parent directory {out.parent} does not exist")


@contextlib.contextmanager
def staged_directory(out: str | os.PathLike[str], kind: str, overwrite: bool = False,
                     manifest: dict | None = None) -> Iterator[Path]:
    """Yield a fresh staging directory; on success it atomically becomes ``out``.

    ``kind`` names the artefact (``"scene"``, ``"run"``, ...) and is recorded in the manifest.
    On any exception the staging directory is removed and ``out`` is left as it was.
    """
    out = Path(out).absolute()
    check_writable_target(out, overwrite)
    staging = Path(tempfile.mkdtemp(prefix=f".{out.name}.partial-", dir=out.parent))
    staging.chmod(0o777 & ~_umask())  # mkdtemp makes it 0700; the result is an ordinary directory
    try:
        yield staging
        info = {"kind": kind, "writer": "anchorhoi-sim"}
        if manifest:
            info.update(manifest)
        (staging / MANIFEST_NAME).write_text(json.dumps(info, indent=1, sort_keys=True) + "\n")
        if out.exists():
            trash = Path(tempfile.mkdtemp(prefix=f".{out.name}.old-", dir=out.parent))
            os.replace(out, trash / out.name)
            os.replace(staging, out)
            shutil.rmtree(trash, ignore_errors=True)
        else:
            os.replace(staging, out)
    except BaseException:
        shutil.rmtree(staging, ignore_errors=True)
        raise


def check_output_file(path: str | os.PathLike[str], overwrite: bool, suffixes: tuple[str, ...]) -> Path:
    """``path`` made absolute after checking it can be written as one output file (before any work is
    done): a name ending in one of ``suffixes``, not a directory, in an existing directory, and new
    unless ``overwrite``. Raises :class:`~anchorhoi_sim.errors.InputError` naming the file."""
    out = Path(path).absolute()
    if suffixes and out.suffix.lower() not in suffixes:
        raise InputError(out, f"expected a file name ending in {' or '.join(suffixes)}")
    if out.is_dir():
        raise InputError(out, "is a directory; give a file name")
    if not out.parent.is_dir():
        raise InputError(out, f"parent directory {out.parent} does not exist")
    if out.exists() and not overwrite:
        raise InputError(out, "already exists; pass --overwrite to replace it")
    return out
