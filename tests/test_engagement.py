"""Contacts over a sequence (engagement frames, widened pairs) and the object's path from its masks."""

from __future__ import annotations

import json

import numpy as np
import pytest

from anchorhoi_sim.contacts import contacts_from_dict, contacts_to_dict
from anchorhoi_sim.engagement import engagement_frame
from anchorhoi_sim.keypoints.camera import look_at_camera
from anchorhoi_sim.track.mask_path import mask_object_path, observed_in_motion
from anchorhoi_sim.track.silhouette import ObjectMasks, positive_area


def test_a_region_engages_where_it_first_touches_else_at_its_closest_approach_within_reach():
    d = np.array([0.40, 0.20, 0.05, 0.008, 0.002, 0.30])
    assert engagement_frame(d, touch_tol=0.01, reach_tol=0.06) == 3
    stops_short = np.array([0.40, 0.10, 0.035, 0.04, 0.30])
    assert engagement_frame(stops_short, touch_tol=0.01, reach_tol=0.06) == 2
    assert engagement_frame(stops_short, touch_tol=0.01, reach_tol=0.03) is None


def test_a_pair_keeps_the_frame_it_was_found_at_through_contacts_json():
    from anchorhoi_sim.contacts import ContactPair, ContactSet

    pair = ContactPair("right_wrist", "right_hand", np.zeros(3), np.array([0, 0, 1.0]), np.ones(3),
                       np.array([0, 0, -1.0]), 0.01, 0.01, 3, 7, frame=42)
    cs = ContactSet((pair,), "carry", ("right_hand",), 0.02, 0.6, 0.35, 0, 512)
    back = contacts_from_dict(json.loads(json.dumps(contacts_to_dict(cs))))
    assert back.pairs[0].frame == 42
    bad = contacts_to_dict(cs)
    bad["pairs"][0]["frame"] = -1
    with pytest.raises(Exception, match="frame must be a non-negative integer"):
        contacts_from_dict(bad)


def _box(half=(0.2, 0.15, 0.12)):
    hx, hy, hz = half
    return np.array([[x, y, z] for x in (-hx, hx) for y in (-hy, hy) for z in (-hz, hz)], float)


def _masks_of(points, positions, cam, hidden=()):
    """Mask outlines of the box at ``positions`` (identity rotation) seen by ``cam``; ``hidden`` frames unobserved."""
    import cv2

    polys = []
    for t, p in enumerate(positions):
        if t in hidden:
            polys.append(None)
            continue
        xc = (points + p) @ np.asarray(cam.R).T + np.asarray(cam.t)
        u = xc[:, :2] / xc[:, 2:] @ np.asarray(cam.K)[:2, :2].T + np.asarray(cam.K)[:2, 2]
        hull = cv2.convexHull(u.astype(np.float32)).reshape(-1, 2).astype(float)
        polys.append(positive_area(hull))
    return ObjectMasks(tuple(polys))


def _ray_angles_deg(fit, truth, cam):
    """``(T,)`` degrees between the camera rays through the fitted and the true positions."""
    eye = -np.asarray(cam.R).T @ np.asarray(cam.t)
    a = (truth - eye) / np.linalg.norm(truth - eye, axis=1, keepdims=True)
    b = (fit - eye) / np.linalg.norm(fit - eye, axis=1, keepdims=True)
    return np.degrees(np.arccos(np.clip((a * b).sum(axis=1), -1, 1)))


def _track(pts, path, cam, hidden=()):
    masks = _masks_of(pts, path, cam, hidden)
    mp = mask_object_path(pts, masks, path[0], np.array([1.0, 0, 0, 0]), np.asarray(cam.K), np.asarray(cam.R),
                          np.asarray(cam.t))
    return masks, mp


def test_the_masks_path_follows_an_object_pushed_along_the_floor_and_says_where_it_moved():
    cam = look_at_camera([0.0, -3.5, 1.3], [0.0, 0.0, 0.5])
    pts = _box()
    T = 30
    path = np.tile([0.0, 0.0, 0.12], (T, 1))
    path[10:, 0] = np.linspace(0.0, 0.6, T - 10)          # slides 0.6 m to the side from frame 10 on
    path[10:, 1] = np.linspace(0.0, 0.4, T - 10)          # and 0.4 m away from the camera
    masks, mp = _track(pts, path, cam, hidden={20})
    err = np.linalg.norm(mp.position - path, axis=1)
    assert err[masks.observed].max() < 0.06 and np.median(err[masks.observed]) < 0.03   # lags in depth
    assert _ray_angles_deg(mp.position, path, cam)[masks.observed].max() < 0.2
    np.testing.assert_allclose(mp.position[20], mp.position[19])     # an unobserved frame holds its pose
    bridged = mp.bridged()[0]                                         # or lies between its neighbours' fits
    np.testing.assert_allclose(bridged[20], 0.5 * (mp.position[19] + mp.position[21]))
    assert np.linalg.norm(bridged[20] - path[20]) < 0.06
    first = int(np.argmax(mp.moving))
    assert 10 < first <= 16 and mp.moving[first:].all() and not mp.moving[:first].any()
    motion = observed_in_motion(mp)
    assert motion[12:28].all() and not motion[:8].any()


def test_a_lifted_object_is_placed_across_the_camera_rays():
    """A lifted box's outline leaves its depth open: its image position (the direction of its ray) is
    what the masks' path must get right, and that it moved."""
    cam = look_at_camera([0.0, -3.5, 1.3], [0.0, 0.0, 0.5])
    pts = _box()
    T = 30
    path = np.tile([0.0, 0.0, 0.12], (T, 1))
    path[10:, 0] = np.linspace(0.0, 0.6, T - 10)
    path[10:, 2] += np.linspace(0.0, 0.3, T - 10)         # lifted 0.3 m while carried sideways
    masks, mp = _track(pts, path, cam)
    assert _ray_angles_deg(mp.position, path, cam).max() < 1.0
    assert mp.moving[14:].all() and not mp.moving[:10].any()


def test_a_resting_object_is_never_called_moving_by_its_masks():
    cam = look_at_camera([0.0, -3.5, 1.3], [0.0, 0.0, 0.5])
    pts = _box()
    T = 20
    path = np.tile([0.1, 0.05, 0.12], (T, 1))
    masks = _masks_of(pts, path, cam)
    start = path[0] + [0.03, 0.0, 0.0]                    # the static pose a few cm off the masks
    mp = mask_object_path(pts, masks, start, np.array([1.0, 0, 0, 0]), np.asarray(cam.K), np.asarray(cam.R),
                          np.asarray(cam.t))
    assert not mp.moving.any()
    assert np.linalg.norm(mp.position - path, axis=1).max() < 0.01


def test_the_grip_score_reads_a_wrist_on_the_outline_as_holding_and_one_far_off_as_let_go():
    from anchorhoi_sim.track.image_contact import grip_score, keypoint_gaps

    square = np.array([[100.0, 100.0], [200.0, 100.0], [200.0, 200.0], [100.0, 200.0]])
    polys = (positive_area(square), positive_area(square), None, positive_area(square))
    xy = np.zeros((4, 2, 2))
    xy[:, 0] = [[150, 150], [210, 150], [210, 150], [400, 150]]     # left wrist: inside, 10 px out, -, far
    conf = np.ones((4, 2))
    conf[:, 1] = 0.0                                                  # right wrist unseen
    gaps = keypoint_gaps(xy, conf, ("lwrist", "rwrist"), ("left_wrist", "right_wrist"), polys)
    np.testing.assert_allclose(gaps[[0, 1, 3], 0], [-50.0, 10.0, 200.0])
    assert np.isnan(gaps[2, 0]) and np.isnan(gaps[:, 1]).all()
    s = grip_score(gaps, np.full(4, 40.0))
    assert s[0, 0] == -1.0 and s[1, 0] < 0 and s[3, 0] == 1.0 and s[2, 0] == 0.0 and (s[:, 1] == 0).all()


@pytest.fixture(scope="module")
def hand_and_box(hull_cache):
    """The mannequin in its rest pose, the bundled box (far away) and the right hand's collision geoms."""
    from anchorhoi_sim import compose as C
    from anchorhoi_sim.avatar.mannequin import mannequin
    from anchorhoi_sim.demo import bundled_object
    from anchorhoi_sim.model.proximity import region_geoms
    from anchorhoi_sim.objects import load_object

    box = load_object(bundled_object("box"), density=500.0, cache_dir=hull_cache)
    far = (np.array([3.0, 3.0, 0.3]), np.array([1.0, 0, 0, 0]))
    model = C.build_scene_model(mannequin(1.75), box, far)
    return model, region_geoms(model, "right_hand")


def _placed(model, q, position):
    q = q.copy()
    q[-7:-4] = position
    return q


def _gap(model, q, geoms):
    import mujoco

    from anchorhoi_sim.model.proximity import closest_points, object_hull_geoms

    d = mujoco.MjData(model)
    d.qpos[:] = q
    mujoco.mj_kinematics(model, d)
    return closest_points(model, d, geoms, object_hull_geoms(model))


def test_a_hand_held_off_the_object_in_depth_slides_along_its_camera_ray_onto_it(hand_and_box):
    """One view fixes where a hand is in the image, not its depth: a hand that the contact-free fit
    holds 10 cm in front of the box (toward an oblique camera) is moved along the camera's ray
    through it onto the face it covers in the image, not straight onto the nearest face (15 degrees
    apart here); where that ray misses the box, the hand moves by its gap, as without a camera."""
    from anchorhoi_sim.engagement import region_shift

    import mujoco

    model, geoms = hand_and_box
    q0 = model.key_qpos[0].copy()
    d = mujoco.MjData(model)
    d.qpos[:] = q0
    mujoco.mj_kinematics(model, d)
    hand = d.xpos[model.body("right_wrist").id].copy()
    eye = hand + np.array([-2.2, 2.2, 0.8])
    u = (hand - eye) / np.linalg.norm(hand - eye)
    side = np.cross(u, [0.0, 0.0, 1.0])
    side /= np.linalg.norm(side)
    q = _placed(model, q0, hand + 0.52 * u + 0.05 * side)
    assert _gap(model, q, geoms)[0] > 0.08
    slid = region_shift(model, q, "right_hand", camera_center=eye)
    nearest = region_shift(model, q, "right_hand")
    assert np.degrees(np.arccos(slid @ u / np.linalg.norm(slid))) < 2.0
    assert np.degrees(np.arccos(nearest @ slid / np.linalg.norm(nearest) / np.linalg.norm(slid))) > 10.0
    moved = q.copy()
    moved[:3] += slid
    assert -0.003 < _gap(model, moved, geoms)[0] <= 1e-6
    # the same box seen from the side: the ray through the hand passes it by
    eye_side = hand - 3.0 * side
    assert np.allclose(region_shift(model, q, "right_hand", camera_center=eye_side), nearest)


def test_a_hand_that_meets_the_object_only_where_it_is_carried_gets_pairs_from_the_carried_motion(hand_and_box,
                                                                                               hull_cache):
    """Without masks the contact-free pass leaves the object at its static pose, so a second hand that
    joins once the first has moved the object never meets it there. Searched again on the motion
    tracked with the first hand's pairs, it engages on the first frame it touches the carried object;
    a region that stays away gets nothing, and the pairs found first are kept."""
    import mujoco

    from anchorhoi_sim.avatar.mannequin import mannequin
    from anchorhoi_sim.contacts import ContactPair, ContactSet
    from anchorhoi_sim.demo import bundled_object
    from anchorhoi_sim.engagement import RegionEngagement, carried_contacts
    from anchorhoi_sim.objects import load_object

    model, geoms = hand_and_box
    q0 = model.key_qpos[0].copy()
    d = mujoco.MjData(model)
    d.qpos[:] = q0
    mujoco.mj_kinematics(model, d)
    hand = d.xpos[model.body("right_wrist").id]
    near = _placed(model, q0, hand + np.array([0.0, -0.3, 0.0]))
    gap, p_hand, p_box, _ = _gap(model, near, geoms)
    touching = _placed(model, q0, near[-7:-4] + (p_hand - p_box))            # moved onto the hand
    assert abs(_gap(model, touching, geoms)[0]) < 2e-3
    T = 10
    carried = np.tile(q0, (T, 1))
    carried[6:] = touching                                 # the first hand brings the box to it at frame 6
    first = ContactPair("left_wrist", "left_hand", np.zeros(3), np.array([0, 0, 1.0]), np.ones(3),
                        np.array([0, 0, -1.0]), 0.0, 0.0, 0, 0, frame=2)
    cs = ContactSet((first,), "carry", ("left_hand", "right_hand", "left_foot"), 0.02, 0.6, 0.35, 0, 128)
    found = [RegionEngagement("left_hand", 2, 0.0, 0.0, 1), RegionEngagement("right_hand", None, np.nan, 0.5),
             RegionEngagement("left_foot", None, np.nan, 1.0)]
    box = load_object(bundled_object("box"), density=500.0, cache_dir=hull_cache)
    out, engaged = carried_contacts(model, carried, cs, found, mannequin(1.75), box.mesh, num_object_points=128)
    assert out.pairs[0] == first
    added = out.pairs[1:]
    assert added and {p.region for p in added} == {"right_hand"} and {p.frame for p in added} == {6}
    right = engaged[1]
    assert right.carried and right.frame == 6 and right.pairs == len(added)
    assert engaged[0] == found[0] and engaged[2] == found[2]       # found first, and never near: as they were
