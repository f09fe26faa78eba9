"""The one control law of the controller core and the campaign: batch rows, overflow, NaN, failsafe, taps, wrap."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest

from heli_lmi_ros.actuators import ActuatorModel
from heli_lmi_ros.campaign import prepare, simulate_batch
from heli_lmi_ros.control import COMMAND_NON_FINITE, OK, STALE, Controller
from heli_lmi_ros.law import ActuatorReplica, ControlLaw, wrap_angle
from heli_lmi_ros.paths import config_file
from heli_lmi_ros.settings import load_config

TRACKED = ["u", "v", "w", "psi"]
IDX = np.array([0, 1, 8, 10])
FAILSAFE = np.array([0.0, 0.0, 0.1, 0.0])


def _law(model, rng, replica=None, lags=(0,), scale=0.05):
    """A random law; K's u column is 10, so that a state u of 1e308 overflows the command."""
    n_eta = 0 if replica is None else replica.A.shape[0]
    K = rng.normal(0.0, scale, (4, 11 + n_eta + 4))
    K[:, 0] = 10.0
    L = rng.normal(0.0, scale, (4, 4 * len(lags)))
    return ControlLaw(K, L, IDX, 0.01, FAILSAFE, lags, replica, (3, 10))


def _replica(model):
    act = ActuatorModel(np.array([36.0, 36.0, 36.0, 44.0]), np.array([0.5, 0.5, 0.5, 0.6]), actuator_delay=0.03)
    return ActuatorReplica(model, act, 0.01)


def test_each_row_of_a_batch_is_the_single_loop(model, rng):
    """N loops stepped at once give, row by row, bit for bit what each gives alone (one law, any N)."""
    law = _law(model, rng, _replica(model), lags=(0, 2, 5))
    N, steps = 5, 30
    X = rng.normal(0.0, 2.0, (steps, N, 11))  # large enough that some rows clip, so the freeze differs per row
    X[:, :, 10] = rng.uniform(-3.0, 3.0, (steps, N))
    R = rng.normal(0.0, 1.0, (steps, N, 4))
    R[:, :, 3] = rng.uniform(-3.0, 3.0, (steps, N))
    batch, singles = law.start(N), [law.start(1) for _ in range(N)]
    clipped_rows = set()
    for k in range(steps):
        out = law.step(batch, X[k], R[k])
        for i, s in enumerate(singles):
            one = law.step(s, X[k, i : i + 1], R[k, i : i + 1])
            np.testing.assert_array_equal(out.u[i], one.u[0])
            np.testing.assert_array_equal(out.raw[i], one.raw[0])
            np.testing.assert_array_equal(batch.xi[i], s.xi[0])
            np.testing.assert_array_equal(batch.eta[i], s.eta[0])
            if out.saturated[i].any():
                clipped_rows.add(i)
    assert 0 < len(clipped_rows)  # the conditional integration was exercised
    assert np.any(batch.xi != 0.0) and np.any(batch.eta != 0.0)


def test_overflow_and_nan_send_the_failsafe_and_freeze_only_those_rows(model, rng):
    """Row 1 overflows (finite inputs), row 2 holds a NaN: failsafe, integrators frozen, replica fed the failsafe."""
    rep = _replica(model)
    law = _law(model, rng, rep)
    s = law.start(3)
    s.xi[:] = [[0.1, 0.2, 0.3, 0.4]] * 3
    s.eta[:] = rng.normal(0.0, 0.1, (3, rep.A.shape[0]))
    eta0, xi0 = s.eta.copy(), s.xi.copy()
    x = np.full((3, 11), 0.01)
    x[1, 0] = 1e308  # 10 u overflows the command; the integrators alone would stay finite
    x[2, 4] = np.nan
    r = np.zeros((3, 4))
    out = law.step(s, x, r)
    assert out.finite.tolist() == [True, False, False]
    np.testing.assert_array_equal(out.u[1:], [FAILSAFE, FAILSAFE])
    assert np.all(np.isfinite(out.u)) and not np.isfinite(out.raw[1:]).all(axis=1).any()
    assert not out.saturated[1:].any()
    np.testing.assert_array_equal(s.xi[1:], xi0[1:])  # frozen where the failsafe went out
    np.testing.assert_array_equal(s.xi[0], xi0[0] + 0.01 * (r[0] - x[0, IDX]))
    np.testing.assert_array_equal(s.eta[1:], rep.step(eta0[1:], np.tile(FAILSAFE, (2, 1))))
    assert np.all(np.isfinite(s.xi)) and np.all(np.isfinite(s.eta))


def test_integrator_overflow_alone_is_a_failsafe(model, rng):
    """A finite command with integrators that would overflow: failsafe, the integrators stay."""
    law = replace(_law(model, rng), K=np.zeros((4, 15)), L=np.zeros((4, 4)))
    s = law.start(1)
    s.xi[:] = 1.79e308
    x = np.zeros((1, 11))
    x[0, 0] = -1e308  # xi_u + dt (r - x_u) = 1.79e308 + 1e306 overflows; K = 0 keeps the command finite
    out = law.step(s, x, np.zeros((1, 4)))
    assert np.all(np.isfinite(out.raw)) and not out.finite[0]
    np.testing.assert_array_equal(out.u[0], FAILSAFE)
    assert np.all(s.xi == 1.79e308)


def test_the_controller_is_the_law_of_one_loop(model, rng):
    """The Controller's commands are the law's, at N = 1, through clipping and an overflow."""
    rep = _replica(model)
    act = ActuatorModel(np.array([36.0, 36.0, 36.0, 44.0]), np.array([0.5, 0.5, 0.5, 0.6]), actuator_delay=0.03)
    law = _law(model, rng, rep, lags=(0, 3), scale=0.3)
    c = Controller(model, 0.01, state_timeout=1.0, flapping_timeout=1.0, failsafe=FAILSAFE, actuator=act)
    assert c.set_gains(law.K, law.L, TRACKED, law.lags)
    s = law.start(1)
    statuses = []
    for k in range(20):
        x = rng.normal(0.0, 1.0, 11)
        x[0] = 1e308 if k == 7 else x[0]
        r = rng.normal(0.0, 1.0, 4)
        c.update_state(x, 0.01 * k)
        c.update_flapping(x[[6, 7]], 0.01 * k)
        c.update_reference(r)
        cmd = c.step(0.01 * k)
        out = law.step(s, x[None], r[None])
        statuses.append(cmd.status)
        np.testing.assert_array_equal(cmd.u, out.u[0])
        np.testing.assert_array_equal(c.xi, s.xi[0])
        np.testing.assert_array_equal(c.eta, s.eta[0])
    assert statuses.count(COMMAND_NON_FINITE) == 1 and statuses.count(OK) == 19


def test_taps_see_the_reference_of_every_instant_through_a_failsafe(model):
    """r_{k-3} is the reference of that instant even when a stale state sent the failsafe then."""
    c = Controller(model, 0.01, state_timeout=0.005, failsafe=FAILSAFE)
    L = np.zeros((4, 8))
    L[0, 4] = 1.0  # lon = u_ref of 3 periods ago
    assert c.set_gains(np.zeros((4, 15)), L, TRACKED, (0, 3))
    seq = [0.1, 0.2, 0.3, 0.4, 0.5, 0.6, 0.7]
    out = []
    for k, v in enumerate(seq):
        c.update_reference(np.array([v, 0.0, 0.0, 0.0]))
        if k != 2:  # k = 2: no new state, the last one is 10 ms old
            c.update_state(np.zeros(11), 0.01 * k)
        cmd = c.step(0.01 * k)
        assert cmd.status == (STALE if k == 2 else OK)
        out.append(cmd.u[0])
    # before the first command the history is the reference then held (0.1); at k = 5 the tap is k = 2's 0.3
    np.testing.assert_allclose(out, [0.1, 0.1, FAILSAFE[0], 0.1, 0.2, 0.3, 0.4], rtol=0, atol=1e-15)


def test_coasting_takes_the_reference_from_the_heading_origin(model):
    """The failsafe's history entry is the reference as the law sees it: from the heading origin."""
    law = ControlLaw(np.zeros((4, 15)), np.zeros((4, 8)), IDX, 0.01, FAILSAFE, (0, 1), None, (3, 10))
    s = law.start(1)
    law.step(s, np.zeros((1, 11)), np.array([[0.0, 0.0, 0.0, 2.0]]))
    law.coast(s, np.array([[0.0, 0.0, 0.0, 2.5]]))
    assert s.origin.tolist() == [2.0] and s.history[0, 0].tolist() == [0.0, 0.0, 0.0, 0.5]


def test_a_batch_with_an_exploding_model_sends_the_failsafe_there_only(certified):
    """The campaign's old law clipped inf to +-1 and integrated NaN; now the failsafe, as the Controller."""
    design, gains, _ = certified
    params = {**load_config(config_file("heli_lmi_robust.yaml")), "failsafe_command": [0.0, 0.0, 0.2, 0.0]}
    spec = prepare(params, design, gains.K, gains.L, seed=0).spec
    m = design.model
    A = np.stack([m.A, m.A + 60.0 * np.eye(11)])  # sample 1 diverges like e^{60 t}: overflow within 20 s
    B = np.stack([m.B, m.B])
    with np.errstate(over="ignore", invalid="ignore"):
        run = simulate_batch(A, B, spec)
    bad = ~np.isfinite(run.raw[1]).all(axis=1)
    assert bad.any() and np.isfinite(run.raw[0]).all()
    assert np.all(np.isfinite(run.u))
    np.testing.assert_array_equal(run.u[1][bad], np.tile([0.0, 0.0, 0.2, 0.0], (bad.sum(), 1)))
    alone = simulate_batch(A[:1], B[:1], spec)
    np.testing.assert_array_equal(run.u[0], alone.u[0])  # the other sample is untouched


@pytest.mark.parametrize("a", [0.0, math.pi, -math.pi, 3 * math.pi, -3 * math.pi, 2 * math.pi, 1e6, -1e6, 7.5, -7.5])
def test_wrap_angle_is_the_ieee_remainder_in_the_half_open_interval(a):
    w = math.remainder(a, math.tau)
    expected = math.pi if w <= -math.pi else w
    assert wrap_angle(a) == expected and isinstance(wrap_angle(a), float)


def test_wrap_angle_of_an_array_is_the_scalar_one_element_wise(rng):
    a = np.concatenate([rng.uniform(-50.0, 50.0, 2000), [math.pi, -math.pi, math.tau, 0.0, -0.0]])
    w = wrap_angle(a)
    assert w.shape == a.shape and np.all((w > -math.pi) & (w <= math.pi))
    for ai, wi in zip(a, w, strict=True):
        r = math.remainder(float(ai), math.tau)
        assert wi == (math.pi if r <= -math.pi else r)
