"""``odom_rate``: the plant publishes odometry and flapping every ``sim_rate / odom_rate`` steps (DARE gains, no SDP).

Every control instant is an odometry instant, so the controller sees the same states as at the default
(every plant step): the same run bit for bit, fewer messages in the bag, and a replay with difference 0.
"""

from __future__ import annotations

import numpy as np
import pytest
from mcap.reader import make_reader
from models import assert_replays_exactly_and_not_without, dare_result

from heli_lmi_ros import topics
from heli_lmi_ros.bag.messages import flapping_to_ab, odometry_to_state
from heli_lmi_ros.bag.recording import mcap_file, read_bag
from heli_lmi_ros.errors import ConfigError
from heli_lmi_ros.model.hover import STATE_NAMES
from heli_lmi_ros.pipeline import build_design
from heli_lmi_ros.runtime.disturbances import OdometrySensor
from heli_lmi_ros.runtime.plant import Pose
from heli_lmi_ros.settings import SPEC_BY_NAME, check_consistency, defaults, odom_every, rate_ratio, validate
from heli_lmi_ros.sim.embedded import run_closed_loop

EPS = np.finfo(float).eps
NS = 1_000_000_000
DURATION = 1.5  # s: past the paper scenario's steps at 1 s
FLAP = [STATE_NAMES.index(n) for n in ("a", "b")]


def _stamps(bag, topic):
    """Log times of ``topic`` in the bag's MCAP file, read by the mcap package's own reader (not rosbags), ns."""
    with open(mcap_file(bag), "rb") as fh:
        return [m.log_time for _, _, m in make_reader(fh).iter_messages(topics=[topic])]


@pytest.mark.parametrize(
    ("plant", "sim_rate", "odom_rate"),
    [("linear", 500.0, 100.0), ("linear", 1000.0, 200.0), ("nonlinear", 500.0, 100.0)],
)
def test_a_lower_odom_rate_flies_the_same_run_with_fewer_messages(tmp_path, plant, sim_rate, odom_rate):
    base = {"duration": DURATION, "plant_model": plant, "sim_rate": sim_rate}
    params = validate(base)
    design = build_design(params)
    pre = (dare_result(design), {})
    every = run_closed_loop(params, tmp_path / "every", design, pre)
    sparse = run_closed_loop(validate({**base, "odom_rate": odom_rate}), tmp_path / "sparse", design, pre)
    assert np.abs(every.u).max() > 0.01  # the steps were flown: equal commands are not equal zeros
    for name in ("t", "x", "r", "u", "raw"):
        assert np.array_equal(getattr(every, name), getattr(sparse, name)), name
    steps = round(DURATION * params["control_rate"])  # control periods, each ending at an odometry instant
    n_sub, n_odom = round(sim_rate / params["control_rate"]), round(sim_rate / odom_rate)
    for topic in (topics.ODOM.name, topics.FLAPPING.name):
        all_t, few_t = _stamps(tmp_path / "every", topic), _stamps(tmp_path / "sparse", topic)
        assert len(all_t) == 1 + (steps + 1) * n_sub and len(few_t) == 1 + (steps + 1) * n_sub // n_odom
        assert few_t == all_t[::n_odom]  # the same instants, every n_odom-th plant step from t = 0
        # ... which are k / odom_rate, to the embedded run's rounding of t + j dt to whole ns
        np.testing.assert_allclose(few_t, np.arange(len(few_t)) * NS / odom_rate, rtol=0, atol=1)
    # the messages at those instants carry the same states
    all_msgs, few_msgs = (read_bag(tmp_path / b, [topics.ODOM.name])[topics.ODOM.name] for b in ("every", "sparse"))
    for (_, a), (_, b) in zip(all_msgs[::n_odom], few_msgs, strict=True):
        assert np.array_equal(odometry_to_state(a)[0], odometry_to_state(b)[0])


def test_a_bag_at_a_lower_odom_rate_replays_with_difference_0(tmp_path):
    """``heli-lmi replay`` of a nonlinear run at odom_rate 100 Hz: difference 0, and not with another controller."""
    values = {"duration": DURATION, "plant_model": "nonlinear", "odom_rate": 100.0}
    assert_replays_exactly_and_not_without(tmp_path, values, {"kinematic_compensation": True}, 1e-6)


def test_the_sensor_draws_once_a_published_message(tmp_path):
    """With noise, the k-th odometry is the k-th draw on the k-th control instant's state, recorded or not."""
    std = np.array([0.02, 0.02, 0.02, 0.005, 0.005, 0.005, 0.002, 0.002, 0.002])
    values = {"duration": DURATION, "odom_rate": 100.0, "odom_noise_std": std.tolist(), "odom_bias": [0.01]}
    params = validate(values)
    design = build_design(params)
    pre = (dare_result(design), {})
    res = run_closed_loop(params, tmp_path / "run", design, pre)
    assert np.array_equal(res.x, run_closed_loop(params, None, design, pre).x)  # the same draws unrecorded
    odom = read_bag(tmp_path / "run", [topics.ODOM.name, topics.FLAPPING.name])
    referee = OdometrySensor(std, np.array([0.01]), params["odom_noise_seed"])
    for k, x in enumerate(res.x):  # res.x[k]: the plant's state at control instant k, the k-th message's
        seen = odometry_to_state(odom[topics.ODOM.name][k][1])[0]
        drawn = referee.measure(Pose(x)).x
        # the odometry carries the attitude as a quaternion: its Euler angles (< 1 rad) come back to 8 eps
        np.testing.assert_allclose(np.delete(seen, FLAP), np.delete(drawn, FLAP), rtol=0, atol=8 * EPS)
        assert np.array_equal(flapping_to_ab(odom[topics.FLAPPING.name][k][1])[0], x[FLAP])


def test_the_default_is_every_plant_step():
    assert SPEC_BY_NAME["odom_rate"].default == 0.0 and odom_every(defaults()) == 1
    assert odom_every(validate({"sim_rate": 1000.0, "odom_rate": 200.0})) == 5
    assert odom_every(validate({"sim_rate": 1000.0, "odom_rate": 1000.0})) == 1


def test_rate_ratio_names_the_two_fields_and_takes_decimal_rounding_only():
    assert rate_ratio(500.0, 100.0) == 5
    with pytest.raises(ConfigError) as exc:
        rate_ratio(500.0, 300.0)  # the lock step's fields by default
    assert str(exc.value) == "'sim_rate' (500.0 Hz) must be an integer multiple of 'control_rate' (300.0 Hz)"
    with pytest.raises(ConfigError) as exc:
        odom_every({"sim_rate": 500.0, "odom_rate": 200.0})  # unvalidated: refused, not rounded to 2
    assert str(exc.value) == "'sim_rate' (500.0 Hz) must be an integer multiple of 'odom_rate' (200.0 Hz)"
    # the tolerance is relative to the ratio: 1e-10 of it is rounding of the rates, 1e-8 is not
    assert rate_ratio(1e5 * (1 + 1e-10), 1.0) == 100_000
    with pytest.raises(ConfigError):
        rate_ratio(1e5 * (1 + 1e-8), 1.0)


ALLOWED_500_100 = "'odom_rate' must be 0 (every plant step) or one of [100.0, 500.0] Hz"


@pytest.mark.parametrize(
    ("values", "message"),
    [
        (
            {"odom_rate": 200.0},
            f"'sim_rate' (500.0 Hz) must be an integer multiple of 'odom_rate' (200.0 Hz); {ALLOWED_500_100}",
        ),
        (
            {"odom_rate": 250.0},
            f"'odom_rate' (250.0 Hz) must be an integer multiple of 'control_rate' (100.0 Hz); {ALLOWED_500_100}",
        ),
        (
            {"odom_rate": 1000.0},
            f"'sim_rate' (500.0 Hz) must be an integer multiple of 'odom_rate' (1000.0 Hz); {ALLOWED_500_100}",
        ),
        (
            {"sim_rate": 500.0, "control_rate": 300.0, "odom_rate": 500.0},
            "'odom_rate' (500.0 Hz) must be an integer multiple of 'control_rate' (300.0 Hz); no 'odom_rate' but 0 "
            "(every plant step) while 'sim_rate' is not a multiple of 'control_rate'",
        ),
        ({"odom_rate": -1.0}, "'odom_rate' must be a number in [0.0, 20000.0], got -1.0"),
        (
            {"odom_rate": 100},
            "'odom_rate' must be a number in [0.0, 20000.0], got 100 (write 100.0: ROS 2 parameters are typed and "
            "an integer is not a double)",
        ),
    ],
)
def test_rates_that_do_not_divide_are_refused_naming_the_fields_and_the_allowed_values(values, message):
    with pytest.raises(ConfigError) as exc:
        validate(values, "cfg.yaml")
    assert str(exc.value) == f"cfg.yaml: {message}"


@pytest.mark.parametrize(("sim_rate", "control_rate"), [(500.0, 100.0), (1000.0, 100.0), (600.0, 50.0), (90.0, 30.0)])
def test_the_allowed_rates_named_are_those_accepted(sim_rate, control_rate):
    """The refusal's list is every sim_rate / n the settings accept (brute force over n)."""
    rates = {"sim_rate": sim_rate, "control_rate": control_rate}
    accepted = []
    for n in range(1, round(sim_rate) + 1):
        try:
            accepted.append(validate({**rates, "odom_rate": sim_rate / n})["odom_rate"])
        except ConfigError:
            continue
    with pytest.raises(ConfigError) as exc:
        validate({**rates, "odom_rate": 0.7 * control_rate})  # divides neither
    assert str(exc.value).endswith(f"; 'odom_rate' must be 0 (every plant step) or one of {sorted(accepted)} Hz")
    for rate in accepted:  # each a whole number of plant steps, and of control periods a whole number of it
        n_odom, per_control = sim_rate / rate, rate / control_rate
        assert n_odom == round(n_odom) and per_control == round(per_control)


NODE_RULES = [
    # plant_sim_node declares all three rates: the list
    ({"sim_rate", "odom_rate", "control_rate"}, {"odom_rate": 300.0}, f"; {ALLOWED_500_100}"),
    # a node with one of the two other rates words the allowed values from it alone
    (
        {"sim_rate", "odom_rate"},
        {"odom_rate": 300.0},
        "; 'odom_rate' must be 0 (every plant step) or 500.0 Hz / n for a whole n",
    ),
    (
        {"odom_rate", "control_rate"},
        {"odom_rate": 150.0},
        "; 'odom_rate' must be 0 (every plant step) or n x 100.0 Hz for a whole n",
    ),
]


@pytest.mark.parametrize(("names", "values", "ending"), NODE_RULES)
def test_a_node_checks_the_rates_it_declares(names, values, ending):
    p = {**defaults(), **values}
    with pytest.raises(ConfigError) as exc:
        check_consistency(p, names)
    assert str(exc.value).endswith(ending)
    check_consistency(p, {"odom_rate"})  # with odom_rate alone: no rule
