"""A robust first pass over detected keypoints: points that disagree with the body's motion.

A detector's confidence does not flag its worst mistakes (a head put on the chest at visibility 0.99,
a wrist swapped for a knee for a few frames). Before the tracker sees them, each keypoint is tested
against the rest of the body, in units of the person's torso length in the image ``S`` (the median over
nearby frames of the shoulder-to-hip distances, so the tests do not depend on the image size or on how
far the person stands):

* **temporal**: the point's distance ``r`` from the median of its own positions on the ``window``
  frames either side (a motion is smooth over a few frames at 30 fps; a glitch is not): ``r > drop``
  drops it (confidence 0), ``soft < r <= drop`` scales its confidence by ``(soft / r)^2``;
* **kinematic**: a bone (upper arm, forearm, thigh, shin, shoulder or hip width, torso side, head to
  neck) cannot look longer than it is: longer than ``bone_ratio`` times its robust length on the whole
  clip (the 60th percentile of ``length / S``: robust to a wrong stretch on up to a third of the frames), the end that sits farther from its temporal median is
  dropped;
* **head**: the nose, eyes and ears lie within a head's size of each other; a head point farther than
  ``head_spread * S`` from the median of the head points is dropped.

Returns a new :class:`~anchorhoi_sim.keypoints.openpose.KeypointSequence` and the counts; nothing is
moved, only confidences are lowered.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from anchorhoi_sim.keypoints.openpose import KeypointSequence

__all__ = ["ConsistencyResult", "filter_keypoints", "BONES", "torso_scale"]

#: Bones whose image length the kinematic test bounds (OpenPose keypoint names).
BONES: tuple[tuple[str, str], ...] = (
    ("rshoulder", "relbow"), ("relbow", "rwrist"), ("lshoulder", "lelbow"), ("lelbow", "lwrist"),
    ("rhip", "rknee"), ("rknee", "rankle"), ("lhip", "lknee"), ("lknee", "lankle"),
    ("rshoulder", "lshoulder"), ("rhip", "lhip"), ("rshoulder", "rhip"), ("lshoulder", "lhip"),
    ("neck", "nose"),
)
HEAD = ("nose", "reye", "leye", "rear", "lear")


@dataclass
class ConsistencyResult:
    """``seq``: the keypoints with lowered confidences; ``dropped`` / ``downweighted``: ``(T, K)`` masks."""

    seq: KeypointSequence
    dropped: NDArray[np.bool_]
    downweighted: NDArray[np.bool_]

    @property
    def counts(self) -> tuple[int, int]:
        """(dropped, down-weighted) keypoints."""
        return int(self.dropped.sum()), int(self.downweighted.sum())

    def note(self) -> str:
        d, w = self.counts
        n = int((self.seq.conf > 0).sum() + d)
        return (f"keypoint consistency: {d} of {n} detected keypoints dropped, {w} down-weighted "
                f"(they disagree with the body's motion)")


def _index(names: tuple[str, ...], name: str) -> int | None:
    return names.index(name) if name in names else None


def torso_scale(seq: KeypointSequence, window: int = 15) -> NDArray[np.float64]:
    """``(T,)`` pixels: the person's torso length in the image (shoulder-to-hip, median over +-``window``
    frames; the bounding box's larger side / 2.5 where no torso is seen)."""
    names, xy, ok = seq.names, seq.xy, seq.conf > 0
    T = seq.num_frames
    lengths = np.full((T, 2), np.nan)
    for j, (a, b) in enumerate((("rshoulder", "rhip"), ("lshoulder", "lhip"))):
        ia, ib = _index(names, a), _index(names, b)
        both = ok[:, ia] & ok[:, ib]
        lengths[both, j] = np.linalg.norm(xy[both, ia] - xy[both, ib], axis=1)
    per_frame = np.nanmax(np.where(np.isnan(lengths), -np.inf, lengths), axis=1)
    per_frame[~np.isfinite(per_frame)] = np.nan
    for t in range(T):
        if np.isnan(per_frame[t]) and ok[t].sum() >= 2:
            per_frame[t] = float(np.ptp(xy[t, ok[t]], axis=0).max()) / 2.5
    out = np.full(T, np.nan)
    for t in range(T):
        w = per_frame[max(0, t - window):t + window + 1]
        if np.isfinite(w).any():
            out[t] = float(np.nanmedian(w))
    fallback = float(np.nanmedian(out)) if np.isfinite(out).any() else 100.0
    return np.where(np.isfinite(out) & (out > 1.0), out, max(fallback, 1.0))


def _temporal_residual(xy: NDArray[np.float64], ok: NDArray[np.bool_], window: int) -> NDArray[np.float64]:
    """``(T, K)`` pixels from the median of each point's positions on the neighbouring frames (NaN: too
    few neighbours)."""
    T, K = ok.shape
    r = np.full((T, K), np.nan)
    for t in range(T):
        lo, hi = max(0, t - window), min(T, t + window + 1)
        nb = np.r_[lo:t, t + 1:hi]
        for k in np.flatnonzero(ok[t]):
            use = nb[ok[nb, k]]
            if len(use) >= 2:
                r[t, k] = float(np.linalg.norm(xy[t, k] - np.median(xy[use, k], axis=0)))
    return r


def filter_keypoints(seq: KeypointSequence, *, window: int = 4, drop: float = 0.35, soft: float = 0.15,
                     bone_ratio: float = 1.5, head_spread: float = 0.5) -> ConsistencyResult:
    """The keypoints of ``seq`` tested for consistency with the body's motion (module docstring); the
    thresholds are fractions of the torso length in the image (``bone_ratio``: of a bone's own length)."""
    names = tuple(seq.names)
    xy, conf = seq.xy, seq.conf.copy()
    ok = conf > 0
    T, K = ok.shape
    S = torso_scale(seq)[:, None]
    r = _temporal_residual(xy, ok, window) / S
    dropped = ok & (np.nan_to_num(r, nan=0.0) > drop)
    rn = np.nan_to_num(r, nan=0.0)
    for a, b in BONES:
        ia, ib = _index(names, a), _index(names, b)
        if ia is None or ib is None:
            continue
        both = ok[:, ia] & ok[:, ib]
        if both.sum() < 5:
            continue
        L = np.linalg.norm(xy[:, ia] - xy[:, ib], axis=1) / S[:, 0]
        ref = float(np.percentile(L[both], 60))
        long = both & (L > bone_ratio * ref)
        for t in np.flatnonzero(long):
            k = ia if rn[t, ia] >= rn[t, ib] else ib
            dropped[t, k] = True
    head = [i for i in (_index(names, n) for n in HEAD) if i is not None]
    for t in range(T):
        h = [i for i in head if ok[t, i]]
        if len(h) >= 3:
            centre = np.median(xy[t, h], axis=0)
            far = np.linalg.norm(xy[t, h] - centre, axis=1) > head_spread * S[t, 0]
            dropped[t, np.array(h)[far]] = True
    soft_mask = ok & ~dropped & (rn > soft)
    conf[soft_mask] *= (soft / rn[soft_mask]) ** 2
    conf[dropped] = 0.0
    out_xy = np.where(conf[..., None] > 0, xy, 0.0)
    out = KeypointSequence(seq.format, names, out_xy, conf, tuple(seq.frame_names), list(seq.warnings))
    return ConsistencyResult(out, dropped, soft_mask)
