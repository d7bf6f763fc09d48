"""compose --interaction: a static HOI whose hands stop a few centimetres short of the object."""

from __future__ import annotations

import mujoco
import numpy as np
import pytest

from anchorhoi_sim.avatar.mannequin import mannequin
from anchorhoi_sim.compose import ComposeResult, build_scene_model
from anchorhoi_sim.compose.gaps import close_contact_gaps
from anchorhoi_sim.demo import bundled_object
from anchorhoi_sim.model.proximity import closest_points, object_hull_geoms, region_geoms
from anchorhoi_sim.objects import load_object


def _set(model, q, values):
    for name, v in values.items():
        q[model.jnt_qposadr[mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_JOINT, name)]] = v


def _gaps(model, q, regions):
    d = mujoco.MjData(model)
    d.qpos[:] = q
    mujoco.mj_kinematics(model, d)
    return [closest_points(model, d, region_geoms(model, r), object_hull_geoms(model))[0] for r in regions]


@pytest.fixture(scope="module")
def short_hold(hull_cache):
    """Both arms forward, palms facing; a box 6 cm narrower than the palms' gap between them (3 cm short
    on each side)."""
    avatar = mannequin()
    box = load_object(bundled_object("box"), density=500.0, cache_dir=hull_cache)
    model = build_scene_model(avatar, box)
    q = model.key_qpos[0].copy()
    _set(model, q, {"left_shoulder_x": np.pi / 2, "left_shoulder_z": -np.pi / 2,
                    "right_shoulder_x": -np.pi / 2, "right_shoulder_z": np.pi / 2})
    d = mujoco.MjData(model)
    d.qpos[:] = q
    mujoco.mj_kinematics(model, d)
    lw, rw = (d.xpos[mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, b)] for b in ("left_wrist", "right_wrist"))
    centre = 0.5 * (lw + rw) + [0.08, 0.0, 0.0]
    q[-7:] = np.concatenate([centre, [1.0, 0, 0, 0]])
    regions = ("left_hand", "right_hand")
    g = _gaps(model, q, regions)
    s = 1.0 - 2 * (0.03 - min(g)) / 0.32                  # shrink the box (0.32 m across) to leave 3 cm
    box = load_object(bundled_object("box"), scale=s, density=500.0, cache_dir=hull_cache)
    model = build_scene_model(avatar, box)
    result = ComposeResult(avatar, q[:70].copy(), (centre, np.array([1.0, 0, 0, 0])), 1.0, {})
    return result, box, model, q


def test_hands_a_few_centimetres_short_are_moved_onto_the_object_and_reported(short_hold):
    result, box, model, q = short_hold
    regions = ("left_hand", "right_hand")
    before = _gaps(model, q, regions)
    assert all(0.015 < g < 0.06 for g in before)
    closed = close_contact_gaps(result, box, regions)
    after = _gaps(model, np.concatenate([closed.human_qpos, q[70:]]), regions)
    assert all(-0.003 < g < 0.006 for g in after)
    report = closed.metrics["gaps_closed"]
    assert set(report) == set(regions)
    for r, g in zip(regions, before):
        assert report[r]["gap_before_mm"] == pytest.approx(1000 * g)
        assert 10.0 < report[r]["moved_mm"] < 80.0
    assert closed.metrics["penetration_mm"]["object"] < 3.0


def test_a_region_out_of_reach_is_left_alone(short_hold):
    result, box, _, _ = short_hold
    closed = close_contact_gaps(result, box, ("left_foot",))
    assert closed.metrics["gaps_closed"] == {}
    assert "left_foot" in closed.metrics["gaps_left"]
    np.testing.assert_array_equal(closed.human_qpos, result.human_qpos)
