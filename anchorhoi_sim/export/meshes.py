"""Per-frame meshes (format ``obj``): a directory with one Wavefront OBJ per frame.

``OUT/frame_00000.obj`` ... hold two objects, ``o human`` (the skin pieces of every body, posed by
the body world poses) and ``o object`` (the object's full visual mesh, posed), in the Z-up MuJoCo
world, metres (9 significant digits). ``OUT/anchorhoi_sim.json`` records fps, frame count and
conventions. The directory is written complete or not at all.
"""

from __future__ import annotations

import json
import os
from pathlib import Path

import numpy as np
from anchorhoi_sim.progress import progress_bar

from anchorhoi_sim.errors import InputError
from anchorhoi_sim.outputs import MANIFEST_NAME, staged_directory
from anchorhoi_sim.physics.surfaces import HumanSurface, human_pieces, object_surface, to_world, trajectory
from anchorhoi_sim.run_dir import dir_mode

FRAME_PATTERN = "frame_{:05d}.obj"


def posed_meshes(run) -> tuple[list[np.ndarray], np.ndarray, list[np.ndarray], np.ndarray]:
    """Per-frame human vertices ``[(V, 3)]`` with faces ``(F, 3)`` and object vertices with faces."""
    model, motion = run.model, run.motion
    traj = trajectory(model, motion.qpos, motion.fps)
    human = HumanSurface.from_pieces(human_pieces(model, run.human_bodies))
    offs = np.cumsum([0] + [len(p.vertices) for p in human.pieces[:-1]])
    faces = np.concatenate([p.faces + o for p, o in zip(human.pieces, offs)])
    obj = object_surface(model)
    hv = [human.world_vertices(traj, t) for t in range(traj.num_frames)]
    ov = [to_world(obj.vertices, traj.xpos[t, obj.body], traj.xmat[t, obj.body]) for t in range(traj.num_frames)]
    return hv, faces, ov, obj.faces


def _obj_text(groups: list[tuple[str, np.ndarray, np.ndarray]]) -> str:
    parts = ["# anchorhoi-sim frame mesh: Z-up world, metres\n"]
    base = 1
    for name, v, f in groups:
        parts.append(f"o {name}\n")
        parts.append(("v %.9g %.9g %.9g\n" * len(v)) % tuple(np.asarray(v, float).ravel()))
        parts.append(("f %d %d %d\n" * len(f)) % tuple((np.asarray(f) + base).ravel().tolist()))
        base += len(v)
    return "".join(parts)


def write(run, out: Path, overwrite: bool = False, progress: bool = False) -> Path:
    hv, hf, ov, of = posed_meshes(run)
    manifest = {"format": "anchorhoi_sim.frame_meshes", "fps": run.motion.fps, "frames": len(hv),
                "pattern": FRAME_PATTERN, "objects": ["human", "object"], "units": "m", "up_axis": "z"}
    with staged_directory(out, kind="export-obj", overwrite=overwrite, manifest=manifest) as stage:
        os.chmod(stage, dir_mode())
        for t in progress_bar(range(len(hv)), desc="writing meshes", unit="frame", enabled=progress):
            (stage / FRAME_PATTERN.format(t)).write_text(_obj_text([("human", hv[t], hf), ("object", ov[t], of)]))
    return Path(out)


def read_obj(path: Path) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """``{object name: (vertices (N, 3), faces (F, 3) 0-based within the object)}`` of an OBJ file
    written by :func:`write` (triangles, ``o`` groups, no texture/normal indices)."""
    out: dict[str, tuple[np.ndarray, np.ndarray]] = {}
    total = 0
    for block in path.read_text(encoding="utf-8").split("\no ")[1:]:
        name, _, body = block.partition("\n")
        lines = body.split("\n")
        v = np.array(" ".join(ln[2:] for ln in lines if ln.startswith("v ")).split(), dtype=float).reshape(-1, 3)
        f = np.array(" ".join(ln[2:] for ln in lines if ln.startswith("f ")).split(), dtype=np.int64).reshape(-1, 3)
        out[name.strip()] = (v, f - 1 - total)
        total += len(v)
    return out


def read(path: str | Path) -> dict[str, object]:
    """``fps``, ``human`` / ``object``: lists of per-frame vertex arrays, and their faces."""
    p = Path(path)
    man = p / MANIFEST_NAME
    if not man.is_file():
        raise InputError(p, "not a frame-mesh export (no anchorhoi_sim.json)")
    info = json.loads(man.read_text())
    frames = [p / FRAME_PATTERN.format(t) for t in range(int(info["frames"]))]
    missing = [f.name for f in frames if not f.is_file()]
    if missing:
        raise InputError(p, f"missing frame files: {', '.join(missing[:3])}")
    parsed = [read_obj(f) for f in frames]
    return {"fps": float(info["fps"]), "human": [g["human"][0] for g in parsed], "human_faces": parsed[0]["human"][1],
            "object": [g["object"][0] for g in parsed], "object_faces": parsed[0]["object"][1]}
