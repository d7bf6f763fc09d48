"""Object silhouette term: mask outlines, the signed distance to them, and its Jacobian."""

from __future__ import annotations

import cv2
import mujoco
import numpy as np
import pytest

from anchorhoi_sim.errors import InputError
from anchorhoi_sim.keypoints.camera import PinholeCamera, look_at_camera
from anchorhoi_sim.track.silhouette import (DISTANCE_PAD, ObjectMasks, batched_sdf, convex_points, inside_terms, mask_distance,
                                            mask_outline, outline_terms, surface_points,
                                            polygon_edges, positive_area, read_object_masks)


def convex_sdf(poly, pts):
    """Signed distance and gradient of points ``(N, 2)`` to one polygon (the batched form, T = 1)."""
    d, grad = batched_sdf(polygon_edges([poly]), pts[None])
    return d[0], grad[0]


def outline_rows(model, data, body, points, poly, K, R, t, scale, sigma, jac):
    """One frame's silhouette rows through the tracker's path (:func:`outline_terms` + ``rows``)."""
    terms = outline_terms(points, ObjectMasks((poly,)), data.xpos[body][None].copy(), data.xmat[body][None].copy(),
                          K, R, t, scale, sigma, jac)
    return terms.rows(model, data, body, 0, jac)


def _square_mask(x0=100, x1=200, y0=80, y1=160, shape=(240, 320)):
    m = np.zeros(shape, np.uint8)
    m[y0:y1, x0:x1] = 255
    return m


def test_outline_of_a_rectangle_follows_its_pixel_edges():
    poly = mask_outline(_square_mask())
    assert poly.shape == (4, 2)
    np.testing.assert_allclose(np.sort(poly[:, 0]), [99.5, 99.5, 199.5, 199.5])
    np.testing.assert_allclose(np.sort(poly[:, 1]), [79.5, 79.5, 159.5, 159.5])
    assert mask_outline(np.zeros((50, 50), np.uint8)) is None


def test_convex_sdf_is_exact_inside_and_outside_with_its_gradient():
    poly = mask_outline(_square_mask())
    pts = np.array([[150.0, 120.0], [90.0, 120.0], [150.0, 170.0], [209.5, 169.5], [100.5, 120.0]])
    d, g = convex_sdf(poly, pts)
    np.testing.assert_allclose(d, [-39.5, 9.5, 10.5, np.hypot(10, 10), -1.0], atol=1e-9)
    np.testing.assert_allclose(g[3], [np.sqrt(0.5), np.sqrt(0.5)], atol=1e-9)
    rng = np.random.default_rng(0)
    q = rng.uniform(0, 300, (300, 2))
    _, g = convex_sdf(poly, q)
    eps = 1e-5
    fd = np.stack([(convex_sdf(poly, q + [eps, 0])[0] - convex_sdf(poly, q - [eps, 0])[0]) / (2 * eps),
                   (convex_sdf(poly, q + [0, eps])[0] - convex_sdf(poly, q - [0, eps])[0]) / (2 * eps)], axis=1)
    assert np.abs(fd - g).max() < 1e-6


@pytest.fixture(scope="module")
def box_scene(tmp_path_factory, hull_cache):
    from anchorhoi_sim.avatar.mannequin import mannequin
    from anchorhoi_sim.demo import bundled_object
    from anchorhoi_sim.model.scene import write_scene
    from anchorhoi_sim.objects import load_object

    out = tmp_path_factory.mktemp("silhouette") / "scene"
    cam = look_at_camera([3.0, -2.2, 1.4], [0.3, 0.0, 0.75], width=640, height=480)
    asset = load_object(bundled_object("box"), cache_dir=hull_cache)
    write_scene(mannequin(), asset, out, camera=cam, object_pose=(np.array([0.6, -0.4, 0.5]),
                                                                   np.array([0.96, 0.1, 0.2, 0.15])))
    return mujoco.MjModel.from_xml_path(str(out / "scene.xml")), cam


def _outline(model, cam, q):
    d = mujoco.MjData(model)
    d.qpos[:] = q
    mujoco.mj_kinematics(model, d)
    mujoco.mj_comPos(model, d)
    return d


def _fd_jacobian(model, q, residuals, eps: float = 1e-6):
    """Central finite differences ``(m, nv)`` of ``residuals(data)`` (posed by :func:`_outline`) at ``q``."""
    cols = []
    for k in range(model.nv):
        dq = np.zeros(model.nv)
        dq[k] = eps
        qp, qm = q.copy(), q.copy()
        mujoco.mj_integratePos(model, qp, dq, 1.0)
        mujoco.mj_integratePos(model, qm, -dq, 1.0)
        cols.append((residuals(_outline(model, None, qp)) - residuals(_outline(model, None, qm))) / (2 * eps))
    return np.stack(cols, axis=1)


def test_outline_rows_vanish_on_the_true_pose_and_match_finite_differences(box_scene):
    model, cam = box_scene
    body = model.body("object").id
    pts = convex_points(model, body)
    assert len(pts) >= 8
    q = model.key("static").qpos.copy()
    d = _outline(model, cam, q)
    xw = d.xpos[body] + pts @ d.xmat[body].reshape(3, 3).T
    u = cam.project(xw)
    poly = positive_area(cv2.convexHull(u.astype(np.float32)).reshape(-1, 2).astype(float))
    r, _ = outline_rows(model, d, body, pts, poly, cam.K, cam.R, cam.t, 1.0, 5.0, False)
    assert np.abs(r).max() < 1e-3                       # the true pose's outline is the mask outline
    q_off = q.copy()
    adr = model.joint("object_root").qposadr[0]
    q_off[adr:adr + 3] += [0.03, -0.02, 0.04]
    d = _outline(model, cam, q_off)
    r, J = outline_rows(model, d, body, pts, poly, cam.K, cam.R, cam.t, 2.0, 5.0, True)
    assert np.abs(r).max() > 0.5
    fd = _fd_jacobian(model, q_off, lambda d: outline_rows(model, d, body, pts, poly, cam.K, cam.R, cam.t,
                                                            2.0, 5.0, False)[0])
    assert np.abs(fd - J).max() < 1e-4 * max(1.0, np.abs(J).max())
    assert np.abs(J[:, :model.nv - 6]).max() == 0.0      # only the object's own dofs move its outline


def test_read_object_masks_by_frame_number_and_one_line_errors(tmp_path):
    cam = PinholeCamera(K=np.array([[300.0, 0, 160], [0, 300.0, 120], [0, 0, 1]]), dist=np.zeros(5),
                        R=np.eye(3), t=np.zeros(3), width=320, height=240)
    root = tmp_path / "masks"
    root.mkdir()
    cv2.imwrite(str(root / "frame_000000000000_mask.png"), _square_mask())
    cv2.imwrite(str(root / "frame_000000000003_mask.png"), _square_mask(120, 220))
    masks = read_object_masks(root, 5, cam)
    assert masks.observed.tolist() == [True, False, False, True, False]
    assert [d is not None for d in masks.distances] == masks.observed.tolist()
    # distance to the nearest mask pixel: 0 on it, 10 px left of the square's left column (x = 100)
    d, _ = masks.distances[0].sample(np.array([[150.0, 120.0], [90.0, 120.0], [0.0, 0.0]]))
    np.testing.assert_allclose(d[:2], [0.0, 10.0], atol=0.05)
    np.testing.assert_allclose(d[2], np.hypot(100, 80), rtol=0.02)     # far past the distance map's crop
    cv2.imwrite(str(root / "frame_000000000001_mask.png"), np.zeros((100, 100), np.uint8))
    with pytest.raises(InputError) as info:
        read_object_masks(root, 5, cam)
    assert "frame_000000000001_mask.png" in str(info.value) and "320x240" in str(info.value)
    assert "\n" not in str(info.value)
    (root / "frame_000000000001_mask.png").write_bytes(b"not a png")
    with pytest.raises(InputError, match="not a readable image"):
        read_object_masks(root, 5, cam)
    with pytest.raises(InputError, match="no .png"):
        read_object_masks(tmp_path, 5, cam)


def test_mask_distance_is_bilinear_with_its_gradient_and_extrapolates_past_its_crop():
    dist = mask_distance(_square_mask())
    rng = np.random.default_rng(1)
    u = rng.uniform([0, 0], [320, 240], (400, 2))
    d, g = dist.sample(u)
    eps = 1e-4
    fd = np.stack([(dist.sample(u + [eps, 0])[0] - dist.sample(u - [eps, 0])[0]) / (2 * eps),
                   (dist.sample(u + [0, eps])[0] - dist.sample(u - [0, eps])[0]) / (2 * eps)], axis=1)
    on_grid_line = (np.abs(u - np.round(u)) < 2 * eps).any(axis=1)       # bilinear: kinks on pixel lines
    assert np.abs(fd - g)[~on_grid_line].max() < 1e-3
    brute = np.hypot(np.maximum(np.maximum(100 - u[:, 0], u[:, 0] - 199), 0),
                     np.maximum(np.maximum(80 - u[:, 1], u[:, 1] - 159), 0))
    near = brute < DISTANCE_PAD                                           # inside the map's crop: exact
    assert np.abs(d - brute)[near].max() < 1.0
    assert (d[~near] >= brute[~near] - 1.0).all() and (d[~near] <= np.sqrt(2) * brute[~near] + 1.0).all()


def test_surface_rows_cost_nothing_inside_the_mask_and_match_finite_differences(box_scene):
    """The one-sided surface rows: zero where the object's surface projects inside its own silhouette,
    positive once it leaves it, with the Jacobian of the object's dofs only."""
    model, cam = box_scene
    body = model.body("object").id
    surface = surface_points(model, body, 128)
    assert surface.shape == (128, 3)
    q = model.key("static").qpos.copy()
    d = _outline(model, cam, q)
    u = cam.project(d.xpos[body] + convex_points(model, body) @ d.xmat[body].reshape(3, 3).T)
    image = np.zeros((cam.height, cam.width), np.uint8)
    cv2.fillConvexPoly(image, np.round(cv2.convexHull(u.astype(np.float32))).astype(np.int32).reshape(-1, 2), 255)
    masks = ObjectMasks((mask_outline(image),), image_size=(cam.width, cam.height),
                        distances=(mask_distance(image),))

    def rows(data, jac):
        terms = inside_terms(surface, masks, data.xpos[body][None].copy(), data.xmat[body][None].copy(),
                             cam.K, cam.R, cam.t, 2.0, 5.0, jac)
        return terms.rows(model, data, body, 0, jac)

    r, _ = rows(d, False)
    assert len(r) == 128 and np.abs(r).max() == 0.0
    q_off = q.copy()
    adr = model.joint("object_root").qposadr[0]
    q_off[adr:adr + 3] += [0.04, -0.03, 0.05]
    r, J = rows(_outline(model, cam, q_off), True)
    assert (r > 0.5).sum() > 10
    fd = _fd_jacobian(model, q_off, lambda d: rows(d, False)[0])
    assert np.abs(fd - J).max() < 1e-3 * max(1.0, np.abs(J).max())
    assert np.abs(J[:, :model.nv - 6]).max() == 0.0


def _boxes(parts, per_face: int = 6):
    """Corners ``(8k, 3)`` and surface samples of axis-aligned boxes ``(centre, half-size)`` (m)."""
    corners, surface = [], []
    grid = np.linspace(-1, 1, per_face)
    a, b = np.meshgrid(grid, grid)
    face = np.stack([a.ravel(), b.ravel()], axis=1)
    for c, h in parts:
        c, h = np.asarray(c, float), np.asarray(h, float)
        corners.append(c + h * np.array([[x, y, z] for x in (-1, 1) for y in (-1, 1) for z in (-1, 1)]))
        for axis in range(3):
            other = [i for i in range(3) if i != axis]
            for sign in (-1, 1):
                p = np.zeros((len(face), 3))
                p[:, axis] = sign
                p[:, other] = face
                surface.append(c + h * p)
    return np.concatenate(corners), np.concatenate(surface)


def _render_boxes(cam, parts, pos, rot):
    """Mask image of the union of boxes ``parts`` at pose ``pos``, ``rot`` (scipy Rotation)."""
    image = np.zeros((cam.height, cam.width), np.uint8)
    for c, h in parts:
        u = cam.project(pos + rot.apply(_boxes([(c, h)])[0]))
        hull = np.round(cv2.convexHull(u.astype(np.float32))).astype(np.int32).reshape(-1, 2)
        cv2.fillConvexPoly(image, hull, 255)
    return image


def test_the_surface_rows_tell_a_quarter_turn_the_convex_outline_cannot():
    """Four posts under a top with one side panel: its convex hull is a cube, the same a quarter-turn
    about the vertical, so the outline rows fit both poses; the surface rows keep only the true one."""
    from scipy.spatial.transform import Rotation

    posts = [((x, y, 0.0), (0.02, 0.02, 0.2)) for x in (-0.18, 0.18) for y in (-0.18, 0.18)]
    parts = posts + [((0, 0, 0.18), (0.2, 0.2, 0.02)), ((0, 0.18, 0.0), (0.2, 0.02, 0.2))]
    corners, surface = _boxes(parts, 3)
    cam = look_at_camera([1.2, -3.0, 1.6], [0.0, 0.0, 0.5], width=1280, height=720)
    pos, true = np.array([0.0, 0.0, 0.5]), Rotation.from_euler("z", 45, degrees=True)
    image = _render_boxes(cam, parts, pos, true)
    masks = ObjectMasks((mask_outline(image),), image_size=(cam.width, cam.height), distances=(mask_distance(image),))

    def costs(rot):
        pose = (pos[None], rot.as_matrix().reshape(1, 9), cam.K, cam.R, cam.t)
        outline = outline_terms(corners, masks, *pose, 1.0, 5.0, False)
        inside = inside_terms(surface, masks, *pose, 1.0, 5.0, False)
        return float((outline.r ** 2).sum()), float((inside.r ** 2).sum())

    outline_true, surface_true = costs(true)
    assert surface_true == 0.0
    for turn in (90, 180, 270):
        outline_turned, surface_turned = costs(Rotation.from_euler("z", 45 + turn, degrees=True))
        assert abs(outline_turned - outline_true) < 0.1        # the same cube to the outline
        assert surface_turned > 50.0                           # the panel on the wrong side leaves the mask


def test_a_chair_turned_in_place_is_followed_by_its_masks():
    """A chair lifted and turned a quarter-turn about the vertical: its convex hull is nearly a box and
    fits the mask's hull at the wrong turn too; the surface rows (the chair's shape inside its mask) keep
    the mask path on the true turn."""
    from scipy.spatial.transform import Rotation

    from anchorhoi_sim.track.mask_path import mask_object_path

    legs = [((x, y, -0.225), (0.02, 0.02, 0.225)) for x in (-0.2, 0.2) for y in (-0.2, 0.2)]
    parts = legs + [((0, 0, 0.02), (0.22, 0.22, 0.02)), ((0, 0.2, 0.27), (0.22, 0.02, 0.23))]
    corners, surface = _boxes(parts, 3)
    cam = look_at_camera([0.0, -3.5, 2.0], [0.0, 0.0, 0.5], width=1280, height=720)
    T = 40
    yaw = np.radians(85.0) * np.clip(np.arange(T) / 20.0, 0, 1)
    pos = np.array([0.0, 0.0, 0.45]) + np.outer(np.clip(np.arange(T) / 10.0, 0, 1), [0.1, 0.0, 0.1])
    rot = Rotation.from_euler("z", yaw[:, None])
    polygons, distances = [], []
    for t in range(T):
        image = _render_boxes(cam, parts, pos[t], rot[t])
        polygons.append(mask_outline(image))
        distances.append(mask_distance(image))
    masks = ObjectMasks(tuple(polygons), image_size=(cam.width, cam.height), distances=tuple(distances))
    path = mask_object_path(corners, masks, pos[0], np.array([1.0, 0, 0, 0]), cam.K, cam.R, cam.t,
                            floor_z=-10.0, surface=surface)
    turned = Rotation.from_quat(path.quat[:, [1, 2, 3, 0]])
    angle = np.degrees((turned * rot.inv()).magnitude())
    assert angle[20:].max() < 4.0, angle.round(1)
    assert np.linalg.norm(path.position - pos, axis=1)[20:].max() < 0.06
    assert path.moving[15:].all()


def test_frames_without_a_mask_lie_between_the_fits_around_them():
    """A segmenter loses frames: the mask path's bridge puts them on the way between the frames fitted
    before and after (position linear in time, rotation on the shorter arc), and holds the first / last
    fit beyond the ends, where the path itself holds the previous pose and jumps."""
    from scipy.spatial.transform import Rotation

    from anchorhoi_sim.track.mask_path import bridge_unfitted, mask_object_path

    P = np.array([[0.0, 0, 0], [9, 9, 9], [9, 9, 9], [0.3, 0, 0], [9, 9, 9]])
    half = Rotation.from_euler("z", 90, degrees=True).as_quat()[[3, 0, 1, 2]]
    Q = np.array([[1.0, 0, 0, 0], [1, 0, 0, 0], [1, 0, 0, 0], -half, [1, 0, 0, 0]])    # -q: the same turn
    fitted = np.array([True, False, False, True, False])
    Pb, Qb = bridge_unfitted(P, Q, fitted)
    np.testing.assert_allclose(Pb[:, 0], [0.0, 0.1, 0.2, 0.3, 0.3])
    yaw = Rotation.from_quat(Qb[:, [1, 2, 3, 0]]).as_euler("xyz", degrees=True)[:, 2]
    np.testing.assert_allclose(yaw, [0.0, 30.0, 60.0, 90.0, 90.0], atol=1e-9)
    np.testing.assert_array_equal(bridge_unfitted(P, Q, np.zeros(5, bool))[0], P)

    parts = [((0, 0, 0), (0.2, 0.15, 0.1))]
    corners, surface = _boxes(parts, 3)
    cam = look_at_camera([0.0, -3.5, 2.0], [0.0, 0.0, 0.5], width=1280, height=720)
    T = 20
    pos = np.array([-0.3, 0.0, 0.6]) + np.outer(np.arange(T) * 0.03, [1.0, 0.0, 0.0])   # carried sideways
    still = Rotation.identity()
    polygons = []
    for t in range(T):
        polygons.append(None if t in (9, 10, 11) else mask_outline(_render_boxes(cam, parts, pos[t], still)))
    masks = ObjectMasks(tuple(polygons), image_size=(cam.width, cam.height))
    path = mask_object_path(corners, masks, pos[0], np.array([1.0, 0, 0, 0]), cam.K, cam.R, cam.t, floor_z=-10.0)
    assert not path.fitted[[9, 10, 11]].any() and path.fitted[[8, 12]].all()
    bridged = path.bridged()[0]
    err = np.linalg.norm(bridged - pos, axis=1)
    assert err[9:12].max() < 0.02, err.round(3)
    assert np.linalg.norm(path.position[11] - pos[11]) > 0.08     # held at frame 8's fit
    steps = np.linalg.norm(np.diff(bridged[7:14], axis=0), axis=1)
    assert steps.max() < 0.045, steps.round(3)               # no stop-and-jump across the gap


def test_the_object_may_be_behind_the_person_where_its_mask_has_a_hole():
    """A box held in front of the torso: the arm across it cuts a hole in its mask. With the person's
    region drawn from the keypoints, a surface point in the hole is inside (the object is behind the
    arm there); a point off the object and off the person still pays its distance."""
    from anchorhoi_sim.track.silhouette import with_person

    mask = _square_mask(100, 220, 60, 180)
    mask[110:130, 100:220] = 0                                   # the forearm's band across the box
    names = ["neck", "rshoulder", "lshoulder", "rhip", "lhip", "relbow", "rwrist"]
    xy = np.array([[160.0, 20.0], [120.0, 25.0], [200.0, 25.0], [130.0, 220.0], [190.0, 220.0],
                   [90.0, 120.0], [230.0, 120.0]])            # 200 px neck-to-hips: 400 px per m
    conf = np.ones(len(names))
    plain = ObjectMasks((mask_outline(mask),), distances=(mask_distance(mask),))
    seen = with_person(plain, xy[None], conf[None], names)
    hole, off = np.array([[160.0, 120.0]]), np.array([[310.0, 230.0]])
    assert plain.distances[0].sample(hole)[0][0] > 5.0
    assert seen.distances[0].sample(hole)[0][0] == 0.0
    assert seen.distances[0].sample(off)[0][0] > 20.0
    lost = with_person(plain, xy[None], np.zeros((1, len(names))), names)       # no torso seen: unchanged
    np.testing.assert_array_equal(lost.distances[0].values, plain.distances[0].values)
