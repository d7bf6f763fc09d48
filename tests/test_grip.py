"""Rigid grip term: SO(3) log, its inverse Jacobian, and the grip rows vs finite differences."""

from __future__ import annotations

import mujoco
import numpy as np
import pytest

from anchorhoi_sim.track.grip import grip_rows, left_jacobian_inverse, relative_rotation, skew, so3_log


def _expm(phi):
    R = np.zeros(9)
    q = np.zeros(4)
    mujoco.mju_axisAngle2Quat(q, phi / max(np.linalg.norm(phi), 1e-300), np.linalg.norm(phi))
    mujoco.mju_quat2Mat(R, q)
    return R.reshape(3, 3)


@pytest.mark.parametrize("angle", [1e-8, 0.3, 2.0, 3.0])
def test_so3_log_inverts_exp_and_its_left_jacobian_inverse_is_exact(angle):
    rng = np.random.default_rng(1)
    axis = rng.normal(size=3)
    phi = angle * axis / np.linalg.norm(axis)
    np.testing.assert_allclose(so3_log(_expm(phi)), phi, atol=1e-9)
    d = 1e-6 * rng.normal(size=3)
    fd = (so3_log(_expm(d) @ _expm(phi)) - so3_log(_expm(-d) @ _expm(phi))) / 2
    np.testing.assert_allclose(fd, left_jacobian_inverse(phi) @ d, atol=1e-12)
    np.testing.assert_allclose(skew(phi) @ axis, np.cross(phi, axis), atol=1e-15)


def test_grip_rows_are_zero_when_rigid_and_match_finite_differences():
    xml = """<mujoco><worldbody>
      <body name="hand" pos="0 0 1"><joint name="h1" type="hinge" axis="0 0 1"/><joint name="h2" type="hinge" axis="1 0 0"/>
        <geom type="box" size=".05 .05 .05"/></body>
      <body name="object" pos="0.3 0 0.2"><freejoint name="object_root"/><geom type="box" size=".1 .1 .1"/></body>
    </worldbody></mujoco>"""
    model = mujoco.MjModel.from_xml_string(xml)
    data = mujoco.MjData(model)
    hand, obj = model.body("hand").id, model.body("object").id
    q = np.array([0.4, -0.2, 0.3, 0.0, 0.2, 0.9, 0.1, 0.3, -0.2])
    mujoco.mj_normalizeQuat(model, q)

    def at(qpos):
        data.qpos[:] = qpos
        mujoco.mj_kinematics(model, data)
        mujoco.mj_comPos(model, data)
        return data

    R_ref = relative_rotation(at(q), hand, obj)
    r, _ = grip_rows(model, at(q), hand, obj, R_ref, 2.0, False)
    assert np.abs(r).max() < 1e-12
    q2 = q.copy()
    mujoco.mj_integratePos(model, q2, np.array([0.5, 0.2, 0, 0, 0, 0.3, -0.4, 0.6]), 1.0)
    r, J = grip_rows(model, at(q2), hand, obj, R_ref, 2.0, True)
    assert np.linalg.norm(r) > 0.5
    eps = 1e-6
    fd = np.zeros_like(J)
    for k in range(model.nv):
        dq = np.zeros(model.nv)
        dq[k] = eps
        qp, qm = q2.copy(), q2.copy()
        mujoco.mj_integratePos(model, qp, dq, 1.0)
        mujoco.mj_integratePos(model, qm, -dq, 1.0)
        fd[:, k] = (grip_rows(model, at(qp), hand, obj, R_ref, 2.0, False)[0]
                    - grip_rows(model, at(qm), hand, obj, R_ref, 2.0, False)[0]) / (2 * eps)
    np.testing.assert_allclose(J, fd, atol=1e-7)
    assert np.abs(J[:, 2:5]).max() == 0.0          # the object's position does not turn it
