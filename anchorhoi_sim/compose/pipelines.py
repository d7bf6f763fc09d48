"""The three compose pipelines (multi-view 2D, 3D joints, SMPL-X parameters) and their result."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field

import mujoco
import numpy as np
from numpy.typing import ArrayLike, NDArray

from anchorhoi_sim.avatar.rig import RiggedAvatar, forward_kinematics
from anchorhoi_sim.avatar.skeleton import BODY_JOINT_NAMES
from anchorhoi_sim.compose.constants import (
    MIN_CONFIDENCE,
    PENETRATION_GROWTH,
    PENETRATION_MARGIN,
    PENETRATION_ROUNDS,
    PENETRATION_TOL,
    PENETRATION_WEIGHT_M,
    PENETRATION_WEIGHT_PX,
    PRIOR_WEIGHT_M,
    PRIOR_WEIGHT_PX,
    SOLE_FIT_MAX,
    SOLE_FIT_ROUNDS,
    TORSO_KEYPOINTS,
    TRIANGULATED_SIGMA_M,
)
from anchorhoi_sim.compose.fitter import PoseFitter
from anchorhoi_sim.compose.geometry import (
    _site_ids,
    body_positions,
    build_scene_model,
    floor_gap,
    penetration_depths,
    rescale_avatar,
    triangulate,
    umeyama,
)
from anchorhoi_sim.compose.inputs import SMPLXParams
from anchorhoi_sim.compose.placement import object_in_front, place_object_from_contacts, push_object_out
from anchorhoi_sim.conventions import R_ZUP_FROM_YUP, axis_angle_to_mat, mat_to_quat
from anchorhoi_sim.errors import InputError
from anchorhoi_sim.keypoints.camera import undistort_pixels
from anchorhoi_sim.model.joints import JOINT_SPECS, matrix_to_euler
from anchorhoi_sim.model.object import floor_clearance
from anchorhoi_sim.progress import progress_bar


@dataclass(frozen=True)
class ComposeResult:
    """A composed frame 0.

    Attributes:
        avatar: the fitted avatar (rebuilt at the fitted scale).
        human_qpos: ``(7 + 63,)`` root position (m), root quaternion w,x,y,z, hinge angles (rad).
        object_pose: ``(position (3,), quaternion w,x,y,z (4,))``.
        scale: fitted scale relative to the input avatar (1 when not fitted).
        metrics: fit summary (errors in px / mm, penetration in mm, iterations).
    """

    avatar: RiggedAvatar
    human_qpos: NDArray[np.float64]
    object_pose: tuple[NDArray[np.float64], NDArray[np.float64]]
    scale: float
    metrics: dict = field(default_factory=dict)

    @property
    def height(self) -> float:
        """Standing height of the fitted avatar, metres."""
        return self.avatar.height

    @property
    def qpos(self) -> NDArray[np.float64]:
        """The full scene qpos ``(77,)`` of the static keyframe."""
        return np.concatenate([self.human_qpos, self.object_pose[0], self.object_pose[1]])


def _finish(avatar: RiggedAvatar, asset, qpos_h: NDArray[np.float64], object_pose, contacts,
            add_data_terms, pen_weight: float, prior_weight: float, metrics: dict, bar,
            model: mujoco.MjModel | None = None) -> tuple:
    """Shared tail: place the object, raise a body whose feet dip into the floor, refit with
    penetration. ``add_data_terms(fitter, lift)`` adds the pipeline's data terms for a body raised by
    ``lift`` (m); ``model`` is the scene model of ``avatar`` (built here when not given)."""
    if model is None:
        model = build_scene_model(avatar, asset, object_pose)
    names = avatar.joint_names
    qfull = np.concatenate([qpos_h, model.key_qpos[0][-7:]])
    if object_pose is None:
        if contacts is not None:
            pos, quat = place_object_from_contacts(model, qfull, contacts)
            metrics["object_pose_from"] = "from contacts"
            qfull[-7:] = np.concatenate([pos, quat])
            metrics["penetration_placed_mm"] = 1000 * penetration_depths(model, qfull, names)[0]
            qfull = push_object_out(model, qfull, names)
        else:
            pos, quat = object_in_front(avatar, model, qfull, asset)
            metrics["object_pose_from"] = "in front of the human"
            qfull[-7:] = np.concatenate([pos, quat])
    else:
        metrics["object_pose_from"] = "given"
    bar.update(1)
    pen_obj, pen_floor = penetration_depths(model, qfull, names)
    metrics["penetration_before_mm"] = {"object": 1000 * pen_obj, "floor": 1000 * pen_floor}
    lift = 0.0
    if pen_floor > PENETRATION_TOL:
        # feet through the floor: raise the body (and an object its hands place off the floor) rather
        # than let the refit twist an ankle onto the sole's edge, the one dof the joint targets leave free
        lift = pen_floor + PENETRATION_MARGIN
        held = (metrics["object_pose_from"] == "from contacts"
                and floor_clearance(model, qfull[None])[0] > PENETRATION_TOL)
        qfull[2] += lift
        if held:
            qfull[-5] += lift
        metrics["raised_mm"] = 1000 * lift
        pen_obj, pen_floor = penetration_depths(model, qfull, names)
    fitter = PoseFitter(model, qfull, names)
    rounds = 0
    w = pen_weight
    while max(pen_obj, pen_floor) > PENETRATION_TOL and rounds < PENETRATION_ROUNDS:
        fitter.clear_terms()
        add_data_terms(fitter, lift)
        fitter.add_prior(prior_weight)
        fitter.add_penetration(w)
        x = fitter.solve()
        qfull = fitter.qpos_of(x)
        pen_obj, pen_floor = penetration_depths(model, qfull, names)
        w *= PENETRATION_GROWTH
        rounds += 1
    bar.update(1)
    metrics["penetration_rounds"] = rounds
    metrics["penetration_mm"] = {"object": 1000 * pen_obj, "floor": 1000 * pen_floor}
    metrics["iterations"] = metrics.get("iterations", 0) + fitter.iterations
    return model, qfull


def compose_from_views(views: Sequence, cameras: Sequence, asset, *, avatar: RiggedAvatar | None = None,
                       fit_scale: bool = True, object_pose=None, contacts=None, frame: int = 0,
                       progress: bool = False) -> ComposeResult:
    """Case (a): fit to multi-view 2D keypoints (seed eq. 1).

    Args:
        views: one :class:`~anchorhoi_sim.keypoints.KeypointSequence` per camera (``frame`` is used).
        cameras: the matching :class:`~anchorhoi_sim.keypoints.PinholeCamera` objects.
        asset: the ``ObjectAsset``.
        avatar: the avatar to scale and pose (default: the 1.75 m mannequin).
        fit_scale: fit a uniform scale (the avatar is rebuilt at the fitted size).
        object_pose: ``(position, quaternion wxyz)``; default from ``contacts`` or in front.
    """
    from anchorhoi_sim.keypoints.mapping import blend_keypoints, keypoint_blends, keypoint_names

    if len(views) != len(cameras) or len(views) < 1:
        raise InputError("--views", f"need one camera per view (got {len(views)} views, {len(cameras)} cameras)")
    fmt = views[0].format
    if any(v.format != fmt for v in views):
        raise InputError("--views", "all views must use the same OpenPose format")
    for i, v in enumerate(views):
        if not 0 <= frame < v.xy.shape[0]:
            raise InputError(f"view {i}", f"has {v.xy.shape[0]} frames, frame {frame} requested")
    names = keypoint_names(fmt)
    uv = np.stack([undistort_pixels(c, v.xy[frame]) for v, c in zip(views, cameras)])
    conf = np.stack([np.where(v.conf[frame] >= MIN_CONFIDENCE, v.conf[frame], 0.0) for v in views])
    if avatar is None:
        from anchorhoi_sim.avatar.mannequin import mannequin

        avatar = mannequin()
    bar = progress_bar(total=5, desc="compose (views)", enabled=progress)
    metrics: dict = {"mode": "views", "views": len(views), "format": fmt,
                     "observed_keypoints": int((conf > 0).sum())}

    X, cX = triangulate(cameras, uv, conf)
    ok = np.isfinite(X[:, 0])
    if ok.sum() < 4:
        raise InputError("--views", f"only {int(ok.sum())} keypoints are seen (confidence >= {MIN_CONFIDENCE}) "
                                    "in two or more views; need at least 4")
    base = build_scene_model(avatar, asset)
    q0 = base.key_qpos[0].copy()
    sites = _site_ids(base, names)
    d0 = mujoco.MjData(base)
    d0.qpos[:] = q0
    mujoco.mj_kinematics(base, d0)
    rest = d0.site_xpos[sites] - q0[:3]
    torso = np.array([ok[i] and n in TORSO_KEYPOINTS for i, n in enumerate(names)])
    use = torso if torso.sum() >= 3 else ok
    s0, R0, t0 = umeyama(rest[use], X[use], cX[use], with_scale=fit_scale)
    s0 = float(np.clip(s0, 0.55, 1.45))
    q0[:3] = t0 / s0
    q0[3:7] = mat_to_quat(R0)
    fitter = PoseFitter(base, q0, avatar.joint_names, fit_scale=fit_scale, scale=s0)
    bar.update(1)

    # Stage 1: 3D sites to triangulated keypoints (robust), then stage 2: robust reprojection.
    blends = keypoint_blends(names)
    near = ok & ~np.isin(np.arange(len(names)), [b.index for b in blends])   # a blend is no one site
    fitter.add_point_targets(X[near], cX[near], sites=sites[near], sigma=TRIANGULATED_SIGMA_M)
    fitter.add_prior(PRIOR_WEIGHT_M)
    fitter.solve()
    fitter.clear_terms()
    fitter.add_reprojection(sites, cameras, uv, conf, blends=blends)
    fitter.add_prior(PRIOR_WEIGHT_PX)
    x = fitter.solve()
    bar.update(1)
    s = fitter.s_of(x)
    q_h = fitter.qpos_of(x)[:70]
    metrics["iterations"] = fitter.iterations
    fitted = rescale_avatar(avatar, s) if fit_scale else avatar

    def data_terms(f: PoseFitter, lift: float) -> None:     # pixels: a raise is weighed against them
        f.add_reprojection(_site_ids(f.m, names), cameras, uv, conf, blends=blends)

    model, qfull = _finish(fitted, asset, q_h, object_pose, contacts, data_terms,
                           PENETRATION_WEIGHT_PX, PRIOR_WEIGHT_PX, metrics, bar)
    # Report the reprojection error of the final pose.
    d = mujoco.MjData(model)
    d.qpos[:] = qfull
    mujoco.mj_kinematics(model, d)
    p = blend_keypoints(d.site_xpos[_site_ids(model, names)], blends)
    errs = [np.linalg.norm(cameras[v].project_undistorted(p[k:k + 1])[0] - uv[v, k])
            for v in range(len(views)) for k in range(len(names)) if conf[v, k] > 0]
    metrics.update(scale=s, height_m=fitted.height, reprojection_px_mean=float(np.mean(errs)),
                   reprojection_px_median=float(np.median(errs)))
    bar.update(1)
    bar.close()
    return ComposeResult(fitted, qfull[:70], (qfull[-7:-4], qfull[-4:]), s, metrics)


def _finish_joint_targets(avatar: RiggedAvatar, asset, q_h: NDArray[np.float64], object_pose, contacts,
                          names: Sequence[str], targets: NDArray[np.float64], prior_weight: float, metrics: dict,
                          bar, model: mujoco.MjModel) -> ComposeResult:
    """Shared end of the 3D-target pipelines (joints, SMPL-X): penetration refit with the body
    targets (m) kept as data terms, then the joint-error metrics (mm)."""

    def data_terms(f: PoseFitter, lift: float) -> None:     # the targets rise with the body
        f.add_point_targets(targets + [0.0, 0.0, lift], np.ones(len(names)),
                            bodies=np.array([f.m.body(n).id for n in names]))

    model, qfull = _finish(avatar, asset, q_h, object_pose, contacts, data_terms,
                           PENETRATION_WEIGHT_M, prior_weight, metrics, bar, model=model)
    err = np.linalg.norm(body_positions(model, qfull, names) - targets, axis=1)
    metrics.update(joint_error_mm_mean=float(1000 * err.mean()), joint_error_mm_max=float(1000 * err.max()),
                   height_m=avatar.height, scale=1.0)
    bar.update(1)
    bar.close()
    return ComposeResult(avatar, qfull[:70], (qfull[-7:-4], qfull[-4:]), 1.0, metrics)


def compose_from_joints(joints3d: Mapping[str, ArrayLike], asset, *, object_pose=None,
                        avatar: RiggedAvatar | None = None, contacts=None, progress: bool = False) -> ComposeResult:
    """Case (b): IK of the avatar's bodies to 3D joints by SMPL-X name (m, Z-up world).

    The default avatar is the mannequin with bone lengths from ``joints3d``. When its fitted pose
    leaves the lowest piece of the body up to :data:`SOLE_FIT_MAX` over the floor (a capture whose
    joints stand over its floor, as shoes put them), it is rebuilt with that much sole and refitted,
    so its feet stand on the floor at the joints' heights (``metrics["sole_mm"]``); the tracker's
    grounding would otherwise pull the whole body down that far on every frame.
    """
    j3d = {n: np.asarray(v, dtype=float) for n, v in joints3d.items() if n in BODY_JOINT_NAMES}
    if "pelvis" not in j3d:
        raise InputError("joints3d", "needs the pelvis")
    fit_sole = avatar is None
    if fit_sole:
        from anchorhoi_sim.avatar.mannequin import mannequin

        avatar = mannequin(skeleton=j3d)
    bar = progress_bar(total=4, desc="compose (joints)", enabled=progress)
    names = [n for n in avatar.joint_names if n in j3d]
    targets = np.array([j3d[n] for n in names])
    metrics: dict = {"mode": "joints3d", "joints": len(names)}
    base, q_h, iterations = _fit_joints(avatar, asset, object_pose, names, targets)
    gap = floor_gap(base, _with_key_object(base, q_h), avatar.joint_names, SOLE_FIT_MAX)
    if fit_sole and PENETRATION_TOL < gap < SOLE_FIT_MAX:
        sole = 0.0
        for _ in range(SOLE_FIT_ROUNDS):     # a tilted foot's lowest point rises less than its sole
            sole = min(sole + gap, SOLE_FIT_MAX)
            avatar = mannequin(skeleton=j3d, sole=sole)
            base, q_h, more = _fit_joints(avatar, asset, object_pose, names, targets)
            iterations += more
            gap = floor_gap(base, _with_key_object(base, q_h), avatar.joint_names, SOLE_FIT_MAX)
            if abs(gap) <= PENETRATION_TOL:
                break
        metrics["sole_mm"] = 1000 * sole
    metrics["iterations"] = iterations
    metrics["joint_error_before_penetration_mm"] = float(1000 * np.mean(np.linalg.norm(
        body_positions(base, _with_key_object(base, q_h), names) - targets, axis=1)))
    bar.update(1)

    return _finish_joint_targets(avatar, asset, q_h, object_pose, contacts, names, targets, PRIOR_WEIGHT_M,
                                 metrics, bar, base)


def _with_key_object(model: mujoco.MjModel, q_h: NDArray[np.float64]) -> NDArray[np.float64]:
    """The scene qpos ``(nq,)`` of human qpos ``q_h`` ``(70,)`` with the object at ``model``'s keyframe pose."""
    return np.concatenate([q_h, model.key_qpos[0][-7:]])


def _fit_joints(avatar: RiggedAvatar, asset, object_pose, names: Sequence[str], targets: NDArray[np.float64]
                ) -> tuple[mujoco.MjModel, NDArray[np.float64], int]:
    """IK of ``avatar``'s bodies ``names`` to ``targets`` ``(J, 3)`` m: a rigid fit of the torso joints,
    then every hinge. Returns the scene model, the human qpos ``(70,)`` and the iterations taken."""
    base = build_scene_model(avatar, asset, object_pose)
    q0 = base.key_qpos[0].copy()
    rest = np.array([avatar.joints[avatar.joint_index(n)] - avatar.joints[0] for n in names])
    torso = [i for i, n in enumerate(names) if n in ("pelvis", "left_hip", "right_hip", "spine1", "spine2",
                                                     "spine3", "left_collar", "right_collar", "neck")]
    use = torso if len(torso) >= 3 else list(range(len(names)))
    _, R0, t0 = umeyama(rest[use], targets[use], with_scale=False)
    q0[:3] = t0
    q0[3:7] = mat_to_quat(R0)
    fitter = PoseFitter(base, q0, avatar.joint_names)
    fitter.add_point_targets(targets, np.ones(len(names)), bodies=np.array([base.body(n).id for n in names]))
    fitter.add_prior(PRIOR_WEIGHT_M)
    x = fitter.solve()
    return base, fitter.qpos_of(x)[:70], fitter.iterations


def smplx_to_local_rotations(params: SMPLXParams) -> NDArray[np.float64]:
    """``(22, 3, 3)`` Z-up local rotations of the 22 body joints (root = global orientation):
    ``R_zup = C R_yup C^T``."""
    aa = np.vstack([params.global_orient[None], params.body_pose])
    C = R_ZUP_FROM_YUP
    return C @ axis_angle_to_mat(aa) @ C.T


def hinge_angles_from_rotations(local: NDArray[np.float64], joint_names: Sequence[str]
                                ) -> tuple[dict[str, float], list[str]]:
    """Hinge angles ``{hinge name: rad}`` of local rotations ``(J, 3, 3)`` (joint 0 = root, skipped),
    clipped to the limits; also the names of the hinges that were clipped."""
    angles, clipped = {}, []
    for j, name in enumerate(joint_names):
        if j == 0:
            continue
        spec = JOINT_SPECS[name]
        e = matrix_to_euler(spec.order, local[j])
        for axis, a in zip(spec.order, e):
            lo, hi = spec.range_rad(axis)
            c = float(np.clip(a, lo, hi))
            if abs(c - a) > 1e-9:
                clipped.append(f"{name}_{axis}")
            angles[f"{name}_{axis}"] = c
    return angles, clipped


def compose_from_smplx(params: SMPLXParams, asset, avatar: RiggedAvatar, *, object_pose=None, contacts=None,
                       progress: bool = False) -> ComposeResult:
    """Case (c): SMPL-X parameters -> hinge angles (clipped to limits) -> refit toward the SMPL-X joint
    positions under the limits and without penetration. ``avatar`` should be the SMPL-X avatar built
    with the same betas (any avatar with the SMPL-X skeleton works; the pose is transferred)."""
    bar = progress_bar(total=4, desc="compose (SMPL-X)", enabled=progress)
    local = smplx_to_local_rotations(params)
    angles, clipped = hinge_angles_from_rotations(local, avatar.joint_names)
    root = avatar.joints[0] + R_ZUP_FROM_YUP @ params.transl
    _, targets = forward_kinematics(avatar.parents, avatar.joints, local, root - avatar.joints[0])
    model = build_scene_model(avatar, asset, object_pose)
    q = model.key_qpos[0].copy()
    q[:3] = root
    q[3:7] = mat_to_quat(local[0])
    for name, a in angles.items():
        q[model.jnt_qposadr[model.joint(name).id]] = a
    metrics: dict = {"mode": "smplx", "clipped_hinges": clipped}
    names = list(avatar.joint_names)
    fitter = PoseFitter(model, q, names)
    bodies = np.array([model.body(n).id for n in names])
    if clipped:
        fitter.add_point_targets(targets, np.ones(len(names)), bodies=bodies)
        fitter.add_prior(PRIOR_WEIGHT_M * 0.1)
        q = fitter.qpos_of(fitter.solve())
    metrics["iterations"] = fitter.iterations
    bar.update(1)

    return _finish_joint_targets(avatar, asset, q[:70], object_pose, contacts, names, targets,
                                 PRIOR_WEIGHT_M * 0.1, metrics, bar, model)
