"""Parameters: one table validated the same way for config files and ROS parameters."""

from __future__ import annotations

import pytest

from heli_lmi_ros.errors import ConfigError
from heli_lmi_ros.paths import config_file
from heli_lmi_ros.settings import SPECS, defaults, load_config, validate


def test_packaged_config_equals_the_defaults():
    assert load_config(config_file("heli_lmi.yaml")) == defaults()


@pytest.mark.parametrize(
    ("values", "needle"),
    [
        ({"control_rate": 0.0}, "'control_rate' must be a number in [1.0, 2000.0]"),
        ({"control_rate": "fast"}, "'control_rate' must be a number"),
        ({"seed": 1.5}, "'seed' must be an integer"),
        ({"mode": "robust"}, "'mode' must be a string in one of ['paper', 'certified']"),
        ({"reference_bounds": [10, 4, -4, 1]}, "'reference_bounds' must be a list of numbers in [1e-06, 1000000.0]"),
        ({"reference_bounds": [10, 4, 4]}, "'reference_bounds' must have 1 or 4"),
        ({"tracked_states": ["u", "q", "u"]}, "duplicates"),
        ({"tracked_states": ["u", "zz"]}, "'tracked_states' must be a list of strings"),
        ({"failsafe_command": [0, 0, 2, 0]}, "'failsafe_command' must be a list of numbers in [-1.0, 1.0]"),
        ({"mode": "paper"}, "'tau1' must be > 0 in paper mode"),
        ({"tau1_min": 5.0, "tau1_max": 1.0}, "'tau1_min' (5.0) must be < 'tau1_max'"),
        ({"sim_rate": 50.0}, "'sim_rate' (50.0 Hz) must be >= 'control_rate'"),
        ({"state_timeout": float("nan")}, "'state_timeout' must be a number"),
        ({"colour": 1}, "unknown parameter 'colour'"),
    ],
)
def test_bad_values_name_the_field_and_range(values, needle):
    with pytest.raises(ConfigError) as exc:
        validate(values, "cfg.yaml")
    assert needle in str(exc.value) and "cfg.yaml" in str(exc.value)


def test_every_spec_default_is_valid_and_described():
    for spec in SPECS:
        assert spec.check(spec.default) == spec.default
        assert len(spec.description) > 10


@pytest.mark.parametrize(
    ("text", "needle"),
    [
        ("[1, 2", "not valid YAML"),
        ("- 1", "must be a mapping of node names"),
        ("node:\n  parameters: {}", "section 'node' must contain only a 'ros__parameters' mapping"),
        ("/**:\n  ros__parameters:\n    sim_rate: -1", "'sim_rate' must be a number"),
    ],
)
def test_bad_config_files(tmp_path, text, needle):
    path = tmp_path / "c.yaml"
    path.write_text(text)
    with pytest.raises(ConfigError) as exc:
        load_config(path)
    assert needle in str(exc.value) and "c.yaml" in str(exc.value)


def test_node_sections_override_the_wildcard(tmp_path):
    path = tmp_path / "c.yaml"
    path.write_text(
        "controller_node:\n  ros__parameters:\n    control_rate: 50.0\n"
        "/**:\n  ros__parameters:\n    control_rate: 100.0\n"
    )
    assert load_config(path)["control_rate"] == 50.0


def test_a_node_checks_only_the_rules_of_its_own_parameters():
    from heli_lmi_ros.settings import check_consistency

    values = {**defaults(), "control_rate": 1000.0}  # above the default sim_rate of 500 Hz
    with pytest.raises(ConfigError, match="'sim_rate'"):
        check_consistency(values)
    check_consistency(values, ["control_rate", "state_timeout"])  # the controller node does not own sim_rate
