"""The campaign's plant: a control period as one exact map equals its sub-steps, and the servo limits still act.

Referee: the same plant stepped sub-step by sub-step (``_BatchPlant.step``, the Plant's pieces, cuts and
limits, itself checked against :class:`heli_lmi_ros.runtime.plant.Plant` through the campaign's embedded-run tests).
"""

from __future__ import annotations

import copy
from dataclasses import replace

import numpy as np
import pytest

from heli_lmi_ros.model.actuators import ActuatorModel
from heli_lmi_ros.model.hover import load_model
from heli_lmi_ros.runtime.plant import Plant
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


def _actuator(delay: float, rate_limit: float | np.ndarray = 0.0, omega: float = 36.0) -> ActuatorModel:
    return ActuatorModel(
        omega=np.full(4, omega),
        damping=np.full(4, 0.5),
        actuator_delay=delay,
        rate_limit=np.broadcast_to(rate_limit, (4,)).astype(float),
    )


def _actuators() -> list[ActuatorModel | None]:
    return [
        None,  # ideal: no servos, no delay
        _actuator(0.04),  # the default loop: the delay a whole number of periods
        _actuator(0.0333),  # a command reaching the servos inside a period, off the sub-step grid
        _actuator(0.0034),  # inside the first sub-step of the period
        _actuator(0.006),  # on a sub-step boundary inside the period
        _actuator(0.0034, omega=0.0),  # a delay and no servos
    ]


IDS = ["ideal", "40ms", "33.3ms", "3.4ms", "6ms", "delay-only"]


@pytest.mark.parametrize("actuator", _actuators(), ids=IDS)
def test_a_period_map_is_its_sub_steps_to_round_off(actuator, rng, monkeypatch):
    """And no sub-step is taken where no limit binds; over-range commands are clipped as the sub-steps clip them."""
    A, B = _models()
    scale = 0.3 if actuator is not None and actuator.servo_channels.size else 1.5  # servos: no limit binds
    commands = rng.uniform(-scale, scale, (60, A.shape[0], 4))
    ref = _BatchPlant(A, B, actuator, T / N_SUB)
    sub, held = [], []
    for u in commands:
        ref.set_command(u)
        for _ in range(N_SUB):
            ref.step()
        sub.append(ref.xs.copy())
        held.append(ref.u_in.copy())

    def no_sub_steps(self: _BatchPlant) -> None:
        raise AssertionError("a period was stepped by sub-steps where no limit binds")

    monkeypatch.setattr(_BatchPlant, "step", no_sub_steps)
    plant = _BatchPlant(A, B, actuator, T / N_SUB)
    for k, u in enumerate(commands):
        plant.set_command(u)
        plant.period(N_SUB)
        np.testing.assert_allclose(plant.xs, sub[k], rtol=0, atol=RTOL * np.abs(sub).max())
        np.testing.assert_array_equal(plant.u_in, held[k])  # the command held at the period's end
    assert np.abs(sub).max() > 1e-2  # it moved
    assert not np.array_equal(plant.xs[0], plant.xs[1])  # the models differ


@pytest.mark.parametrize("actuator", [a for a in _actuators() if a is not None and a.servo_channels.size], ids=IDS[1:5])
def test_the_servo_maps_are_the_servo_states_at_each_sub_steps_end(actuator, rng):
    """``s_j`` from ``[s_0; u_old; u_new]`` against the sub-steps themselves, from a random servo state."""
    A, B = _models(1)
    plant = _BatchPlant(A, B, actuator, T / N_SUB)
    n = plant.n
    for _ in range(7):  # past the delay: a command reaches the servos in every period
        plant.set_command(rng.uniform(-0.3, 0.3, (1, 4)))
        plant.period(N_SUB)
    plant.xs[:, n:] = rng.uniform(-0.5, 0.5, (1, plant.xs.shape[1] - n))
    plant.set_command(rng.uniform(-0.3, 0.3, (1, 4)))
    t, period = plant.t_ns, N_SUB * plant.h_ns
    plant._take(t)
    arrivals = [(a[0] - t, u) for a, u in plant.queue if t < a[0] < t + period]
    _, servo = plant._period_maps(N_SUB, np.array([arrivals[0][0] if arrivals else period]))
    u_new = arrivals[0][1] if arrivals else np.zeros((1, 4))
    v = np.concatenate([plant.xs[0, n:], plant.u_in[0], u_new[0]])
    ref = copy.deepcopy(plant)
    for j in range(N_SUB):
        ref.step()
        np.testing.assert_allclose(servo[0, j] @ v, ref.xs[0, n:], rtol=0, atol=1e-13)


def _period_both_ways(plant: _BatchPlant) -> tuple[np.ndarray, np.ndarray]:
    """Advance ``plant`` one period (:meth:`period`) and a copy of it by sub-steps; return both end states."""
    ref = copy.deepcopy(plant)
    plant.period(N_SUB)
    for _ in range(N_SUB):
        ref.step()
    return plant.xs.copy(), ref.xs


@pytest.mark.parametrize("rate_limit", [0.0, np.array([0.8, 0.0, 0.0, 0.0])], ids=["travel", "rate"])
def test_where_a_servo_limit_binds_the_period_is_its_sub_steps_bit_for_bit(rate_limit):
    """A full-scale lon command makes its underdamped servo (zeta 0.5) overshoot 1, or pass its 0.8 /s rate limit."""
    A, B = _models()
    rate = np.any(rate_limit)
    n, bound = A.shape[1], 0.8 if rate else 1.0
    plant = _BatchPlant(A, B, _actuator(0.0333, rate_limit), T / N_SUB)
    binding = 0
    for k in range(40):
        plant.set_command(np.tile([1.0, -0.1, 0.1, -0.1], (A.shape[0], 1)) * (-1) ** (k // 10))
        start = copy.deepcopy(plant)
        fused, sub = _period_both_ways(plant)
        servo = sub[:, [n + 1]] if rate else sub[:, n::2]  # lon's rate: the one limited
        probe = copy.deepcopy(start)
        hit = False
        for _ in range(N_SUB):  # did a limit bind at any sub-step's end?
            probe.step()
            s = probe.xs[:, [n + 1]] if rate else probe.xs[:, n::2]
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
    assert len([a for a, _ in plant.queue if (a < plant.t_ns + N_SUB * plant.h_ns).all()]) == 2
    fused, sub = _period_both_ways(plant)
    np.testing.assert_array_equal(fused, sub)
    assert not plant.queue


def _row_actuators(rate_limit: float) -> list[ActuatorModel]:
    """Three rows' own servos and delays: inside a period, on the 40 ms grid, inside a sub-step."""
    return [
        replace(_actuator(delay, rate_limit), omega=np.full(4, 36.0 * s))
        for delay, s in ((0.0333, 0.8), (0.04, 1.0), (0.0471, 1.2))
    ]


def _period_of_each(refs: list[Plant], u: np.ndarray, xs: np.ndarray) -> np.ndarray:
    """Fly one period of each reference Plant under its row of u; assert xs (the batch's) is their stack, return it."""
    for ref, row in zip(refs, u, strict=True):
        ref.set_command(row)
        for _ in range(N_SUB):
            ref.advance()
    want = np.stack([ref.xs for ref in refs])
    np.testing.assert_allclose(xs, want, rtol=0, atol=RTOL * max(np.abs(want).max(), 1.0))
    return want


@pytest.mark.parametrize(("amplitude", "rate_limit"), [(0.3, 0.0), (1.0, 2.0)], ids=["free", "limits-bind"])
@pytest.mark.parametrize("by_period", [True, False], ids=["period", "sub-steps"])
def test_per_row_actuators_are_plant_with_each_rows_actuator(amplitude, rate_limit, by_period, rng):
    """Row i with its own servo bandwidth and delay against Plant with that actuator, the same commands.

    Full-scale commands make the servos hit their travel and 2 /s rate limits (then :meth:`period` steps by
    sub-steps, which cut each row at its own arrivals); the tolerance is the period test's round-off.
    """
    A, B = _models()
    acts = _row_actuators(rate_limit)
    plant = _BatchPlant(A, B, acts, T / N_SUB)
    model = load_model()
    refs = [Plant(replace(model, A=a, B=b), T / N_SUB, actuator=act) for a, b, act in zip(A, B, acts, strict=True)]
    commands = rng.uniform(-amplitude, amplitude, (60, A.shape[0], 4))
    hit = False
    for u in commands:
        plant.set_command(u)
        if by_period:
            plant.period(N_SUB)
        else:
            for _ in range(N_SUB):
                plant.step()
        want = _period_of_each(refs, u, plant.xs)
        np.testing.assert_array_equal(plant.u_in, np.stack([ref.u_in for ref in refs]))
        hit |= bool((np.abs(want[:, plant.pos]) == 1.0).any() or (np.abs(want[:, plant.pos + 1]) == 2.0).any())
    assert hit == (amplitude == 1.0)  # the limits bound in the full-scale runs only
    assert np.abs(plant.xs[:, plant.n :]).max() > 0.1  # the servos moved


def test_each_rows_own_servos_judge_its_limits():
    """A 36 rad/s row first, a 900 rad/s one second: only the second's servos pass 1 inside the period.

    Judged by the first row's servos the period would be one map and the second row's inner overshoot
    unclipped; judged by its own, the period is stepped and equals Plant with that actuator.
    """
    A, B = _models(2)
    acts = [_actuator(0.0), _actuator(0.0, omega=900.0)]
    plant = _BatchPlant(A, B, acts, T / N_SUB)
    ref = Plant(replace(load_model(), A=A[1], B=B[1]), T / N_SUB, actuator=acts[1])
    u = np.full((2, 4), 0.9)
    plant.set_command(u)
    plant.period(N_SUB)
    ref.set_command(u[1])
    for _ in range(N_SUB):
        ref.advance()
    np.testing.assert_allclose(plant.xs[1], ref.xs, rtol=0, atol=RTOL * max(np.abs(ref.xs).max(), 1.0))
    assert (np.abs(plant.xs[0, plant.n :: 2]) < 0.9).all()  # the slow row's servos still on their way


def test_the_ideal_plant_is_plant_on_each_row(rng):
    """No servos, no delay: each command acts from its period's start, as in Plant."""
    A, B = _models()
    plant = _BatchPlant(A, B, None, T / N_SUB)
    refs = [Plant(replace(load_model(), A=a, B=b), T / N_SUB) for a, b in zip(A, B, strict=True)]
    for u in rng.uniform(-1.5, 1.5, (20, A.shape[0], 4)):
        plant.set_command(u)
        plant.period(N_SUB)
        _period_of_each(refs, u, plant.xs)
