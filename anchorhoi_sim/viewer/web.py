"""Browser replay for headless machines (``anchorhoi-sim replay RUN --web``): a viser server shows the
run's human, object, floor, anchor contact pairs and keypoint rays from the camera, with a timeline
slider to scrub and a play toggle. Open ``http://HOST:PORT`` locally or through an SSH tunnel
(``ssh -L 8080:localhost:8080 server``). viser is the optional ``web`` extra.

Geometry is the scene's visual meshes (geom group 2), one mesh per human body and one for the object,
posed per frame from ``motion.npz`` by MuJoCo forward kinematics. Keypoint rays start at the camera
centre and pass through the observed 2D keypoints (the run's ``keypoints`` and ``camera`` inputs when
they can be found), ending at the depth of the matching ``kp_*`` site; without observations they
run to the model's COCO-18 sites. The browser's view starts at the scene camera (``anchor_cam``).
"""

from __future__ import annotations

import json
import threading
import time
from pathlib import Path

import mujoco
import numpy as np
from numpy.typing import NDArray

from anchorhoi_sim.errors import InputError

VISUAL_GROUP = 2
EXTRA_NOTE = "the web viewer needs viser: pip install 'anchorhoi-sim[web]'"
SKIN, OBJECT, CONTACT, RAY = (235, 150, 120), (80, 140, 230), (250, 220, 40), (40, 200, 90)


def require_viser():
    """The viser module, or a one-line InputError naming the extra to install."""
    try:
        import viser
    except ImportError:
        raise InputError("--web", EXTRA_NOTE) from None
    return viser


def body_mesh(model: mujoco.MjModel, body: int) -> tuple[NDArray[np.float64], NDArray[np.int32]] | None:
    """Vertices (body frame, m) and faces of the visual mesh geoms of ``body``, merged; None if none."""
    verts, faces, n = [], [], 0
    for g in range(model.ngeom):
        if model.geom_bodyid[g] != body or model.geom_group[g] != VISUAL_GROUP:
            continue
        if model.geom_type[g] != mujoco.mjtGeom.mjGEOM_MESH:
            continue
        mid = model.geom_dataid[g]
        a, nv = model.mesh_vertadr[mid], model.mesh_vertnum[mid]
        f0, nf = model.mesh_faceadr[mid], model.mesh_facenum[mid]
        R = np.zeros(9)
        mujoco.mju_quat2Mat(R, model.geom_quat[g])
        verts.append(model.mesh_vert[a:a + nv] @ R.reshape(3, 3).T + model.geom_pos[g])
        faces.append(model.mesh_face[f0:f0 + nf] + n)
        n += nv
    if not verts:
        return None
    return np.concatenate(verts), np.concatenate(faces).astype(np.int32)


def camera_view(model: mujoco.MjModel, data: mujoco.MjData, cam: int) -> tuple[NDArray, NDArray, float]:
    """Position (3,), OpenCV-convention orientation w,x,y,z (+z forward, +y down) and vertical fov (rad)
    of MuJoCo camera ``cam`` in ``data``."""
    R = data.cam_xmat[cam].reshape(3, 3) @ np.diag([1.0, -1.0, -1.0])
    q = np.zeros(4)
    mujoco.mju_mat2Quat(q, R.reshape(-1))
    if model.cam_sensorsize[cam][1] > 0:
        fovy = 2 * np.arctan(0.5 * model.cam_sensorsize[cam][1] / model.cam_intrinsic[cam][1])
    else:
        fovy = np.deg2rad(model.cam_fovy[cam])
    return data.cam_xpos[cam].copy(), q, float(fovy)


def _observed_keypoints(run):
    """(camera, KeypointSequence) from the run's manifest inputs, or None when they cannot be read."""
    from anchorhoi_sim.keypoints.camera import read_camera
    from anchorhoi_sim.keypoints.openpose import read_openpose_dir

    try:
        manifest = json.loads((run.path / "anchorhoi_sim.json").read_text())
        paths = [Path(manifest[k]) for k in ("keypoints", "camera")]
        kp, cam = [p if p.is_absolute() else run.path / p for p in paths]
        camera = read_camera(cam)
        seq = read_openpose_dir(kp, width=camera.width, height=camera.height)
    except (OSError, KeyError, TypeError, ValueError, InputError):
        return None
    if len(seq.xy) != run.motion.num_frames:
        return None
    return camera, seq


def claim_port(host: str, port: int) -> int:
    """``port`` if it can be bound on ``host`` (a free one for 0), else a one-line InputError."""
    import socket

    family = socket.AF_INET6 if ":" in host else socket.AF_INET
    with socket.socket(family, socket.SOCK_STREAM) as s:
        try:
            s.bind((host, port))
        except OSError as exc:
            raise InputError("--port", f"cannot listen on {host}:{port} ({exc.strerror or exc})") from None
        return int(s.getsockname()[1])


class WebReplay:
    """A viser server replaying ``run`` (a :class:`~anchorhoi_sim.run_dir.Run`); :meth:`set_frame` poses it."""

    def __init__(self, run, host: str = "127.0.0.1", port: int = 8080, camera: str | None = None) -> None:
        viser = require_viser()
        from anchorhoi_sim.viewer.replay import _anchor_points, camera_id

        self.run, self.model, self.motion = run, run.model, run.motion
        self.data = mujoco.MjData(self.model)
        self.cam = camera_id(self.model, camera)
        self.anchors = _anchor_points(run)
        self.observed = _observed_keypoints(run)
        self._setup_rays()
        port = claim_port(host, port)
        try:
            self.server = viser.ViserServer(host=host, port=port, label="anchorhoi-sim replay", verbose=False)
        except OSError as exc:
            raise InputError("--port", f"cannot serve on {host}:{port} ({exc.strerror or exc})") from None
        if self.server.get_port() != port:              # viser moves to the next free port: refuse instead
            self.server.stop()
            raise InputError("--port", f"port {port} on {host} is in use; pick another with --port")
        self.port = port
        self.host = host
        scene = self.server.scene
        scene.set_up_direction("+z")
        scene.configure_environment_map(hdri=None)            # no HDRI download: works offline
        scene.configure_default_lights(enabled=True, cast_shadow=False)
        self.server.gui.configure_theme(control_width="medium", show_share_button=False)
        scene.add_grid("/floor", width=8.0, height=8.0, plane="xy", cell_size=0.25, section_size=1.0)
        self.bodies: list[tuple[int, object]] = []
        human = set(run.human_bodies)
        for b in range(1, self.model.nbody):
            mesh = body_mesh(self.model, b)
            if mesh is None or (b not in human and b != run.object_body):
                continue
            name = self.model.body(b).name
            path = f"/object/{name}" if b == run.object_body else f"/human/{name}"
            frame = scene.add_frame(path, show_axes=False)
            scene.add_mesh_simple(f"{path}/mesh", mesh[0], mesh[1], color=OBJECT if b == run.object_body else SKIN,
                                  flat_shading=False)
            self.bodies.append((b, frame))
        self.contacts = None
        self.rays = None
        self._lines_at(0)
        gui = self.server.gui
        T = self.motion.num_frames
        rays = "observed keypoints" if self.observed is not None else "the model's keypoint sites"
        gui.add_markdown(f"**{run.path.name}**: {T} frames at {self.motion.fps:g} fps  \n"
                         f"yellow: anchor contact pairs ({len(self.anchors)}); green: rays from the camera "
                         f"through {rays}")
        self.slider = gui.add_slider("frame", min=0, max=max(T - 1, 1), step=1, initial_value=0,
                                     disabled=T < 2)
        self.play = gui.add_checkbox("play", initial_value=False)
        self.time_label = gui.add_markdown("t = 0.000 s")
        self.slider.on_update(lambda _: self.set_frame(int(self.slider.value)))
        self.server.on_client_connect(self._view_from_camera)
        self._stop = threading.Event()
        self._lock = threading.RLock()
        self._player = threading.Thread(target=self._play_loop, daemon=True)
        self._player.start()
        self.frame = -1
        self.set_frame(0)

    @property
    def url(self) -> str:
        host = "localhost" if self.host in ("0.0.0.0", "127.0.0.1", "::") else self.host
        return f"http://{host}:{self.port}"

    # ---------------------------------------------------------------- geometry per frame
    def _setup_rays(self) -> None:
        from anchorhoi_sim.keypoints.mapping import site_names

        fmt = self.observed[1].format if self.observed is not None else "COCO18"
        self.ray_sites = [mujoco.mj_name2id(self.model, mujoco.mjtObj.mjOBJ_SITE, n) for n in site_names(fmt)]

    def _ray_segments(self) -> NDArray[np.float64]:
        """(K, 2, 3) keypoint rays at the current ``self.data`` (camera centre -> keypoint depth)."""
        if self.observed is None:
            if self.cam < 0:
                return np.zeros((0, 2, 3))
            c = self.data.cam_xpos[self.cam]
            ends = [self.data.site_xpos[s] for s in self.ray_sites if s >= 0]
            return np.array([[c, e] for e in ends]).reshape(-1, 2, 3)
        camera, seq = self.observed
        t = self.frame_pending
        c = -camera.R.T @ camera.t
        Kinv = np.linalg.inv(camera.K)
        out = []
        for k, s in enumerate(self.ray_sites):
            if seq.conf[t, k] <= 0 or s < 0:
                continue
            d = camera.R.T @ (Kinv @ np.array([seq.xy[t, k, 0], seq.xy[t, k, 1], 1.0]))
            d /= np.linalg.norm(d)
            depth = max(float(np.dot(self.data.site_xpos[s] - c, d)), 0.1)
            out.append([c, c + depth * d])
        return np.array(out).reshape(-1, 2, 3)

    def _lines_at(self, t: int) -> None:
        self.frame_pending = t
        self.data.qpos[:] = self.motion.qpos[t]
        mujoco.mj_forward(self.model, self.data)
        pairs = []
        for b, ph, po, obj in self.anchors:
            pairs.append([self.data.xpos[b] + self.data.xmat[b].reshape(3, 3) @ ph,
                          self.data.xpos[obj] + self.data.xmat[obj].reshape(3, 3) @ po])
        scene = self.server.scene if hasattr(self, "server") else None
        if scene is None:
            return
        for attr, segs, color, width in (("contacts", np.array(pairs).reshape(-1, 2, 3), CONTACT, 0.006),
                                         ("rays", self._ray_segments(), RAY, 0.002)):
            handle = getattr(self, attr)
            if len(segs) == 0:
                continue
            if handle is None:
                colors = np.tile(np.array(color, np.uint8), (len(segs), 2, 1))
                setattr(self, attr, scene.add_line_segments(f"/{attr}", segs, colors, thickness=width))
            else:
                handle.points = segs

    def set_frame(self, t: int) -> None:
        """Pose everything at frame ``t`` (clamped) and move the slider there."""
        t = int(np.clip(t, 0, self.motion.num_frames - 1))
        with self._lock:
            if t == self.frame:
                return
            with self.server.atomic():
                self._lines_at(t)
                for b, frame in self.bodies:
                    frame.position = self.data.xpos[b].copy()
                    frame.wxyz = self.data.xquat[b].copy()
                self.time_label.content = f"t = {t / self.motion.fps:.3f} s"
            self.frame = t
        if int(self.slider.value) != t:
            self.slider.value = t

    def _view_from_camera(self, client) -> None:
        if self.cam < 0:
            return
        data = mujoco.MjData(self.model)
        data.qpos[:] = self.motion.qpos[0]
        mujoco.mj_forward(self.model, data)
        pos, q, fovy = camera_view(self.model, data, self.cam)
        pelvis = data.xpos[mujoco.mj_name2id(self.model, mujoco.mjtObj.mjOBJ_BODY, "pelvis")]
        forward = data.cam_xmat[self.cam].reshape(3, 3) @ np.array([0.0, 0.0, -1.0])
        with client.atomic():
            client.camera.fov = fovy
            client.camera.up_direction = (0.0, 0.0, 1.0)
            client.camera.position = pos
            client.camera.look_at = pos + forward * max(float(np.dot(pelvis - pos, forward)), 0.5)
            client.camera.wxyz = q

    def _play_loop(self) -> None:
        period = 1.0 / self.motion.fps
        while not self._stop.is_set():
            if self.play.value and self.motion.num_frames > 1:
                self.set_frame((self.frame + 1) % self.motion.num_frames)
            time.sleep(period)

    def close(self) -> None:
        self._stop.set()
        self._player.join(timeout=2)
        self.server.stop()


def serve(run, host: str = "127.0.0.1", port: int = 8080, camera: str | None = None) -> None:
    """Serve ``run`` until interrupted (Ctrl-C), printing the address to open."""
    replay = WebReplay(run, host=host, port=port, camera=camera)
    print(f"serving the replay of {run.path} at {replay.url} (Ctrl-C to stop; "
          f"over SSH: ssh -L {replay.port}:localhost:{replay.port} HOST)", flush=True)
    try:
        while True:
            time.sleep(1.0)
    except KeyboardInterrupt:
        pass
    finally:
        replay.close()
