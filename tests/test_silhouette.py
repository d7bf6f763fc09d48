"""Object silhouette term: mask outlines, the signed distance to them, and its Jacobian."""

from __future__ import annotations

import cv2
import mujoco
import numpy as np
import pytest

from anchorhoi_sim.errors import InputError
from anchorhoi_sim.keypoints.camera import PinholeCamera, look_at_camera
from anchorhoi_sim.track.silhouette import (ObjectMasks, batched_sdf, convex_points, mask_outline, outline_terms,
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
    eps = 1e-6
    fd = np.zeros_like(J)
    for k in range(model.nv):
        dq = np.zeros(model.nv)
        dq[k] = eps
        qp, qm = q_off.copy(), q_off.copy()
        mujoco.mj_integratePos(model, qp, dq, 1.0)
        mujoco.mj_integratePos(model, qm, -dq, 1.0)
        rp, _ = outline_rows(model, _outline(model, cam, qp), body, pts, poly, cam.K, cam.R, cam.t, 2.0, 5.0, False)
        rm, _ = outline_rows(model, _outline(model, cam, qm), body, pts, poly, cam.K, cam.R, cam.t, 2.0, 5.0, False)
        fd[:, k] = (rp - rm) / (2 * eps)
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
