"""``RUN/motion.npz``: the tracked motion, the contract between ``track`` and ``check``/``export``/``replay``.

Arrays (T frames, B human bodies, C contact groups):

==================  ==================  ====================================================
key                 shape / dtype       meaning
==================  ==================  ====================================================
fps                 () float            frames per second
qpos                (T, nq) float       MuJoCo qpos of RUN/scene/scene.xml per frame
joint_names         (J,) str            MuJoCo joint names in qpos order
body_names          (B,) str            human bodies (SMPL-X joint names)
body_pos            (T, B, 3) float     world positions of the human bodies, metres
body_quat           (T, B, 4) float     world orientations of the human bodies, w,x,y,z
object_pos          (T, 3) float        object body position, metres
object_quat         (T, 4) float        object body orientation, w,x,y,z
contact_names       (C,) str            contact groups (human body names carrying anchor contacts)
contact_labels      (T, C) uint8        1 = engaged, 0 = released
units               () str              "SI: m, kg, s, rad"
quat_order          () str              "wxyz"
up_axis             () str              "z"
==================  ==================  ====================================================
"""

from __future__ import annotations

from dataclasses import dataclass, fields
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from anchorhoi_sim.errors import InputError, read_npz_file

UNITS = "SI: m, kg, s, rad"
QUAT_ORDER = "wxyz"
UP_AXIS = "z"


@dataclass
class Motion:
    fps: float
    qpos: NDArray[np.float64]
    joint_names: tuple[str, ...]
    body_names: tuple[str, ...]
    body_pos: NDArray[np.float64]
    body_quat: NDArray[np.float64]
    object_pos: NDArray[np.float64]
    object_quat: NDArray[np.float64]
    contact_names: tuple[str, ...]
    contact_labels: NDArray[np.uint8]

    @property
    def num_frames(self) -> int:
        return int(self.qpos.shape[0])

    def validate(self, source: str = "motion") -> None:
        """Raise :class:`InputError` on inconsistent shapes or non-finite values."""
        T = self.qpos.shape[0] if self.qpos.ndim == 2 else -1
        B, C = len(self.body_names), len(self.contact_names)
        expect = {
            "qpos": (T, self.qpos.shape[-1] if self.qpos.ndim == 2 else -1),
            "body_pos": (T, B, 3), "body_quat": (T, B, 4), "object_pos": (T, 3), "object_quat": (T, 4),
            "contact_labels": (T, C),
        }
        if T < 1:
            raise InputError(source, "qpos must be (frames, nq) with at least one frame")
        if not (np.isfinite(self.fps) and self.fps > 0):
            raise InputError(source, f"fps must be positive, got {self.fps!r}")
        for key, shape in expect.items():
            arr = getattr(self, key)
            if arr.shape != shape:
                raise InputError(source, f"'{key}' has shape {arr.shape}, expected {shape}")
            if arr.dtype.kind == "f" and not np.all(np.isfinite(arr)):
                raise InputError(source, f"'{key}' holds NaN or infinite values")


def save_motion(motion: Motion, path: str | Path) -> None:
    """Write ``motion`` as an uncompressed ``.npz`` (see the module docstring for keys)."""
    motion.validate(str(path))
    arrays = {f.name: np.asarray(getattr(motion, f.name)) for f in fields(motion)}
    arrays.update(units=np.array(UNITS), quat_order=np.array(QUAT_ORDER), up_axis=np.array(UP_AXIS))
    with open(path, "wb") as fh:
        np.savez(fh, **arrays)


def load_motion(path: str | Path) -> Motion:
    """Read and validate a ``motion.npz``; any problem is one :class:`InputError` naming the file."""
    path = Path(path)
    raw = read_npz_file(path, "motion")
    missing = [f.name for f in fields(Motion) if f.name not in raw]
    if missing:
        raise InputError(path, f"missing arrays: {', '.join(missing)}")
    if str(raw.get("quat_order", QUAT_ORDER)) != QUAT_ORDER:
        raise InputError(path, f"quat_order is {raw['quat_order']!s}, expected {QUAT_ORDER}")
    try:
        motion = Motion(
            fps=float(raw["fps"]),
            qpos=raw["qpos"].astype(float),
            joint_names=tuple(str(s) for s in raw["joint_names"]),
            body_names=tuple(str(s) for s in raw["body_names"]),
            body_pos=raw["body_pos"].astype(float),
            body_quat=raw["body_quat"].astype(float),
            object_pos=raw["object_pos"].astype(float),
            object_quat=raw["object_quat"].astype(float),
            contact_names=tuple(str(s) for s in raw["contact_names"]),
            contact_labels=raw["contact_labels"].astype(np.uint8),
        )
    except (TypeError, ValueError) as exc:
        raise InputError(path, f"bad array type ({exc})") from None
    motion.validate(str(path))
    return motion


def motion_from_qpos(model, qpos: NDArray[np.float64], fps: float, contact_names: tuple[str, ...] = (),
                     contact_labels: NDArray[np.uint8] | None = None) -> Motion:
    """Fill a :class:`Motion` from per-frame qpos ``(T, nq)`` by running MuJoCo kinematics."""
    import mujoco

    from anchorhoi_sim.model.object import OBJECT_BODY

    data = mujoco.MjData(model)
    obj = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, OBJECT_BODY)
    human = [b for b in range(1, model.nbody) if b != obj]
    T = len(qpos)
    body_pos = np.empty((T, len(human), 3))
    body_quat = np.empty((T, len(human), 4))
    obj_pos = np.empty((T, 3))
    obj_quat = np.empty((T, 4))
    for t in range(T):
        data.qpos[:] = qpos[t]
        mujoco.mj_kinematics(model, data)
        body_pos[t] = data.xpos[human]
        body_quat[t] = data.xquat[human]
        obj_pos[t] = data.xpos[obj]
        obj_quat[t] = data.xquat[obj]
    labels = (np.zeros((T, len(contact_names)), np.uint8) if contact_labels is None
              else np.asarray(contact_labels, np.uint8))
    return Motion(float(fps), np.asarray(qpos, float),
                  tuple(model.joint(j).name for j in range(model.njnt)),
                  tuple(model.body(b).name for b in human), body_pos, body_quat, obj_pos, obj_quat,
                  tuple(contact_names), labels)
