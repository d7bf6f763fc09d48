"""Outputs that are complete or absent, and never replace what a user made.

Everything the package writes goes into a staging name beside the target
(``.NAME.partial-PID-RANDOM``) and is renamed into place only when the whole job succeeded.

Ownership is a manifest we wrote, not a file name:

* a directory output carries ``anchorhoi_sim.json`` with ``writer``, ``kind`` (``"scene"``, ``"run"``,
  ``"export-obj"``, ...), a random ``id`` and ``files``, the relative path of every file we wrote;
* a single-file output (``export --format csv``, ``replay --video``, ``contacts --out``, ...) gets a
  sidecar ``.NAME.anchorhoi_sim.json`` beside it with its kind, id, size and SHA-256 (a file written
  into one of our directories is listed in that directory's manifest instead).

``overwrite`` replaces only an output of the same kind whose manifest lists every file present (a
single file: whose size and SHA-256 still match); anything else is a one-line
:class:`~anchorhoi_sim.errors.InputError`. The target is checked again right before the final rename,
which is atomic: ``renameat2(RENAME_NOREPLACE)`` for a new target, ``renameat2(RENAME_EXCHANGE)`` for a
replacement (Linux; elsewhere two renames through ``.NAME.old-PID-RANDOM``), and what was swapped out is
verified again before it is deleted. Stale ``.NAME.partial-*`` / ``.NAME.old-*`` siblings left by a
killed process (its pid no longer runs) are removed, or an interrupted replacement restored, by the next
write to that target; others are reported.
"""

from __future__ import annotations

import contextlib
import ctypes
import ctypes.util
import errno
import hashlib
import json
import os
import re
import secrets
import shutil
import sys
from collections.abc import Iterator
from pathlib import Path

from anchorhoi_sim.errors import InputError

#: Manifest file every anchorhoi_sim output directory carries.
MANIFEST_NAME = "anchorhoi_sim.json"
WRITER = "anchorhoi-sim"
_RENAME_NOREPLACE, _RENAME_EXCHANGE = 1, 2
_AT_FDCWD = -100


# --------------------------------------------------------------------------- atomic renames

def _renameat2_function():
    if not sys.platform.startswith("linux"):
        return None
    try:
        libc = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6", use_errno=True)
        fn = libc.renameat2
    except (OSError, AttributeError):
        return None
    fn.argtypes = [ctypes.c_int, ctypes.c_char_p, ctypes.c_int, ctypes.c_char_p, ctypes.c_uint]
    fn.restype = ctypes.c_int
    return fn


_RENAMEAT2 = _renameat2_function()


def _renameat2(src: Path, dst: Path, flags: int) -> bool:
    """``renameat2(src, dst, flags)``; False when the system or file system does not support it."""
    if _RENAMEAT2 is None:
        return False
    if _RENAMEAT2(_AT_FDCWD, os.fsencode(src), _AT_FDCWD, os.fsencode(dst), flags) == 0:
        return True
    err = ctypes.get_errno()
    if err in (errno.ENOSYS, errno.EINVAL, errno.ENOTSUP, errno.EOPNOTSUPP):
        return False
    raise OSError(err, os.strerror(err), str(dst))


def rename_noreplace(src: Path, dst: Path) -> None:
    """Rename ``src`` to ``dst``, failing with ``FileExistsError`` if ``dst`` exists (atomically on Linux)."""
    if _renameat2(src, dst, _RENAME_NOREPLACE):
        return
    if os.path.lexists(dst):
        raise FileExistsError(errno.EEXIST, "exists", str(dst))
    if src.is_dir():
        try:
            os.rmdir(dst)  # rename(2) silently replaces an empty directory: refuse it instead
        except FileNotFoundError:
            pass
        else:
            raise FileExistsError(errno.EEXIST, "exists", str(dst))
    os.rename(src, dst)


def exchange(a: Path, b: Path) -> bool:
    """Swap ``a`` and ``b`` atomically; False when the OS cannot (the caller falls back)."""
    return _renameat2(a, b, _RENAME_EXCHANGE)


# --------------------------------------------------------------------------- staging names, stale siblings

def _stage_name(out: Path, tag: str, suffix: str = "") -> Path:
    return out.parent / f".{out.name}.{tag}-{os.getpid()}-{secrets.token_hex(4)}{suffix}"


def _pid_alive(pid: int) -> bool:
    if pid == os.getpid():
        return True
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def _remove(path: Path) -> None:
    if path.is_dir() and not path.is_symlink():
        shutil.rmtree(path, ignore_errors=True)
    else:
        path.unlink(missing_ok=True)


def _note(text: str) -> None:
    print(f"{WRITER}: note: {text}", file=sys.stderr)


def clean_stale_siblings(out: str | os.PathLike[str]) -> list[str]:
    """Remove the ``.NAME.partial-*`` / ``.NAME.old-*`` siblings of ``out`` whose writer no longer runs
    (an ``.old-*`` left by a replacement interrupted between its renames is restored to ``out`` when
    ``out`` is absent); report the rest. Returns the notes printed (one line each)."""
    out = Path(out)
    try:
        entries = list(os.scandir(out.parent))
    except OSError:
        return []
    pattern = re.compile(rf"^\.{re.escape(out.name)}\.(partial|old)-(?:(\d+)-)?[0-9A-Za-z_]+(\.[^.]*)?$")
    notes = []
    for entry in sorted(entries, key=lambda e: e.name):
        m = pattern.match(entry.name)
        if not m:
            continue
        tag, pid, path = m.group(1), m.group(2), Path(entry.path)
        if pid is None:
            notes.append(f"{path} was left by an interrupted write of an older version; "
                         "remove it when no anchorhoi-sim is running")
        elif _pid_alive(int(pid)):
            if int(pid) != os.getpid():
                notes.append(f"{path} belongs to anchorhoi-sim process {pid}, still running; left alone")
        elif tag == "old" and not os.path.lexists(out):
            try:
                rename_noreplace(path, out)
                notes.append(f"restored {out} from {path.name}, left by a replacement that was interrupted")
            except OSError:
                notes.append(f"{path} holds the output an interrupted replacement moved aside; left alone")
        else:
            _remove(path)
            notes.append(f"removed {path.name}, left by an interrupted anchorhoi-sim (pid {pid})")
    for n in notes:
        _note(n)
    return notes


# --------------------------------------------------------------------------- manifests

def _read_json(path: Path) -> dict | None:
    try:
        if path.is_symlink() or not path.is_file() or path.stat().st_size > 64 << 20:
            return None
        data = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, ValueError, RecursionError):
        return None
    return data if isinstance(data, dict) else None


def read_manifest(directory: Path) -> dict | None:
    """The manifest of ``directory`` if it is a well-formed anchorhoi-sim manifest, else None."""
    data = _read_json(Path(directory) / MANIFEST_NAME)
    if (data is None or data.get("writer") != WRITER or not isinstance(data.get("kind"), str)
            or not isinstance(data.get("id"), str) or not isinstance(data.get("files"), list)
            or not all(isinstance(f, str) for f in data["files"])):
        return None
    return data


def list_files(directory: Path) -> list[str]:
    """Every file (or symlink) under ``directory`` except its manifest, as sorted relative POSIX paths."""
    directory = Path(directory)
    found = []
    for root, dirs, files in os.walk(directory):
        rel = Path(root).relative_to(directory)
        for d in list(dirs):
            if (Path(root) / d).is_symlink():
                found.append((rel / d).as_posix())
                dirs.remove(d)
        found.extend((rel / f).as_posix() for f in files)
    return sorted(f for f in found if f != MANIFEST_NAME)


def _write_manifest(directory: Path, info: dict) -> None:
    tmp = _stage_name(directory / MANIFEST_NAME, "partial")
    tmp.write_text(json.dumps(info, indent=1, sort_keys=True) + "\n", encoding="utf-8")
    os.replace(tmp, directory / MANIFEST_NAME)


def ownership(out: Path, kind: str | None) -> str:
    """The manifest id of ``out`` if it is an anchorhoi-sim output of ``kind`` (any kind if None) that holds
    only files its manifest lists; else :class:`InputError` (``--overwrite`` never replaces it)."""
    info = read_manifest(out)
    if info is None:
        old = _read_json(out / MANIFEST_NAME)
        if old is not None and old.get("writer") == WRITER:
            raise InputError(out, "was written by an earlier anchorhoi-sim whose manifest lists no files, so "
                                  "--overwrite cannot tell your files from ours; remove it yourself or choose "
                                  "another --out")
        raise InputError(out, "exists, is not empty and was not written by anchorhoi-sim (no valid "
                              f"{MANIFEST_NAME} manifest); choose another --out")
    if kind is not None and info["kind"] != kind:
        raise InputError(out, f"holds an anchorhoi-sim {info['kind']} output, not a {kind}; --overwrite "
                              "replaces only an output of the same kind; choose another --out")
    listed = set(info["files"])
    extra = [f for f in list_files(out) if f not in listed]
    if extra:
        raise InputError(out, f"holds {len(extra)} file(s) anchorhoi-sim did not write (e.g. {extra[0]}); "
                              "--overwrite would delete them; move them or choose another --out")
    return info["id"]


def record_files(directory: str | os.PathLike[str], names: list[str], kind: str | None = None) -> None:
    """Add ``names`` (relative paths written later, e.g. ``report.json``) to the manifest of our output
    ``directory`` (with ``kind``: as single-file outputs of that kind, which a later write of the same
    kind may replace); nothing happens if it has none."""
    directory = Path(directory)
    info = read_manifest(directory)
    if info is None:
        return
    info["files"] = sorted(set(info["files"]) | set(names))
    if kind is not None:
        kinds = info.get("file_kinds") if isinstance(info.get("file_kinds"), dict) else {}
        info["file_kinds"] = {**kinds, **{n: kind for n in names}}
    _write_manifest(directory, info)


def refresh_manifest(directory: str | os.PathLike[str], **extra) -> None:
    """Rewrite the manifest of our output ``directory`` listing every file now in it (and ``extra`` keys)."""
    directory = Path(directory)
    info = read_manifest(directory)
    if info is None:
        raise InputError(directory, "has no anchorhoi-sim manifest")
    info.update(extra)
    info["files"] = list_files(directory)
    _write_manifest(directory, info)


# --------------------------------------------------------------------------- directory outputs

def _target_state(out: Path, kind: str | None, overwrite: bool) -> str | None:
    """None if ``out`` is absent, ``""`` if it is an empty directory, else the manifest id of an output
    ``overwrite`` may replace; raises :class:`InputError` otherwise."""
    if not out.parent.is_dir():
        raise InputError(out, f"parent directory {out.parent} does not exist")
    if out.is_symlink() or (out.exists() and not out.is_dir()):
        raise InputError(out, "exists and is not a directory; choose another --out")
    if not out.exists():
        return None
    try:
        empty = not any(out.iterdir())
    except OSError as exc:
        raise InputError(out, f"cannot be read ({exc.strerror})") from None
    if empty:
        return ""
    owner = ownership(out, kind)
    if not overwrite:
        raise InputError(out, "already holds an anchorhoi-sim output; pass --overwrite to replace it")
    return owner


def _check_parent_writable(out: Path) -> None:
    """Raise :class:`InputError` unless a staging entry can be made beside ``out`` (tried, then removed:
    permission bits say nothing for root or for file systems such as ``/proc``)."""
    probe = _stage_name(out, "partial")
    try:
        probe.mkdir()
        probe.rmdir()
    except OSError as exc:
        raise InputError(out, f"cannot write in {out.parent} ({exc.strerror or exc})") from None


def check_writable_target(out: str | os.PathLike[str], overwrite: bool = False, kind: str | None = None) -> Path:
    """``out`` made absolute after checking, before any work, that writing it clobbers nothing a user made
    (see the module docstring); stale siblings of ``out`` are cleaned up. Raises :class:`InputError`."""
    out = Path(os.path.abspath(out))
    _target_state(out, kind, overwrite)
    _check_parent_writable(out)
    clean_stale_siblings(out)
    return out


def make_staging_dir(out: Path) -> Path:
    """A new empty staging directory beside ``out`` (mode per the umask, like any directory)."""
    try:
        staging = _stage_name(out, "partial")
        staging.mkdir()
    except OSError as exc:
        raise InputError(out, f"cannot write in {out.parent} ({exc.strerror})") from None
    return staging


def _raced(out: Path) -> InputError:
    return InputError(out, "was created or changed by something else while anchorhoi-sim was writing it; "
                           "left untouched, nothing written")


def commit_directory(staging: Path, out: Path, prior: str | None, kind: str | None) -> None:
    """Move the complete ``staging`` to ``out``. ``prior``: what :func:`_target_state` found at the start
    (None absent, "" empty directory, else the id of the output being replaced). ``out`` is checked again
    here; anything that appeared or changed meanwhile is left as it is (:class:`InputError`)."""
    if prior is None:
        try:
            rename_noreplace(staging, out)
        except FileExistsError:
            raise _raced(out) from None
        return
    try:
        now = _target_state(out, kind, overwrite=True)
    except InputError:
        raise _raced(out) from None
    if now != prior:
        raise _raced(out)
    if exchange(staging, out):
        old = staging            # now holds what was at ``out``
        if not _still(old, prior, kind):
            exchange(staging, out)      # it changed in the instant between the check and the swap: undo
            raise _raced(out)
    else:
        old = _stage_name(out, "old")
        os.rename(out, old)
        if not _still(old, prior, kind):
            os.rename(old, out)
            raise _raced(out)
        os.rename(staging, out)
    if prior == "":
        os.rmdir(old)
    else:
        shutil.rmtree(old, ignore_errors=True)


def _still(old: Path, prior: str, kind: str | None) -> bool:
    try:
        if prior == "":
            return old.is_dir() and not any(old.iterdir())
        return ownership(old, kind) == prior
    except (InputError, OSError):
        return False


@contextlib.contextmanager
def staged_directory(out: str | os.PathLike[str], kind: str, overwrite: bool = False,
                     manifest: dict | None = None) -> Iterator[Path]:
    """Yield a fresh staging directory; on success it atomically becomes ``out``.

    ``kind`` names the artefact (``"scene"``, ``"run"``, ...) and is recorded in the manifest with a random
    id and the list of files written. On any exception (or a target that changed meanwhile) the staging
    directory is removed and ``out`` is left as it was.
    """
    out = Path(os.path.abspath(out))
    prior = _target_state(out, kind, overwrite)
    clean_stale_siblings(out)
    staging = make_staging_dir(out)
    try:
        yield staging
        info = {**(manifest or {}), "kind": kind, "writer": WRITER, "id": secrets.token_hex(16),
                "files": list_files(staging)}
        (staging / MANIFEST_NAME).write_text(json.dumps(info, indent=1, sort_keys=True) + "\n", encoding="utf-8")
        commit_directory(staging, out, prior, kind)
    except BaseException:
        shutil.rmtree(staging, ignore_errors=True)
        raise


# --------------------------------------------------------------------------- single-file outputs

def sidecar(path: Path) -> Path:
    """The ownership record of the single-file output ``path``."""
    return path.parent / f".{path.name}.{MANIFEST_NAME}"


def _digest(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as fh:
        for block in iter(lambda: fh.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def _file_owner(path: Path, kind: str | None) -> str | None:
    """The id under which ``path`` is ours (sidecar with matching size and hash, or listed in our parent
    directory's manifest), else None."""
    parent = read_manifest(path.parent)
    if parent is not None and path.name in parent["files"]:
        kinds = parent.get("file_kinds") if isinstance(parent.get("file_kinds"), dict) else {}
        # a file of the output itself (a run's motion.npz) is never replaced by a single-file write
        return f"dir:{parent['id']}" if kind is None or kinds.get(path.name) == kind else None
    info = _read_json(sidecar(path))
    if info is None or info.get("writer") != WRITER or (kind is not None and info.get("kind") != kind):
        return None
    try:
        st = path.stat()
        if info.get("size") != st.st_size or info.get("sha256") != _digest(path):
            return None
    except OSError:
        return None
    return str(info.get("id"))


def _file_state(out: Path, overwrite: bool, kind: str | None) -> str | None:
    if not out.parent.is_dir():
        raise InputError(out, f"parent directory {out.parent} does not exist")
    if out.is_dir() and not out.is_symlink():
        raise InputError(out, "is a directory; give a file name")
    if not os.path.lexists(out):
        return None
    if out.is_symlink() or not out.is_file():
        raise InputError(out, "exists and is not a regular file; choose another name")
    if not overwrite:
        raise InputError(out, "already exists; pass --overwrite to replace it")
    owner = _file_owner(out, kind)
    if owner is None:
        raise InputError(out, "exists and was not written by anchorhoi-sim (or was changed since); "
                              "--overwrite replaces only our own unchanged outputs; choose another name")
    return owner


def check_output_file(path: str | os.PathLike[str], overwrite: bool, suffixes: tuple[str, ...],
                      kind: str | None = None) -> Path:
    """``path`` made absolute after checking it can be written as one output file (before any work is
    done): a name ending in one of ``suffixes``, not a directory, in an existing writable directory, and
    new, or with ``overwrite`` an unchanged output of ours. Raises :class:`InputError` naming the file."""
    out = Path(os.path.abspath(path))
    if suffixes and out.suffix.lower() not in suffixes:
        raise InputError(out, f"expected a file name ending in {' or '.join(suffixes)}")
    _file_state(out, overwrite, kind)
    _check_parent_writable(out)
    clean_stale_siblings(out)
    return out


@contextlib.contextmanager
def staged_file(out: str | os.PathLike[str], kind: str, overwrite: bool = False) -> Iterator[Path]:
    """Yield a temporary path beside ``out`` (same suffix) to write; on success it atomically becomes
    ``out`` and its ownership is recorded. On any exception the temporary file is removed."""
    out = Path(os.path.abspath(out))
    prior = _file_state(out, overwrite, kind)
    clean_stale_siblings(out)
    tmp = _stage_name(out, "partial", out.suffix)
    try:
        tmp.touch(mode=0o666)
    except OSError as exc:
        raise InputError(out, f"cannot write in {out.parent} ({exc.strerror})") from None
    try:
        yield tmp
        commit_file(tmp, out, prior, kind)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise


def commit_file(tmp: Path, out: Path, prior: str | None, kind: str) -> None:
    """Move the complete ``tmp`` to ``out`` (checked again now) and record it as ours."""
    if prior is None:
        try:
            rename_noreplace(tmp, out)
        except FileExistsError:
            raise _raced(out) from None
    else:
        if _file_owner(out, kind) != prior:
            raise _raced(out)
        if not exchange(tmp, out):
            os.replace(tmp, out)
        else:
            tmp.unlink(missing_ok=True)
    parent = read_manifest(out.parent)
    if parent is not None and (out.name in parent["files"] or prior is None):
        record_files(out.parent, [out.name], kind)
        sidecar(out).unlink(missing_ok=True)
        return
    info = {"writer": WRITER, "kind": kind, "id": secrets.token_hex(16), "file": out.name,
            "size": out.stat().st_size, "sha256": _digest(out)}
    side = sidecar(out)
    stage = _stage_name(side, "partial")
    stage.write_text(json.dumps(info, indent=1, sort_keys=True) + "\n", encoding="utf-8")
    os.replace(stage, side)
