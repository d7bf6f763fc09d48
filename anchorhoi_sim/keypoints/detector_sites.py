"""Per-detector keypoint sites: where a detector's joints sit on the body, as data.

``openpose_sites.json`` places the avatar's ``kp_*`` sites where OpenPose puts its keypoints. Another
detector puts them elsewhere (MediaPipe's hips sit higher and wider than OpenPose's, its shoulders
lower). ``data/detector_sites.json`` holds, per detector name, each keypoint's offset from its OpenPose
site: metres for the 1.75 m nominal avatar in the canonical rest frame (Z-up, facing +X, left +Y),
scaled by the avatar's torso length. They are fitted on renders where the truth is known
(``examples/fit_detector_sites.py``).

``track`` reads the detector's name from the keypoints directory's ``anchorhoi_sim.json``
(:func:`~anchorhoi_sim.keypoints.detect.keypoints_detector`), moves the scene's sites by the offsets
(:func:`apply_detector_sites`), checks the keypoints against the static HOI
(:mod:`~anchorhoi_sim.keypoints.static_check`) and the detector's 3D torso twist
(:mod:`~anchorhoi_sim.keypoints.twist_check`), passes them through the consistency filter
(:mod:`~anchorhoi_sim.keypoints.consistency`) and weighs each keypoint by the detector's measured noise
(:func:`noise_weights`): :func:`adapt_to_detector`. Keypoints without metadata
(OpenPose's own output) are used as they are.
"""

from __future__ import annotations

import dataclasses

import json
from functools import lru_cache
from importlib import resources
from os import PathLike

import mujoco
import numpy as np
from numpy.typing import NDArray

from anchorhoi_sim.errors import InputError
from anchorhoi_sim.keypoints.mapping import site_prefix
from anchorhoi_sim.keypoints.openpose import KeypointSequence

__all__ = ["detector_offsets", "known_detectors", "noise_weights", "apply_detector_sites", "adapt_to_detector", "torso_length",
           "nominal_torso"]


@lru_cache(maxsize=1)
def _table() -> dict:
    text = resources.files("anchorhoi_sim.data").joinpath("detector_sites.json").read_text("utf-8")
    return json.loads(text)


def nominal_torso() -> float:
    """m, the nominal 1.75 m mannequin's shoulder-to-hip joint distance (the offsets' scale)."""
    return float(_table()["nominal_torso_m"])


def known_detectors() -> tuple[str, ...]:
    """Detector names with a site table."""
    return tuple(k for k in _table()["detectors"])


def detector_offsets(detector: str) -> dict[str, NDArray[np.float64]]:
    """``{keypoint: (3,) offset}`` (m, nominal avatar, canonical rest frame) of ``detector``."""
    table = _table()["detectors"]
    if detector not in table:
        raise KeyError(f"no site table for detector {detector!r} (known: {', '.join(table)})")
    return {k: np.asarray(v, float).reshape(3) for k, v in table[detector]["offsets"].items()}


def noise_weights(detector: str, names: tuple[str, ...]) -> NDArray[np.float64]:
    """``(K,)`` confidence factors of ``detector``'s keypoints ``names``: ``(reference / noise)^2``, at most 1,
    where ``noise`` is the keypoint's measured error (torso lengths) and ``reference`` the keypoint noise the
    tracker's weights are set for; 1 where the table has no noise (a weighted least-squares fit weighs each
    measurement by its inverse variance)."""
    entry = _table()["detectors"][detector]
    noise, ref = entry.get("noise_torso") or {}, entry.get("reference_noise_torso")
    out = np.ones(len(names))
    for k, n in enumerate(names):
        if ref and noise.get(n):
            out[k] = min(1.0, (float(ref) / float(noise[n])) ** 2)
    return out


def torso_length(model: mujoco.MjModel) -> float:
    """m, mean shoulder-to-hip joint distance of the scene's avatar at its rest pose (``qpos0``)."""
    d = mujoco.MjData(model)
    mujoco.mj_kinematics(model, d)
    out = []
    for side in ("left", "right"):
        a = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, f"{side}_shoulder")
        b = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, f"{side}_hip")
        if a >= 0 and b >= 0:
            out.append(float(np.linalg.norm(d.xpos[a] - d.xpos[b])))
    return float(np.mean(out)) if out else nominal_torso()


def rest_frames(model: mujoco.MjModel) -> NDArray[np.float64]:
    """``(nbody, 3, 3)`` body orientations at ``qpos0`` with the root turned to the canonical frame."""
    d = mujoco.MjData(model)
    d.qpos[:] = model.qpos0
    if model.njnt and model.jnt_type[0] == mujoco.mjtJoint.mjJNT_FREE:
        d.qpos[3:7] = [1.0, 0.0, 0.0, 0.0]
    mujoco.mj_kinematics(model, d)
    return d.xmat.reshape(-1, 3, 3).copy()


def apply_detector_sites(model: mujoco.MjModel, detector: str) -> int:
    """Move the scene's ``kp_*`` sites by ``detector``'s offsets (in place); returns how many moved."""
    offsets = detector_offsets(detector)
    scale = torso_length(model) / nominal_torso()
    R = rest_frames(model)
    moved = 0
    for name, off in offsets.items():
        sid = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_SITE, site_prefix() + name)
        if sid < 0 or not np.any(off):
            continue
        b = int(model.site_bodyid[sid])
        model.site_pos[sid] += R[b].T @ (off * scale)
        moved += 1
    return moved


def adapt_to_detector(model: mujoco.MjModel, keypoints: str | PathLike[str], seq: KeypointSequence,
                      camera=None, static_frame: int = 0) -> tuple[KeypointSequence, list[str]]:
    """For keypoints a detector wrote (their directory's metadata names it): the scene's sites moved to
    where that detector puts its joints, the keypoints checked against the static HOI on ``static_frame``
    (with ``camera``: :mod:`~anchorhoi_sim.keypoints.static_check`), against the detector's 3D torso twist
    when the metadata holds it (:mod:`~anchorhoi_sim.keypoints.twist_check`) and through the consistency filter;
    notes for the user. Other keypoints come back unchanged with no notes."""
    from anchorhoi_sim.keypoints.consistency import filter_keypoints
    from anchorhoi_sim.keypoints.detect import keypoints_detector, keypoints_metadata
    from anchorhoi_sim.keypoints.static_check import check_static_frame
    from anchorhoi_sim.keypoints.twist_check import check_twist, twist_from_metadata

    detector = keypoints_detector(keypoints)
    if detector is None:
        return seq, []
    if detector not in known_detectors():
        raise InputError(keypoints, f"keypoints were detected by {detector!r}, which has no site table "
                                    f"(known: {', '.join(known_detectors())})")
    moved = apply_detector_sites(model, detector)
    notes = [f"keypoints from {detector}: {moved} keypoint sites moved to where it puts its joints"]
    if camera is not None:
        check = check_static_frame(seq, model, camera, static_frame)
        seq = check.seq
        if check.note():
            notes.append(check.note())
    twist = twist_from_metadata(keypoints_metadata(keypoints), seq.num_frames)
    if twist is not None:
        turned = check_twist(seq, twist)
        seq = turned.seq
        if turned.note():
            notes.append(turned.note())
    res = filter_keypoints(seq)
    w = noise_weights(detector, tuple(seq.names))
    out = dataclasses.replace(seq, xy=res.seq.xy, conf=res.seq.conf * w[None, :], warnings=list(res.seq.warnings))
    notes[0] += f", confidences scaled by its measured noise (x{w.min():.2f}-{w.max():.2f})"
    return out, notes + [res.note()]
