"""Read and write OpenPose 2D keypoint JSON (one ``<stem>_keypoints.json`` per frame).

Reading policy (tested in ``tests/test_openpose.py``):

* **Fatal** -> :class:`~anchorhoi_sim.errors.InputError` naming the path or the offending file,
  one line: the path is missing; a directory holds no ``*_keypoints.json``; a file cannot be read,
  is not UTF-8 or is not valid JSON (e.g. truncated); a file is valid JSON but not an OpenPose
  keypoint file at all (top level is not an object with a ``"people"`` list); keypoint counts
  differ between people/frames (18 vs 25); ``fmt=`` disagrees with the data; no frame holds any
  usable person and ``fmt=`` was not given (the format cannot be detected).
* **Degraded** -> zero confidence plus one warning line per frame (never a crash): a frame with
  nobody; a person entry that is not an object, lacks ``pose_keypoints_2d`` or whose value count is
  not ``3 * 18`` or ``3 * 25`` (the entry is ignored); keypoint values that are not numbers, NaN or
  infinite; negative confidences; points outside the image (``-0.5 <= x <= width - 0.5``, same for
  ``y``, when ``width``/``height`` are given, else ``|x|, |y| <= 65536``). Confidences above 1 are
  clipped to 1 (with a warning). Several people in a frame give a warning naming the pick.

Person selection (``person=None``): in the first frame that has a usable person, pick the one with
the largest summed confidence (ties: larger confident-keypoint bounding box, then lower index).
In each later frame pick the person closest to the *reference pose*, where the distance is the
confidence-weighted mean keypoint distance ``sum(c_ref c_q |x_q - x_ref|) / sum(c_ref c_q)`` over
keypoints both have (falling back to the distance between confidence-weighted centroids when they
share none). The reference pose holds, per keypoint, the last position seen on the tracked person,
so frames with nobody or occlusions do not reset the track. Gate: the closest person is accepted
only if that distance is at most ``body_scale * gap`` pixels, where ``body_scale`` is the larger
side of the reference pose's bounding box (at least 20 px) and ``gap`` the number of frames since
the last accepted one (1 for consecutive frames) -- i.e. nobody moves more than one body size per
frame. Otherwise the tracked person counts as absent in that frame (zero confidence, a warning), so
a lone bystander or false detection cannot take over the track. ``person=i`` instead takes
``people[i]`` of every file (frames without it get zero confidence and a warning).

Frame numbers: the frame of a file is the last number in its name before ``_keypoints.json``
(OpenPose writes ``<video>_000000000012_keypoints.json``), counted from the smallest one; numbers
with no file (gaps) are dropped frames (zero confidence, one warning line). Two files with the same
number, or numbers spanning more than ``MAX_FRAMES`` frames, are fatal. When some file names carry no
number the files are taken in natural order, one frame each.

Missing keypoints have ``conf = 0`` and ``xy = 0`` (OpenPose's own convention).
"""

from __future__ import annotations

import json
import math
import re
from dataclasses import dataclass, field
from os import PathLike
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from anchorhoi_sim.errors import InputError
from anchorhoi_sim.keypoints.mapping import FORMATS, format_for_count, keypoint_names

__all__ = ["KeypointSequence", "read_openpose_dir", "write_openpose_dir", "SUFFIX"]

#: File-name suffix of OpenPose per-frame files.
SUFFIX = "_keypoints.json"
#: Coordinate bound (pixels) when the image size is unknown.
UNKNOWN_SIZE_BOUND = 65536.0
#: Smallest body scale (pixels) used for the tracking gate.
MIN_BODY_SCALE = 20.0


@dataclass(eq=False)
class KeypointSequence:
    """A tracked person's 2D keypoints over ``T`` frames.

    Attributes:
        format: ``"COCO18"`` or ``"BODY25"``.
        names: ``(K,)`` keypoint names in OpenPose order (``openpose_sites.json`` ``formats``).
        xy: ``(T, K, 2)`` float64 pixels (OpenCV: origin at the centre of the top-left pixel);
            0 where unknown.
        conf: ``(T, K)`` float64 confidences in ``[0, 1]``; 0 = missing.
        frame_names: ``(T,)`` per-frame file stems (file name without ``_keypoints.json``).
        warnings: one line each about degraded input (empty frames, bad values, several people).
        first_number: the frame number in the file names of frame 0 (object masks count from it).
    """

    format: str
    names: tuple[str, ...]
    xy: NDArray[np.float64]
    conf: NDArray[np.float64]
    frame_names: tuple[str, ...]
    warnings: list[str] = field(default_factory=list)
    first_number: int = 0          # the frame number (in the file names) of frame 0

    def __post_init__(self) -> None:
        self.names = tuple(self.names)
        self.frame_names = tuple(self.frame_names)
        self.xy = np.asarray(self.xy, dtype=np.float64)
        self.conf = np.asarray(self.conf, dtype=np.float64)
        T, K = len(self.frame_names), len(self.names)
        if self.xy.shape != (T, K, 2) or self.conf.shape != (T, K):
            raise ValueError(
                f"xy must be (T, K, 2) = ({T}, {K}, 2) and conf (T, K), got {self.xy.shape}, {self.conf.shape}"
            )

    @property
    def num_frames(self) -> int:
        return len(self.frame_names)

    @property
    def num_keypoints(self) -> int:
        return len(self.names)

    @property
    def valid(self) -> NDArray[np.bool_]:
        """``(T, K)`` mask of keypoints with ``conf > 0``."""
        return self.conf > 0


# -- helpers --------------------------------------------------------------------------------------
def _natural_key(name: str) -> list[Any]:
    parts = re.split(r"(\d+)", name)
    return [int(p) if i % 2 else p.lower() for i, p in enumerate(parts)]


def _stem(path: Path) -> str:
    n = path.name
    if n.endswith(SUFFIX):
        return n[: -len(SUFFIX)]
    return path.stem


def _load_json(path: Path) -> Any:
    from anchorhoi_sim.errors import MAX_JSON_BYTES, parse_json_text, read_bytes_file

    raw = read_bytes_file(path, "keypoint", MAX_JSON_BYTES)
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError:
        raise InputError(path, "keypoint file is not UTF-8 text (not an OpenPose JSON file)") from None
    return parse_json_text(text, path, "keypoint")


def _as_float(v: Any) -> float:
    """A JSON number as float; ``nan`` for anything else (strings, bools, lists, None, overflow)."""
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        return math.nan
    try:
        return float(v)
    except OverflowError:
        return math.nan


@dataclass
class _Person:
    xy: NDArray[np.float64]  # (K, 2)
    conf: NDArray[np.float64]  # (K,)
    problems: list[str]  # keypoint-level problems (reported only for the tracked person)

    @property
    def score(self) -> float:
        return float(self.conf.sum())

    @property
    def bbox_area(self) -> float:
        ok = self.conf > 0
        if not ok.any():
            return 0.0
        ext = self.xy[ok].max(0) - self.xy[ok].min(0)
        return float(ext[0] * ext[1])


def _parse_person(entry: Any, width: int | None, height: int | None) -> tuple[_Person | None, str]:
    """Parse one ``people[i]`` entry; ``(None, reason)`` if the entry is unusable."""
    if not isinstance(entry, dict):
        return None, f"is a {type(entry).__name__}, not an object"
    if "pose_keypoints_2d" not in entry:
        return None, "has no pose_keypoints_2d"
    pose = entry["pose_keypoints_2d"]
    if not isinstance(pose, list):
        return None, f"pose_keypoints_2d is a {type(pose).__name__}, not a list"
    n = len(pose)
    if n % 3 or format_for_count(n // 3) is None:
        return None, f"pose_keypoints_2d has {n} values, expected 54 (COCO18) or 75 (BODY25)"
    vals = np.array([_as_float(v) for v in pose], dtype=np.float64).reshape(-1, 3)
    xy, c = vals[:, :2].copy(), vals[:, 2].copy()
    problems: list[str] = []
    bad = ~np.isfinite(vals).all(1)
    if bad.any():
        problems.append(f"{int(bad.sum())} keypoint(s) with non-numeric, NaN or infinite values set to zero confidence")
    neg = ~bad & (c < 0)
    if neg.any():
        problems.append(f"{int(neg.sum())} negative confidence(s) set to zero")
    over = ~bad & (c > 1)
    if over.any():
        problems.append(f"{int(over.sum())} confidence(s) above 1 clipped to 1")
        c[over] = 1.0
    ok = ~bad & ~neg & (c > 0)
    if width is not None and height is not None:
        inside = (xy[:, 0] >= -0.5) & (xy[:, 0] <= width - 0.5) & (xy[:, 1] >= -0.5) & (xy[:, 1] <= height - 0.5)
        where = f"outside the {width}x{height} image"
    else:
        inside = (np.abs(xy) <= UNKNOWN_SIZE_BOUND).all(1)
        where = f"beyond |coordinate| <= {UNKNOWN_SIZE_BOUND:g} px"
    with np.errstate(invalid="ignore"):
        out = ok & ~inside
    if out.any():
        problems.append(f"{int(out.sum())} point(s) {where} set to zero confidence")
    ok &= inside
    conf = np.where(ok, c, 0.0)
    xy = np.where(ok[:, None], xy, 0.0)
    return _Person(xy, conf, problems), ""


def _pose_distance(p: _Person, ref_xy: NDArray[np.float64], ref_c: NDArray[np.float64]) -> float:
    w = p.conf * ref_c
    if w.sum() > 0:
        return float((w * np.linalg.norm(p.xy - ref_xy, axis=1)).sum() / w.sum())
    if p.conf.sum() > 0 and ref_c.sum() > 0:
        a = (p.conf[:, None] * p.xy).sum(0) / p.conf.sum()
        b = (ref_c[:, None] * ref_xy).sum(0) / ref_c.sum()
        return float(np.linalg.norm(a - b))
    return math.inf


def _list_files(path: Path) -> list[Path]:
    if not path.exists():
        raise InputError(path, "keypoint path does not exist")
    if path.is_file():
        return [path]
    if not path.is_dir():
        raise InputError(path, "keypoint path is neither a file nor a directory")
    entries = list(path.iterdir())
    if not entries:
        raise InputError(path, "keypoint directory is empty")
    files = [p for p in entries if p.name.endswith(SUFFIX) and p.is_file()]
    if not files:
        raise InputError(path, f"keypoint directory holds no *{SUFFIX} files")
    return sorted(files, key=lambda p: _natural_key(p.name))


#: Most frames a keypoint sequence may span (frame numbers, gaps included): 11 minutes at 30 fps.
MAX_FRAMES = 20_000


def frame_numbers(files: list[Path]) -> tuple[list[int], int, list[str], int]:
    """``(frame index per file, number of frames, notes, first frame number)``: indices from the last number in each file
    name, counted from the smallest (module docstring); natural order when a name has no number."""
    nums = []
    for f in files:
        found = re.findall(r"\d+", _stem(f))
        if not found:
            return list(range(len(files))), len(files), [], 0
        nums.append(int(found[-1]))
    first = min(nums)
    seen: dict[int, Path] = {}
    for f, n in zip(files, nums):
        if n in seen:
            raise InputError(f, f"has frame number {n}, like {seen[n].name}; one keypoint file per frame")
        seen[n] = f
    span = max(nums) - first + 1
    if span > MAX_FRAMES:
        raise InputError(files[nums.index(max(nums))], f"frame numbers span {span} frames ({first}..{max(nums)}), "
                                                       f"more than the {MAX_FRAMES} a sequence may have")
    notes = []
    if span > len(files):
        have = set(nums)
        gaps, start = [], None
        for n in range(first, max(nums) + 2):
            if n not in have and n <= max(nums):
                start = n if start is None else start
            elif start is not None:
                gaps.append((start, n - 1))
                start = None
        shown = ", ".join(f"{a}" if a == b else f"{a}..{b}" for a, b in gaps[:5]) + (", ..." if len(gaps) > 5 else "")
        notes.append(f"frame numbers {shown} have no keypoint file: {span - len(files)} dropped frame(s) "
                     "(zero confidence)")
    if first:
        notes.append(f"frame numbers start at {first}: frame 0 is {files[nums.index(first)].name}")
    return [n - first for n in nums], span, notes, first


# -- public API -----------------------------------------------------------------------------------
def read_openpose_dir(
    path: str | PathLike[str],
    *,
    width: int | None = None,
    height: int | None = None,
    fmt: str | None = None,
    person: int | None = None,
) -> KeypointSequence:
    """Read an OpenPose output directory (or one JSON file) into a :class:`KeypointSequence`.

    Args:
        path: directory of ``*_keypoints.json`` (sorted naturally by frame number) or one file.
        width, height: image size in pixels; when given, points outside the image get zero
            confidence.
        fmt: ``"COCO18"`` or ``"BODY25"`` to require a format; default: detected from the count.
        person: index into each file's ``people`` list to force; default: tracked (module doc).

    See the module docstring for what is fatal (:class:`InputError`) and what is degraded.
    """
    root = Path(path)
    if (width is None) != (height is None):
        raise InputError(root, "give both image width and height, or neither")
    for label, v in (("width", width), ("height", height)):
        if v is not None and (isinstance(v, bool) or not isinstance(v, (int, np.integer)) or v <= 0):
            raise InputError(root, f"image {label} must be a positive integer, got {v!r}")
    if fmt is not None:
        key = str(fmt).upper()
        if key not in FORMATS:
            raise InputError(root, f"unknown keypoint format {fmt!r}; expected one of {', '.join(FORMATS)}")
        fmt = key
    if person is not None and (isinstance(person, bool) or not isinstance(person, (int, np.integer)) or person < 0):
        raise InputError(root, f"person index must be a non-negative integer, got {person!r}")

    files = _list_files(root)
    warnings: list[str] = []
    frames: list[list[tuple[int, _Person]]] = []  # usable (index, person) per frame
    raw_counts: list[int] = []  # len(people) per frame
    count_seen: tuple[int, Path] | None = None
    for f in files:
        data = _load_json(f)
        if not isinstance(data, dict) or not isinstance(data.get("people"), list):
            what = type(data).__name__ if not isinstance(data, dict) else (
                "no people key" if "people" not in data else f"people is a {type(data['people']).__name__}")
            raise InputError(f, f"not an OpenPose keypoint file (expected an object with a people list; got {what})")
        people = data["people"]
        raw_counts.append(len(people))
        parsed: list[tuple[int, _Person]] = []
        for i, entry in enumerate(people):
            p, reason = _parse_person(entry, width, height)
            if p is None:
                warnings.append(f"{f.name}: person {i} ignored: {reason}")
                continue
            k = len(p.conf)
            if count_seen is None:
                count_seen = (k, f)
            elif count_seen[0] != k:
                raise InputError(
                    f, f"keypoint count differs between frames: {count_seen[1].name} has {count_seen[0]}, "
                       f"this file has {k} (mixed COCO18/BODY25)")
            parsed.append((i, p))
        frames.append(parsed)

    detected = format_for_count(count_seen[0]) if count_seen else None
    if fmt is None:
        if detected is None:
            raise InputError(root, "no frame holds a usable person; cannot detect the keypoint format")
        fmt = detected
    elif detected is not None and detected != fmt:
        raise InputError(root, f"keypoints are {detected} but {fmt} was requested")
    names = keypoint_names(fmt)
    K = len(names)
    index, T, notes, first = frame_numbers(files)
    warnings[:0] = notes
    xy = np.zeros((T, K, 2))
    conf = np.zeros((T, K))
    frame_names = [f"(no file for frame {t})" for t in range(T)]

    ref_xy = np.zeros((K, 2))
    ref_c = np.zeros(K)
    tracking = False
    last_t = 0
    for t, f, parsed, count in sorted(zip(index, files, frames, raw_counts), key=lambda x: x[0]):
        frame_names[t] = _stem(f)
        chosen: tuple[int, _Person] | None = None
        if person is not None:
            chosen = next((ip for ip in parsed if ip[0] == person), None)
            if chosen is None:
                why = "not present" if person >= count else "unusable"
                warnings.append(f"{f.name}: person {person} {why}; frame has zero confidence")
                continue
        else:
            usable = [ip for ip in parsed if ip[1].score > 0]
            if not usable:
                warnings.append(f"{f.name}: nobody detected; frame has zero confidence")
                continue
            if not tracking:
                chosen = max(usable, key=lambda ip: (ip[1].score, ip[1].bbox_area, -ip[0]))
            else:
                dist = {ip[0]: _pose_distance(ip[1], ref_xy, ref_c) for ip in usable}
                chosen = min(usable, key=lambda ip: (dist[ip[0]], -ip[1].score, ip[0]))
                seen_ref = ref_c > 0
                scale = max(float(np.ptp(ref_xy[seen_ref], axis=0).max()), MIN_BODY_SCALE)
                gate = scale * (t - last_t)
                if not dist[chosen[0]] <= gate:
                    warnings.append(
                        f"{f.name}: tracked person not found (nearest of {len(usable)} is "
                        f"{dist[chosen[0]]:.0f} px away, gate {gate:.0f} px); frame has zero confidence")
                    continue
            if len(usable) > 1:
                warnings.append(f"{f.name}: {len(usable)} people; tracking person {chosen[0]}")
        idx, p = chosen
        for prob in p.problems:
            warnings.append(f"{f.name}: person {idx}: {prob}")
        xy[t], conf[t] = p.xy, p.conf
        seen = p.conf > 0
        ref_xy[seen], ref_c[seen] = p.xy[seen], p.conf[seen]
        if seen.any():
            tracking, last_t = True, t
        if not seen.any():
            warnings.append(f"{f.name}: person {idx} has no valid keypoints; frame has zero confidence")

    return KeypointSequence(fmt, names, xy, conf, tuple(frame_names), warnings, first)


def require_keypoints(seq: KeypointSequence, path: str | PathLike[str]) -> KeypointSequence:
    """``seq`` if at least one frame holds a keypoint with positive confidence, else :class:`InputError`
    (tracking needs something to track)."""
    if not (seq.conf > 0).any():
        raise InputError(path, f"no usable keypoint in any of its {seq.num_frames} frame(s) (every confidence "
                               "is zero, missing or outside the image)")
    return seq


def _frame_json(xy: NDArray[np.float64], conf: NDArray[np.float64]) -> dict[str, Any]:
    people: list[dict[str, Any]] = []
    if (conf > 0).any():
        pose: list[float] = []
        for (x, y), c in zip(xy.tolist(), conf.tolist()):
            pose.extend((x, y, c) if c > 0 else (0.0, 0.0, 0.0))
        people.append({
            "person_id": [-1],
            "pose_keypoints_2d": pose,
            "face_keypoints_2d": [],
            "hand_left_keypoints_2d": [],
            "hand_right_keypoints_2d": [],
            "pose_keypoints_3d": [],
            "face_keypoints_3d": [],
            "hand_left_keypoints_3d": [],
            "hand_right_keypoints_3d": [],
        })
    return {"version": 1.3, "people": people}


def write_openpose_dir(seq: KeypointSequence, path: str | PathLike[str]) -> None:
    """Write ``seq`` as OpenPose JSON: ``path/<frame_name>_keypoints.json`` per frame.

    The directory is created if needed; other files in it are left alone. Floats are written with
    ``repr`` precision, so ``read_openpose_dir(path)`` returns the same ``xy``/``conf`` exactly
    (provided the frame names sort naturally in sequence order). A frame whose confidences are all
    zero is written as ``"people": []``; keypoints with zero confidence are written as ``0, 0, 0``.
    """
    if len(set(seq.frame_names)) != len(seq.frame_names):
        raise ValueError("frame_names must be unique to write one file per frame")
    for stem in seq.frame_names:
        if not stem or "/" in stem or "\\" in stem or stem in (".", ".."):
            raise ValueError(f"frame name {stem!r} is not a plain file stem")
    conf = np.asarray(seq.conf, dtype=np.float64)
    xy = np.asarray(seq.xy, dtype=np.float64)
    live = conf > 0
    if not (np.isfinite(xy[live]).all() and np.isfinite(conf).all()):
        raise ValueError("cannot write NaN/inf keypoints with positive confidence")
    if (conf < 0).any() or (conf > 1).any():
        raise ValueError("confidences must lie in [0, 1]")
    out = Path(path)
    out.mkdir(parents=True, exist_ok=True)
    for t, stem in enumerate(seq.frame_names):
        text = json.dumps(_frame_json(xy[t], conf[t]), allow_nan=False)
        (out / f"{stem}{SUFFIX}").write_text(text, encoding="utf-8")
