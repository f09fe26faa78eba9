"""Controller core: hand-computed law, saturation, input hygiene, staleness failsafe, flapping estimate."""

from __future__ import annotations

import numpy as np
import pytest

from heli_lmi_ros.control import NO_GAINS, NO_STATE, OK, STALE, Controller, FlappingEstimator
from heli_lmi_ros.reference import zoh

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
    assert cmd.status == OK and not cmd.flapping_estimated
    np.testing.assert_allclose(cmd.u, K @ np.concatenate([xm, np.zeros(4)]) + L @ r, rtol=0, atol=1e-15)
    # xi_1 = dt (r - x_t): the next command includes it.
    xi = 0.01 * (r - xm[[0, 1, 8, 10]])
    c.update_state(x, 0.01)
    c.update_flapping(ab, 0.01)
    cmd2 = c.step(0.01)
    np.testing.assert_allclose(cmd2.u, K @ np.concatenate([xm, xi]) + L @ r, rtol=0, atol=1e-15)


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
