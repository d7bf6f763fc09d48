"""Read a user's mesh file and check it is usable: every problem is an :class:`InputError`."""

from __future__ import annotations

import hashlib
import io
import math
import re
from pathlib import Path

import numpy as np
import trimesh

from ..errors import InputError, check_input_file, read_bytes_file

#: Extensions we read (through trimesh); GLB/GLTF scenes are merged into one mesh.
SUPPORTED_SUFFIXES = (".obj", ".ply", ".stl", ".glb", ".gltf", ".off")
#: Largest mesh file read (bytes).
MAX_MESH_BYTES = 512 << 20
_TEXT_SUFFIXES = (".obj", ".off", ".gltf")
#: After scaling, a largest extent above this (m) is taken as a unit mistake.
MAX_EXTENT_M = 20.0
#: After scaling, a largest extent below this (m) is taken as a unit mistake.
MIN_EXTENT_M = 1e-3


def sanitize_name(path: str | Path) -> str:
    """Object name from the file stem, restricted to ``[A-Za-z0-9_]`` (``"object"`` if nothing is left)."""
    name = re.sub(r"[^A-Za-z0-9_]", "_", Path(path).stem)
    return name if name.strip("_") else "object"


def check_mesh_file(path: str | Path) -> Path:
    """``path`` if it is a regular mesh file of a supported format and size (checked before any work)."""
    p = check_input_file(path, "mesh", MAX_MESH_BYTES)
    suffix = p.suffix.lower()
    if suffix not in SUPPORTED_SUFFIXES:
        names = ", ".join(s[1:].upper() for s in SUPPORTED_SUFFIXES)
        raise InputError(p, f"unsupported mesh format {suffix or '(no extension)'!r}; use one of {names}")
    return p


def read_mesh(path: str | Path) -> tuple[trimesh.Trimesh, str]:
    """Load ``path`` as one triangle mesh (file coordinates, unprocessed) and the sha256 of its bytes."""
    p = check_mesh_file(path)
    suffix = p.suffix.lower()
    data = read_bytes_file(p, "mesh", MAX_MESH_BYTES)
    if not data:
        raise InputError(p, "file is empty")
    sha = hashlib.sha256(data).hexdigest()
    try:
        if suffix in _TEXT_SUFFIXES:
            # text formats: bytes that are not UTF-8 (a Latin-1 comment or name) are read as Latin-1, since
            # trimesh's own fallback needs an optional package; the geometry itself is ASCII either way
            try:
                data.decode("utf-8")
                text = data
            except UnicodeDecodeError:
                text = data.decode("latin-1").encode("utf-8")
            loaded = trimesh.load(io.BytesIO(text), file_type=suffix[1:], force="mesh", process=False,
                                  resolver=trimesh.resolvers.FilePathResolver(str(p)))
        else:
            loaded = trimesh.load(io.BytesIO(data), file_type=suffix[1:], force="mesh", process=False,
                                  resolver=trimesh.resolvers.FilePathResolver(str(p)))
    except RecursionError:
        raise InputError(p, f"cannot parse {suffix[1:].upper()} file: nested too deeply") from None
    except Exception as exc:  # noqa: BLE001 - any parser failure is a bad input file
        raise InputError(p, f"cannot parse {suffix[1:].upper()} file: {type(exc).__name__}: {exc}") from None
    if isinstance(loaded, (list, tuple)):  # some trimesh versions return a list for multi-body files
        meshes = [m for m in loaded if isinstance(m, trimesh.Trimesh)]
        loaded = trimesh.util.concatenate(meshes) if meshes else None
    if not isinstance(loaded, trimesh.Trimesh):
        raise InputError(p, f"contains no triangle mesh (got {type(loaded).__name__})")
    verts = np.asarray(loaded.vertices)
    faces = np.asarray(loaded.faces)
    if len(faces) == 0 or len(verts) == 0:
        raise InputError(p, "mesh is empty (no triangles)")
    if faces.min() < 0 or faces.max() >= len(verts):
        raise InputError(p, "faces reference vertices that do not exist")
    used = len(np.unique(faces))
    if used < 4 or len(faces) < 4:
        raise InputError(p, f"mesh has {len(faces)} triangle(s) on {used} vertices; a solid object needs at "
                            "least 4 triangles on 4 vertices")
    bad = ~np.isfinite(verts).all(axis=1)
    if bad.any():
        n_bad = int(bad.sum())
        raise InputError(p, f"{n_bad} {'vertex is' if n_bad == 1 else 'vertices are'} NaN or infinite")
    return loaded, sha


def check_extents(path: str | Path, mesh: trimesh.Trimesh, scale: float) -> np.ndarray:
    """Extents ``(3,)`` (m) of the scaled mesh; raises when they look like the wrong unit."""
    verts = np.asarray(mesh.vertices)
    used = np.unique(np.asarray(mesh.faces))
    ext = np.ptp(verts[used] if len(used) else verts, axis=0)  # stray unreferenced vertices do not count
    big = float(ext.max())
    txt = " x ".join(f"{e:.4g}" for e in ext)
    if big > MAX_EXTENT_M:
        if big >= 200.0:  # a >= 20 cm object in millimetres
            hint = "look like millimetres; pass --scale 0.001"
        else:
            hint = "look like centimetres (pass --scale 0.01) or millimetres (--scale 0.001)"
        raise InputError(path, f"extents {txt} (after --scale {scale:g}) {hint}; the object must be under "
                               f"{MAX_EXTENT_M:g} m in metres")
    if big < MIN_EXTENT_M:
        raise InputError(path, f"extents {txt} m (after --scale {scale:g}) are below 1 mm; the mesh is "
                               "degenerate or in the wrong unit (check --scale)")
    return ext


#: Plausibility bounds of the object options: (largest value, unit).
UPPER_BOUNDS = {"scale": (1e6, ""), "density": (1e5, " kg/m^3"), "mass": (1e5, " kg")}


def check_positive(path: str | Path, name: str, value: float | None) -> None:
    """Raise unless ``value`` is ``None`` or a positive finite number (at most ``UPPER_BOUNDS[name]``:
    no object is denser than 1e5 kg/m^3 or heavier than 100 t)."""
    if value is None:
        return
    try:
        ok = not isinstance(value, bool) and math.isfinite(float(value)) and float(value) > 0
    except (TypeError, ValueError):
        ok = False
    if not ok:
        raise InputError(path, f"{name} must be a positive number, got {value!r}")
    high, unit = UPPER_BOUNDS.get(name, (math.inf, ""))
    if float(value) > high:
        raise InputError(path, f"{name} {float(value):g}{unit} is implausible (at most {high:g}{unit})")
