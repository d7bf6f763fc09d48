"""On-disk cache (``.npz``, written atomically) of the two slow stages of the object pipeline.

* ``<key>.npz``: the convex hulls of a repaired mesh, keyed by the mesh bytes and the decomposition
  parameters;
* ``repaired-<key>.npz``: the repaired watertight mesh of a file, keyed by the file's sha256, the
  scale and the library versions (so a second build of a messy scan skips the repair as well).

A missing, corrupt or mismatching file is ignored (the caller recomputes and overwrites it).
"""

from __future__ import annotations

import hashlib
import json
import os
import tempfile
import zipfile
from pathlib import Path

import numpy as np
import trimesh

#: Bump when the repair or decomposition algorithms change meaning.
CACHE_FORMAT = 1

_ERRORS = (OSError, ValueError, KeyError, EOFError, TypeError, zipfile.BadZipFile)


def default_cache_dir() -> Path:
    """``$XDG_CACHE_HOME/anchorhoi_sim/hulls``, else ``~/.cache/anchorhoi_sim/hulls``."""
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return Path(base) / "anchorhoi_sim" / "hulls"


def _digest(params: dict, *blobs: bytes) -> str:
    h = hashlib.sha256()
    h.update(json.dumps({"format": CACHE_FORMAT, **params}, sort_keys=True).encode())
    for blob in blobs:
        h.update(blob)
    return h.hexdigest()


def cache_key(vertices: np.ndarray, faces: np.ndarray, params: dict) -> str:
    """sha256 of the mesh bytes (float64 vertices, int64 faces, little-endian) and the parameters."""
    return _digest(params, np.ascontiguousarray(vertices, dtype="<f8").tobytes(),
                   np.ascontiguousarray(faces, dtype="<i8").tobytes())


def repair_key(file_sha256: str, scale: float, params: dict) -> str:
    """Key of a file's repaired mesh: its bytes' sha256, the scale and the repair parameters."""
    return _digest({"file": file_sha256, "scale": repr(float(scale)), **params})


def _write_npz(path: Path, arrays: dict[str, np.ndarray]) -> None:
    """Write ``arrays`` to ``path`` atomically (temporary file in the same directory + ``os.replace``)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=path.stem + ".", suffix=".tmp")
    try:
        with os.fdopen(fd, "wb") as fh:
            np.savez(fh, **arrays)
            fh.flush()
            os.fsync(fh.fileno())
        os.chmod(tmp, 0o644)  # mkstemp makes it 0600; a cache is shareable like any other file
        os.replace(tmp, path)
    except BaseException:
        try:
            os.unlink(tmp)
        except OSError:
            pass
        raise


def _read_npz(path: Path, key: str) -> dict[str, np.ndarray] | None:
    if not path.is_file():
        return None
    try:
        with np.load(path, allow_pickle=False) as data:
            if str(data["key"]) != key:
                return None
            return {name: np.asarray(data[name]) for name in data.files}
    except _ERRORS:
        return None


def _valid_mesh(verts: np.ndarray, faces: np.ndarray) -> bool:
    return (verts.ndim == 2 and verts.shape[1:] == (3,) and faces.ndim == 2 and faces.shape[1:] == (3,)
            and len(verts) >= 4 and len(faces) >= 4 and bool(np.isfinite(verts).all())
            and faces.min() >= 0 and faces.max() < len(verts))


# ------------------------------------------------------------------------------------------- hulls
def load_hulls(path: Path, key: str) -> list[trimesh.Trimesh] | None:
    """Hulls stored at ``path`` for ``key``, or ``None`` when missing, corrupt or for another key."""
    data = _read_npz(path, key)
    if data is None:
        return None
    try:
        verts, faces = data["vertices"], data["faces"]
        nv, nf = data["vertex_counts"], data["face_counts"]
        if len(nv) == 0 or len(nv) != len(nf) or nv.sum() != len(verts) or nf.sum() != len(faces):
            return None
        hulls = []
        v0 = f0 = 0
        for a, b in zip(nv.tolist(), nf.tolist()):
            fv, ff = verts[v0 : v0 + a], faces[f0 : f0 + b]
            if not _valid_mesh(fv, ff):
                return None
            hulls.append(trimesh.Trimesh(fv.astype(np.float64), ff.astype(np.int64), process=False))
            v0, f0 = v0 + a, f0 + b
        return hulls
    except _ERRORS:
        return None


def save_hulls(path: Path, key: str, hulls: list[trimesh.Trimesh]) -> None:
    """Store ``hulls`` for ``key`` at ``path`` (atomic)."""
    _write_npz(path, {
        "key": np.array(key),
        "vertices": np.concatenate([np.asarray(h.vertices, dtype=np.float64) for h in hulls]),
        "faces": np.concatenate([np.asarray(h.faces, dtype=np.int64) for h in hulls]),
        "vertex_counts": np.array([len(h.vertices) for h in hulls], dtype=np.int64),
        "face_counts": np.array([len(h.faces) for h in hulls], dtype=np.int64),
    })


# ------------------------------------------------------------------------------------ repaired mesh
def load_repaired(path: Path, key: str) -> tuple[trimesh.Trimesh, list[str], str] | None:
    """(watertight mesh, repair log, method) stored at ``path`` for ``key``, or ``None``."""
    data = _read_npz(path, key)
    if data is None:
        return None
    try:
        verts, faces = data["vertices"].astype(np.float64), data["faces"].astype(np.int64)
        if not _valid_mesh(verts, faces):
            return None
        mesh = trimesh.Trimesh(verts, faces, process=False)
        if not (mesh.is_watertight and mesh.volume > 0):
            return None
        return mesh, [str(r) for r in data["repairs"].tolist()], str(data["method"])
    except _ERRORS:
        return None


def save_repaired(path: Path, key: str, mesh: trimesh.Trimesh, repairs: list[str], method: str) -> None:
    """Store a repaired mesh and its log for ``key`` at ``path`` (atomic)."""
    _write_npz(path, {
        "key": np.array(key),
        "vertices": np.asarray(mesh.vertices, dtype=np.float64),
        "faces": np.asarray(mesh.faces, dtype=np.int64),
        "repairs": np.array(list(repairs), dtype=str),
        "method": np.array(method),
    })
