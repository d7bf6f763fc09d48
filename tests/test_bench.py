"""Benchmark pieces: scripted ground truth keeps contacts, rendering is deterministic, metrics are right."""

from __future__ import annotations

import numpy as np
import pytest

from anchorhoi_sim.bench.report import f1, macro_f1, pose_errors, procrustes, rotation_error_deg


def _tracked_draw(name, seed, scenario):
    """Scenario ``name`` (150 frames, the session's shared one), its keypoints rendered with noise draw
    ``seed``, and the track: ``(scenario, keypoints, TrackResult)``."""
    from anchorhoi_sim.bench.render import render_keypoints
    from anchorhoi_sim.track.run import build_problem, track

    sc = scenario(name, 150)
    seq, _ = render_keypoints(sc.model, sc.qpos, sc.camera, seed=seed)
    return sc, seq, track(build_problem(sc.model, sc.camera, "COCO18", seq.xy, seq.conf, sc.contacts), progress=False)


def test_metrics_on_known_values():
    rng = np.random.default_rng(0)
    G = rng.normal(size=(4, 22, 3))
    assert pose_errors(G, G) == pytest.approx((0.0, 0.0), abs=1e-9)
    shifted = G + np.array([0.1, 0, 0])              # a global shift is removed by root alignment
    assert pose_errors(shifted, G)[0] < 1e-9
    R = np.array([[0, -1, 0], [1, 0, 0], [0, 0, 1.0]])
    np.testing.assert_allclose(procrustes(2 * G[0] @ R.T, G[0]), G[0], atol=1e-9)
    assert f1(np.array([[1, 0], [1, 1]]), np.array([[1, 0], [0, 1]])) == pytest.approx(0.8)
    truth = np.array([1, 1, 1, 1, 0, 0])
    assert f1(np.ones(6, np.uint8), truth) == pytest.approx(0.8)        # "always engaged" looks good ...
    assert macro_f1(np.ones(6, np.uint8), truth) == pytest.approx(0.4)  # ... but not on the macro F1
    assert macro_f1(truth, truth) == pytest.approx(1.0)
    q = np.array([[1.0, 0, 0, 0]])
    qz = np.array([[np.cos(np.pi / 8), 0, 0, np.sin(np.pi / 8)]])
    assert rotation_error_deg(q, qz)[0] == pytest.approx(45.0)


@pytest.mark.slow
def test_push_scenario_ground_truth_and_rendering(scenario):
    from anchorhoi_sim.bench.render import render_keypoints
    from anchorhoi_sim.track.run import build_problem
    from anchorhoi_sim.track.residuals import evaluate

    sc = scenario("push", 20)
    assert sc.qpos.shape == (20, sc.model.nq)
    assert sc.labels[0].all() and not sc.labels[-1].any()       # engages then releases
    a, info = render_keypoints(sc.model, sc.qpos, sc.camera, seed=3)
    b, _ = render_keypoints(sc.model, sc.qpos, sc.camera, seed=3)
    assert np.array_equal(a.xy, b.xy) and np.array_equal(a.conf, b.conf)
    assert (a.conf[0] > 0).any()
    prob = build_problem(sc.model, sc.camera, "COCO18", a.xy, a.conf, sc.contacts)
    ev = evaluate(prob, sc.qpos, jac=False)
    assert ev.contact_dist[0].max() < 0.01                       # frame 0 = static HOI, in contact
    assert ev.pen_depth.max() < 0.02


def test_real_capture_inputs_present(real_dir):
    from anchorhoi_sim.keypoints.camera import read_camera
    from anchorhoi_sim.keypoints.openpose import read_openpose_dir

    cam = read_camera(real_dir / "camera.json")
    seq = read_openpose_dir(real_dir / "keypoints", width=cam.width, height=cam.height)
    gt = np.load(real_dir / "gt.npz")
    assert seq.num_frames == gt["joints"].shape[0]


@pytest.mark.slow
def test_real_capture_is_tracked_and_the_box_follows_the_hand(real_dir, tmp_path, cache_home):
    """The real capture through the user's commands, without masks: the person walks up to the box, so
    the right hand's pairs come from the frame it reaches the box (not the static HOI); root-aligned
    MPJPE <= 60 mm, and the box, which is never observed, follows the hand that drags it about 1.2 m
    (left where it stood it would be 784 mm off on average); the hand's labels match the capture's."""
    from anchorhoi_sim.bench.real import bench_real

    row = bench_real(real_dir, workdir=tmp_path, cache_dir=cache_home, progress=False)
    assert row["status"] == "ok" and row["notes"].startswith("right_wrist")
    assert row["mpjpe"] <= 60.0
    assert row["obj_pos"] <= 100.0
    assert row["obj_rot"] <= 20.0
    assert row["f1"] >= 0.9


@pytest.mark.slow
def test_carry_ground_truth_keeps_contacts_on_engaged_frames(scenario):
    from anchorhoi_sim.track.residuals import evaluate
    from anchorhoi_sim.track.run import build_problem

    sc = scenario("carry", 40)
    assert sc.labels[0].all() and not sc.labels[-1].any()       # engages then releases
    T = len(sc.qpos)
    prob = build_problem(sc.model, sc.camera, "COCO18", np.zeros((T, 18, 2)), np.zeros((T, 18)), sc.contacts)
    ev = evaluate(prob, sc.qpos, jac=False)
    col = {g: i for i, g in enumerate(sc.groups)}
    eng = np.stack([sc.labels[:, col[c.body]] for c in sc.contacts], axis=1).astype(bool)
    assert ev.contact_dist[eng].max() < 0.005                    # hands really hold the box
    assert ev.pen_depth.max() < 0.005
    lifted = sc.qpos[:, -5].max() - sc.qpos[0, -5]
    assert lifted > 0.5                                          # the box is lifted off the floor


@pytest.mark.slow
def test_carry_ground_truth_holds_each_hand_rigidly_to_the_box(scenario):
    """While a hand holds the box its whole pose stays fixed in the box frame (no pivoting about the
    contact point, which no body keypoint would see)."""
    import mujoco

    sc = scenario("carry", 40)
    m, d = sc.model, mujoco.MjData(sc.model)
    ob = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, "object")
    for g, body in enumerate(sc.groups):
        b = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, body)
        held = np.flatnonzero(sc.labels[:, g])
        assert len(held) > 20
        poses = []
        for t in held:
            d.qpos[:] = sc.qpos[t]
            mujoco.mj_kinematics(m, d)
            Ro = d.xmat[ob].reshape(3, 3)
            poses.append((Ro.T @ (d.xpos[b] - d.xpos[ob]), Ro.T @ d.xmat[b].reshape(3, 3)))
        p0, R0 = poses[0]
        assert max(np.linalg.norm(p - p0) for p, _ in poses) < 0.002            # m
        cos = [(np.trace(R0.T @ R) - 1) / 2 for _, R in poses]
        assert np.degrees(np.arccos(np.clip(min(cos), -1, 1))) < 1.0          # degrees


@pytest.mark.slow
def test_tracking_the_same_problem_twice_gives_the_same_motion(scenario):
    """Rows set up for the final solve (balance, drag heading, object level) do not leak into the
    next track of the same problem object."""
    from anchorhoi_sim.bench.render import render_keypoints
    from anchorhoi_sim.track.run import build_problem, track

    sc = scenario("carry", 40)
    seq, _ = render_keypoints(sc.model, sc.qpos, sc.camera)
    prob = build_problem(sc.model, sc.camera, "COCO18", seq.xy, seq.conf, sc.contacts)
    res = track(prob, progress=False)
    assert res.problem.balance is not None and res.problem.balance.any()   # the final solve had balance rows
    assert prob.balance is None and prob.stance is None                     # on its copy, not on prob
    assert np.array_equal(track(prob, progress=False).qpos, res.qpos)


@pytest.mark.slow
def test_a_carried_box_is_tracked_level(scenario):
    """Two hands at a box's sides leave its swing about the line through them unobserved: the box is
    carried upright (level rows on every frame after it is first moved; without them it pitched by up
    to 8.5 degrees while held)."""
    import mujoco

    sc, _, res = _tracked_draw("carry", 0, scenario)
    m, d = sc.model, mujoco.MjData(sc.model)
    ob = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, "object")
    held = np.flatnonzero(res.labels.any(axis=1) & (sc.qpos[:, -5] > sc.qpos[0, -5] + 0.1))    # lifted
    assert len(held) > 40
    tilt = []
    for t in held:
        d.qpos[:] = res.qpos[t]
        mujoco.mj_kinematics(m, d)
        tilt.append(np.degrees(np.arccos(min(1.0, d.xmat[ob][8]))))
    assert max(tilt) < 2.0


@pytest.mark.slow
@pytest.mark.regression
def test_sitting_back_down_is_tracked_and_labelled_seated(scenario):
    """Sit, stand up, sit back down, on a keypoint noise draw that exposes two traps: a straightening
    knee extrapolated past its bound, where a sweep that takes no step from the infeasible prediction
    would freeze on it (the hip then never seated again), and an engaged hypothesis dominated by the
    hips pulled 35 cm down onto the seat while standing, which stays unconverged where the person
    sits back down unless support contacts plainly apart are let go."""
    from anchorhoi_sim.bench.runner import score

    sc, _, res = _tracked_draw("sit", 2, scenario)
    seated_again = np.flatnonzero(sc.labels.all(axis=1))[-20:]
    assert seated_again[0] > 100
    assert res.labels[seated_again].all()
    s = score(res.problem, sc.model, res.qpos, sc.qpos, res.labels, sc.labels)
    assert s["mpjpe"] < 50.0 and s["label_f1"] > 0.9 and s["contact_ok"] > 95.0


@pytest.mark.slow
def test_bench_scenario_takes_the_noise_draw_and_leaves_no_scratch_behind(tmp_path, monkeypatch, hull_cache):
    import tempfile

    from anchorhoi_sim.bench.runner import bench_scenario

    monkeypatch.setattr(tempfile, "tempdir", str(tmp_path))
    kw = dict(baselines=False, repeat=1, progress=False, cache_dir=hull_cache)
    kept = tmp_path / "kept"
    a, _ = bench_scenario("push", 12, workdir=kept, **kw)
    assert (kept / "run" / "motion.npz").is_file()        # a directory the caller names is kept
    b, _ = bench_scenario("push", 12, noise_seed=1, **kw)
    assert list(tmp_path.iterdir()) == [kept]             # the scratch directory is gone
    assert a["mpjpe"] != b["mpjpe"] and np.isfinite([a["mpjpe"], b["mpjpe"]]).all()


@pytest.mark.slow
def test_bench_baselines_run_on_the_final_objective_and_report_where_they_end(hull_cache):
    from anchorhoi_sim.bench.runner import bench_scenario

    row, base = bench_scenario("push", 12, repeat=1, progress=False, cache_dir=hull_cache, adam_iterations=30,
                               scipy_frames=2)
    methods = [b["method"] for b in base]
    assert methods == ["LM (ours)", "LM from ground truth", "Adam-30", "LM (ours, reduced)", "scipy trf FD (reduced)"]
    ours, truth, adam = base[:3]
    # the baseline LM run is the tracked motion's own final solve (before the skin clearance pass):
    # same start, same objective, same motion
    assert ours["mpjpe"] == pytest.approx(row["solve_mpjpe"]) and ours["obj_pos"] == pytest.approx(row["solve_obj_pos"])
    assert truth["loss_ratio"] == pytest.approx(truth["cost"] / ours["cost"])
    assert adam["loss_ratio"] > 1.0                       # 30 Adam steps do not reach LM's minimum
    for b in (ours, truth, adam):
        assert np.isfinite([b["mpjpe"], b["obj_pos"], b["cost"], b["seconds"]]).all() and b["seconds"] > 0


@pytest.mark.slow
@pytest.mark.regression
def test_carry_with_dropped_frames_during_the_lift_keeps_its_contact_labels(scenario):
    """Carry on a noise draw whose frames 36, 38 and 39 are dropped while the box is lifted: frame 40
    minus the held frame 39 is three frames of motion, and a sweep that took it as one frame's
    velocity would send a hand off and the contact labels would let go of the box for good."""
    from anchorhoi_sim.bench.runner import score

    sc, seq, res = _tracked_draw("carry", 10, scenario)
    assert not seq.conf[[36, 38, 39]].any()
    s = score(res.problem, sc.model, res.qpos, sc.qpos, res.labels, sc.labels)
    assert s["label_f1"] > 0.9 and s["contact_ok"] > 95.0 and s["obj_pos"] < 100.0


@pytest.mark.slow
@pytest.mark.regression
def test_carry_put_down_does_not_lean_the_body_along_the_camera_rays(scenario):
    """Carry on a noise draw where a per-frame sweep can let the body lean toward the camera while the
    box is put down (every frame's keypoints fit to 3-5 px either way, and each frame's lean goes on
    to the next through the prediction), half a metre along the rays with the feet planted. Standing
    on both feet, the sweep keeps the centre of mass over them."""
    import mujoco

    from anchorhoi_sim.bench.report import body_positions
    from anchorhoi_sim.bench.runner import score

    sc, _, res = _tracked_draw("carry", 14, scenario)
    m = sc.model
    pelvis = [mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, "pelvis")]
    off = np.linalg.norm(body_positions(m, res.qpos, pelvis)[0] - body_positions(m, sc.qpos, pelvis)[0], axis=2)
    assert off[95:].max() < 0.35
    assert score(res.problem, m, res.qpos, sc.qpos, res.labels, sc.labels)["mpjpe"] < 60.0


@pytest.mark.slow
@pytest.mark.regression
def test_a_box_at_rest_is_not_released_by_keypoint_noise_before_it_is_lifted(scenario):
    """The box rests until frame 23. On these draws the hands' keypoints wobble by 3 px noise alone
    enough to end a too-eager rest detection well before the lift, and the box would then rise early
    with the hands' depth error."""
    from anchorhoi_sim.bench.render import render_keypoints
    from anchorhoi_sim.track.labels import object_rest_frames
    from anchorhoi_sim.track.run import build_problem

    sc = scenario("carry", 150)
    a = int(sc.model.jnt_qposadr[sc.model.body_jntadr[sc.model.body("object").id]])
    lifted = int(np.argmax(np.linalg.norm(sc.qpos[:, a:a + 3] - sc.qpos[0, a:a + 3], axis=1) > 1e-3))
    for seed in (3, 8, 14):
        seq, _ = render_keypoints(sc.model, sc.qpos, sc.camera, seed=seed)
        rest = object_rest_frames(build_problem(sc.model, sc.camera, "COCO18", seq.xy, seq.conf, sc.contacts))
        assert lifted - 1 <= rest <= lifted + 4, (seed, rest, lifted)
