"""Tracking metrics against responses with known integrals, peaks and delays."""

from __future__ import annotations

import math

import numpy as np
import pytest

from heli_lmi_ros.core.metrics import MAX_LAG, channel_metrics, error_metrics, lag, step_size


@pytest.mark.parametrize(("tau", "c"), [(0.5, 1.0), (2.0, -3.0)])
def test_first_order_lag_has_the_known_error_integral(tau, c):
    t = np.linspace(1.0, 41.0, 40001)  # the step at the first sample: no jump inside the grid
    target = np.full_like(t, c)
    y = c * (1.0 - np.exp(-(t - 1.0) / tau))
    m = error_metrics(t, y, target, target)  # e = c e^{-(t-1)/tau}: int e^2 / c^2 = tau / 2, peak 1
    # trapezoid error ~ dt^2 / (3 tau^2) relative, dt = 1e-3
    assert m["ise_norm_s"] == pytest.approx(tau / 2, rel=1e-5)
    assert m["peak_error_norm"] == pytest.approx(1.0)


def test_lag_recovers_a_pure_delay():
    t = np.linspace(0.0, 20.0, 2001)
    w = 2.0
    r = np.where(t >= 1.0, 1 - (1 + w * (t - 1)) * np.exp(-w * (t - 1)), 0.0)
    for delay in (0.0, 0.137, 1.5):
        y = np.interp(t - delay, t, r)
        assert lag(t, y, r) == pytest.approx(delay, abs=2e-3)
    assert lag(t, np.zeros_like(t), r) == pytest.approx(MAX_LAG, abs=1e-2)  # never follows: the search's end


def test_normaliser_is_the_largest_target_change():
    assert step_size(np.array([0.0, 5.0, 5.0, 2.0, -1.0])) == 5.0
    assert step_size(np.array([-4.0, -4.0])) == 4.0
    m = channel_metrics(np.linspace(0, 1, 11), np.zeros(11), np.zeros(11), np.zeros(11), 0.5)
    assert math.isnan(m["ise_norm_s"]) and math.isnan(m["lag_s"]) and m["overshoot_pct"] == 0.0
