"""Display mesh: the file's own surface (scaled), decimated when it is too large to render cheaply.

trimesh's ``simplify_quadric_decimation`` needs ``fast-simplification``, which is not a dependency, so
large meshes are reduced by vertex clustering (:func:`.meshops.decimate_to`): robust on any soup,
keeps double-sided sheets, drops UVs/textures (the decimated mesh keeps a single face colour when the
original had one).
"""

from __future__ import annotations

import numpy as np
import trimesh

from .meshops import decimate_to


def visual_mesh(raw: trimesh.Trimesh, max_faces: int = 20000) -> tuple[trimesh.Trimesh, dict]:
    """The visual mesh for ``raw`` (already scaled, object frame) and a provenance dict.

    Returns ``raw`` itself when it has at most ``max_faces`` faces; otherwise a vertex-clustered copy with
    at most ``max_faces`` faces.
    """
    n = len(raw.faces)
    if n <= max_faces:
        return raw, {"decimated": False, "faces": n}
    verts, faces, cell = decimate_to(np.asarray(raw.vertices, dtype=np.float64),
                                     np.asarray(raw.faces, dtype=np.int64), max_faces)
    out = trimesh.Trimesh(verts, faces, process=False)
    color = _main_color(raw)
    if color is not None:
        out.visual.face_colors = color
    return out, {"decimated": True, "faces": len(faces), "input_faces": n, "cluster_cell_m": cell,
                 "method": "vertex clustering"}


def _main_color(mesh: trimesh.Trimesh) -> np.ndarray | None:
    """A representative RGBA colour (uint8 ``(4,)``) of ``mesh``, if it has one."""
    try:
        visual = mesh.visual
        if visual.kind == "texture":
            visual = visual.to_color()
        if visual.kind in ("face", "vertex"):
            colors = np.asarray(visual.face_colors)
            return np.median(colors, axis=0).astype(np.uint8)
    except Exception:  # noqa: BLE001 - colour is cosmetic; never fail the load over it
        return None
    return None
