"""The certificates of the loop that flies (:mod:`heli_lmi_ros.certify.flying`), without any SDP.

The gains are discrete LQR ones (scipy's DARE) on the default sampled design model (servos, 40 ms, 100 Hz),
so every test is fast.  The referees are independent of :mod:`heli_lmi_ros.certify.margins`: the spectral radius of
the loop closed with a gain or a phase on one channel, python-control's ``disk_margins``, brentq on the
spectral radius against the extra delay, python-control's frequency response, and hand-made certificates.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace

import numpy as np
import pytest
from scipy.linalg import cholesky, solve_discrete_are
from scipy.optimize import brentq

from heli_lmi_ros.certify.flying import FlyingSpec, MarginRequirements, certificates, checks, margin_estimates, margins
from heli_lmi_ros.certify.sampled import flying_loop, step_set
from heli_lmi_ros.model.actuators import ActuatorModel
from heli_lmi_ros.pipeline import build_design
from heli_lmi_ros.settings import validate

#: Integral weights of the LQR gains: 3 (the search's start: stable over the whole delay range searched),
#: 30 (destabilised by about 48 ms of extra delay) and 100 (a gain margin below 6 dB).
Q_LOW, Q_HIGH, Q_AGGRESSIVE = 3.0, 30.0, 100.0


@pytest.fixture(scope="module")
def design():
    """The default design problem (a model and its sampled design system; nothing is solved)."""
    return build_design(validate({}))


def _lqr(design, q: float) -> np.ndarray:
    """Discrete LQR gain on the sampled design model at integral weight q.

    Stage 1's cost: R-weighted tracked states, q-weighted integrators, the design's control weights.
    """
    sys = design.system
    Rh = cholesky(design.R, lower=False)
    Cz = np.vstack([Rh @ np.hstack([sys.C_t, np.zeros((sys.p, sys.p))]), q * np.hstack([np.zeros_like(sys.C_t), Rh])])
    Ru = sys.Ts * np.diag(np.square(design.tracking.control_weight))
    P = solve_discrete_are(sys.A_a, sys.B2, sys.Ts * Cz.T @ Cz, Ru)
    return -np.linalg.solve(Ru + sys.B2.T @ P @ sys.B2, sys.B2.T @ P @ sys.A_a)


def _C_t(design) -> np.ndarray:
    return design.system.C_t[:, : design.model.A.shape[0]]


def _radius(M: np.ndarray) -> float:
    return float(np.abs(np.linalg.eigvals(M)).max())


def _perturbed(loop, i: int, f: complex) -> float:
    """Spectral radius of the loop with the factor f on actuator input i (the others nominal)."""
    E = np.ones(loop.B.shape[1], dtype=complex)
    E[i] = f
    return _radius(loop.A + loop.B @ (E[:, None] * loop.C))


def test_margin_requirements_are_the_mil_f_9490d_defaults_and_the_settings():
    req = MarginRequirements()
    assert (req.gain_db, req.phase_deg, req.disk_gain_db, req.delay) == (6.0, 45.0, 6.0, 0.02)
    p = validate({})
    assert (p["margin_gain_db"], p["margin_phase_deg"], p["margin_disk_gain_db"], p["margin_delay"]) == (
        req.gain_db,
        req.phase_deg,
        req.disk_gain_db,
        req.delay,
    )


def test_loop_adds_the_extra_delay_to_the_true_plant_only(design):
    """The extra delay lengthens the true delay line; the controller's replica keeps the modelled delay."""
    spec, C_t, K = design.loop, _C_t(design), _lqr(design, Q_LOW)
    m, p = K.shape[0], C_t.shape[0]
    L = np.arange(2 * m * p, dtype=float).reshape(m, 2 * p) / 10.0
    truth = replace(spec.actuator, actuator_delay=spec.actuator.actuator_delay + 0.013)
    ref = flying_loop(spec.model, truth, spec.actuator, spec.Ts, C_t, K, L, (0, 3))
    got = spec.loop(K, L, C_t, 0.013, (0, 3))
    for name in ("A", "B", "C", "Br", "L"):
        np.testing.assert_array_equal(getattr(got, name), getattr(ref, name))
    assert got.frac == pytest.approx(0.003, abs=1e-12)  # 53 ms: five whole periods and 3 ms
    nominal = spec.loop(K, L[:, :p], C_t)
    # two buffer slots less (the sixth period and its 3 ms), no reference history
    assert nominal.frac == 0.0 and nominal.A.shape[0] == got.A.shape[0] - 2 * m - 3 * p


def test_loop_without_replica_takes_k_on_x_and_xi():
    """``replica=False`` (a design of the ideal loop): K acts on ``[x; xi]`` only, whatever the true servos."""
    from heli_lmi_ros.model.hover import load_model

    model = load_model()
    act = ActuatorModel(np.full(4, 36.0), np.full(4, 0.5), actuator_delay=0.02)
    spec = FlyingSpec(model, act, 0.01, MarginRequirements(), replica=False)
    n, m = model.B.shape
    C_t = np.eye(n)[:2]
    K = np.full((m, n + 2), 0.01)
    ref = flying_loop(model, act, None, 0.01, C_t, K, np.ones((m, 2)))
    got = spec.loop(K, np.ones((m, 2)), C_t)
    np.testing.assert_array_equal(got.A, ref.A)
    np.testing.assert_array_equal(got.C, ref.C)
    with pytest.raises(ValueError, match="K must have shape"):
        replace(spec, replica=True).loop(K, np.ones((m, 2)), C_t)


def test_feedback_is_the_loop_without_reference(design):
    spec, C_t, K = design.loop, _C_t(design), _lqr(design, Q_LOW)
    m, p = K.shape[0], C_t.shape[0]
    fb = spec.feedback(K, C_t, 0.025)
    ref = spec.loop(K, np.zeros((m, p)), C_t, 0.025)
    for name in ("A", "B", "C", "Br"):
        np.testing.assert_array_equal(getattr(fb, name), getattr(ref, name))
    assert fb.L.shape == (m, p) and not fb.L.any()


def test_loop_at_a_time_margins_are_where_one_channel_destabilises(design):
    """Each margin is where a gain or a phase on that input alone destabilises the loop.

    A gain margin: the spectral radius crosses 1 there; a phase margin: a pole on the unit circle there, none
    below it.
    """
    spec, C_t, K = design.loop, _C_t(design), _lqr(design, Q_LOW)
    res = margins(spec, K, C_t)
    assert list(res["loop_at_a_time"]) == ["lon", "lat", "col", "ped"]
    assert res["break_point"] == "actuator inputs"
    loop = spec.feedback(K, C_t)
    for i, r in enumerate(res["loop_at_a_time"].values()):
        for key, inner, outer in (
            ("gain_margin_up_db", 1 - 1e-6, 1 + 1e-6),
            ("gain_margin_down_db", 1 + 1e-6, 1 - 1e-6),
        ):
            if math.isinf(r[key]):  # stable down to k = 0: checked at small gains
                assert r[key] < 0 and _perturbed(loop, i, 1e-3) < 1.0
                continue
            k = 10 ** (r[key] / 20)
            assert _perturbed(loop, i, k * inner) < 1.0 <= _perturbed(loop, i, k * outer), (i, key)
        phi = math.radians(r["phase_margin_deg"])
        assert max(_perturbed(loop, i, np.exp(s * 1j * 0.999 * phi)) for s in (1, -1)) < 1.0
        # brentq places the crossover to rounding: the pole is on the circle to far better than 1e-8
        assert min(abs(_perturbed(loop, i, np.exp(s * 1j * phi)) - 1.0) for s in (1, -1)) < 1e-8


def test_disk_margin_is_python_controls(design):
    """python-control's disk_margins (SLICOT's mu upper bound) on the return ratio at the actuator inputs."""
    control = pytest.importorskip("control", minversion="0.10.2", reason="python-control >= 0.10.2 is the referee")
    pytest.importorskip("slycot", reason="python-control needs slycot (AB13MD) for MIMO disk margins")
    spec, C_t, K = design.loop, _C_t(design), _lqr(design, Q_LOW)
    dm = margins(spec, K, C_t)["disk"]
    loop = spec.feedback(K, C_t)
    top = math.pi / spec.Ts * (1 - 1e-9)
    w = np.unique(np.r_[np.logspace(-2, math.log10(top), 150), dm["omega_rad_s"]])
    ref, ref_gm, _ = control.disk_margins(control.ss(loop.A, loop.B, -loop.C, 0 * np.eye(4), spec.Ts), w)
    assert dm["alpha"] == pytest.approx(ref, rel=1e-5)
    assert dm["gain_margin_db"] == pytest.approx(ref_gm, rel=1e-5)


def test_delay_margin_is_the_first_destabilising_extra_delay(design):
    """brentq on the spectral radius against the extra delay: the margin lies within 0.1 ms above it."""
    spec, C_t, K = design.loop, _C_t(design), _lqr(design, Q_HIGH)
    res = margins(spec, K, C_t)

    def excess(d: float) -> float:
        return _radius(spec.feedback(K, C_t, d).closed) - 1.0

    d_ref = brentq(excess, 0.0, 0.1, xtol=1e-9)
    assert not res["extra_delay_is_lower_bound"]
    assert d_ref <= res["extra_delay_s"] <= d_ref + 1e-4


def test_delay_margin_beyond_the_search_is_a_lower_bound(design):
    """Stable with 0.1 s of extra delay (the end of the search): 0.1 s is reported as a lower bound."""
    spec, C_t, K = design.loop, _C_t(design), _lqr(design, Q_LOW)
    res = margins(spec, K, C_t)
    assert _radius(spec.feedback(K, C_t, 0.1).closed) < 1.0
    assert res["extra_delay_s"] == 0.1 and res["extra_delay_is_lower_bound"] is True


def _estimates_referee(spec, K, C_t) -> dict[str, float]:
    """The documented grid estimates from python-control's response (600 log-spaced points, 0.01 rad/s to Nyquist).

    Channel i's loop with the others closed as the Schur complement ``L_ii - L_ir (I + L_rr)^-1 L_ri``.
    """
    control = pytest.importorskip("control", minversion="0.10.2", reason="python-control is the referee")
    loop = spec.feedback(K, C_t)
    m = loop.B.shape[1]
    w = np.geomspace(1e-2, math.pi / spec.Ts, 600)
    G = control.ss(loop.A, loop.B, -loop.C, np.zeros((m, m)), spec.Ts)
    Lw = np.moveaxis(np.asarray(control.frequency_response(G, w).complex), -1, 0)  # (nw, m, m)
    pm, up, down = math.inf, math.inf, -math.inf
    for i in range(m):
        r = [j for j in range(m) if j != i]
        X = np.linalg.solve(np.eye(m - 1) + Lw[:, r][:, :, r], Lw[:, r, i][:, :, None])[:, :, 0]
        li = Lw[:, i, i] - np.einsum("nj,nj->n", Lw[:, i, r], X)
        mag = np.abs(li) - 1.0
        for j in range(w.size - 1):
            if mag[j] * mag[j + 1] < 0.0:  # the grid point before a gain crossover
                pm = min(pm, 180.0 - math.degrees(abs(np.angle(li[j]))))
            if li.imag[j] * li.imag[j + 1] < 0.0 and li.real[j] < 0.0:  # before a phase crossover
                k = -1.0 / li.real[j]
                up, down = (min(up, k), down) if k > 1.0 else (up, max(down, k))
    S = np.linalg.inv(np.eye(m) + Lw)
    alpha = 1.0 / max(np.linalg.svd(Sk - 0.5 * np.eye(m), compute_uv=False)[0] for Sk in S)
    return {
        "gain_up_db": 20 * math.log10(up),
        "gain_down_db": 20 * math.log10(down),
        "phase_deg": pm,
        "disk_gain_db": 20 * math.log10((2 + alpha) / (2 - alpha)),
    }


@pytest.mark.parametrize("q", [Q_LOW, Q_HIGH, Q_AGGRESSIVE])
def test_margin_estimates_are_the_grid_margins(design, q):
    """The estimates are the documented grid computation, and close below the certificates they estimate."""
    spec, C_t, K = design.loop, _C_t(design), _lqr(design, q)
    est = margin_estimates(spec, K, C_t)
    ref = _estimates_referee(spec, K, C_t)
    for key, v in ref.items():
        assert est[key] == pytest.approx(v, rel=1e-9, abs=1e-9), key
    assert est["rho_at_delay"] == _radius(spec.feedback(K, C_t, spec.requirements.delay).closed)
    cert = margins(spec, K, C_t)
    lat = cert["loop_at_a_time"].values()
    assert (min(v["gain_margin_up_db"] for v in lat) < 6.0) == (q == Q_AGGRESSIVE)
    # the unstructured bound is below the mu one; the grid's 1.7 % steps in w move the rest by < 1 dB, 2 deg
    assert est["disk_gain_db"] <= cert["disk"]["gain_margin_db"]
    assert est["gain_up_db"] == pytest.approx(min(v["gain_margin_up_db"] for v in lat), abs=1.0)
    assert est["gain_down_db"] == pytest.approx(max(v["gain_margin_down_db"] for v in lat), abs=1.0)
    assert est["phase_deg"] == pytest.approx(min(v["phase_margin_deg"] for v in lat), abs=2.0)


def test_margin_estimates_of_no_feedback_are_infinite(design):
    """K = 0: the return ratio is 0, S = I, so no crossover and alpha = 2 exactly (an infinite disk margin)."""
    spec, C_t = design.loop, _C_t(design)
    K = np.zeros((4, design.system.A_a.shape[0]))
    est = margin_estimates(spec, K, C_t)
    assert (est["gain_up_db"], est["gain_down_db"], est["phase_deg"], est["disk_gain_db"]) == (
        math.inf,
        -math.inf,
        math.inf,
        math.inf,
    )
    assert est["rho_at_delay"] == _radius(spec.feedback(K, C_t, 0.02).closed) >= 1.0  # the integrators


def test_certificates_of_a_stable_loop(design):
    """Every field from its own source: the loop's eigenvalues, the step set, the margins, the actuators."""
    spec, C_t, K = design.loop, _C_t(design), _lqr(design, Q_LOW)
    m, p = K.shape[0], C_t.shape[0]
    L = np.hstack([np.full((m, p), 0.02), np.full((m, p), -0.01)])
    c = certificates(spec, K, L, C_t, design.R, design.omega, lags=(0, 5))
    loop = spec.loop(K, L, C_t, lags=(0, 5))
    rho = _radius(loop.closed)
    ss = step_set(loop, design.R, design.omega, C_t)
    assert c["control_rate_hz"] == 100.0 and c["delay_s"] == 0.04
    assert c["actuators"] == spec.actuator.describe()
    assert c["spectral_radius"] == rho and c["stable"] is True
    assert c["decay_rate"] == pytest.approx(-math.log(rho) * 100.0, rel=1e-12)
    for key, v in (
        ("step_set_command", ss.command),
        ("step_set_servo", ss.servo),
        ("step_set_servo_rate", ss.servo_rate),
        ("step_set_bound", ss.bound),
        ("step_set_t_peak", ss.t_peak),
        ("tracking_ise", ss.ise),
        ("tracking_peak_error", ss.peak_error),
    ):
        assert c[key] == v.tolist(), key
    assert c["step_set_horizon_s"] == ss.horizon
    assert c["margins"] == margins(spec, K, C_t)


@pytest.mark.parametrize("gain", [0.0, -1.0])
def test_certificates_of_an_unstable_loop_stop_at_the_radius(design, gain):
    """No feedback (the integrators: radius 1) or the LQR gain with the wrong sign (a radius above 1)."""
    spec, C_t = design.loop, _C_t(design)
    K = gain * _lqr(design, Q_LOW)
    c = certificates(spec, K, np.zeros((4, 4)), C_t, design.R, design.omega)
    rho = _radius(spec.loop(K, np.zeros((4, 4)), C_t).closed)
    assert rho == 1.0 if gain == 0.0 else 1.0 < rho < 2.0
    assert c == {
        "control_rate_hz": 100.0,
        "delay_s": 0.04,
        "actuators": spec.actuator.describe(),
        "spectral_radius": rho,
        "stable": False,
        "decay_rate": 0.0,
    }


@dataclass(frozen=True)
class Integrator:
    """``x_{k+1} = x_k + u_k`` at Ts = 1 s (duck-typed HeliModel: a ZOH of dx/dt = u, no servo, no delay)."""

    A: np.ndarray = field(default_factory=lambda: np.zeros((1, 1)))
    B: np.ndarray = field(default_factory=lambda: np.ones((1, 1)))
    state_names: tuple[str, ...] = ("x",)
    input_names: tuple[str, ...] = ("u",)


def test_certificates_of_a_deadbeat_integrator():
    """u = -x on a sampled integrator (nothing tracked): radius exactly 0, an infinite decay rate.

    The margins of ``L = 1 / (z - 1)`` in closed form: pole 1 - k (GM 2), ``|e^jw - 1| = 1`` at w = pi/3 with
    angle -120 deg (PM 60 deg), ``max |S - 1/2| = max |1/2 - 1/z| = 3/2`` (alpha = 2/3).
    """
    spec = FlyingSpec(Integrator(), ActuatorModel(np.zeros(1), np.ones(1)), 1.0, MarginRequirements(), False)
    c = certificates(spec, np.array([[-1.0]]), np.zeros((1, 0)), np.zeros((0, 1)), np.zeros((0, 0)), np.zeros(0))
    assert c["spectral_radius"] == 0.0 and c["stable"] is True and c["decay_rate"] == math.inf
    lat = c["margins"]["loop_at_a_time"]["u"]
    assert lat["gain_margin_up_db"] == pytest.approx(20 * math.log10(2.0), rel=1e-9)
    assert lat["phase_margin_deg"] == pytest.approx(60.0, rel=1e-9)
    assert lat["crossover_rad_s"] == pytest.approx(math.pi / 3, rel=1e-9)
    assert c["margins"]["disk"]["alpha"] == pytest.approx(2.0 / 3.0, rel=1e-6)


def _certs(rate: list[float], lat: list[tuple[float, float, float]], **kw) -> dict:
    """Hand-made certificates: per channel (gain up dB, gain down dB, phase deg); stable unless told."""
    c = {
        "spectral_radius": 0.99,
        "stable": True,
        "step_set_bound": [0.3, 0.8, 0.5, 0.1],
        "step_set_servo_rate": rate,
        "margins": {
            "loop_at_a_time": {
                name: {"gain_margin_up_db": u, "gain_margin_down_db": d, "phase_margin_deg": ph}
                for name, (u, d, ph) in zip("abcd", lat, strict=True)
            },
            "disk": {"gain_margin_db": 6.5},
            "extra_delay_s": 0.03,
        },
    }
    return {**c, **kw}


def _spec(rate_limit=None) -> FlyingSpec:
    act = ActuatorModel(np.full(4, 36.0), np.full(4, 0.5), rate_limit=rate_limit)
    return FlyingSpec(None, act, 0.01, MarginRequirements(), replica=True)


LAT = [(9.0, -7.0, 50.0), (7.0, -12.0, 46.0), (8.0, -6.5, 60.0), (12.0, -math.inf, 70.0)]


def test_checks_take_the_worst_channel_against_each_requirement():
    out = checks(_spec(), _certs([5.0] * 4, LAT), authority=0.8)
    expect = {
        "flying_stable": (True, 0.99, 1.0),
        "flying_step_set_within_authority": (True, 0.8, 0.8),  # at the limit: within it
        "gain_margin_up": (True, 7.0, 6.0),
        "gain_margin_down": (True, -6.5, -6.0),
        "phase_margin": (True, 46.0, 45.0),
        "disk_gain_margin": (True, 6.5, 6.0),
        "extra_delay_margin": (True, 0.03, 0.02),
    }
    assert out == {k: {"passed": p, "value": v, "limit": lim} for k, (p, v, lim) in expect.items()}
    assert all(type(v["value"]) is float and type(v["limit"]) is float for v in out.values())


def test_checks_fail_just_past_each_limit():
    lat = [(5.99, -7.0, 44.9), (7.0, -5.9, 46.0), (8.0, -6.5, 60.0), (12.0, -math.inf, 70.0)]
    c = _certs([5.0] * 4, lat, step_set_bound=[0.81, 0.1, 0.1, 0.1])
    c["margins"]["disk"]["gain_margin_db"], c["margins"]["extra_delay_s"] = 5.9, 0.019
    out = checks(_spec(), c, authority=0.8)
    assert out["flying_stable"]["passed"]
    assert [k for k, v in out.items() if not v["passed"]] == list(out)[1:]
    c = _certs([5.0] * 4, [(6.0, -6.0, 45.0)] * 4)  # every margin exactly at its requirement
    c["margins"]["disk"]["gain_margin_db"], c["margins"]["extra_delay_s"] = 6.0, 0.02
    assert all(v["passed"] for v in checks(_spec(), c, authority=0.8).values())


def test_checks_of_an_unstable_loop_are_the_radius_alone():
    assert checks(_spec(), {"spectral_radius": 1.0, "stable": False}, 1.0) == {
        "flying_stable": {"passed": False, "value": 1.0, "limit": 1.0}  # a radius of exactly 1 is not stable
    }
    out = checks(_spec(), _certs([5.0] * 4, LAT, spectral_radius=1.0), 1.0)
    assert not out["flying_stable"]["passed"] and len(out) == 7


def test_checks_rate_use_only_on_limited_servos():
    """The servo rate check divides by the limits of the limited servos only (no check without limits)."""
    rate = [50.0, 2.0, 9.0, 1.5]  # channels 0 and 2 unlimited: their rates do not count
    out = checks(_spec([0.0, 2.0, 0.0, 3.0]), _certs(rate, LAT), 0.8)
    assert out["flying_servo_rate_within_limit"] == {"passed": True, "value": 1.0, "limit": 1.0}
    out = checks(_spec([0.0, 2.0, 0.0, 1.0]), _certs(rate, LAT), 0.8)
    assert out["flying_servo_rate_within_limit"] == {"passed": False, "value": 1.5, "limit": 1.0}
    assert "flying_servo_rate_within_limit" not in checks(_spec(), _certs(rate, LAT), 0.8)
    out = checks(_spec([0.0, 0.0, 0.0, 0.5]), _certs(rate, LAT), 0.8)  # a limit below 1 /s is a limit too
    assert out["flying_servo_rate_within_limit"] == {"passed": False, "value": 3.0, "limit": 1.0}
