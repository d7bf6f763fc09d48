"""Compose frame 0 (the static HOI): fit the avatar's scale, root pose and hinge angles, place the
object, remove penetration, and write the scene's ``static`` keyframe.

Three inputs, one solver:

(a) **Multi-view 2D skeletons** + their OpenCV cameras (seed eq. 1). Residual per observed keypoint
    ``k`` in view ``v``: ``sqrt(w_vk) * sigma * e / sqrt(|e|^2 + sigma^2)`` with ``e = Pi_v(p_k) - u_vk``
    (pixels), whose square is ``sigma^2 * rho_GM(|e|)`` -- the Geman–McClure robust reprojection,
    confidence-weighted. ``p_k`` are the model's ``kp_*`` sites. Observed pixels are undistorted once
    (``cv2.undistortPoints``) so the model side is the ideal pinhole with an analytic Jacobian,
    chained with ``mj_jacSite``. Initialisation: keypoints triangulated (confidence-weighted DLT) from
    every view pair, a similarity (Umeyama) fit of the torso sites gives scale, root rotation and
    translation, then a 3D site fit, then the 2D fit.
(b) **3D joints** by SMPL-X name (``static_hoi.json``): IK of the named bodies' ``xpos`` to the
    targets, with the mannequin's bone lengths taken from the skeleton.
(c) **SMPL-X parameters** (``global_orient``, ``body_pose`` axis-angle in SMPL-X's Y-up frame,
    ``transl``, ``betas``): each local rotation ``R_zup = C R_yup C^T`` (``C = R_ZUP_FROM_YUP``) is
    converted to the joint's intrinsic hinge Euler angles and clipped to the limits; then the bodies
    are pulled back toward the unclipped SMPL-X joint positions under the limits.

All fits use ``mujoco.minimize.least_squares`` (Levenberg–Marquardt with box bounds = the hinge
limits) with analytic Jacobians from ``mj_jacSite``/``mj_jac``. Parameters: scale ``s`` (case a),
root translation (m), root rotation as a rotation vector applied in the root frame (rad; its exact
right Jacobian is used), and the 63 hinge angles (rad). A pose prior ``w * q / (hi - lo)`` per hinge
keeps unobserved joints near the rest pose.

**Scale.** While scale is free, the kinematics use the base avatar and the exact identity
``p(s, t, q) = t + s * g(q)`` (all rest offsets of a uniformly scaled avatar scale by ``s``); after
the fit the avatar is rebuilt at the fitted size (the mannequin at height ``s * h``; other avatars
are scaled uniformly about their floor origin) and everything after that uses the rebuilt avatar.

**Penetration.** With the final avatar and the object in place, a body whose feet dip into the floor
is first raised out of it (``metrics["raised_mm"]``; an object its hands place off the floor rises
with it, one standing on the floor stays):
joint targets fix every dof of a foot but its twist about the ankle-toe line, and a refit would
resolve the dip by rolling the ankle onto the sole's edge, either way alike (3D targets rise with
the body; 2D keypoints weigh the raise against their pixels). Then penetration residuals
``w_pen * (d - margin)`` for every human capsule vs object hull / floor pair closer than ``margin``
(signed distance ``d`` from ``mj_geomDistance``, derivative ``n . (J_2 - J_1)``) are added and the fit
is repeated with ``w_pen`` growing until the deepest penetration is below ``PENETRATION_TOL``.

**Object pose**: given (static HOI), or placed from contact keypoints (weighted Kabsch of the
object contact points and normals to the composed human's contact points), then pushed out of the
human along the penetration normals; else stood on the floor in front of the human.
"""

from __future__ import annotations

from anchorhoi_sim.compose.constants import (  # noqa: F401
    DISTANCE_CUTOFF,
    FRONT_GAP,
    MAX_ITER,
    MIN_CONFIDENCE,
    OBJECT_BODY,
    PENETRATION_GROWTH,
    PENETRATION_MARGIN,
    PENETRATION_ROUNDS,
    PENETRATION_TOL,
    PENETRATION_WEIGHT_M,
    PENETRATION_WEIGHT_PX,
    PRIOR_WEIGHT_M,
    PRIOR_WEIGHT_PX,
    REPROJ_SIGMA_PX,
    STATIC_KEY,
    TORSO_KEYPOINTS,
    TRIANGULATED_SIGMA_M,
)
from anchorhoi_sim.compose.fitter import (  # noqa: F401
    PoseFitter,
    right_jacobian_so3,
)
from anchorhoi_sim.compose.geometry import (  # noqa: F401
    body_positions,
    build_scene_model,
    floor_gap,
    penetration_depths,
    project_keypoints,
    rescale_avatar,
    triangulate,
    umeyama,
)
from anchorhoi_sim.keypoints.camera import undistort_pixels  # noqa: F401
from anchorhoi_sim.compose.inputs import (  # noqa: F401
    SMPLXParams,
    StaticHOI,
    parse_object_pose,
    read_smplx_params,
    read_static_hoi,
    smplx_params_from_arrays,
    static_hoi_from_dict,
    static_hoi_to_dict,
)
from anchorhoi_sim.compose.pipelines import (  # noqa: F401
    ComposeResult,
    compose_from_joints,
    compose_from_smplx,
    compose_from_views,
    hinge_angles_from_rotations,
    smplx_to_local_rotations,
)
from anchorhoi_sim.compose.placement import (  # noqa: F401
    object_in_front,
    place_object_from_contacts,
    push_object_out,
)
from anchorhoi_sim.compose.scene_io import (  # noqa: F401
    compose_static_hoi,
    jsonable,
    set_static_keyframe,
    write_composed_scene,
)

__all__ = ['StaticHOI', 'parse_object_pose', 'static_hoi_from_dict', 'static_hoi_to_dict', 'read_static_hoi', 'SMPLXParams', 'smplx_params_from_arrays', 'read_smplx_params', 'right_jacobian_so3', 'PoseFitter', 'rescale_avatar', 'build_scene_model', 'floor_gap', 'penetration_depths', 'project_keypoints', 'body_positions', 'umeyama', 'triangulate', 'undistort_pixels', 'place_object_from_contacts', 'push_object_out', 'object_in_front', 'ComposeResult', 'compose_from_views', 'compose_from_joints', 'smplx_to_local_rotations', 'hinge_angles_from_rotations', 'compose_from_smplx', 'write_composed_scene', 'compose_static_hoi', 'set_static_keyframe']
