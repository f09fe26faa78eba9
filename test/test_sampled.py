"""The sampled loop that flies on tiny plants: exact discretisation, buffer, flying loop, step set, H-inf norm.

Every referee is independent of :mod:`heli_lmi_ros.certify.sampled`: closed forms, ``scipy.signal.cont2discrete``,
``solve_ivp``, the :class:`heli_lmi_ros.runtime.plant.Plant` delay line stepped finely, brute force over the step set.
No SDP is solved (the gains are discrete LQR ones), so every test is fast.
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass, replace

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.integrate import solve_ivp
from scipy.linalg import eig, expm, solve_discrete_are
from scipy.signal import cont2discrete

from heli_lmi_ros.certify.continuous import ClosedLoop, closed_loop, hinf_norm
from heli_lmi_ros.certify.sampled import (
    SUB_STEPS,
    SampledPlant,
    SampledStepSet,
    actuator_state_names,
    design_system,
    discretise,
    fir_closed_loop,
    flying_loop,
    flying_spectral_radii,
    sampled_hinf_norm,
    sampled_plant,
    spectral_radius,
    step_set,
    with_buffer,
)
from heli_lmi_ros.core.augmentation import augment
from heli_lmi_ros.core.reference import ReferenceModel
from heli_lmi_ros.model.actuators import ActuatorModel
from heli_lmi_ros.runtime.plant import Plant


@dataclass(frozen=True)
class Tiny:
    """A two-state, two-input airframe (duck-typed HeliModel)."""

    A: np.ndarray
    B: np.ndarray
    state_names: tuple[str, ...] = ("x1", "x2")
    input_names: tuple[str, ...] = ("a", "b")


TINY = Tiny(np.array([[-1.0, 2.0], [-3.0, -0.5]]), np.array([[1.0, 0.0], [0.5, 2.0]]))
TS = 0.02
C_T = np.eye(2)
OMEGA = np.array([8.0, 12.0])
R_SET = np.array([[1.0, 0.3], [0.3, 2.0]])  # a tilted ellipse: c^T R c <= 1
L_FF = np.array([[0.5, 0.1], [0.0, 0.4]])

#: (servo omega, damping, delay): the four ways a period can see its servo input (seg of FlyingLoop)
CASES = {
    "no_delay": ([20.0, 0.0], [0.5, 1.0], 0.0),  # y_k itself all period; one channel without a servo
    "fraction": ([20.0, 30.0], [0.5, 0.3], 0.007),  # u_{k-1}, then y_k
    "whole": ([20.0, 30.0], [0.5, 0.3], 0.04),  # u_{k-2} all period
    "both": ([0.0, 30.0], [0.5, 0.3], 0.047),  # u_{k-3}, then u_{k-2}
    "one": ([20.0, 30.0], [0.5, 0.3], 0.027),  # u_{k-2}, then u_{k-1}
}


def _act(case: str) -> ActuatorModel:
    omega, damping, delay = CASES[case]
    return ActuatorModel(np.array(omega), np.array(damping), actuator_delay=delay)


def _dlqr(sys, q_int=500.0):
    """Discrete LQR gain on a sampled design model (a stabilising K without any SDP)."""
    N = sys.A_a.shape[0]
    Q = np.eye(N) * 1e-2
    Q[:2, :2] = np.eye(2)
    Q[-sys.p :, -sys.p :] = np.eye(sys.p) * q_int
    P = solve_discrete_are(sys.A_a, sys.B2, Q, np.eye(sys.m))
    return -np.linalg.solve(np.eye(sys.m) + sys.B2.T @ P @ sys.B2, sys.B2.T @ P @ sys.A_a)


def _design(act, model=TINY, Ts=TS):
    sys = design_system(model, act, Ts, ("x1", "x2"), np.ones(2), np.ones(2), np.zeros(2))
    return sys, _dlqr(sys)


def _loop(case: str):
    act = _act(case)
    _, K = _design(act)
    return act, K, flying_loop(TINY, act, act, TS, C_T, K, L_FF)


def _zoh(A, B, h):
    Phi, Gamma, *_ = cont2discrete((A, B, np.eye(A.shape[0]), np.zeros(B.shape)), h, method="zoh")
    return Phi, Gamma


# ---------------------------------------------------------------- discretise


def test_no_delay_is_the_zoh():
    rng = np.random.default_rng(0)
    A, B = rng.normal(size=(4, 4)), rng.normal(size=(4, 2))
    sp = discretise(A, B, 0.05, 0.0)
    Phi, Gamma = _zoh(A, B, 0.05)
    np.testing.assert_allclose(sp.Phi, Phi, rtol=1e-10, atol=1e-13)
    np.testing.assert_allclose(sp.Gamma0, Gamma, rtol=1e-10, atol=1e-13)
    np.testing.assert_array_equal(sp.Gamma1, np.zeros((4, 2)))
    assert (sp.d, sp.frac, sp.Ts, sp.nb) == (0, 0.0, 0.05, 0)


@settings(max_examples=40, deadline=None)
@given(
    a=st.floats(-20.0, 5.0).filter(lambda v: abs(v) > 1e-3),
    d=st.integers(0, 3),
    f=st.one_of(st.just(0.0), st.floats(1e-6, 0.999)),
)
def test_scalar_delay_is_the_closed_form(a, d, f):
    """``x' = a x + u(t - tau)``: ``Gamma0 = (e^{a (h - f)} - 1) / a``, ``Gamma1 = e^{a (h - f)} (e^{a f} - 1) / a``."""
    h = 0.1
    sp = discretise(np.array([[a]]), np.array([[1.0]]), h, (d + f) * h)
    frac = sp.frac
    assert sp.d == d and frac == pytest.approx(f * h, abs=1e-12)
    assert sp.nb == d + (1 if sp.frac > 0.0 else 0)
    assert sp.Phi[0, 0] == pytest.approx(math.exp(a * h), rel=1e-12)
    assert sp.Gamma0[0, 0] == pytest.approx(math.expm1(a * (h - frac)) / a, rel=1e-10, abs=1e-15)
    assert sp.Gamma1[0, 0] == pytest.approx(math.exp(a * (h - frac)) * math.expm1(a * frac) / a, rel=1e-10, abs=1e-15)


@pytest.mark.parametrize(
    ("delay", "d", "frac"),
    [
        (0.03, 3, 0.0),  # 0.03 / 0.01 = 2.9999999999999996 in floating point: still 3 whole periods
        (0.04, 4, 0.0),
        (0.01 * 3 * (1 - 1e-12), 3, 0.0),
        (0.01 * 3 * (1 + 1e-12), 3, 0.0),
        (1e-13, 0, 0.0),  # below 1e-9 Ts: no fraction
        (0.01 * 1e-9, 0, 0.0),  # at it: none either
        (0.01 * 2e-8, 0, 2e-10),  # above it: kept
        (0.025, 2, 0.005),
        (0.0099, 0, 0.0099),
    ],
)
def test_whole_periods_and_fraction(delay, d, frac):
    sp = discretise(-np.eye(1), np.ones((1, 1)), 0.01, delay)
    assert sp.d == d
    assert sp.frac == pytest.approx(frac, rel=1e-6, abs=1e-18)
    if frac == 0.0:
        assert sp.frac == 0.0 and sp.nb == d and np.all(sp.Gamma1 == 0.0)
    else:
        assert sp.frac > 0.0 and sp.nb == d + 1


@pytest.mark.parametrize("case", list(CASES))
def test_a_stack_of_plants_is_discretised_as_each(case):
    """Put 5 airframes in series with the servos, discretise and buffer them at once: each one's, bit for bit."""
    act = _act(case)
    rng = np.random.default_rng(5)
    A = TINY.A * rng.uniform(0.5, 1.5, (5, 2, 2))
    pairs = [act.plant(a, TINY.B) for a in A]
    A_p, B_p = act.plant(A, np.broadcast_to(TINY.B, (5, 2, 2)))  # the stack in series with the servos: each's
    np.testing.assert_array_equal(A_p, [a for a, _ in pairs])
    np.testing.assert_array_equal(B_p, [b for _, b in pairs])
    sp = discretise(A_p, B_p, TS, act.delay)
    A_w, B_w = with_buffer(sp)
    for i, (a, b) in enumerate(pairs):
        one = discretise(a, b, TS, act.delay)
        for name in ("Phi", "Gamma0", "Gamma1"):
            np.testing.assert_array_equal(getattr(sp, name)[i], getattr(one, name), err_msg=name)
        for stacked, alone in zip((A_w[i], B_w[i]), with_buffer(one), strict=True):
            np.testing.assert_array_equal(stacked, alone)
    assert (sp.d, sp.frac, sp.nb) == (one.d, one.frac, one.nb)


def test_delayed_input_against_solve_ivp():
    """A piecewise-constant input through a delay of 2.37 periods, integrated by DOP853."""
    rng = np.random.default_rng(4)
    A, B = np.array([[-0.5, 3.0], [-4.0, -1.0]]), np.array([[0.0, 1.0], [2.0, -1.0]])
    h, delay = 0.05, 2.37 * 0.05
    sp = discretise(A, B, h, delay)
    U = rng.uniform(-1, 1, (12, 2))

    def u_at(t):
        k = math.floor((t - delay) / h + 1e-12)
        return U[k] if 0 <= k < len(U) else np.zeros(2)

    x, x_ref = np.zeros(2), np.zeros(2)
    past = [np.zeros(2)] * 4
    for k in range(12):
        u = [U[k], *past]  # u_k, u_{k-1}, ...
        x = sp.Phi @ x + sp.Gamma0 @ u[sp.d] + sp.Gamma1 @ u[sp.d + 1]
        past = u[:4]
        # the input changes at j h + delay: integrate piece by piece
        t0, t1 = k * h, (k + 1) * h
        cuts = sorted({t0, t1, *(j * h + delay for j in range(12) if t0 < j * h + delay < t1)})
        for a, b in itertools.pairwise(cuts):
            uu = u_at((a + b) / 2)
            sol = solve_ivp(lambda t, y, uu=uu: A @ y + B @ uu, (a, b), x_ref, method="DOP853", rtol=1e-12, atol=1e-13)
            x_ref = sol.y[:, -1]
        np.testing.assert_allclose(x, x_ref, rtol=1e-8, atol=1e-10)


def _replay(model, act, dt, U, sub):
    """States of the Plant (delay line on its nanosecond clock, exact pieces) at every period, for commands U."""
    plant = Plant(model, dt / sub, actuator=act)
    out = []
    for u in U:
        plant.set_command(u)
        for _ in range(sub):
            plant.step()
        out.append(plant.xs.copy())
    return np.array(out)


@settings(max_examples=25, deadline=None)
@given(d=st.integers(0, 3), f=st.floats(0.0, 0.99), seed=st.integers(0, 1000))
def test_sampled_plant_is_the_plant_with_its_delay_line(d, f, seed):
    """The buffered sampled plant (servos, d + f periods of delay) equals the Plant stepped at a quarter period."""
    rng = np.random.default_rng(seed)
    delay = round((d + f) * TS, 6)  # whole microseconds: the Plant's clock is in nanoseconds
    act = ActuatorModel(np.array([25.0, 0.0]), np.array([0.4, 1.0]), actuator_delay=delay)
    sp, A_w, B_w = sampled_plant(TINY, act, TS)
    U = rng.uniform(-0.2, 0.2, (10, 2))
    xs = _replay(TINY, act, TS, U, 4)
    w = np.zeros(A_w.shape[0])
    for k, u in enumerate(U):
        w = A_w @ w + B_w @ u
        np.testing.assert_allclose(w[:4], xs[k], rtol=1e-9, atol=1e-12)  # airframe and servo states
        for j in range(1, sp.nb + 1):  # the buffer holds the past commands
            np.testing.assert_array_equal(w[4 + 2 * (j - 1) : 4 + 2 * j], U[k + 1 - j] if k + 1 - j >= 0 else 0.0)


@pytest.mark.parametrize(("delay", "nb"), [(0.0, 0), (0.005, 1), (0.02, 1), (0.03, 2), (0.06, 3)])
def test_with_buffer_shapes(delay, nb):
    sp = discretise(TINY.A, TINY.B, TS, delay)
    A_w, B_w = with_buffer(sp)
    assert sp.nb == nb and A_w.shape == (2 + 2 * nb, 2 + 2 * nb) and B_w.shape == (2 + 2 * nb, 2)
    np.testing.assert_array_equal(A_w[:2, :2], sp.Phi)
    if nb == 0:
        np.testing.assert_array_equal(B_w, sp.Gamma0)
    else:
        np.testing.assert_array_equal(B_w[2:4], np.eye(2))  # u_k goes to the first slot
        assert np.all(B_w[4:] == 0.0)


def test_actuator_state_names():
    act = ActuatorModel(np.array([36.0, 0.0]), np.array([0.5, 1.0]))
    assert actuator_state_names(act, ("a", "b"), 2) == (
        "servo_a",
        "servo_a_rate",
        "cmd_a_k-1",
        "cmd_b_k-1",
        "cmd_a_k-2",
        "cmd_b_k-2",
    )
    assert actuator_state_names(ActuatorModel.ideal(2), ("a", "b"), 0) == ()


def test_sampled_plant_nb_property():
    sp = SampledPlant(np.eye(1), np.ones((1, 1)), np.ones((1, 1)), d=2, frac=0.0, Ts=0.1)
    assert sp.nb == 2
    assert SampledPlant(np.eye(1), np.ones((1, 1)), np.ones((1, 1)), d=2, frac=1e-6, Ts=0.1).nb == 3


# ---------------------------------------------------------------- design system


def test_design_system_is_the_buffered_plant_with_the_controllers_integrator():
    act = _act("fraction")
    sys = design_system(TINY, act, TS, ("x2",), np.array([2.0]), np.array([3.0]), np.array([0.5, 0.0]))
    _sp, A_w, B_w = sampled_plant(TINY, act, TS)
    Nw = A_w.shape[0]
    assert sys.Ts == TS and sys.p == 1 and sys.m == 2 and sys.A_a.shape == (Nw + 1, Nw + 1)
    np.testing.assert_array_equal(sys.A_a[:Nw, :Nw], A_w)
    np.testing.assert_array_equal(sys.A_a[:Nw, Nw:], np.zeros((Nw, 1)))
    # xi_{k+1} = xi_k + Ts (r_k - x2_k): forward Euler at the period
    expected_row = np.zeros(Nw + 1)
    expected_row[1], expected_row[-1] = -TS, 1.0
    np.testing.assert_array_equal(sys.A_a[Nw], expected_row)
    np.testing.assert_array_equal(sys.B1, np.vstack([np.zeros((Nw, 1)), [[TS]]]))
    np.testing.assert_array_equal(sys.B2, np.vstack([B_w, np.zeros((1, 2))]))
    names = ("x1", "x2", "servo_a", "servo_a_rate", "servo_b", "servo_b_rate", "cmd_a_k-1", "cmd_b_k-1", "int_x2")
    assert sys.state_names == names
    # the controlled output is augment's: z = [W_e (r - x_t); W_i xi; W_u u]
    ref = augment(Tiny(A_w, B_w, sys.state_names[:-1], TINY.input_names), ("x2",), [2.0], [3.0], [0.5, 0.0])
    for name in ("C", "D1", "D2", "C_t"):
        np.testing.assert_array_equal(getattr(sys, name), getattr(ref, name))
    assert sys.C.shape == (4, Nw + 1)  # two rows of W_u: a nonzero control weight


# ---------------------------------------------------------------- flying loop


def test_ideal_flying_loop_is_the_zoh_plant_with_the_discrete_controller():
    """No servo, no delay: ``x+ = Phi x + Gamma u``, ``xi+ = xi + Ts (r - x_t)``, ``u = K [x; xi] + L r``."""
    rng = np.random.default_rng(2)
    K, L = rng.normal(size=(2, 4)), rng.normal(size=(2, 2))
    loop = flying_loop(TINY, ActuatorModel.ideal(2), None, TS, C_T, K, L)
    Phi, Gamma = _zoh(TINY.A, TINY.B, TS)
    expected = np.block([[Phi + Gamma @ K[:, :2], Gamma @ K[:, 2:]], [-TS * C_T, np.eye(2)]])
    np.testing.assert_allclose(loop.closed, expected, rtol=1e-12, atol=1e-14)
    np.testing.assert_allclose(loop.Br + loop.B @ loop.L, np.vstack([Gamma @ L, TS * np.eye(2)]), rtol=1e-12)
    np.testing.assert_array_equal(loop.C, K)
    np.testing.assert_array_equal(loop.L, L)
    assert loop.n_true == 2 and loop.servo == () and loop.seg == (None, None) and loop.frac == 0.0
    np.testing.assert_array_equal(loop.x_index, [0, 1])


def test_ideal_flying_loop_of_a_slow_sampler_is_the_continuous_loop():
    """With ideal actuators the loop tends to the continuous closed loop of eq. 5 as Ts -> 0 (first order in Ts)."""
    rng = np.random.default_rng(5)
    K, L = -np.abs(rng.normal(size=(2, 4))) * 0.3, rng.normal(size=(2, 2)) * 0.3
    sys = augment(TINY, ("x1", "x2"))
    cl = closed_loop(sys, K, L)
    for h, tol in ((1e-3, 2e-3), (1e-4, 2e-4)):
        loop = flying_loop(TINY, ActuatorModel.ideal(2), None, h, C_T, K, L)
        A_c = (loop.closed - np.eye(4)) / h  # (e^{A h} - I) / h -> A
        np.testing.assert_allclose(A_c, cl.A, atol=tol * np.abs(cl.A).max() * 10)


@pytest.mark.parametrize("case", list(CASES))
def test_replica_follows_the_true_actuator_states(case):
    """Same actuator model: the controller's replica eta equals the true servo and delay states at every sample."""
    act, _K, loop = _loop(case)
    n, Nw = 2, loop.n_true
    Ne = Nw - n
    rng = np.random.default_rng(1)
    w = np.zeros(loop.A.shape[0])
    for _ in range(60):
        w = loop.closed @ w + (loop.Br + loop.B @ loop.L) @ rng.normal(size=2)
        np.testing.assert_allclose(w[Nw : Nw + Ne], w[n:Nw], rtol=1e-10, atol=1e-12)
    assert Ne == 2 * act.servo_channels.size + 2 * discretise(*act.plant(TINY.A, TINY.B), TS, act.delay).nb


def test_replica_of_another_delay_is_not_the_truth():
    act = _act("fraction")
    _, K = _design(act)
    true = ActuatorModel(act.omega, act.damping, actuator_delay=0.009)  # same buffer size, other fraction
    loop = flying_loop(TINY, true, act, TS, C_T, K, L_FF)
    w = np.zeros(loop.A.shape[0])
    for _ in range(10):
        w = loop.closed @ w + (loop.Br + loop.B @ loop.L) @ np.ones(2)
    Nw = loop.n_true
    assert not np.allclose(w[Nw : 2 * Nw - 2], w[2:Nw])
    np.testing.assert_allclose(w[Nw + 4 : 2 * Nw - 2], w[6:Nw])  # but the command buffers agree


@pytest.mark.parametrize(
    ("case", "seg", "frac"),
    [
        ("no_delay", (None, None), 0.0),
        ("fraction", (6, None), 0.007),
        ("whole", (None, 8), 0.0),
        ("both", (8, 6), 0.007),
        ("one", (8, 6), 0.007),
    ],
)
def test_flying_loop_fields(case, seg, frac):
    act, _K, loop = _loop(case)
    assert loop.seg == seg and loop.frac == pytest.approx(frac, abs=1e-15) and loop.Ts == TS
    servo = tuple(
        (int(i), 2 + 2 * j, 3 + 2 * j, act.omega[i], act.damping[i]) for j, i in enumerate(act.servo_channels)
    )
    assert loop.servo == servo
    for i, _ip, _ir, wn, z in loop.servo:
        assert isinstance(i, int) and isinstance(wn, float) and isinstance(z, float)
    np.testing.assert_array_equal(loop.x_index, [0, 1])
    np.testing.assert_array_equal(loop.closed, loop.A + loop.B @ loop.C)


def test_fir_taps_delay_the_reference_by_their_lags():
    """K = 0, taps at lags 0, 2, 5: a unit reference impulse shows in the command at k = 0, 2 and 5 only."""
    act = ActuatorModel.ideal(2)
    L = np.zeros((2, 6))
    L[0] = [1.0, 0.0, 10.0, 0.0, 100.0, 0.0]
    L[1] = [0.0, -1.0, 0.0, -10.0, 0.0, -100.0]
    loop = flying_loop(TINY, act, None, TS, C_T, np.zeros((2, 4)), L, lags=(0, 2, 5))
    assert loop.A.shape == (4 + 2 * 5, 4 + 2 * 5)  # [x; xi; r_{k-1} .. r_{k-5}]
    np.testing.assert_array_equal(loop.L, L[:, :2])
    w = np.zeros(loop.A.shape[0])
    out = []
    for k in range(8):
        r = np.array([1.0, 1.0]) if k == 0 else np.zeros(2)
        out.append(loop.C @ w + loop.L @ r)
        w = loop.closed @ w + (loop.Br + loop.B @ loop.L) @ r
    np.testing.assert_array_equal(np.array(out)[:, 0], [1, 0, 10, 0, 0, 100, 0, 0])
    np.testing.assert_array_equal(np.array(out)[:, 1], [-1, 0, -10, 0, 0, -100, 0, 0])


@pytest.mark.parametrize("lags", [(0, 1), (0, 3), (0, 1, 4), (0, 2, 2)])  # a repeated lag: its taps add
def test_fir_closed_loop_is_the_flying_loop_on_the_design_model(lags):
    """Design model = true plant = replica: the FIR closed loop and the flying loop move the airframe alike."""
    act = _act("both")
    sys, K = _design(act)
    rng = np.random.default_rng(len(lags))
    L = rng.normal(size=(2, 2 * len(lags))) * 0.3
    cl = fir_closed_loop(sys, K, L, lags)
    loop = flying_loop(TINY, act, act, TS, C_T, K, L, lags=lags)
    x1, x2 = np.zeros(cl.A.shape[0]), np.zeros(loop.A.shape[0])
    for _ in range(40):
        r = rng.normal(size=2)
        x1 = cl.A @ x1 + cl.B @ r
        x2 = loop.closed @ x2 + (loop.Br + loop.B @ loop.L) @ r
        np.testing.assert_allclose(x1[: loop.n_true], x2[: loop.n_true], rtol=1e-9, atol=1e-12)
    # and the same command
    Nw = loop.n_true
    u_fir = K @ x1[: Nw + 2] + L[:, :2] @ r
    for j, lag in enumerate(lags[1:], start=1):
        u_fir = u_fir + L[:, 2 * j : 2 * j + 2] @ x1[Nw + 2 + 2 * (lag - 1) : Nw + 2 + 2 * lag]
    np.testing.assert_allclose(loop.C @ x2 + loop.L @ r, u_fir, rtol=1e-9, atol=1e-12)


def test_flying_loop_refuses_wrong_shapes():
    act = _act("fraction")
    _, K = _design(act)
    with pytest.raises(ValueError, match=r"K must have shape \(2, 10\) for this actuator model, got \(2, 4\)"):
        flying_loop(TINY, act, act, TS, C_T, K[:, :4], L_FF)
    with pytest.raises(ValueError, match=r"K must have shape \(2, 4\)"):
        flying_loop(TINY, act, None, TS, C_T, K, L_FF)
    with pytest.raises(ValueError, match=r"L must have shape \(2, 4\) for lags \(0, 3\) starting at 0, got \(2, 2\)"):
        flying_loop(TINY, act, act, TS, C_T, K, L_FF, lags=(0, 3))
    with pytest.raises(ValueError, match="starting at 0"):
        flying_loop(TINY, act, act, TS, C_T, K, np.zeros((2, 4)), lags=(1, 3))
    assert flying_loop(TINY, act, act, TS, C_T, K, np.zeros((2, 4)), lags=(0, 3)).A.shape == (22, 22)


def _radius_and_rounding(M: np.ndarray) -> tuple[float, float]:
    """Return rho(M) and a first-order bound of its rounding in ``eigvals``: ``n eps ||M||_F kappa``.

    kappa is the largest eigenvalue condition number ``1 / |y^H x|`` (unit left and right eigenvectors) among the
    eigenvalues of modulus above rho / 2: those that can be the largest once perturbed.
    """
    w, vl, vr = eig(M, left=True, right=True)
    kappa = 1.0 / np.abs(np.sum(vl.conj() * vr, axis=0))
    rho = float(np.abs(w).max())
    return rho, M.shape[0] * np.finfo(float).eps * float(np.linalg.norm(M)) * float(kappa[np.abs(w) > rho / 2].max())


@pytest.mark.parametrize("replica", [True, False])
@pytest.mark.parametrize("case", list(CASES))
def test_flying_spectral_radii_are_those_of_each_flying_loop(case, replica):
    """Six airframes at once, the replica's error split off: each one's flying_loop radius, to its rounding.

    The referee closes the whole loop (replica states included) around each airframe; the radii of the batched
    and reduced loops must be within the sum of both eigenvalue problems' rounding bounds (the reduced loop's
    eigenvalues are a subset of the whole loop's, so its bound is taken as the whole loop's).
    """
    act = _act(case)
    _, K = _design(act)
    if not replica:  # a gain on [x; xi] alone: the design of the ideal loop flown on this one
        K = np.hstack([K[:, :2], K[:, -2:]])
    rng = np.random.default_rng(6)
    A, B = TINY.A * rng.uniform(0.7, 1.3, (6, 2, 2)), TINY.B * rng.uniform(0.7, 1.3, (6, 2, 2))
    rho = flying_spectral_radii(A, B, act, TS, C_T, K, replica)
    assert rho.shape == (6,)
    for i in range(6):
        loop = flying_loop(Tiny(A[i], B[i]), act, act if replica else None, TS, C_T, K, np.zeros((2, 2)))
        ref, rounding = _radius_and_rounding(loop.closed)
        assert abs(rho[i] - ref) <= 2.0 * rounding, (i, rho[i], ref)
    assert np.ptp(rho) > 1e-3  # the airframes differ: no sample's radius stands in for another's


def test_flying_spectral_radii_where_the_servos_decay_slowest():
    """Take in the replica error's modes where they are the slowest, and no servo modes without a replica.

    Slow, lightly damped servos: with a replica its error's modes set the loop's radius; without one the
    loop's radius is below the servos' open-loop decay (the feedback damps them).  One airframe each (a batch
    of one); the referee closes the whole loop, as above.
    """
    act = ActuatorModel(np.array([5.0, 5.0]), np.array([0.05, 0.05]), actuator_delay=0.04)
    _, K = _design(act)
    ref, rounding = _radius_and_rounding(flying_loop(TINY, act, act, TS, C_T, K, np.zeros((2, 2))).closed)
    servos = spectral_radius(sampled_plant(TINY, act, TS)[1][2:, 2:])  # servo and delay rows: the replica's error
    assert ref == pytest.approx(servos, abs=1e-12)
    assert abs(flying_spectral_radii(TINY.A[None], TINY.B[None], act, TS, C_T, K, True)[0] - ref) <= 2.0 * rounding
    act = ActuatorModel(np.array([8.0, 8.0]), np.array([0.01, 0.01]))
    K = np.array([[0.41, -0.05, 0.68, -0.11], [0.14, 0.21, 0.07, 0.69]])  # found by a search: damps the servos
    ref, rounding = _radius_and_rounding(flying_loop(TINY, act, None, TS, C_T, K, np.zeros((2, 2))).closed)
    assert ref < spectral_radius(sampled_plant(TINY, act, TS)[1][2:, 2:]) - 5e-4
    assert abs(flying_spectral_radii(TINY.A[None], TINY.B[None], act, TS, C_T, K, False)[0] - ref) <= 2.0 * rounding


def test_flying_spectral_radii_refuse_a_wrong_gain_shape():
    act = _act("whole")
    _, K = _design(act)
    with pytest.raises(ValueError, match=r"K must have shape \(2, 4\) for this actuator model, got \(2, 12\)"):
        flying_spectral_radii(TINY.A[None], TINY.B[None], act, TS, C_T, K, False)
    with pytest.raises(ValueError, match=r"K must have shape \(2, 12\)"):
        flying_spectral_radii(TINY.A[None], TINY.B[None], act, TS, C_T, K[:, :4], True)


# ---------------------------------------------------------------- FIR closed loop on the design model


def test_fir_closed_loop_without_taps_is_eq5():
    act = _act("whole")
    sys, K = _design(act)
    cl, ref = fir_closed_loop(sys, K, L_FF, (0,)), closed_loop(sys, K, L_FF)
    for name in ("A", "B", "C", "D"):
        np.testing.assert_array_equal(getattr(cl, name), getattr(ref, name))


def test_fir_closed_loop_output_is_the_controlled_output():
    """``z = C x_a + D1 r + D2 u`` with ``u = K x_a + sum_j L_j r_{k-lag_j}``, simulated by hand."""
    act = _act("fraction")
    sys = design_system(TINY, act, TS, ("x1", "x2"), np.ones(2), np.ones(2), np.array([0.7, 0.2]))
    K = _dlqr(sys)
    lags = (0, 2, 3)
    L = np.random.default_rng(8).normal(size=(2, 6))
    cl = fir_closed_loop(sys, K, L, lags)
    assert cl.A.shape == (sys.A_a.shape[0] + 6,) * 2
    rng = np.random.default_rng(9)
    R = rng.normal(size=(30, 2))
    x, w = np.zeros(sys.A_a.shape[0]), np.zeros(cl.A.shape[0])

    def r_at(k):
        return R[k] if k >= 0 else np.zeros(2)

    for k in range(30):
        u = K @ x + sum(L[:, 2 * j : 2 * j + 2] @ r_at(k - lag) for j, lag in enumerate(lags))
        z = sys.C @ x + sys.D1 @ R[k] + sys.D2 @ u
        np.testing.assert_allclose(cl.C @ w + cl.D @ R[k], z, rtol=1e-10, atol=1e-12)
        x = sys.A_a @ x + sys.B1 @ R[k] + sys.B2 @ u
        w = cl.A @ w + cl.B @ R[k]
        np.testing.assert_allclose(w[: x.size], x, rtol=1e-10, atol=1e-12)


# ---------------------------------------------------------------- spectral radius, H-inf norm


def test_spectral_radius():
    assert spectral_radius(np.zeros((0, 0))) == 0.0
    assert spectral_radius(np.diag([0.5, -0.9])) == pytest.approx(0.9)
    assert spectral_radius(np.array([[0.0, -0.8], [0.8, 0.0]])) == pytest.approx(0.8)  # a complex pair
    assert isinstance(spectral_radius(np.eye(2)), float)


@pytest.mark.parametrize("a", [0.5, -0.5, 0.9, -0.95, 0.0])
def test_hinf_norm_of_a_first_order_discrete_system(a):
    """``G(z) = 2 / (z - a)``: ``||G|| = 2 / (1 - |a|)``, at w = 0 for a > 0 and at Nyquist for a < 0."""
    cl = ClosedLoop(np.array([[a]]), np.array([[1.0]]), np.array([[2.0]]), np.zeros((1, 1)))
    norm, w = sampled_hinf_norm(cl, 0.01)
    assert norm == pytest.approx(2.0 / (1.0 - abs(a)), rel=1e-7)
    if a > 0:
        assert w == pytest.approx(0.0, abs=1e-6)
    elif a < 0:
        assert w == pytest.approx(math.pi / 0.01, rel=1e-5)


def test_hinf_norm_with_feedthrough():
    """``G(z) = 0.5 + 1 / (z - 0.5)``: peak 2.5 at w = 0."""
    cl = ClosedLoop(np.array([[0.5]]), np.array([[1.0]]), np.array([[1.0]]), np.array([[0.5]]))
    norm, w = sampled_hinf_norm(cl, 0.1)
    assert norm == pytest.approx(2.5, rel=1e-7) and w == pytest.approx(0.0, abs=1e-6)


def test_hinf_norm_of_a_mimo_feedthrough_peaks_where_it_does():
    """``G = diag(1.05 + 0.075 / (z - 0.5), 1)``: 1.2 at w = 0; at Nyquist ``G(-1) = I`` (Frobenius norm 1.41)."""
    cl = ClosedLoop(np.array([[0.5]]), np.array([[0.075, 0.0]]), np.array([[1.0], [0.0]]), np.diag([1.05, 1.0]))
    norm, w = sampled_hinf_norm(cl, 0.01)
    assert norm == pytest.approx(1.2, rel=1e-7) and w == pytest.approx(0.0, abs=1e-6)


def _discrete_sigma(cl, w, Ts):
    """``sigma_max(C (z - A)^-1 B + D)`` at ``z = e^{j w Ts}``, all w at once."""
    z = np.exp(1j * np.asarray(w, dtype=float) * Ts)
    G = cl.C @ np.linalg.solve(z[:, None, None] * np.eye(cl.A.shape[0]) - cl.A, cl.B) + cl.D
    return np.linalg.norm(G, 2, axis=(1, 2))


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_hinf_norm_against_a_dense_sweep_of_the_unit_circle(seed):
    rng = np.random.default_rng(seed)
    N, Ts = 5, 0.01
    A = rng.normal(size=(N, N))
    A *= 0.97 / spectral_radius(A)
    cl = ClosedLoop(A, rng.normal(size=(N, 2)), rng.normal(size=(3, N)), rng.normal(size=(3, 2)) * 0.1)
    norm, w_peak = sampled_hinf_norm(cl, Ts)
    w = np.linspace(0.0, math.pi / Ts, 20001)
    sweep = _discrete_sigma(cl, w, Ts)
    assert sweep.max() <= norm * (1 + 1e-7)  # the sweep is a lower bound
    assert norm <= sweep.max() * (1 + 1e-3)
    assert 0.0 <= w_peak <= math.pi / Ts * (1 + 1e-9)
    assert _discrete_sigma(cl, [w_peak], Ts)[0] == pytest.approx(norm, rel=1e-6)  # the peak is where it says


def test_hinf_norm_of_a_zoh_tends_to_the_continuous_one():
    """The ZOH of a resonant servo (zeta 0.1) at 1 kHz: the norm and its frequency of the continuous one."""
    wn, z = 30.0, 0.1
    A, B = np.array([[0.0, 1.0], [-wn * wn, -2 * z * wn]]), np.array([[0.0], [wn * wn]])
    C, D = np.array([[1.0, 0.0]]), np.zeros((1, 1))
    cont, w_cont = hinf_norm(ClosedLoop(A, B, C, D))
    assert cont == pytest.approx(1.0 / (2 * z * math.sqrt(1 - z * z)), rel=1e-7)
    Ts = 1e-3
    Phi, Gamma = _zoh(A, B, Ts)
    disc, w_disc = sampled_hinf_norm(ClosedLoop(Phi, Gamma, C, D), Ts)
    assert disc == pytest.approx(cont, rel=1e-3) and w_disc == pytest.approx(w_cont, rel=1e-3)


@pytest.mark.parametrize("a", [1.0, -1.0, 1.01])
def test_hinf_norm_of_an_unstable_system_is_infinite(a):
    cl = ClosedLoop(np.array([[a, 0.0], [0.0, 0.2]]), np.ones((2, 1)), np.ones((1, 2)), np.zeros((1, 1)))
    norm, w = sampled_hinf_norm(cl, 0.01)
    assert norm == math.inf and math.isnan(w)


# ---------------------------------------------------------------- step set


def _simulate(act, K, L, steps, c, sub):
    """Plant (exact pieces, delay line, servos) + a controller written out here, from trim, for step target c.

    The controller's actuator states are read from the Plant itself (servo states) and its own past commands:
    what the replica holds when the model is right.  Returns the commands (steps, m), the servo positions and
    rates at every ``Ts / sub`` (steps * sub, k) and the tracking errors (steps, p).
    """
    n, m = 2, 2
    nb = discretise(*act.plant(TINY.A, TINY.B), TS, act.delay).nb
    plant = Plant(TINY, TS / sub, actuator=act)
    refm = ReferenceModel(OMEGA, TS)
    past = [np.zeros(m)] * nb
    xi = np.zeros(2)
    U, Y, Yd, E = [], [], [], []
    for _ in range(steps):
        r = refm.r
        refm.step(c)
        x = plant.x.copy()
        u = K @ np.concatenate([x, plant.xs[n:], *past, xi]) + L @ r
        xi = xi + TS * (r - C_T @ x)
        E.append(r - C_T @ x)
        U.append(u)
        past = [u, *past][:nb]
        plant.set_command(u)
        for _ in range(sub):
            Y.append(plant.xs[n::2].copy())
            Yd.append(plant.xs[n + 1 :: 2].copy())
            plant.step()
    return np.array(U), np.array(Y), np.array(Yd), np.array(E)


def _worst(sims, index, Rm12, scale):
    """Exact ``max_{c^T R c <= 1} |.|`` per channel from the unit-step responses (linear in c), (time, channel)."""
    H = np.stack([s[index] for s in sims], axis=2) / scale  # (time, channel, step channel)
    return np.linalg.norm(H @ Rm12, axis=2)


def _step_set_case(case):
    """The loop, its step set, and the Plant simulations of a 0.1 step on each channel, Ts / 10 apart.

    Computed by each test itself, never cached across tests: mutmut maps each mutated function to the tests
    that call it, and a cached result would hide a mutant from every test but the first.
    """
    act, K, loop = _loop(case)
    ss = step_set(loop, R_SET, OMEGA, C_T)
    sims = [_simulate(act, K, L_FF, round(ss.horizon / TS), 0.1 * np.eye(2)[j], 10) for j in range(2)]
    return act, K, loop, ss, sims


RM12 = np.linalg.inv(np.linalg.cholesky(R_SET).T)


def _check_command(act, K, ss, sims):
    """The worst command over c^T R c <= 1 is that of the Plant + controller simulation, and found where it is."""
    assert isinstance(ss, SampledStepSet) and ss.command.shape == (2,) and ss.t_peak.shape == (2,)
    worst = _worst(sims, 0, RM12, 0.1)
    assert np.all(ss.t_peak < ss.horizon)  # the peaks are inside the horizon: the tail does not count
    np.testing.assert_allclose(ss.command, worst.max(axis=0), rtol=1e-9)
    np.testing.assert_allclose(ss.t_peak, worst.argmax(axis=0) * TS, atol=1e-12)
    # brute force over the boundary of the ellipse: never above, and as close as the grid allows
    theta = np.linspace(0.0, 2 * math.pi, 721)
    cs = RM12 @ np.stack([np.cos(theta), np.sin(theta)])  # (2, 721), c^T R c = 1
    H = np.stack([s[0] for s in sims], axis=2) / 0.1
    brute = np.abs(H @ cs).max(axis=(0, 2))
    assert np.all(brute <= ss.command * (1 + 1e-9)) and np.all(brute >= ss.command * (1 - 1e-4))
    # the worst target of channel 0, flown: its command reaches the bound
    k0 = round(ss.t_peak[0] / TS)
    h = H[k0, 0] @ RM12
    c_star = RM12 @ h / np.linalg.norm(h)
    assert c_star @ R_SET @ c_star == pytest.approx(1.0)
    U, *_ = _simulate(act, K, L_FF, k0 + 1, 0.1 * c_star, 10)
    assert np.abs(U[:, 0]).max() / 0.1 == pytest.approx(ss.command[0], rel=1e-9)


def _check_servo(act, ss, sims):
    """The servo output and rate bounds are above the densely simulated worst case, by at most the chord term."""
    assert ss.servo.shape == (2,) and ss.servo_rate.shape == (2,)
    y = _worst(sims, 1, RM12, 0.1).max(axis=0)  # over Ts/10 points, servo channels only
    yd = _worst(sims, 2, RM12, 0.1).max(axis=0)
    ch = act.servo_channels
    delta = TS / SUB_STEPS
    for j, i in enumerate(ch):
        wn = act.omega[i]
        # |y''| <= wn^2 (|u_in| + |y|) + 2 zeta wn |y'|: a crude bound of the chord term's size
        chord = delta**2 / 8 * (wn * wn * 2 * ss.command[i] + 2 * act.damping[i] * wn * ss.servo_rate[i])
        assert y[j] <= ss.servo[i] <= y[j] + chord + 1e-3 * y[j]
        assert yd[j] <= ss.servo_rate[i] <= yd[j] + 2e-3 * yd[j]
        assert ss.servo[i] >= ss.command[i] * 0.999  # a servo follows the command
    for i in np.setdiff1d(np.arange(2), ch):  # no servo: the command itself reaches the rotor
        assert ss.servo[i] == ss.command[i] and ss.servo_rate[i] == 0.0
    np.testing.assert_array_equal(ss.bound, np.maximum(ss.command, ss.servo))


def _check_tracking(act, K, ss, sims):
    """ISE: the simulated sum to the horizon, plus a rigorous tail; peak error: the simulated one."""
    steps = round(ss.horizon / TS)
    for j in range(2):
        e = sims[j][3][:, j] / 0.1
        np.testing.assert_allclose(ss.peak_error[j], np.abs(e).max(), rtol=1e-9)
        # three horizons: what is left after them is below 1e-6 of the ISE here
        e_long = _simulate(act, K, L_FF, 3 * steps, 0.1 * np.eye(2)[j], 1)[3][:, j] / 0.1
        np.testing.assert_allclose(e_long[:steps], e, rtol=1e-9, atol=1e-12)
        simulated = TS * (e_long**2).sum()
        assert simulated <= ss.ise[j] <= simulated * 1.05


@pytest.mark.parametrize("case", list(CASES))
def test_step_set_is_the_worst_case_of_the_simulated_loop(case):
    """Command (exact at the samples), servo output and rate (between samples too), tracking error."""
    act, K, _, ss, sims = _step_set_case(case)
    _check_command(act, K, ss, sims)
    _check_servo(act, ss, sims)
    _check_tracking(act, K, ss, sims)


def test_step_set_tail_bounds_past_a_short_horizon():
    """Stopped at 1 s, before the peaks and the settling: every bound still holds for all time, and is larger."""
    act, K, loop = _loop("fraction")
    full = step_set(loop, R_SET, OMEGA, C_T)
    short = step_set(loop, R_SET, OMEGA, C_T, max_horizon=0.5)
    assert short.horizon == 1.0  # one block: the horizon grows in whole seconds
    assert np.all(short.command >= full.command * (1 - 1e-12))
    assert np.any(short.command > full.command * 1.01)  # the tail bound, not a sample, gives it
    assert np.all(short.servo >= full.servo * (1 - 1e-12)) and np.all(short.servo_rate >= full.servo_rate * (1 - 1e-12))
    assert np.all(short.ise >= full.ise * (1 - 1e-9))
    assert np.all(short.command < 10 * full.command) and np.all(short.ise < 50 * full.ise)  # and not absurd
    # a horizon just below the full one stops there, with the tail above some peak
    h = full.horizon - 1.0
    assert h >= 1.0
    shorter = step_set(loop, R_SET, OMEGA, C_T, max_horizon=h)
    assert shorter.horizon == h and np.any(shorter.command > full.command)
    # the ISE to a short horizon plus its tail is still above the whole simulated ISE
    for j in range(2):
        e = _simulate(act, K, L_FF, round(3 * full.horizon / TS), 0.1 * np.eye(2)[j], 1)[3][:, j] / 0.1
        assert TS * (e**2).sum() <= short.ise[j]


def test_step_set_horizon_grows_in_whole_seconds_until_the_tail_is_below_the_peaks():
    _, _, loop = _loop("whole")
    ss = step_set(loop, R_SET, OMEGA, C_T)
    assert ss.horizon == round(ss.horizon) and ss.horizon >= 1.0
    assert step_set(loop, R_SET, OMEGA, C_T, max_horizon=ss.horizon + 5.0).horizon == ss.horizon


def test_step_set_of_a_slow_rate():
    """At 5 Hz a block is 5 samples; the command is still the simulated one."""
    act = ActuatorModel(np.array([0.0, 0.0]), np.ones(2), actuator_delay=0.0)
    Ts = 0.2
    sys = design_system(TINY, act, Ts, ("x1", "x2"), np.ones(2), np.ones(2), np.zeros(2))
    K = _dlqr(sys, q_int=5.0)
    loop = flying_loop(TINY, act, None, Ts, C_T, K, L_FF)
    omega = np.array([1.0, 1.5])
    ss = step_set(loop, R_SET, omega, C_T)
    assert ss.horizon == round(ss.horizon)
    steps = round(ss.horizon / Ts)
    H = np.zeros((steps, 2, 2))
    for j in range(2):
        Phi_r = ReferenceModel(omega, Ts)
        w = np.zeros(loop.A.shape[0])
        for k in range(steps):
            r = Phi_r.r
            Phi_r.step(np.eye(2)[j])
            H[k, :, j] = loop.C @ w + loop.L @ r
            w = loop.closed @ w + (loop.Br + loop.B @ loop.L) @ r
    worst = np.linalg.norm(H @ RM12, axis=2)
    inside = ss.t_peak < ss.horizon
    assert np.all(worst.max(axis=0) <= ss.command * (1 + 1e-9))
    np.testing.assert_allclose(worst.max(axis=0)[inside], ss.command[inside], rtol=1e-9)
    np.testing.assert_allclose(ss.servo, ss.command)  # no servo
    assert np.all(ss.servo_rate == 0.0)


def _dense_servo(act, i, U, sub):
    """Servo i's position and rate at ``Ts / sub`` spacing for held commands U (no delay), by exact exponentials."""
    wn, z = act.omega[i], act.damping[i]
    M = np.zeros((3, 3))
    M[:2] = [[0.0, 1.0, 0.0], [-wn * wn, -2 * z * wn, wn * wn]]
    maps = np.stack([expm(M * TS * j / sub) for j in range(sub)])  # [s; u] at t_k + j h from [s_k; u_k]
    E = expm(M * TS)
    s, out = np.zeros(2), []
    for u in U:
        out.append(maps[:, :2] @ np.concatenate([s, [u]]))
        s = (E @ np.concatenate([s, [u]]))[:2]
    return np.concatenate(out)  # (steps * sub, 2)


def test_step_set_ringing_servo_bound_needs_its_chord_term():
    """A lightly damped fast servo (150 rad/s, zeta 0.05) peaks between the sub-grid points.

    The densely simulated worst position and rate lie above every sub-grid value, so only the chord terms
    (``delta^2 / 8`` times the sup of the second and third derivatives) make the bounds hold.
    """
    act = ActuatorModel(np.array([150.0, 0.0]), np.array([0.05, 1.0]))
    _sys, K = _design(act)
    loop = flying_loop(TINY, act, act, TS, C_T, K, L_FF)
    ss = step_set(loop, R_SET, OMEGA, C_T, max_horizon=1.0)
    assert ss.horizon == 1.0
    sub = 320
    dense = [_dense_servo(act, 0, _simulate(act, K, L_FF, 50, 0.1 * np.eye(2)[j], 1)[0][:, 0], sub) for j in range(2)]
    H = np.stack(dense, axis=2) / 0.1  # (time, [y, y'], step channel)
    worst = np.linalg.norm(H @ RM12, axis=2)
    grid = worst[:: sub // SUB_STEPS].max(axis=0)
    y, yd = worst.max(axis=0)
    assert grid[0] < y <= ss.servo[0] <= y * 1.01
    assert grid[1] < yd <= ss.servo_rate[0] <= yd * 1.5


def test_step_set_at_1_hz_grows_one_sample_at_a_time():
    """At the slowest control rate (1 Hz) a block is one sample: any whole-second horizon can be the last."""
    act, Ts, omega = ActuatorModel.ideal(2), 1.0, np.array([0.3, 0.5])
    sys = design_system(TINY, act, Ts, ("x1", "x2"), np.ones(2), np.ones(2), np.zeros(2))
    loop = flying_loop(TINY, act, None, Ts, C_T, _dlqr(sys, q_int=30.0), L_FF)
    ss = step_set(loop, R_SET, omega, C_T)
    assert ss.horizon > 5.0
    assert step_set(loop, R_SET, omega, C_T, max_horizon=ss.horizon - 1.0).horizon == ss.horizon - 1.0


def test_step_set_of_an_unused_input():
    """An input the controller never moves: zero command, servo output and rate, its peak time 0."""
    act = _act("fraction")
    sys = design_system(Tiny(TINY.A, TINY.B[:, :1] @ np.ones((1, 2))), act, TS, ("x1",), [1.0], [1.0], [0.0, 0.0])
    K = np.zeros((2, sys.A_a.shape[0]))
    K[:1] = _dlqr(replace(sys, B2=sys.B2[:, :1], D2=sys.D2[:, :1]), q_int=10.0)
    L = np.array([[0.5], [0.0]])
    C_t = np.array([[1.0, 0.0]])
    loop = flying_loop(Tiny(TINY.A, TINY.B[:, :1] @ np.ones((1, 2))), act, act, TS, C_t, K, L)
    assert spectral_radius(loop.closed) < 1.0
    ss = step_set(loop, np.eye(1), OMEGA[:1], C_t)
    assert ss.command[0] > 0.1 and ss.t_peak[0] > 0.0
    assert ss.horizon < 60.0  # the zero command, its tail bound zero, never holds the horizon up (600 s)
    assert ss.command[1] == 0.0 and ss.t_peak[1] == 0.0  # never larger than at k = 0
    assert ss.servo[1] < 1e-8 and ss.servo_rate[1] < 1e-6  # the bounds' own tail margin only
