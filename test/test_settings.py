"""Parameters: one table validated the same way for config files and ROS parameters."""

from __future__ import annotations

import array
import math
from pathlib import Path

import numpy as np
import pytest
import yaml
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from heli_lmi_ros.errors import ConfigError
from heli_lmi_ros.paths import config_file
from heli_lmi_ros.settings import (
    SPEC_BY_NAME,
    SPECS,
    ParamSpec,
    RosYamlDumper,
    RosYamlLoader,
    defaults,
    load_config,
    validate,
)


def test_packaged_config_equals_the_defaults():
    assert load_config(config_file("heli_lmi.yaml")) == defaults()
    # ... and lists every parameter, as the README says (a user edits it to change one)
    listed = yaml.safe_load(config_file("heli_lmi.yaml").read_text(encoding="utf-8"))["/**"]["ros__parameters"]
    assert sorted(listed) == sorted(defaults())


@pytest.mark.parametrize(
    ("values", "needle"),
    [
        ({"control_rate": 0.0}, "'control_rate' must be a number in [1.0, 2000.0]"),
        ({"control_rate": "fast"}, "'control_rate' must be a number"),
        ({"seed": 1.5}, "'seed' must be an integer"),
        ({"mode": "robust"}, "'mode' must be a string in one of ['paper', 'certified']"),
        (
            {"reference_bounds": [10.0, 4.0, -4.0, 1.0]},
            "'reference_bounds' must be a list of numbers in [1e-06, 1000000.0]",
        ),
        ({"reference_bounds": [10.0, 4.0, 4.0]}, "'reference_bounds' must have 1 or 4"),
        ({"tracked_states": ["u", "q", "u"]}, "duplicates"),
        ({"tracked_states": ["u", "zz"]}, "'tracked_states' must be a list of strings"),
        ({"failsafe_command": [0.0, 0.0, 2.0, 0.0]}, "'failsafe_command' must be a list of numbers in [-1.0, 1.0]"),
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
        ("[1, 2", "c.yaml:1:6: not valid YAML: expected ',' or ']', but got '<stream end>'"),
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


# --- ROS 2 parameter typing: the CLI file path refuses exactly what a Jazzy node refuses ---------------------------


def test_array_parameters_arrive_as_array_array():
    """rclpy hands DOUBLE_ARRAY parameters over as array('d'): valid ones are taken, invalid ones refused alike."""
    spec = SPEC_BY_NAME["failsafe_command"]
    assert spec.check(array.array("d", [0.0, 0.5, -1.0, 1.0])) == [0.0, 0.5, -1.0, 1.0]
    assert spec.check((0.0, 0.0, 0.0, 0.0)) == [0.0] * 4
    for bad in (array.array("d", [0.0, 0.0, 2.0, 0.0]), [0.0, 0.0, 2.0, 0.0], (0.0, 0.0, 2.0, 0.0)):
        with pytest.raises(ConfigError, match=r"^'failsafe_command' must be a list of numbers in \[-1.0, 1.0\]"):
            spec.check(bad)
    with pytest.raises(ConfigError, match="length 4"):
        spec.check(array.array("d", [0.0, 0.0, 0.0]))
    with pytest.raises(ConfigError, match="ROS 2 parameters are typed"):  # INTEGER_ARRAY for a DOUBLE_ARRAY
        spec.check(array.array("q", [0, 0, 0, 0]))


@pytest.mark.parametrize(
    ("line", "needle"),
    [
        ("control_rate: 100", "got 100 (write 100.0: ROS 2 parameters are typed"),
        ("failsafe_command: [0, 0, 0, 0]", "(write 0.0: ROS 2 parameters are typed"),
        ("reference_bounds: [10.0, 4, 4.0, 1.0]", "(write 4.0: ROS 2 parameters are typed"),
        ("state_timeout: '1e-3'", "a quoted number is a string: write it without quotes"),
        ("seed: 1.0", "'seed' must be an integer"),
        ("publish_clock: 1", "'publish_clock' must be true or false"),
        ("mode: 1.5", "'mode' must be a string"),
    ],
)
def test_config_file_refuses_what_ros_refuses(tmp_path, line, needle):
    path = tmp_path / "c.yaml"
    path.write_text(f"/**:\n  ros__parameters:\n    {line}\n")
    with pytest.raises(ConfigError) as exc:
        load_config(path)
    assert needle in str(exc.value) and str(exc.value).startswith(f"{path}: '{line.split(':')[0]}'")


@pytest.mark.parametrize(
    ("text", "value"),
    [("1e-3", 1e-3), ("2E-2", 2e-2), ("5.0e-3", 5e-3), ("1.e-2", 1e-2), ("0.01", 0.01)],
)
def test_exponent_floats_are_doubles_as_in_ros(tmp_path, text, value):
    """rcl_yaml_param_parser reads '1e-3' as a double (strtod); PyYAML's YAML 1.1 would give the string '1e-3'."""
    path = tmp_path / "c.yaml"
    path.write_text(f"/**:\n  ros__parameters:\n    state_timeout: {text}\n")
    assert load_config(path)["state_timeout"] == value
    assert yaml.safe_load(text) == value or text in ("1e-3", "2E-2", "1.e-2")  # PyYAML alone differs here
    assert isinstance(yaml.safe_load("x: 1e-3")["x"], str)  # the loader does not change PyYAML's own SafeLoader


def test_malformed_yaml_is_one_line_with_its_place(tmp_path):
    path = tmp_path / "c.yaml"
    path.write_text("/**:\n  ros__parameters:\n    mode: [certified\n    tau1: 1.0\n")
    with pytest.raises(ConfigError) as exc:
        load_config(path)
    msg = str(exc.value)
    assert "\n" not in msg and msg == f"{path}:4:9: not valid YAML: expected ',' or ']', but got ':'"
    path.write_bytes(b"\xff\xfe\x00")
    with pytest.raises(ConfigError, match="not a UTF-8 text file"):
        load_config(path)


# --- properties --------------------------------------------------------------------------------------------------


def _valid(spec: ParamSpec) -> st.SearchStrategy:
    kind = type(spec.default)
    lo = -1e300 if spec.low is None else spec.low
    hi = 1e300 if spec.high is None else spec.high
    if kind is bool:
        return st.booleans()
    if kind is str:
        return st.sampled_from(spec.choices) if spec.choices else st.text(st.characters(codec="ascii"), max_size=20)
    if kind is int:
        return st.integers(int(lo), int(hi))
    number = st.floats(lo, hi, allow_nan=False, allow_infinity=False)
    if kind is float:
        return number
    sizes = spec.length or (1, 2, 3, 4, 5)
    n = st.sampled_from(sizes)
    if spec.choices:
        return n.flatmap(lambda k: st.lists(st.sampled_from(spec.choices), min_size=k, max_size=k))
    if _free_strings(spec):
        return n.flatmap(lambda k: st.lists(st.text(st.characters(codec="ascii"), max_size=20), min_size=k, max_size=k))
    return n.flatmap(lambda k: st.lists(number, min_size=k, max_size=k))


def _free_strings(spec: ParamSpec) -> bool:
    """A list of strings without choices (its default's elements are strings)."""
    return (
        isinstance(spec.default, list) and not spec.choices and bool(spec.default) and isinstance(spec.default[0], str)
    )


SPEC_STRATEGY = st.sampled_from(SPECS).flatmap(lambda s: st.tuples(st.just(s), _valid(s)))


@given(SPEC_STRATEGY)
def test_valid_values_pass_unchanged(spec_value):
    spec, value = spec_value
    assert spec.check(value) == value
    if isinstance(value, list) and not spec.choices and not _free_strings(spec):
        assert spec.check(array.array("d", value)) == value and spec.check(tuple(value)) == value


def _outside(spec: ParamSpec) -> st.SearchStrategy:
    bad = [st.just(math.nan), st.just(math.inf), st.just(-math.inf)]
    if spec.low is not None:
        bad.append(st.floats(max_value=spec.low, exclude_max=True, allow_nan=False))
    if spec.high is not None:
        bad.append(st.floats(min_value=spec.high, exclude_min=True, allow_nan=False))
    return st.one_of(bad)


NUMERIC = [
    s
    for s in SPECS
    if isinstance(s.default, float) or (isinstance(s.default, list) and not s.choices and not _free_strings(s))
]


@given(st.sampled_from(NUMERIC).flatmap(lambda s: st.tuples(st.just(s), _outside(s), st.integers(0, 10))))
def test_out_of_range_numbers_are_refused_naming_the_field(case):
    spec, bad, pos = case
    value = bad if isinstance(spec.default, float) else [*spec.default[:pos], bad, *spec.default[pos + 1 :]]
    if isinstance(value, list) and spec.length and len(value) not in spec.length:
        value = value[: max(spec.length)]
        value[-1] = bad
    with pytest.raises(ConfigError) as exc:
        spec.check(value)
    assert str(exc.value).startswith(f"'{spec.name}' must be") and spec.range_text() in str(exc.value)


@given(st.sampled_from(NUMERIC), st.integers(-1000, 1000))
def test_integers_for_doubles_are_refused_as_ros_refuses_them(spec, k):
    value = k if isinstance(spec.default, float) else [float(k)] * (len(spec.default) - 1) + [k]
    with pytest.raises(ConfigError, match=rf"^'{spec.name}' must be .* \(write {k}\.0: ROS 2 parameters are typed"):
        spec.check(value)


@settings(max_examples=60, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(SPEC_STRATEGY)
def test_config_file_round_trip_equals_the_direct_check(tmp_path, spec_value):
    """A value written to a ros__parameters file loads as the same value, or fails with the same reason."""
    spec, value = spec_value
    path = tmp_path / "c.yaml"
    path.write_text(yaml.dump({"/**": {"ros__parameters": {spec.name: value}}}, Dumper=RosYamlDumper))
    try:
        direct = validate({spec.name: value}, str(path))
    except ConfigError as exc:  # a cross-field rule (e.g. sim_rate >= control_rate): the file gives the same reason
        with pytest.raises(ConfigError) as from_file:
            load_config(path)
        assert str(from_file.value) == str(exc)
    else:
        assert load_config(path) == direct and direct[spec.name] == value


@given(st.one_of(st.text(), st.from_regex(r"[-+]?[0-9]+(\.[0-9]*)?[eE][-+]?[0-9]+", fullmatch=True)))
def test_a_string_written_by_the_ros_dumper_reads_back_as_that_string(text):
    doc = yaml.dump({"k": text}, Dumper=RosYamlDumper)
    assert yaml.load(doc, Loader=RosYamlLoader) == {"k": text}


def test_yaml_safe_dump_writes_a_string_that_ros_reads_as_a_double():
    # why RosYamlDumper exists: PyYAML 1.1 types 0E0 as a string and leaves it bare, ROS 2 types it 0.0
    assert yaml.load(yaml.safe_dump({"k": "0E0"}), Loader=RosYamlLoader) == {"k": 0.0}
    assert yaml.dump({"k": "0E0"}, Dumper=RosYamlDumper) == "k: '0E0'\n"
    assert yaml.dump({"k": 1e-3, "n": 3}, Dumper=RosYamlDumper) == yaml.safe_dump({"k": 1e-3, "n": 3})


# --- exact texts and boundaries (mutation study) -----------------------------------------------------------------


@pytest.mark.parametrize(
    ("spec", "text"),
    [
        (ParamSpec("a", 1.0, "d", low=1.0), "[1.0, inf]"),
        (ParamSpec("a", 1.0, "d", high=2.0), "[-inf, 2.0]"),
        (ParamSpec("a", [1.0], "d", length=(4,)), "length 4"),
        (ParamSpec("a", [1.0], "d", length=(1, 2, 3)), "length 1-3"),
        (ParamSpec("a", [1.0], "d", length=(2, 3, 5)), "length 2 or 3 or 5"),
        (ParamSpec("a", [1.0], "d", length=(3, 4)), "length 3-4"),
        (ParamSpec("a", ["x"], "d", choices=("x", "y"), length=(1, 2)), "one of ['x', 'y'], length 1-2"),
        (ParamSpec("a", "", "d"), "any"),
    ],
)
def test_range_text(spec, text):
    assert spec.range_text() == text


def test_string_lists_with_and_without_choices():
    free = ParamSpec("names", ["a"], "names")
    assert free.check(["x", "y"]) == ["x", "y"]
    with pytest.raises(ConfigError, match=r"^'names' must be a list of strings in any, got"):
        free.check([1.0])
    every_state = list(SPEC_BY_NAME["tracked_states"].choices)
    assert SPEC_BY_NAME["tracked_states"].check(every_state) == every_state  # the whole set is a subset too


def test_non_numeric_strings_get_no_number_hint():
    with pytest.raises(ConfigError) as exc:
        SPEC_BY_NAME["control_rate"].check("fast")
    assert str(exc.value) == "'control_rate' must be a number in [1.0, 2000.0], got 'fast'"


def test_messages_without_a_source_and_of_the_rules():
    with pytest.raises(ConfigError, match=r"^<parameters>: unknown parameter 'colour'"):
        validate({"colour": 1.0})
    with pytest.raises(ConfigError) as exc:
        validate({"control_weight": [1.0, 1.0]})
    assert str(exc.value) == "<parameters>: 'control_weight' must have 1 or 4 entries, got 2"
    with pytest.raises(ConfigError) as exc:
        validate({"mode": "paper"})
    assert str(exc.value) == "<parameters>: 'tau1' must be > 0 in paper mode (the paper uses 14)"


def test_rule_boundaries():
    with pytest.raises(ConfigError, match=r"'tau1_min' \(1.0\) must be < 'tau1_max'"):
        validate({"tau1_min": 1.0, "tau1_max": 1.0})
    assert validate({"sim_rate": 100.0, "control_rate": 100.0})["sim_rate"] == 100.0  # equal rates are fine
    assert validate({"mode": "paper", "tau1": 0.5})["tau1"] == 0.5


RULES = [
    ({"tracked_states": ["u", "u"]}, {"tracked_states"}, "duplicates"),
    ({"reference_bounds": [1.0, 1.0]}, {"reference_bounds", "tracked_states"}, "'reference_bounds' must have"),
    ({"reference_omega": [1.0, 1.0]}, {"reference_omega", "tracked_states"}, "'reference_omega' must have"),
    ({"control_weight": [1.0, 1.0]}, {"control_weight"}, "'control_weight' must have"),
    ({"tau1_min": 2.0, "tau1_max": 1.0}, {"tau1_min", "tau1_max"}, "'tau1_min'"),
    ({"mode": "paper", "tau1": 0.0}, {"mode", "tau1"}, "'tau1' must be > 0"),
    ({"sim_rate": 10.0, "control_rate": 100.0}, {"sim_rate", "control_rate"}, "'sim_rate'"),
    (
        {"design": "robust", "integral_weight_search": "per_channel"},
        {"design", "integral_weight_search"},
        "'integral_weight_search' must be 'scalar'",
    ),
    (
        {"uncertainty_actuator_delay": [0.04, 0.05]},
        {"uncertainty_servo_omega", "uncertainty_actuator_delay", "servo_omega", "actuator_delay"},
        "'uncertainty_actuator_delay' must be",
    ),
]


@pytest.mark.parametrize(("values", "names", "needle"), RULES)
def test_a_rule_applies_exactly_when_all_its_parameters_are_present(values, names, needle):
    from heli_lmi_ros.settings import check_consistency

    p = {**defaults(), **values}
    with pytest.raises(ConfigError, match=needle):
        check_consistency(p, names | {"seed"})
    for missing in names:
        check_consistency(p, (names - {missing}) | {"seed"})  # a node without that parameter does not check the rule


def test_yaml_errors_without_a_place_and_empty_or_absent_files(tmp_path):
    from heli_lmi_ros.errors import yaml_error_line

    assert yaml_error_line(Path("c.yaml"), yaml.YAMLError("bad thing\nsecond line")) == (
        "c.yaml: not valid YAML: bad thing"
    )
    assert load_config(None) == defaults()
    (tmp_path / "empty.yaml").write_text("# nothing\n")
    assert load_config(tmp_path / "empty.yaml") == defaults()
    with pytest.raises(ConfigError) as exc:
        load_config(tmp_path / "missing.yaml")
    assert str(exc.value) == f"{tmp_path / 'missing.yaml'}: cannot read config (No such file or directory)"


def test_hints_exactly(tmp_path):
    with pytest.raises(ConfigError) as exc:
        SPEC_BY_NAME["state_timeout"].check("1e-3")
    assert str(exc.value) == (
        "'state_timeout' must be a number in [0.001, 10.0], got '1e-3'"
        " (a quoted number is a string: write it without quotes)"
    )
    with pytest.raises(ConfigError) as exc:
        SPEC_BY_NAME["control_rate"].check([100.0])
    assert str(exc.value) == "'control_rate' must be a number in [1.0, 2000.0], got [100.0]"


def test_the_double_wildcard_section_comes_first_whatever_the_sort_order(tmp_path):
    path = tmp_path / "c.yaml"
    path.write_text(
        "/*:\n  ros__parameters:\n    control_rate: 50.0\n/**:\n  ros__parameters:\n    control_rate: 100.0\n"
    )
    assert load_config(path)["control_rate"] == 50.0  # '/*' sorts before '/**' by name; '/**' is still the base


def test_per_reference_lists_and_R():
    from heli_lmi_ros.settings import per_reference, reference_R

    assert per_reference([2.0], 3).tolist() == [2.0, 2.0, 2.0]
    assert per_reference([1.0, 2.0], 2).tolist() == [1.0, 2.0] and per_reference([1, 2], 2).dtype == np.float64
    R = reference_R({"reference_bounds": [10.0, 4.0, 0.5], "tracked_states": ["u", "v", "psi"]})
    np.testing.assert_array_equal(R, np.diag([1 / 100, 1 / 16, 4.0]))  # R = diag(1/b^2), eq. 25
    np.testing.assert_array_equal(reference_R({"reference_bounds": [2.0], "tracked_states": ["u", "w"]}), np.eye(2) / 4)


def test_per_channel_weights_are_refused_with_the_robust_design():
    assert validate({"integral_weight_search": "per_channel"})["integral_weight_search"] == "per_channel"
    assert validate({"design": "robust"})["integral_weight_search"] == "scalar"  # the default passes the rule
    refused = r"^<parameters>: 'integral_weight_search' must be 'scalar' with design 'robust' .*, got 'per_channel'$"
    with pytest.raises(ConfigError, match=refused):
        validate({"design": "robust", "integral_weight_search": "per_channel"})
