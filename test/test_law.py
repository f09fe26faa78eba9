"""The one control law of the controller core and the campaign: batch rows, overflow, NaN, failsafe, taps, wrap."""

from __future__ import annotations

import math
import warnings
from dataclasses import replace

import numpy as np
import pytest
import yaml
from hypothesis import example, given, settings
from hypothesis import strategies as st
from models import dare_gains
from scipy.linalg import solve_continuous_are

from heli_lmi_ros.bag.messages import measured_state
from heli_lmi_ros.design.result import SynthesisResult
from heli_lmi_ros.errors import ConfigError
from heli_lmi_ros.model.actuators import IDEAL_PARAMS, ActuatorModel
from heli_lmi_ros.paths import config_file
from heli_lmi_ros.pipeline import build_design
from heli_lmi_ros.runtime.controller import COMMAND_NON_FINITE, OK, STALE, Controller
from heli_lmi_ros.runtime.law import ActuatorReplica, ControlLaw, wrap_angle
from heli_lmi_ros.settings import load_config, validate
from heli_lmi_ros.sim import campaign
from heli_lmi_ros.sim.campaign import prepare, simulate_batch
from heli_lmi_ros.sim.embedded import run_closed_loop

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


def test_one_shared_reference_row_is_that_reference_on_every_row(model, rng):
    """N loops given one reference row (1, p) step bit for bit as when each row holds it: wraps and taps included."""
    law = _law(model, rng, _replica(model), lags=(0, 2, 5))
    N, steps = 6, 30
    X = rng.normal(0.0, 2.0, (steps, N, 11))
    X[:, :, 10] = rng.uniform(-6.0, 6.0, (steps, N))  # headings beyond pi of the reference: unwrapped per row
    R = rng.normal(0.0, 1.0, (steps, 1, 4))
    R[:, 0, 3] = wrap_angle(2.5 + 0.4 * np.arange(steps))  # a reference heading through pi: the taps unwrap it
    shared, each = law.start(N), law.start(N)
    unwrapped = False
    for k in range(steps):
        a = law.step(shared, X[k], R[k])
        b = law.step(each, X[k], np.repeat(R[k], N, axis=0))
        for name in ("u", "raw", "saturated", "finite", "x", "eta"):
            np.testing.assert_array_equal(getattr(a, name), getattr(b, name), err_msg=name)
        np.testing.assert_array_equal(shared.xi, each.xi)
        unwrapped |= bool((np.abs(R[k, 0, 3] - X[k, :, 10]) > np.pi).any())
    assert unwrapped and shared.r.shape == (1, 4) and shared.history.shape == (5, 1, 4)
    np.testing.assert_array_equal(shared.history[:, 0], each.history[:, 1])


def test_the_history_is_the_samples_received_newest_first(model, rng):
    """After every sample the history is the ones before it, newest first, the first held before them.

    Over three lengths of the history, so that its view moves through the whole buffer and back twice.
    """
    law = _law(model, rng, lags=(0, 3, 7))
    s = law.start(2)
    samples = rng.normal(size=(22, 2, 4))
    for k, r in enumerate(samples):
        law.step(s, np.zeros((2, 11)), r)
        expected = [samples[max(k - 1 - i, 0)] for i in range(7)]
        np.testing.assert_array_equal(s.history, expected, err_msg=str(k))
        np.testing.assert_array_equal(s.r, r)
        assert s.history.base is s.buffer and s.buffer.shape == (14, 2, 4)


def test_the_replica_places_the_command_in_its_delay_slot(model, rng):
    """With whole periods of delay ``B = [0; I; 0]``: stepping adds u to its slot, the value of ``A eta + B u``."""
    rep = _replica(model)
    assert rep.slot == 8  # after the four servos' positions and rates
    np.testing.assert_array_equal(rep.B[rep.slot : rep.slot + 4], np.eye(4))
    assert not np.delete(rep.B, np.s_[rep.slot : rep.slot + 4], axis=0).any()
    eta, u = rng.normal(size=(5, rep.A.shape[0])), rng.uniform(-1.0, 1.0, (5, 4))
    products = (rep.A @ eta[..., None])[..., 0] + (rep.B @ u[..., None])[..., 0]
    np.testing.assert_array_equal(rep.step(eta, u), products)
    np.testing.assert_array_equal(rep.step(eta[0], u[0]), products[0])  # one loop's vectors
    act = ActuatorModel(np.array([36.0, 36.0, 36.0, 44.0]), np.array([0.5, 0.5, 0.5, 0.6]), actuator_delay=0.01)
    assert ActuatorReplica(model, act, 0.01).slot == 8  # one whole period is enough
    act = replace(act, actuator_delay=0.005)
    short = ActuatorReplica(model, act, 0.01)  # less than a period: the command drives the servos at once
    assert short.slot is None and short.B[:8].any()
    eta = rng.normal(size=(5, short.A.shape[0]))
    np.testing.assert_array_equal(
        short.step(eta, u), (short.A @ eta[..., None])[..., 0] + (short.B @ u[..., None])[..., 0]
    )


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


def test_beside_a_failsafe_row_the_others_clip_and_integrate_as_alone(model):
    """Take the general path beside a non-finite row: the others' commands, clips and integrators as alone.

    Bit for bit, for raw commands of 1.5, exactly 1, -1.5 and 0.25 beside the failsafe row.
    """
    K = np.zeros((4, 15))
    K[:, 0] = 1.0  # every raw command is the state u
    law = ControlLaw(K, np.zeros((4, 4)), IDX, 0.01, FAILSAFE)
    x = np.zeros((5, 11))
    x[:, 0] = [1.5, 1.0, -1.5, 0.25, np.inf]
    r = np.full((5, 4), 0.5)
    batch = law.start(5)
    out = law.step(batch, x, r)
    assert out.finite.tolist() == [True, True, True, True, False]
    assert out.saturated[:, 0].tolist() == [True, False, True, False, False]
    np.testing.assert_array_equal(out.u[:, 0], [1.0, 1.0, -1.0, 0.25, FAILSAFE[0]])
    for i in range(4):
        one = law.start(1)
        alone = law.step(one, x[i : i + 1], r[i : i + 1])
        for name in ("u", "raw", "saturated"):
            np.testing.assert_array_equal(getattr(out, name)[i], getattr(alone, name)[0], err_msg=name)
        np.testing.assert_array_equal(batch.xi[i], one.xi[0])
    assert batch.xi[[0, 2, 4]].tolist() == [[0.0] * 4] * 3 and batch.xi[1, 0] == 0.01 * (0.5 - 1.0)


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


def test_the_history_holds_samples_as_received_and_taps_read_them_from_the_origin(model):
    """Keep raw samples in the history; the taps take them from the origin, and a failsafe advances no history.

    (The origin may come after the samples.)
    """
    law = ControlLaw(np.zeros((4, 15)), np.eye(4, 8, 4), IDX, 0.01, FAILSAFE, (0, 1), None, (3, 10))
    s = law.start(1)
    law.step(s, np.zeros((1, 11)), np.array([[0.0, 0.0, 0.0, 2.0]]))
    law.receive(s, np.array([[0.0, 0.0, 0.0, 2.5]]))
    law.coast(s)
    assert s.origin.tolist() == [2.0] and s.history[0, 0].tolist() == [0.0, 0.0, 0.0, 2.0]
    out = law.step(s, np.zeros((1, 11)))  # no new sample: the same taps
    assert out.raw[0].tolist() == [0.0, 0.0, 0.0, 0.0] and s.history[0, 0].tolist() == [0.0, 0.0, 0.0, 2.0]


def test_taps_follow_the_reference_samples_not_the_controller_ticks(model):
    """Take the lag-1 tap as the sample before the newest, with two samples between ticks, or none.

    A reference generator on its own clock does that.  Per tick the history would repeat one sample and skip
    another, which the taps of a sampled design, large and nearly cancelling, turn into command spikes.
    """
    c = Controller(model, 0.01, state_timeout=1.0, failsafe=FAILSAFE)
    L = np.zeros((4, 8))
    L[0, 4] = 1.0  # lon = u_ref one sample before the newest
    assert c.set_gains(np.zeros((4, 15)), L, TRACKED, (0, 1))
    c.update_state(np.zeros(11), 0.0)
    out = []
    for k, samples in enumerate([[0.1], [0.2, 0.3], [], [0.4], [], [0.5, 0.6, 0.7]]):
        for v in samples:
            c.update_reference(np.array([v, 0.0, 0.0, 0.0]))
        out.append(c.step(0.01 * k).u[0])
    np.testing.assert_allclose(out, [0.1, 0.2, 0.2, 0.3, 0.3, 0.6], rtol=0, atol=1e-15)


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


#: The campaign's period map against the embedded plant's sub-steps (see the test below).
ATOL = 1e-11


@pytest.mark.parametrize("lags", [(0,), (0, 5, 20)])
def test_the_campaign_batch_is_the_embedded_loop_of_the_flying_design(monkeypatch, rng, lags):
    """No synthesis: DARE gains with FIR taps on the default loop (servos, 40 ms, replica); batch == embedded run.

    With the scalar attitude round trip the two share every float operation but the plant's: the campaign
    advances a control period by one exact map, the embedded plant by its sub-steps, which agree to round-off
    (``test_campaign_plant.py``; measured 1e-13 here over 2000 periods on states of order 5: ATOL is 100x
    that). A second sample with another model runs beside it untouched.
    """
    params = validate({"sim_rate": 400.0, "scenario": "paper"})
    design = build_design(params)
    assert design.sampled and design.loop.replica
    K = dare_gains(design)
    L = rng.normal(0.0, 0.02, (4, 4 * len(lags)))
    gains = SynthesisResult(status="optimal", reason="", mode="certified", K=K, L=L, lags=lags)
    single = run_closed_loop(params, None, design, (gains, {}))
    spec = prepare(params, design, K, L, seed=0, lags=lags).spec
    assert spec.law.replica is not None and spec.law.lags == lags and spec.actuator is not None
    monkeypatch.setattr(campaign, "measured_states", lambda x: np.array([measured_state(row) for row in x]))
    m = design.model
    run = simulate_batch(np.stack([m.A, 1.1 * m.A]), np.stack([m.B, m.B]), spec)
    np.testing.assert_allclose(run.x[0], single.x, rtol=0, atol=ATOL)
    np.testing.assert_allclose(run.raw[0], single.raw, rtol=0, atol=ATOL)
    np.testing.assert_allclose(run.u[0], single.u, rtol=0, atol=ATOL)
    assert np.abs(single.x[:, 0]).max() > 0.5  # it flew the steps
    assert not np.allclose(run.x[1], run.x[0], atol=1e-3)


# A heading error of exactly pi whose r - pi is not x (1 ulp off): found by search, fl(r - x) == pi.
R_PI, X_PI = 2.739233746429086, -0.4023589071607071


def _heading_law(lags=(0,)):
    """Ped = psi (state) + psi taps of every lag, on a law with only the heading in it."""
    K = np.zeros((4, 15))
    K[3, 10] = 1.0
    L = np.zeros((4, 4 * len(lags)))
    L[3, 3::4] = 1.0
    return ControlLaw(K, L, IDX, 0.01, FAILSAFE, lags, None, (3, 10))


def _r_psi(v):
    return np.array([[0.0, 0.0, 0.0, v]])


def _x_psi(v):
    x = np.zeros((1, 11))
    x[0, 10] = v
    return x


def test_a_heading_error_of_exactly_pi_is_inside_the_interval():
    """e = r - psi = pi is in (-pi, pi]: psi is used as measured, not r - pi (which is 1 ulp off here)."""
    assert R_PI - X_PI == math.pi and R_PI - math.pi != X_PI
    law = _heading_law()
    s = law.start(1)
    law.step(s, _x_psi(0.0), _r_psi(0.0))  # origin 0: the shift is exact
    out = law.step(s, _x_psi(X_PI), _r_psi(R_PI))
    assert out.x[0, 10] == X_PI


def _past_tap(*refs):
    """Ped = the heading tap of one period ago alone, after the references ``refs`` (origin 0 first)."""
    L = np.zeros((4, 8))
    L[3, 7] = 1.0
    law = ControlLaw(np.zeros((4, 15)), L, IDX, 0.01, FAILSAFE, (0, 1), None, (3, 10))
    s = law.start(1)
    for r in (0.0, *refs):
        out = law.step(s, _x_psi(r), _r_psi(r))
    return out


def test_a_tap_within_pi_of_today_is_the_history_bit_for_bit():
    """Taps inside (-pi, pi] of today's heading are used as they are, not as today - (today - tap)."""
    today, past = 0.9475606623645962, -1.4917844994895557  # found by search: today - (today - past) != past
    assert today - (today - past) != past
    assert _past_tap(past, today).raw[0, 3] == past
    # exactly pi behind today: inside the interval, kept (today - pi would be 1 ulp off)
    assert _past_tap(X_PI, R_PI).raw[0, 3] == X_PI
    # exactly pi ahead of today (-pi): outside, moved a whole turn to today - pi
    assert _past_tap(math.pi, 0.0).raw[0, 3] == -math.pi


def test_a_tap_of_the_past_heading_is_taken_within_pi_of_today():
    """References 3.0, 3.1, then -3.1 (wrapped): each past tap is moved a whole turn to within pi of today's.

    From the origin 3.0 the references are 0, 0.1 and -6.1: today -6.1, the taps 0.1 - 2 pi and 0 - 2 pi
    (a raw history would give 0.1 and 0, a heading step of 6 rad that is not there).
    """
    law = _heading_law((0, 1, 2))
    s = law.start(1)
    for r in (3.0, 3.1):
        law.step(s, _x_psi(r), _r_psi(r))
    out = law.step(s, _x_psi(-3.1), _r_psi(-3.1))
    today = -3.1 - 3.0
    assert out.x[0, 10] == today
    expected = today + today + (0.1 - 2 * math.pi) + (0.0 - 2 * math.pi)
    assert out.raw[0, 3] == pytest.approx(expected, abs=1e-12)
    # a row that needs no wrap beside it: each row as alone
    s2 = law.start(2)
    for r in (3.0, 3.1):
        law.step(s2, np.vstack([_x_psi(r), _x_psi(r / 2)]), np.vstack([_r_psi(r), _r_psi(r / 2)]))
    both = law.step(s2, np.vstack([_x_psi(-3.1), _x_psi(1.6)]), np.vstack([_r_psi(-3.1), _r_psi(1.6)]))
    assert both.raw[0, 3] == out.raw[0, 3]
    assert both.raw[1, 3] == pytest.approx(0.1 + 0.1 + 0.05 + 0.0, abs=1e-12)  # origin 1.5


def test_integer_inputs_are_taken_as_floats():
    """Integer states and references (a direct caller's) give the float inputs' commands, wraps and taps included."""
    law = _heading_law((0, 2))
    si, sf = law.start(1), law.start(1)
    for x, r in ((0, 0), (3, 3), (-3, 3), (-3, -3)):
        a = law.step(si, _x_psi(x).astype(int), _r_psi(r).astype(int))
        b = law.step(sf, _x_psi(float(x)), _r_psi(float(r)))
        np.testing.assert_array_equal(a.raw, b.raw)
        np.testing.assert_array_equal(a.x, b.x)
    law.receive(si, _r_psi(2).astype(int))
    law.receive(sf, _r_psi(2.0))
    np.testing.assert_array_equal(si.history, sf.history)
    assert si.r.dtype == float


def test_integer_inputs_are_taken_as_floats_by_the_one_loop_step():
    """An integer state (a direct caller's) gives step_one the float state's outcome, the heading's fraction kept."""
    law = _heading_law((0, 2))
    si, sf = law.start(1), law.start(1)
    for x, r in ((0, 0.5), (3, 3.25), (-3, 3.5), (-3, -3.0)):
        law.receive(si, _r_psi(r))
        law.receive(sf, _r_psi(r))
        a, b = law.step_one(si, _x_psi(x)[0].astype(int)), law.step_one(sf, _x_psi(float(x))[0])
        assert a.x.dtype == float
        np.testing.assert_array_equal(a.raw, b.raw)
        np.testing.assert_array_equal(a.x, b.x)


def test_one_row_whose_integrators_overflow_leaves_the_others_integrating():
    law = ControlLaw(np.zeros((4, 15)), np.zeros((4, 4)), IDX, 0.01, FAILSAFE)
    s = law.start(2)
    s.xi[1] = 1.79e308
    x = np.zeros((2, 11))
    x[:, 0] = [0.5, -1e308]
    out = law.step(s, x, np.ones((2, 4)))
    assert out.finite.tolist() == [True, False]
    np.testing.assert_array_equal(s.xi[0], 0.01 * (1.0 - x[0, IDX]))
    assert np.all(s.xi[1] == 1.79e308)


def test_an_overflow_is_never_a_warning():
    """The failsafe path is silent: a node logs its diagnostics, not a RuntimeWarning per period."""
    law = _heading_law((0, 1))
    s = law.start(1)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        law.step(s, _x_psi(0.0), _r_psi(1e308))
        out = law.step(s, _x_psi(-1e308), _r_psi(1e308))
        law.receive(s, _r_psi(-1e308))
        law.step(s, _x_psi(0.0))  # today - origin overflows, and so does the tap of the past against it
        law.coast(s)
        assert not out.finite[0]
        # a tap 2e308 behind today's heading (an infinite difference) is used as it is: a finite command
        out = _past_tap(1e308, -1e308)
        assert out.finite[0] and out.raw[0, 3] == 1e308


#: Values that reach the special branches: overflow, NaN, infinity, headings a whole turn or more away.
SPECIAL = st.sampled_from([math.pi, -math.pi, 3 * math.pi, 1e308, -1e308, math.nan, math.inf, -math.inf])
#: (measured, reference) headings whose difference r - psi is exactly pi (kept) and exactly -pi (wrapped).
EXACT_PI = st.sampled_from([(X_PI, R_PI), (R_PI, X_PI)])


@settings(max_examples=150, deadline=None)
@given(
    seed=st.integers(0, 2**32 - 1),
    replica=st.booleans(),
    lags=st.sampled_from([(0,), (0, 1), (0, 2, 5)]),
    heading=st.booleans(),
    xi0=st.sampled_from([0.0, 1.79e308]),
    specials=st.lists(st.tuples(st.integers(0, 11), st.integers(0, 14), SPECIAL), max_size=3),
    pairs=st.lists(st.tuples(st.integers(0, 11), EXACT_PI), max_size=2),
)
# the integrators alone overflow (w tracked, r - w = 1e308 on integrators at 1.79e308); heading errors of +-pi
@example(seed=1, replica=False, lags=(0,), heading=True, xi0=1.79e308, specials=[(3, 8, -1e308)], pairs=[])
@example(
    seed=2, replica=True, lags=(0, 1), heading=True, xi0=0.0, specials=[], pairs=[(2, (R_PI, X_PI)), (5, (X_PI, R_PI))]
)
def test_the_one_loop_step_is_the_batch_step_bit_for_bit(model, seed, replica, lags, heading, xi0, specials, pairs):
    """ControlLaw.step_one, the controller's path, is step at N = 1 bit for bit, and as silent.

    Random gains large enough that some steps clip, headings that wrap (state and reference), and special
    values (overflow, NaN, inf, a heading error of exactly +-pi) planted at random steps and entries of x and r.
    """
    rng = np.random.default_rng(seed)
    law = _law(model, rng, _replica(model) if replica else None, lags, scale=0.3)
    if not heading:
        law = replace(law, psi=None)
    steps = 12
    X = rng.normal(0.0, 1.0, (steps, 11))
    X[:, 10] = rng.uniform(-10.0, 10.0, steps)
    R = rng.normal(0.0, 1.0, (steps, 4))
    R[:, 3] = rng.uniform(-10.0, 10.0, steps)
    for k, i, v in specials:
        if i < 11:
            X[k, i] = v
        else:
            R[k, i - 11] = v
    R[0, 3] = 0.0  # the heading origin, so that the planted pairs keep their difference exactly
    for k, (x_psi, r_psi) in pairs:
        X[k, 10], R[k, 3] = x_psi, r_psi
    batch, one = law.start(1), law.start(1)
    batch.xi[:] = one.xi[:] = xi0
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        for k in range(steps):
            law.receive(batch, R[k : k + 1])
            law.receive(one, R[k : k + 1])
            a, b = law.step(batch, X[k : k + 1]), law.step_one(one, X[k])
            assert b.finite is bool(a.finite[0]) and b.saturated.dtype == a.saturated.dtype == bool
            for name in ("u", "raw", "saturated", "x", "eta"):
                np.testing.assert_array_equal(getattr(b, name), getattr(a, name)[0], err_msg=name)
            for name in ("xi", "eta", "r", "history", "origin"):
                np.testing.assert_array_equal(getattr(one, name), getattr(batch, name), err_msg=name)


@pytest.mark.parametrize("v", [1.0, -1.0, np.nextafter(1.0, 2.0), np.nextafter(-1.0, -2.0)])
def test_the_one_loop_step_clips_beyond_one_only(v):
    """A raw command of exactly +-1 is not clipped (the integrators advance); one ulp beyond it is, in both paths."""
    K = np.zeros((4, 15))
    K[0, 0] = 1.0
    law = ControlLaw(K, np.zeros((4, 4)), IDX, 0.01, FAILSAFE)
    batch, one = law.start(1), law.start(1)
    x = np.zeros(11)
    x[0] = v
    law.receive(batch, np.ones((1, 4)))
    law.receive(one, np.ones((1, 4)))
    a, b = law.step(batch, x[None]), law.step_one(one, x)
    assert b.saturated[0] == (abs(v) > 1.0) == a.saturated[0, 0]
    np.testing.assert_array_equal(b.u, a.u[0])
    np.testing.assert_array_equal(one.xi, batch.xi)
    assert np.any(one.xi != 0.0) == (abs(v) <= 1.0)


def test_gains_without_tracked_states_are_pure_state_feedback(model):
    """p = 0: u = K x, no integrators, no reference (the index array of no columns is still an index)."""
    c = Controller(model, 0.01, state_timeout=1.0)
    K = np.zeros((4, 11))
    K[0, 0] = 0.5
    assert c.set_gains(K, np.zeros((4, 0)), [])
    c.update_state(np.full(11, 0.2), 0.0)
    c.update_reference(np.zeros(0))
    cmd = c.step(0.0)
    assert cmd.status == OK and cmd.raw.tolist() == [0.1, 0.0, 0.0, 0.0] and c.xi.shape == (0,)


def _lqr_ideal(design):
    """Continuous LQR on the ideal loop's eq. 3 augmentation, (4, 15): a stable law without an SDP."""
    sys = design.system
    Q = np.eye(15) * 1e-2
    Q[-4:, -4:] = np.eye(4)
    P = solve_continuous_are(sys.A_a, sys.B2, Q, np.eye(4) * 10.0)
    return -(sys.B2.T @ P) / 10.0


def test_the_campaign_batch_is_the_embedded_loop_of_an_ideal_design(monkeypatch):
    """Ideal loop, K on [x; xi]: no replica in the campaign's law, the heading tracked, the params' failsafe."""
    params = validate({**IDEAL_PARAMS, "sim_rate": 400.0, "failsafe_command": [0.0, 0.0, 0.25, 0.0]})
    design = build_design(params)
    K = _lqr_ideal(design)
    L = -K[:, [0, 1, 8, 10]]
    gains = SynthesisResult(status="optimal", reason="", mode="certified", K=K, L=L)
    single = run_closed_loop(params, None, design, (gains, {}))
    spec = prepare(params, design, K, L, seed=0).spec
    law = spec.law
    assert law.replica is None and spec.actuator is None and law.psi == (3, 10) and law.lags == (0,)
    assert law.failsafe.dtype == float and law.failsafe.tolist() == [0.0, 0.0, 0.25, 0.0]
    assert law.tracked.tolist() == [0, 1, 8, 10] and law.dt == 0.01
    monkeypatch.setattr(campaign, "measured_states", lambda x: np.array([measured_state(row) for row in x]))
    m = design.model
    run = simulate_batch(m.A[None], m.B[None], spec)
    np.testing.assert_allclose(run.x[0], single.x, rtol=0, atol=ATOL)
    np.testing.assert_allclose(run.u[0], single.u, rtol=0, atol=ATOL)


def test_the_campaign_normalises_each_channel_by_its_largest_target(tmp_path):
    """c_j = max |target_j| over the scenario, 1 for a channel whose target stays 0; input noise is refused."""
    scenario = tmp_path / "s.yaml"
    steps = [{"t": 0.2, "target": [2.0, 0.0, -3.0, 0.5]}, {"t": 0.5, "target": [-4.0, 0.0, 1.0, 0.5]}]
    scenario.write_text(yaml.safe_dump({"duration": 1.0, "steps": steps}))
    params = validate({**IDEAL_PARAMS, "scenario": str(scenario)})
    design = build_design(params)
    K = np.zeros((4, 15))
    spec = prepare(params, design, K, np.zeros((4, 4)), seed=0).spec
    assert spec.c.tolist() == [4.0, 1.0, 3.0, 0.5] and spec.r.shape == (101, 4)
    # no heading tracked: no heading rule in the law
    three = tmp_path / "three.yaml"
    three.write_text(yaml.safe_dump({"duration": 1.0, "steps": [{"t": 0.2, "target": [1.0, 0.0, 0.5]}]}))
    uvw = validate(
        {**params, "tracked_states": ["u", "v", "w"], "reference_bounds": [5.0, 2.0, 2.0], "scenario": str(three)}
    )
    law = prepare(uvw, build_design(uvw), np.zeros((4, 14)), np.zeros((4, 3)), seed=0).spec.law
    assert law.psi is None and law.tracked.tolist() == [0, 1, 8]
    noisy = validate({**params, "disturbance_std": 0.5})
    with pytest.raises(ConfigError, match=r"^'disturbance_std' must be 0 for a campaign \(it varies the model"):
        prepare(noisy, design, K, np.zeros((4, 4)), seed=0)
