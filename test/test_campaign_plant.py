"""The campaign's plant: a control period as one exact map equals its sub-steps, and the servo limits still act.

Referee: the same plant stepped sub-step by sub-step (``_BatchPlant.step``, the Plant's pieces, cuts and
limits, itself checked against :class:`heli_lmi_ros.runtime.plant.Plant` through the campaign's embedded-run tests).
"""

from __future__ import annotations

import copy

import numpy as np
import pytest

from heli_lmi_ros.model.actuators import ActuatorModel
from heli_lmi_ros.model.hover import load_model
from heli_lmi_ros.sim.campaign import _BatchPlant

T, N_SUB = 0.01, 5
#: Round-off allowed between a period's map and the product of its sub-steps: both are exact ZOH of the same
#: system, so they differ by a few ulps of the state per period (the plant here is not in a loop: the
#: airframe's unstable hover modes grow both runs alike over the 60 periods, to |x| ~ 10).
RTOL = 1e-11


def _models(N: int = 3) -> tuple[np.ndarray, np.ndarray]:
    m = load_model()
    scale = np.linspace(0.9, 1.1, N)
    return np.stack([m.A * s for s in scale]), np.stack([m.B / s for s in scale])


def _actuator(delay: float, rate_limit: float = 0.0, omega: float = 36.0) -> ActuatorModel:
    return ActuatorModel(
        omega=np.full(4, omega), damping=np.full(4, 0.5), actuator_delay=delay, rate_limit=np.full(4, rate_limit)
    )


def _fly(plant: _BatchPlant, commands: np.ndarray, fused: bool) -> np.ndarray:
    """Set each period's command (periods, N, m) and advance; return the states at the periods' ends."""
    out = []
    for u in commands:
        plant.set_command(u)
        if fused:
            plant.period(N_SUB)
        else:
            for _ in range(N_SUB):
                plant.step()
        out.append(plant.xs.copy())
    return np.array(out)


@pytest.mark.parametrize(
    "actuator",
    [
        None,  # ideal: no servos, no delay
        _actuator(0.04),  # the default loop: the delay a whole number of periods
        _actuator(0.0333),  # a command reaching the servos inside a period, off the sub-step grid
        _actuator(0.0034),  # inside the first sub-step of the period
        _actuator(0.006),  # on a sub-step boundary inside the period
    ],
    ids=["ideal", "40ms", "33.3ms", "3.4ms", "6ms"],
)
def test_a_period_map_is_its_sub_steps_to_round_off(actuator, rng):
    A, B = _models()
    commands = rng.uniform(-0.3, 0.3, (60, A.shape[0], 4))  # small: no servo limit binds
    sub = _fly(_BatchPlant(A, B, actuator, T / N_SUB), commands, fused=False)
    fused = _fly(_BatchPlant(A, B, actuator, T / N_SUB), commands, fused=True)
    assert np.abs(sub).max() > 1e-2  # it moved
    np.testing.assert_allclose(fused, sub, rtol=0, atol=RTOL * np.abs(sub).max())
    assert not np.array_equal(fused[:, 0], fused[:, 1])  # the models differ


def _period_both_ways(plant: _BatchPlant) -> tuple[np.ndarray, np.ndarray]:
    """Advance ``plant`` one period (:meth:`period`) and a copy of it by sub-steps; return both end states."""
    ref = copy.deepcopy(plant)
    plant.period(N_SUB)
    for _ in range(N_SUB):
        ref.step()
    return plant.xs.copy(), ref.xs


@pytest.mark.parametrize("rate_limit", [0.0, 2.0], ids=["travel", "rate"])
def test_where_a_servo_limit_binds_the_period_is_its_sub_steps_bit_for_bit(rate_limit):
    """Full-scale commands make the underdamped servos (zeta 0.5) overshoot 1, or pass a 2 /s rate limit."""
    A, B = _models()
    n, bound = A.shape[1], rate_limit or 1.0
    plant = _BatchPlant(A, B, _actuator(0.0333, rate_limit), T / N_SUB)
    binding = 0
    for k in range(40):
        plant.set_command(np.tile([1.0, -1.0, 1.0, -1.0], (A.shape[0], 1)) * (-1) ** (k // 10))
        start = copy.deepcopy(plant)
        fused, sub = _period_both_ways(plant)
        servo = sub[:, n + 1 :: 2] if rate_limit else sub[:, n::2]
        probe = copy.deepcopy(start)
        hit = False
        for _ in range(N_SUB):  # did a limit bind at any sub-step's end?
            probe.step()
            s = probe.xs[:, n + 1 :: 2] if rate_limit else probe.xs[:, n::2]
            hit |= bool((np.abs(s) == bound).any())
        if hit:
            binding += 1
            np.testing.assert_array_equal(fused, sub)
        else:
            np.testing.assert_allclose(fused, sub, rtol=0, atol=RTOL * max(np.abs(sub).max(), 1.0))
        assert np.abs(servo).max() <= bound
    assert binding >= 5  # the limits did bind, in several periods


def test_the_limit_check_sees_an_overshoot_that_is_over_by_the_periods_end():
    """A 900 rad/s servo passes 1 between 2.7 and 6.7 ms: clipped at the 4 and 6 ms sub-step ends only."""
    A, B = _models(1)
    n = A.shape[1]
    plant = _BatchPlant(A, B, _actuator(0.0, omega=900.0), T / N_SUB)
    plant.set_command(np.ones((1, 4)))
    probe = copy.deepcopy(plant)
    ends = []
    for _ in range(N_SUB):
        probe.step()
        ends.append(probe.xs[0, n::2].copy())
    fused, sub = _period_both_ways(plant)
    assert (ends[1] == 1.0).all() and (np.abs(sub[0, n::2]) < 1.0).all()  # inner ends clipped, the last not
    np.testing.assert_array_equal(fused, sub)


def test_two_commands_in_one_period_are_followed_sub_step_by_sub_step(rng):
    """Both commands set at t = 0 reach the servos together, 33.3 ms on: that period is stepped by sub-steps."""
    A, B = _models()
    plant = _BatchPlant(A, B, _actuator(0.0333), T / N_SUB)
    plant.set_command(rng.uniform(-0.2, 0.2, (3, 4)))
    plant.set_command(rng.uniform(-0.2, 0.2, (3, 4)))
    for _ in range(3):
        plant.period(N_SUB)
    assert len([a for a, _ in plant.queue if a < plant.t_ns + N_SUB * plant.h_ns]) == 2
    fused, sub = _period_both_ways(plant)
    np.testing.assert_array_equal(fused, sub)
    assert not plant.queue
