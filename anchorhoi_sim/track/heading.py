"""An object one hand drags along the floor turns with the person dragging it.

Body keypoints never see the object, and a single contact point does not fix its spin about the
vertical: whoever drags a box by one handle steers it with the wrist, whose twist body keypoints do
not observe either. What they do observe is the person's heading (the hip line). A dragged object
walks along at the person's side, so on frames where exactly one grasping group holds an object on
its support, the object's yaw relative to the pelvis heading is held at its value when that grasp
began (:func:`drag_heading_targets`), robustly (Geman-McClure), so a deliberate turn of the object
relative to the body costs a bounded amount.

Yaw of a body about the world vertical: ``psi = atan2(x_y, x_x)`` of one of its horizontal axes
``x = R a``; for a body angular velocity ``omega`` (world), ``d psi = omega_z - x_z (x_x omega_x +
x_y omega_y) / (x_x^2 + x_y^2)``, with ``omega = jacr dq`` from ``mj_jacBody``.
"""

from __future__ import annotations

import mujoco
import numpy as np
from numpy.typing import NDArray

from anchorhoi_sim.track.groups import grasp_mask
from anchorhoi_sim.track.problem import TrackProblem
from anchorhoi_sim.track.settings import LabelSettings

#: The human body whose forward axis (+X in the canonical rest pose) is the person's heading.
HEADING_BODY = "pelvis"
FORWARD = np.array([1.0, 0.0, 0.0])


def wrap_angle(a: NDArray[np.float64] | float) -> NDArray[np.float64] | float:
    """``a`` (rad) wrapped into [-pi, pi)."""
    return (np.asarray(a) + np.pi) % (2 * np.pi) - np.pi


def horizontal_yaw(xmat: NDArray[np.float64], axis: NDArray[np.float64]) -> tuple[float, NDArray[np.float64]]:
    """Yaw (rad) of the body-frame ``axis`` ``(3,)`` of a body with rotation ``xmat`` ``(9,)`` or
    ``(3, 3)``, and its derivative ``(3,)`` with respect to the body's world angular velocity."""
    x = np.asarray(xmat, float).reshape(3, 3) @ axis
    rho2 = max(float(x[0] * x[0] + x[1] * x[1]), 1e-12)
    grad = np.array([-x[2] * x[0] / rho2, -x[2] * x[1] / rho2, 1.0])
    return float(np.arctan2(x[1], x[0])), grad


def object_axis(problem: TrackProblem) -> NDArray[np.float64]:
    """``(3,)`` the object-frame direction that points along world +X at the static pose (horizontal
    there, and it stays so while the object slides on the floor)."""
    return problem.static_object_direction(FORWARD)


def _yaw_pair(problem: TrackProblem, xmat: NDArray[np.float64], pel: int, axis: NDArray[np.float64]
              ) -> tuple[float, NDArray[np.float64], NDArray[np.float64]]:
    """Object yaw minus heading (rad, not wrapped) for body rotations ``xmat`` ``(nbody, 9)``, the
    heading body id ``pel`` and the object axis ``axis`` (:func:`object_axis`), with the two yaws'
    angular-velocity gradients."""
    psi_o, g_o = horizontal_yaw(xmat[problem.layout.object_body], axis)
    psi_h, g_h = horizontal_yaw(xmat[pel], FORWARD)
    return psi_o - psi_h, g_o, g_h


def relative_yaw(problem: TrackProblem, xmat: NDArray[np.float64]) -> float:
    """Object yaw minus heading (rad, wrapped) for body rotations ``xmat`` ``(nbody, 9)``."""
    pel = mujoco.mj_name2id(problem.model, mujoco.mjtObj.mjOBJ_BODY, HEADING_BODY)
    return float(wrap_angle(_yaw_pair(problem, xmat, pel, object_axis(problem))[0]))


#: Frames: a run of one-hand frames shorter than this is no drag (two hands letting go a few frames apart).
DRAG_MIN_FRAMES = LabelSettings.drag_min_frames


def drag_frames(labels: NDArray[np.uint8], groups: tuple[str, ...], object_on_floor: bool,
                min_frames: int = DRAG_MIN_FRAMES) -> NDArray[np.bool_]:
    """``(T,)`` frames where exactly one grasping group holds an object that rests on the floor, in runs
    of at least ``min_frames`` consecutive frames."""
    mask = grasp_mask(groups)
    if not object_on_floor or not labels.size or not mask.any():
        return np.zeros(len(labels), bool)
    one = labels[:, mask].astype(int).sum(axis=1) == 1
    edges = np.flatnonzero(np.diff(np.concatenate([[0], one.astype(int), [0]])))
    for start, stop in zip(edges[::2], edges[1::2]):
        if stop - start < min_frames:
            one[start:stop] = False
    return one


def drag_heading_targets(problem: TrackProblem, qpos: NDArray[np.float64], drag: NDArray[np.bool_]
                         ) -> NDArray[np.float64]:
    """``(T,)`` target relative yaw (rad) on ``drag`` frames, NaN elsewhere: each run of consecutive
    drag frames keeps the relative yaw of ``qpos`` ``(T, nq)`` on its first frame."""
    m, d = problem.model, problem.data
    out = np.full(len(qpos), np.nan)
    target = np.nan
    for t in range(len(qpos)):
        if not drag[t]:
            target = np.nan
            continue
        if np.isnan(target):
            d.qpos[:] = qpos[t]
            mujoco.mj_kinematics(m, d)
            target = relative_yaw(problem, d.xmat)
        out[t] = target
    return out


def turn_with_heading(problem: TrackProblem, qpos: NDArray[np.float64]) -> NDArray[np.float64]:
    """``qpos`` with the object turned about the vertical through its engaged contacts' human points
    on every frame with a drag-heading target, so that its relative yaw meets the target (the start
    of the final solve: far from it the robust rows hardly pull). Frames after a drag run keep the
    turn of its last frame."""
    targets = problem.drag_heading
    out = np.array(qpos, copy=True)
    if targets is None or not np.isfinite(targets).any():
        return out
    m, d, lay = problem.model, problem.data, problem.layout
    oq = lay.object_qpos
    last = None
    for t in range(len(out)):
        if not np.isfinite(targets[t]):
            if last is not None and not (problem.contact_weight[t] > 0).any():
                out[t, oq] = last                  # released after the drag: rests where it was left
            elif last is not None:
                last = None
            continue
        d.qpos[:] = out[t]
        mujoco.mj_kinematics(m, d)
        eng = np.flatnonzero(problem.contact_weight[t] > 0)
        if not len(eng):
            continue
        pivot = problem.human_contact_points(eng).mean(axis=0)
        turn = float(wrap_angle(targets[t] - relative_yaw(problem, d.xmat)))
        c, s = np.cos(turn), np.sin(turn)
        Rz = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
        out[t, oq[:3]] = pivot + Rz @ (out[t, oq[:3]] - pivot)
        qz = np.array([np.cos(turn / 2), 0.0, 0.0, np.sin(turn / 2)])
        quat = np.zeros(4)
        mujoco.mju_mulQuat(quat, qz, out[t, oq[3:7]])
        out[t, oq[3:7]] = quat / np.linalg.norm(quat)
        last = out[t, oq].copy()
    return out
