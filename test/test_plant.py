"""Plant core: exact ZOH step against a fine ODE integration; actuator limits; seeded disturbance."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from heli_lmi_ros.errors import ConfigError
from heli_lmi_ros.plant import Plant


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
