"""Exports of a run for robotics and graphics users; every format has a writer and a reader.

==================  ==========  ===================================================================
format              output      module / contents
==================  ==========  ===================================================================
``npz``             ``.npz``    :mod:`.npz` canonical motion: qpos/qvel, body poses, SMPL-X params (Y-up)
``mjcf-keyframes``  ``.xml``    :mod:`.mjcf` the scene as one model file + a ``<key>`` per frame (ctrl)
``csv``             ``.csv``    :mod:`.beyondmimic` root pos, root quat x,y,z,w, hinges; sidecar ``.csv.json``
``phc``             ``.pkl``    :mod:`.phc` PHC / SMPLSim motion dict (root_trans_offset, pose_aa, ...)
``intermimic``      ``.npz``    :mod:`.intermimic` InterMimic-style HOI tensor with column names
``obj``             directory   :mod:`.meshes` one OBJ per frame (human + object), Z-up world
``gltf``            ``.glb``    :mod:`.gltf` animated glTF (rigid parts, Y-up root node)
==================  ==========  ===================================================================
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

from anchorhoi_sim.errors import InputError
from anchorhoi_sim.export import beyondmimic, gltf, intermimic, meshes, mjcf, npz, phc
from anchorhoi_sim.export.common import EXPORT_KIND, ExportData, export_data
from anchorhoi_sim.outputs import check_output_file


@dataclass(frozen=True)
class Format:
    name: str
    suffixes: tuple[str, ...]         # () = a directory
    description: str
    read: Callable[[Path], dict]


FORMATS: dict[str, Format] = {
    "npz": Format("npz", npz.SUFFIXES, "canonical motion .npz (MuJoCo + SMPL-X parameters)", npz.read),
    "mjcf-keyframes": Format("mjcf-keyframes", mjcf.SUFFIXES, "MJCF model: the scene + one <key> per frame", mjcf.read),
    "csv": Format("csv", beyondmimic.SUFFIXES, "BeyondMimic CSV (+ .csv.json sidecar)", beyondmimic.read),
    "phc": Format("phc", phc.SUFFIXES, "PHC / SMPLSim motion dict (pickle)", phc.read),
    "intermimic": Format("intermimic", intermimic.SUFFIXES, "InterMimic-style HOI tensor (.npz)", intermimic.read),
    "obj": Format("obj", (), "per-frame OBJ meshes (directory)", meshes.read),
    "gltf": Format("gltf", gltf.SUFFIXES, "animated glTF binary (.glb)", gltf.read),
}


def check_target(fmt: str, out: str | Path, overwrite: bool = False) -> Path:
    """Validate the output path of ``fmt`` before any work (InputError on a bad target)."""
    if fmt not in FORMATS:
        raise InputError("--format", f"unknown format {fmt!r}; one of {', '.join(FORMATS)}")
    spec = FORMATS[fmt]
    if not spec.suffixes:
        from anchorhoi_sim.outputs import check_writable_target

        return check_writable_target(out, overwrite, kind="export-obj")
    target = check_output_file(out, overwrite, spec.suffixes, kind=EXPORT_KIND)
    if fmt == "csv":                                  # the CSV's description goes beside it
        check_output_file(beyondmimic.sidecar_path(target), overwrite, (".json",), kind=EXPORT_KIND)
    if fmt == "phc":
        phc.motion_key(target)
    return target


def export_run(run, fmt: str, out: str | Path, overwrite: bool = False, progress: bool = False) -> Path:
    """Write ``run`` (an :class:`~anchorhoi_sim.run_dir.Run`) in format ``fmt`` to ``out``; returns the path."""
    target = check_target(fmt, out, overwrite)
    if fmt == "obj":
        return meshes.write(run, target, overwrite=overwrite, progress=progress)
    if fmt == "gltf":
        return gltf.write(run, target)
    data = export_data(run)
    if fmt == "mjcf-keyframes":
        return mjcf.write(run, data, target, progress=progress)
    writer = {"npz": npz.write, "csv": beyondmimic.write, "phc": phc.write,
              "intermimic": intermimic.write}[fmt]
    return writer(data, target)


def read_export(fmt: str, path: str | Path) -> dict:
    """Read a file written by :func:`export_run` in format ``fmt``."""
    if fmt not in FORMATS:
        raise InputError("--format", f"unknown format {fmt!r}; one of {', '.join(FORMATS)}")
    p = Path(path)
    if not p.exists():
        raise InputError(p, "export not found")
    return FORMATS[fmt].read(p)


__all__ = ["FORMATS", "Format", "ExportData", "export_data", "export_run", "read_export", "check_target"]
