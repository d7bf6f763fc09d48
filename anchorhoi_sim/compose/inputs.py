"""Input files of compose: static HOI JSON and SMPL-X parameters."""

from __future__ import annotations

import os
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from numpy.typing import ArrayLike, NDArray

from anchorhoi_sim.avatar.skeleton import BODY_JOINT_NAMES, SMPLX_JOINT_NAMES
from anchorhoi_sim.conventions import quat_normalize
from anchorhoi_sim.errors import InputError, read_json_file


@dataclass(frozen=True)
class StaticHOI:
    """``static_hoi.json``: 3D joints (m, Z-up world) by SMPL-X name and the object pose (or None)."""

    joints3d: dict[str, NDArray[np.float64]]
    object_position: NDArray[np.float64] | None
    object_quat: NDArray[np.float64] | None
    source: str = "static_hoi.json"

    @property
    def object_pose(self) -> tuple[NDArray[np.float64], NDArray[np.float64]] | None:
        if self.object_position is None:
            return None
        return self.object_position, self.object_quat


#: Largest plausible |coordinate| (m) of a joint or object position in a static HOI.
MAX_COORDINATE_M = 1e3


#: Largest plausible |axis-angle| (rad) and |beta| of SMPL-X parameters.
MAX_AXIS_ANGLE = 100.0
MAX_BETA = 100.0


def _numbers_only(value: object, depth: int = 0) -> bool:
    """Whether ``value`` is a number or a (nested, at most 4 deep) list of numbers; ``bool`` is no number."""
    if isinstance(value, (list, tuple)):
        return depth < 4 and all(_numbers_only(v, depth + 1) for v in value)
    return isinstance(value, (int, float, np.number)) and not isinstance(value, (bool, np.bool_))


def _finite_vector(v: object, n: int, what: str, src: str, bound: float = MAX_COORDINATE_M) -> NDArray[np.float64]:
    if not isinstance(v, (list, tuple)) or len(v) != n or not all(
            isinstance(x, (int, float)) and not isinstance(x, bool) for x in v):
        raise InputError(src, f"{what} must be a list of {n} numbers")
    try:
        arr = np.asarray(v, dtype=float)
    except OverflowError:
        raise InputError(src, f"{what} must be finite") from None
    if not np.all(np.isfinite(arr)):
        raise InputError(src, f"{what} must be finite")
    if float(np.abs(arr).max()) > bound:
        raise InputError(src, f"{what} {arr.tolist()} is implausible (|value| at most {bound:g})")
    return arr


def parse_object_pose(obj: object, src: str, what: str = "object") -> tuple[NDArray, NDArray]:
    """``{"position": [x,y,z], "quaternion_wxyz": [w,x,y,z]}`` -> (position (3,), unit quat (4,))."""
    if not isinstance(obj, dict) or "position" not in obj or "quaternion_wxyz" not in obj:
        raise InputError(src, f"{what} must hold 'position' [x, y, z] and 'quaternion_wxyz' [w, x, y, z]")
    pos = _finite_vector(obj["position"], 3, f"{what}.position", src)
    quat = _finite_vector(obj["quaternion_wxyz"], 4, f"{what}.quaternion_wxyz", src)
    norm = float(np.linalg.norm(quat))
    if abs(norm - 1.0) > 1e-3:
        raise InputError(src, f"{what}.quaternion_wxyz must be a unit quaternion (norm {norm:.4g})")
    return pos, quat_normalize(quat)


def static_hoi_from_dict(data: object, src: str = "static_hoi.json") -> StaticHOI:
    """Validate the static-HOI dict (layout in the module docstring of :mod:`anchorhoi_sim.compose`)."""
    if not isinstance(data, dict) or not isinstance(data.get("human"), dict):
        raise InputError(src, "expected {'human': {'joints3d': {name: [x, y, z]}}, 'object': {...}}")
    up = data.get("world_up", "z")
    if up != "z":
        raise InputError(src, f"world_up must be 'z' (Z-up metres), got {up!r}; convert Y-up data first")
    joints = data["human"].get("joints3d")
    if not isinstance(joints, dict) or not joints:
        raise InputError(src, "human.joints3d must map SMPL-X joint names to [x, y, z]")
    unknown = [n for n in joints if n not in SMPLX_JOINT_NAMES]
    if unknown:
        raise InputError(src, f"unknown joint name(s) {', '.join(map(str, unknown[:5]))}; expected SMPL-X names")
    j3d = {n: _finite_vector(v, 3, f"human.joints3d.{n}", src) for n, v in joints.items()}
    body = [n for n in j3d if n in BODY_JOINT_NAMES]
    if "pelvis" not in j3d or len(body) < 6:
        raise InputError(src, f"human.joints3d needs the pelvis and at least 6 body joints (has {len(body)})")
    pos = quat = None
    if data.get("object") is not None:
        pos, quat = parse_object_pose(data["object"], src)
    return StaticHOI(j3d, pos, quat, src)


def read_static_hoi(path: str | os.PathLike[str]) -> StaticHOI:
    """Read and validate ``static_hoi.json``."""
    return static_hoi_from_dict(read_json_file(path, "static HOI"), str(path))


def static_hoi_to_dict(joints3d: dict[str, ArrayLike], object_pose: tuple[ArrayLike, ArrayLike] | None) -> dict:
    """The ``static_hoi.json`` dict of 3D joints (m, Z-up world, by SMPL-X name) and the object pose
    (position (3,) m, w,x,y,z quaternion (4,)) or None; :func:`static_hoi_from_dict` reads it back."""
    out: dict = {"world_up": "z", "units": "m",
                 "human": {"joints3d": {n: [float(x) for x in np.asarray(v, float).reshape(3)]
                                        for n, v in joints3d.items()}}}
    if object_pose is not None:
        pos, quat = object_pose
        out["object"] = {"position": [float(x) for x in np.asarray(pos, float).reshape(3)],
                         "quaternion_wxyz": [float(x) for x in quat_normalize(np.asarray(quat, float))]}
    return out


@dataclass(frozen=True)
class SMPLXParams:
    """SMPL-X body parameters of one frame (SMPL-X's Y-up model frame, radians, metres)."""

    global_orient: NDArray[np.float64]        # (3,) axis-angle
    body_pose: NDArray[np.float64]            # (21, 3) axis-angle, SMPL-X joints 1..21
    transl: NDArray[np.float64]               # (3,) metres
    betas: NDArray[np.float64] | None = None  # (n,)


def smplx_params_from_arrays(arrays: Mapping[str, object], src: str = "SMPL-X parameters") -> SMPLXParams:
    """Validate SMPL-X arrays; a leading frame axis (e.g. ``(1, 63)``) is accepted and frame 0 is used."""
    def get(key: str, size: int, required: bool = True) -> NDArray[np.float64] | None:
        if key not in arrays:
            if required:
                raise InputError(src, f"missing {key!r} (need global_orient, body_pose, transl; betas optional)")
            return None
        value = arrays[key]
        if isinstance(value, np.ndarray) and value.dtype.kind not in "iuf":
            raise InputError(src, f"{key} is not numeric (dtype {value.dtype})")
        if not isinstance(value, np.ndarray) and not _numbers_only(value):
            raise InputError(src, f"{key} must be a (nested) list of numbers (not true/false or strings)")
        try:
            a = np.asarray(value, dtype=float)
        except (TypeError, ValueError, OverflowError):
            raise InputError(src, f"{key} is not numeric") from None
        if a.size % size or a.size == 0:
            raise InputError(src, f"{key} must hold {size} values per frame, got shape {a.shape}")
        a = a.reshape(-1, size)[0]
        if not np.all(np.isfinite(a)):
            raise InputError(src, f"{key} contains NaN or infinite values")
        bound = MAX_COORDINATE_M if key == "transl" else MAX_AXIS_ANGLE if key != "betas" else MAX_BETA
        if float(np.abs(a).max()) > bound:
            raise InputError(src, f"{key} has |value| {float(np.abs(a).max()):.3g}, beyond the plausible {bound:g}")
        return a

    betas = None
    if "betas" in arrays:
        b = np.asarray(arrays["betas"], dtype=float)
        betas = b.reshape(-1) if b.ndim <= 1 else b.reshape(b.shape[0], -1)[0]
        if not np.all(np.isfinite(betas)):
            raise InputError(src, "betas contains NaN or infinite values")
    return SMPLXParams(get("global_orient", 3), get("body_pose", 63).reshape(21, 3), get("transl", 3), betas)


def read_smplx_params(path: str | os.PathLike[str]) -> SMPLXParams:
    """Read SMPL-X parameters from ``.npz`` (keys ``global_orient``, ``body_pose``, ``transl``, ``betas``)
    or ``.json`` (same keys, nested lists)."""
    p = Path(path)
    if not p.is_file():
        raise InputError(p, "SMPL-X parameter file not found")
    if p.suffix.lower() == ".json":
        data = read_json_file(p, "SMPL-X parameter")
        if not isinstance(data, dict):
            raise InputError(p, "expected a JSON object with global_orient, body_pose, transl")
        return smplx_params_from_arrays(data, str(p))
    from anchorhoi_sim.errors import read_npz_file

    return smplx_params_from_arrays(read_npz_file(p, "SMPL-X parameter"), str(p))
