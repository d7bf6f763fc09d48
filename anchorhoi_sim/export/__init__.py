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

import importlib
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from types import ModuleType

from anchorhoi_sim.errors import InputError
from anchorhoi_sim.export.common import EXPORT_KIND, ExportData, export_data


@dataclass(frozen=True)
class Format:
    """An export format: its writer and reader live in the submodule ``module`` (imported on first
    use, so that listing the formats, e.g. for the command line's ``--format`` choices, loads none)."""

    name: str
    suffixes: tuple[str, ...]         # () = a directory; the module's own ``SUFFIXES``
    description: str
    module: str

    @property
    def code(self) -> ModuleType:
        """The submodule that writes and reads this format."""
        return importlib.import_module(f"{__name__}.{self.module}")

    @property
    def read(self) -> Callable[[Path], dict]:
        return self.code.read


FORMATS: dict[str, Format] = {
    "npz": Format("npz", (".npz",), "canonical motion .npz (MuJoCo + SMPL-X parameters)", "npz"),
    "mjcf-keyframes": Format("mjcf-keyframes", (".xml",), "MJCF model: the scene + one <key> per frame", "mjcf"),
    "csv": Format("csv", (".csv",), "BeyondMimic CSV (+ .csv.json sidecar)", "beyondmimic"),
    "phc": Format("phc", (".pkl",), "PHC / SMPLSim motion dict (pickle)", "phc"),
    "intermimic": Format("intermimic", (".npz",), "InterMimic-style HOI tensor (.npz)", "intermimic"),
    "obj": Format("obj", (), "per-frame OBJ meshes (directory)", "meshes"),
    "gltf": Format("gltf", (".glb",), "animated glTF binary (.glb)", "gltf"),
}


def check_target(fmt: str, out: str | Path, overwrite: bool = False) -> Path:
    """Validate the output path of ``fmt`` before any work (InputError on a bad target)."""
    if fmt not in FORMATS:
        raise InputError("--format", f"unknown format {fmt!r}; one of {', '.join(FORMATS)}")
    from anchorhoi_sim.outputs import check_output_file, check_writable_target

    spec = FORMATS[fmt]
    if not spec.suffixes:
        return check_writable_target(out, overwrite, kind="export-obj")
    target = check_output_file(out, overwrite, spec.suffixes, kind=EXPORT_KIND)
    if fmt == "csv":                                  # the CSV's description goes beside it
        check_output_file(spec.code.sidecar_path(target), overwrite, (".json",), kind=EXPORT_KIND)
    if fmt == "phc":
        spec.code.motion_key(target)
    return target


def export_run(run, fmt: str, out: str | Path, overwrite: bool = False, progress: bool = False) -> Path:
    """Write ``run`` (an :class:`~anchorhoi_sim.run_dir.Run`) in format ``fmt`` to ``out``; returns the path."""
    target = check_target(fmt, out, overwrite)
    code = FORMATS[fmt].code
    if fmt == "obj":
        return code.write(run, target, overwrite=overwrite, progress=progress)
    if fmt == "gltf":
        return code.write(run, target)
    data = export_data(run)
    if fmt == "mjcf-keyframes":
        return code.write(run, data, target, progress=progress)
    return code.write(data, target)                   # npz, csv, phc, intermimic


def read_export(fmt: str, path: str | Path) -> dict:
    """Read a file written by :func:`export_run` in format ``fmt``."""
    if fmt not in FORMATS:
        raise InputError("--format", f"unknown format {fmt!r}; one of {', '.join(FORMATS)}")
    p = Path(path)
    if not p.exists():
        raise InputError(p, "export not found")
    return FORMATS[fmt].read(p)


__all__ = ["FORMATS", "Format", "ExportData", "export_data", "export_run", "read_export", "check_target"]
