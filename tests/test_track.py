"""Tracking: analytic Jacobians vs finite differences per block, determinism, zero-confidence input,
banded solver, CLI run directory."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

mujoco = pytest.importorskip("mujoco")

from anchorhoi_sim.keypoints.camera import look_at_camera
from anchorhoi_sim.track.problem import ContactPair
from anchorhoi_sim.track.residuals import evaluate, jacobian_fd_error
from anchorhoi_sim.track.run import build_problem, static_qpos
from anchorhoi_sim.track.banded import block_cholesky_solve
from anchorhoi_sim.track.solver import levenberg_marquardt


@pytest.fixture(scope="module")
def scene(tmp_path_factory, hull_cache):
    from anchorhoi_sim.avatar.mannequin import mannequin
    from anchorhoi_sim.objects import load_object
    from anchorhoi_sim.demo import bundled_object
    from anchorhoi_sim.model.scene import write_scene

    out = tmp_path_factory.mktemp("track") / "scene"
    cam = look_at_camera([3.0, -2.2, 1.4], [0.3, 0.0, 0.75])
    asset = load_object(bundled_object("box"), cache_dir=hull_cache)
    # box held against the left hand so that contact and penetration rows are active
    write_scene(mannequin(), asset, out, camera=cam, object_pose=(np.array([0.0, 0.95, 1.43]),
                                                                   np.array([0.96, 0.1, 0.2, 0.15])))
    return out, mujoco.MjModel.from_xml_path(str(out / "scene.xml")), cam


def _problem(model, cam, T=3, seed=0, conf=None):
    rng = np.random.default_rng(seed)
    q = np.tile(static_qpos(model), (T, 1))
    q[:, 7:70] += rng.normal(0, 0.05, (T, 63))
    q[:, 3:7] += rng.normal(0, 0.05, (T, 4))
    q[:, 73:77] += rng.normal(0, 0.05, (T, 4))
    for t in range(T):
        mujoco.mj_normalizeQuat(model, q[t])
    xy = rng.uniform(300, 900, (T, 18, 2))
    c = rng.uniform(0.3, 1.0, (T, 18)) if conf is None else conf
    pairs = [ContactPair("left_wrist", np.array([0.0, 0.09, 0.0]), np.array([0.0, -0.16, 0.05])),
             ContactPair("right_wrist", np.array([0.0, -0.09, 0.0]), np.array([0.1, 0.16, 0.0]))]
    prob = build_problem(model, cam, "COCO18", xy, c, pairs, {"static": 1e2, "prior": 3.0})
    return prob, q


#: Every term id, with the weights (flat names) that switch its rows on where the defaults leave them off.
JACOBIAN_TERMS = {"keypoints": {}, "contact": {}, "penetration": {}, "accel": {}, "velocity": {}, "prior": {},
                  "static": {}, "ground": {}, "stance": {}, "object_support": {}, "foot_flat": {},
                  "drag_heading": {}, "object_level": {}, "balance": {"balance_radius": 0.0}, "held": {},
                  "pelvis_roll": {"pelvis_roll": 1e3}}


@pytest.mark.parametrize("term", list(JACOBIAN_TERMS))
def test_term_jacobian_matches_finite_differences(scene, term):
    _, model, cam = scene
    prob, q = _problem(model, cam)
    prob.settings = prob.settings.with_weights(**JACOBIAN_TERMS[term])
    prob.stance = np.array([[1.0, 0.5], [0.0, 1.0]])
    prob.foot_ground = np.array([[1.0, 0.0], [0.5, 1.0], [1.0, 1.0]])
    prob.object_support = np.array([1.0, 0.0, 0.7])
    prob.drag_heading = np.array([0.4, np.nan, -2.9])       # frame 2: the yaw error wraps past pi
    prob.object_level = np.array([1.0, 0.0, 0.6])
    prob.balance = np.array([1.0, 0.0, 0.8])
    prob.balance_object = np.array([False, False, True])      # frame 2: the held box's mass counts
    prob.held = np.array([1.0, 0.4])                          # the box held in both hands throughout
    if term == "object_support":
        q[:, -5] -= 1.25                 # the box down near the floor (the distance query is capped at 1 m)
    ev = evaluate(prob, q, jac=False, terms=(term,))
    assert ev.costs[term] > 0, f"{term} rows must be active in the test configuration"
    assert jacobian_fd_error(prob, q, (term,)) < 1e-5


def test_balance_rows_pull_a_lean_over_planted_feet_only_where_they_apply(scene):
    from anchorhoi_sim.track.balance import balance_frames

    _, model, cam = scene
    prob, _ = _problem(model, cam, T=2)
    q = np.tile(static_qpos(model), (2, 1))
    prob.balance, prob.balance_object = np.ones(2), np.zeros(2, bool)
    assert evaluate(prob, q, jac=False, terms=("balance",)).costs["balance"] == 0.0   # upright: free
    for name, v in (("spine1_y", 0.5), ("spine2_y", 0.4), ("left_shoulder_z", -1.3), ("right_shoulder_z", 1.3)):
        q[:, model.joint(name).qposadr[0]] = v                  # bent forward, arms out
    lean = evaluate(prob, q, jac=False, terms=("balance",)).costs["balance"]
    assert lean > 1.0
    prob.balance = np.array([1.0, 0.0])
    assert evaluate(prob, q, jac=False, terms=("balance",)).costs["balance"] == pytest.approx(lean / 2)
    # frames: both feet planted on both sides, no other support, not within 15 frames of a change
    stance = np.ones((59, 2))
    stance[40, 1] = 0.0                                          # the right foot steps over [40, 41]
    supported = np.arange(60) < 10                               # seated until frame 10
    w = balance_frames(stance, supported)
    assert not w[:25].any() and w[25:40].all() and not w[40:42].any() and w[42:].all()


def test_a_still_foot_is_pulled_flat_and_a_swinging_one_is_left_alone(scene):
    _, model, cam = scene
    prob, _ = _problem(model, cam, T=2)
    q = np.tile(static_qpos(model), (2, 1))
    q[:, model.joint("left_ankle_x").qposadr[0]] += 0.4          # left sole tilted ~23 degrees
    prob.foot_ground = np.array([[1.0, 1.0], [0.0, 1.0]])        # frame 1: the left foot swings
    ev = evaluate(prob, q, jac=False, terms=("foot_flat",))
    flat = evaluate(prob, np.tile(static_qpos(model), (2, 1)), jac=False, terms=("foot_flat",))
    assert flat.costs["foot_flat"] < 1e-12 < ev.costs["foot_flat"]   # the rest stance is flat
    swing = dataclasses.replace(prob, foot_ground=np.array([[0.0, 1.0], [0.0, 1.0]]))
    assert evaluate(swing, q, jac=False, terms=("foot_flat",)).costs["foot_flat"] < 1e-12
    only_flat = prob.settings.with_weights(keypoints=0.0, contact=0.0, prior=0.0, prior_ends=0.0, static=0.0)
    sol = levenberg_marquardt(dataclasses.replace(prob, settings=only_flat), q, max_iterations=10, progress=False)
    tilt = evaluate(prob, sol.qpos, jac=False, terms=("foot_flat",)).costs["foot_flat"]
    assert tilt < 0.05 * ev.costs["foot_flat"]


def test_a_still_foot_seen_only_as_occluded_is_still_and_a_moving_one_is_not(scene):
    """Occluded ankle keypoints (low confidence, 3x the pixel noise) are fitted over a wider window:
    over the narrow one their noise alone makes a still foot look like a moving one."""
    from anchorhoi_sim.track.feet import STANCE_KEYPOINTS, still_in_image

    _, model, cam = scene
    T = 60
    prob, _ = _problem(model, cam, T=T)
    q = np.tile(static_qpos(model), (T, 1))
    rng = np.random.default_rng(3)
    names = prob.keypoint_names
    left, right = (names.index(n) for n in STANCE_KEYPOINTS)
    prob.kp_xy[:, left] = [640.0, 600.0] + rng.normal(0.0, 9.0, (T, 2))     # still, occluded
    prob.kp_xy[:, right] = np.outer(np.arange(T), [12.0, 0.0]) + [300.0, 600.0] + rng.normal(0.0, 9.0, (T, 2))
    prob.kp_conf[:, [left, right]] = 0.15
    occluded = still_in_image(prob, q)
    assert occluded[:, 0].mean() > 0.9                      # the still foot is still
    assert not occluded[:, 1].any()                         # 12 px/frame is not
    prob.kp_xy[:, left] = [640.0, 600.0] + rng.normal(0.0, 3.0, (T, 2))     # still, seen
    prob.kp_conf[:, left] = 0.8
    assert still_in_image(prob, q)[:, 0].mean() > 0.9
    prob.kp_conf[:, left] = 0.0                              # never observed: unknown, so still
    assert still_in_image(prob, q)[:, 0].all()


def test_rotation_prior_jacobian(scene):
    _, model, cam = scene
    prob, q = _problem(model, cam, T=2)
    prob.prior_qpos = np.tile(static_qpos(model), (2, 1))
    prob.prior_weight = np.full(model.nv, 2.0)
    assert jacobian_fd_error(prob, q, ("prior",)) < 1e-5


def banded_system(rng, T: int, n: int):
    """A random symmetric positive definite block-pentadiagonal ``H`` ``(T n, T n)`` and its blocks
    ``D`` ``(T, n, n)``, ``B1`` = H[t, t+1], ``B2`` = H[t, t+2]."""
    A = rng.normal(size=(T * n + 3, T * n))
    band = np.abs(np.subtract.outer(np.arange(T * n) // n, np.arange(T * n) // n)) <= 2
    H = A.T @ A * band + np.eye(T * n) * 5
    D = np.stack([H[t * n:(t + 1) * n, t * n:(t + 1) * n] for t in range(T)])
    B1 = np.stack([H[t * n:(t + 1) * n, (t + 1) * n:(t + 2) * n] for t in range(T - 1)])
    B2 = np.stack([H[t * n:(t + 1) * n, (t + 2) * n:(t + 3) * n] for t in range(T - 2)])
    return H, D, B1, B2


def test_the_prior_holds_the_spine_untwisted_harder_than_other_hinges(scene):
    """A single camera sees the shoulder line only up to a mirror in depth: the spine's axial hinges
    carry the prior's ``twist`` weight, the wrists its ``ends``, every other hinge its ``weight``."""
    from anchorhoi_sim.track.settings import TrackSettings

    _, model, cam = scene
    prob, _ = _problem(model, cam)
    prob = dataclasses.replace(prob, settings=TrackSettings().with_weights(prior=2.0, prior_twist=50.0))
    w = prob.prior_weights()
    by_name = {model.joint(int(model.dof_jntid[d])).name: w[d] for d in prob.layout.hinge_dofs}
    assert {n: by_name[n] for n in ("spine1_z", "spine2_z", "spine3_z")} == {"spine1_z": 50.0, "spine2_z": 50.0,
                                                                          "spine3_z": 50.0}
    assert by_name["spine1_y"] == by_name["left_knee_y"] == 2.0
    assert by_name["left_wrist_x"] == TrackSettings().terms.prior.ends


def test_block_cholesky_matches_dense():
    rng = np.random.default_rng(1)
    T, n = 6, 5
    H, D, B1, B2 = banded_system(rng, T, n)
    b = rng.normal(size=(T, n))
    x = block_cholesky_solve(D, B1, B2, b)
    np.testing.assert_allclose(x.ravel(), np.linalg.solve(H, b.ravel()), rtol=1e-9, atol=1e-10)


def test_same_input_same_output_bit_for_bit(scene):
    _, model, cam = scene
    outs = []
    for _ in range(2):
        prob, q = _problem(model, cam, T=8)
        outs.append(levenberg_marquardt(prob, q, max_iterations=4, progress=False).qpos)
    assert np.array_equal(outs[0], outs[1])


def test_solver_progress_bar_only_on_a_terminal(scene, capsys, monkeypatch):
    """Logs and pipes stay clean: a bar asked for is drawn only when stderr is a terminal (or forced)."""
    _, model, cam = scene
    prob, q = _problem(model, cam, T=4)
    monkeypatch.delenv("ANCHORHOI_PROGRESS", raising=False)
    levenberg_marquardt(prob, q, max_iterations=2, progress=True)
    assert capsys.readouterr().err == ""
    monkeypatch.setenv("ANCHORHOI_PROGRESS", "1")
    levenberg_marquardt(prob, q, max_iterations=2, progress=True, desc="forced")
    assert "forced" in capsys.readouterr().err


def test_lm_decreases_cost_and_respects_limits(scene):
    _, model, cam = scene
    prob, q = _problem(model, cam, T=8)
    res = levenberg_marquardt(prob, q, max_iterations=6, progress=False)
    assert res.cost < evaluate(prob, q, jac=False).cost
    lay = prob.layout
    h = res.qpos[:, lay.hinge_qpos]
    assert np.all(h >= lay.hinge_lo - 1e-12) and np.all(h <= lay.hinge_hi + 1e-12)
    assert res.reason in ("max_iterations", "relative_cost_decrease", "step_norm", "no_descent")


def test_lm_stops_on_a_small_decrease_only_after_a_well_predicted_step(scene):
    """A small decrease stops the solve only after a step the model predicted well (gain ratio above
    ``good_fit``) or that the model itself said would gain little (below ``ptol``): a small decrease
    after a step that promised much more is not convergence."""
    _, model, cam = scene
    prob, q = _problem(model, cam, T=8)
    loose = levenberg_marquardt(prob, q, max_iterations=40, ftol=0.5, good_fit=0.0, ptol=0.0, progress=False)
    assert loose.reason == "relative_cost_decrease"          # any accepted step below 50 % stops it
    strict = levenberg_marquardt(prob, q, max_iterations=40, ftol=0.5, good_fit=1e9, ptol=0.0, progress=False)
    assert strict.reason != "relative_cost_decrease"         # no step is predicted that well
    assert strict.cost <= loose.cost
    near = levenberg_marquardt(prob, q, max_iterations=40, ftol=0.5, good_fit=1e9, ptol=0.5, progress=False)
    assert near.reason == "relative_cost_decrease"           # the model promised less than 50 %
    steps = [e for e in near.log[1:] if e["accepted"]]
    rel = [(a["cost"] - b["cost"]) / a["cost"] for a, b in zip([near.log[0]] + steps, steps)]
    stops = [r < 0.5 and e["predicted_decrease"] < 0.5 for r, e in zip(rel, steps)]
    assert stops[-1] and not any(stops[:-1])                 # it stopped at the first such step
    for res in (loose, strict, near):
        accepted = [e for e in res.log[1:] if e["accepted"]]
        assert all(b["cost"] < a["cost"] for a, b in zip([res.log[0]] + accepted, accepted))


def test_lm_stops_after_several_slow_steps_in_a_row_however_they_were_predicted(scene):
    """``slow_iterations`` accepted steps in a row, each lowering the cost by less than ``ftol``, stop
    the solve even when no step was predicted well; 0 turns that stop off."""
    _, model, cam = scene
    prob, q = _problem(model, cam, T=8)
    kw = dict(max_iterations=40, ftol=0.5, good_fit=1e9, ptol=0.0, progress=False)
    slow = levenberg_marquardt(prob, q, slow_iterations=2, **kw)
    assert slow.reason == "slow_progress"
    steps = [e for e in slow.log[1:] if e["accepted"]]
    rel = [(a["cost"] - b["cost"]) / a["cost"] for a, b in zip([slow.log[0]] + steps, steps)]
    assert rel[-1] < 0.5 and rel[-2] < 0.5                   # the last two steps were slow
    assert not any(a < 0.5 and b < 0.5 for a, b in zip(rel[:-2], rel[1:-1]))  # no earlier pair was
    on = levenberg_marquardt(prob, q, slow_iterations=0, **kw)
    assert on.reason != "slow_progress" and on.iterations > slow.iterations


def test_a_final_solve_stopped_at_its_cap_while_still_falling_warns(scene):
    """A final solve cut off by its iteration cap while its cost still falls faster than the solver's
    own stopping rule is named in the result's warnings (the command prints them), with the rate; a
    solve that ran to convergence is not."""
    from anchorhoi_sim.track.run import still_falling, track

    _, model, cam = scene
    prob, _ = _problem(model, cam, T=8)
    cut = track(prob, iterations=1, hypothesis_iterations=1, progress=False)
    last = cut.passes[-1]
    assert last.reason == "max_iterations"
    costs = [e["cost"] for e in last.log if e["accepted"]]
    rel = (costs[-2] - costs[-1]) / costs[-2]
    assert rel > prob.settings.solver.ftol
    assert [w for w in cut.warnings if "not converged" in w and f"{100 * rel:.1f} %" in w]
    done = track(prob, iterations=200, hypothesis_iterations=1, progress=False)
    assert done.passes[-1].reason != "max_iterations"
    assert not [w for w in done.warnings if "not converged" in w]
    assert still_falling(done.passes[-1], prob.settings.solver.ftol) is None


def test_zero_confidence_sequence_is_smooth_and_warns(scene):
    from anchorhoi_sim.track.run import track

    _, model, cam = scene
    T = 12
    prob, _ = _problem(model, cam, T=T, conf=np.zeros((T, 18)))
    prob.contacts = []
    prob.contact_weight = np.zeros((T, 0))
    with pytest.warns(UserWarning, match="no keypoint"):
        res = track(prob, iterations=5, progress=False)
    assert any("no keypoint" in w for w in res.warnings)
    assert np.all(np.isfinite(res.qpos))
    acc = np.abs(np.diff(res.qpos[:, 7:70], n=2, axis=0)).max()
    assert acc < 3e-3                       # rad per frame^2 (< 2.7 rad/s^2 at 30 fps)
    # stays near the static pose (the box in this scene overlaps the hand: penetration pushes it out)
    assert np.abs(res.qpos - static_qpos(model)).max() < 0.1
    ev0 = evaluate(prob, np.tile(static_qpos(model), (T, 1)), jac=False)
    assert evaluate(prob, res.qpos, jac=False).pen_depth.max() < ev0.pen_depth.max()


def _write_static_inputs(model, cam, out, frames: int) -> None:
    """``out/kp`` (OpenPose files of the static pose held for ``frames`` frames) and ``out/cam.json``."""
    from anchorhoi_sim.bench.render import render_keypoints, write_keypoints
    from anchorhoi_sim.keypoints.camera import write_camera

    seq, _ = render_keypoints(model, np.tile(static_qpos(model), (frames, 1)), cam, drop_rate=0.0)
    write_keypoints(seq, out / "kp")
    write_camera(cam, out / "cam.json")


def test_cli_track_writes_a_complete_run(scene, tmp_path, monkeypatch, capsys):
    import json

    from anchorhoi_sim import cli
    from anchorhoi_sim.motion import load_motion

    scene_dir, model, cam = scene
    _write_static_inputs(model, cam, tmp_path, 6)
    rc = cli.main(["track", "--scene", str(scene_dir), "--keypoints", str(tmp_path / "kp"), "--camera",
                   str(tmp_path / "cam.json"), "--out", str(tmp_path / "run"), "--iterations", "3"])
    assert rc == 0
    m = load_motion(tmp_path / "run" / "motion.npz")
    assert m.qpos.shape == (6, model.nq)
    assert (tmp_path / "run" / "scene" / "scene.xml").is_file()
    assert (tmp_path / "run" / "solver_log.json").is_file()
    # a bad weight is one line, exit 2, nothing written
    rc = cli.main(["track", "--scene", str(scene_dir), "--keypoints", str(tmp_path / "kp"), "--camera",
                   str(tmp_path / "cam.json"), "--out", str(tmp_path / "run2"), "--weights", "nope=1"])
    assert rc == 2 and not (tmp_path / "run2").exists()
    # so is a bad --config, named in the message; a good one is used (its iteration limit: 2)
    capsys.readouterr()
    (tmp_path / "bad.json").write_text('{"terms": {"held": {"weight": -1}}}')
    rc = cli.main(["track", "--scene", str(scene_dir), "--keypoints", str(tmp_path / "kp"), "--camera",
                   str(tmp_path / "cam.json"), "--out", str(tmp_path / "run2"), "--config", str(tmp_path / "bad.json")])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2 and not (tmp_path / "run2").exists()
    assert len(err) == 1 and "bad.json" in err[0] and "terms.held.weight must be >= 0" in err[0]
    (tmp_path / "good.json").write_text('{"solver": {"iterations": 2}}')
    rc = cli.main(["track", "--scene", str(scene_dir), "--keypoints", str(tmp_path / "kp"), "--camera",
                   str(tmp_path / "cam.json"), "--out", str(tmp_path / "run3"), "--config", str(tmp_path / "good.json")])
    log = json.loads((tmp_path / "run3" / "solver_log.json").read_text())
    assert rc == 0 and log["passes"][-1]["iterations"] <= 2


def test_track_and_evaluate_leave_the_callers_problem_as_it_is(scene):
    """The solves work on a copy: the schedule track() sets (still feet, stance, labels, heading
    targets) lands in the result's problem, never in the caller's; evaluating a subset of the terms
    changes no setting."""
    from anchorhoi_sim.track.run import track

    _, model, cam = scene
    T = 6
    prob, q = _problem(model, cam, T=T)
    before = {f.name: getattr(prob, f.name) for f in dataclasses.fields(prob)}
    res = track(prob, iterations=2, hypothesis_iterations=1, progress=False)
    for name, value in before.items():
        assert getattr(prob, name) is value, name
    assert prob.foot_ground is None and prob.stance is None and res.problem.stance is not None
    assert res.problem is not prob
    settings = prob.settings
    evaluate(prob, q, jac=False, terms=("velocity",))
    assert prob.settings is settings


def test_object_velocity_weight_follows_rest_flags(scene):
    _, model, cam = scene
    prob, q = _problem(model, cam, T=4)
    prob.object_rest = np.array([1.0, 0.0, 1.0])
    assert jacobian_fd_error(prob, q, ("velocity",)) < 1e-5
    held = evaluate(prob, q, jac=False, terms=("velocity",)).costs["velocity"]
    prob.object_rest = np.ones(3)
    rest = evaluate(prob, q, jac=False, terms=("velocity",)).costs["velocity"]
    assert rest > held                                           # released frames hold the object still


def test_a_held_object_is_pulled_along_with_the_shoulders_and_a_released_one_is_not(scene):
    """The held rows cost nothing while the object keeps its offset from the shoulders, pull a lagging
    object after them, cost a bounded amount for a deliberate move, and are absent where it is let go;
    only two grasping hands hold it so (one hand drags it: the body moves past it)."""
    from anchorhoi_sim.track.run import held_in_both_hands

    groups = ("left_wrist", "right_wrist")
    labels = np.array([[1, 1], [1, 1], [1, 0], [1, 0], [0, 0]], np.uint8)
    np.testing.assert_array_equal(held_in_both_hands(labels, groups), [1.0, 1.0, 0.0, 0.0])
    from anchorhoi_sim.bench.baselines import gradient

    _, model, cam = scene
    prob, _ = _problem(model, cam, T=3)
    q = np.tile(static_qpos(model), (3, 1))
    q[:, 0] += [0.0, 0.03, 0.06]                  # the person walks 3 cm per frame
    q[:, -7] += [0.0, 0.03, 0.06]                 # carrying the box along
    prob.held = np.array([1.0, 0.0])              # held in both hands over [0, 1], let go over [1, 2]
    lam, sig = prob.settings.terms.held.weight, prob.settings.terms.held.sigma

    def held(qpos):
        return evaluate(prob, qpos, jac=False, terms=("held",)).costs["held"]

    assert held(q) < 1e-12
    lag = q.copy()
    lag[1, -7] -= 0.01                            # the box lags 1 cm behind at frame 1
    assert held(lag) > 0
    g = gradient(prob, evaluate(prob, lag, jac=True, terms=("held",)))
    assert g[1, prob.layout.object_dofs[0]] < 0   # descent moves it forward, after the shoulders
    far = q.copy()
    far[1, -7] += 1.0                             # a 1 m move in one frame: bounded by the robust scale
    assert 0.4 * lam * sig ** 2 < held(far) < 0.5 * lam * sig ** 2
    free = q.copy()
    free[2, -7] += 0.2                            # moved after it was let go: no rows there
    assert held(free) < 1e-12


def test_a_put_down_object_is_free_and_starts_on_the_floor(scene):
    from anchorhoi_sim.track.labels import object_clearance
    from anchorhoi_sim.track.run import fixed_object, labelled_start

    _, model, cam = scene
    T = 8
    prob, q = _problem(model, cam, T=T)
    labels = np.zeros((T, 2), np.uint8)
    labels[2:5] = 1                                   # picked up at frame 2, let go after frame 4
    fixed = fixed_object(prob, labels, rest_frames=1)
    obj = prob.layout.object_dofs
    assert fixed[:2, obj].all() and not fixed[2:, obj].any()   # known rest pose before the grasp only
    assert not np.delete(fixed, obj, axis=1).any()              # never a human dof
    assert fixed_object(prob, labels, rest_frames=3)[:3, obj].all()
    q_held = q.copy()
    q_held[:, prob.layout.object_qpos[2]] += 0.3                 # carried 30 cm up
    start = labelled_start(prob, q_held, q, labels, object_on_floor=True)
    lift = object_clearance(prob, start)
    assert np.allclose(lift[5:], 0.0, atol=1e-9)                 # let go: lowered onto the floor,
    assert np.allclose(start[5:, prob.layout.object_qpos[:2]], q_held[4, prob.layout.object_qpos[:2]])
    assert lift[4] > 0.2                                         # still in the air where last held
    assert np.allclose(start[2:5, prob.layout.object_qpos], q_held[2:5, prob.layout.object_qpos])
    assert np.allclose(start[:2, prob.layout.object_qpos], prob.static_qpos[prob.layout.object_qpos])
    kept = labelled_start(prob, q_held, q, labels)               # an object that did not start on the floor
    assert np.allclose(kept[5:, prob.layout.object_qpos], q_held[4, prob.layout.object_qpos])


def test_a_held_object_on_a_frame_without_a_mask_starts_on_the_masks_path_when_the_hands_lose_it(scene):
    """The final solve's start takes the engaged solution's object on a held frame the masks miss,
    unless it lies more than BRIDGE_TOL from the masks' path bridged between the fits around it
    (an engaged solution that let a chair drift 0.7 m between two masks)."""
    from anchorhoi_sim.track.mask_path import MaskPath
    from anchorhoi_sim.track.run import BRIDGE_TOL, labelled_start

    _, model, cam = scene
    T = 6
    prob, q = _problem(model, cam, T=T)
    oq = prob.layout.object_qpos
    labels = np.ones((T, 2), np.uint8)                           # held throughout
    seen = np.array([True, True, True, False, True, True])       # frame 3's mask is missing
    pos = prob.static_qpos[oq[:3]] + np.outer(np.arange(T), [0.05, 0.0, 0.0])
    quat = np.tile(prob.static_qpos[oq[3:]], (T, 1))
    path = MaskPath(np.where(seen[:, None], pos, pos[2]), quat, np.ones(T, bool), seen, seen)
    q_held = q.copy()
    q_held[:, oq[:3]] = pos + [0.0, 0.0, 0.02]                   # the hands' pose, 2 cm above the masks'
    start = labelled_start(prob, q_held, q, labels, observed=path)
    np.testing.assert_allclose(start[seen][:, oq[:3]], pos[seen])              # the masks' fits
    np.testing.assert_allclose(start[3, oq[:3]], q_held[3, oq[:3]])            # the hands' pose: near
    q_held[3, oq[:3]] += [0.0, 1.5 * BRIDGE_TOL, 0.0]                           # the hands' pose far off
    start = labelled_start(prob, q_held, q, labels, observed=path)
    np.testing.assert_allclose(start[3, oq[:3]], pos[3], atol=1e-12)           # between frames 2 and 4


def test_warm_start_follows_noiseless_keypoints(scene):
    from anchorhoi_sim.bench.render import render_keypoints
    from anchorhoi_sim.track.warmstart import sequential_warm_start

    _, model, cam = scene
    T = 6
    gt = np.tile(static_qpos(model), (T, 1))
    gt[:, 0] += np.linspace(0.0, 0.05, T)                        # the root slides 5 cm (feet skate:
    seq, _ = render_keypoints(model, gt, cam, noise_px=0.0, drop_rate=0.0)   # no stance term here)
    prob = build_problem(model, cam, "COCO18", seq.xy, seq.conf, [], {"static": 1e2, "stance": 0.0})
    q = sequential_warm_start(prob, iterations=5)
    assert np.all(np.isfinite(q))
    assert abs(q[-1, 0] - gt[-1, 0]) < abs(gt[-1, 0] - gt[0, 0]) / 2   # moved most of the way
    np.testing.assert_array_equal(q[:, -7:], np.tile(static_qpos(model)[-7:], (T, 1)))  # object at rest


def test_warm_start_interpolates_dropped_frames(scene):
    from anchorhoi_sim.bench.render import render_keypoints
    from anchorhoi_sim.track.warmstart import sequential_warm_start

    _, model, cam = scene
    T = 7
    gt = np.tile(static_qpos(model), (T, 1))
    gt[:, 0] += np.linspace(0.0, 0.06, T)                        # the root slides 6 cm
    seq, _ = render_keypoints(model, gt, cam, noise_px=0.0, drop_rate=0.0)
    conf = seq.conf.copy()
    conf[3] = 0.0                                                # a dropped frame in the middle
    prob = build_problem(model, cam, "COCO18", seq.xy, conf, [], {"static": 1e2})
    q = sequential_warm_start(prob, iterations=5)
    # the dropped frame is the tangent-space midpoint of its neighbours, not an extrapolation
    np.testing.assert_allclose(q[3, :3], 0.5 * (q[2, :3] + q[4, :3]), atol=1e-9)
    assert q[2, 0] < q[3, 0] < q[4, 0]


def test_warm_start_keeps_a_straightening_knee_inside_its_bound(scene):
    """Knees straightening fast onto their 0 bound: the constant-velocity prediction of the next frame
    is a hyperextended knee. The sweep must start that frame inside the bounds, or no step is ever
    accepted there (every step is clipped back in) and the track freezes on the infeasible pose."""
    from anchorhoi_sim.bench.render import render_keypoints
    from anchorhoi_sim.track.warmstart import sequential_warm_start

    _, model, cam = scene
    T = 10
    gt = np.tile(static_qpos(model), (T, 1))
    knees = [model.jnt_qposadr[model.joint(f"{side}_knee_y").id] for side in ("left", "right")]
    bend = np.clip(np.linspace(0.8, -0.4, T), 0.0, None)          # 0.8 rad down to straight at frame 6
    gt[:, knees] = bend[:, None]
    gt[:, 2] -= 0.45 * (1 - np.cos(bend))                          # the body rides lower on bent knees
    seq, _ = render_keypoints(model, gt, cam, noise_px=0.0, drop_rate=0.0)
    prob = build_problem(model, cam, "COCO18", seq.xy, seq.conf, [], {"static": 1e2})
    prob.static_qpos = gt[0].copy()
    q = sequential_warm_start(prob)
    lay = prob.layout
    assert np.all(q[:, lay.hinge_qpos] >= lay.hinge_lo - 1e-9)
    assert np.all(q[:, lay.hinge_qpos] <= lay.hinge_hi + 1e-9)
    assert np.abs(q[-2:, knees]).max() < 0.05                    # straight again, as the keypoints show


def test_warm_start_prediction_after_dropped_frames_is_one_frame_ahead(scene):
    """Frames 5 and 6 carry no keypoints and are held in the sweep, so the last two solved frames, 4
    and 7, are three frames of motion apart. The prediction of frame 8 is one frame's step from frame
    7 at that motion's velocity per frame (constant for the root translation), not the three frames'
    difference taken as one frame's velocity."""
    from anchorhoi_sim.track.problem import make_layout
    from anchorhoi_sim.track.tangent import root_linear_dofs
    from anchorhoi_sim.track.warmstart import _predict

    _, model, _ = scene
    lay = make_layout(model)
    q = np.tile(static_qpos(model), (9, 1))
    q[:, 0] += 0.02 * np.arange(9)                 # walking 2 cm per frame along x
    q[5:7] = q[4]                                  # dropped frames 5, 6: held
    pred = _predict(model, q, 4, 7, 0.8, lay.object_dofs, root_linear_dofs(model, lay))
    assert pred[0] == pytest.approx(q[7, 0] + 0.02)
    np.testing.assert_allclose(pred[3:], q[7, 3:], atol=1e-12)    # nothing else moved


def test_the_seen_motion_projector_drops_motion_along_the_camera_ray_and_of_unseen_keypoints():
    """One keypoint whose dofs are its own world position, 2 m in front of the camera: motion along its
    camera ray does not move it in the image and is dropped; motion across the ray is kept; nothing of
    a keypoint without confidence is kept."""
    from anchorhoi_sim.track.warmstart import seen_motion_projector

    point = np.array([[0.5, 0.2, 2.0]])
    jac = np.eye(3)[None]
    R, t = np.eye(3), np.zeros(3)
    P = seen_motion_projector(point, jac, np.array([True]), R, t)
    ray = point[0] / np.linalg.norm(point[0])
    across = np.cross(ray, [0.0, 1.0, 0.0])
    assert np.linalg.norm(P @ ray) < 1e-4
    np.testing.assert_allclose(P @ across, across, atol=1e-4)
    np.testing.assert_allclose(P @ P, P, atol=1e-4)                    # a projector
    assert np.abs(seen_motion_projector(point, jac, np.array([False]), R, t)).max() == 0.0


def test_the_unseen_held_prediction_carries_on_only_the_seen_motion(scene):
    """With the seen part of the hinges' motion zero (a projector of 0), the prediction holds them where
    the last frame had them while the root translation keeps its velocity; with all of it seen (the
    identity) it is the momentum prediction."""
    from anchorhoi_sim.track.problem import make_layout
    from anchorhoi_sim.track.tangent import root_linear_dofs
    from anchorhoi_sim.track.warmstart import _predict

    _, model, _ = scene
    lay = make_layout(model)
    root_lin = root_linear_dofs(model, lay)
    dofs = np.setdiff1d(lay.human_dofs, root_lin)
    q = np.tile(static_qpos(model), (2, 1))
    q[:, 0] += [0.0, 0.02]                          # the root walks 2 cm along x
    elbow = model.jnt_qposadr[model.joint("left_elbow_y").id]
    q[1, elbow] += 0.1                              # the elbow turns 0.1 rad
    held = _predict(model, q, 0, 1, 0.8, lay.object_dofs, root_lin, (np.zeros((len(dofs),) * 2), dofs, 0.0))
    assert held[0] == pytest.approx(q[1, 0] + 0.02)
    assert held[elbow] == pytest.approx(q[1, elbow])
    carried = _predict(model, q, 0, 1, 0.8, lay.object_dofs, root_lin, (np.eye(len(dofs)), dofs, 0.0))
    np.testing.assert_allclose(carried, _predict(model, q, 0, 1, 0.8, lay.object_dofs, root_lin), atol=1e-12)
    assert carried[elbow] == pytest.approx(q[1, elbow] + 0.08)


def test_track_keeps_the_warm_start_whose_solve_ends_lower_and_says_so(scene):
    """By default the solves run from both sweeps and the one whose final keypoint cost is lower is
    kept; solver_log.json records each start's final costs and the kept one. With solver.warm_starts 1 only the momentum
    sweep runs."""
    from anchorhoi_sim.track.run import solver_log, track

    _, model, cam = scene
    prob, _ = _problem(model, cam, T=6)
    res = track(prob, iterations=3, hypothesis_iterations=1, progress=False)
    assert set(res.warm_starts) == {"momentum", "unseen held"}
    assert res.kept_start == min(res.warm_starts, key=lambda name: res.warm_starts[name]["keypoints"])
    assert res.passes[-1].cost == res.warm_starts[res.kept_start]["total"]
    assert res.passes[-1].costs["keypoints"] == res.warm_starts[res.kept_start]["keypoints"]
    assert solver_log(res)["warm_starts"] == {"final_costs": res.warm_starts, "kept": res.kept_start}
    one = dataclasses.replace(prob, settings=dataclasses.replace(
        prob.settings, solver=dataclasses.replace(prob.settings.solver, warm_starts=1)))
    res1 = track(one, iterations=3, hypothesis_iterations=1, progress=False)
    assert list(res1.warm_starts) == ["momentum"] and res1.kept_start == "momentum"
    np.testing.assert_array_equal(res1.qpos, track(one, iterations=3, hypothesis_iterations=1,
                                                   progress=False).qpos)


def test_grounding_pulls_floating_feet_down(scene):
    _, model, cam = scene
    T = 2
    q = np.tile(static_qpos(model), (T, 1))
    # grounding in isolation (the fixture's box overlaps the hand: its penetration would dominate)
    prob = build_problem(model, cam, "COCO18", np.zeros((T, 18, 2)), np.zeros((T, 18)), [],
                         {"static": 0.0, "penetration": 0.0})
    on_floor = evaluate(prob, q, jac=False, terms=("ground",)).costs["ground"]
    q[:, 2] += 0.03                                              # lift the whole body 3 cm
    lifted = evaluate(prob, q, jac=False, terms=("ground",)).costs["ground"]
    assert on_floor < 1e-3 * lifted
    res = levenberg_marquardt(prob, q, max_iterations=5, progress=False)
    assert res.costs["ground"] < 1e-3 * lifted                  # the lowest foot is back on the floor


def test_fit_switches_finds_one_change_point_and_respects_support():
    from anchorhoi_sim.track.labels import fit_switches

    rng = np.random.default_rng(0)
    T = 60
    # engaged cost minus released cost, after the estimator's noise margin: below 0 while in contact ...
    diff = rng.normal(-10.0, 5.0, T)
    diff[40:] += 60.0                            # ... until the hands leave at frame 40
    free = np.ones(T, bool)
    lab = fit_switches(diff, np.zeros(T), free, switch_penalty=100.0)
    assert lab[:40].all() and not lab[40:].any()
    # a release may start only where the object rests on its support
    resting = np.zeros(T, bool)
    resting[45:] = True
    lab = fit_switches(diff, np.zeros(T), resting, switch_penalty=100.0)
    assert lab[:45].all() and not lab[45:].any()
    # isolated costly frames below the switch penalty never release (no per-frame flicker)
    spiky = rng.normal(-10.0, 5.0, T)
    spiky[[10, 30, 50]] = 80.0
    lab = fit_switches(spiky, np.zeros(T), free, switch_penalty=100.0)
    assert lab.all()


def test_an_ambiguous_image_grip_leaves_the_label_to_the_3d_evidence():
    from anchorhoi_sim.track.labels import with_image_grip

    diff = np.array([3000.0, 3000.0, 3000.0, -200.0])      # > 0: forcing the contact costs that much
    grip = np.array([-1.0, -0.1, 0.0, 1.0])                # wrist on the outline .. plainly away from it
    out = with_image_grip(diff, grip, 900.0)
    assert out[0] == -900.0                                # on the outline: the image decides (held)
    assert out[1] > 2000.0                                 # about a reach off: 3D still says let go
    assert out[2] == 3000.0                                # unseen: 3D alone
    assert out[3] == 900.0                                 # plainly away: let go, whatever 3D says


def test_hands_forced_onto_an_object_the_masks_show_resting_are_released_where_they_lift_it(scene):
    """The engaged hypothesis drags a resting object up with hands that have let go of it; where the
    masks show it still on the floor, that lift counts against the contact and the hand is released
    (without the masks, the lifted object forbids the release)."""
    from anchorhoi_sim.model.object import floor_clearance
    from anchorhoi_sim.track.labels import estimate_contact_labels, hypothesis_evidence

    _, model, cam = scene
    T = 40
    q = np.tile(static_qpos(model), (T, 1))
    kp = np.zeros((T, 18, 2))
    pairs = [ContactPair("left_wrist", np.array([0.0, 0.09, 0.0]), np.array([0.0, -0.16, 0.05]))]
    prob = build_problem(model, cam, "COCO18", kp, np.zeros((T, 18)), pairs, {"contact": 0.0})
    oz = prob.layout.object_qpos[2]
    q_engaged = q.copy()
    q_engaged[:, oz] -= floor_clearance(model, q[:1])[0]   # standing on the floor ...
    q_engaged[20:, oz] += 0.2                              # ... lifted 20 cm from frame 20 on
    resting_seen = np.zeros(T)                             # the masks: on the floor throughout
    ev = hypothesis_evidence(prob, q_engaged, q, resting_seen)
    assert ev.resting.all() and (ev.seen_lift[:20] == 0).all() and (ev.seen_lift[20:] > 1e3).all()
    unseen = hypothesis_evidence(prob, q_engaged, q, np.full(T, np.nan))
    assert not unseen.resting[20:].any() and not unseen.seen_lift.any()

    labels, _ = estimate_contact_labels(prob, q_engaged, q, resting_seen)
    assert labels[:20, 0].all() and not labels[21:, 0].any()
    labels, _ = estimate_contact_labels(prob, q_engaged, q)
    assert labels[:, 0].all()


def test_put_down_relift_flags_a_second_lift_not_the_first():
    from anchorhoi_sim.track.labels import put_down_relift
    from anchorhoi_sim.track.settings import LabelSettings

    lab = LabelSettings()
    T = 50
    static = np.zeros(3)
    pos = np.zeros((T, 3))
    clear = np.zeros(T)
    clear[10:20] = 0.3                                     # lifted, put down at 20, lifted again at 35
    clear[35:] = 0.3
    assert np.array_equal(np.flatnonzero(put_down_relift(clear, pos, static, lab)), np.arange(35, T))
    first = np.where(np.arange(T) >= 35, 0.3, 0.0)         # one lift only
    assert not put_down_relift(first, pos, static, lab).any()
    pos[10:35, 0] = np.linspace(0.0, 1.0, 25)              # dragged 1 m along the floor, then lifted
    assert put_down_relift(first, pos, static, lab)[35:].all()
    sunk = np.where(np.arange(T) < 35, -0.3, 0.3)          # "slid" 30 cm under the floor: no drag
    assert not put_down_relift(sunk, pos, static, lab).any()
    pos[:] = [0.0, 0.0, -1.4]                              # lowered from a static pose in the air: no drag
    assert not put_down_relift(first, pos, static, lab).any()


def test_hands_forced_onto_an_object_put_down_are_released_where_they_would_lift_it_again(scene):
    """Without masks, hands forced onto an object that was put down carry it up again as the person
    stands. Keypoints that fit that carry somewhat worse than a release (by less than the label
    margin) release the hand at the put-down; the same evidence on a first lift keeps it."""
    from anchorhoi_sim.model.object import floor_clearance
    from anchorhoi_sim.track.labels import estimate_contact_labels, hypothesis_evidence

    _, model, cam = scene
    T = 60
    q = np.tile(static_qpos(model), (T, 1))
    d = mujoco.MjData(model)
    d.qpos[:] = q[0]
    mujoco.mj_kinematics(model, d)
    kp, conf = np.zeros((T, 18, 2)), np.zeros((T, 18))
    for k, site in ((5, "kp_lshoulder"), (6, "kp_lelbow"), (7, "kp_lwrist")):   # the left arm, seen
        kp[:, k] = cam.project(d.site(site).xpos[None])[0]
        conf[:, k] = 1.0
    pairs = [ContactPair("left_wrist", np.array([0.0, 0.09, 0.0]), np.array([0.0, -0.16, 0.05]))]
    prob = build_problem(model, cam, "COCO18", kp, conf, pairs, {"contact": 0.0})
    oz = prob.layout.object_qpos[2]
    elbow = model.jnt_qposadr[mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_JOINT, "left_elbow_z")]
    on_floor = q.copy()
    on_floor[:, oz] -= floor_clearance(model, q[:1])[0]
    relift = on_floor.copy()
    relift[10:25, oz] += 0.2                               # carried, put down at 25 ...
    relift[40:, oz] += 0.2                                 # ... and carried up again from 40 ...
    relift[40:, elbow] += 0.4                              # ... by an arm the keypoints see elsewhere
    ev = hypothesis_evidence(prob, relift, q)
    cost = ev.engaged_cost[:, 0] - ev.released_cost[:, 0]
    assert np.array_equal(np.flatnonzero(ev.relifted), np.arange(40, T))
    assert (cost[40:] > 100.0).all() and (cost[40:] < prob.settings.labels.label_margin).all()
    labels, _ = estimate_contact_labels(prob, relift, q)
    assert labels[:39, 0].all() and not labels[39:, 0].any()      # let go on the last frame it rests

    first = on_floor.copy()                                # the same arm on a first lift
    first[40:, oz] += 0.2
    first[40:, elbow] += 0.4
    assert not hypothesis_evidence(prob, first, q).relifted.any()
    labels, _ = estimate_contact_labels(prob, first, q)
    assert labels[:, 0].all()


def test_a_hand_left_holding_alone_pays_for_the_lift_two_hands_made(scene):
    """Where the other hand has let go, the engaged hypothesis' lift (it had both hands on the object)
    counts against the hand left holding, as against a one-hand grasp; nothing where both still hold,
    where E keeps the object on the floor, for a hand that held it alone from the start, or for an
    object that did not stand on the floor."""
    from anchorhoi_sim.model.object import floor_clearance
    from anchorhoi_sim.track.labels import LabelEvidence, left_alone_lift

    _, model, cam = scene
    T = 40
    pairs = [ContactPair("left_wrist", np.array([0.0, 0.09, 0.0]), np.array([0.0, -0.16, 0.05])),
             ContactPair("right_wrist", np.array([0.0, -0.09, 0.0]), np.array([0.1, 0.16, 0.0]))]
    prob = build_problem(model, cam, "COCO18", np.zeros((T, 18, 2)), np.zeros((T, 18)), pairs)
    prob.object_support = np.zeros(T)                      # both hands engaged in the hypothesis
    oz = prob.layout.object_qpos[2]
    standing = prob.static_qpos.copy()
    standing[oz] -= floor_clearance(model, standing[None])[0]
    on_floor = dataclasses.replace(prob, static_qpos=standing)
    clear = np.where(np.arange(T) >= 20, 0.2, 0.0)         # E lifts the object from frame 20
    ev = LabelEvidence(np.zeros((T, 2)), np.zeros((T, 2)), clear, np.array([True, True]), clear <= 0.04,
                       np.zeros(T), np.zeros(T, bool))
    labels = np.ones((T, 2), np.uint8)
    labels[10:, 1] = 0                                     # the right hand let go at frame 10
    lift = left_alone_lift(on_floor, labels, ev)
    expected = 0.5 * prob.settings.terms.object_support.weight * (0.2 - prob.settings.labels.lift_tol) ** 2
    assert np.allclose(lift[20:, 0], expected) and not lift[:20].any() and not lift[:, 1].any()
    assert not left_alone_lift(on_floor, np.ones((T, 2), np.uint8), ev).any()      # both hold
    one_hand = labels.copy()
    one_hand[:, 1] = 0                                     # the right hand never held it: a one-hand grasp
    assert not left_alone_lift(on_floor, one_hand, ev).any()
    assert not left_alone_lift(prob, labels, ev).any()     # the static object is held up in the air


def test_cli_track_copies_contacts_into_the_run(scene, tmp_path, monkeypatch):
    import json

    from anchorhoi_sim import cli
    from anchorhoi_sim.track.run import contact_pairs_to_json

    scene_dir, model, cam = scene
    _write_static_inputs(model, cam, tmp_path, 4)
    pairs = [ContactPair("left_wrist", np.array([0.0, 0.09, 0.0]), np.array([0.0, -0.16, 0.05]))]
    (tmp_path / "c.json").write_text(json.dumps(contact_pairs_to_json(pairs)))
    rc = cli.main(["track", "--scene", str(scene_dir), "--keypoints", str(tmp_path / "kp"), "--camera",
                   str(tmp_path / "cam.json"), "--out", str(tmp_path / "run"), "--contacts", str(tmp_path / "c.json"),
                   "--iterations", "2"])
    assert rc == 0
    assert (tmp_path / "run" / "contacts.json").read_bytes() == (tmp_path / "c.json").read_bytes()


def test_warm_start_graduated_sigma_recovers_a_frame_beyond_sigma(scene):
    """A jump of the person far beyond the Geman-McClure scale: with the final scale the keypoints
    saturate and barely pull; the sweep's wider scale (graduated non-convexity) follows the jump."""
    from anchorhoi_sim.bench.render import render_keypoints
    from anchorhoi_sim.track.warmstart import sequential_warm_start

    _, model, cam = scene
    T = 6
    gt = np.tile(static_qpos(model), (T, 1))
    gt[1:, 1] += 0.3                                     # sidestep of 0.3 m at frame 1 (~ 10 sigma in px)
    seq, _ = render_keypoints(model, gt, cam, noise_px=0.0, drop_rate=0.0)
    prob = build_problem(model, cam, "COCO18", seq.xy, seq.conf, [], {"static": 1e2, "gmof_sigma": 10.0})
    wide = sequential_warm_start(prob)
    narrow = sequential_warm_start(prob, sigma_scale=1.0)
    err_wide, err_narrow = abs(wide[-1, 1] - gt[-1, 1]), abs(narrow[-1, 1] - gt[-1, 1])
    assert err_wide < 0.1 and err_wide < 0.5 * err_narrow


def test_object_rest_frames_end_when_the_gripping_wrist_moves_in_the_image(scene):
    from anchorhoi_sim.track.labels import object_rest_frames

    _, model, cam = scene
    T = 40
    q0 = static_qpos(model)
    d = mujoco.MjData(model)
    d.qpos[:] = q0
    mujoco.mj_kinematics(model, d)
    wrist, obj = model.body("left_wrist").id, model.body("object").id
    x = d.xpos[wrist].copy()                                  # a grip point where hand and box meet
    pair = ContactPair("left_wrist", np.zeros(3), d.xmat[obj].reshape(3, 3).T @ (x - d.xpos[obj]))
    xy = np.zeros((T, 18, 2))
    conf = np.ones((T, 18))
    xc = cam.R @ x + cam.t
    u = cam.K[:2, :2] @ (xc[:2] / xc[2]) + cam.K[:2, 2]
    rng = np.random.default_rng(3)
    xy[:, 7] = u + rng.normal(0, 3.0, (T, 2))                 # lwrist: still, 3 px noise ...
    xy[25:, 7, 0] += 4.0 * np.arange(1, T - 24)               # ... then moving 4 px per frame
    prob = build_problem(model, cam, "COCO18", xy, conf, [pair])
    rest = object_rest_frames(prob)
    assert 25 <= rest <= 29
    prob_far = build_problem(model, cam, "COCO18", xy, conf,
                             [ContactPair("left_wrist", np.zeros(3), pair.object_point + [0.2, 0, 0])])
    assert object_rest_frames(prob_far) == 0                  # the static HOI's grip does not meet: unknown


def test_banded_normal_equations_equal_the_dense_product(scene):
    """The banded blocks are the dense ``J^T J`` of the model rows (the stance and held-object rows
    reweighted) and the gradient is the exact one of the cost."""
    from anchorhoi_sim.track.residuals import dense_jacobian, dense_residual
    from anchorhoi_sim.track.normal import normal_equations

    _, model, cam = scene
    T = 4
    prob, q = _problem(model, cam, T=T)
    prob.stance = np.array([[1.0, 0.5], [0.0, 1.0], [1.0, 1.0]])
    prob.foot_ground = np.ones((T, 2))
    prob.held = np.array([1.0, 0.5, 0.0])
    ev = evaluate(prob, q, jac=True)
    assert ev.costs["held"] > 0
    J, r = dense_jacobian(prob, ev), dense_residual(ev)
    J_model, r_model = dense_jacobian(prob, ev, normal_model=True), dense_residual(ev, normal_model=True)
    H, g = J_model.T @ J_model, J.T @ r
    np.testing.assert_allclose(J_model.T @ r_model, g, rtol=1e-9, atol=1e-6)
    slip = np.linalg.norm(np.diff(ev.quantities["stance"].values["pos"], axis=0), axis=-1)
    assert slip.max() > 2 * prob.settings.terms.stance.sigma     # the two models differ on these feet
    assert not np.allclose(J.T @ J, H)
    ne = normal_equations(prob, ev)
    nv = prob.nv
    for t in range(T):
        np.testing.assert_allclose(ne.D[t], H[t * nv:(t + 1) * nv, t * nv:(t + 1) * nv], rtol=1e-9, atol=1e-6)
        np.testing.assert_allclose(ne.g[t], g[t * nv:(t + 1) * nv], rtol=1e-9, atol=1e-6)
        if t + 1 < T:
            np.testing.assert_allclose(ne.B1[t], H[t * nv:(t + 1) * nv, (t + 1) * nv:(t + 2) * nv], rtol=1e-9, atol=1e-6)
        if t + 2 < T:
            np.testing.assert_allclose(ne.B2[t], H[t * nv:(t + 1) * nv, (t + 2) * nv:(t + 3) * nv], rtol=1e-9, atol=1e-6)


def test_contacts_that_meet_in_the_static_hoi_are_anchored_to_it(scene):
    from anchorhoi_sim.track.run import anchor_to_static_pose

    _, model, _ = scene
    q0 = static_qpos(model)
    d = mujoco.MjData(model)
    d.qpos[:] = q0
    mujoco.mj_kinematics(model, d)
    wrist, obj = model.body("left_wrist").id, model.body("object").id
    Ro, po = d.xmat[obj].reshape(3, 3), d.xpos[obj]
    x = d.xpos[wrist] + d.xmat[wrist].reshape(3, 3) @ [0.0, 0.09, 0.0]   # a skin point of the palm
    near = ContactPair("left_wrist", np.array([0.0, 0.09, 0.0]), Ro.T @ (x + [0.012, -0.01, 0.004] - po))
    far = ContactPair("left_wrist", np.array([0.0, 0.09, 0.0]), Ro.T @ (x + [0.2, 0.0, 0.0] - po))
    anchored_near, kept_far = anchor_to_static_pose([near, far], model, q0)
    assert np.linalg.norm(po + Ro @ anchored_near.object_point - x) < 1e-9    # meets exactly at frame 0
    np.testing.assert_array_equal(anchored_near.human_point, near.human_point)
    np.testing.assert_array_equal(kept_far.object_point, far.object_point)  # taken from another frame


def _masks_of(model, cam, q, shift):
    """Object mask outlines of ``q`` with the object shifted by ``shift`` (m), one per frame."""
    import cv2

    from anchorhoi_sim.track.silhouette import ObjectMasks, convex_points, positive_area

    body = model.body("object").id
    pts = convex_points(model, body)
    d = mujoco.MjData(model)
    polys = []
    for qt in q:
        d.qpos[:] = qt
        mujoco.mj_kinematics(model, d)
        u = cam.project(d.xpos[body] + shift + pts @ d.xmat[body].reshape(3, 3).T)
        polys.append(positive_area(cv2.convexHull(u.astype(np.float32)).reshape(-1, 2).astype(float)))
    return ObjectMasks(tuple(polys), "test")


def test_mask_block_jacobian_and_pull_toward_the_mask(scene):
    from anchorhoi_sim.track.silhouette import convex_points

    _, model, cam = scene
    prob, q = _problem(model, cam, T=3)
    prob.object_masks = _masks_of(model, cam, q, np.array([0.02, -0.03, 0.01]))
    prob.object_outline = convex_points(model, model.body("object").id)
    assert evaluate(prob, q, jac=False, terms=("mask",)).costs["mask"] > 0
    assert jacobian_fd_error(prob, q, ("mask",)) < 1e-4
    masked = dataclasses.replace(prob, object_masks=_masks_of(model, cam, q, np.zeros(3)))
    assert evaluate(masked, q, jac=False, terms=("mask",)).costs["mask"] < 1e-6   # on its own outline


def test_cli_track_with_object_masks_and_a_bad_mask_directory(scene, tmp_path):
    import cv2

    from anchorhoi_sim import cli
    from anchorhoi_sim.keypoints.camera import read_camera

    scene_dir, model, cam = scene
    _write_static_inputs(model, cam, tmp_path, 4)
    cam = read_camera(tmp_path / "cam.json")
    q = np.tile(static_qpos(model), (4, 1))
    masks = _masks_of(model, cam, q, np.zeros(3))
    (tmp_path / "masks").mkdir()
    for t, poly in enumerate(masks.polygons):
        img = np.zeros((cam.height, cam.width), np.uint8)
        cv2.fillConvexPoly(img, np.round(poly).astype(np.int32), 255)
        cv2.imwrite(str(tmp_path / "masks" / f"frame_{t:012d}_mask.png"), img)
    args = ["track", "--scene", str(scene_dir), "--keypoints", str(tmp_path / "kp"), "--camera",
            str(tmp_path / "cam.json"), "--iterations", "2", "--object-masks"]
    assert cli.main(args + [str(tmp_path / "masks"), "--out", str(tmp_path / "run")]) == 0
    log = (tmp_path / "run" / "solver_log.json").read_text()
    assert '"cost_mask"' in log
    (tmp_path / "nomasks").mkdir()
    assert cli.main(args + [str(tmp_path / "nomasks"), "--out", str(tmp_path / "run2")]) == 2
    assert not (tmp_path / "run2").exists()


def test_a_dragged_object_turns_with_the_heading(scene):
    """One hand drags the object while the person turns: the start turns the object about the vertical
    through the hand (a gripping hand keeps its grip), the rows hold its yaw relative to the heading, a one-hand flicker
    shorter than DRAG_MIN_FRAMES is no drag, and after the drag the object rests where it was left."""
    from anchorhoi_sim.track.heading import (DRAG_MIN_FRAMES, drag_frames, drag_heading_targets,
                                             relative_yaw, turn_with_heading)

    _, model, cam = scene
    T = DRAG_MIN_FRAMES + 3
    prob, _ = _problem(model, cam, T=T)
    prob.contacts = prob.contacts[1:]                              # the right hand only
    groups = ("right_wrist",)
    labels = np.ones((T, 1), np.uint8)
    labels[-2:] = 0                                                # released on the last two frames
    drag = drag_frames(labels, groups, object_on_floor=True)
    assert drag[:-2].all() and not drag[-2:].any()
    flicker = labels.copy()
    flicker[DRAG_MIN_FRAMES - 1:] = 0
    assert not drag_frames(flicker, groups, object_on_floor=True).any()
    assert not drag_frames(labels, groups, object_on_floor=False).any()     # a lifted object is no drag

    q = np.tile(static_qpos(model), (T, 1))
    turn = np.linspace(0.0, 1.2, T)                                # the person turns 69 degrees
    for t in range(T):
        quat = np.array([np.cos(turn[t] / 2), 0.0, 0.0, np.sin(turn[t] / 2)])
        mujoco.mju_mulQuat(q[t, 3:7], quat, q[0, 3:7].copy())
    prob.contact_weight = labels.astype(float)
    prob.drag_heading = drag_heading_targets(prob, q, drag)
    assert np.isfinite(prob.drag_heading[:-2]).all() and np.isnan(prob.drag_heading[-2:]).all()
    d = mujoco.MjData(model)

    def rel_and_gap(qt):
        d.qpos[:] = qt
        mujoco.mj_kinematics(model, d)
        c = prob.contacts[0]
        hand = d.xpos[model.body(c.body).id] + d.xmat[model.body(c.body).id].reshape(3, 3) @ c.human_point
        ob = model.body("object").id
        grip = d.xpos[ob] + d.xmat[ob].reshape(3, 3) @ c.object_point
        return relative_yaw(prob, d.xmat), hand, grip

    before = [rel_and_gap(qt) for qt in q]
    prob.settings = prob.settings.with_weights(drag_heading=1e4)
    held = evaluate(prob, q, jac=False, terms=("drag_heading",)).costs["drag_heading"]
    turned = turn_with_heading(prob, q)
    after = [rel_and_gap(qt) for qt in turned]
    for t in range(T - 2):
        assert abs(after[t][0] - prob.drag_heading[t]) < 1e-9          # the yaw relative to the heading
        gap_a, gap_b = after[t][1] - after[t][2], before[t][1] - before[t][2]   # turned about the hand:
        assert np.linalg.norm(gap_a) == pytest.approx(np.linalg.norm(gap_b)) and gap_a[2] == pytest.approx(gap_b[2])
    assert np.allclose(turned[-1, -7:], turned[-3, -7:]) and np.allclose(turned[-2, -7:], turned[-3, -7:])
    assert held > 1.0 > evaluate(prob, turned, jac=False, terms=("drag_heading",)).costs["drag_heading"]


def test_a_moved_object_is_kept_level_on_the_face_it_stood_on(scene):
    """The level rows vanish at the static orientation and under any turn about the vertical, pull a
    tipped resting object back flat, and are on wherever the object has been moved (held or resting),
    off where it is still at its static pose or where it did not start on the floor."""
    from anchorhoi_sim.track.level import level_frames
    from anchorhoi_sim.track.problem import integrate
    from anchorhoi_sim.track.residuals import dense_jacobian, dense_residual

    fixed = np.array([True, False, False, False])
    np.testing.assert_array_equal(level_frames(fixed, True), [0.0, 1.0, 1.0, 1.0])
    assert not level_frames(fixed, False).any()

    _, model, cam = scene
    prob, _ = _problem(model, cam, T=2)
    prob.object_level = np.array([1.0, 0.0])          # frame 1: weight 0, no rows
    oq = prob.layout.object_qpos
    up = prob.static_object_direction([0.0, 0.0, 1.0])
    q = np.tile(prob.static_qpos, (2, 1))

    def cost(qq):
        return evaluate(prob, qq, jac=False, terms=("object_level",)).costs["object_level"]

    def tilt_deg(qq):
        R = np.zeros(9)
        mujoco.mju_quat2Mat(R, qq[oq[3:7]])
        return float(np.degrees(np.arccos(np.clip((R.reshape(3, 3) @ up)[2], -1.0, 1.0))))

    def turned(qq, axis, angle):                      # about a world axis (free-joint dofs: body frame)
        out = qq.copy()
        R = np.zeros(9)
        for t in range(len(out)):
            mujoco.mju_quat2Mat(R, out[t, oq[3:7]])
            dq = np.zeros(model.nv)
            dq[prob.layout.object_dofs[3:]] = angle * R.reshape(3, 3).T @ np.asarray(axis, float)
            mujoco.mj_integratePos(model, out[t], dq, 1.0)
        return out

    assert cost(q) == pytest.approx(0.0, abs=1e-12)
    assert cost(turned(q, [0, 0, 1], 1.0)) == pytest.approx(0.0, abs=1e-12)   # yaw is free
    tipped = turned(q, [1, 0, 0], 0.3)                                      # 17 degrees on an edge
    assert tilt_deg(tipped[0]) > 15 and cost(tipped) > 100
    # weight 0 on frame 1: the same tilt costs nothing there
    assert cost(np.stack([q[0], tipped[1]])) == pytest.approx(0.0, abs=1e-12)
    x = tipped.copy()
    for _ in range(30):                                # Gauss-Newton with backtracking, level rows alone
        ev = evaluate(prob, x, terms=("object_level",))
        J, r = dense_jacobian(prob, ev), dense_residual(ev)
        step = -np.linalg.lstsq(J, r, rcond=None)[0].reshape(2, model.nv)
        while cost(integrate(model, x, step)) >= ev.cost and np.abs(step).max() > 1e-12:
            step /= 2
        x = integrate(model, x, step)
    assert tilt_deg(x[0]) < 0.01 and tilt_deg(x[1]) == pytest.approx(tilt_deg(tipped[1]))


def test_reweighted_geman_mcclure_rows_have_the_exact_gradient_and_pull_outliers_back():
    from anchorhoi_sim.track.robust import gmof_reweighted, gmof_vector

    rng = np.random.default_rng(3)
    sigma = 0.01
    v = rng.normal(0.0, 0.02, (50, 3))                # inliers and feet slipping past sigma
    scale = rng.uniform(0.5, 2.0, (50, 1))
    r, dr = gmof_vector(v, sigma, scale)
    r_w, w = gmof_reweighted(v, sigma, scale)
    exact_gradient = np.einsum("nab,na->nb", dr, r)       # d(1/2 |r|^2) / dv
    np.testing.assert_allclose(w * r_w, exact_gradient, rtol=1e-12, atol=1e-15)
    # the pull back along v: the exact square root models a far row as nearly flat, the reweighted
    # model at the cost's own slope over the distance
    u = v / np.linalg.norm(v, axis=1, keepdims=True)
    exact_curvature = np.linalg.norm(np.einsum("nab,nb->na", dr, u), axis=1) ** 2
    far = np.linalg.norm(v, axis=1) > 2 * sigma
    assert far.sum() >= 5
    assert np.all(w[far, 0] ** 2 > 5 * exact_curvature[far])


def test_a_release_the_arm_then_passes_through_is_moved_later(scene):
    """A released object rests; the arm that let it go cannot pass through it afterwards, so the
    release moves to after that arm's last deep penetration. A body sinking into the resting object
    elsewhere (sitting on it) does not keep it held."""
    from anchorhoi_sim.track.release import arm_bodies, hold_through_body, released_spans

    _, model, cam = scene
    assert released_spans(np.array([0, 1, 1, 0, 0, 1, 0], bool)) == [(3, 5), (6, 7)]
    arm = {model.body(b).name for b in arm_bodies(model, "left_wrist")}
    assert {"left_shoulder", "left_elbow", "left_wrist"} <= arm and not arm & {"left_collar", "spine3", "pelvis"}
    T = 8
    prob, q = _problem(model, cam, T=T)
    oq = prob.layout.object_qpos
    d = mujoco.MjData(model)
    d.qpos[:] = q[0]
    mujoco.mj_kinematics(model, d)

    def start_at(body: str, inside: range):
        def start_of(labels):
            out = q.copy()
            out[:, oq[:3]] = d.xpos[0] + [0.0, 0.0, 3.0]      # far above everything
            for t in inside:
                if not labels[t, 0]:                           # let go: it rests in the body here
                    out[t, oq[:3]] = d.xpos[model.body(body).id]
            return out
        return start_of

    labels = np.zeros((T, 2), np.uint8)
    labels[:2, 0] = 1                                           # the left hand lets go after frame 1
    out, start, kept = hold_through_body(prob, labels, start_at("left_wrist", range(2, 5)), 0.03)
    np.testing.assert_array_equal(out[:, 0], [1, 1, 1, 1, 1, 0, 0, 0])
    np.testing.assert_array_equal(out[:, 1], labels[:, 1])      # the other hand had not held it
    assert kept == 3 and np.allclose(start[4, oq[:3]], d.xpos[0] + [0.0, 0.0, 3.0])
    out, _, kept = hold_through_body(prob, labels, start_at("pelvis", range(2, 5)), 0.03)
    np.testing.assert_array_equal(out, labels)
    assert kept == 0


def test_the_neck_keypoint_is_the_shoulders_midpoint_wherever_the_collars_move(scene):
    """OpenPose's neck is the midpoint of its shoulders; a site fixed on the upper spine leaves it when
    the collars shrug. The tracker, the static check and the synthetic keypoints all project the midpoint."""
    from anchorhoi_sim.keypoints.mapping import site_names
    from anchorhoi_sim.keypoints.static_check import static_keypoints

    _, model, cam = scene
    q = static_qpos(model).copy()
    for side, sign in (("left", 1.0), ("right", -1.0)):        # both shoulders raised and drawn forward
        for axis, angle in (("x", 0.25), ("z", -0.25)):
            q[model.jnt_qposadr[model.joint(f"{side}_collar_{axis}").id]] = sign * angle
    d = mujoco.MjData(model)
    d.qpos[:] = q
    mujoco.mj_kinematics(model, d)
    site = {n: d.site_xpos[model.site(n).id].copy() for n in site_names("COCO18")}
    midpoint = cam.project(0.5 * (site["kp_lshoulder"] + site["kp_rshoulder"])[None])[0]
    assert np.linalg.norm(cam.project(site["kp_neck"][None])[0] - midpoint) > 5.0   # the spine's site is off

    px = static_keypoints(model, q, cam, "COCO18")
    np.testing.assert_allclose(px[1], midpoint, atol=1e-6)
    prob = build_problem(model, cam, "COCO18", px[None], np.ones((1, 18)))
    ev = evaluate(prob, q[None], jac=False, terms=("keypoints",))
    assert ev.costs["keypoints"] < 1e-12            # every keypoint, the neck too, sits on its observation


def test_skin_pushed_into_the_object_is_lifted_out_where_it_touches(scenario):
    """The skin clearance pass: with the box moved 3 cm towards the reaching left hand on four frames
    (into the hand and the thighs by 10-13 mm, as the check measures it), the skin ends outside the
    box's visual mesh there.
    The hand moves most, the head hardly, no body beyond ``max_move``; the object does not move.
    The two frames either side ease in and out; every other frame is returned bit for bit."""
    from anchorhoi_sim.physics.penetration import human_object_distances
    from anchorhoi_sim.physics.surfaces import object_surface, trajectory
    from anchorhoi_sim.track.problem import make_layout
    from anchorhoi_sim.track.settings import ClearanceSettings
    from anchorhoi_sim.track.skin_clearance import SkinClearance

    sc = scenario("carry", 40)
    model, layout = sc.model, make_layout(sc.model)
    q = np.array(sc.qpos)
    d = mujoco.MjData(model)
    d.qpos[:] = q[10]
    mujoco.mj_kinematics(model, d)
    towards_hand = d.xpos[model.body("left_wrist").id] - d.xpos[layout.object_body]
    pushed = range(8, 12)
    for t in pushed:
        q[t, layout.object_qpos[:3]] += 0.03 * towards_hand / np.linalg.norm(towards_hand)
    clearance = SkinClearance(model, layout)
    before = clearance.depths(q)
    assert before[list(pushed)].min() > 0.005 and np.delete(before, list(pushed)).max() == 0.0
    check = human_object_distances(model, trajectory(model, q, 30), clearance.surface, object_surface(model), 0.0)
    np.testing.assert_array_equal(before, check.depth)         # the pass measures what the check does

    out, report = clearance.clear(q, ClearanceSettings())
    eased = range(pushed.start - 2, pushed.stop + 2)            # the neighbours ease in and out
    assert set(pushed) <= set(report.frames) <= set(eased)
    assert report.depth_after.max() <= 0.0015
    np.testing.assert_allclose(report.depth_after, clearance.depths(out))
    np.testing.assert_array_equal(np.delete(out, list(eased), axis=0), np.delete(q, list(eased), axis=0))
    np.testing.assert_array_equal(out[:, layout.object_qpos], q[:, layout.object_qpos])
    moved = np.linalg.norm(trajectory(model, out, 30).xpos - trajectory(model, q, 30).xpos, axis=2)
    assert moved.max() <= ClearanceSettings().max_move
    assert moved[:, model.body("left_wrist").id].max() > 0.008 and moved[:, model.body("head").id].max() < 0.003
