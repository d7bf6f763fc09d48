"""Track settings: defaults, the --config file's validation and the --weights shorthand."""

from __future__ import annotations

import json

import pytest

from anchorhoi_sim.errors import InputError
from anchorhoi_sim.track.settings import (WEIGHT_KEYS, TrackSettings, load_settings, parse_weights,
                                          settings_from_dict)


#: The ``--weights`` names earlier runs used; each still names its setting.
EARLIER_NAMES = {"keypoints", "gmof_sigma", "contact", "penetration", "pen_margin", "self_margin", "accel",
                 "accel_object", "velocity", "velocity_object", "velocity_object_engaged", "prior", "prior_ends",
                 "static", "ground", "ground_sigma", "accel_root", "object_support", "stance", "stance_sigma",
                 "foot_flat", "foot_flat_sigma", "drag_heading", "drag_heading_sigma", "object_level",
                 "object_level_sigma", "balance", "balance_sigma", "balance_radius", "held", "held_sigma", "mask",
                 "mask_sigma"}


def test_every_flat_weight_name_reaches_one_setting():
    s = TrackSettings()
    flat = s.flat_weights()
    assert set(flat) == set(WEIGHT_KEYS) and EARLIER_NAMES <= set(flat)
    assert flat["held_sigma"] == s.terms.held.sigma == 0.01
    assert flat["gmof_sigma"] == s.terms.keypoints.sigma == 100.0
    assert flat["accel_root"] == s.terms.accel.root == 1e6
    # every flat name changes exactly its own setting
    for key in WEIGHT_KEYS:
        changed = s.with_weights(**{key: flat[key] + 1.0}).flat_weights()
        assert {k for k in flat if changed[k] != flat[k]} == {key}


def test_weights_shorthand_maps_onto_the_same_object_as_the_config_file(tmp_path):
    a = parse_weights("held_sigma=0.02, contact=1e5")
    b = settings_from_dict({"terms": {"held": {"sigma": 0.02}, "contact": {"weight": 1e5}}})
    assert a == b and a != TrackSettings()
    path = tmp_path / "track.json"
    path.write_text(json.dumps({"solver": {"iterations": 40}, "labels": {"stance_window": 4}}))
    c = load_settings(path)
    assert c.solver.iterations == 40 and c.labels.stance_window == 4
    assert parse_weights("held=2", c).solver.iterations == 40          # --weights over --config
    assert load_settings(None) == TrackSettings()


@pytest.mark.parametrize("data, message", [
    ({"terms": {"held": {"sigmaa": 1.0}}}, "unknown key(s) 'sigmaa' in terms.held"),
    ({"solvr": {}}, "unknown key(s) 'solvr'"),
    ({"terms": {"held": {"weight": "big"}}}, "terms.held.weight must be a finite number"),
    ({"terms": {"held": {"weight": True}}}, "terms.held.weight must be a finite number"),
    ({"terms": {"contact": {"weight": -1.0}}}, "terms.contact.weight must be >= 0"),
    ({"labels": {"stance_window": 2.5}}, "labels.stance_window must be a whole number"),
    ({"terms": {"held": 3}}, "terms.held must be a JSON object"),
    ({"solver": {"iterations": 0}}, "solver.iterations must be at least 1"),
    ({"solver": {"warm_starts": 3}}, "solver.warm_starts must be 1 or 2, got 3"),
    ([1, 2], "the file must be a JSON object"),
])
def test_a_bad_config_is_one_input_error_naming_the_file(tmp_path, data, message):
    path = tmp_path / "track.json"
    path.write_text(json.dumps(data))
    with pytest.raises(InputError) as err:
        load_settings(path)
    assert err.value.source == str(path) and message in err.value.problem


@pytest.mark.parametrize("text, message", [("nope=1", "unknown weight"), ("held=x", "must be a number"),
                                           ("held=-1", "finite and >= 0"), ("held", "unknown weight")])
def test_a_bad_weight_is_an_input_error(text, message):
    with pytest.raises(InputError, match=message):
        parse_weights(text)


def test_settings_are_frozen():
    s = TrackSettings()
    with pytest.raises(AttributeError):
        s.terms.held.weight = 2.0                                      # type: ignore[misc]
