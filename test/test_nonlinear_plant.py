"""The nonlinear plant of the loop that flies: trim held, small-signal agreement, actuators, embedded run and replay."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest
import yaml
from models import dare_result

from heli_lmi_ros import cli, topics
from heli_lmi_ros.bag.messages import odometry_to_state
from heli_lmi_ros.bag.recording import read_bag
from heli_lmi_ros.bag.replay import replay
from heli_lmi_ros.cli import common as cli_common
from heli_lmi_ros.errors import ConfigError
from heli_lmi_ros.model.actuators import ActuatorModel, from_params
from heli_lmi_ros.model.hover import STATE_NAMES, HeliModel
from heli_lmi_ros.model.nonlinear import rk4_step
from heli_lmi_ros.model.trim import linearise, trim
from heli_lmi_ros.pipeline import build_design
from heli_lmi_ros.runtime.disturbances import Air
from heli_lmi_ros.runtime.plant import Plant
from heli_lmi_ros.settings import validate
from heli_lmi_ros.sim.embedded import run_closed_loop
from heli_lmi_ros.sim.nonlinear_plant import (
    BatchNonlinearPlant,
    NonlinearPlant,
    batch_heli,
    build_plant,
    hover,
    operating_point,
)

EPS = np.finfo(float).eps
DT = 1e-3


@pytest.fixture(scope="module")
def trimmed():
    """The packaged model's nonlinear helicopter, its hover trim and the linear model of that trim."""
    heli, point = hover(validate({}))
    A, B = linearise(heli, point)
    return heli, point, HeliModel(name="hover trim linearisation", A=A, B=B, params={}, g=heli.g)


@pytest.fixture(scope="module")
def actuator():
    """The default loop's actuators: servos, 30 ms of transport delay and one 10 ms control period."""
    return from_params(validate({}), 4)


@pytest.mark.parametrize("ideal", [False, True])
def test_trim_is_held_with_zero_command(trimmed, actuator, ideal):
    heli, point, _ = trimmed
    plant = NonlinearPlant(heli, point, DT, actuator=None if ideal else actuator)
    steps = 2000
    plant.set_command(np.zeros(4))
    for _ in range(steps):
        plant.step()
    # At trim every derivative is the residual (m/s^2, rad/s^2, rad/s); each RK4 step adds a few ulps of the
    # O(1) state entries (the unit quaternion) on top: a bound of 8 ulps per step plus the residual's drift.
    tol = steps * 8 * EPS + np.abs(point.residual).max() * steps * DT
    assert np.abs(plant.x).max() <= tol
    assert not np.any(plant.servo) and np.abs(plant.state[:3]).max() <= tol * steps * DT
    assert plant.t == pytest.approx(steps * DT)


def _response_gap(trimmed, actuator, amplitude: float) -> float:
    """Largest |x_nonlinear - x_linear| over 0.6 s of the same small command sequence, both plants from the trim."""
    heli, point, lin = trimmed
    nonlinear = NonlinearPlant(heli, point, DT, actuator=actuator)
    linear = Plant(lin, DT, actuator=actuator)
    pattern = np.random.default_rng(3).uniform(-1.0, 1.0, (6, 4))  # six commands, 0.1 s each
    gap = 0.0
    for k in range(600):
        if k % 100 == 0:
            for p in (nonlinear, linear):
                p.set_command(amplitude * pattern[k // 100])
        gap = max(gap, float(np.abs(nonlinear.step() - linear.step()).max()))
    return gap


def test_small_commands_match_the_trim_linearisation_to_second_order(trimmed, actuator):
    """The nonlinear response minus the linear one is O(amplitude^2): halving the amplitude quarters it."""
    gaps = [_response_gap(trimmed, actuator, a) for a in (0.02, 0.01, 0.005)]
    # The gap is c2 a^2 + c3 a^3 + e, e the RK4 and central-difference errors (~1e-6 and ~1e-9 of the O(a)
    # response, about 4 per unit command: e < 1e-7 here). The ratio of halvings is then 4 (1 + c3 a / (2 c2)),
    # its distance to 4 halving with a (0.6 leaves room for the a^4 term), up to 8 e / gap of the floor.
    r1, r2 = gaps[0] / gaps[1], gaps[1] / gaps[2]
    floor = 8 * 1e-7 / gaps[2]
    assert abs(r2 - 4.0) <= 0.6 * abs(r1 - 4.0) + floor and abs(r2 - 4.0) < 0.1
    assert gaps[2] > 100 * 1e-7  # the quadratic term dominates the floor: the test can see it


def test_actuators_act_as_the_linear_plants(trimmed, actuator, model):
    """Same commands, disturbance seed, delay cuts and limits: the same servo input and states as Plant."""
    heli, point, _ = trimmed
    act = ActuatorModel(
        actuator.omega, actuator.damping, 0.0305, 0.0072, np.array([3.0, 0.0, 4.0, 0.0])
    )  # delays off the 1 ms grid: every delayed command cuts a step; two servos rate-limited
    nonlinear = NonlinearPlant(heli, point, DT, 0.05, seed=4, actuator=act)
    linear = Plant(model, DT, 0.05, seed=4, actuator=act)
    commands = np.random.default_rng(5).choice([-1.0, -0.4, 0.0, 0.6, 1.0], (30, 4)) * 0.3
    limited = False
    for k in range(300):
        if k % 10 == 0:
            assert nonlinear.set_command(commands[k // 10]) and linear.set_command(commands[k // 10])
        nonlinear.step()
        linear.step()
        assert np.array_equal(nonlinear.u_in, linear.u_in)
        # Plant's servo block is part of one matrix exponential with the airframe: equal to a few ulps a step
        np.testing.assert_allclose(nonlinear.servo, linear.servo, rtol=0, atol=(k + 1) * 16 * EPS)
        limited |= bool(np.any(np.abs(linear.servo[[1, 5]]) == [3.0, 4.0]))
    assert limited  # the rate limits acted
    assert np.array_equal(nonlinear.rng.normal(size=3), linear.rng.normal(size=3))  # the same draws were made


def test_build_plant_and_operating_point_follow_plant_model(model):
    assert type(build_plant(validate({}), model, DT)) is Plant and operating_point(validate({})) is None
    p = validate({"plant_model": "nonlinear"})
    plant = build_plant(p, model, DT)
    assert isinstance(plant, NonlinearPlant)
    np.testing.assert_array_equal(operating_point(p).x, plant.operating_point.x)
    phi = STATE_NAMES.index("phi")
    assert plant.pose().x[phi] == pytest.approx(plant.point.x[phi], abs=1e-15) and plant.point.x[phi] > 0.05
    with pytest.raises(ValueError, match="read-only"):
        plant.x[0] = 1.0  # a computed deviation: assign the whole vector
    dx = np.linspace(-0.1, 0.1, 11)
    plant.x = dx
    np.testing.assert_allclose(plant.x, dx, rtol=0, atol=8 * EPS)  # Euler -> quaternion -> Euler round trip
    with pytest.raises(Exception, match="plant_model"):
        validate({"plant_model": "rigid"})


def test_embedded_nonlinear_run_records_the_real_pose_and_replays_exactly(tmp_path, model):
    params = validate({"plant_model": "nonlinear", "duration": 3.0})
    design = build_design(params)
    bag = tmp_path / "run"
    res = run_closed_loop(params, bag, design, (dare_result(design), {}))
    assert np.all(np.isfinite(res.x)) and res.summary["clipped_samples"] == 0
    point = operating_point(params)
    odom = read_bag(bag, [topics.ODOM.name])[topics.ODOM.name]
    x0, _ = odometry_to_state(odom[0][1])
    att = [STATE_NAMES.index(n) for n in ("theta", "phi", "psi")]
    np.testing.assert_allclose(x0[att], point.x[att], rtol=0, atol=4 * EPS)  # the trim attitude, not 0
    p = validate({})
    act = from_params(p, 4)
    args = (model, p["control_rate"], p["state_timeout"], p["flapping_timeout"], np.zeros(4), "heli", act)
    rep = replay(bag, *args, point)
    assert rep.commands == 301 and rep.skipped == 0 and rep.rejected == {}
    assert rep.max_abs_diff == 0.0  # the same float operations on the same recorded values
    assert replay(bag, *args).max_abs_diff > 1e-3  # without the trim the controller sees 4.8 deg of roll error
    assert cli.main(["replay", str(bag), "--plant", "nonlinear", "--tolerance", "0"]) == 0


@pytest.mark.slow
def test_simulate_on_the_nonlinear_plant_then_replay(tmp_path, capsys):
    """``heli-lmi simulate --plant nonlinear`` (synthesis, 20 s recorded) replays with difference 0."""
    out = tmp_path / "run_nl"
    assert cli.main(["simulate", "--plant", "nonlinear", "--out", str(out), "--no-figures"]) == 0
    assert "on the nonlinear plant" in capsys.readouterr().out
    assert yaml.safe_load((out / "summary.json").read_text())["plant_model"] == "nonlinear"
    assert cli.main(["replay", str(out / "run"), "--plant", "nonlinear", "--tolerance", "0"]) == 0
    assert "largest |recorded - recomputed| = 0 " in capsys.readouterr().out


def test_the_command_line_takes_the_plant():
    args = cli.build_parser().parse_args(["simulate", "--plant", "nonlinear"])
    assert cli_common.load_params(args)["plant_model"] == "nonlinear"
    assert cli_common.load_params(cli.build_parser().parse_args(["replay", "bag"]))["plant_model"] == "linear"
    assert cli.main(["simulate", "--plant", "rigid"]) == cli.EXIT_BAD_INPUT
    assert math.isclose(validate({"plant_model": "nonlinear"})["sim_rate"], 500.0)


RATES = np.array([3.0, 0.0, 4.0, 0.0])  # rate limits of two servos, per s


def _row_actuators(actuator, rate_limit):
    """Three actuators: delays off the 1 ms grid and on it (20 ms in all), bandwidths x 1, 0.8, 1.2."""
    return [
        ActuatorModel(actuator.omega * s, actuator.damping, delay, 0.0072, rate_limit)
        for s, delay in ((1.0, 0.0305), (0.8, 0.0213), (1.2, 0.0128))
    ]


@pytest.mark.parametrize(
    ("rate_limit", "per_row"),
    [(np.zeros(4), True), (RATES, True), (RATES, False)],
    ids=["free", "rate-limited", "one for all"],
)
def test_a_batch_with_one_actuator_per_row_is_each_rows_single_plant(trimmed, actuator, rate_limit, per_row):
    """Per-row delays and servo bandwidths: row i is NonlinearPlant with its own (or all with the first one)."""
    heli, point, _ = trimmed
    heavier = replace(heli, phys={**heli.phys, "Ixx": 1.3 * heli.phys["Ixx"]})
    helis, points = [heli, heavier, heli], [point, trim(heavier, 0.0), point]
    acts = _row_actuators(actuator, rate_limit) if per_row else [_row_actuators(actuator, rate_limit)[0]] * 3
    batch = BatchNonlinearPlant(batch_heli(helis), points, DT, acts if per_row else acts[0])
    singles = [NonlinearPlant(h, p, DT, actuator=a) for h, p, a in zip(helis, points, acts, strict=True)]
    commands = np.random.default_rng(6).choice([-1.0, -0.4, 0.0, 0.6, 1.0], (30, 3, 4)) * 0.3
    peak = np.zeros((3, 2))  # each row's largest |rate| of the two servos a limit can hold to 3 and 4 per s
    for k in range(300):
        if k % 10 == 0:
            assert batch.set_command(commands[k // 10])
            assert all(p.set_command(c) for p, c in zip(singles, commands[k // 10], strict=True))
        batch.advance()
        for i, p in enumerate(singles):
            p.advance()
            assert np.array_equal(batch.u_in[i], p.u_in), (k, i)  # each row's own arrivals
            # the servo piece as one gemv a row against the single plant's product: a few ulps a step
            np.testing.assert_allclose(batch.servo[i], p.servo, rtol=0, atol=(k + 1) * 16 * EPS)
            # numpy's sin, cos and sqrt against libm's (last bit) on O(1) states, 300 open-loop steps
            np.testing.assert_allclose(batch.state[i], p.state, rtol=0, atol=1e-12)
            peak[i] = np.maximum(peak[i], np.abs(p.servo[[1, 5]]))
    if rate_limit.any():  # the limits held every row's rates at them
        np.testing.assert_array_equal(peak, np.broadcast_to(rate_limit[[0, 2]], peak.shape))
    else:  # free, every row's rates went past them: the limited case binds
        assert (peak > RATES[[0, 2]]).all()
    assert len({float(np.abs(p.state[3:6]).max()) for p in singles}) == 3  # three different flights


def test_a_batch_of_row_actuators_refuses_what_it_cannot_fly_and_keeps_a_finished_row(trimmed, actuator):
    """Mismatched actuators and bad commands are refused; a row already at a step's end is kept bit for bit."""
    heli, point, _ = trimmed
    acts = _row_actuators(actuator, RATES)
    helis, points = batch_heli([heli] * 3), [point] * 3
    for wrong in ([*acts[:2], replace(acts[2], rate_limit=np.ones(4))], acts[:2]):
        with pytest.raises(ConfigError, match=r"^BatchNonlinearPlant: one actuator per helicopter"):
            BatchNonlinearPlant(helis, points, DT, wrong)
    assert BatchNonlinearPlant(batch_heli([heli]), [point], DT, acts[1:2]).servo.shape == (1, 8)
    batch = BatchNonlinearPlant(helis, points, DT, acts)
    assert batch.set_command(np.full((3, 4), 0.2))
    for bad in (np.zeros(4), np.full((3, 4), np.nan)):
        assert not batch.set_command(bad)
    np.testing.assert_array_equal(batch.u, np.full((3, 4), 0.2))
    batch.advance()
    batch.state[0, 3] = 1e300  # overflowing loads: an RK4 step of length 0 would make the row NaN
    batch.servo[2, 1] = np.inf
    state, servo = batch.state.copy(), batch.servo.copy()
    with np.errstate(all="ignore"):
        batch._advance_rows(np.array([0, round(DT * 1e9), 0]), np.zeros((3, 4)))
    np.testing.assert_array_equal(batch.state[[0, 2]], state[[0, 2]])
    np.testing.assert_array_equal(batch.servo[[0, 2]], servo[[0, 2]])
    assert not np.array_equal(batch.state[1], state[1])  # the moving row moved


def test_a_batch_carries_each_steps_inflows_into_the_next_and_drops_them_for_a_state_set_anew(
    trimmed, actuator, monkeypatch
):
    """BatchNonlinearPlant hands batch_rk4_step the step before's inflows; none at the start or after x is set."""
    import heli_lmi_ros.sim.nonlinear_plant as nonlinear_plant

    heli, point, _ = trimmed
    batch = BatchNonlinearPlant(batch_heli([heli] * 2), [point] * 2, DT, actuator)
    given, returned = [], []
    real = nonlinear_plant.batch_rk4_step

    def spy(*args):
        given.append(args[-1])
        out = real(*args)
        returned.append(out[1])
        return out

    monkeypatch.setattr(nonlinear_plant, "batch_rk4_step", spy)
    batch.set_command(np.full((2, 4), 0.05))
    batch.advance()
    batch.advance()
    batch.x = np.zeros((2, len(STATE_NAMES)))
    batch.advance()
    assert given[0] is None and given[1] is returned[0] and given[2] is None
    assert returned[1][1].shape == (2, 2) and np.all(returned[1][1] > 0.0)


@pytest.mark.parametrize("wind", [None, np.array([3.0, -4.0, 1.5])], ids=["still", "wind"])
def test_a_channel_without_a_servo_passes_its_command_through(trimmed, wind):
    """Ideal actuators: a step under command u is the RK4 step of the airframe under trim + u held (in the wind)."""
    heli, point, _ = trimmed
    plant = NonlinearPlant(heli, point, DT, air=None if wind is None else Air(wind))
    u = np.array([0.1, -0.2, 0.05, 0.3])
    assert plant.set_command(u)
    plant.advance()
    # y = D u + y_trim with D = I: sums of exact products, the same controls at every stage up to an ulp
    ref = rk4_step(heli, point.state, point.inputs + u, DT, wind=wind)
    np.testing.assert_allclose(plant.state, ref, rtol=0, atol=4 * EPS)
    assert np.abs(plant.state - point.state).max() > 1e3 * EPS  # the command moved it
    if wind is not None:  # and the wind did too
        assert np.abs(ref - rk4_step(heli, point.state, point.inputs + u, DT)).max() > 1e3 * EPS
