"""BeyondMimic CSV (format ``csv``): one row per frame, comma-separated, nothing but numbers, so that
BeyondMimic's ``csv_to_npz --frame_range START END`` (1-based, inclusive: it skips ``START - 1`` rows)
gets exactly frames START..END; the description lives in a JSON sidecar ``<file>.json``.

Columns: ``root_x, root_y, root_z`` (pelvis free-joint position, m, Z-up world),
``root_qx, root_qy, root_qz, root_qw`` (pelvis orientation, quaternion **x,y,z,w**), then the 63
human hinge angles (rad) in MJCF qpos order (``<joint>_<axis>``, axes in each joint's intrinsic Euler
order). Rows are evenly spaced at the sidecar's ``fps``, an integer because ``csv_to_npz`` takes
``--input_fps`` as one: a run at a fractional rate is resampled to the nearest integer rate (linear
for positions and angles, slerp for the root quaternion) and the sidecar says so. Numbers have 17
significant digits (exact round trip). The object is not part of this format (use ``npz``).

Sidecar ``<file>.json``: ``format``, ``fps``, ``frames``, ``columns``, ``units``, ``quat_order``,
``up_axis``, ``joint_order``, ``source_fps``, ``resampled``, ``csv_to_npz_args``.
"""

from __future__ import annotations

import contextlib
import json
import os
from pathlib import Path

import numpy as np

from anchorhoi_sim.conventions import quat_wxyz_to_xyzw, quat_xyzw_to_wxyz
from anchorhoi_sim.errors import InputError, read_json_file
from anchorhoi_sim.export.common import EXPORT_KIND, ExportData
from anchorhoi_sim.outputs import staged_file
from anchorhoi_sim.run_dir import file_mode

SUFFIXES = (".csv",)
FORMAT = "anchorhoi_sim.beyondmimic_csv"


def sidecar_path(csv_path: str | Path) -> Path:
    """The JSON description written beside ``csv_path`` (``motion.csv`` -> ``motion.csv.json``)."""
    p = Path(csv_path)
    return p.with_name(p.name + ".json")


def columns(data: ExportData) -> list[str]:
    return ["root_x", "root_y", "root_z", "root_qx", "root_qy", "root_qz", "root_qw", *data.hinge_names]


def table(data: ExportData) -> np.ndarray:
    """(T, 7 + 63) rows at the run's own fps."""
    return np.hstack([data.root_pos, quat_wxyz_to_xyzw(data.root_quat), data.hinge_qpos])


def resample(rows: np.ndarray, fps: float, new_fps: int) -> np.ndarray:
    """``rows`` (T, 70) at ``fps`` -> evenly spaced rows at ``new_fps`` over the same duration."""
    from scipy.spatial.transform import Rotation, Slerp

    T = len(rows)
    t = np.arange(T) / fps
    t_new = np.arange(int(np.floor(t[-1] * new_fps + 1e-9)) + 1) / new_fps
    out = np.empty((len(t_new), rows.shape[1]))
    for c in list(range(3)) + list(range(7, rows.shape[1])):
        out[:, c] = np.interp(t_new, t, rows[:, c])
    out[:, 3:7] = Slerp(t, Rotation.from_quat(rows[:, 3:7]))(t_new).as_quat()
    return out


def _write_texts(paths_texts: list[tuple[Path, str]]) -> None:
    """Write every (path, text) as one of our single-file exports (:func:`~anchorhoi_sim.outputs.staged_file`):
    each under a temporary name, then all renamed into place (none on failure)."""
    with contextlib.ExitStack() as stack:
        tmps = [(stack.enter_context(staged_file(path, kind=EXPORT_KIND, overwrite=True)), text)
                for path, text in paths_texts]
        for tmp, text in tmps:
            tmp.write_text(text, encoding="utf-8")
            os.chmod(tmp, file_mode())


def write(data: ExportData, out: Path) -> Path:
    cols = columns(data)
    rows = table(data)
    fps = int(round(data.fps))
    resampled = not float(data.fps).is_integer() and len(rows) > 1
    if resampled:
        rows = resample(rows, data.fps, fps)
    meta = {"format": FORMAT, "version": 1, "csv": out.name, "fps": fps, "frames": len(rows), "columns": cols,
            "units": "m, rad", "quat_order": "xyzw", "up_axis": "z",
            "frame": "world Z-up (x forward, y left); root = pelvis free joint",
            "joint_order": "MJCF hinge qpos order of RUN/scene/scene.xml",
            "source_fps": float(data.fps), "resampled": resampled,
            "csv_to_npz_args": f"--input_file {out.name} --input_fps {fps}",
            "frame_range": "csv_to_npz --frame_range START END is 1-based and inclusive: row k is frame k - 1"}
    text = "".join(",".join(f"{v:.17g}" for v in r) + "\n" for r in rows)
    _write_texts([(sidecar_path(out), json.dumps(meta, indent=1) + "\n"), (out, text)])
    return out


def read(path: str | Path) -> dict[str, object]:
    """``fps``, ``columns``, ``table`` (T, 70), ``root_pos``, ``root_quat`` (w,x,y,z), ``hinge_qpos``,
    ``meta`` (the sidecar)."""
    p = Path(path)
    meta = read_json_file(sidecar_path(p), "BeyondMimic CSV sidecar")
    if not isinstance(meta, dict) or meta.get("format") != FORMAT or "columns" not in meta or "fps" not in meta:
        raise InputError(sidecar_path(p), f"not an anchorhoi-sim CSV sidecar (format {FORMAT!r})")
    cols = list(meta["columns"])
    try:
        lines = p.read_text(encoding="utf-8").splitlines()
        rows = np.array([[float(x) for x in ln.split(",")] for ln in lines if ln.strip()])
    except (OSError, UnicodeDecodeError) as exc:
        raise InputError(p, f"not a readable text file ({exc.__class__.__name__})") from None
    except ValueError as exc:
        raise InputError(p, f"bad number ({exc})") from None
    if rows.ndim != 2 or rows.shape[1] != len(cols):
        raise InputError(p, f"rows do not have {len(cols)} columns")
    return {"fps": float(meta["fps"]), "columns": cols, "table": rows, "root_pos": rows[:, :3],
            "root_quat": quat_xyzw_to_wxyz(rows[:, 3:7]), "hinge_qpos": rows[:, 7:], "meta": meta}
