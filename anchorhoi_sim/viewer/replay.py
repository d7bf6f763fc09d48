"""Replay a run: the interactive MuJoCo viewer, or an offscreen video (CPU, EGL / OSMesa).

Interactive (needs a display): ``mujoco.viewer.launch_passive`` plays the motion at its fps;
space toggles play/pause, left/right arrows step one frame back/forward (pausing), Home rewinds.

Offscreen: ``mujoco.Renderer`` renders each frame from a scene camera (``anchor_cam`` by default)
and :class:`~anchorhoi_sim.viewer.video_writer.Mp4Writer` writes it as H.264 (imageio-ffmpeg's ffmpeg;
OpenCV's mp4v with a warning when that is missing). With ``overlay`` the keypoint sites (``kp_*``, site
group 4) are shown, MuJoCo's contact points are drawn, the
anchor contact pairs of ``RUN/contacts.json`` are added as scene geoms (green = human point,
blue = object point, joined by a line), and a caption (frame, time) is drawn with cv2. The video
is written to a temporary ``.mp4`` beside the target and renamed when complete.
"""

from __future__ import annotations

import contextlib
import os
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from numpy.typing import NDArray
from anchorhoi_sim.progress import progress_bar

import mujoco

from anchorhoi_sim._compat import choose_gl_backend
from anchorhoi_sim.errors import InputError
from anchorhoi_sim.outputs import check_output_file, staged_file

#: ``kind`` recorded for videos (:mod:`anchorhoi_sim.outputs`).
VIDEO_KIND = "video"
from anchorhoi_sim.run_dir import file_mode
from anchorhoi_sim.viewer.video_writer import Mp4Writer

DEFAULT_CAMERA = "anchor_cam"
FREE_CAMERA = "free"
DEFAULT_SIZE = (640, 480)
KEY_SPACE, KEY_RIGHT, KEY_LEFT, KEY_HOME = 32, 262, 263, 268
KEYPOINT_GROUP = 4


@dataclass(frozen=True)
class VideoInfo:
    path: Path
    frames: int
    width: int
    height: int
    fps: float
    backend: str
    codec: str = "h264"


def has_display() -> bool:
    """True when an interactive window can be opened (X11/Wayland on Linux; always elsewhere)."""
    if sys.platform.startswith("linux"):
        return bool(os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY"))
    return True


def camera_id(model: mujoco.MjModel, name: str | None) -> int:
    """Camera id for ``name`` (default ``anchor_cam``); -1 = MuJoCo's free camera (``"free"``, or no
    ``anchor_cam`` in the scene)."""
    if name is None:
        return mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_CAMERA, DEFAULT_CAMERA)
    if name == FREE_CAMERA:
        return -1
    cid = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_CAMERA, name)
    if cid < 0:
        known = [model.camera(i).name for i in range(model.ncam)]
        raise InputError("--camera", f"the scene has no camera {name!r} (cameras: {', '.join(known + [FREE_CAMERA])})")
    return cid


def video_size(model: mujoco.MjModel, cam: int, width: int | None, height: int | None) -> tuple[int, int]:
    """Frame size: explicit, else the camera's calibrated resolution (if any, capped to the offscreen
    buffer), else 640x480; must fit the scene's offscreen buffer."""
    if width is None and height is None and cam >= 0 and model.cam_resolution[cam][0] > 0:
        w, h = (int(v) for v in model.cam_resolution[cam])
        s = min(1.0, model.vis.global_.offwidth / w, model.vis.global_.offheight / h, 1280 / w)
        width, height = int(round(w * s)) // 2 * 2, int(round(h * s)) // 2 * 2
    width = width or DEFAULT_SIZE[0]
    height = height or DEFAULT_SIZE[1]
    if width < 16 or height < 16:
        raise InputError("--width/--height", f"frame size {width}x{height} is too small (at least 16x16)")
    ow, oh = model.vis.global_.offwidth, model.vis.global_.offheight
    if width > ow or height > oh:
        raise InputError("--width/--height", f"{width}x{height} exceeds the scene's offscreen buffer {ow}x{oh}")
    return int(width), int(height)


@contextlib.contextmanager
def _gl_backend(name: str | None):
    """Temporarily make ``mujoco.Renderer`` use the GL backend ``name`` (None = as imported)."""
    if name is None:
        yield
        return
    from mujoco.rendering.classic import gl_context

    module = __import__(f"mujoco.{name}", fromlist=["GLContext"])
    saved = getattr(gl_context, "GLContext", None)
    gl_context.GLContext = module.GLContext
    try:
        yield
    finally:
        gl_context.GLContext = saved


def make_renderer(model: mujoco.MjModel, width: int, height: int) -> tuple[mujoco.Renderer, str]:
    """An offscreen ``mujoco.Renderer``: the backend ``MUJOCO_GL`` names, else the one ``mujoco`` was
    imported with, else EGL, else OSMesa.

    This is where rendering begins, so a headless machine's backend is chosen here
    (:func:`~anchorhoi_sim._compat.choose_gl_backend`), before the first GL context: importing the
    package or ``mujoco`` earlier does not need to have set ``MUJOCO_GL``."""
    choose_gl_backend()
    errors = []
    current = os.environ.get("MUJOCO_GL", "") or "default"
    wanted = current.lower() if current.lower() in ("egl", "osmesa") else None
    for backend in dict.fromkeys((wanted, None, "egl", "osmesa")):
        try:
            with _gl_backend(backend):
                return mujoco.Renderer(model, height=height, width=width), backend or current
        except Exception as exc:  # noqa: BLE001 - every backend failure is reported together below
            errors.append(f"{backend or current}: {exc.__class__.__name__}")
    raise InputError("offscreen rendering", "no OpenGL backend works (" + "; ".join(errors) +
                     "); install EGL (libegl1) or OSMesa (libosmesa6)")


def _anchor_points(run) -> list[tuple[int, NDArray, NDArray, int]]:
    """(human body id, human point in body frame, object point in object frame, object body id)."""
    if run.contacts_file is None:
        return []
    from anchorhoi_sim.contacts import read_contacts

    cs = read_contacts(run.contacts_file)
    obj = run.object_body
    out = []
    for p in cs.pairs:
        b = mujoco.mj_name2id(run.model, mujoco.mjtObj.mjOBJ_BODY, p.body)
        if b < 0:
            continue
        out.append((b, p.human_point, p.object_point, obj))
    return out


def _add_marker(scene: mujoco.MjvScene, pos: NDArray, rgba: list[float], size: float) -> None:
    if scene.ngeom >= scene.maxgeom:
        return
    mujoco.mjv_initGeom(scene.geoms[scene.ngeom], mujoco.mjtGeom.mjGEOM_SPHERE, np.array([size, 0, 0]),
                        np.asarray(pos, float), np.eye(3).reshape(-1), np.asarray(rgba, np.float32))
    scene.ngeom += 1


def _add_line(scene: mujoco.MjvScene, a: NDArray, b: NDArray, rgba: list[float]) -> None:
    if scene.ngeom >= scene.maxgeom or np.linalg.norm(b - a) < 1e-6:
        return
    g = scene.geoms[scene.ngeom]
    mujoco.mjv_initGeom(g, mujoco.mjtGeom.mjGEOM_LINE, np.zeros(3), np.zeros(3), np.eye(3).reshape(-1),
                        np.asarray(rgba, np.float32))
    mujoco.mjv_connector(g, mujoco.mjtGeom.mjGEOM_LINE, 2.0, np.asarray(a, float), np.asarray(b, float))
    scene.ngeom += 1


def overlay_option(overlay: bool) -> mujoco.MjvOption:
    opt = mujoco.MjvOption()
    if overlay:
        opt.sitegroup[KEYPOINT_GROUP] = 1
        opt.flags[mujoco.mjtVisFlag.mjVIS_CONTACTPOINT] = 1
    return opt


def _render_frame(renderer, model, data, motion, t: int, cam: int, free, opt, anchors, fast: bool, overlay: bool,
                  h: int) -> np.ndarray:
    """Frame ``t`` of the motion as an RGB image ``(h, w, 3)``."""
    import cv2

    data.qpos[:] = motion.qpos[t]
    mujoco.mj_forward(model, data)
    renderer.update_scene(data, camera=cam if cam >= 0 else free, scene_option=opt)
    if fast:
        renderer.scene.flags[mujoco.mjtRndFlag.mjRND_SHADOW] = 0
        renderer.scene.flags[mujoco.mjtRndFlag.mjRND_REFLECTION] = 0
    for b, ph, po, obj in anchors:
        a = data.xpos[b] + data.xmat[b].reshape(3, 3) @ ph
        o = data.xpos[obj] + data.xmat[obj].reshape(3, 3) @ po
        _add_marker(renderer.scene, a, [0.1, 0.9, 0.2, 1.0], 0.008)
        _add_marker(renderer.scene, o, [0.2, 0.4, 1.0, 1.0], 0.008)
        _add_line(renderer.scene, a, o, [1.0, 1.0, 0.2, 1.0])
    frame = np.ascontiguousarray(renderer.render())
    if overlay:
        scale = max(0.35, h / 960.0)
        cv2.putText(frame, f"frame {t}  t={t / motion.fps:.2f}s", (8, int(8 + 24 * scale)),
                    cv2.FONT_HERSHEY_SIMPLEX, scale, (255, 255, 255), max(1, int(round(2 * scale))), cv2.LINE_AA)
    return frame


def render_video(run, out: str | os.PathLike[str], *, width: int | None = None, height: int | None = None,
                 camera: str | None = None, overlay: bool = False, overwrite: bool = True,
                 progress: bool = False, fast: bool = False) -> VideoInfo:
    """Render every frame of ``run`` (an :class:`~anchorhoi_sim.run_dir.Run`) to an mp4 at the motion's fps.

    ``fast`` turns off shadows and floor reflections, which cost most of a software (CPU) render:
    about 2.5x faster at 1280x720 and 4x at 640x360 with Mesa llvmpipe.
    """
    out = check_output_file(out, overwrite, (".mp4",), kind=VIDEO_KIND)
    model, motion = run.model, run.motion
    cam = camera_id(model, camera)
    w, h = video_size(model, cam, width, height)
    renderer, backend = make_renderer(model, w, h)
    data = mujoco.MjData(model)
    opt = overlay_option(overlay)
    anchors = _anchor_points(run) if overlay else []
    free = mujoco.MjvCamera()
    if cam < 0:
        mujoco.mjv_defaultFreeCamera(model, free)
    try:
        with staged_file(out, VIDEO_KIND, overwrite) as tmp:
            try:
                writer = Mp4Writer(tmp, w, h, float(motion.fps))
            except OSError as exc:
                raise InputError(out, str(exc)) from None
            try:
                for t in progress_bar(range(motion.num_frames), desc="rendering", unit="frame", enabled=progress):
                    writer.write(_render_frame(renderer, model, data, motion, t, cam, free, opt, anchors, fast,
                                               overlay, h))
            finally:
                writer.close()
            os.chmod(tmp, file_mode())
    finally:
        renderer.close()
    return VideoInfo(out, motion.num_frames, w, h, float(motion.fps), backend, writer.codec)


class _Player:
    """Playback state driven by the viewer's key callback."""

    def __init__(self, num_frames: int) -> None:
        self.num_frames = num_frames
        self.frame = 0
        self.playing = True
        self.dirty = True

    def key(self, keycode: int) -> None:
        if keycode == KEY_SPACE:
            self.playing = not self.playing
        elif keycode in (KEY_RIGHT, KEY_LEFT):
            self.playing = False
            step = 1 if keycode == KEY_RIGHT else -1
            self.frame = (self.frame + step) % self.num_frames
        elif keycode == KEY_HOME:
            self.frame = 0
        self.dirty = True


def launch_viewer(run, camera: str | None = None, overlay: bool = False) -> None:
    """Open the passive viewer and play ``run`` until the window is closed (needs a display)."""
    import mujoco.viewer

    if not has_display():
        raise InputError("$DISPLAY", "no display for the interactive viewer; pass --video OUT.mp4 to render offscreen")
    model, motion = run.model, run.motion
    cam = camera_id(model, camera)
    data = mujoco.MjData(model)
    player = _Player(motion.num_frames)
    period = 1.0 / motion.fps
    with mujoco.viewer.launch_passive(model, data, key_callback=player.key) as viewer:
        if cam >= 0:
            viewer.cam.type = mujoco.mjtCamera.mjCAMERA_FIXED
            viewer.cam.fixedcamid = cam
        if overlay:
            viewer.opt.sitegroup[KEYPOINT_GROUP] = 1
            viewer.opt.flags[mujoco.mjtVisFlag.mjVIS_CONTACTPOINT] = 1
        last = time.perf_counter()
        while viewer.is_running():
            now = time.perf_counter()
            if player.playing and now - last >= period:
                player.frame = (player.frame + 1) % motion.num_frames
                player.dirty = True
                last = now
            if player.dirty:
                with viewer.lock():
                    data.qpos[:] = motion.qpos[player.frame]
                    mujoco.mj_forward(model, data)
                player.dirty = False
            viewer.sync()
            time.sleep(min(period, 0.01))
