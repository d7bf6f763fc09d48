"""Fast paths of the tracker against the straightforward forms they replace: frozen dofs inside the
block Cholesky, the banded accumulation of the temporal rows, the box broad phase of the penetration
pairs."""

from __future__ import annotations

import numpy as np
import pytest
import scipy.sparse as sp

mujoco = pytest.importorskip("mujoco")

import test_track  # noqa: E402

from anchorhoi_sim.track.broadphase import BROADPHASE_SLACK, near_pairs  # noqa: E402
from anchorhoi_sim.track.residuals import evaluate, frame_poses  # noqa: E402
from anchorhoi_sim.track.banded import BlockCholesky, block_cholesky_solve  # noqa: E402

scene = test_track.scene                     # the same module-scoped scene fixture
_problem = test_track._problem


def _cleared(D, B1, B2, frozen):
    """The blocks with the rows and columns of frozen dofs cleared and a unit pivot (explicitly)."""
    D, B1, B2 = D.copy(), B1.copy(), B2.copy()
    t_f, i_f = np.nonzero(frozen)
    D[t_f, i_f, :] = 0.0
    D[t_f, :, i_f] = 0.0
    D[t_f, i_f, i_f] = 1.0
    for off, B in ((1, B1), (2, B2)):
        sel = t_f < len(B)
        B[t_f[sel], i_f[sel], :] = 0.0
        sel = t_f >= off
        B[t_f[sel] - off, :, i_f[sel]] = 0.0
    return D, B1, B2


def test_frozen_dofs_in_the_factorisation_equal_cleared_blocks_bit_for_bit():
    rng = np.random.default_rng(3)
    T, n = 7, 6
    _, D, B1, B2 = test_track.banded_system(rng, T, n)
    frozen = rng.random((T, n)) < 0.25
    b = np.where(frozen, 0.0, rng.normal(size=(T, n)))
    Dc, B1c, B2c = _cleared(D, B1, B2, frozen)
    D_in, B1_in, B2_in = D.copy(), B1.copy(), B2.copy()
    solver = BlockCholesky(T, n)
    for mu in (1e-3, 1e-2, 1e-3):              # damping trials reuse one solver and the same blocks
        damping = np.where(frozen, 0.0, mu * np.einsum("tii->ti", D))
        fast = solver.solve(D, B1, B2, b, damping, frozen)
        Dd = Dc.copy()
        Dd[:, np.arange(n), np.arange(n)] += damping
        ref = block_cholesky_solve(Dd, B1c, B2c, b)
        assert np.array_equal(fast, ref)
    assert np.array_equal(D, D_in) and np.array_equal(B1, B1_in) and np.array_equal(B2, B2_in)


def test_block_cholesky_with_frozen_dofs_solves_the_reduced_system():
    rng = np.random.default_rng(4)
    T, n = 5, 4
    _, D, B1, B2 = test_track.banded_system(rng, T, n)
    frozen = np.zeros((T, n), bool)
    frozen[[0, 2, 4], [1, 3, 0]] = True
    b = np.where(frozen, 0.0, rng.normal(size=(T, n)))
    x = BlockCholesky(T, n).solve(D, B1, B2, b, frozen=frozen)
    H = np.zeros((T * n, T * n))
    for t in range(T):
        H[t * n:(t + 1) * n, t * n:(t + 1) * n] = D[t]
        if t + 1 < T:
            H[t * n:(t + 1) * n, (t + 1) * n:(t + 2) * n] = B1[t]
            H[(t + 1) * n:(t + 2) * n, t * n:(t + 1) * n] = B1[t].T
        if t + 2 < T:
            H[t * n:(t + 1) * n, (t + 2) * n:(t + 3) * n] = B2[t]
            H[(t + 2) * n:(t + 3) * n, t * n:(t + 1) * n] = B2[t].T
    free = ~frozen.ravel()
    expected = np.zeros(T * n)
    expected[free] = np.linalg.solve(H[np.ix_(free, free)], b.ravel()[free])
    np.testing.assert_allclose(x.ravel(), expected, rtol=1e-9, atol=1e-12)


def test_temporal_normal_equations_equal_the_sparse_product_bit_for_bit(scene):
    _, model, cam = scene
    for T in (2, 3, 6):
        prob, q = _problem(model, cam, T=T, seed=T)
        prob.object_rest = np.linspace(0.0, 1.0, T - 1)
        ev = evaluate(prob, q, jac=True, terms=("accel", "velocity"))
        nv = prob.nv
        D, B1, B2 = np.zeros((T, nv, nv)), np.zeros((T - 1, nv, nv)), np.zeros((max(T - 2, 0), nv, nv))
        g = np.zeros((T, nv))
        rows = ev.pending["temporal"]
        rows.add_to(D, B1, B2, g)
        J = rows.terms.jacobian
        H = sp.coo_matrix(J.T @ J)
        ref = {0: np.zeros_like(D), 1: np.zeros_like(B1), 2: np.zeros_like(B2)}
        ti, tj = H.row // nv, H.col // nv
        for off, target in ref.items():
            sel = tj - ti == off
            target[ti[sel], H.row[sel] % nv, H.col[sel] % nv] += H.data[sel]
        assert np.array_equal(D, ref[0]) and np.array_equal(B1, ref[1]) and np.array_equal(B2, ref[2])
        assert np.array_equal(g, (J.T @ rows.r).reshape(T, nv))


def test_broad_phase_keeps_every_pair_closer_than_its_limit(scene):
    _, model, cam = scene
    prob, q = _problem(model, cam, T=12, seed=5)
    q[:, 7:70] += np.random.default_rng(6).normal(0, 0.4, (12, 63))        # limbs across each other
    d = mujoco.MjData(model)
    poses = frame_poses(model, d, q, bodies=False, sites=False, geoms=True)
    near = near_pairs(model, prob.pen_pairs, prob.pen_margin, poses.geom_xpos, poses.geom_xmat)
    fromto = np.zeros(6)
    kept = 0
    for t in range(len(q)):
        d.qpos[:] = q[t]
        mujoco.mj_kinematics(model, d)
        for k, (a, b) in enumerate(prob.pen_pairs):
            if k in near[t]:
                kept += 1
                continue
            dist = mujoco.mj_geomDistance(model, d, int(a), int(b), 1.0, fromto)
            assert dist >= prob.pen_margin[k] + BROADPHASE_SLACK, (t, k, dist)
        assert near[t] == sorted(near[t])
    assert 0 < kept < len(q) * len(prob.pen_pairs)
