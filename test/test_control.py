"""Controller core: hand-computed law, saturation, input hygiene, staleness failsafe, flapping estimate."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.integrate import solve_ivp
from scipy.linalg import expm, solve_discrete_are

from heli_lmi_ros.certify.sampled import (
    actuator_state_names,
    design_system,
    flying_loop,
    sampled_plant,
    spectral_radius,
)
from heli_lmi_ros.core.linalg import zoh
from heli_lmi_ros.core.reference import ReferenceModel
from heli_lmi_ros.model.actuators import ActuatorModel
from heli_lmi_ros.runtime.controller import (
    COMMAND_NON_FINITE,
    FAILSAFE_STATUSES,
    NO_GAINS,
    NO_STATE,
    OK,
    STALE,
    Controller,
    FlappingEstimator,
)
from heli_lmi_ros.runtime.diagnostics import ERROR, controller_status
from heli_lmi_ros.runtime.law import ActuatorReplica, wrap_angle
from heli_lmi_ros.runtime.plant import Plant

TRACKED = ["u", "v", "w", "psi"]


def _ctrl(model, K=None, L=None, dt=0.01):
    c = Controller(model, dt, state_timeout=0.05, flapping_timeout=0.05, failsafe=np.array([0.0, 0.0, 0.1, 0.0]))
    K = np.zeros((4, 15)) if K is None else K
    L = np.zeros((4, 4)) if L is None else L
    assert c.set_gains(K, L, TRACKED)
    return c


def test_hand_computed_command_and_integrator(model, rng):
    K = rng.normal(0, 0.01, (4, 15))
    L = rng.normal(0, 0.01, (4, 4))
    c = _ctrl(model, K, L)
    x = rng.normal(0, 0.1, 11)
    r = np.array([1.0, 0.5, -0.2, 0.1])
    ab = np.array([0.01, -0.02])
    assert c.update_state(x, 0.0) and c.update_flapping(ab, 0.0) and c.update_reference(r)
    cmd = c.step(0.0)
    xm = x.copy()
    xm[[6, 7]] = ab  # measured flapping replaces the a, b entries
    # psi and r_psi enter from the heading origin, the first command's r_psi (here 0.1)
    xm[10] -= r[3]
    ro = r - np.array([0.0, 0.0, 0.0, r[3]])
    assert cmd.status == OK and not cmd.flapping_estimated and c.heading_origin == r[3]
    np.testing.assert_allclose(cmd.u, K @ np.concatenate([xm, np.zeros(4)]) + L @ ro, rtol=0, atol=1e-15)
    # xi_1 = dt (r - x_t): the next command includes it.
    xi = 0.01 * (ro - xm[[0, 1, 8, 10]])
    c.update_state(x, 0.01)
    c.update_flapping(ab, 0.01)
    cmd2 = c.step(0.01)
    np.testing.assert_allclose(cmd2.u, K @ np.concatenate([xm, xi]) + L @ ro, rtol=0, atol=1e-15)


def test_saturation_is_clipped_flagged_counted_and_stops_integration(model):
    K = np.zeros((4, 15))
    K[0, 0] = 10.0
    c = _ctrl(model, K)
    x = np.zeros(11)
    x[0] = 0.5  # raw lon = 5
    c.update_state(x, 0.0)
    c.update_reference(np.array([1.0, 0, 0, 0]))
    cmd = c.step(0.0)
    assert cmd.u[0] == 1.0 and cmd.raw[0] == pytest.approx(5.0)
    assert cmd.saturated.tolist() == [True, False, False, False]
    assert c.counters.saturated_commands == 1 and c.counters.saturated_per_channel.tolist() == [1, 0, 0, 0]
    assert np.all(c.xi == 0.0)  # conditional integration: frozen while clipped


@pytest.mark.parametrize(
    ("call", "reason"),
    [
        (lambda c: c.update_state(np.full(11, np.nan), 0.0), "state_non_finite"),
        (lambda c: c.update_state(np.zeros(10), 0.0), "state_wrong_size"),
        (lambda c: c.update_state(np.zeros(11), np.inf), "state_non_finite"),
        (lambda c: c.update_reference(np.array([0.0, np.inf, 0.0, 0.0])), "reference_non_finite"),
        (lambda c: c.update_reference(np.zeros(3)), "reference_wrong_size"),
        (lambda c: c.update_flapping(np.array([np.nan, 0.0]), 0.0), "flapping_non_finite"),
        (lambda c: c.set_gains(np.zeros((4, 14)), np.zeros((4, 4)), TRACKED), "gains_wrong_shape"),
        (lambda c: c.set_gains(np.full((4, 15), np.nan), np.zeros((4, 4)), TRACKED), "gains_non_finite"),
        (lambda c: c.set_gains(np.zeros((4, 15)), np.zeros((4, 4)), ["u", "v", "w", "zz"]), "gains_bad_tracked_states"),
    ],
)
def test_bad_input_is_dropped_counted_and_never_commanded(model, call, reason):
    K = np.full((4, 15), 0.01)
    c = _ctrl(model, K)
    x = np.full(11, 0.1)
    c.update_state(x, 0.0)
    c.update_reference(np.ones(4))
    before = c.step(0.0).u
    c2 = _ctrl(model, K)
    c2.update_state(x, 0.0)
    c2.update_reference(np.ones(4))
    assert call(c2) is False
    assert c2.counters.rejected[reason] == 1
    after = c2.step(0.0)
    assert np.all(np.isfinite(after.u)) and np.array_equal(after.u, before)


def test_out_of_order_state_is_dropped(model):
    c = _ctrl(model)
    assert c.update_state(np.zeros(11), 1.0)
    assert not c.update_state(np.ones(11), 0.5)
    assert c.counters.rejected["state_out_of_order"] == 1 and np.all(c.x == 0.0)


def test_stale_state_gives_the_failsafe(model):
    c = _ctrl(model, np.full((4, 15), 0.01))
    assert c.step(0.0).status == NO_STATE
    c.update_state(np.full(11, 0.1), 0.0)
    assert c.step(0.04).status == OK
    stale = c.step(0.06)  # 60 ms after the last state > 50 ms timeout
    assert stale.status == STALE and stale.u.tolist() == [0.0, 0.0, 0.1, 0.0]
    assert c.counters.failsafe_commands == 2


def test_no_gains_publishes_nothing(model):
    c = Controller(model, 0.01)
    c.update_state(np.zeros(11), 0.0)
    cmd = c.step(0.0)
    assert cmd.status == NO_GAINS and cmd.u is None


def _estimate_error(model, dt, T=0.5):
    est = FlappingEstimator(model, dt)
    Phi, Gam = zoh(model.A, model.B, dt)
    x = np.zeros(11)
    u = np.array([0.2, -0.1, 0.0, 0.0])
    for _ in range(round(T / dt)):
        est.step(x, u)
        x = Phi @ x + Gam @ u
    return np.abs(est.ab - x[[6, 7]]).max() / np.abs(x[[6, 7]]).max()


def test_flapping_estimate_converges_to_the_true_flapping(model):
    """Without a flapping topic, (a, b) come from the model's flapping rows driven by q, p and u.

    The estimator holds the measured q, p over a step, an O(dt) approximation of the plant's
    coupled integration, so ten times smaller steps must give about ten times less error.
    """
    coarse, fine = _estimate_error(model, 0.01), _estimate_error(model, 0.001)
    assert coarse < 0.1
    assert fine < coarse / 5
    c = _ctrl(model)
    c.update_state(np.zeros(11), 0.0)
    assert c.step(0.0).flapping_estimated


def test_overflowing_command_falls_to_the_failsafe_and_leaves_the_integrators(model):
    """A finite state of +-1e308 overflows K x to inf - inf = NaN: failsafe, counted, integrators untouched."""
    K = np.zeros((4, 15))
    K[2, [0, 1]] = 10.0  # col = 10 u + 10 v
    c = _ctrl(model, K)
    x = np.zeros(11)
    x[[0, 1]] = [1e308, -1e308]
    c.update_state(np.zeros(11), 0.0)
    c.update_reference(np.array([0.1, 0.0, 0.0, 0.0]))
    c.step(0.0)  # one good step so xi and the estimate are non-zero
    xi, ab, peak = c.xi.copy(), c.estimator.ab.copy(), c.counters.peak_abs_raw.copy()
    assert c.update_state(x, 0.01)  # finite, so accepted as input
    cmd = c.step(0.01)
    assert cmd.status == COMMAND_NON_FINITE and COMMAND_NON_FINITE in FAILSAFE_STATUSES
    assert cmd.u.tolist() == [0.0, 0.0, 0.1, 0.0] and not cmd.saturated.any()
    assert not np.all(np.isfinite(cmd.raw))
    assert c.counters.non_finite_commands == 1 and c.counters.failsafe_commands == 1 and c.counters.commands == 1
    assert np.array_equal(c.xi, xi) and np.array_equal(c.estimator.ab, ab)
    assert np.array_equal(c.counters.peak_abs_raw, peak)
    level, _, message, values = controller_status(c, cmd)  # reported as what it is: an ERROR, not "running"
    assert level == ERROR and message.startswith(COMMAND_NON_FINITE) and values["non_finite_commands"] == 1
    # A sane state afterwards gives the ordinary law again.
    c.update_state(np.zeros(11), 0.02)
    assert c.step(0.02).status == OK


def test_single_overflowing_channel_is_caught(model):
    K = np.zeros((4, 15))
    K[3, 0] = 10.0  # 10 * 1e308 = inf on the pedal only
    c = _ctrl(model, K)
    x = np.zeros(11)
    x[0] = 1e308
    c.update_state(x, 0.0)
    assert c.step(0.0).status == COMMAND_NON_FINITE


@pytest.mark.parametrize("channel", range(4))
@pytest.mark.parametrize("sign", [1.0, -1.0])
def test_saturation_on_each_side_of_each_channel(model, channel, sign):
    K = np.zeros((4, 15))
    K[channel, 0] = 10.0
    c = _ctrl(model, K)
    x = np.zeros(11)
    x[0] = sign * 0.5  # raw = +-5 on `channel`
    c.update_state(x, 0.0)
    c.update_reference(np.array([1.0, 0.0, 0.0, 0.0]))
    cmd = c.step(0.0)
    expected = np.zeros(4)
    expected[channel] = sign
    assert cmd.u.tolist() == expected.tolist() and cmd.raw[channel] == pytest.approx(sign * 5.0)
    assert cmd.saturated.tolist() == [k == channel for k in range(4)]
    assert c.counters.saturated_per_channel.tolist() == [int(k == channel) for k in range(4)]
    assert c.counters.peak_abs_raw[channel] == pytest.approx(5.0)
    assert np.all(c.xi == 0.0)  # no wind-up while clipped, on either side


def test_exactly_one_is_not_saturated_and_integrates(model):
    K = np.zeros((4, 15))
    K[1, 0] = -2.0
    c = _ctrl(model, K)
    x = np.zeros(11)
    x[0] = 0.5  # raw lat = -1 exactly
    c.update_state(x, 0.0)
    c.update_reference(np.array([1.0, 0.0, 0.0, 0.0]))
    cmd = c.step(0.0)
    assert cmd.u[1] == -1.0 and not cmd.saturated.any() and c.counters.saturated_commands == 0
    np.testing.assert_allclose(c.xi, [0.01 * 0.5, 0.0, 0.0, 0.0], rtol=0, atol=1e-17)


def test_integration_resumes_after_the_clip_ends(model):
    K = np.zeros((4, 15))
    K[0, 0] = 10.0
    c = _ctrl(model, K)
    r = np.array([1.0, -0.5, 0.2, 0.1])
    c.update_reference(r)
    x = np.zeros(11)
    x[0] = -0.5  # raw -5: clipped
    c.update_state(x, 0.0)
    c.step(0.0)
    assert np.all(c.xi == 0.0)
    x[0] = 0.05  # raw 0.5: inside
    c.update_state(x, 0.01)
    c.step(0.01)
    np.testing.assert_allclose(c.xi, 0.01 * (r - x[[0, 1, 8, 10]]), rtol=0, atol=1e-17)


@pytest.mark.parametrize("index", range(11))
@pytest.mark.parametrize("bad", [np.nan, np.inf, -np.inf])
def test_one_non_finite_state_entry_is_dropped(model, index, bad):
    c = _ctrl(model)
    x = np.zeros(11)
    x[index] = bad
    assert not c.update_state(x, 0.0)
    assert c.counters.rejected["state_non_finite"] == 1 and c.x is None


@pytest.mark.parametrize("index", range(2))
def test_one_non_finite_flapping_entry_is_dropped(model, index):
    c = _ctrl(model)
    ab = np.zeros(2)
    ab[index] = np.nan
    assert not c.update_flapping(ab, 0.0)
    assert not c.update_flapping(np.zeros(2), np.nan)
    assert c.counters.rejected["flapping_non_finite"] == 2 and c.t_flap == -np.inf


@pytest.mark.parametrize("index", range(4))
def test_one_non_finite_reference_entry_is_dropped(model, index):
    c = _ctrl(model)
    r = np.full(4, 0.5)
    r[index] = np.nan
    assert not c.update_reference(r)
    assert c.counters.rejected["reference_non_finite"] == 1 and np.all(c.r == 0.0)


@pytest.mark.parametrize(("which", "row", "col"), [("K", 0, 0), ("K", 3, 14), ("K", 2, 7), ("L", 0, 0), ("L", 3, 3)])
def test_one_non_finite_gain_is_dropped(model, which, row, col):
    c = _ctrl(model)
    K, L = np.full((4, 15), 0.01), np.full((4, 4), 0.02)
    (K if which == "K" else L)[row, col] = np.nan
    assert not c.set_gains(K, L, TRACKED)
    assert c.counters.rejected["gains_non_finite"] == 1 and np.all(c.K == 0.0) and np.all(c.L == 0.0)


def test_gains_with_duplicate_or_resized_tracking(model):
    c = _ctrl(model)
    assert not c.set_gains(np.zeros((4, 15)), np.zeros((4, 4)), ["u", "u", "w", "psi"])
    assert c.counters.rejected["gains_bad_tracked_states"] == 1
    assert not c.set_gains(np.zeros((4, 15)), np.zeros((4, 3)), TRACKED)
    assert c.counters.rejected["gains_wrong_shape"] == 1
    c.update_reference(np.ones(4))
    c.update_state(np.zeros(11), 0.0)
    c.step(0.0)
    assert np.any(c.xi != 0.0)
    # Same channels again: the reference is kept, the integrators restart.
    assert c.set_gains(np.zeros((4, 15)), np.zeros((4, 4)), TRACKED)
    assert c.r.tolist() == [1.0] * 4 and np.all(c.xi == 0.0)
    # Fewer channels: the old reference no longer fits and is cleared.
    assert c.set_gains(np.zeros((4, 13)), np.zeros((4, 2)), ["w", "psi"])
    assert c.r.tolist() == [0.0, 0.0] and c.xi.shape == (2,) and c.C_t.shape == (2, 11)
    assert c.C_t[0, 8] == 1.0 and c.C_t[1, 10] == 1.0 and c.C_t.sum() == 2.0
    assert not c.update_reference(np.ones(4)) and c.counters.rejected["reference_wrong_size"] == 1


def test_reference_must_be_a_vector(model):
    c = Controller(model, 0.01)
    assert not c.update_reference(np.ones((2, 2)))  # before gains, only the rank is known
    assert c.update_reference(np.ones(3))


def test_out_of_order_times_are_dropped_equal_ones_kept(model):
    c = _ctrl(model)
    assert c.update_state(np.zeros(11), 1.0) and c.update_state(np.full(11, 0.1), 1.0)
    assert not c.update_state(np.ones(11), 0.999)
    assert c.counters.rejected["state_out_of_order"] == 1 and np.all(c.x == 0.1) and c.t_state == 1.0
    ab = np.array([0.01, 0.02])
    assert c.update_flapping(ab, 1.0) and c.update_flapping(ab, 1.0)
    assert not c.update_flapping(np.array([0.5, 0.5]), 0.5)
    assert c.counters.rejected["flapping_out_of_order"] == 1 and c.estimator.ab.tolist() == [0.01, 0.02]
    assert not c.update_flapping(np.zeros(3), 2.0) and c.counters.rejected["flapping_wrong_size"] == 1


def test_timeouts_are_strict(model):
    """A state exactly state_timeout old is still used; a flapping measurement exactly flapping_timeout old too."""
    c = _ctrl(model)
    c.update_state(np.zeros(11), 0.0)
    c.update_flapping(np.zeros(2), 0.0)
    cmd = c.step(0.05)
    assert cmd.status == OK and not cmd.flapping_estimated
    cmd = c.step(0.0500001)
    assert cmd.status == STALE


def test_flapping_estimator_is_the_exact_zoh_of_the_flapping_rows(model, rng):
    """Phi, Gamma are e^{A_ff dt} and its input integral; one step equals the ODE with the rest held."""
    dt = 0.01
    est = FlappingEstimator(model, dt)
    assert est.idx.tolist() == [6, 7] and est.rest.tolist() == [0, 1, 2, 3, 4, 5, 8, 9, 10]
    A_ff = model.A[6:8, 6:8]
    np.testing.assert_allclose(est.Phi, expm(A_ff * dt), rtol=1e-13, atol=0)
    x = rng.normal(0.0, 0.2, 11)
    u = rng.uniform(-1.0, 1.0, 4)
    ab0 = np.array([0.03, -0.01])
    est.reset(ab0)
    got = est.step(x, u)

    def rhs(_t, ab):
        y = x.copy()
        y[6:8] = ab
        return (model.A @ y + model.B @ u)[6:8]

    sol = solve_ivp(rhs, (0.0, dt), ab0, method="DOP853", rtol=1e-13, atol=1e-15)
    np.testing.assert_allclose(got, sol.y[:, -1], rtol=0, atol=1e-13)
    assert np.array_equal(est.ab, got)


def test_defaults_before_any_input(model):
    """Zero failsafe (hover trim), 0.1 s timeouts, no tracked channels, boolean saturation flags."""
    c = Controller(model, 0.01)
    assert c.tracked == [] and c.failsafe.tolist() == [0.0] * 4
    assert c.step(0.0).saturated.tolist() == [False] * 4  # no gains
    assert c.set_gains(np.zeros((4, 15)), np.zeros((4, 4)), TRACKED)
    none = c.step(0.0)
    assert none.status == NO_STATE and none.u.tolist() == [0.0] * 4 and none.saturated.dtype == bool
    assert none.saturated.tolist() == [False] * 4
    c.update_state(np.zeros(11), 1.0)
    c.update_flapping(np.zeros(2), 1.0)
    fresh = c.step(1.09)
    assert fresh.status == OK and not fresh.flapping_estimated
    later = c.step(1.11)
    assert later.status == STALE and later.saturated.tolist() == [False] * 4 and later.saturated.dtype == bool
    c.update_state(np.zeros(11), 1.11)
    assert c.step(1.11).flapping_estimated  # the flapping measurement is 0.11 s old
    assert c.counters.saturated_per_channel.dtype.kind == "i"


def test_staleness_is_measured_from_the_last_state(model):
    c = _ctrl(model)
    c.update_state(np.zeros(11), 10.0)
    assert c.step(10.04).status == OK
    assert c.step(10.06).status == STALE


def test_counters_accumulate(model):
    K = np.zeros((4, 15))
    K[0, 0] = 1.5
    K[2, [0, 1]] = 10.0
    c = _ctrl(model, K)
    x = np.zeros(11)
    x[0] = 1.0  # lon raw 1.5: saturated, even if less than 2
    for t in (0.0, 0.01):
        c.update_state(x, t)
        cmd = c.step(t)
        assert cmd.status == OK and cmd.saturated.tolist() == [True, False, True, False]
    assert c.counters.commands == 2 and c.counters.saturated_commands == 2
    assert c.counters.saturated_per_channel.tolist() == [2, 0, 2, 0]
    x[[0, 1]] = [1e308, -1e308]
    for t in (0.02, 0.03):
        c.update_state(x, t)
        assert c.step(t).status == COMMAND_NON_FINITE
    assert c.counters.non_finite_commands == 2 and c.counters.failsafe_commands == 2 and c.counters.commands == 2


def test_overflow_raises_no_floating_point_warning(model):
    """The overflow is handled, not reported as a RuntimeWarning at 500 Hz."""
    K = np.zeros((4, 15))
    K[2, [0, 1]] = 10.0
    c = _ctrl(model, K)
    x = np.zeros(11)
    x[[0, 1]] = [1e308, -1e308]
    c.update_state(x, 0.0)
    c.update_flapping(np.zeros(2), 0.0)
    with np.errstate(all="raise"):
        cmd = c.step(0.0)
    assert cmd.status == COMMAND_NON_FINITE and cmd.flapping_estimated is False
    assert c.step(0.07).status == STALE
    c.update_state(x, 0.08)
    assert c.step(0.08).flapping_estimated is True


def test_integer_inputs_are_floats(model):
    """A state given as integers still takes the fractional flapping estimate (no integer truncation)."""
    K = np.zeros((4, 15))
    K[0, 6] = 1.0  # lon = a
    c = _ctrl(model, K)
    c.update_flapping(np.array([0.25, 0.0]), 0.0)
    assert c.update_state([1, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0], 0.0)
    assert c.step(0.0).u[0] == 0.25


def test_every_state_may_be_tracked(model):
    c = Controller(model, 0.01)
    assert c.set_gains(np.zeros((4, 22)), np.zeros((4, 11)), model.state_names)
    assert c.C_t.shape == (11, 11) and np.array_equal(c.C_t, np.eye(11))


def test_integrator_overflow_falls_to_the_failsafe(model):
    """An integrator that overflows (r - x_t = 1e308 + 1e308) with a finite command: nothing is integrated."""
    K = np.zeros((4, 15))
    K[0, 11] = 0.1  # lon acts on int_u only
    c = _ctrl(model, K)
    assert c.update_reference(np.array([1e308, 0.0, 0.0, 0.0]))
    x = np.zeros(11)
    x[0] = -1e308
    c.update_state(x, 0.0)
    cmd = c.step(0.0)
    assert cmd.status == COMMAND_NON_FINITE and np.all(np.isfinite(cmd.raw)) and np.all(c.xi == 0.0)
    c.update_reference(np.zeros(4))
    c.update_state(np.zeros(11), 0.01)
    assert c.step(0.01).status == OK and np.all(np.isfinite(c.xi))


# -- heading: wrapped error, origin --------------------------------------------------------------
@pytest.mark.parametrize(
    ("a", "wrapped"),
    [
        (0.0, 0.0),
        (np.pi, np.pi),
        (-np.pi, np.pi),  # the half-open interval (-pi, pi]
        (3 * np.pi, np.pi),
        (-3 * np.pi, np.pi),
        (2 * np.pi, 0.0),
        (np.pi + 0.25, -np.pi + 0.25),
        (-np.pi - 0.25, np.pi - 0.25),
        (100.0, 100.0 - 32 * np.pi),
    ],
)
def test_wrap_angle(a, wrapped):
    assert wrap_angle(a) == pytest.approx(wrapped, abs=1e-12)


def test_wrap_angle_stays_in_the_half_open_interval(rng):
    for a in rng.uniform(-50.0, 50.0, 2000):
        w = wrap_angle(float(a))
        assert -np.pi < w <= np.pi
        assert abs(math.remainder(a - w, 2 * np.pi)) < 1e-12  # a multiple of 2 pi away


def _gains_ctrl(model, tracking):
    _, gains, _ = tracking
    c = Controller(model, 0.01)
    assert c.set_gains(np.asarray(gains.K), np.asarray(gains.L), TRACKED)
    return c, np.asarray(gains.K), np.asarray(gains.L)


def _command(c, psi, r_psi, t=0.0):
    x = np.zeros(11)
    x[10] = psi
    assert c.update_state(x, t) and c.update_flapping(np.zeros(2), t)
    assert c.update_reference(np.array([0.0, 0.0, 0.0, r_psi]))
    return c.step(t)


def test_a_vehicle_at_psi_3_holding_psi_3_commands_no_pedal(model, tracking):
    """Engaged at psi = 3.0 rad (the heading origin), holding 3.0: trim, not a yaw toward 0."""
    c, K, L = _gains_ctrl(model, tracking)
    cmd = _command(c, 3.0, 3.0)
    assert cmd.status == OK and c.heading_origin == 3.0
    np.testing.assert_allclose(cmd.u, 0.0, atol=1e-12)
    # What the origin removes: the absolute-heading term of u = K x + L r at psi = r_psi = 3.0.
    assert abs(3.0 * (K[3, 10] + L[3, 3])) > 0.1


def test_the_heading_error_is_wrapped_across_pi(model, tracking):
    """r_psi = 3.1, the odometry says -3.1 (= 3.1832 unwrapped): a -0.083 rad error, not 6.2 rad."""
    c, K, _ = _gains_ctrl(model, tracking)
    c_unwrapped, *_ = _gains_ctrl(model, tracking)
    cmd = _command(c, -3.1, 3.1)
    ref = _command(c_unwrapped, -3.1 + 2 * np.pi, 3.1)
    assert cmd.status == OK and not cmd.saturated.any()
    np.testing.assert_allclose(cmd.u, ref.u, rtol=0, atol=1e-12)
    assert abs(cmd.u[3]) < 1.0
    # the integrator takes the wrapped error too: xi_psi = dt (r - psi_used)
    assert c.xi[3] == pytest.approx(0.01 * (6.2 - 2 * np.pi), abs=1e-12)
    # without the wrap the pedal would see K_psi * 6.2 rad
    assert abs(K[3, 10] * 6.2) > 10.0


@pytest.mark.parametrize("r_psi", [np.pi, -np.pi + 1e-9, 2.5, -2.5, 7.0])
def test_the_wrapped_error_is_in_the_half_open_interval(model, r_psi):
    K = np.zeros((4, 15))
    K[3, 10] = 1.0  # ped = psi used (from the origin)
    c = _ctrl(model, K)
    for psi in np.linspace(-np.pi, np.pi, 41):
        cmd = _command(c, float(psi), r_psi)
        err = r_psi - (cmd.raw[3] + c.heading_origin)
        assert -np.pi - 1e-12 < err <= np.pi + 1e-12


def test_a_yaw_step_through_pi_is_tracked_with_wrapped_odometry(model, tracking):
    """Closed loop from psi = 3.0, the paper's +pi/8 step (to 3.39 = -2.89 wrapped), heading measured in (-pi, pi]."""
    design, *_ = tracking
    runs = {}
    for measured in ("wrapped", "unwrapped"):
        c, *_ = _gains_ctrl(model, tracking)
        plant = Plant(model, 0.002)
        plant.x[10] = 3.0
        refm = ReferenceModel(design.omega, 0.01)
        peak_err, peds = 0.0, []
        for k in range(800):
            t = 0.01 * k
            x = plant.x.copy()
            if measured == "wrapped":
                x[10] = wrap_angle(x[10])  # as an Odometry quaternion gives it
            c.update_state(x, t)
            r = refm.r.copy()
            r[3] += 3.0  # the reference is relative to the heading at engagement
            c.update_reference(r)
            cmd = c.step(t)
            assert cmd.status == OK and not cmd.saturated.any()
            peds.append(cmd.u[3])
            plant.set_command(cmd.u)
            for _ in range(5):
                plant.step()
            refm.step(np.array([0.0, 0.0, 0.0, np.pi / 8]) if t >= 1.0 else np.zeros(4))
            peak_err = max(peak_err, abs(wrap_angle(r[3] - plant.x[10])))
        runs[measured] = np.array(peds)
        assert plant.x[10] == pytest.approx(3.0 + np.pi / 8, abs=2e-3)
        assert peak_err < 0.05
    np.testing.assert_allclose(runs["wrapped"], runs["unwrapped"], rtol=0, atol=1e-9)


def test_new_gains_take_a_new_heading_origin_and_untracked_psi_is_left_alone(model):
    c = _ctrl(model)
    _command(c, 1.0, 1.0)
    assert c.heading_origin == 1.0
    assert c.set_gains(np.zeros((4, 15)), np.zeros((4, 4)), TRACKED)
    assert c.heading_origin is None
    _command(c, -2.0, -2.0, 0.01)
    assert c.heading_origin == -2.0
    K = np.zeros((4, 14))
    K[3, 10] = 1.0
    assert c.set_gains(K, np.zeros((4, 3)), ["u", "v", "w"])
    x = np.zeros(11)
    x[10] = 5.0
    c.update_state(x, 0.02)
    assert c.update_reference(np.zeros(3))
    assert c.step(0.02).raw[3] == 5.0 and c.heading_origin is None


# ---------------------------------------------------------------- the loop that flies: replica, taps


def _flying_actuator(delay=0.03, omega=(36.0, 36.0, 36.0, 44.0)):
    return ActuatorModel(np.array(omega), np.array([0.5, 0.5, 0.5, 0.6]), actuator_delay=delay, computation_delay=0.01)


def test_replica_equals_the_true_servo_and_delay_states(model):
    """Driven by the commands the Plant gets, the replica holds the Plant's servo states and the past commands."""
    act = _flying_actuator(delay=0.025)  # 3.5 periods: a fraction too
    rep = ActuatorReplica(model, act, 0.01)
    sp, _, _ = sampled_plant(model, act, 0.01)
    assert sp.nb == 4 and rep.A.shape == (8 + 16,) * 2 and rep.names == actuator_state_names(act, model.input_names, 4)
    plant = Plant(model, 0.0025, actuator=act)
    U = np.random.default_rng(3).uniform(-0.3, 0.3, (30, 4))
    eta = np.zeros(24)
    for k, u in enumerate(U):
        eta = rep.step(eta, u)
        plant.set_command(u)
        for _ in range(4):
            plant.step()
        np.testing.assert_allclose(eta[:8], plant.xs[11:], rtol=1e-9, atol=1e-12)
        for j in range(1, 5):
            np.testing.assert_array_equal(eta[8 + 4 * (j - 1) : 8 + 4 * j], U[k + 1 - j] if k + 1 >= j else 0.0)


def test_replica_output_is_the_servo_input_or_position(model):
    """Servo channels: the position; the others: the command reaching them (delayed, or the one sent)."""
    act = ActuatorModel(np.array([36.0, 0.0, 0.0, 44.0]), np.full(4, 0.5), actuator_delay=0.02)
    rep = ActuatorReplica(model, act, 0.01)  # d = 2
    u1, u2, u3 = np.full(4, 0.1), np.full(4, 0.2), np.full(4, 0.3)
    eta = np.zeros(rep.A.shape[0])
    for u in (u1, u2):
        eta = rep.step(eta, u)
    out = rep.output(eta, u3)
    assert out[1] == out[2] == 0.1  # u_{k-2}, not the command sent now
    assert out[0] == eta[0] and out[3] == eta[2]  # servo positions
    direct = ActuatorReplica(model, ActuatorModel(np.array([36.0, 0.0, 0.0, 0.0]), np.full(4, 0.5)), 0.01)
    eta = direct.step(np.zeros(direct.A.shape[0]), u1)
    out = direct.output(eta, u3)
    assert out[0] == eta[0] and out[1:].tolist() == [0.3, 0.3, 0.3]  # no delay: the command sent
    # a batch of loops: row by row the same numbers
    etas = np.stack([eta, 2.0 * eta])
    np.testing.assert_array_equal(direct.output(etas, np.stack([u3, u1]))[1], direct.output(2.0 * eta, u1))


def _replica_gains(model, rng, n_eta, p=4):
    K = rng.normal(0, 0.01, (4, 11 + n_eta + p))
    L = rng.normal(0, 0.01, (4, p))
    return K, L


def test_controller_weighs_the_replica_states(model, rng):
    """``u = K [x; eta; xi] + L r`` with eta the replica driven by the commands sent."""
    act = _flying_actuator()
    c = Controller(model, 0.01, state_timeout=1.0, flapping_timeout=1.0, actuator=act)
    assert c.replica_names == actuator_state_names(act, model.input_names, 4) and len(c.replica_names) == 24
    K, L = _replica_gains(model, rng, 24)
    assert c.set_gains(K, L, TRACKED)
    assert c.replica is not None
    shadow = ActuatorReplica(model, act, 0.01)
    eta = np.zeros(24)
    xi = np.zeros(4)
    for k in range(5):
        x = rng.normal(0, 0.1, 11)
        x[10] = 0.0
        r = np.array([0.5, 0.0, -0.2, 0.0])
        c.update_state(x, 0.01 * k)
        c.update_flapping(x[[6, 7]], 0.01 * k)
        c.update_reference(r)
        cmd = c.step(0.01 * k)
        expected = K @ np.concatenate([x, eta, xi]) + L @ r
        np.testing.assert_allclose(cmd.raw, expected, rtol=0, atol=1e-15)
        eta = shadow.step(eta, cmd.u)
        xi = xi + 0.01 * (r - x[[0, 1, 8, 10]])
        np.testing.assert_allclose(c.eta, eta, rtol=0, atol=1e-15)
    assert np.any(eta != 0.0)
    # new gains restart the replica from trim
    assert c.set_gains(K, L, TRACKED) and c.eta.shape == (24,) and np.all(c.eta == 0.0)


def test_ideal_loop_gains_leave_the_replica_out(model):
    """K on [x; xi] with an actuator model: no replica states in the law, none advanced."""
    c = Controller(model, 0.01, actuator=_flying_actuator())
    K = np.zeros((4, 15))
    K[0, 0] = 0.1
    assert c.set_gains(K, np.zeros((4, 4)), TRACKED) and c.replica is None
    c.update_state(np.full(11, 0.5), 0.0)
    c.update_reference(np.zeros(4))
    assert c.step(0.0).raw[0] == pytest.approx(0.05)
    assert c.eta.shape == (0,)  # no replica states advanced
    assert not c.set_gains(np.zeros((4, 11 + 23 + 4)), np.zeros((4, 4)), TRACKED)  # neither size
    assert c.counters.rejected["gains_wrong_shape"] == 1


def test_an_ideal_actuator_model_has_no_replica(model):
    for act in (None, ActuatorModel.ideal(4)):
        c = Controller(model, 0.01, actuator=act)
        assert c.replica_names == () and c._replica is None
    # a delay alone needs one: the past commands
    c = Controller(model, 0.01, actuator=ActuatorModel(np.zeros(4), np.ones(4), actuator_delay=0.01))
    assert c.replica_names == ("cmd_lon_k-1", "cmd_lat_k-1", "cmd_col_k-1", "cmd_ped_k-1")


def test_failsafe_commands_drive_the_replica(model, rng):
    """What the actuators get is the failsafe command: the replica follows it (no state, stale, overflow)."""
    act = _flying_actuator()
    c = Controller(model, 0.01, state_timeout=0.05, failsafe=np.array([0.0, 0.0, 0.1, 0.0]), actuator=act)
    K, L = _replica_gains(model, rng, 24)
    K[2, [0, 1]] = 10.0  # col = 10 u + 10 v + ...: overflows at 1e308
    assert c.set_gains(K, L, TRACKED)
    shadow = ActuatorReplica(model, act, 0.01)
    fs = np.array([0.0, 0.0, 0.1, 0.0])
    assert c.step(0.0).status == NO_STATE
    eta = shadow.step(np.zeros(24), fs)
    np.testing.assert_array_equal(c.eta, eta)
    c.update_state(np.zeros(11), 0.0)
    assert c.step(0.2).status == STALE
    eta = shadow.step(eta, fs)
    np.testing.assert_array_equal(c.eta, eta)
    c.update_state(np.full(11, 1e308), 0.2)
    assert c.step(0.2).status == COMMAND_NON_FINITE
    eta = shadow.step(eta, fs)
    np.testing.assert_array_equal(c.eta, eta)


def test_flapping_estimate_sees_the_servo_outputs(model):
    """With a replica, the estimator's input is its servo-output estimate, not the command sent."""
    act = _flying_actuator()
    c = Controller(model, 0.01, flapping_timeout=0.0, actuator=act)
    K = np.zeros((4, 11 + 24 + 4))
    K[0, 11 + 8 + 4 * 3] = 1.0  # lon = the lon command of 4 periods ago: moves only late
    L = np.zeros((4, 4))
    L[0, 0] = 0.5
    assert c.set_gains(K, L, TRACKED)
    est = FlappingEstimator(model, 0.01)
    shadow = ActuatorReplica(model, act, 0.01)
    eta = np.zeros(24)
    for k in range(6):
        c.update_state(np.zeros(11), 0.01 * k)
        c.update_reference(np.array([0.2, 0.0, 0.0, 0.0]))
        cmd = c.step(0.01 * k)
        assert cmd.flapping_estimated
        est.step(np.zeros(11), shadow.output(eta, cmd.u))
        eta = shadow.step(eta, cmd.u)
        np.testing.assert_allclose(c.estimator.ab, est.ab, rtol=0, atol=1e-15)
    plain = FlappingEstimator(model, 0.01)
    for _ in range(6):
        plain.step(np.zeros(11), cmd.u)
    assert not np.allclose(plain.ab, est.ab)  # the command itself would give another estimate


@pytest.mark.parametrize("lags", [(), (1,), (0, 0), (0, 3, 2), (0, -1)])
def test_bad_lags_are_refused(model, lags):
    c = Controller(model, 0.01)
    L = np.zeros((4, 4 * max(1, len(lags))))
    assert not c.set_gains(np.zeros((4, 15)), L, TRACKED, lags)
    assert c.counters.rejected["gains_bad_lags"] == 1 and not c.has_gains


def test_taps_need_one_l_block_per_lag(model):
    c = Controller(model, 0.01)
    assert not c.set_gains(np.zeros((4, 15)), np.zeros((4, 4)), TRACKED, (0, 2))
    assert c.counters.rejected["gains_wrong_shape"] == 1
    assert c.set_gains(np.zeros((4, 15)), np.zeros((4, 8)), TRACKED, [0.0, 2.0])  # integral floats are lags
    assert c.lags == (0, 2)


def test_reference_history_restarts_with_new_gains(model):
    """Each set_gains starts the taps' history as the reference then held; each command shifts it by one."""
    c = Controller(model, 0.01, state_timeout=1.0)
    L = np.zeros((4, 12))
    L[0, 4], L[1, 8] = 1.0, 1.0  # lon = u_ref of 1 period ago, lat = u_ref of 3 periods ago
    assert c.set_gains(np.zeros((4, 15)), L, TRACKED, (0, 1, 3))
    seq = [0.1, 0.2, 0.3, 0.4, 0.5]
    out = []
    for k, v in enumerate(seq):
        c.update_state(np.zeros(11), 0.01 * k)
        c.update_reference(np.array([v, 0.0, 0.0, 0.0]))
        out.append(c.step(0.01 * k).u[:2].tolist())
    np.testing.assert_allclose(out, [[0.1, 0.1], [0.1, 0.1], [0.2, 0.1], [0.3, 0.1], [0.4, 0.2]], rtol=1e-12)
    assert c.set_gains(np.zeros((4, 15)), L, TRACKED, (0, 1, 3)) and c.history is None
    c.update_state(np.zeros(11), 0.05)
    c.update_reference(np.array([0.9, 0.0, 0.0, 0.0]))
    assert c.step(0.05).u[:2].tolist() == [0.9, 0.9]
    assert c.history.shape == (3, 4) and c.history[0, 0] == 0.9


def test_controller_and_plant_fly_the_sampled_loop(model):
    """Plant (servos, 40 ms) + Controller (replica) with discrete LQR gains = flying_loop, at every sample."""
    act = _flying_actuator()
    Ts = 0.01
    sys = design_system(model, act, Ts, tuple(TRACKED), np.ones(4), np.ones(4), np.zeros(4))
    N = sys.A_a.shape[0]
    Q = np.eye(N) * 1e-3
    Q[-4:, -4:] = np.eye(4)
    P = solve_discrete_are(sys.A_a, sys.B2, Q, np.eye(4) * 10.0)
    K = -np.linalg.solve(np.eye(4) * 10.0 + sys.B2.T @ P @ sys.B2, sys.B2.T @ P @ sys.A_a)
    L = np.zeros((4, 8))
    L[:, 4:] = np.random.default_rng(0).normal(0, 0.01, (4, 4))  # one tap, 2 periods back
    C_t = sys.C_t[:, :11]
    loop = flying_loop(model, act, act, Ts, C_t, K, L, lags=(0, 2))
    assert spectral_radius(loop.closed) < 1.0
    plant = Plant(model, Ts / 2, actuator=act)
    c = Controller(model, Ts, actuator=act)
    assert c.set_gains(K, L, TRACKED, (0, 2))
    w = np.zeros(loop.A.shape[0])
    for k in range(80):
        r = np.array([0.3, -0.2, 0.1, 0.0]) if k >= 3 else np.zeros(4)
        c.update_state(plant.x.copy(), k * Ts)
        c.update_flapping(plant.x[[6, 7]], k * Ts)
        c.update_reference(r)
        cmd = c.step(k * Ts)
        assert cmd.status == OK and not cmd.saturated.any()
        np.testing.assert_allclose(cmd.u, loop.C @ w + loop.L @ r, rtol=1e-8, atol=1e-12)
        plant.set_command(cmd.u)
        for _ in range(2):
            plant.step()
        w = loop.closed @ w + (loop.Br + loop.B @ loop.L) @ r
        np.testing.assert_allclose(c.eta, w[loop.n_true : loop.n_true + 24], rtol=1e-8, atol=1e-12)
        np.testing.assert_allclose(plant.x, w[:11], rtol=1e-8, atol=1e-12)


def _psi_command(c, r_psi, psi, t):
    """One command with only the heading tracked in the law (``ped = psi - origin``, unwrapped)."""
    x = np.zeros(11)
    x[10] = psi
    c.update_state(x, t)
    c.update_reference(np.array([0.0, 0.0, 0.0, r_psi]))
    return c.step(t)


def _psi_ctrl(model):
    K = np.zeros((4, 15))
    K[3, 10] = 1.0
    c = Controller(model, 0.01, state_timeout=1.0)
    assert c.set_gains(K, np.zeros((4, 4)), TRACKED)
    return c


def test_heading_unwrap_without_gains_of_a_design(model):
    """The heading rules on a hand-made law (no synthesis): within pi untouched bit for bit, else unwrapped."""
    c = _psi_ctrl(model)
    assert _psi_command(c, 0.0, 0.0, 0.0).raw[3] == 0.0  # the origin: the first command's r_psi
    # e = r - psi in (-pi, pi]: psi itself (r - (r - psi) would be 2.3500000000000005)
    assert _psi_command(c, -0.72, 2.35, 0.01).raw[3] == 2.35
    # e = 6 - 2 pi away: psi = 3 - (6 - 2 pi), the heading within pi of the reference
    c = _psi_ctrl(model)
    _psi_command(c, 3.0, 3.0, 0.0)
    assert _psi_command(c, 3.0, -3.0, 0.01).raw[3] == pytest.approx(2 * math.pi - 6.0, abs=1e-15)
    # e = -pi exactly is outside (-pi, pi]: psi - 2 pi
    c = _psi_ctrl(model)
    _psi_command(c, 0.0, 0.0, 0.0)
    assert _psi_command(c, 0.0, math.pi, 0.01).raw[3] == -math.pi
    # an infinite error is left alone (no wrap of inf): the failsafe, never an exception
    c = _psi_ctrl(model)
    _psi_command(c, 1e308, 1e308, 0.0)
    assert _psi_command(c, 1e308, -1e308, 0.01).status == COMMAND_NON_FINITE


def test_replica_output_with_one_whole_period_of_delay(model):
    """d = 1: a channel without a servo gets u_{k-1}, not the command sent now."""
    act = ActuatorModel(np.array([36.0, 0.0, 0.0, 0.0]), np.full(4, 0.5), actuator_delay=0.01)
    rep = ActuatorReplica(model, act, 0.01)
    eta = rep.step(np.zeros(rep.A.shape[0]), np.full(4, 0.1))
    out = rep.output(eta, np.full(4, 0.7))
    assert out[1:].tolist() == [0.1, 0.1, 0.1] and out[0] == eta[0]


def test_state_before_any_gains(model):
    c = Controller(model, 0.01, actuator=_flying_actuator())
    assert c.K is None and c.L is None and c.C_t is None and c.replica is None and c.heading_origin is None
    assert c.law is None and c.xi.shape == (0,) and c.r.shape == (0,) and c.x is None
    assert c.eta.shape == (0,) and c.history is None and c.lags == (0,)


def test_failsafe_commands_are_float_and_not_estimated(model):
    """Integer failsafe values still give float commands; a failsafe without a state claims no estimate."""
    c = Controller(model, 0.01, state_timeout=0.05, failsafe=[0, 0, 1, 0])
    assert c.set_gains(np.zeros((4, 15)), np.zeros((4, 4)), TRACKED)
    none = c.step(0.0)
    assert none.status == NO_STATE and none.u.dtype == float and none.u.tolist() == [0.0, 0.0, 1.0, 0.0]
    assert not none.flapping_estimated
    c.update_state(np.zeros(11), 0.0)
    stale = c.step(0.1)
    assert stale.status == STALE and not stale.flapping_estimated


def test_integer_references_are_floats(model):
    """An integer reference first, fractional ones after: neither the heading nor the taps' history truncates."""
    c = _psi_ctrl(model)
    assert c.update_reference(np.array([0.0, 0.0, 0.0, 0.5]))
    _psi_command(c, 0.5, 0.5, 0.0)  # the origin: 0.5
    x = np.zeros(11)
    x[10] = 2.0
    c.update_state(x, 0.01)
    assert c.update_reference([0, 0, 0, 2])  # integers, 1.5 from the origin
    L = np.zeros((4, 8))
    L[0, 4] = 1.0  # lon = u_ref one period ago
    assert c.step(0.01).raw[3] == 1.5
    c = Controller(model, 0.01, state_timeout=1.0)
    assert c.set_gains(np.zeros((4, 15)), L, TRACKED, (0, 1))
    for k, r in enumerate(([1, 0, 0, 0], [0.25, 0.0, 0.0, 0.0], [0.0, 0.0, 0.0, 0.0])):
        c.update_state(np.zeros(11), 0.01 * k)
        c.update_reference(r)
        out = c.step(0.01 * k).raw[0]
    assert out == 0.25
