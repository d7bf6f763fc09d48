"""The sequence solved in two halves: the split banded solve against the one-piece solve, the halves'
normal equations against the whole sequence's, and the worker process (same bits as in-process,
carrying on without it when it dies, not started when disabled)."""

from __future__ import annotations

import time

import numpy as np
import pytest

mujoco = pytest.importorskip("mujoco")

import test_track  # noqa: E402

from anchorhoi_sim.track import worker as worker_mod  # noqa: E402
from anchorhoi_sim.track.banded import BlockCholesky, NotPositiveDefinite, SplitCholesky  # noqa: E402
from anchorhoi_sim.track.partition import SplitSequence  # noqa: E402
from anchorhoi_sim.track.residuals import evaluate  # noqa: E402
from anchorhoi_sim.track.normal import normal_equations  # noqa: E402
from anchorhoi_sim.track.solver import levenberg_marquardt  # noqa: E402

scene = test_track.scene
_problem = test_track._problem


@pytest.mark.parametrize("T", [8, 9, 33])
def test_split_cholesky_solves_the_same_system(T):
    rng = np.random.default_rng(T)
    n = 5
    H, D, B1, B2 = test_track.banded_system(rng, T, n)
    b = rng.normal(size=(T, n))
    np.testing.assert_allclose(SplitCholesky(T, n).solve(D, B1, B2, b).ravel(), np.linalg.solve(H, b.ravel()),
                               rtol=1e-9, atol=1e-11)
    frozen = rng.random((T, n)) < 0.3
    frozen[T // 2 - 1:T // 2 + 1, :2] = True          # frozen dofs on the separator frames too
    bf = np.where(frozen, 0.0, b)
    damping = np.where(frozen, 0.0, 0.1 * np.einsum("tii->ti", D))
    whole = BlockCholesky(T, n).solve(D, B1, B2, bf, damping, frozen)
    split = SplitCholesky(T, n).solve(D, B1, B2, bf, damping, frozen)
    np.testing.assert_allclose(split, whole, rtol=1e-9, atol=1e-12)
    assert np.all(split[frozen] == 0.0)


def test_split_cholesky_reports_an_indefinite_system():
    rng = np.random.default_rng(0)
    T, n = 10, 3
    _, D, B1, B2 = test_track.banded_system(rng, T, n)
    for t in (2, 4, 7):                                # in the left half, on the separator, in the right half
        bad = D.copy()
        bad[t] = -np.eye(n)
        with pytest.raises(NotPositiveDefinite):
            SplitCholesky(T, n).solve(bad, B1, B2, np.ones((T, n)))


def _long_problem(model, cam, T=34):
    prob, q = _problem(model, cam, T=T, seed=3)
    prob.stance = np.ones((T - 1, 2))
    prob.stance[10:14, 0] = 0.0
    prob.foot_ground = np.ones((T, 2))
    prob.balance = np.zeros(T)
    prob.balance[5:9] = 1.0
    prob.settings = prob.settings.with_weights(balance_radius=0.0)
    return prob, q


def test_halves_give_the_whole_sequence_costs_and_normal_equations(scene):
    _, model, cam = scene
    prob, q = _long_problem(model, cam)
    ev = evaluate(prob, q, jac=True)
    ne = normal_equations(prob, ev)
    split = SplitSequence(prob, place=None)
    costs = split.evaluate(q).costs
    assert costs.keys() == ev.costs.keys()
    for k, v in ev.costs.items():
        assert costs[k] == pytest.approx(v, rel=1e-12, abs=1e-9), k
    assert ev.costs["stance"] > 0 and ev.costs["static"] > 0 and ev.costs["balance"] > 0
    blocks = split.accept()
    for name in ("D", "B1", "B2", "g"):
        np.testing.assert_allclose(getattr(blocks, name), getattr(ne, name), rtol=1e-10,
                                   atol=1e-9 * np.abs(getattr(ne, name)).max(), err_msg=name)


@pytest.mark.parametrize("held", [slice(20, 30), slice(2, 10), slice(16, 18)])
def test_coupling_rows_in_one_half_only_give_the_whole_sequence_costs_and_normal_equations(scene, held):
    """Held-object rows on the second half only, the first half only, and on the intervals next to
    the cut: a coupling term's quantities come from both halves whichever half its rows fall in."""
    _, model, cam = scene
    prob, q = _long_problem(model, cam)
    prob.held = np.zeros(prob.T - 1)
    prob.held[held] = 1.0
    ev = evaluate(prob, q, jac=True)
    ne = normal_equations(prob, ev)
    split = SplitSequence(prob, place=None)
    costs = split.evaluate(q).costs
    assert ev.costs["held"] > 0 and costs["held"] == pytest.approx(ev.costs["held"], rel=1e-12)
    blocks = split.accept()
    for name in ("D", "B1", "g"):
        np.testing.assert_allclose(getattr(blocks, name), getattr(ne, name), rtol=1e-10,
                                   atol=1e-9 * np.abs(getattr(ne, name)).max(), err_msg=name)


def test_frames_hold_only_the_sequence_frame_0_to_the_static_pose(scene):
    _, model, cam = scene
    prob, q = _long_problem(model, cam)
    tail = prob.frames(5, 12)
    assert tail.T == 7 and tail.first_frame == 5 and len(tail.stance) == 6
    assert evaluate(tail, q[5:12], jac=False, coupled=False).costs["static"] == 0.0
    assert evaluate(prob.frames(0, 7), q[:7], jac=False, coupled=False).costs["static"] > 0.0
    with pytest.raises(ValueError):
        prob.frames(4, 40)


@pytest.fixture
def fresh_worker(monkeypatch):
    """A worker process of its own (closed afterwards), whatever the machine's core count."""
    monkeypatch.setattr(worker_mod, "_usable_cpus", lambda: 2)
    monkeypatch.delenv(worker_mod.WORKERS_ENV, raising=False)
    worker_mod._close_worker()
    assert worker_mod.placement() is None              # starts it; this solve stays in-process
    w = worker_mod._worker
    deadline = time.monotonic() + 60
    while not w.ready() and w.alive() and time.monotonic() < deadline:
        time.sleep(0.05)
    assert w.ready(), "worker did not start"
    yield w
    worker_mod._close_worker()


def test_the_worker_gives_the_same_bits_and_is_not_needed(scene, fresh_worker):
    _, model, cam = scene
    prob, q = _long_problem(model, cam)
    local = levenberg_marquardt(prob, q, max_iterations=4, progress=False, place=None)
    place = worker_mod.placement()
    assert place is not None                           # the worker is ready and free
    remote = levenberg_marquardt(prob, q, max_iterations=4, progress=False, place=place)
    assert remote.iterations == local.iterations and remote.cost < local.log[0]["cost"]
    assert np.array_equal(remote.qpos, local.qpos)
    # the worker dies before the solve's first call: the second half comes back here, same bits
    place = worker_mod.placement()
    assert place is not None                           # released by the solve that held it
    fresh_worker.process.kill()
    fresh_worker.process.wait()
    again = levenberg_marquardt(prob, q, max_iterations=4, progress=False, place=place)
    assert np.array_equal(again.qpos, local.qpos)


def test_a_solve_moves_its_second_half_to_the_worker_once_it_is_ready(scene, fresh_worker):
    _, model, cam = scene
    prob, q = _long_problem(model, cam)
    asked = []

    def later():                                       # the worker is ready from the third evaluation on
        asked.append(1)
        return worker_mod.placement() if len(asked) >= 3 else None

    def steps(split):
        out = []
        for k in range(4):
            cost = split.evaluate(q + 0.01 * k).cost
            blocks = split.accept()
            damping = 1e-3 * np.maximum(np.einsum("tii->ti", blocks.D), 1e-6)
            out.append((cost, split.solve(-blocks.g, damping, None)))
        return out

    here = SplitSequence(prob, None)
    moving = SplitSequence(prob, None, later=later)
    ref, got = steps(here), steps(moving)
    assert moving.runner is not None and type(moving.runner) is not type(here.runner)    # it moved
    assert len(asked) == 3                             # and stopped asking
    for (c_ref, x_ref), (c, x) in zip(ref, got):
        assert c == c_ref and np.array_equal(x, x_ref)
    moving.close()
    assert worker_mod.placement() is not None          # the worker is free again
    fresh_worker.release()


def test_no_worker_process_when_disabled(monkeypatch, scene):
    monkeypatch.setenv(worker_mod.WORKERS_ENV, "0")
    worker_mod._close_worker()
    assert worker_mod.placement() is None and worker_mod._worker is None


def test_shared_arrays_go_to_the_temporary_directory_when_dev_shm_is_small(monkeypatch, tmp_path):
    import tempfile

    monkeypatch.setattr(worker_mod, "_free_bytes", lambda folder: 1000)      # a container's tiny /dev/shm
    monkeypatch.setattr(tempfile, "tempdir", str(tmp_path))
    f = worker_mod._SharedFile(1 << 20)
    assert f.path.startswith(str(tmp_path)) and f.map.size() == 1 << 20
    f.map[:4] = b"abcd"
    f.unlink()
    assert not any(tmp_path.iterdir()) and f.map[:4] == b"abcd"             # mapped, nothing left on disk


def test_the_worker_boots_and_quits_without_a_word_on_stderr(capfd, fresh_worker):
    """A user's terminal shows nothing from the worker, which inherits its stderr (once launched with
    ``-m``, Python warned that the module was imported twice)."""
    assert fresh_worker.ready()
    worker_mod._close_worker()                          # sends quit and waits for the exit
    assert fresh_worker.process.returncode == 0
    assert capfd.readouterr().err == ""


def test_a_job_in_the_worker_returns_the_same_bits_and_re_raises_its_error(fresh_worker):
    from anchorhoi_sim.track.banded import block_cholesky_solve
    from anchorhoi_sim.track.split import splits

    rng = np.random.default_rng(7)
    _, D, B1, B2 = test_track.banded_system(rng, 6, 5)
    b = rng.normal(size=(6, 5))
    job = worker_mod.Job(block_cholesky_solve, D, B1, B2, b)
    assert job.remote                                   # the worker was ready and free
    assert worker_mod.placement() is None               # and is held until the result is read
    assert np.array_equal(job.result(), block_cholesky_solve(D, B1, B2, b))
    failing = worker_mod.Job(splits, "forty")
    assert failing.remote
    with pytest.raises(TypeError):
        failing.result()
    with pytest.raises(ValueError, match="not a function of this package"):
        fresh_worker.reserve()
        try:
            fresh_worker.run(np.linalg.solve, D[0], b[0]).result()
        finally:
            fresh_worker.release()
    assert worker_mod.placement() is not None           # released after each
    fresh_worker.release()


def test_a_job_whose_worker_dies_runs_here(fresh_worker):
    from anchorhoi_sim.track.banded import block_cholesky_solve

    rng = np.random.default_rng(8)
    _, D, B1, B2 = test_track.banded_system(rng, 5, 4)
    b = rng.normal(size=(5, 4))
    fresh_worker.process.kill()
    fresh_worker.process.wait()
    job = worker_mod.Job(block_cholesky_solve, D, B1, B2, b)
    assert not job.remote
    assert np.array_equal(job.result(), block_cholesky_solve(D, B1, B2, b))


def test_the_command_starts_the_worker_only_for_a_sequence_that_splits(monkeypatch, tmp_path):
    monkeypatch.setattr(worker_mod, "_usable_cpus", lambda: 2)
    monkeypatch.delenv(worker_mod.WORKERS_ENV, raising=False)
    started = []
    monkeypatch.setattr(worker_mod, "start", lambda: started.append(1))
    for n in (31, 32):
        folder = tmp_path / str(n)
        folder.mkdir()
        for t in range(n):
            (folder / f"frame_{t:04d}_keypoints.json").write_text("{}")
        worker_mod.start_for_keypoints(folder)
    assert started == [1]                               # 32 frames split, 31 do not
    worker_mod.start_for_keypoints(tmp_path / "31", static_frame=30)    # 30..0 backward: 31 frames
    worker_mod.start_for_keypoints(tmp_path / "missing")
    assert started == [1]
