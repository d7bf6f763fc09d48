"""BeyondMimic-style CSV (format ``csv``): one row per frame, comma-separated, no header row.

Columns: ``root_x, root_y, root_z`` (pelvis free-joint position, m, Z-up world),
``root_qx, root_qy, root_qz, root_qw`` (pelvis orientation, quaternion **x,y,z,w**), then the 63
human hinge angles (rad) in MJCF qpos order (``<joint>_<axis>``, axes in each joint's intrinsic Euler
order). The object is not part of this format (use ``npz`` or ``intermimic``). Comment lines
starting with ``#`` state fps, the column names and the order; ``numpy.loadtxt(path,
delimiter=",")`` skips them. Numbers have 17 significant digits (exact round trip).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from anchorhoi_sim.conventions import quat_wxyz_to_xyzw, quat_xyzw_to_wxyz
from anchorhoi_sim.errors import InputError
from anchorhoi_sim.export.common import ExportData, write_file_atomic

SUFFIXES = (".csv",)


def columns(data: ExportData) -> list[str]:
    return ["root_x", "root_y", "root_z", "root_qx", "root_qy", "root_qz", "root_qw", *data.hinge_names]


def table(data: ExportData) -> np.ndarray:
    """(T, 7 + 63) rows as written."""
    return np.hstack([data.root_pos, quat_wxyz_to_xyzw(data.root_quat), data.hinge_qpos])


def write(data: ExportData, out: Path) -> Path:
    cols = columns(data)
    header = [
        "anchorhoi-sim BeyondMimic-style motion CSV",
        f"fps: {data.fps:.17g}",
        f"frames: {len(data.qpos)}",
        "units: m, rad; world Z-up (x forward, y left); root = pelvis free joint",
        "quaternion order: x,y,z,w",
        "joint order: MJCF hinge qpos order of RUN/scene/scene.xml",
        "columns: " + ",".join(cols),
    ]
    rows = table(data)
    text = "".join(f"# {h}\n" for h in header) + "".join(",".join(f"{v:.17g}" for v in r) + "\n" for r in rows)
    return write_file_atomic(out, lambda tmp: tmp.write_text(text, encoding="utf-8"))


def read(path: str | Path) -> dict[str, object]:
    """``fps``, ``columns``, ``table`` (T, 70), ``root_pos``, ``root_quat`` (w,x,y,z), ``hinge_qpos``."""
    p = Path(path)
    try:
        lines = p.read_text(encoding="utf-8").splitlines()
    except (OSError, UnicodeDecodeError) as exc:
        raise InputError(p, f"not a readable text file ({exc.__class__.__name__})") from None
    meta = {}
    for line in lines:
        if line.startswith("#") and ":" in line:
            k, _, v = line[1:].partition(":")
            meta[k.strip()] = v.strip()
    if "columns" not in meta or "fps" not in meta:
        raise InputError(p, "missing the '# fps:' / '# columns:' header lines")
    cols = meta["columns"].split(",")
    try:
        rows = np.array([[float(x) for x in ln.split(",")] for ln in lines if ln and not ln.startswith("#")])
    except ValueError as exc:
        raise InputError(p, f"bad number ({exc})") from None
    if rows.ndim != 2 or rows.shape[1] != len(cols):
        raise InputError(p, f"rows do not have {len(cols)} columns")
    return {"fps": float(meta["fps"]), "columns": cols, "table": rows, "root_pos": rows[:, :3],
            "root_quat": quat_xyzw_to_wxyz(rows[:, 3:7]), "hinge_qpos": rows[:, 7:]}
