"""identify's filter-error method: the gust states, the steady-state Kalman predictor and its innovations."""

from __future__ import annotations

import json

import numpy as np
import pytest
import yaml
from scipy.linalg import expm

from heli_lmi_ros.analysis.excitation import default_plan
from heli_lmi_ros.analysis.excitation_flight import fly
from heli_lmi_ros.analysis.identify import (
    DOMINANT,
    FITTED,
    MEASURED,
    PROCESS_NOISE,
    TAIL_RATE,
    FilterError,
    FlightData,
    OutputError,
    attitude_terms,
    discretise,
    identify,
    tail_rotor_ratios,
)
from heli_lmi_ros.cli import main
from heli_lmi_ros.errors import ConfigError
from heli_lmi_ros.model.actuators import ActuatorModel
from heli_lmi_ros.model.hover import INPUT_NAMES, STATE_NAMES, build_matrices, load_model
from heli_lmi_ros.model.turbulence import DrydenTurbulence, low_altitude_scales
from heli_lmi_ros.runtime.disturbances import Air

_S = {n: i for i, n in enumerate(STATE_NAMES)}
_MEAS = [_S[c] for c in MEASURED]
VEL = [_S[c] for c in ("u", "v", "w")]
MOMENT = [_S[c] for c in ("p", "q", "r")]
H = 0.01  # s, grid step
DELAY = 0.025  # s: two and a half steps, so both delayed commands count
LN_Q = np.log([1e-3, 2e-3, 5e-4, 1e-4, 1e-4, 2e-5])  # (m/s)^2/s, (rad/s^2)^2/s
NR_TAIL = -1.0  # rad/s^2 per rad/s: the tail rotor's share of the yaw damping (TAIL_RATE)


def random_flight(seconds: float, seed: int) -> FlightData:
    """Random commands and measurements on a 100 Hz grid (the predictor's algebra needs no physics)."""
    rng = np.random.default_rng(seed)
    k = round(seconds / H) + 1
    return FlightData(H, rng.normal(0.0, 0.05, (k, 4)), rng.normal(0.0, 0.05, (k, len(MEASURED))), 0.0, 100.0, None)


def values(rigid_body: bool) -> np.ndarray:
    """Return the packaged model's fitted derivatives, a trim attitude and :data:`LN_Q` (and :data:`NR_TAIL`).

    The rigid body's flight is given the tail rotor's geometry, so the filter also fits :data:`TAIL_RATE`.
    """
    prior = load_model()
    rigid = [0.083, 0.003] if rigid_body else []
    return np.concatenate([[prior.params[k] for k in FITTED], rigid, LN_Q, [NR_TAIL] if rigid_body else []])


def test_gust_states_enter_through_the_velocity_columns():
    """Over a step, a gust g (held) moves the airframe as ``x' = A (x - g)``: ``Phi`` on x, ``(I - Phi)`` on g.

    Referees: that closed form (a constant shift of the velocity states), the airframe's own discretisation for
    the state block, and :func:`discretise` of ``B = [e_p e_q e_r]`` for the angular accelerations; the
    disturbances are random walks (identity, no input).  Agreement to the matrix exponentials' rounding, 1e-12.
    """
    oe = OutputError(random_flight(25.0, 0), load_model())
    theta = values(False)[: len(FITTED)]
    plain, aug = oe.discrete(theta, DELAY), oe.discrete(theta, DELAY, gusts=True)
    n, extra = plain.Phi.shape[0], len(PROCESS_NOISE)
    assert aug.Phi.shape == (n + extra, n + extra)
    np.testing.assert_allclose(aug.Phi[:n, :n], plain.Phi, atol=1e-12)
    np.testing.assert_allclose(aug.Phi[:n, n : n + 3], (np.eye(n) - plain.Phi)[:, VEL], atol=1e-12)
    E = np.zeros((n, 3))
    E[MOMENT, range(3)] = 1.0
    np.testing.assert_allclose(aug.Phi[:n, n + 3 :], discretise(load_model().A, E, H, 0.0)[2], atol=1e-12)
    assert np.array_equal(aug.Phi[n:], np.eye(n + extra)[n:])
    for G, G_plain in ((aug.Ga, plain.Ga), (aug.Gb, plain.Gb)):
        np.testing.assert_allclose(G[:n], G_plain, atol=1e-12)
        assert not np.any(G[n:])


def test_the_yaw_rate_gives_the_tail_rotors_side_force_and_roll():
    """``tail_rate`` adds the tail rotor's side force and roll per yaw rate: ``A[[v, p], r] += ratios * tail_rate``.

    Referee: the continuous rigid-body model built here (the packaged derivatives, :func:`attitude_terms` at the
    trim attitude, those two entries) and its matrix exponential over the step (no servos, so the model's
    state block is ``expm(A h)``), to the exponential's rounding, 1e-12.  Without the tail rotor's geometry
    the filter has no such parameter.
    """
    ratios = tail_rotor_ratios()
    oe = OutputError(random_flight(25.0, 0), load_model(), rigid_body=True, tail_rotor=ratios)
    theta = values(True)[: len(oe.names)]
    sys = oe.discrete(theta, DELAY, gusts=True, tail_rate=NR_TAIL)
    params = {**load_model().params, **dict(zip(FITTED, theta, strict=False))}
    A = attitude_terms(build_matrices(params, load_model().g)[0], *theta[len(FITTED) :], load_model().g)
    A[[_S["v"], _S["p"]], _S["r"]] = np.multiply(ratios, NR_TAIL)
    n = A.shape[0]
    np.testing.assert_allclose(sys.Phi[:n, :n], expm(A * H), rtol=0.0, atol=1e-12)
    plain = oe.discrete(theta, DELAY, gusts=True)
    assert np.abs(sys.Phi[:n, :n] - plain.Phi[:n, :n]).max() > 1e-3  # h * 0.137 in p: the entries show
    assert TAIL_RATE not in FilterError(OutputError(random_flight(25.0, 0), load_model(), rigid_body=True)).names


def test_the_delay_splits_the_step_and_the_kinematic_input_spans_it():
    """A delay of 2.5 steps: the commands two and three steps back, switching half-way, and the trim offset.

    Referees: the closed forms by the matrix exponential of ``[[A, B], [0, 0]]`` (built here for the rigid
    body: :func:`attitude_terms` and the pedal's tie): ``Gb = int_0^{h/2} e^{As} ds B`` and ``Ga = e^{A h/2}
    int_0^{h/2} e^{As} ds B``, and the kinematic input over the whole step, ``Ge = int_0^h e^{As} ds``; to the
    exponentials' rounding, 1e-12.  The measured attitude is the trim attitude plus the model's.
    """
    ratios = tail_rotor_ratios()
    oe = OutputError(random_flight(25.0, 0), load_model(), rigid_body=True, tail_rotor=ratios)
    theta = values(True)[: len(oe.names)]
    sys = oe.discrete(theta, DELAY)
    g = load_model().g
    A, B = build_matrices({**load_model().params, **dict(zip(FITTED, theta, strict=False))}, g)
    A = attitude_terms(A, *theta[len(FITTED) :], g)
    B[[_S["v"], _S["p"]], INPUT_NAMES.index("ped")] = np.multiply(ratios, load_model().params["Nped"])
    n = A.shape[0]

    def integral(M: np.ndarray, t: float) -> tuple[np.ndarray, np.ndarray]:
        """Return ``e^{A t}`` and ``int_0^t e^{As} ds M``."""
        Z = np.zeros((n + M.shape[1], n + M.shape[1]))
        Z[:n, :n], Z[:n, n:] = A * t, M * t
        E = expm(Z)
        return E[:n, :n], E[:n, n:]

    half, piece = integral(B, H / 2)
    assert sys.d == 2
    np.testing.assert_allclose(sys.Gb, piece, rtol=0.0, atol=1e-12)
    np.testing.assert_allclose(sys.Ga, half @ piece, rtol=0.0, atol=1e-12)
    np.testing.assert_allclose(sys.Ge, integral(np.eye(n), H)[1], rtol=0.0, atol=1e-12)
    want = np.zeros(len(MEASURED))
    want[[MEASURED.index("phi"), MEASURED.index("theta")]] = theta[len(FITTED) :]
    assert np.array_equal(sys.offset, want)


@pytest.mark.parametrize("rigid_body", [False, True])
def test_filter_is_the_sequential_steady_state_kalman_predictor(rigid_body):
    """The blockwise innovations equal a plain step-by-step predictor with the same gain, and that gain is Kalman's.

    Referees: P solves the filter Riccati equation (residual relative to P below 1e-9), ``Phi - K C`` is stable
    (the stabilising solution), and the recursion ``x+ = Phi x + forced + K (y - off - C x)`` run one step
    at a time (started, like the filter, from the first measured states) gives the same innovations to 1e-9
    (rounding through a stable recursion of 2500 steps; the data are of order 0.1).
    """
    data = random_flight(25.0, 1)
    oe = OutputError(data, load_model(), rigid_body=rigid_body, tail_rotor=tail_rotor_ratios() if rigid_body else None)
    fe = FilterError(oe)
    theta = values(rigid_body)
    assert fe.names[len(oe.names) :] == (*PROCESS_NOISE, *((TAIL_RATE,) if rigid_body else ()))
    e, cpc = fe.innovations(theta, DELAY)
    sys = oe.discrete(theta[: len(oe.names)], DELAY, gusts=True, tail_rate=NR_TAIL if rigid_body else None)
    Phi, n = sys.Phi, sys.Phi.shape[0]
    K, P = fe.gain(Phi, LN_Q)
    C, R = np.eye(n)[_MEAS], np.diag(fe.noise)
    Q = np.zeros((n, n))
    Q[n - 6 :, n - 6 :] = np.diag(np.exp(LN_Q) * H)
    riccati = Phi @ P @ Phi.T + Q - Phi @ P @ C.T @ np.linalg.solve(C @ P @ C.T + R, C @ P @ Phi.T)
    assert np.abs(riccati - P).max() <= 1e-9 * np.abs(P).max()
    np.testing.assert_allclose(K, Phi @ P @ C.T @ np.linalg.inv(C @ P @ C.T + R), rtol=1e-9, atol=1e-12)
    assert np.abs(np.linalg.eigvals(Phi - K @ C)).max() < 1.0
    np.testing.assert_allclose(cpc, np.diag(C @ P @ C.T), rtol=1e-12)
    steps = np.arange(oe.d_max + 1, data.u.shape[0] - 1)
    x = np.zeros(n)
    x[_MEAS] = data.y[steps[0]] - sys.offset
    want = np.empty((steps.size, len(MEASURED)))
    for i, j in enumerate(steps):
        want[i] = data.y[j] - sys.offset - x[_MEAS]
        forced = sys.Ga @ data.u[j - sys.d - 1] + sys.Gb @ data.u[j - sys.d]
        if rigid_body:
            forced += sys.Ge @ sys.kin[j]
        x = Phi @ x + forced + K @ want[i]
    assert e.shape == want.shape
    np.testing.assert_allclose(e, want, atol=1e-9)


def test_innovations_of_the_true_model_are_white_with_the_predicted_variance():
    """On data drawn from the filter's own model, the innovations have variance ``C P C^T + R`` and no memory.

    The flight is simulated from the augmented model (gust and moment random walks driven by their process
    noise, the measured channels plus white noise of the filter's R).  Per channel, the innovations'
    variance over T = 5800 samples has a relative standard error sqrt(2 / T) = 1.9 %, so 5 of them bound it
    (10 %); their lag-one autocorrelation has a standard error 1 / sqrt(T), and 5 of them bound it.  The
    relaxation step then recovers R as that variance less ``C P C^T``, to the same 5 standard errors of the
    variance.  The starting estimate, from second differences, is checked on the random flight's white
    measurements (sigma 0.05): the mean of the squared second differences of white noise is 6 sigma^2,
    with a relative standard error sqrt(2 (1 + 2 (4/9 + 1/36)) / T) = 2.5 % (their autocorrelations at
    lags 1 and 2 are -2/3 and 1/6), and 5 of them bound it.
    """
    rng = np.random.default_rng(4)
    data = random_flight(60.0, 2)
    oe = OutputError(data, load_model())
    white = FilterError(oe)
    T = white.T
    assert white.burn == round(1.0 / H)
    assert np.array_equal(white.weights, 1.0 / np.sqrt(white.noise))  # each channel in its noise's units
    np.testing.assert_allclose(white.noise, 0.05**2, rtol=5.0 * np.sqrt(2.0 * (1.0 + 2.0 * (4 / 9 + 1 / 36)) / T))
    noise = np.array([0.02, 0.02, 0.02, 0.005, 0.005, 0.005, 0.002, 0.002, 0.002]) ** 2
    theta = values(False)
    sys = oe.discrete(theta[: len(oe.names)], DELAY, gusts=True)
    n = sys.Phi.shape[0]
    steps = np.arange(oe.d_max + 1, data.u.shape[0] - 1)
    forced = sys.forced(data.u, steps)
    q = np.zeros(n)
    q[n - 6 :] = np.exp(LN_Q) * H
    x = np.zeros(n)
    y = data.y.copy()
    for i, j in enumerate(steps):
        y[j] = x[_MEAS] + rng.normal(0.0, np.sqrt(noise))
        x = sys.Phi @ x + forced[i] + rng.normal(0.0, np.sqrt(q))
    fe = FilterError(OutputError(FlightData(H, data.u, y, 0.0, 100.0, None), load_model()))
    fe.noise = noise
    e, cpc = fe.innovations(theta, DELAY)
    e = e[fe.burn :]
    T = e.shape[0]
    assert T > 5000
    var = np.mean(e**2, axis=0)
    np.testing.assert_allclose(var, cpc + fe.noise, rtol=5.0 * np.sqrt(2.0 / T))
    white = e / np.sqrt(cpc + fe.noise)
    assert np.abs(np.mean(white[1:] * white[:-1], axis=0)).max() <= 5.0 / np.sqrt(T)
    fe.relax(np.append(theta, DELAY))  # from the true R
    assert fe.evaluations == 2
    np.testing.assert_allclose(fe.weights, 1.0 / np.sqrt(var), rtol=1e-12)
    assert np.all(np.abs(fe.noise - noise) <= 5.0 * np.sqrt(2.0 / T) * (cpc + noise))
    e, _ = fe.innovations(theta, DELAY)
    np.testing.assert_array_equal(fe.residuals(np.append(theta, DELAY)), (e[fe.burn :] * fe.weights).ravel())


def test_identify_refuses_an_unknown_method(tmp_path):
    """A method that is not one of METHODS is refused before the bag is read."""
    with pytest.raises(ConfigError, match="method must be one of output_error, filter_error"):
        identify(tmp_path / "no_such_bag", method="equation_error")


#: Odometry noise of the turbulent flight (as the truth tests'): m/s, rad/s, rad.
ODOM_NOISE = (0.02, 0.005, 0.002)


@pytest.mark.slow
def test_cli_filter_error_in_turbulence_writes_its_model_and_noise(tmp_path, capsys):
    """``--method filter_error`` on a 30 s flight of the linear plant in turbulence (W20 = 1 m/s at 10 m).

    The linear plant takes the gusts through its velocity columns, the filter's own gust model, so the
    derivatives must come out within 4 of their Cramér–Rao standard errors (dominant ones; the errors are
    the innovations', right for the true structure), and the measurement noise within 10 % of the sensor's:
    each channel's innovation variance over 2900 samples has a 2.6 % relative standard error (1.3 % on the
    standard deviation), and the filter's share, ``C P C^T``, is under a tenth of it.  The written model says
    how it was identified.
    """
    bag = tmp_path / "bag"
    air = Air(np.zeros(3), DrydenTurbulence(low_altitude_scales(10.0, 1.0), 3))
    plant_delay = ActuatorModel(np.zeros(4), np.ones(4), actuator_delay=0.02)
    plan = default_plan((0.08,) * 4, 3.0, 0.3)
    res = fly(load_model(), plan, bag, 22.0, 100.0, 100.0, plant_delay, ODOM_NOISE, seed=3, air=air)
    assert not res.aborted
    out = tmp_path / "identified.yaml"
    args = ["identify", str(bag), "--out", str(out), "--method", "filter_error", "--delay", "0.02", "--json"]
    assert main(args) == 0
    rep = json.loads(capsys.readouterr().out)
    assert rep["method"] == "filter_error" and rep["estimated"][-len(PROCESS_NOISE) :] == list(PROCESS_NOISE)
    true = load_model().params
    for key in DOMINANT:
        p = rep["parameters"][key]
        assert abs(p["value"] - true[key]) <= 4.0 * p["standard_error"], key
    noise = np.repeat(ODOM_NOISE, 3)
    np.testing.assert_allclose([rep["measurement_noise_std"][c] for c in MEASURED], noise, rtol=0.1)
    doc = yaml.safe_load(out.read_text(encoding="utf-8"))
    assert "filter error: a Kalman filter's innovations" in doc["description"]
    assert "(heli-lmi identify, filter error)" in doc["parameters"]["Lb"]["source"]
    assert load_model(out).params["Lb"] == rep["parameters"]["Lb"]["value"]


def test_the_cli_offers_exactly_the_methods_identify_has():
    import argparse

    from heli_lmi_ros.analysis.identify import METHODS
    from heli_lmi_ros.cli import identify as cli_identify

    sub = argparse.ArgumentParser().add_subparsers()
    cli_identify.add_parser(sub)
    (parser,) = sub.choices.values()
    (action,) = [a for a in parser._actions if a.dest == "method"]
    assert tuple(action.choices) == tuple(METHODS) and action.default == METHODS[0]
