"""Retarget metrics, as holosoma's retargeting evaluation (``RetargetingEvaluator``) defines them,
plus the hand-object contact gap.

* ``penetration_duration``: fraction of frames where any robot-object or robot-floor pair has a
  signed distance (``mj_geomDistance``, pairs within :data:`DETECT` m) below ``-PEN_TOL`` (1 cm);
  ``penetration_max_depth_m``: the deepest such penetration over all frames (0 when none).
  ``self_penetration_duration``: the same over the robot's self pairs.
* ``contact_preservation``: the hands (SMPL-X wrists and the robot bodies mapped to them) in the
  object's frame; a hand is in contact when it is within :data:`PRESERVE_RADIUS` of the object's
  origin; a frame misses when a human hand is in contact and its robot hand is not;
  ``1 - missing frames / frames``.
* ``foot_sliding``: holosoma's foot sliding (``RetargetingEvaluator.detect_foot_sliding``) with
  floor contact by height (holosoma's ``extract_foot_sticking_sequence``): a toe is in contact on the
  frames where it is within :data:`CONTACT_HEIGHT` of its lowest height over the clip, and slides on
  a contact frame where it moved more than :data:`SLIDE` m horizontally since the previous frame
  (frame 0: not moved); ``frames where a toe slides / frames where a toe is in contact``. Computed
  the same way on the robot's toes (the map's ``toe`` bodies) and on the human's (SMPL-X
  ``left/right_foot``): ``foot_sliding`` and ``human_foot_sliding``; ``foot_slide_mm`` /
  ``human_foot_slide_mm``: the mean horizontal displacement per contact frame.
  ``foot_sliding_human_sticking``: the robot's toes on the frames holosoma's retargeting evaluation
  calls sticking (``extract_foot_sticking_sequence_velocity``: the human toe moved at most
  :data:`SLIDE` m horizontally since the previous frame).
* ``contact_gap_m``: mean over engaged (frame, contact group) of the nearest hand-object signed
  distance clipped at 0 (a penetrating hand counts as in contact; penetration is measured above).
* joint limits: hinge samples outside their range, and joint speeds above the velocity bound.
"""

from __future__ import annotations

import mujoco
import numpy as np
from numpy.typing import NDArray

from anchorhoi_sim.conventions import quat_to_mat

#: m: pairs farther apart than this are not measured (holosoma's collision_detection_threshold).
DETECT = 0.1
#: m: penetration tolerance (holosoma's penetration_tolerance).
PEN_TOL = 0.01
#: m: holosoma's contact radius about the object's origin.
PRESERVE_RADIUS = 0.28
#: m per frame: holosoma's sliding_threshold (and its sticking velocity_threshold).
SLIDE = 0.01
#: m above its lowest height over the clip a toe is in floor contact (holosoma's
#: smpl_contact_threshold_relative).
CONTACT_HEIGHT = 0.01


def penetration_metrics(model: mujoco.MjModel, qpos: NDArray[np.float64], pen) -> dict[str, float]:
    """Penetration duration and depth of ``qpos`` ``(T, nq)`` over the pairs of ``pen`` (the
    solver's penetration term: kinds 0 robot-object, 1 floor, 2 self)."""
    data = mujoco.MjData(model)
    pairs, kind = pen.pairs, pen.kind
    g1, g2 = pairs[:, 0], pairs[:, 1]
    plane1 = model.geom_type[g1] == int(mujoco.mjtGeom.mjGEOM_PLANE)
    rsum, rb2 = model.geom_rbound[g1] + model.geom_rbound[g2], model.geom_rbound[g2]
    fromto = np.zeros(6)
    T = len(qpos)
    ext = np.zeros(T, bool)
    slf = np.zeros(T, bool)
    depth = 0.0
    self_depth = 0.0
    for t in range(T):
        data.qpos[:] = qpos[t]
        mujoco.mj_kinematics(model, data)
        dx = data.geom_xpos[g2] - data.geom_xpos[g1]
        gap = np.where(plane1, dx[:, 2] - rb2, np.sqrt(np.einsum("ij,ij->i", dx, dx)) - rsum)
        for k in np.flatnonzero(gap < DETECT):
            d = mujoco.mj_geomDistance(model, data, int(g1[k]), int(g2[k]), DETECT, fromto)
            if d < -PEN_TOL:
                if kind[k] == 2:
                    slf[t] = True
                    self_depth = max(self_depth, -d)
                else:
                    ext[t] = True
                    depth = max(depth, -d)
    return {"penetration_duration": float(ext.mean()) if T else 0.0, "penetration_max_depth_m": float(depth),
            "self_penetration_duration": float(slf.mean()) if T else 0.0, "self_penetration_max_depth_m": float(self_depth)}


def contact_preservation(human_hands: NDArray[np.float64], robot_hands: NDArray[np.float64],
                         object_pos: NDArray[np.float64], object_quat: NDArray[np.float64],
                         robot_object_pos: NDArray[np.float64], robot_object_quat: NDArray[np.float64]) -> float:
    """holosoma's contact preservation of hands ``(T, 2, 3)`` (module docstring): the human's about the
    tracked object ``(T, 3)``, ``(T, 4)`` w,x,y,z, the robot's about the robot run's object."""

    def local(p, pos, quat):
        return np.einsum("tji,tkj->tki", quat_to_mat(quat), p - pos[:, None])

    demo = np.linalg.norm(local(human_hands, object_pos, object_quat), axis=-1) <= PRESERVE_RADIUS
    robot = np.linalg.norm(local(robot_hands, robot_object_pos, robot_object_quat), axis=-1) <= PRESERVE_RADIUS
    miss = (demo & ~robot).any(axis=1)
    return float(1.0 - miss.sum() / max(len(miss), 1))


def _xy_steps(toes: NDArray[np.float64]) -> NDArray[np.float64]:
    """``(T, F)`` horizontal displacement of toes ``(T, F, 3)`` since the previous frame (frame 0: 0)."""
    v = np.zeros(toes.shape[:2])
    if len(toes) > 1:
        v[1:] = np.linalg.norm(np.diff(toes[..., :2], axis=0), axis=-1)
    return v


def floor_contact(toes: NDArray[np.float64]) -> NDArray[np.bool_]:
    """``(T, F)``: toes ``(T, F, 3)`` within :data:`CONTACT_HEIGHT` of their lowest height over the clip."""
    return toes[..., 2] <= toes[..., 2].min(axis=0) + CONTACT_HEIGHT


def velocity_sticking(toes: NDArray[np.float64]) -> NDArray[np.bool_]:
    """``(T, F)``: holosoma's sticking sequence, toes that moved at most :data:`SLIDE` m horizontally
    since the previous frame (frame 0 never sticks)."""
    v = _xy_steps(toes)
    out = v <= SLIDE
    out[:1] = False
    return out


def sliding_duration(toes: NDArray[np.float64], contact: NDArray[np.bool_]) -> float:
    """Fraction of frames with a toe in ``contact`` ``(T, F)`` where a contacting toe ``(T, F, 3)``
    moved more than :data:`SLIDE` m horizontally since the previous frame."""
    sliding = (contact & (_xy_steps(toes) > SLIDE)).any(axis=1)
    n = int(contact.any(axis=1).sum())
    return float(sliding.sum() / n) if n else 0.0


def foot_sliding(toes: NDArray[np.float64]) -> dict[str, float]:
    """Sliding duration and mean horizontal step (m per frame) of toes ``(T, F, 3)`` on their own floor
    contact frames (:func:`floor_contact`)."""
    contact = floor_contact(toes)
    steps = _xy_steps(toes)[contact]
    return {"duration": sliding_duration(toes, contact), "mean_step_m": float(steps.mean()) if steps.size else 0.0}


def limit_violations(qpos: NDArray[np.float64], hinge_qpos: NDArray[np.int_], lo: NDArray[np.float64],
                     hi: NDArray[np.float64], vmax: NDArray[np.float64], fps: float) -> dict[str, int]:
    q = qpos[:, hinge_qpos]
    pos = int(((q < lo - 1e-9) | (q > hi + 1e-9)).sum())
    vel = int((np.abs(np.diff(q, axis=0)) * fps > vmax * (1 + 1e-6) + 1e-9).sum()) if len(q) > 1 else 0
    return {"joint_limit_violations": pos, "joint_velocity_violations": vel}
