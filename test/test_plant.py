"""Plant core: exact ZOH step against a fine ODE integration; actuator limits; seeded disturbance."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.integrate import solve_ivp
from scipy.linalg import expm

from heli_lmi_ros.errors import ConfigError
from heli_lmi_ros.model.actuators import ActuatorModel
from heli_lmi_ros.runtime.plant import Plant


def test_zoh_matches_solve_ivp(model, rng):
    plant = Plant(model, 0.002)
    plant.x = rng.normal(0.0, 0.1, 11)
    x0 = plant.x.copy()
    u = np.array([0.3, -0.2, 0.1, -0.4])
    plant.set_command(u)
    for _ in range(250):
        plant.step()
    sol = solve_ivp(lambda t, x: model.A @ x + model.B @ u, (0.0, 0.5), x0, method="DOP853", rtol=1e-12, atol=1e-12)
    # DOP853 at rtol 1e-12 over fast modes (|lambda| ~ 20 rad/s) is good to ~1e-10 of the state scale.
    assert np.max(np.abs(plant.x - sol.y[:, -1])) < 1e-9 * max(1.0, np.abs(sol.y[:, -1]).max())


def test_actuator_limits_and_refused_commands(model):
    plant = Plant(model, 0.01)
    assert plant.model is model and plant.x.shape == (11,)
    assert plant.set_command(np.array([5.0, -3.0, 0.5, 1.0]))
    assert np.array_equal(plant.applied_input(), [1.0, -1.0, 0.5, 1.0])
    assert not plant.set_command(np.array([np.nan, 0, 0, 0]))
    assert not plant.set_command(np.zeros(3))
    assert np.array_equal(plant.u, [5.0, -3.0, 0.5, 1.0])  # the refused commands changed nothing


def test_disturbance_is_seeded(model):
    a, b, c, default = (*(Plant(model, 0.01, 0.05, seed=s) for s in (7, 7, 8)), Plant(model, 0.01, 0.05))
    d = Plant(model, 0.01, 0.05, seed=0)
    for p in (a, b, c, d, default):
        for _ in range(10):
            p.step()
    assert np.array_equal(a.x, b.x) and not np.allclose(a.x, c.x)
    assert np.array_equal(default.x, d.x)  # the default seed is 0


def test_bad_step():
    with pytest.raises(ConfigError, match="'dt' must be > 0"):
        Plant(None, -1.0)  # type: ignore[arg-type]


@pytest.mark.parametrize("channel", range(4))
@pytest.mark.parametrize("command", [5.0, -5.0, 1.0, -1.0, 0.5, -0.5])
def test_step_clips_each_channel_on_each_side(model, channel, command):
    """step() from rest moves the state by Gamma sat(u): a command beyond +-1 acts as +-1."""
    plant = Plant(model, 0.01)
    u = np.zeros(4)
    u[channel] = command
    assert plant.set_command(u)
    x = plant.step()
    np.testing.assert_array_equal(x, plant.Gamma[:, channel] * np.clip(command, -1.0, 1.0))
    assert plant.t == pytest.approx(0.01)
    np.testing.assert_array_equal(plant.step(), plant.Phi @ x + plant.Gamma[:, channel] * np.clip(command, -1, 1))
    assert plant.t == pytest.approx(0.02)


def test_disturbance_is_added_before_the_limits(model):
    plant = Plant(model, 0.01, disturbance_std=5.0, seed=3)
    plant.set_command(np.array([1.0, -1.0, 0.0, 0.0]))
    applied = np.array([plant.applied_input() for _ in range(200)])
    assert applied.min() == -1.0 and applied.max() == 1.0  # a std of 5 reaches both limits
    assert np.all(applied[:, 0] >= -1.0) and np.all(applied[:, 1] <= 1.0)
    # Inside the limits, the disturbance is exactly the seeded normal draw.
    quiet = Plant(model, 0.01, disturbance_std=1e-3, seed=3)
    draw = np.random.default_rng(3).normal(0.0, 1e-3, 4)
    np.testing.assert_array_equal(quiet.applied_input(), draw)


@pytest.mark.parametrize("dt", [0.0, np.nan, np.inf, -0.01])
def test_bad_steps(model, dt):
    with pytest.raises(ConfigError, match="'dt' must be > 0"):
        Plant(model, dt)


# ---------------------------------------------------------------- actuators: delay line, servos, limits


class _Tiny:
    """A two-state, two-input airframe (the Plant reads only A and B)."""

    A = np.array([[-1.0, 2.0], [-3.0, -0.5]])
    B = np.array([[1.0, 0.0], [0.5, 2.0]])


def _gamma(h):
    """ZOH input matrix of the tiny airframe over h s, by the augmented exponential."""
    M = np.zeros((4, 4))
    M[:2, :2], M[:2, 2:] = _Tiny.A * h, _Tiny.B * h
    E = expm(M)
    return E[:2, :2], E[:2, 2:]


def test_delay_line_gives_each_command_to_the_servos_delay_later():
    """A 25 ms delay, 10 ms steps: u reaches the airframe at 25 ms, inside the third step (exact pieces)."""
    act = ActuatorModel(np.zeros(2), np.ones(2), actuator_delay=0.02, computation_delay=0.005)
    plant = Plant(_Tiny, 0.01, actuator=act)
    u1, u2 = np.array([0.3, -0.2]), np.array([-0.1, 0.4])
    assert plant.set_command(u1)
    assert np.array_equal(plant.u, u1) and np.array_equal(plant.u_in, np.zeros(2))  # held, not yet arrived
    plant.step()
    assert plant.set_command(u2)
    plant.step()
    np.testing.assert_array_equal(plant.x, np.zeros(2))  # nothing arrived by 20 ms
    assert np.array_equal(plant.u_in, np.zeros(2)) and np.array_equal(plant.u, u2)
    x = plant.step().copy()
    np.testing.assert_allclose(x, _gamma(0.005)[1] @ u1, rtol=1e-12, atol=1e-15)  # u1 from 25 ms to 30 ms
    assert np.array_equal(plant.u_in, u1)
    x2 = plant.step()  # u1 to 35 ms, then u2
    Phi5, G5 = _gamma(0.005)
    np.testing.assert_allclose(x2, Phi5 @ (Phi5 @ x + G5 @ u1) + G5 @ u2, rtol=1e-12, atol=1e-15)
    assert np.array_equal(plant.u_in, u2) and plant.t == pytest.approx(0.04)


def test_a_delay_of_whole_steps_shifts_the_input():
    """A delay of exactly two steps: the state is the undelayed one two steps later."""
    act = ActuatorModel(np.zeros(2), np.ones(2), actuator_delay=0.02)
    delayed, direct = Plant(_Tiny, 0.01, actuator=act), Plant(_Tiny, 0.01)
    U = np.random.default_rng(2).uniform(-0.5, 0.5, (8, 2))
    xd, xs = [], []
    for u in U:
        delayed.set_command(u)
        direct.set_command(u)
        xd.append(delayed.step().copy())
        xs.append(direct.step().copy())
    np.testing.assert_allclose(np.array(xd)[2:], np.array(xs)[:-2], rtol=1e-12, atol=1e-15)
    np.testing.assert_array_equal(np.array(xd)[:2], np.zeros((2, 2)))


def test_no_delay_takes_the_command_at_once():
    plant = Plant(_Tiny, 0.01, actuator=ActuatorModel(np.array([30.0, 0.0]), np.ones(2)))
    u = np.array([0.2, 0.1])
    plant.set_command(u)
    assert np.array_equal(plant.u_in, u) and not plant._queue


def test_servo_states_follow_the_airframe_and_the_clock_is_in_nanoseconds():
    act = ActuatorModel(np.array([30.0, 0.0]), np.array([0.5, 1.0]))
    plant = Plant(_Tiny, 0.1, actuator=act)
    assert plant.xs.shape == (4,) and plant.x.shape == (2,) and plant.n == 2
    plant.x = np.array([1.0, 2.0])
    np.testing.assert_array_equal(plant.xs, [1.0, 2.0, 0.0, 0.0])  # the setter leaves the servo states
    for _ in range(3):
        plant.step()
    assert plant.t == 0.3  # 3 x 100 000 000 ns, not 0.30000000000000004
    A_p, B_p = act.plant(_Tiny.A, _Tiny.B)
    np.testing.assert_array_equal(plant.A_p, A_p)
    np.testing.assert_array_equal(plant.B_p, B_p)


def test_servo_travel_is_limited_to_one():
    """A lightly damped servo driven to +1 overshoots its travel: the position is clipped at each step end."""
    act = ActuatorModel(np.array([30.0, 30.0]), np.array([0.1, 0.1]))
    plant = Plant(_Tiny, 0.005, actuator=act)
    plant.set_command(np.array([1.0, 0.5]))
    pos = []
    for _ in range(60):
        plant.step()
        pos.append(plant.xs[[2, 4]].copy())
    pos = np.array(pos)
    assert pos[:, 0].max() == 1.0 and np.sum(pos[:, 0] == 1.0) > 1  # held at the stop
    assert pos[:, 1].max() > 0.5 * 1.5 and pos[:, 1].max() < 1.0  # the other overshoots freely, inside travel
    plant.set_command(np.array([-1.0, -1.0]))
    for _ in range(60):
        plant.step()
        assert plant.xs[2] >= -1.0 and plant.xs[4] >= -1.0
    assert plant.xs[[2, 4]].min() >= -1.0


def test_servo_rate_limit_applies_only_where_set():
    act = ActuatorModel(np.array([30.0, 30.0]), np.array([0.7, 0.7]), rate_limit=np.array([2.0, 0.0]))
    plant = Plant(_Tiny, 0.002, actuator=act)
    plant.set_command(np.array([0.8, 0.8]))
    rates = []
    for _ in range(100):
        plant.step()
        rates.append(plant.xs[[3, 5]].copy())
    rates = np.array(rates)
    assert rates[:, 0].max() == 2.0  # clipped at the limit
    assert rates[:, 1].max() > 5.0  # no limit: 0.8 wn e^{-...} peak
    plant.set_command(np.array([-0.8, -0.8]))
    back = []
    for _ in range(100):
        plant.step()
        back.append(plant.xs[[3, 5]].copy())
    back = np.array(back)
    assert back[:, 0].min() == -2.0 and back[:, 0].max() < 2.0  # clipped on the way back too
    assert back[:, 1].min() < -5.0


def test_a_rate_limit_below_one_is_a_limit_too():
    act = ActuatorModel(np.array([30.0, 30.0]), np.array([0.7, 0.7]), rate_limit=np.array([0.5, 0.0]))
    plant = Plant(_Tiny, 0.002, actuator=act)
    free = Plant(_Tiny, 0.002, actuator=ActuatorModel(act.omega, act.damping))
    for p in (plant, free):
        p.set_command(np.array([0.8, 0.0]))
    rates = []
    for _ in range(100):
        plant.step()
        free.step()
        rates.append(plant.xs[3])
    assert max(rates) == 0.5 and min(rates) >= 0.0
    assert plant.xs[2] < 0.5 * free.xs[2]  # slowed to about a ramp
