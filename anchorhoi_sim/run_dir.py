"""Open and validate a run directory ``RUN/`` (the output of ``track``; read by check/export/replay).

::

    RUN/
      motion.npz         the tracked motion (:mod:`anchorhoi_sim.motion`)
      scene/scene.xml    the MuJoCo bundle the motion's qpos belong to (+ scene/assets/)
      contacts.json      optional anchor contact pairs (:mod:`anchorhoi_sim.contacts`)
      report.json/.html  written by ``check``; replay.mp4 written by ``replay --video``/``check --video``

Anything missing, truncated or inconsistent is one :class:`InputError` naming the file, raised
before anything is written.
"""

from __future__ import annotations

import os
import zipfile
from dataclasses import dataclass
from pathlib import Path

import mujoco
import numpy as np

from anchorhoi_sim.errors import InputError
from anchorhoi_sim.model.object import OBJECT_BODY
from anchorhoi_sim.motion import Motion, load_motion

MOTION_FILE = "motion.npz"
SCENE_DIR = "scene"
SCENE_FILE = "scene.xml"
CONTACTS_FILE = "contacts.json"
REPORT_JSON = "report.json"
REPORT_HTML = "report.html"
REPLAY_VIDEO = "replay.mp4"
#: Largest plausible |position| (m) of a free joint in a motion, and |angle| (rad) of a hinge.
MAX_POSITION_M = 1e3
MAX_ANGLE_RAD = 100.0
#: Largest accepted deviation of a qpos quaternion from unit length.
QUAT_NORM_TOL = 1e-3


@dataclass(frozen=True)
class Run:
    """A validated run: paths, the compiled scene and the motion (qpos width == nq)."""

    path: Path
    model: mujoco.MjModel
    motion: Motion

    @property
    def scene_dir(self) -> Path:
        return self.path / SCENE_DIR

    @property
    def scene_xml(self) -> Path:
        return self.path / SCENE_DIR / SCENE_FILE

    @property
    def motion_file(self) -> Path:
        return self.path / MOTION_FILE

    @property
    def contacts_file(self) -> Path | None:
        p = self.path / CONTACTS_FILE
        return p if p.is_file() else None

    @property
    def object_body(self) -> int:
        return mujoco.mj_name2id(self.model, mujoco.mjtObj.mjOBJ_BODY, OBJECT_BODY)

    @property
    def human_bodies(self) -> list[int]:
        """MuJoCo ids of the human bodies, in motion.body_names order."""
        return [mujoco.mj_name2id(self.model, mujoco.mjtObj.mjOBJ_BODY, b) for b in self.motion.body_names]


def load_scene(scene_xml: str | os.PathLike[str]) -> mujoco.MjModel:
    """Compile ``scene_xml``; failures are one-line InputErrors.

    The path is made absolute against the current working directory first, and MuJoCo resolves
    the scene's asset paths against the scene file's own directory, so neither depends on (nor
    changes) the working directory.
    """
    scene_xml = absolute(scene_xml)
    if not scene_xml.is_file():
        raise InputError(scene_xml, "scene not found (expected RUN/scene/scene.xml)")
    try:
        return mujoco.MjModel.from_xml_path(str(scene_xml))
    except (ValueError, RuntimeError) as exc:
        raise InputError(scene_xml, f"MuJoCo cannot load it: {' '.join(str(exc).split())}") from None


def absolute(path: str | os.PathLike[str]) -> Path:
    """``path`` made absolute against the current working directory (``..`` folded, symlinks kept)."""
    return Path(os.path.abspath(path))


def _read_motion(path: Path) -> Motion:
    try:
        return load_motion(path)
    except InputError:
        raise
    except (zipfile.BadZipFile, OSError, ValueError, EOFError, KeyError, TypeError) as exc:
        raise InputError(path, f"not a readable motion file ({exc.__class__.__name__})") from None


def check_consistent(model: mujoco.MjModel, motion: Motion, motion_file: Path, scene_xml: Path) -> None:
    """Raise :class:`InputError` unless ``motion`` belongs to ``model``."""
    obj = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, OBJECT_BODY)
    if obj < 0:
        raise InputError(scene_xml, f"has no body named {OBJECT_BODY!r}; not an anchorhoi-sim scene")
    if not any(model.geom_bodyid[g] == obj and model.geom_type[g] == mujoco.mjtGeom.mjGEOM_MESH
               and (model.geom(g).name == "object_visual" or model.geom(g).name.startswith("object_hull"))
               for g in range(model.ngeom)):
        raise InputError(scene_xml, f"body {OBJECT_BODY!r} has no object_visual or object_hull_NN mesh geom; "
                                    "not an anchorhoi-sim scene")
    width = motion.qpos.shape[1]
    if width != model.nq:
        raise InputError(motion_file, f"qpos has {width} columns but the scene has nq={model.nq}; "
                                      "the motion does not belong to this scene")
    names = tuple(model.joint(j).name for j in range(model.njnt))
    if tuple(motion.joint_names) != names:
        bad = next((i for i, (a, b) in enumerate(zip(motion.joint_names, names)) if a != b), min(len(names),
                                                                                                len(motion.joint_names)))
        raise InputError(motion_file, f"joint names differ from the scene's at index {bad} "
                                      f"({(list(motion.joint_names) + ['<none>'])[bad]!r} vs "
                                      f"{(list(names) + ['<none>'])[bad]!r})")
    missing = [b for b in motion.body_names if mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, b) < 0]
    if missing:
        raise InputError(motion_file, f"body names not in the scene: {', '.join(missing[:5])}")
    if not np.all(np.isfinite(motion.qpos)):
        t = int(np.nonzero(~np.isfinite(motion.qpos).all(axis=1))[0][0])
        raise InputError(motion_file, f"qpos is NaN or infinite at frame {t}")
    for j in range(model.njnt):
        a = int(model.jnt_qposadr[j])
        kind = int(model.jnt_type[j])
        cols, limit, what = ((slice(a, a + 3), MAX_POSITION_M, "m") if kind == mujoco.mjtJoint.mjJNT_FREE else
                             (slice(a, a + 1), MAX_ANGLE_RAD, "rad") if kind == mujoco.mjtJoint.mjJNT_HINGE else
                             (slice(a, a), 0.0, ""))
        big = np.abs(motion.qpos[:, cols]).max(axis=1) if cols.stop > cols.start else np.zeros(0)
        if big.size and big.max() > limit:
            t = int(np.argmax(big))
            raise InputError(motion_file, f"qpos of joint {model.joint(j).name!r} is {big[t]:.3g} {what} at frame {t}, "
                                          f"beyond the plausible {limit:g} {what}")
    for j in range(model.njnt):
        if int(model.jnt_type[j]) in (mujoco.mjtJoint.mjJNT_FREE, mujoco.mjtJoint.mjJNT_BALL):
            a = model.jnt_qposadr[j] + (3 if model.jnt_type[j] == mujoco.mjtJoint.mjJNT_FREE else 0)
            norms = np.linalg.norm(motion.qpos[:, a:a + 4], axis=1)
            worst = int(np.argmax(np.abs(norms - 1.0)))
            if abs(norms[worst] - 1.0) > QUAT_NORM_TOL:
                raise InputError(motion_file, f"qpos quaternion of joint {model.joint(j).name!r} has norm "
                                              f"{norms[worst]:.4g} at frame {worst} (expected 1)")


def open_run(path: str | os.PathLike[str]) -> Run:
    """Open ``RUN/``: compile the scene, read the motion and check that they belong together.

    ``path`` is made absolute once, here; every path of the returned :class:`Run` is absolute.
    """
    root = absolute(path)
    if not root.is_dir():
        raise InputError(root, "run directory not found")
    scene_xml = root / SCENE_DIR / SCENE_FILE
    motion_file = root / MOTION_FILE
    if not motion_file.is_file():
        raise InputError(motion_file, "motion file not found (expected RUN/motion.npz)")
    motion = _read_motion(motion_file)
    model = load_scene(scene_xml)
    check_consistent(model, motion, motion_file, scene_xml)
    return Run(root, model, motion)


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


def file_mode() -> int:
    """Permission bits of a new regular file under the current umask (mkstemp files are 0600)."""
    return 0o666 & ~_umask()


def dir_mode() -> int:
    """Permission bits of a new directory under the current umask (mkdtemp directories are 0700)."""
    return 0o777 & ~_umask()


def check_run_file(path: Path) -> Path:
    """Raise :class:`InputError` unless ``path`` (a file ``check``/``replay`` writes inside a run, e.g.
    ``RUN/report.json``) can be written: absent or a regular file, in a writable directory."""
    path = Path(path)
    if path.is_symlink() or (path.exists() and not path.is_file()):
        raise InputError(path, "exists and is not a regular file; move it away so the run's file can be written")
    if not os.access(path.parent, os.W_OK | os.X_OK):
        raise InputError(path, f"directory {path.parent} is not writable")
    return path


def write_atomic(path: Path, payload: bytes | str) -> None:
    """Write ``payload`` to ``path`` (a file of a run: report.json, ...) through a temporary file in the
    same directory and a rename, and list it in the run's manifest (:mod:`anchorhoi_sim.outputs`)."""
    from anchorhoi_sim.outputs import _stage_name, record_files

    path = check_run_file(Path(path))
    data = payload.encode("utf-8") if isinstance(payload, str) else payload
    tmp = _stage_name(path, "partial")
    try:
        with open(tmp, "xb") as fh:
            fh.write(data)
        os.chmod(tmp, file_mode())
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    record_files(path.parent, [path.name], "report")
