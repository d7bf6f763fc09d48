"""Compose (frame 0): multi-view 2D, 3D joints, SMPL-X parameters, penetration, object placement, CLI."""

from __future__ import annotations

import json

import mujoco
import numpy as np
import pytest

from anchorhoi_sim import compose as C
from anchorhoi_sim.avatar.mannequin import mannequin
from anchorhoi_sim.avatar.skeleton import BODY_JOINT_NAMES
from anchorhoi_sim.conventions import R_YUP_FROM_ZUP, R_ZUP_FROM_YUP, mat_to_axis_angle, quat_to_mat
from anchorhoi_sim.demo import bundled_object
from anchorhoi_sim.errors import InputError
from anchorhoi_sim.keypoints.camera import PinholeCamera, look_at_camera
from anchorhoi_sim.keypoints.mapping import keypoint_names
from anchorhoi_sim.keypoints.openpose import KeypointSequence
from anchorhoi_sim.model.joints import JOINT_SPECS, euler_to_matrix
from anchorhoi_sim.model.object import floor_clearance
from anchorhoi_sim.objects import load_object

#: A known pose (hinge name -> rad) inside the limits; ankles, wrists and feet stay at rest since
#: COCO-18 has no keypoint that could see them.
POSE = {"left_hip_y": -0.5, "right_hip_y": 0.2, "left_knee_y": 0.7, "right_knee_y": 0.3, "left_hip_x": 0.15,
        "spine1_y": 0.2, "spine2_y": 0.1, "spine1_z": 0.15, "neck_z": 0.3, "head_y": 0.2,
        "left_shoulder_x": -0.8, "left_shoulder_z": -0.6, "left_elbow_z": -1.0,
        "right_shoulder_x": 0.9, "right_shoulder_z": 0.4, "right_elbow_z": 0.3}


def posed(model: mujoco.MjModel, values: dict[str, float], root=(0.2, -0.1), yaw=0.4) -> np.ndarray:
    q = model.key_qpos[0].copy()
    for name, v in values.items():
        lo, hi = model.jnt_range[model.joint(name).id]
        assert lo <= v <= hi, name
        q[model.jnt_qposadr[model.joint(name).id]] = v
    q[3:7] = [np.cos(yaw / 2), 0, 0, np.sin(yaw / 2)]
    q[0:2] = root
    return q


@pytest.fixture(scope="module")
def box(hull_cache):
    return load_object(bundled_object("box"), density=500.0, cache_dir=hull_cache)


@pytest.fixture(scope="module")
def base():
    return mannequin(1.75)


@pytest.fixture(scope="module")
def truth(box):
    """The 1.68 m mannequin in :data:`POSE`, standing on the floor (not through it), with the box on
    the floor well away from it."""
    avatar = mannequin(1.68)
    model = C.build_scene_model(avatar, box, (np.array([2.0, 1.5, 0.14]), np.array([1.0, 0, 0, 0])))
    return avatar, model, on_floor(model, posed(model, POSE), avatar.joint_names)


def on_floor(model: mujoco.MjModel, q: np.ndarray, joint_names) -> np.ndarray:
    """``q`` with the human raised out of the floor (a pose that dips a foot into it)."""
    q = q.copy()
    q[2] += C.penetration_depths(model, q, joint_names)[1]
    return q


@pytest.fixture(scope="module")
def views(truth):
    """4 views around the subject, 2 px noise, 10% of keypoints dropped (fixed seed)."""
    _, model, q = truth
    target = np.array([0.2, -0.1, 1.0])
    cams = [look_at_camera(target + [3.5 * np.cos(a), 3.5 * np.sin(a), 0.3], target)
            for a in np.deg2rad([0.0, 90.0, 180.0, 270.0]) + 0.3]
    uv = C.project_keypoints(model, q, cams, "COCO18")
    rng = np.random.default_rng(0)
    names = keypoint_names("COCO18")
    seqs = []
    for v in range(len(cams)):
        conf = np.where(rng.random(len(names)) < 0.10, 0.0, 0.9)
        xy = uv[v] + rng.normal(0.0, 2.0, uv[v].shape)
        seqs.append(KeypointSequence("COCO18", names, xy[None], conf[None], ("frame_0",)))
    return seqs, cams


@pytest.fixture(scope="module")
def from_views(views, box, base):
    seqs, cams = views
    return C.compose_from_views(seqs, cams, box, avatar=base,
                                object_pose=(np.array([2.0, 1.5, 0.14]), np.array([1.0, 0, 0, 0])))


@pytest.mark.slow
def test_multiview_recovers_joints_and_scale(from_views, truth, box):
    avatar, model, q = truth
    res = from_views
    fitted = C.build_scene_model(res.avatar, box, res.object_pose)
    names = avatar.joint_names
    err = np.linalg.norm(C.body_positions(fitted, res.qpos, names) - C.body_positions(model, q, names), axis=1)
    assert 1000 * err.mean() < 25.0                                  # MPJPE, mm
    assert abs(res.height / avatar.height - 1) < 0.02                # 1.68 m recovered from a 1.75 m start
    assert abs(res.scale - 1.68 / 1.75) < 0.02
    assert res.metrics["reprojection_px_mean"] < 4.0
    assert res.metrics["penetration_mm"]["floor"] <= 1000 * C.PENETRATION_TOL + 0.5
    lo, hi = fitted.jnt_range[1:64].T
    assert np.all(res.human_qpos[7:] >= lo - 1e-9) and np.all(res.human_qpos[7:] <= hi + 1e-9)


def test_jacobians_match_finite_differences(base, box):
    """Analytic Jacobians (mj_jacSite chained with the projection, GM, right Jacobian of the root
    rotation, mj_geomDistance normals) agree with central differences, penetration pairs included."""
    model = C.build_scene_model(base, box, (np.array([0.25, 0.0, 0.7]), np.array([1.0, 0, 0, 0])))
    q = model.key_qpos[0].copy()
    rng = np.random.default_rng(1)
    q[7:70] = rng.uniform(-0.3, 0.3, 63)
    q[3:7] = np.array([0.9, 0.1, 0.2, 0.3]) / np.linalg.norm([0.9, 0.1, 0.2, 0.3])
    sites = np.array([model.site("kp_" + n).id for n in keypoint_names("COCO18")])
    cam = PinholeCamera(np.array([[900.0, 3.0, 640], [0, 990.0, 360], [0, 0, 1]]), np.zeros(5),
                        look_at_camera([3, 1, 1.3], [0, 0, 1.0]).R, look_at_camera([3, 1, 1.3], [0, 0, 1.0]).t, 1280, 720)
    for fit_scale in (True, False):
        f = C.PoseFitter(model, q, base.joint_names, fit_scale=fit_scale, scale=1.1)
        f.add_reprojection(sites, [cam], np.full((1, 18, 2), 600.0), np.ones((1, 18)))
        f.add_point_targets(np.zeros((18, 3)), np.ones(18), sites=sites, sigma=0.1)
        f.add_point_targets(np.zeros((22, 3)), np.ones(22),
                            bodies=np.array([model.body(n).id for n in base.joint_names]))
        f.add_prior(0.3)
        if not fit_scale:
            f.add_penetration(5.0, margin=0.03)
        x = f.x0()
        x[f._o + 3:f._o + 6] = [0.3, -0.2, 0.5]
        r, J = f.evaluate(x)
        Jn = np.zeros_like(J)
        for i in range(len(x)):
            dx = np.zeros_like(x)
            dx[i] = 1e-6
            Jn[:, i] = (f.evaluate(x + dx)[0] - f.evaluate(x - dx)[0]) / 2e-6
        assert np.abs(J - Jn).max() < 1e-5 * max(1.0, np.abs(Jn).max())
        if not fit_scale:
            assert np.count_nonzero(r[-len(f.terms[-1][1]):]) >= 1     # penetration rows were active


def _joints_of(model, q, names):
    return {n: p.tolist() for n, p in zip(names, C.body_positions(model, q, names))}


@pytest.mark.slow
def test_joints3d_fit_is_near_exact_and_removes_penetration(truth, box):
    avatar, model, q = truth
    joints = _joints_of(model, q, avatar.joint_names)
    far = (np.array([2.0, 1.5, 0.14]), np.array([1.0, 0, 0, 0]))
    res = C.compose_from_joints(joints, box, object_pose=far)
    assert res.metrics["joint_error_mm_mean"] < 3.0
    # Now put the box through the right forearm: the refit must get out of it, staying close.
    d = mujoco.MjData(model)
    d.qpos[:] = q
    mujoco.mj_kinematics(model, d)
    elbow, wrist = d.xpos[model.body("right_elbow").id], d.xpos[model.body("right_wrist").id]
    inside = (np.asarray(0.5 * (elbow + wrist)) + [0.0, 0.0, -0.16], np.array([1.0, 0, 0, 0]))
    hit = C.compose_from_joints(joints, box, object_pose=inside)
    assert hit.metrics["penetration_before_mm"]["object"] > 10.0
    fitted = C.build_scene_model(hit.avatar, box, inside)
    pen_obj, pen_floor = C.penetration_depths(fitted, hit.qpos, avatar.joint_names)
    assert pen_obj <= C.PENETRATION_TOL and pen_floor <= C.PENETRATION_TOL
    # An independent check: MuJoCo's own collision pass finds no human-object contact deeper than 2 mm.
    d = mujoco.MjData(fitted)
    d.qpos[:] = hit.qpos
    mujoco.mj_forward(fitted, d)
    obj = fitted.body("object").id
    depths = [-c.dist for c in d.contact[:d.ncon] if obj in (fitted.geom_bodyid[c.geom1], fitted.geom_bodyid[c.geom2])
              and 0 not in (fitted.geom_bodyid[c.geom1], fitted.geom_bodyid[c.geom2])]
    assert max(depths, default=0.0) <= 0.002 + 1e-4
    assert hit.metrics["joint_error_mm_mean"] < 25.0
    # 12 mm lower, feet through the floor as well: the raise survives the refit that the box forces
    # (its targets rise with the body; against the dipped targets it sank back and twisted an ankle)
    low = q.copy()
    low[2] -= 0.012
    sunk = C.compose_from_joints(_joints_of(model, low, avatar.joint_names), box, object_pose=inside)
    assert sunk.metrics["raised_mm"] > 10.0 and sunk.metrics["penetration_rounds"] >= 1
    assert abs(sunk.qpos[2] - hit.qpos[2]) < 0.002
    ankles = [fitted.jnt_qposadr[fitted.joint(f"right_ankle_{a}").id] for a in "xz"]
    assert np.abs(sunk.qpos[ankles] - hit.qpos[ankles]).max() < 0.02


@pytest.mark.slow
def test_joints3d_mannequin_keeps_the_skeleton_hip_width_and_collars(box):
    """A person whose hips sit closer together (and whose collars sit lower) than the nominal
    skeleton: the mannequin built from the posed joints takes those offsets, so the fit is exact
    (with nominal directions and only the bone lengths the hips were ~20 mm off)."""
    narrow = mannequin(bone_offsets={"left_hip": [0.01, 0.062, -0.104], "right_hip": [0.01, -0.068, -0.110],
                                     "left_collar": [-0.02, 0.08, 0.11], "right_collar": [-0.02, -0.08, 0.11]})
    far = (np.array([2.0, 1.5, 0.14]), np.array([1.0, 0, 0, 0]))
    model = C.build_scene_model(narrow, box, far)
    joints = _joints_of(model, on_floor(model, posed(model, POSE, yaw=1.1), narrow.joint_names), narrow.joint_names)
    res = C.compose_from_joints(joints, box, object_pose=far)
    assert res.metrics["joint_error_mm_max"] < 2.0
    hips = [res.avatar.joint_index(n) for n in ("left_hip", "right_hip")]
    truth_hips = [narrow.joint_index(n) for n in ("left_hip", "right_hip")]
    width = np.linalg.norm(np.subtract(*res.avatar.joints[hips]))
    assert width == pytest.approx(np.linalg.norm(np.subtract(*narrow.joints[truth_hips])), abs=1e-6)
    # the offsets travel with the avatar: a rescaled rebuild is exactly similar
    twice = C.rescale_avatar(res.avatar, 2.0)
    assert np.allclose(twice.joints - twice.joints[0], 2.0 * (res.avatar.joints - res.avatar.joints[0]), atol=1e-9)


def test_a_mannequin_sole_raises_the_ankles_and_reaches_the_floor():
    plain, shod = mannequin(1.7), mannequin(1.7, sole=0.03)
    assert shod.vertices[:, 2].min() == pytest.approx(0.0, abs=1e-9)
    assert np.allclose(shod.joints - plain.joints, [0.0, 0.0, 0.03], atol=1e-9)
    assert shod.source["sole_m"] == 0.03
    with pytest.raises(InputError, match="sole"):
        mannequin(1.7, sole=0.5)


@pytest.mark.slow
def test_joints3d_standing_over_the_floor_get_a_sole(box):
    """Captured joints whose feet stand 30 mm over the floor (shoes, or a capture's own floor): the
    mannequin built from them gets a 30 mm sole, so it stands on the floor at the joints' heights
    (the tracker's grounding pulled such a body 20-30 mm down, and the camera then put it ~100 mm
    farther away); a body well off the floor (a jump) is left alone. The sole travels with the scene."""
    shod = mannequin(1.7, sole=0.03)
    far = (np.array([2.0, 1.5, 0.14]), np.array([1.0, 0, 0, 0]))
    model = C.build_scene_model(shod, box, far)
    q = on_floor(model, posed(model, POSE, yaw=0.4), shod.joint_names)
    res = C.compose_from_joints(_joints_of(model, q, shod.joint_names), box, object_pose=far)
    assert res.metrics["sole_mm"] == pytest.approx(30.0, abs=2.0)
    assert res.metrics["joint_error_mm_max"] < 3.0
    fitted = C.build_scene_model(res.avatar, box, far)
    assert abs(C.floor_gap(fitted, res.qpos, res.avatar.joint_names)) < 0.002
    plain = mannequin(1.7)
    jump = C.build_scene_model(plain, box, far)
    q = on_floor(jump, posed(jump, POSE, yaw=0.4), plain.joint_names)
    q[2] += 0.12
    up = C.compose_from_joints(_joints_of(jump, q, plain.joint_names), box, object_pose=far)
    assert "sole_mm" not in up.metrics and up.avatar.source["sole_m"] == 0.0
    from anchorhoi_sim.avatar.mannequin import mannequin_from_source

    again = mannequin_from_source(res.avatar.source)
    assert np.allclose(again.joints, res.avatar.joints) and np.allclose(again.vertices, res.avatar.vertices)
    twice = C.rescale_avatar(res.avatar, 2.0)
    assert twice.source["sole_m"] == pytest.approx(2 * res.avatar.source["sole_m"])


@pytest.mark.slow
def test_real_static_hoi(real_dir, hull_cache):
    hoi = C.read_static_hoi(real_dir / "static_hoi.json")
    asset = load_object(real_dir / "object.obj", cache_dir=hull_cache)
    res = C.compose_from_joints(hoi.joints3d, asset, object_pose=hoi.object_pose)
    model = C.build_scene_model(res.avatar, asset, res.object_pose)
    names = [n for n in res.avatar.joint_names if n in hoi.joints3d]
    # the capture's right heel dips 13 mm into the mannequin's floor: the body is raised out of it
    raised = res.metrics["raised_mm"] / 1000
    assert 0.005 < raised < 0.02
    targets = np.array([hoi.joints3d[n] for n in names]) + [0.0, 0.0, raised]
    err = np.linalg.norm(C.body_positions(model, res.qpos, names) - targets, axis=1)
    assert 1000 * err.mean() < 2.0 and 1000 * err.max() < 5.0     # the mannequin takes the capture's hip width
    # rounding-level changes of the joints give the same pose (the refit once rolled that ankle onto
    # its edge to lift the heel, either way: 1e-12 m moved the ankle by 60 degrees)
    for seed in range(3):
        rng = np.random.default_rng(seed)
        noisy = {n: np.asarray(p) + rng.normal(0.0, 1e-12, 3) for n, p in hoi.joints3d.items()}
        again = C.compose_from_joints(noisy, asset, object_pose=hoi.object_pose)
        assert np.abs(again.human_qpos[7:] - res.human_qpos[7:]).max() < 1e-4
    pen_obj, _ = C.penetration_depths(model, res.qpos, res.avatar.joint_names)
    assert pen_obj <= 0.005
    assert np.allclose(res.object_pose[0], hoi.object_position)


def _smplx_params(model, q):
    """Root and body-joint rotations in SMPL-X's Y-up frame (``R_yup = C^T R_zup C``) of a scene qpos."""
    rots = []
    for name in BODY_JOINT_NAMES[1:]:
        order = JOINT_SPECS[name].order
        angles = [q[model.jnt_qposadr[model.joint(f"{name}_{a}").id]] for a in order]
        rots.append(R_YUP_FROM_ZUP @ euler_to_matrix(order, np.array(angles)) @ R_ZUP_FROM_YUP)
    return R_YUP_FROM_ZUP @ quat_to_mat(q[3:7]) @ R_ZUP_FROM_YUP, np.array(rots)


@pytest.mark.slow
def test_smplx_parameters_convert_exactly_and_clip(truth, box):
    avatar, model, q = truth
    root, rots = _smplx_params(model, q)
    transl = R_YUP_FROM_ZUP @ (q[:3] - avatar.joints[0])
    params = C.SMPLXParams(mat_to_axis_angle(root), mat_to_axis_angle(rots), transl, None)
    # The conversion itself is exact: R_zup = C R_yup C^T, then each joint's intrinsic Euler order.
    local = C.smplx_to_local_rotations(params)
    angles, clipped = C.hinge_angles_from_rotations(local, avatar.joint_names)
    assert clipped == []
    for name, a in angles.items():
        assert abs(a - q[model.jnt_qposadr[model.joint(name).id]]) < 1e-9, name
    assert np.allclose(local[0], quat_to_mat(q[3:7]), atol=1e-12)
    far = (np.array([2.0, 1.5, 0.14]), np.array([1.0, 0, 0, 0]))
    res = C.compose_from_smplx(params, box, avatar, object_pose=far)
    assert res.metrics["clipped_hinges"] == []
    assert np.allclose(res.human_qpos[3:7] @ q[3:7], 1.0, atol=1e-3) or np.allclose(res.human_qpos[3:7] @ q[3:7], -1.0, atol=1e-3)
    assert res.metrics["penetration_before_mm"]["floor"] < 1.0 and "raised_mm" not in res.metrics
    assert res.metrics["joint_error_mm_mean"] < 1.0
    # The same pose 8 mm lower dips a foot into the floor: the body is raised out of it, back to
    # within 2 mm of where it stood, not bent or twisted out of it.
    dipped = C.SMPLXParams(params.global_orient, params.body_pose, transl - R_YUP_FROM_ZUP @ [0.0, 0.0, 0.008], None)
    low = C.compose_from_smplx(dipped, box, avatar, object_pose=far)
    assert low.metrics["penetration_before_mm"]["floor"] > 7.0
    assert low.metrics["raised_mm"] == pytest.approx(8.0 + 1000 * C.PENETRATION_MARGIN, abs=0.5)
    assert low.metrics["penetration_mm"]["floor"] <= 1000 * C.PENETRATION_TOL
    names = avatar.joint_names
    stood = C.body_positions(C.build_scene_model(avatar, box, far), low.qpos, names)
    assert np.abs(stood - C.body_positions(model, q, names)).max() < 0.002
    # A hyper-extended knee (-0.4 rad about the knee's flexion axis) is clipped to the limit, and the
    # refit keeps the other joints where SMPL-X put them.
    bent = rots.copy()
    knee = BODY_JOINT_NAMES.index("left_knee") - 1
    bent[knee] = R_YUP_FROM_ZUP @ euler_to_matrix("yxz", np.array([-0.4, 0.0, 0.0])) @ R_ZUP_FROM_YUP
    params = C.SMPLXParams(mat_to_axis_angle(root), mat_to_axis_angle(bent), transl, None)
    res = C.compose_from_smplx(params, box, avatar, object_pose=far)
    assert "left_knee_y" in res.metrics["clipped_hinges"]
    fitted = C.build_scene_model(avatar, box, far)
    k = fitted.jnt_qposadr[fitted.joint("left_knee_y").id]
    assert res.qpos[k] >= fitted.jnt_range[fitted.joint("left_knee_y").id][0] - 1e-9
    others = [n for n in avatar.joint_names if n not in ("left_knee", "left_ankle", "left_foot")]
    ref = C.body_positions(model, q, others)
    assert np.abs(C.body_positions(fitted, res.qpos, others) - ref).max() < 0.02


@pytest.mark.slow
def test_object_placed_from_contacts_and_pushed_out(truth, box):
    from anchorhoi_sim import contacts as K
    from anchorhoi_sim.model.human import contact_region_vertices

    avatar, model, _ = truth
    # Hold the box between the palms (arms forward, palms inward); the palms' gap (0.30 m) is narrower
    # than the box (0.32 m), so the box presses ~1 cm into each hand.
    hold = {"left_shoulder_x": np.pi / 2, "left_shoulder_z": -np.pi / 2, "right_shoulder_x": -np.pi / 2,
            "right_shoulder_z": np.pi / 2, "spine1_y": 0.1, "left_knee_y": 0.2}
    q = on_floor(model, posed(model, hold), avatar.joint_names)       # standing on the floor
    d = mujoco.MjData(model)
    d.qpos[:] = q
    mujoco.mj_kinematics(model, d)
    verts, _ = K.posed_human_surface(model, d, avatar)
    regions = contact_region_vertices(avatar)
    center = 0.5 * (verts[regions["left_hand"]].mean(0) + verts[regions["right_hand"]].mean(0))
    pose = (center + quat_to_mat(q[3:7])[:, 0] * 0.03, q[3:7].copy())
    q_hoi = q.copy()
    q_hoi[-7:] = np.concatenate(pose)
    cs = K.extract_contacts(model, q_hoi, avatar, box.mesh, interaction="hold")
    assert set(cs.bodies) == {"left_wrist", "right_wrist"}
    pos, quat = C.place_object_from_contacts(model, q_hoi, cs)
    assert np.linalg.norm(pos - pose[0]) < 0.005
    # The spin about the palm-to-palm axis is pinned only by the extent of the two contact patches.
    assert abs(quat @ pose[1]) > np.cos(np.deg2rad(6) / 2)
    # Composing from 3D joints without an object pose places it from the contacts, then the object
    # is pushed out and the hands are refitted until nothing penetrates.
    res = C.compose_from_joints(_joints_of(model, q, avatar.joint_names), box, contacts=cs)
    assert res.metrics["object_pose_from"] == "from contacts"
    assert res.metrics["penetration_placed_mm"] > 3.0
    fitted = C.build_scene_model(res.avatar, box, res.object_pose)
    assert C.penetration_depths(fitted, res.qpos, avatar.joint_names)[0] <= C.PENETRATION_TOL
    assert np.linalg.norm(res.object_pose[0] - pose[0]) < 0.03
    assert res.metrics["joint_error_mm_mean"] < 15.0
    # Standing on the floor and 8 mm lower, feet through it: the body is raised out of the floor and
    # the box in its hands with it; a box standing on the floor is not (it would float).
    low = q.copy()
    low[2] -= 0.008
    raised = C.compose_from_joints(_joints_of(model, low, avatar.joint_names), box, contacts=cs)
    assert 7.0 < raised.metrics["raised_mm"] < 10.0
    assert np.linalg.norm(raised.object_pose[0] - res.object_pose[0]) < 0.003
    on_the_floor = q_hoi.copy()
    on_the_floor[-5] = -box.mesh.bounds[0][2]                     # upright, its bottom face at z = 0
    assert abs(floor_clearance(model, on_the_floor[None])[0]) < 1e-6
    assert floor_clearance(model, q_hoi[None])[0] > C.PENETRATION_TOL


def test_rescaled_mannequin_is_exactly_similar(base):
    small = C.rescale_avatar(base, 0.96)
    assert np.allclose(small.joints, base.joints * 0.96, atol=1e-9)
    assert abs(small.height - 0.96 * base.height) < 1e-6     # float32 mesh


def test_static_keyframe_rewrite(truth, box, tmp_path):
    from anchorhoi_sim.model.scene import write_scene

    avatar, model, q = truth
    scene = tmp_path / "scene"
    write_scene(avatar, box, scene)
    C.set_static_keyframe(scene, q)
    m = mujoco.MjModel.from_xml_path(str(scene / "scene.xml"))
    assert np.allclose(m.key_qpos[m.key("static").id], q, atol=1e-8)
    before = (scene / "scene.xml").read_bytes()
    with pytest.raises(InputError, match="nq = 77"):
        C.set_static_keyframe(scene, q[:70])
    assert (scene / "scene.xml").read_bytes() == before
    assert sorted(p.name for p in scene.iterdir() if p.name.startswith(".")) == []


@pytest.mark.parametrize("data, words", [
    ({"object": {}}, "expected {'human'"),
    ({"human": {"joints3d": {"pelvis": [0, 0, 1]}}}, "at least 6 body joints"),
    ({"human": {"joints3d": {"pelvis": [0, 0, 1], "tail": [0, 0, 0]}}}, "unknown joint name"),
    ({"human": {"joints3d": {"pelvis": [0, 0, "x"]}}}, "list of 3 numbers"),
    ({"human": {"joints3d": {}}, "world_up": "y"}, "world_up must be 'z'"),
])
def test_static_hoi_validation(tmp_path, data, words):
    path = tmp_path / "static_hoi.json"
    path.write_text(json.dumps(data))
    with pytest.raises(InputError) as info:
        C.read_static_hoi(path)
    assert words in str(info.value) and str(path) in str(info.value) and "\n" not in str(info.value)


def test_static_hoi_object_pose_validation(truth, tmp_path):
    avatar, model, q = truth
    data = {"human": {"joints3d": _joints_of(model, q, avatar.joint_names)},
            "object": {"position": [0, 0, 0], "quaternion_wxyz": [1, 1, 0, 0]}}
    path = tmp_path / "static_hoi.json"
    path.write_text(json.dumps(data))
    with pytest.raises(InputError, match="unit quaternion"):
        C.read_static_hoi(path)


def test_static_hoi_written_reads_back_exactly(truth, tmp_path):
    avatar, model, q = truth
    joints = _joints_of(model, q, avatar.joint_names)
    quat = np.array([0.9, 0.1, -0.3, 0.2]) / np.linalg.norm([0.9, 0.1, -0.3, 0.2])
    path = tmp_path / "static_hoi.json"
    path.write_text(json.dumps(C.static_hoi_to_dict(joints, ([0.5, -0.2, 0.3], quat))))
    hoi = C.read_static_hoi(path)
    assert set(hoi.joints3d) == set(joints)
    for name, x in joints.items():
        np.testing.assert_array_equal(hoi.joints3d[name], np.asarray(x, float))
    np.testing.assert_allclose(hoi.object_quat, quat, atol=1e-15)
    assert C.static_hoi_from_dict(C.static_hoi_to_dict(joints, None)).object_pose is None


def test_smplx_params_file(tmp_path):
    path = tmp_path / "params.npz"
    np.savez(path, global_orient=np.zeros((1, 3)), body_pose=np.zeros((1, 63)), transl=[0, 0.1, 0], betas=np.ones(10))
    p = C.read_smplx_params(path)
    assert p.body_pose.shape == (21, 3) and np.allclose(p.transl, [0, 0.1, 0]) and p.betas.shape == (10,)
    np.savez(path, global_orient=np.zeros(3), body_pose=np.zeros(60), transl=np.zeros(3))
    with pytest.raises(InputError, match="body_pose must hold 63"):
        C.read_smplx_params(path)
    np.savez(path, body_pose=np.zeros(63), transl=np.zeros(3))
    with pytest.raises(InputError, match="missing 'global_orient'"):
        C.read_smplx_params(path)
    (tmp_path / "p.json").write_text(json.dumps({"global_orient": [0, 0, 0], "body_pose": [[0, 0, 0]] * 21,
                                                 "transl": [0, 0, float("nan")]}).replace("NaN", "1e999"))
    with pytest.raises(InputError, match="transl contains NaN or infinite"):
        C.read_smplx_params(tmp_path / "p.json")


def _cli(argv):
    import anchorhoi_sim.cli as cli

    return cli.main(argv)


def test_cli_compose_static_hoi(truth, tmp_path, capsys):
    avatar, model, q = truth
    hoi = {"human": {"joints3d": _joints_of(model, q, avatar.joint_names)},
           "object": {"position": [2.0, 1.5, 0.14], "quaternion_wxyz": [1, 0, 0, 0]}}
    path = tmp_path / "static_hoi.json"
    path.write_text(json.dumps(hoi))
    out = tmp_path / "scene"
    args = ["compose", "--static-hoi", str(path), "--object", str(bundled_object("box")), "--out", str(out)]
    assert _cli(args) == 0
    printed = capsys.readouterr().out
    assert "joint error" in printed and "raised" not in printed       # it stands on the floor
    m = mujoco.MjModel.from_xml_path(str(out / "scene.xml"))
    qk = m.key_qpos[m.key("static").id]
    err = np.linalg.norm(C.body_positions(m, qk, avatar.joint_names) - C.body_positions(model, q, avatar.joint_names),
                         axis=1)
    assert 1000 * err.mean() < 3.0
    assert np.allclose(qk[-7:], [2.0, 1.5, 0.14, 1, 0, 0, 0])
    manifest = json.loads((out / "anchorhoi_sim.json").read_text())
    assert manifest["compose"]["mode"] == "joints3d" and manifest["avatar"]["bone_lengths"]
    assert manifest["avatar"]["bone_offsets"]["left_hip"]
    # --collision reaches the written scene: the default is hulls (meshes), 'primitive' gives no human mesh
    prim = tmp_path / "scene_primitive"
    assert _cli([*args[:-1], str(prim), "--collision", "primitive"]) == 0
    capsys.readouterr()
    def human_mesh_geoms(scene):
        mm = mujoco.MjModel.from_xml_path(str(scene / "scene.xml"))
        root = mm.body("pelvis").id
        return sum(1 for g in range(mm.ngeom) if mm.body_rootid[mm.geom_bodyid[g]] == mm.body_rootid[root]
                   and mm.geom_contype[g] | mm.geom_conaffinity[g] and mm.geom_type[g] == mujoco.mjtGeom.mjGEOM_MESH)
    assert human_mesh_geoms(out) > 10 and human_mesh_geoms(prim) == 0
    # The contacts command rebuilds the same avatar from the manifest (bone lengths) without options.
    assert _cli(["contacts", "--scene", str(out), "--interaction", "hold",
                              "--out", str(tmp_path / "c.json")]) == 0
    # Existing output is not overwritten; bad input is one line, exit 2, nothing written.
    assert _cli(args) == 2
    assert "--overwrite" in capsys.readouterr().err
    bad = tmp_path / "bad"
    (tmp_path / "hoi_bad.json").write_text('{"human": {"joints3d": {"pelvis": [0, 0, 1]}}}')
    assert _cli(["compose", "--static-hoi", str(tmp_path / "hoi_bad.json"), "--object",
                              str(bundled_object("box")), "--out", str(bad)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "hoi_bad.json" in err and not bad.exists()
    assert _cli(["compose", "--views", str(tmp_path), str(tmp_path), "--cameras", str(path),
                              "--object", str(bundled_object("box")), "--out", str(bad)]) == 2
    assert "one camera file per view" in capsys.readouterr().err and not bad.exists()
    assert _cli(["compose", "--object", str(bundled_object("box")), "--out", str(bad)]) == 2
    assert "one of the arguments" in capsys.readouterr().err
    assert _cli(["compose", "--help"]) == 0
    text = capsys.readouterr().out
    for option in ("--static-hoi", "--views", "--cameras", "--smplx-params", "--frame", "--no-fit-scale",
                   "--object-pose", "--contacts", "--camera", "--object", "--avatar", "--out", "--overwrite"):
        assert option in text
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".") and "partial" in p.name]


def test_undistortion_inverts_the_camera_model():
    cam = look_at_camera([3.0, 1.0, 1.4], [0.0, 0.0, 1.0])
    cam = PinholeCamera(np.array([[1000.0, 2.0, 630], [0, 1010.0, 370], [0, 0, 1]]),
                        np.array([-0.12, 0.03, 0.001, -0.002, 0.0]), cam.R, cam.t, 1280, 720)
    pts = np.random.default_rng(2).uniform([-0.5, -0.5, 0.2], [0.5, 0.5, 1.8], (50, 3))
    ideal = cam.project_undistorted(pts)
    assert np.abs(C.undistort_pixels(cam, cam.project(pts)) - ideal).max() < 1e-3       # pixels
    # Triangulation from undistorted pixels of two such cameras recovers the points.
    cam2 = PinholeCamera(cam.K, cam.dist, look_at_camera([0.5, 3.0, 1.2], [0, 0, 1.0]).R, look_at_camera([0.5, 3.0, 1.2], [0, 0, 1.0]).t,
                         1280, 720)
    uv = np.stack([C.undistort_pixels(c, c.project(pts)) for c in (cam, cam2)])
    X, _ = C.triangulate([cam, cam2], uv, np.ones((2, len(pts))))
    assert np.abs(X - pts).max() < 1e-5
