"""Tracking augmentation (paper eq. 2-3): every block of A_a, B1, B2 and of the controlled output z."""

from __future__ import annotations

import numpy as np
import pytest

from heli_lmi_ros.core.augmentation import DEFAULT_TRACKED, augment
from heli_lmi_ros.errors import ConfigError
from heli_lmi_ros.model.hover import STATE_NAMES


def test_augmented_blocks(model):
    """x_a = [x; xi], xi' = r - C_t x (eq. 3): the open loop and z = [W_e (r - x_t); W_i xi] entry by entry."""
    tracked = ("w", "psi", "u")
    sys = augment(model, tracked, error_weight=[2.0, 3.0, 4.0], integral_weight=[0.5, 0.25, 0.125])
    n, p, m = 11, 3, 4
    assert (sys.n, sys.p, sys.m) == (n, p, m)
    cols = [STATE_NAMES.index(t) for t in tracked]
    C_t = np.zeros((p, n))
    C_t[range(p), cols] = 1.0
    np.testing.assert_array_equal(sys.C_t, C_t)
    A_a = np.zeros((n + p, n + p))
    A_a[:n, :n] = model.A
    A_a[n:, :n] = -C_t
    np.testing.assert_array_equal(sys.A_a, A_a)
    np.testing.assert_array_equal(sys.B1, np.vstack([np.zeros((n, p)), np.eye(p)]))
    np.testing.assert_array_equal(sys.B2, np.vstack([model.B, np.zeros((p, m))]))
    W_e, W_i = np.diag([2.0, 3.0, 4.0]), np.diag([0.5, 0.25, 0.125])
    C = np.zeros((2 * p, n + p))
    C[:p, :n] = -W_e @ C_t
    C[p:, n:] = W_i
    np.testing.assert_array_equal(sys.C, C)
    np.testing.assert_array_equal(sys.D1, np.vstack([W_e, np.zeros((p, p))]))
    np.testing.assert_array_equal(sys.D2, np.zeros((2 * p, m)))
    assert sys.tracked == tracked and sys.input_names == ("lon", "lat", "col", "ped")
    assert sys.state_names == (*STATE_NAMES, "int_w", "int_psi", "int_u")
    # z for a sample point: error rows are W_e (r - x_t), integral rows W_i xi.
    x, xi, r = np.arange(11.0), np.array([1.0, -2.0, 3.0]), np.array([0.1, 0.2, 0.3])
    z = sys.C @ np.concatenate([x, xi]) + sys.D1 @ r
    np.testing.assert_allclose(z, np.concatenate([W_e @ (r - x[cols]), W_i @ xi]), rtol=0, atol=1e-14)


def test_control_weight_adds_rows(model):
    sys = augment(model, control_weight=[0.1, 0.2, 0.0, 0.4])
    p, m = len(DEFAULT_TRACKED), 4
    assert sys.C.shape == (2 * p + m, 11 + p) and np.all(sys.C[2 * p :] == 0.0)
    assert np.all(sys.D1[2 * p :] == 0.0)
    np.testing.assert_array_equal(sys.D2, np.vstack([np.zeros((2 * p, m)), np.diag([0.1, 0.2, 0.0, 0.4])]))
    scalar = augment(model, error_weight=2.0, integral_weight=0.0)
    np.testing.assert_array_equal(scalar.D1[:p], 2.0 * np.eye(p))
    assert np.all(scalar.C[p:] == 0.0) and scalar.C.shape[0] == 2 * p


@pytest.mark.parametrize(
    ("kwargs", "needle"),
    [
        ({"tracked": ()}, "'tracked_states' must be a non-empty list"),
        ({"tracked": ("u", "zz")}, "'tracked_states' must be a non-empty list"),
        ({"tracked": ("u", "u")}, "'tracked_states' has duplicates"),
        ({"error_weight": [1.0, 2.0]}, "'error_weight' must be a scalar or a list of 4 numbers, got shape (2,)"),
        ({"integral_weight": -1.0}, "'integral_weight' must be finite and >= 0"),
        ({"control_weight": [0, 0, np.nan, 0]}, "'control_weight' must be finite and >= 0"),
        ({"control_weight": [0, 0, 0, -1e-9]}, "'control_weight' must be finite and >= 0"),
        ({"error_weight": np.inf}, "'error_weight' must be finite and >= 0"),
    ],
)
def test_bad_tracking_settings(model, kwargs, needle):
    with pytest.raises(ConfigError) as exc:
        augment(model, **kwargs)
    assert needle in str(exc.value)


def test_default_weights_are_one(model):
    sys = augment(model)
    p = len(DEFAULT_TRACKED)
    assert sys.tracked == DEFAULT_TRACKED and sys.C.shape == (2 * p, 11 + p)
    np.testing.assert_array_equal(sys.D1, np.vstack([np.eye(p), np.zeros((p, p))]))
    np.testing.assert_array_equal(sys.C[p:, 11:], np.eye(p))
