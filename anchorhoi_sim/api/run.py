"""The motion side of the Python API: :func:`track_motion` -> :class:`TrackResult`, :func:`check` ->
:class:`Report`, :func:`export_motion`.

A :class:`TrackResult` holds the motion, its scene and its contacts in memory; :meth:`TrackResult.save`
writes the run directory ``anchorhoi-sim track`` writes (``motion.npz``, ``scene/``, ``contacts.json``,
``solver_log.json``), so ``check``, ``export`` and ``replay`` read it. :func:`check` and
:func:`export_motion` run the same library functions as those commands, on a run saved into a private
temporary directory when they are given a result (they also take a run directory).

Contacts are :class:`anchorhoi_sim.contacts.ContactSet` here; the tracker's own three-field pair
(``anchorhoi_sim.track.problem.ContactPair``) is made from it at this boundary only.
"""

from __future__ import annotations

import json
import os
from collections.abc import Iterator, Mapping
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
from numpy.typing import NDArray

from anchorhoi_sim.api.scene import PathLike, Scene, as_camera, private_directory, write_tree
from anchorhoi_sim.contacts import ContactSet, read_contacts
from anchorhoi_sim.errors import InputError
from anchorhoi_sim.motion import Motion

if TYPE_CHECKING:
    import mujoco

    from anchorhoi_sim.avatar.rig import RiggedAvatar
    from anchorhoi_sim.keypoints.camera import PinholeCamera
    from anchorhoi_sim.keypoints.openpose import KeypointSequence
    from anchorhoi_sim.physics.config import Thresholds
    from anchorhoi_sim.run_dir import Run

MOTION_FILE = "motion.npz"
SCENE_DIR = "scene"
CONTACTS_FILE = "contacts.json"
SOLVER_LOG = "solver_log.json"


# --------------------------------------------------------------------------- TrackResult

@dataclass(frozen=True, eq=False)
class TrackResult:
    """A tracked motion with its scene.

    Attributes:
        scene: the :class:`Scene` the motion's qpos belong to.
        motion: the :class:`~anchorhoi_sim.motion.Motion` (qpos ``(T, nq)``, body and object poses,
            contact labels ``(T, C)``, fps).
        contacts: the anchor contact pairs tracked with (``None`` without contacts).
        solver_log: seconds, stage timings, warnings and per-pass iterations/costs (``solver_log.json``).
        manifest: the run's settings (objective weights, fps, inputs).
    """

    scene: Scene
    motion: Motion
    contacts: ContactSet | None = None
    solver_log: dict = field(default_factory=dict)
    manifest: dict = field(default_factory=dict)

    @property
    def qpos(self) -> NDArray[np.float64]:
        """``(T, nq)`` tracked qpos (MuJoCo order; quaternions w,x,y,z; m, rad)."""
        return self.motion.qpos

    @property
    def num_frames(self) -> int:
        return self.motion.num_frames

    @property
    def warnings(self) -> list[str]:
        """One line each about degraded input or the solve."""
        return list(self.solver_log.get("warnings", []))

    @property
    def seconds(self) -> float:
        """Wall time of the solve, s."""
        return float(self.solver_log.get("seconds", 0.0))

    def save(self, path: PathLike, overwrite: bool = False) -> Path:
        """Write the run directory (complete or absent) that ``anchorhoi-sim check/export/replay`` read.
        An existing directory is replaced only if it is an earlier anchorhoi-sim output and ``overwrite``."""
        from anchorhoi_sim.motion import save_motion
        from anchorhoi_sim.outputs import staged_directory

        manifest = {k: v for k, v in self.manifest.items() if k not in ("kind", "writer")}
        manifest["contacts"] = CONTACTS_FILE if self.contacts is not None else None
        with staged_directory(path, kind="run", overwrite=overwrite, manifest=manifest) as stage:
            save_motion(self.motion, stage / MOTION_FILE)
            (stage / SCENE_DIR).mkdir()
            write_tree(self.scene.files, stage / SCENE_DIR)
            if self.contacts is not None:
                self.contacts.save(stage / CONTACTS_FILE)
            (stage / SOLVER_LOG).write_text(json.dumps(self.solver_log, indent=1) + "\n")
        return Path(path).absolute()

    @classmethod
    def load(cls, path: PathLike, avatar: RiggedAvatar | None = None) -> TrackResult:
        """Read a run directory (from ``anchorhoi-sim track`` or :meth:`save`), validated as ``check`` does.
        ``avatar``: the scene's avatar, needed only to extract contacts from the loaded scene."""
        from anchorhoi_sim.outputs import MANIFEST_NAME
        from anchorhoi_sim.run_dir import open_run

        run = open_run(path)
        scene = Scene.load(run.scene_dir, avatar=avatar)
        contacts = read_contacts(run.contacts_file) if run.contacts_file is not None else None
        log = _json_or_empty(run.path / SOLVER_LOG)
        manifest = _json_or_empty(run.path / MANIFEST_NAME)
        return cls(scene, run.motion, contacts, log, manifest)

    def __repr__(self) -> str:
        return (f"TrackResult({self.num_frames} frames at {self.motion.fps:g} fps, "
                f"{len(self.contacts.pairs) if self.contacts else 0} contact pairs)")


def _json_or_empty(path: Path) -> dict:
    if not path.is_file():
        return {}
    from anchorhoi_sim.errors import read_json_file

    data = read_json_file(path, path.name)
    return data if isinstance(data, dict) else {}


# --------------------------------------------------------------------------- track

def tracker_pairs(contacts: ContactSet, model: mujoco.MjModel) -> list:
    """The tracker's pairs of ``contacts``, exactly as ``track`` reads ``contacts.json``
    (:func:`anchorhoi_sim.track.run.tracker_pairs`)."""
    from anchorhoi_sim.track.run import tracker_pairs as pairs_of

    return pairs_of(contacts, model)


def _keypoints(keypoints: KeypointSequence | PathLike, camera: PinholeCamera) -> KeypointSequence:
    from anchorhoi_sim.keypoints.openpose import KeypointSequence, read_openpose_dir

    from anchorhoi_sim.keypoints.mapping import FORMATS, keypoint_names

    if isinstance(keypoints, KeypointSequence):             # shapes are checked by KeypointSequence itself
        if keypoints.format not in FORMATS:
            raise InputError("keypoints", f"unknown keypoint format {keypoints.format!r}; expected one of "
                                          f"{', '.join(FORMATS)}")
        if len(keypoints.names) != len(keypoint_names(keypoints.format)):
            raise InputError("keypoints", f"{keypoints.format} has {len(keypoint_names(keypoints.format))} "
                                          f"keypoints, the sequence {len(keypoints.names)}")
        if len(keypoints.xy) < 1:
            raise InputError("keypoints", "the sequence has no frames")
        return keypoints
    if isinstance(keypoints, (str, os.PathLike)):
        return read_openpose_dir(keypoints, width=camera.width, height=camera.height)
    raise InputError("keypoints", f"expected a KeypointSequence or an OpenPose directory, got "
                                  f"{type(keypoints).__name__}")


def _weights(weights: Mapping[str, float] | str | None):
    """The :class:`~anchorhoi_sim.track.settings.TrackSettings` of ``weights`` (flat names)."""
    from anchorhoi_sim.track.settings import parse_weights

    if weights is None or isinstance(weights, str):
        return parse_weights(weights)
    if not isinstance(weights, Mapping):
        raise InputError("weights", f"expected a dict of objective weights, got {type(weights).__name__}")
    return parse_weights(",".join(f"{k}={v!r}" for k, v in weights.items()))


def track_motion(scene: Scene, keypoints: KeypointSequence | PathLike, camera: PinholeCamera | PathLike | None = None,
                 *, contacts: ContactSet | PathLike | None = None, weights: Mapping[str, float] | str | None = None,
                 fps: float = 30.0, iterations: int = 25, object_masks: PathLike | None = None,
                 progress: bool = False) -> TrackResult:
    """Track 2D keypoints into a motion of ``scene`` starting from its static HOI (``anchorhoi-sim track``).

    ``keypoints``: a :class:`~anchorhoi_sim.keypoints.openpose.KeypointSequence` (``xy`` ``(T, K, 2)`` px,
    ``conf`` ``(T, K)``) or an OpenPose JSON directory; ``camera``: the OpenCV camera that saw them
    (default the scene's); ``contacts``: anchor pairs (:func:`extract_contacts`, or a ``contacts.json``);
    ``weights``: term weights by flat name over the defaults (``WEIGHT_KEYS`` in ``anchorhoi_sim.track.settings``); ``fps``: frames/s;
    ``iterations``: cap on the final solve's LM iterations; ``object_masks``: a directory of per-frame
    object masks (adds the silhouette term).
    """
    from anchorhoi_sim.motion import motion_from_qpos
    from anchorhoi_sim.track.run import build_problem, solver_log, track
    from anchorhoi_sim.track.silhouette import read_object_masks

    if not isinstance(scene, Scene):
        raise InputError("scene", f"expected a Scene (build_scene, compose_hoi(...).scene), got {type(scene).__name__}")
    if not (np.isfinite(fps) and fps > 0):
        raise InputError("fps", f"must be positive, got {fps!r}")
    if int(iterations) < 1:
        raise InputError("iterations", f"must be at least 1, got {iterations!r}")
    w = _weights(weights)
    cam = as_camera(camera) if camera is not None else scene.camera
    if cam is None:
        raise InputError("camera", "the scene has no OpenCV camera; pass the camera the keypoints were seen by")
    seq = _keypoints(keypoints, cam)
    cs = read_contacts(contacts) if isinstance(contacts, (str, os.PathLike)) else contacts
    if cs is not None and not isinstance(cs, ContactSet):
        raise InputError("contacts", f"expected a ContactSet or a contacts.json path, got {type(cs).__name__}")
    model = scene.compile()                      # the solver's own model
    from anchorhoi_sim.track.run import cap_pairs

    pairs, pair_notes = cap_pairs(tracker_pairs(cs, model) if cs is not None else [])
    masks = read_object_masks(object_masks, len(seq.xy), cam, seq.first_number) if object_masks else None
    problem = build_problem(model, cam, seq.format, seq.xy, seq.conf, pairs, w, object_masks=masks)
    result = track(problem, iterations=int(iterations), progress=progress)
    result.warnings[:0] = list(seq.warnings) + pair_notes
    motion = motion_from_qpos(model, result.qpos, float(fps), result.groups, result.labels)
    manifest = {"source": "anchorhoi_sim Python API", "weights": w.flat_weights(), "fps": float(fps),
                "object_masks": str(object_masks) if object_masks else None}
    return TrackResult(scene, motion, cs, solver_log(result), manifest)


@contextmanager
def opened_run(result: TrackResult | PathLike) -> Iterator[Run]:
    """The :class:`~anchorhoi_sim.run_dir.Run` of a run directory, or of ``result`` saved into a private
    temporary directory (removed afterwards)."""
    from anchorhoi_sim.run_dir import open_run

    if isinstance(result, (str, os.PathLike)):
        yield open_run(result)
        return
    if not isinstance(result, TrackResult):
        raise InputError("result", f"expected a TrackResult or a run directory, got {type(result).__name__}")
    with private_directory("run") as tmp:
        yield open_run(result.save(tmp / "run"))


# --------------------------------------------------------------------------- check

@dataclass(frozen=True, eq=False)
class Report:
    """The physics report (``report.json``): ``data["checks"][name]`` holds ``passed``, ``value``,
    ``threshold``, ``comparison``, ``unit``; ``data["per_frame"]`` the curves, ``data["metrics"]`` the rest."""

    data: dict

    @property
    def passed(self) -> bool:
        return bool(self.data["passed"])

    @property
    def checks(self) -> dict[str, dict]:
        return self.data["checks"]

    @property
    def failed(self) -> list[str]:
        return list(self.data["failed"])

    def summary(self) -> str:
        """One line per check (result, value, limit) and the verdict."""
        lines = [f"{'check':<26} {'result':<6} {'value':>12}  limit"]
        for name, c in self.checks.items():
            v = "n/a" if c["value"] is None else f"{c['value']:.4g}"
            lines.append(f"{name:<26} {'PASS' if c['passed'] else 'FAIL':<6} {v:>12}  {c['comparison']} "
                         f"{c['threshold']:g} {c['unit']}")
        lines.append("PASS" if self.passed else "FAIL: " + ", ".join(self.failed))
        return "\n".join(lines)

    def save(self, directory: PathLike) -> tuple[Path, Path]:
        """Write ``report.json`` and ``report.html`` into the existing ``directory`` (a run directory, as
        ``check`` does; the page links ``replay.mp4`` when it is there). Returns both paths."""
        from anchorhoi_sim.physics.report import write_report

        d = Path(directory).absolute()
        if not d.is_dir():
            raise InputError(d, "is not a directory (save the run first: TrackResult.save)")
        return write_report(d, dict(self.data, run=str(d)))


def _thresholds(thresholds: Thresholds | Mapping | PathLike | None) -> Thresholds:
    from anchorhoi_sim.physics.config import Thresholds, load_thresholds, thresholds_from_dict

    if isinstance(thresholds, Thresholds):
        return thresholds
    if isinstance(thresholds, Mapping):
        return thresholds_from_dict(dict(thresholds), "thresholds")
    if thresholds is None or isinstance(thresholds, (str, os.PathLike)):
        return load_thresholds(thresholds)
    raise InputError("thresholds", f"expected Thresholds, a dict or a JSON path, got {type(thresholds).__name__}")


def check(result: TrackResult | PathLike, thresholds: Thresholds | Mapping | PathLike | None = None, *,
          progress: bool = False) -> Report:
    """The physics report of a tracked motion or a run directory (``anchorhoi-sim check``): penetration,
    contact, foot skating, joint limits, jitter, dynamics, each against ``thresholds`` (defaults, or
    overrides as a dict / JSON file, see ``anchorhoi_sim/physics/config.py``)."""
    from anchorhoi_sim.physics.checks import run_checks

    th = _thresholds(thresholds)
    with opened_run(result) as run:
        data = run_checks(run, th, progress=progress)
    if isinstance(result, TrackResult):
        data["run"] = None                        # checked in memory; Report.save records where it went
    return Report(data)


# --------------------------------------------------------------------------- export

def export_formats() -> dict[str, str]:
    """``{format name: description}`` of :func:`export_motion`."""
    from anchorhoi_sim.export import FORMATS

    return {k: f.description for k, f in FORMATS.items()}


def export_motion(result: TrackResult | PathLike, format: str, path: PathLike, *, overwrite: bool = False,
                  progress: bool = False) -> Path:
    """Write a tracked motion (or a run directory) in ``format`` (:func:`export_formats`: ``npz``,
    ``mjcf-keyframes``, ``csv``, ``phc``, ``intermimic``, ``obj`` (a directory), ``gltf``) to ``path``
    (``anchorhoi-sim export``). The target is checked before any work. Returns the path written."""
    from anchorhoi_sim.export import check_target, export_run

    check_target(format, path, overwrite)
    if format == "mjcf-keyframes" and isinstance(result, TrackResult):
        raise InputError(path, "mjcf-keyframes refers to the run's scene/assets: save the run first "
                               "(TrackResult.save) and export the run directory")
    with opened_run(result) as run:
        return export_run(run, format, path, overwrite=overwrite, progress=progress)


# --------------------------------------------------------------------------- replay video

def render_video(result: TrackResult | PathLike, path: PathLike, *, width: int | None = None,
                 height: int | None = None, camera: str | None = None, overlay: bool = False, fast: bool = False,
                 overwrite: bool = False, progress: bool = False):
    """Render every frame offscreen (CPU: EGL, else OSMesa) to the mp4 ``path`` at the motion's fps
    (``anchorhoi-sim replay --video``). ``width``/``height``: pixels (default the camera's, else 640x480);
    ``camera``: a scene camera name (default ``anchor_cam``; ``"free"``); ``overlay``: keypoint sites,
    contact points and anchor pairs; ``fast``: no shadows or reflections. Returns a ``VideoInfo``
    (path, frames, width, height, fps, backend)."""
    from anchorhoi_sim.outputs import check_output_file
    from anchorhoi_sim.viewer.replay import render_video as _render_video

    check_output_file(path, overwrite, (".mp4",))
    with opened_run(result) as run:
        return _render_video(run, path, width=width, height=height, camera=camera, overlay=overlay,
                             overwrite=overwrite, progress=progress, fast=fast)
