"""``load_object``: any OBJ/PLY/STL/GLB -> a simulation-ready :class:`ObjectAsset`.

Pipeline: read (:mod:`.reader`) -> scale and unit check -> repair to a watertight solid
(:mod:`.repair`) -> mass properties (:mod:`.inertia`) -> convex hulls (:mod:`.decompose`, cached) ->
visual mesh (:mod:`.visual`). Everything is in the OBJECT frame: the file's own coordinates times
``scale``, metres (no re-centring, no axis change).
"""

from __future__ import annotations

import importlib.metadata
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import trimesh

from anchorhoi_sim.progress import progress_bar

from ..errors import InputError
from . import cache
from .decompose import decompose
from .inertia import DEFAULT_DENSITY, mass_properties
from .reader import check_extents, check_positive, read_mesh, sanitize_name
from .repair import Repaired, repair_mesh
from .visual import visual_mesh


@dataclass(frozen=True, eq=False)
class ObjectAsset:
    """A rigid object ready for the MJCF builder (object frame, SI units).

    ``mesh`` is the repaired watertight outward surface, ``visual`` the display surface (the original,
    decimated above ``max_visual_faces``), ``hulls`` the convex collision hulls; ``mass`` (kg), ``com``
    ``(3,)`` (m) and ``inertia`` ``(3, 3)`` about the COM (kg m^2) come from ``mesh`` at uniform density.
    ``source`` records provenance: path, sha256, scale, repairs, hull count/cache, timings (s).
    """

    name: str
    mesh: trimesh.Trimesh
    visual: trimesh.Trimesh
    hulls: list[trimesh.Trimesh]
    mass: float
    com: np.ndarray
    inertia: np.ndarray
    source: dict


_STAGES = ("load", "repair", "mass", "decompose", "visual")


def _versions() -> dict[str, str]:
    """Versions of the libraries the repaired mesh depends on (part of its cache key)."""
    out = {}
    for dist in ("trimesh", "manifold3d", "pytetwild", "numpy", "scipy"):
        try:
            out[dist] = importlib.metadata.version(dist)
        except importlib.metadata.PackageNotFoundError:  # pragma: no cover
            out[dist] = "absent"
    return out


def load_object(
    path: str | Path,
    *,
    scale: float = 1.0,
    density: float | None = None,
    mass: float | None = None,
    max_hulls: int = 16,
    max_hull_vertices: int = 64,
    cache_dir: str | Path | None = None,
    max_visual_faces: int = 20000,
    progress: bool = False,
) -> ObjectAsset:
    """Load, repair, weigh and decompose the mesh at ``path``.

    ``scale`` multiplies the file coordinates (e.g. 0.001 for millimetres). Give at most one of
    ``density`` (kg/m^3) or ``mass`` (kg); the default is 500 kg/m^3. Hulls: at most ``max_hulls``, each
    with at most ``max_hull_vertices`` vertices. Hulls and the repaired mesh are cached in ``cache_dir``
    (default ``$XDG_CACHE_HOME/anchorhoi_sim/hulls``). ``progress`` shows a tqdm bar on stderr.
    Raises :class:`~anchorhoi_sim.errors.InputError` for any problem with the file or the arguments.
    """
    path = Path(path)
    check_positive(path, "scale", scale)
    check_positive(path, "density", density)
    check_positive(path, "mass", mass)
    if density is not None and mass is not None:
        raise InputError(path, "give either a density or a mass, not both")
    if int(max_hulls) < 1:
        raise InputError(path, f"max_hulls must be at least 1, got {max_hulls}")
    if int(max_hull_vertices) < 4:
        raise InputError(path, f"max_hull_vertices must be at least 4, got {max_hull_vertices}")
    if int(max_visual_faces) < 4:
        raise InputError(path, f"max_visual_faces must be at least 4, got {max_visual_faces}")

    timings: dict[str, float] = {}
    t_all = time.perf_counter()
    bar = progress_bar(total=len(_STAGES), desc=f"object {path.name}", unit="stage", enabled=progress)
    try:
        def stage(name: str) -> float:
            bar.set_postfix_str(name)
            return time.perf_counter()

        def done(name: str, t0: float) -> None:
            timings[name] = round(time.perf_counter() - t0, 4)
            bar.update(1)

        t0 = stage("load")
        raw, sha = read_mesh(path)
        raw = raw.copy()
        if scale != 1.0:
            raw.apply_scale(float(scale))
        extents = check_extents(path, raw, float(scale))
        done("load", t0)

        t0 = stage("repair")
        directory = Path(cache_dir) if cache_dir is not None else cache.default_cache_dir()
        rkey = cache.repair_key(sha, float(scale), _versions())
        rpath = directory / f"repaired-{rkey}.npz"
        hit = cache.load_repaired(rpath, rkey)
        cache_notes: list[str] = []
        if hit is not None:
            repaired = Repaired(hit[0], tuple(hit[1]), hit[2])
        else:
            repaired = repair_mesh(raw, path, status=bar.set_postfix_str)
            try:
                cache.save_repaired(rpath, rkey, repaired.mesh, list(repaired.repairs), repaired.method)
            except OSError as exc:
                cache_notes.append(f"repaired mesh not cached ({exc.strerror or exc})")
                rpath = None  # type: ignore[assignment]
        done("repair", t0)

        t0 = stage("mass")
        try:
            props = mass_properties(repaired.mesh, density=density, mass=mass)
        except ValueError as exc:
            raise InputError(path, f"mass properties failed: {exc}") from exc
        done("mass", t0)

        t0 = stage("decompose")
        dec = decompose(repaired.mesh, max_hulls=int(max_hulls), max_hull_vertices=int(max_hull_vertices),
                        cache_dir=directory)
        done("decompose", t0)

        t0 = stage("visual")
        visual, visual_info = visual_mesh(raw, int(max_visual_faces))
        done("visual", t0)
    finally:
        bar.close()
    timings["total"] = round(time.perf_counter() - t_all, 4)

    com = props.com.copy()
    inertia = props.inertia.copy()
    com.setflags(write=False)
    inertia.setflags(write=False)
    source = {
        "path": str(path.resolve()),
        "sha256": sha,
        "format": path.suffix.lower().lstrip("."),
        "scale": float(scale),
        "input_vertices": int(len(raw.vertices)),
        "input_faces": int(len(raw.faces)),
        "extents_m": [float(e) for e in extents],
        "repairs": list(repaired.repairs),
        "repair_method": repaired.method,
        "repair_from_cache": hit is not None,
        "repair_cache": str(rpath) if rpath is not None else None,
        "watertight_faces": int(len(repaired.mesh.faces)),
        "volume_m3": props.volume,
        "density_kg_m3": props.density,
        "mass_from": "mass" if mass is not None else ("density" if density is not None else
                                                      f"default density {DEFAULT_DENSITY:g} kg/m^3"),
        "hull_count": len(dec.hulls),
        "hull_method": dec.method,
        "hulls_from_cache": dec.from_cache,
        "hull_cache": dec.cache_path,
        "hull_notes": list(dec.notes) + cache_notes,
        "max_hulls": int(max_hulls),
        "max_hull_vertices": int(max_hull_vertices),
        "visual": visual_info,
        "timings": timings,
    }
    return ObjectAsset(
        name=sanitize_name(path),
        mesh=repaired.mesh,
        visual=visual,
        hulls=dec.hulls,
        mass=props.mass,
        com=com,
        inertia=inertia,
        source=source,
    )
