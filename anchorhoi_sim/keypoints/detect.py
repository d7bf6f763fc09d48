"""Anchor keypoints from a video: MediaPipe Pose (its legacy solution) -> OpenPose JSON.

``detect_video(VIDEO, OUT)`` reads the frames with OpenCV, finds one person per frame with MediaPipe
Pose (the models ship inside the ``mediapipe`` wheel: nothing is downloaded), maps the landmarks to
OpenPose COCO-18 or BODY_25 (:mod:`~anchorhoi_sim.keypoints.landmarks`), optionally adds 21-point hands
(MediaPipe Hands, each hand given to the side whose pose wrist it is nearest), and writes OpenPose's
layout: ``OUT/<video stem>_<frame:012d>_keypoints.json`` per frame, which ``track`` reads unchanged,
plus ``OUT/anchorhoi_sim.json`` naming the detector (``track`` takes the detector's site offsets from it).

One consistent person: MediaPipe's legacy Pose tracks a single person from frame to frame; a detection
that jumps more than one body size per frame from the last accepted one (another person, a false
detection) is not taken (the frame keeps zero confidence), like the OpenPose reader's gate. Frames with
nobody are written as ``"people": []``. A video that cannot be opened, holds no frame or shows nobody on
any frame is an :class:`~anchorhoi_sim.errors.InputError` and nothing is written.
"""

from __future__ import annotations

import json
import os
import time
import warnings
from dataclasses import dataclass, field
from os import PathLike
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from anchorhoi_sim.errors import InputError
from anchorhoi_sim.keypoints.landmarks import MEDIAPIPE_POSE, hand_to_openpose, to_openpose, to_pixels
from anchorhoi_sim.keypoints.mapping import FORMATS, keypoint_names
from anchorhoi_sim.keypoints.openpose import SUFFIX

__all__ = ["DETECTOR", "EXTRA", "Detection", "detect_video", "load_mediapipe", "frame_json", "keypoints_detector",
           "keypoints_metadata", "torso_twist"]

#: The detector's name in the keypoints directory's metadata (and in ``data/detector_sites.json``).
DETECTOR = "mediapipe_pose"
#: The optional dependency group that installs the detector.
EXTRA = "video"
#: MediaPipe Pose model complexity (0 lite, 1 full, 2 heavy): full is the one the site offsets were fitted with.
MODEL_COMPLEXITY = 1
#: Smallest body scale (pixels) of the one-person gate.
MIN_BODY_SCALE = 20.0


@dataclass
class Detection:
    """What :func:`detect_video` found and wrote.

    ``xy`` ``(T, K, 2)`` pixels, ``conf`` ``(T, K)``; ``hands`` ``(T, 2, 21, 3)`` (left, right; ``u, v, c``)
    or ``None``; ``seconds``: detection time alone (reading and writing excluded), wall clock;
    ``cpu_seconds``: the process's CPU time over the same calls (all its threads).
    """

    out: Path
    format: str
    xy: NDArray[np.float64]
    conf: NDArray[np.float64]
    hands: NDArray[np.float64] | None
    width: int
    height: int
    fps: float
    seconds: float
    rejected: int = 0
    warnings: list[str] = field(default_factory=list)
    cpu_seconds: float = 0.0
    #: ``(T,)`` degrees, the shoulder line's yaw about the hip line in the detector's 3D landmarks (NaN: none).
    twist: NDArray[np.float64] | None = None

    @property
    def frames(self) -> int:
        return len(self.conf)

    @property
    def found(self) -> NDArray[np.bool_]:
        """``(T,)`` frames with a person."""
        return (self.conf > 0).any(axis=1)


def load_mediapipe():
    """The ``mediapipe`` module, or an :class:`InputError` naming the extra that installs it."""
    os.environ.setdefault("GLOG_minloglevel", "2")     # MediaPipe's C++ start-up chatter on stderr
    try:
        import mediapipe
        mediapipe.solutions.pose  # noqa: B018 - the legacy solution must be there (wheels after 0.10.21 lack it)
    except (ImportError, AttributeError) as exc:
        raise InputError("mediapipe", f"the video detector needs MediaPipe's Pose solution: pip install "
                         f"'anchorhoi-sim[{EXTRA}]' ({exc.__class__.__name__}: {exc})") from None
    return mediapipe


def frame_json(xy: NDArray[np.float64], conf: NDArray[np.float64],
               hands: NDArray[np.float64] | None = None) -> dict[str, Any]:
    """One frame in OpenPose's JSON layout (``version`` 1.3, ``people``: [] when nobody was found).

    ``xy`` ``(K, 2)``, ``conf`` ``(K,)``; ``hands`` ``(2, 21, 3)`` (left, right) or ``None``
    (empty hand arrays, as OpenPose writes without ``--hand``)."""
    if not (conf > 0).any():
        return {"version": 1.3, "people": []}
    pose: list[float] = []
    for (x, y), c in zip(xy.tolist(), conf.tolist()):
        pose.extend((x, y, c) if c > 0 else (0.0, 0.0, 0.0))
    left = right = []
    if hands is not None:
        left, right = (h.reshape(-1).tolist() for h in hands)
    return {"version": 1.3, "people": [{
        "person_id": [-1], "pose_keypoints_2d": pose, "face_keypoints_2d": [],
        "hand_left_keypoints_2d": left, "hand_right_keypoints_2d": right,
        "pose_keypoints_3d": [], "face_keypoints_3d": [], "hand_left_keypoints_3d": [],
        "hand_right_keypoints_3d": []}]}


def _open(path: Path):
    import cv2

    if not path.is_file():
        raise InputError(path, "video file not found")
    cap = cv2.VideoCapture(str(path))
    if not cap.isOpened():
        cap.release()
        raise InputError(path, "cannot open the video (not a video file, or a codec OpenCV lacks)")
    return cap


def _hands_for(hand_result, pose_xy: NDArray[np.float64], pose_ok: NDArray[np.bool_], width: int, height: int
               ) -> NDArray[np.float64]:
    """``(2, 21, 3)`` left, right: each detected hand goes to the side whose pose wrist is nearest (MediaPipe
    Hands' own handedness assumes a mirrored selfie image)."""
    out = np.zeros((2, 21, 3))
    if not hand_result.multi_hand_landmarks:
        return out
    wrists = {0: pose_xy[MEDIAPIPE_POSE.index("left_wrist")], 1: pose_xy[MEDIAPIPE_POSE.index("right_wrist")]}
    seen = {0: pose_ok[MEDIAPIPE_POSE.index("left_wrist")], 1: pose_ok[MEDIAPIPE_POSE.index("right_wrist")]}
    taken: dict[int, float] = {}
    for lm, handed in zip(hand_result.multi_hand_landmarks, hand_result.multi_handedness):
        pts = np.array([[p.x, p.y] for p in lm.landmark])
        score = float(handed.classification[0].score)
        wrist = to_pixels(pts[0], width, height)
        dist = {s: float(np.linalg.norm(wrist - wrists[s])) if seen[s] else np.inf for s in (0, 1)}
        side = min(dist, key=dist.get)
        if not np.isfinite(dist[side]) or dist[side] >= taken.get(side, np.inf):
            continue
        taken[side] = dist[side]
        out[side] = hand_to_openpose(pts, score, width, height)
    return out


def detect_video(video: str | PathLike[str], out: str | PathLike[str], *, fmt: str = "COCO18", hands: bool = False,
                 overwrite: bool = False, progress: bool = True) -> Detection:
    """Detect one person's keypoints on every frame of ``video`` and write them as OpenPose JSON into
    ``out`` (complete or absent; see the module docstring)."""
    from anchorhoi_sim.outputs import check_writable_target, staged_directory
    from anchorhoi_sim.progress import progress_bar

    video, out = Path(video).absolute(), Path(out).absolute()
    key = str(fmt).upper().replace("_", "").replace("-", "")
    if key not in FORMATS:
        raise InputError("--format", f"unknown keypoint format {fmt!r}; expected coco18 or body25")
    check_writable_target(out, overwrite)
    mp = load_mediapipe()
    import cv2

    cap = _open(video)
    width, height = int(cap.get(cv2.CAP_PROP_FRAME_WIDTH)), int(cap.get(cv2.CAP_PROP_FRAME_HEIGHT))
    fps = float(cap.get(cv2.CAP_PROP_FPS) or 0.0)
    total = int(cap.get(cv2.CAP_PROP_FRAME_COUNT) or 0)
    pose = mp.solutions.pose.Pose(static_image_mode=False, model_complexity=MODEL_COMPLEXITY,
                                  smooth_landmarks=True, enable_segmentation=False)
    hand_model = mp.solutions.hands.Hands(static_image_mode=False, max_num_hands=2, model_complexity=1) if hands else None
    n_kp = len(keypoint_names(key))
    xys, confs, hand_rows, twists = [], [], [], []
    rejected, seconds, cpu = 0, 0.0, 0.0
    last: tuple[NDArray[np.float64], NDArray[np.float64], int] | None = None
    bar = progress_bar(total=total or None, desc=f"keypoints ({video.name})", unit="frame", enabled=progress)
    try:
        while True:
            ok, frame = cap.read()
            if not ok or frame is None:
                break
            if frame.shape[1] != width or frame.shape[0] != height:
                height, width = frame.shape[:2]
            rgb = cv2.cvtColor(frame, cv2.COLOR_BGR2RGB)
            rgb.flags.writeable = False
            t0, c0 = time.perf_counter(), time.process_time()
            with warnings.catch_warnings():             # protobuf's deprecation notice, once per call
                warnings.simplefilter("ignore", UserWarning)
                res = pose.process(rgb)
            xy, conf = np.zeros((n_kp, 2)), np.zeros(n_kp)
            hand = np.zeros((2, 21, 3))
            twist = float("nan")
            if res.pose_landmarks is not None:
                lm = np.array([[p.x, p.y, p.visibility] for p in res.pose_landmarks.landmark])
                xy, conf = to_openpose(lm, width, height, key)
                t = len(confs)
                if last is not None and (conf > 0).any():
                    lxy, lc, lt = last
                    both = (conf > 0) & (lc > 0)
                    if both.any():
                        scale = max(float(np.ptp(lxy[lc > 0], axis=0).max()), MIN_BODY_SCALE)
                        dist = float(np.linalg.norm(xy[both] - lxy[both], axis=1).mean())
                        if dist > scale * (t - lt):
                            rejected += 1
                            conf = np.zeros_like(conf)
                if (conf > 0).any():
                    last = (xy, conf, t)
                    if res.pose_world_landmarks is not None:
                        twist = torso_twist(np.array([[p.x, p.y, p.z] for p in res.pose_world_landmarks.landmark]))
                    if hand_model is not None:
                        pix = to_pixels(lm[:, :2], width, height)
                        with warnings.catch_warnings():
                            warnings.simplefilter("ignore", UserWarning)
                            found_hands = hand_model.process(rgb)
                        hand = _hands_for(found_hands, pix, lm[:, 2] > 0.2, width, height)
            seconds += time.perf_counter() - t0
            cpu += time.process_time() - c0
            xys.append(np.where(conf[:, None] > 0, xy, 0.0))
            confs.append(conf)
            hand_rows.append(hand)
            twists.append(twist)
            bar.update(1)
    finally:
        bar.close()
        cap.release()
        pose.close()
        if hand_model is not None:
            hand_model.close()
    if not confs:
        raise InputError(video, "the video holds no frame OpenCV can decode")
    conf_a, xy_a = np.array(confs), np.array(xys)
    found = (conf_a > 0).any(axis=1)
    if not found.any():
        raise InputError(video, f"no person found on any of its {len(confs)} frames")
    hands_a = np.array(hand_rows) if hands else None
    notes = []
    if rejected:
        notes.append(f"{rejected} detection(s) jumped more than a body size from the tracked person "
                        f"and were not taken")
    if not found.all():
        notes.append(f"no person on {int((~found).sum())} of {len(found)} frames (zero confidence there)")
    manifest = {"detector": DETECTOR, "detector_version": str(getattr(mp, "__version__", "")),
                "model_complexity": MODEL_COMPLEXITY, "format": key, "hands": bool(hands),
                "video": str(video), "width": width, "height": height, "fps": fps, "frames": len(confs),
                "frames_with_person": int(found.sum()),
                "torso_twist_deg": [None if not np.isfinite(v) else round(float(v), 1) for v in twists]}
    with staged_directory(out, kind="keypoints", overwrite=overwrite, manifest=manifest) as stage:
        for t in range(len(confs)):
            text = json.dumps(frame_json(xy_a[t], conf_a[t], None if hands_a is None else hands_a[t]),
                              allow_nan=False)
            (stage / f"{video.stem}_{t:012d}{SUFFIX}").write_text(text, encoding="utf-8")
    return Detection(out, key, xy_a, conf_a, hands_a, width, height, fps, seconds, rejected, notes, cpu,
                     np.array(twists, float))


def torso_twist(world: NDArray[np.float64]) -> float:
    """Degrees in (-180, 180]: the yaw of the shoulder line about the hip line (right to left, about MediaPipe's
    vertical ``y`` axis) in MediaPipe's ``(33, 3)`` metric world landmarks."""
    w = np.asarray(world, float)
    sh = w[MEDIAPIPE_POSE.index("left_shoulder")] - w[MEDIAPIPE_POSE.index("right_shoulder")]
    hp = w[MEDIAPIPE_POSE.index("left_hip")] - w[MEDIAPIPE_POSE.index("right_hip")]
    d = np.degrees(np.arctan2(sh[2], sh[0]) - np.arctan2(hp[2], hp[0]))
    return float((d + 180.0) % 360.0 - 180.0)


def keypoints_metadata(keypoints: str | PathLike[str]) -> dict[str, Any] | None:
    """A keypoints directory's ``anchorhoi_sim.json`` (``None``: no metadata, e.g. OpenPose's own output)."""
    from anchorhoi_sim.outputs import MANIFEST_NAME

    root = Path(keypoints)
    meta = (root if root.is_dir() else root.parent) / MANIFEST_NAME
    if not meta.is_file():
        return None
    try:
        info = json.loads(meta.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise InputError(meta, f"keypoints metadata is not valid JSON ({exc.__class__.__name__})") from None
    if not isinstance(info, dict):
        raise InputError(meta, "keypoints metadata is not a JSON object")
    return info


def keypoints_detector(keypoints: str | PathLike[str]) -> str | None:
    """The detector a keypoints directory names in its ``anchorhoi_sim.json`` (``None``: no metadata,
    e.g. OpenPose's own output)."""
    info = keypoints_metadata(keypoints)
    det = None if info is None else info.get("detector")
    return None if det is None else str(det)
