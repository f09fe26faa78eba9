"""Actuator model: validation, the servo bank and its series connection, delays, parameters, digest."""

from __future__ import annotations

import hashlib
import json
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.linalg import expm

from heli_lmi_ros.errors import ConfigError
from heli_lmi_ros.model.actuators import (
    IDEAL_PARAMS,
    STATE_TRIGGER_DELAY,
    ActuatorModel,
    computation_delay,
    from_params,
)

NAMES = ("lon", "lat", "col", "ped")


def _servo_tf(omega, damping, w):
    """Second-order servo ``wn^2 / (s^2 + 2 zeta wn s + wn^2)`` at s = j w; 1 where wn = 0 (no servo)."""
    s = 1j * w
    out = np.ones(omega.size, dtype=complex)
    on = omega > 0.0
    out[on] = omega[on] ** 2 / (s * s + 2.0 * damping[on] * omega[on] * s + omega[on] ** 2)
    return out


def _params(**over):
    p = {
        "servo_omega": [36.0, 36.0, 36.0, 44.0],
        "servo_damping": [0.5, 0.5, 0.5, 0.6],
        "servo_rate_limit": [0.0],
        "actuator_delay": 0.03,
        "computation_delay": -1.0,
        "control_rate": 100.0,
        "control_trigger": "timer",
    }
    p.update(over)
    return p


# ---------------------------------------------------------------- validation


@pytest.mark.parametrize(
    ("kwargs", "needle"),
    [
        ({"omega": [-1.0, 2.0]}, "'servo_omega' must be finite and >= 0.0, got [-1.0, 2.0]"),
        ({"omega": [np.nan, 2.0]}, "'servo_omega' must be finite"),
        ({"omega": [np.inf, 2.0]}, "'servo_omega' must be finite"),
        ({"rate_limit": [0.0, -0.5]}, "'servo_rate_limit' must be finite and >= 0.0, got [0.0, -0.5]"),
        ({"rate_limit": [0.0, np.inf]}, "'servo_rate_limit' must be finite"),
        ({"rate_limit": np.nan}, "'servo_rate_limit' must be finite"),
        ({"damping": [0.0, 1.0]}, "'servo_damping' must be finite and > 0, got [0.0, 1.0]"),
        ({"damping": [1.0, -0.1]}, "'servo_damping' must be finite and > 0"),
        ({"damping": [1.0, np.nan]}, "'servo_damping' must be finite and > 0"),
        ({"damping": [np.inf, 1.0]}, "'servo_damping' must be finite and > 0"),
        ({"actuator_delay": -1e-9}, "'actuator_delay' must be a finite number >= 0 s, got -1e-09"),
        ({"actuator_delay": math.inf}, "'actuator_delay' must be a finite number >= 0 s"),
        ({"actuator_delay": math.nan}, "'actuator_delay' must be a finite number"),
        ({"computation_delay": -0.01}, "'computation_delay' must be a finite number >= 0 s, got -0.01"),
        ({"computation_delay": math.inf}, "'computation_delay' must be a finite number"),
    ],
)
def test_bad_values_are_refused_by_name(kwargs, needle):
    args = {"omega": [10.0, 0.0], "damping": [0.5, 1.0], **kwargs}
    with pytest.raises(ConfigError) as err:
        ActuatorModel(**args)
    assert needle in str(err.value)


def test_boundary_values_are_accepted():
    a = ActuatorModel([0.0, 0.0], [1e-12, 1e-12], 0.0, 0.0, [0.0, 0.0])
    assert a.is_ideal and a.delay == 0.0


def test_fields_are_float_vectors_of_m_entries():
    a = ActuatorModel([10, 0, 3], [1, 2, 3])
    assert a.m == 3
    for v in (a.omega, a.damping, a.rate_limit):
        assert v.dtype == float and v.shape == (3,)
    np.testing.assert_array_equal(a.rate_limit, np.zeros(3))  # None: no limit
    b = ActuatorModel(np.array([[5.0]]), 0.7, rate_limit=2.5)
    assert b.m == 1 and b.omega.shape == (1,) and b.damping.shape == (1,) and b.rate_limit.tolist() == [2.5]
    row = ActuatorModel(np.array([[36.0, 44.0]]), np.array([[0.5, 0.6]]))  # any shape of m entries
    assert row.omega.shape == row.damping.shape == (2,)
    assert row.servo_bank()[0][3, 3] == -2 * 0.6 * 44.0
    c = ActuatorModel([1.0, 2.0], [1.0, 1.0], rate_limit=3)
    assert c.rate_limit.tolist() == [3.0, 3.0] and c.rate_limit.dtype == float  # one value for every channel
    # integers name the same model as floats (the digest is of the JSON text: 3 and 3.0 differ there)
    assert c.digest() == ActuatorModel([1.0, 2.0], [1.0, 1.0], rate_limit=[3.0, 3.0]).digest()
    assert ActuatorModel([1, 2], [1, 1]).digest() == ActuatorModel([1.0, 2.0], [1.0, 1.0]).digest()
    c.rate_limit[0] = 9.0  # a copy of its own, writable
    assert c.rate_limit.tolist() == [9.0, 3.0]


def test_ideal_and_delays():
    a = ActuatorModel.ideal(4)
    assert a.m == 4 and a.is_ideal and a.servo_channels.size == 0
    np.testing.assert_array_equal(a.omega, np.zeros(4))
    np.testing.assert_array_equal(a.damping, np.ones(4))
    assert a.actuator_delay == 0.0 and a.computation_delay == 0.0 and a.rate_limit.tolist() == [0.0] * 4
    d = ActuatorModel(np.zeros(2), np.ones(2), actuator_delay=0.03, computation_delay=0.01)
    assert d.delay == pytest.approx(0.04) and not d.is_ideal  # a delay alone is not ideal
    assert not ActuatorModel(np.zeros(2), np.ones(2), computation_delay=1e-6).is_ideal
    assert not ActuatorModel([0.0, 5.0], np.ones(2)).is_ideal  # a servo alone is not ideal


def test_servo_channels_and_state_names():
    a = ActuatorModel([36.0, 0.0, 36.0, 44.0], np.full(4, 0.5))
    assert a.servo_channels.tolist() == [0, 2, 3]
    assert a.servo_state_names(NAMES) == (
        "servo_lon",
        "servo_lon_rate",
        "servo_col",
        "servo_col_rate",
        "servo_ped",
        "servo_ped_rate",
    )
    assert ActuatorModel.ideal(4).servo_state_names(NAMES) == ()


# ---------------------------------------------------------------- servo bank and series connection


def test_servo_bank_matrices():
    a = ActuatorModel([36.0, 0.0, 44.0], [0.5, 1.0, 0.6])
    A_s, B_s, C_s, D_s = a.servo_bank()
    np.testing.assert_array_equal(
        A_s, [[0, 1, 0, 0], [-(36.0**2), -36.0, 0, 0], [0, 0, 0, 1], [0, 0, -(44.0**2), -2 * 0.6 * 44.0]]
    )
    np.testing.assert_array_equal(B_s, [[0, 0, 0], [36.0**2, 0, 0], [0, 0, 0], [0, 0, 44.0**2]])
    np.testing.assert_array_equal(C_s, [[1, 0, 0, 0], [0, 0, 0, 0], [0, 0, 1, 0]])
    np.testing.assert_array_equal(D_s, np.diag([0.0, 1.0, 0.0]))


@settings(max_examples=30, deadline=None)
@given(
    omega=st.lists(st.sampled_from([0.0, 5.0, 36.0, 44.0, 120.0]), min_size=1, max_size=4),
    zeta=st.floats(0.05, 3.0),
    w=st.floats(0.0, 300.0),
)
def test_servo_bank_is_the_second_order_servo(omega, zeta, w):
    """``C_s (jw - A_s)^-1 B_s + D_s = diag(wn^2 / (s^2 + 2 zeta wn s + wn^2))``, identity without a servo."""
    omega = np.array(omega)
    damping = np.full(omega.size, zeta)
    A_s, B_s, C_s, D_s = ActuatorModel(omega, damping).servo_bank()
    G = C_s @ np.linalg.solve(1j * w * np.eye(A_s.shape[0]) - A_s, B_s) + D_s if A_s.size else D_s
    np.testing.assert_allclose(G, np.diag(_servo_tf(omega, damping, w)), rtol=1e-9, atol=1e-12)


def test_servo_step_response_is_the_textbook_one():
    """A unit step into the servo: ``1 - e^{-zeta wn t} (cos wd t + zeta / sqrt(1 - zeta^2) sin wd t)``."""
    wn, z = 36.0, 0.5  # the swashplate servo
    A_s, B_s, C_s, _ = ActuatorModel([wn], [z]).servo_bank()
    M = np.zeros((3, 3))
    M[:2, :2], M[:2, 2:] = A_s, B_s
    wd = wn * math.sqrt(1 - z * z)
    for t in (0.01, 0.05, 0.087, 0.3):
        y = (C_s @ expm(M * t)[:2, 2:])[0, 0]
        exact = 1 - math.exp(-z * wn * t) * (math.cos(wd * t) + z / math.sqrt(1 - z * z) * math.sin(wd * t))
        assert y == pytest.approx(exact, abs=1e-12)


@settings(max_examples=25, deadline=None)
@given(seed=st.integers(0, 10_000), w=st.floats(0.0, 200.0), pattern=st.sampled_from([(1, 1), (0, 1), (1, 0), (0, 0)]))
def test_plant_is_the_airframe_in_series_with_the_servos(seed, w, pattern):
    """The airframe rows of ``(jw - A_p)^-1 B_p`` are ``(jw - A)^-1 B S(jw)``; the servo rows ``(jw - A_s)^-1 B_s``."""
    rng = np.random.default_rng(seed)
    n, m = 3, 2
    A, B = rng.normal(size=(n, n)), rng.normal(size=(n, m))
    omega = np.array(pattern, dtype=float) * rng.uniform(5.0, 50.0, m)
    damping = rng.uniform(0.1, 1.5, m)
    act = ActuatorModel(omega, damping)
    A_p, B_p = act.plant(A, B)
    k2 = 2 * int(sum(pattern))
    assert A_p.shape == (n + k2, n + k2) and B_p.shape == (n + k2, m)
    s = 1j * w + 0.3  # off the imaginary axis: A may have eigenvalues on it
    G_p = np.linalg.solve(s * np.eye(n + k2) - A_p, B_p)
    S = np.diag(_servo_tf(omega, damping, (s / 1j)))
    np.testing.assert_allclose(G_p[:n], np.linalg.solve(s * np.eye(n) - A, B) @ S, rtol=1e-8, atol=1e-10)
    A_s, B_s, _, _ = act.servo_bank()
    if k2:
        np.testing.assert_allclose(G_p[n:], np.linalg.solve(s * np.eye(k2) - A_s, B_s), rtol=1e-8, atol=1e-10)
    np.testing.assert_array_equal(A_p[:n, :n], A)
    np.testing.assert_array_equal(A_p[n:, :n], np.zeros((k2, n)))  # the servos do not see the airframe


def test_ideal_plant_is_the_airframe():
    rng = np.random.default_rng(1)
    A, B = rng.normal(size=(4, 4)), rng.normal(size=(4, 3))
    A_p, B_p = ActuatorModel.ideal(3).plant(A, B)
    np.testing.assert_array_equal(A_p, A)
    np.testing.assert_array_equal(B_p, B)


# ---------------------------------------------------------------- describe, digest


def test_describe_and_digest():
    a = ActuatorModel([36.0, 44.0], [0.5, 0.6], 0.03, 0.01, [2.0, 0.0])
    d = a.describe()
    assert d == {
        "servo_omega": [36.0, 44.0],
        "servo_damping": [0.5, 0.6],
        "servo_rate_limit": [2.0, 0.0],
        "actuator_delay": 0.03,
        "computation_delay": 0.01,
    }
    json.dumps(d)  # JSON-ready: plain lists and floats
    assert a.digest() == hashlib.sha256(json.dumps(d, sort_keys=True).encode()).hexdigest()
    # the digest names the model in gains files already written: it must never change
    assert a.digest() == "b43ee5cfc0cffff405897c44c5fa0016531268d8372904a4eb5324afd6fb2c9a"
    assert ActuatorModel([36.0, 44.0], [0.5, 0.6], 0.03, 0.01, [2.0, 0.0]).digest() == a.digest()
    for other in (
        ActuatorModel([36.0, 45.0], [0.5, 0.6], 0.03, 0.01, [2.0, 0.0]),
        ActuatorModel([36.0, 44.0], [0.5, 0.7], 0.03, 0.01, [2.0, 0.0]),
        ActuatorModel([36.0, 44.0], [0.5, 0.6], 0.04, 0.01, [2.0, 0.0]),
        ActuatorModel([36.0, 44.0], [0.5, 0.6], 0.03, 0.0, [2.0, 0.0]),
        ActuatorModel([36.0, 44.0], [0.5, 0.6], 0.03, 0.01, [2.0, 1.0]),
    ):
        assert other.digest() != a.digest()


# ---------------------------------------------------------------- parameters


def test_computation_delay_resolution():
    assert computation_delay(_params(computation_delay=0.004)) == 0.004
    assert computation_delay(_params(computation_delay=0.0)) == 0.0  # zero is a value, not "automatic"
    assert isinstance(computation_delay(_params(computation_delay=0)), float)
    assert computation_delay(_params(control_rate=50.0)) == 1.0 / 50.0  # timer: one period
    assert computation_delay(_params(control_trigger="state", control_rate=50.0)) == STATE_TRIGGER_DELAY == 0.0025
    assert computation_delay(_params(computation_delay=-1e-12, control_rate=200.0)) == 1.0 / 200.0


def test_from_params():
    a = from_params(_params(), 4)
    assert a.omega.tolist() == [36.0, 36.0, 36.0, 44.0] and a.damping.tolist() == [0.5, 0.5, 0.5, 0.6]
    assert a.rate_limit.tolist() == [0.0] * 4
    assert a.actuator_delay == 0.03 and a.computation_delay == 0.01 and a.delay == pytest.approx(0.04)
    assert from_params(_params(), 4, with_computation=False).computation_delay == 0.0
    b = from_params(_params(servo_omega=[20.0], servo_damping=0.7, servo_rate_limit=[1, 2, 3, 4], actuator_delay=0), 4)
    assert b.omega.tolist() == [20.0] * 4 and b.damping.tolist() == [0.7] * 4 and b.rate_limit.tolist() == [1, 2, 3, 4]
    assert isinstance(b.actuator_delay, float)
    b.omega[0] = 1.0  # broadcast copies, so each channel is its own
    assert b.omega.tolist() == [1.0, 20.0, 20.0, 20.0]
    one = from_params(_params(servo_omega=[3.0], servo_damping=[0.2], servo_rate_limit=[0.0]), 1)
    assert one.m == 1


@pytest.mark.parametrize("name", ["servo_omega", "servo_damping", "servo_rate_limit"])
def test_from_params_refuses_a_wrong_channel_count(name):
    with pytest.raises(ConfigError, match=f"'{name}' must have 1 or 4 entries \\(one per input\\), got 2"):
        from_params(_params(**{name: [1.0, 2.0]}), 4)
    with pytest.raises(ConfigError, match="got 5"):
        from_params(_params(**{name: [1.0] * 5}), 4)


def test_ideal_params_give_the_ideal_loop():
    a = from_params(_params(**IDEAL_PARAMS), 4)
    assert a.is_ideal and a.delay == 0.0
