"""Nonlinear helicopter: trim, linearisation against the packaged model, and physics with closed-form referees."""

from __future__ import annotations

import io
import json
import math
from contextlib import redirect_stdout
from dataclasses import replace

import numpy as np
import pytest
from scipy.integrate import solve_ivp
from scipy.optimize import brentq
from scipy.spatial.transform import Rotation

from heli_lmi_ros.cli import EXIT_BAD_INPUT, main
from heli_lmi_ros.errors import ConfigError
from heli_lmi_ros.model.hover import STATE_NAMES as LINEAR_NAMES
from heli_lmi_ros.model.hover import default_model_path
from heli_lmi_ros.model.nonlinear import (
    INFLOW_NEWTON_STEPS,
    _ahead,
    _batch_inflow,
    _inflow,
    _rotation_map,
    _rotor,
    _surface,
    batch_rk4_step,
    euler_from_quaternion,
    f,
    from_linear_state,
    linear_derivative,
    quaternion_from_euler,
    rk4_step,
    to_linear_state,
)
from heli_lmi_ros.model.nonlinear import STATE_NAMES as FULL_NAMES
from heli_lmi_ros.model.trim import (
    DOMINANT,
    FD_STEP,
    MU_MAX,
    TRIM_XTOL,
    compare_with_linear,
    derivative,
    linearise,
    load_nonlinear,
    trim,
)

RTOL = 1e-11  # solve_ivp's relative tolerance in the integration tests
K = {n: i for i, n in enumerate(LINEAR_NAMES)}


@pytest.fixture(scope="module")
def heli():
    return load_nonlinear()


@pytest.fixture(scope="module")
def hover(heli):
    point = trim(heli, 0.0)
    A, B = linearise(heli, point)
    return point, A, B


def _vacuum(heli):
    """No rotor, no aerodynamics: a rigid body under gravity alone."""
    return replace(heli, rotor=False, airframe=False)


def _state(quat, rates, velocity=(0.0, 0.0, 0.0)):
    s = np.zeros(15)
    s[3:6], s[6:10], s[10:13] = velocity, quat, rates
    return s


def _integrate(model, s0, t_end):
    sol = solve_ivp(lambda t, s: f(model, s, np.zeros(4)), (0.0, t_end), s0, method="DOP853", rtol=RTOL, atol=1e-13)
    assert sol.success
    return sol


def _tolerance(sol, scale):
    """Global error allowed after ``sol``: one ``RTOL * scale`` per accepted step (errors add, at worst)."""
    return RTOL * scale * sol.t.size


@pytest.mark.parametrize("speed", [0.0, 5.0, 10.0, 15.0, -10.0])
def test_trim_residual_is_zero_within_the_solver_tolerance(heli, speed):
    point = trim(heli, speed)
    # hybrd stops when the step is below xtol * |z|: the residual is then at most |J| * xtol * |z|
    bound = point.jacobian_norm * TRIM_XTOL * max(1.0, float(np.linalg.norm(point.unknowns)))
    assert np.abs(point.residual).max() <= bound
    # the trimmed state really is an equilibrium of the full 15-state model (positions aside)
    sd = f(heli, point.state, point.inputs)
    assert np.abs(sd[3:]).max() <= bound
    assert sd[0] == pytest.approx(speed, abs=1e-9) and abs(sd[1]) < 1e-9 and abs(sd[2]) < 1e-9


def test_hover_commands_are_zero_collective_and_pedal(hover, heli):
    point, _, _ = hover
    # load_nonlinear puts the collective and pedal offsets at the hover trim: its commands are 0 there
    assert np.abs(point.inputs[2:]).max() <= point.jacobian_norm * TRIM_XTOL * 10.0
    assert heli.col_trim == pytest.approx(0.0973, abs=1e-3)  # 6 C_T / (a sigma) + 3/2 lambda, data README 4.1


def test_forward_flight_tilts_nose_down_more_with_speed(heli):
    pitch = [trim(heli, s).x[K["theta"]] for s in (0.0, 5.0, 10.0, 15.0)]
    assert np.all(np.diff(pitch) < 0.0)


@pytest.mark.parametrize("speed", [20.0, -25.0])
def test_trim_outside_the_model_range_names_speed_and_limit(heli, speed):
    with pytest.raises(ConfigError, match=rf"speed {speed:g} m/s .* mu <= {MU_MAX}"):
        trim(heli, speed)


def test_rotor_off_free_fall_accelerates_at_g(heli):
    quat = quaternion_from_euler(0.3, -0.2, 1.0)
    # with drag but at rest: the acceleration is exactly g down, whatever the attitude
    sd = f(replace(heli, rotor=False), _state(quat, (0.0, 0.0, 0.0)), np.zeros(4))
    rot = to_body_to_ned(quat)
    assert rot @ sd[3:6] == pytest.approx([0.0, 0.0, heli.g], abs=1e-12)
    # in vacuum: d(t) = g t^2 / 2 (closed form)
    sol = _integrate(_vacuum(heli), _state(quat, (0.0, 0.0, 0.0)), 3.0)
    expected = 0.5 * heli.g * sol.t**2
    assert np.abs(sol.y[2] - expected).max() <= _tolerance(sol, expected.max())
    assert np.abs(sol.y[0:2]).max() <= _tolerance(sol, expected.max())


def to_body_to_ned(quat):
    """Rotation matrix of a quaternion, from scipy (an independent referee of the model's own formulas)."""
    from scipy.spatial.transform import Rotation

    return Rotation.from_quat(np.roll(quat, -1)).as_matrix()  # scipy: scalar last


def test_pure_yaw_rotation_keeps_a_unit_quaternion_and_turns_at_r(heli):
    r = 2.0
    sol = _integrate(_vacuum(heli), _state(quaternion_from_euler(0.0, 0.0, 0.5), (0.0, 0.0, r)), 10.0)
    norm = np.linalg.norm(sol.y[6:10], axis=0)
    assert np.abs(norm - 1.0).max() <= _tolerance(sol, 1.0)
    psi = to_linear_state(sol.y.T)[:, K["psi"]]
    wrapped = (psi - (0.5 + r * sol.t) + math.pi) % (2 * math.pi) - math.pi
    assert np.abs(wrapped).max() <= _tolerance(sol, r * 10.0)


def test_torque_free_rotation_conserves_inertial_momentum_and_energy(heli):
    inertia = np.diag([heli.phys["Ixx"], heli.phys["Iyy"], heli.phys["Izz"]])
    sol = _integrate(_vacuum(heli), _state(quaternion_from_euler(0.1, 0.2, 0.3), (1.0, -2.0, 0.5)), 10.0)
    omega = sol.y[10:13].T
    h_body = omega @ inertia
    h_inertial = np.stack(
        [to_body_to_ned(q / np.linalg.norm(q)) @ h for q, h in zip(sol.y[6:10].T, h_body, strict=True)]
    )
    energy = 0.5 * np.einsum("ij,ij->i", omega, h_body)
    scale = float(np.linalg.norm(h_inertial[0]))
    assert np.abs(h_inertial - h_inertial[0]).max() <= _tolerance(sol, scale)
    assert np.abs(energy - energy[0]).max() <= _tolerance(sol, energy[0])
    # a non-trivial motion: the body-axis momentum does change (the test would pass on a frozen body otherwise)
    assert np.ptp(h_body, axis=0).max() > 0.1 * scale


def test_linearisation_agrees_with_the_packaged_model_within_15_percent(hover, model):
    _, A, B = hover
    table = compare_with_linear(A, B, model)
    assert set(DOMINANT) < set(table)
    for name, row in table.items():  # the dominant 13 and every other non-zero Mettler entry
        assert abs(row["rel_diff"]) <= 0.15, (name, row)


def _hover_rotor(theta0, a_sigma):
    """Hover blade-element / momentum rotor by bracketing (independent of the model's Newton steps): lambda, C_T."""
    lam = brentq(lambda x: 0.5 * a_sigma * (theta0 / 3.0 - x / 2.0) / 2.0 - x * x, 1e-6, 0.5, xtol=1e-16)
    return lam, 2.0 * lam * lam


def test_derivatives_of_the_same_formula_agree_tightly(hover, heli):
    """Data README 4.2, 4.4, 4.5 evaluated at the trim's own thrust and inflow (rotor-only model for Z and N)."""
    point, A, B = hover
    P = heli.phys
    rho, m, omega = P["rho"], P["mass"], P["Omega"]
    area, tip = math.pi * P["R"] ** 2, heli.tip_speed
    sigma = P["n_blades"] * P["chord"] / (math.pi * P["R"])
    a_sigma = P["lift_slope"] * sigma
    theta0 = heli.col_trim + point.inputs[2] * P["delta_col_max"]
    lam, ct = _hover_rotor(theta0, a_sigma)
    thrust = ct * rho * area * tip**2
    a, b = point.x[K["a"]], point.x[K["b"]]
    tilt = math.cos(a) * math.cos(b)
    stiffness = P["K_beta"] + thrust * P["h_mr"]
    # tail rotor at its trim pitch, fin blockage on its thrust
    area_tr, tip_tr = math.pi * P["R_tr"] ** 2, P["n_tr"] * omega * P["R_tr"]
    a_sigma_tr = P["lift_slope_tr"] * P["n_blades_tr"] * P["chord_tr"] / (math.pi * P["R_tr"])
    lam_tr, _ = _hover_rotor(heli.ped_trim - P["rotation"] * point.inputs[3] * P["delta_ped_max"], a_sigma_tr)
    blockage = 1.0 - 3.0 * P["S_vf"] / (4.0 * area_tr)
    tv = 2 * a_sigma_tr * lam_tr / (16 * lam_tr + a_sigma_tr) * rho * area_tr * tip_tr * blockage
    t_theta = 8 / 3 * a_sigma_tr * lam_tr / (16 * lam_tr + a_sigma_tr) * rho * area_tr * tip_tr**2 * blockage
    torque = (ct * P["kappa"] * lam + sigma * P["Cd0"] / 8.0) * rho * area * tip**2 * P["R"]
    expected = {
        "1/tau_f": 1.0 / P["tau_e_analog"],
        "Alon/tau_f": P["K_cyc"] * P["delta_cyc_max"] / P["tau_e_analog"],
        "Blat/tau_f": P["K_cyc"] * P["delta_cyc_max"] / P["tau_e_analog"],
        "Ma": (P["K_beta"] + thrust * P["h_mr"] * math.cos(a)) / P["Iyy"],
        "Lb": (P["K_beta"] + thrust * P["h_mr"] * tilt) / P["Ixx"],
        "Xa": -thrust * math.cos(a) / m,
        "Yb": thrust * tilt / m,
        "Ab/tau_f": P["rotation"] * 8 * P["K_beta"] / (P["I_beta"] * omega**2) * (1 + a_sigma / (16 * lam))
        / (rho * P["chord"] * P["lift_slope"] * P["R"] ** 4 / P["I_beta"]) / P["tau_e_analog"],
    }  # fmt: skip
    assert stiffness > 0.0
    rotor_only = replace(heli, airframe=False)
    Ar, Br = linearise(rotor_only, point)
    expected_rotor = {
        "Zw": -2 * a_sigma * lam / (16 * lam + a_sigma) * rho * area * tip * tilt / m,
        "Zcol": -8 / 3 * a_sigma * lam / (16 * lam + a_sigma) * rho * area * tip**2 * P["delta_col_max"] * tilt / m,
        "Zr": -2 * thrust * tilt / (m * omega),
        "Nped": P["l_tr"] * t_theta * P["delta_ped_max"] / P["Izz"],
        "Nr": -(P["l_tr"] ** 2) * tv / P["Izz"] - 2 * torque / (omega * P["Izz"]),
    }
    # central differences with step h: rounding eps |terms| / h, the terms of f up to ~100 x the derivative
    # (thrust / m ~ 10 m/s^2 against Zr ~ 0.1); truncation h^2 f''' / 6 is far below it
    tol = 100 * np.finfo(float).eps / FD_STEP
    for name, value in expected.items():
        assert derivative(A, B, name) == pytest.approx(value, rel=tol), name
    for name, value in expected_rotor.items():
        assert derivative(Ar, Br, name) == pytest.approx(value, rel=tol), name


def test_airframe_loads_at_hover_are_the_rotor_wash_on_fuselage_fin_and_stabilizer(hover, heli):
    """Airframe on minus off at the hover trim: Gavrilets' flat-plate loads in the wash (no lift: u = 0)."""
    point, _, _ = hover
    P = heli.phys
    half_rho = 0.5 * P["rho"]
    sigma = P["n_blades"] * P["chord"] / (math.pi * P["R"])
    lam, _ = _hover_rotor(heli.col_trim + point.inputs[2] * P["delta_col_max"], P["lift_slope"] * sigma)
    v_i = lam * heli.tip_speed
    tip_tr = P["n_tr"] * P["Omega"] * P["R_tr"]
    sigma_tr = P["n_blades_tr"] * P["chord_tr"] / (math.pi * P["R_tr"])
    pitch_tr = heli.ped_trim - P["rotation"] * point.inputs[3] * P["delta_ped_max"]
    lam_tr, _ = _hover_rotor(pitch_tr, P["lift_slope_tr"] * sigma_tr)
    # the tail wake blows along -rotation * y and drags the fin with it
    y_fin = -P["rotation"] * half_rho * P["S_vf"] * (P["eps_vf"] * lam_tr * tip_tr) ** 2
    z_ht = half_rho * P["S_ht"] * (P["K_lambda_ht"] * v_i) ** 2  # download on the stabilizer...
    z_fus = half_rho * P["S_z"] * v_i**2  # ... and on the fuselage
    delta = f(heli, point.state, point.inputs) - f(replace(heli, airframe=False), point.state, point.inputs)
    expected = {
        "u": 0.0,
        "v": y_fin / P["mass"],
        "w": (z_ht + z_fus) / P["mass"],
        "p": P["h_tr"] * y_fin / P["Ixx"],
        "q": P["l_ht"] * z_ht / P["Iyy"],  # download behind the CG pitches the nose up
        "r": -P["l_tr"] * y_fin / P["Izz"],
    }
    for name, value in expected.items():
        assert delta[FULL_NAMES.index(name)] == pytest.approx(value, rel=1e-12, abs=1e-15), name


def test_inflow_solves_the_momentum_equation_across_the_envelope():
    """The float path's inflow and the batch's (its own Newton form, from the halves of alpha and beta), cold."""
    a_sigma = 5.5 * 2 * 0.058 / (math.pi * 0.775)
    rng = np.random.default_rng(7)
    theta0, mu, mu_z = rng.uniform(0.02, 0.25, 200), rng.uniform(0.0, MU_MAX, 200), rng.uniform(-0.03, 0.02, 200)
    alpha = 0.5 * a_sigma * (theta0 * (1 / 3 + mu**2 / 2) + mu_z / 2)
    batch = _batch_inflow(alpha / 2, np.asarray(a_sigma / 8), mu**2, mu_z)
    for k in range(0, 200, 20):  # referee: bracketing root of the same equation

        def residual(x, k=k):
            return x - (alpha[k] - a_sigma / 4 * x) / (2 * math.hypot(mu[k], x - mu_z[k]))

        root = brentq(residual, 1e-6, 0.3, xtol=1e-16)
        assert _inflow(alpha[k], a_sigma / 4, mu[k] ** 2, mu_z[k]) == pytest.approx(root, rel=1e-13), k
        assert batch[k] == pytest.approx(root, rel=1e-13), (k, INFLOW_NEWTON_STEPS)


def test_a_batch_inflow_from_a_start_far_off_or_not_finite_is_the_cold_one():
    """A start the Newton steps do not bring to the test (10x the root, NaN): the cold solution, to its rounding."""
    a_sigma = 5.5 * 2 * 0.058 / (math.pi * 0.775)
    rng = np.random.default_rng(9)
    theta0, mu, mu_z = rng.uniform(0.02, 0.25, (2, 50)), rng.uniform(0.0, MU_MAX, (2, 50)), np.full((2, 50), -0.01)
    alpha2, beta2 = a_sigma / 4 * (theta0 * (1 / 3 + mu**2 / 2) + mu_z / 2), np.asarray(a_sigma / 8)
    cold = _batch_inflow(alpha2, beta2, mu**2, mu_z)
    near = _batch_inflow(alpha2, beta2, mu**2, mu_z, cold * (1.0 + 1e-3))
    # each path ends after a step below 1e-9 relative: the error left is a third of its square (quadratic)
    np.testing.assert_allclose(near, cold, rtol=4 * np.finfo(float).eps)
    for bad in (10.0 * cold, np.where(np.arange(50) == 7, np.nan, cold)):
        np.testing.assert_array_equal(_batch_inflow(alpha2, beta2, mu**2, mu_z, bad), cold)


@pytest.mark.parametrize("mu", [0.0, 0.08, MU_MAX])
def test_rotor_thrust_is_the_blade_element_formula_at_the_momentum_inflow(mu):
    """Forward flight: C_T = (a sigma / 2) [theta0 (1/3 + mu^2 / 2) + (mu_z - lambda) / 2], lambda the momentum root.

    Referees: the formula written out, and the root bracketed (brentq) of the momentum equation at that C_T.
    """
    a_sigma, theta0, mu_z = 5.5 * 2 * 0.058 / (math.pi * 0.775), 0.12, -0.01
    lam, ct = _rotor(a_sigma, theta0, mu * mu, mu_z)
    assert ct == pytest.approx(a_sigma / 2 * (theta0 * (1 / 3 + mu * mu / 2) + (mu_z - lam) / 2), rel=1e-14)

    def momentum(x):
        return x - (a_sigma / 2 * (theta0 * (1 / 3 + mu * mu / 2) + (mu_z - x) / 2)) / (2 * math.hypot(mu, x - mu_z))

    assert lam == pytest.approx(brentq(momentum, 1e-6, 0.3, xtol=1e-16), rel=1e-13)


def test_a_surface_at_its_stall_ratio_keeps_a_fade_of_exp_minus_one():
    """At |normal / along| = stall ratio the lift-slope term is faded by exp(-1) exactly (Gavrilets' smooth switch)."""
    half_rho, lift_slope, stall, along = 0.3, 3.5, 0.4, -8.0
    normal = stall * abs(along)
    expected = -half_rho * (lift_slope * abs(along) * normal * math.exp(-1.0) + normal * normal)
    assert _surface(math, half_rho, lift_slope, stall * stall, along, normal) == pytest.approx(expected, rel=1e-14)


def test_the_euler_angle_rates_are_the_attitude_kinematics_of_the_quaternion_rate(heli, hover):
    """linear_derivative's phi, theta, psi rates against a central difference of the angles along f's quaternion rate.

    Step 1e-6 s: truncation h^2 / 6 times the angles' third derivative below 1e-12, rounding eps / h about 2e-10.
    """
    point, _, _ = hover
    rng = np.random.default_rng(13)
    x = point.x + rng.normal(0.0, 0.3, (5, 11))  # attitudes off level, rates up to ~1 rad/s
    d = linear_derivative(heli, x, point.inputs)
    h = 1e-6
    for row, xi in zip(d, x, strict=True):
        s = from_linear_state(xi)
        ds = f(heli, s, point.inputs)
        rates = (to_linear_state(s + h * ds) - to_linear_state(s - h * ds)) / (2 * h)
        for name in ("phi", "theta", "psi"):
            assert row[K[name]] == pytest.approx(rates[K[name]], abs=1e-8), name


def test_the_batch_rotation_map_is_the_quaternion_rotation_matrix():
    """_rotation_map's rows on q_a q_b: R by columns and R's third row, against scipy's rotation of the quaternion."""
    rng = np.random.default_rng(17)
    T, eye = _rotation_map(), np.r_[np.eye(3).T.reshape(9), 0.0, 0.0, 1.0]
    for q in rng.normal(size=(6, 4)):
        q /= np.linalg.norm(q)
        R = Rotation.from_quat([q[1], q[2], q[3], q[0]]).as_matrix()  # scipy: scalar last
        rows = T @ np.outer(q, q).reshape(16) + eye
        np.testing.assert_allclose(rows, np.r_[R.T.reshape(9), R[2]], rtol=0, atol=8 * np.finfo(float).eps)


def test_a_batch_evaluates_as_its_rows(heli, hover):
    point, _, _ = hover
    rng = np.random.default_rng(3)
    x = point.x + rng.normal(0.0, 0.2, (8, 11))
    states, controls = from_linear_state(x), point.inputs + rng.normal(0.0, 0.2, (8, 4))
    batch = f(heli, states, controls)
    rows = np.stack([f(heli, s, c) for s, c in zip(states, controls, strict=True)])
    assert batch == pytest.approx(rows, rel=1e-12, abs=1e-12)
    assert rk4_step(heli, states, controls, 1e-3) == pytest.approx(
        np.stack([rk4_step(heli, s, c, 1e-3) for s, c in zip(states, controls, strict=True)]), rel=1e-12, abs=1e-12
    )


def _cold_rk4(heli, s0, controls, dt, wind=None):
    """Return the RK4 step of the float path's cold derivative f (start, half-step, end controls), renormalised."""
    u0, uh, ue = controls
    k1 = f(heli, s0, u0, wind)
    k2 = f(heli, s0 + dt / 2 * k1, uh, wind)
    k3 = f(heli, s0 + dt / 2 * k2, uh, wind)
    k4 = f(heli, s0 + dt * k3, ue, wind)
    new = s0 + dt / 6 * (k1 + 2 * (k2 + k3) + k4)
    new[6:10] /= np.linalg.norm(new[6:10])
    return new


#: Parameters that differ per row of the batch below: lever arms, rotor, inertias, areas, the flapping lag.
_ROW_PARAMETERS = ("h_mr", "l_tr", "h_tr", "l_ht", "Omega", "R", "K_cyc", "Ixx", "Izz", "S_y", "tau_e_analog", "mass")


@pytest.mark.parametrize(("rotor", "airframe"), [(True, True), (True, False), (False, True), (False, False)])
@pytest.mark.parametrize("wind", [None, np.array([3.0, -2.0, 1.5])], ids=["still air", "wind"])
@pytest.mark.parametrize("rotation", [-1.0, 1.0], ids=["clockwise", "mirrored"])
def test_a_batch_of_different_helicopters_is_each_ones_float_derivative_and_step(
    heli, hover, rotor, airframe, wind, rotation
):
    """The batch's packed derivative (its own code) against the float path, row by row, every branch.

    Row i's parameters are scaled by its own factors (one array per parameter, as ``batch_heli`` builds); both
    rotation senses (the packed constants carry its signs). The two paths differ by numpy's sin, cos, exp against
    libm's (1 ulp) and by the inflow's iteration (a batch's set by its slowest row; either within 4e-16 of the
    root): a few ulps of a row's largest term, bounded by 32. The step's referee is RK4 on the float path's
    cold derivative (every stage's inflow to the root): the float step's warm stages stop after three Newton
    steps, which the commands' jumps here (0.03 within a step) leave up to 1e-10 off, the batch's at the test.
    """
    point, _, _ = hover
    rng = np.random.default_rng(11)
    n = 9
    scales = {k: rng.uniform(0.8, 1.2, n) for k in _ROW_PARAMETERS}
    col_trim, ped_trim = heli.col_trim * rng.uniform(0.9, 1.1, n), heli.ped_trim * rng.uniform(0.9, 1.1, n)
    phys = {**heli.phys, **{k: heli.phys[k] * s for k, s in scales.items()}, "rotation": rotation}
    batch = replace(heli, phys=phys, col_trim=col_trim, ped_trim=ped_trim, rotor=rotor, airframe=airframe)
    rows = [
        replace(batch, phys={k: float(np.broadcast_to(v, n)[i]) for k, v in phys.items()}, col_trim=col_trim[i],
                ped_trim=ped_trim[i])
        for i in range(n)
    ]  # fmt: skip
    states = from_linear_state(point.x + rng.normal(0.0, 0.3, (n, 11)), rng.normal(0.0, 1.0, (n, 3)))
    controls, dt = point.inputs + rng.normal(0.0, 0.2, (n, 4)), rng.uniform(1e-3, 5e-3, n)
    later = (controls + 0.01, controls - 0.02)
    d = f(batch, states, controls, wind)
    step = rk4_step(batch, states, controls, dt, later, wind)
    eps = np.finfo(float).eps
    for i, h in enumerate(rows):
        d_i = f(h, states[i], controls[i], wind)
        np.testing.assert_allclose(d[i], d_i, rtol=0, atol=32 * eps * np.abs(d_i).max())
        s_i = _cold_rk4(h, states[i], (controls[i], later[0][i], later[1][i]), dt[i], wind)
        np.testing.assert_allclose(step[i], s_i, rtol=0, atol=32 * eps * np.abs(s_i).max())
    assert np.abs(d[0] - d[1]).max() > 1e-3  # the rows are different helicopters
    # one command for all rows: each row's own copy of it
    np.testing.assert_array_equal(
        f(batch, states, controls[0], wind), f(batch, states, np.tile(controls[0], (n, 1)), wind)
    )


def test_rk4_is_fourth_order_against_a_tight_reference(heli, hover):
    point, _, _ = hover
    s0 = point.state + np.r_[np.zeros(10), 0.3, -0.2, 0.1, 0.01, -0.01]
    ref = solve_ivp(lambda t, s: f(heli, s, point.inputs), (0, 0.2), s0, method="DOP853", rtol=1e-12, atol=1e-12)
    errors = []
    for dt in (0.01, 0.005):
        s = s0.copy()
        for _ in range(round(0.2 / dt)):
            s = rk4_step(heli, s, point.inputs, dt)
        errors.append(np.abs(s - ref.y[:, -1]).max())
    assert 10.0 < errors[0] / errors[1] < 24.0  # 2^4 = 16 for a fourth-order method


def test_rk4_warm_inflow_equals_a_cold_rk4_from_f(heli, hover):
    """The warm-started inflow of the later RK4 stages changes nothing beyond rounding (dt = 0.01 s, as Gavrilets)."""
    point, _, _ = hover
    s0 = from_linear_state(point.x + np.r_[2.0, -1.0, 0.1, -0.1, 0.5, -0.5, 0.02, -0.02, 1.5, 0.8, 0.0])
    u, dt = point.inputs + np.array([0.3, -0.3, 0.4, -0.4]), 0.01
    assert rk4_step(heli, s0, u, dt) == pytest.approx(_cold_rk4(heli, s0, (u, u, u), dt), rel=1e-13, abs=1e-13)


def test_a_batch_flown_with_its_inflows_carried_over_is_its_cold_rk4_and_restarts_where_a_state_jumps(heli, hover):
    """batch_rk4_step from the step before's inflows (predicted stage by stage) against RK4 on cold derivatives.

    200 steps of 2 ms, the commands moving as servo outputs do; at step 100 one row's state is set anew (its
    carried inflow then off by the jump: more Newton steps). Each step is compared from the same state, so that
    the bound is a step's round-off: 32 ulps of a row's largest term, as for the batch against its rows.
    """
    point, _, _ = hover
    rng = np.random.default_rng(21)
    n, dt = 6, 2e-3
    s = from_linear_state(point.x + rng.normal(0.0, 0.1, (n, 11)))
    phase = rng.uniform(0.0, 2 * np.pi, (n, 4))

    def command(t):
        return point.inputs + 0.2 * np.sin(8.0 * t + phase)

    inflow, eps = None, np.finfo(float).eps
    for j in range(200):
        if j == 100:
            s[2] = from_linear_state(point.x + np.r_[3.0, -2.0, 0.3, -0.3, 1.0, -1.0, 0.05, -0.05, 2.0, 1.0, 0.0])
        u = tuple(command((j + c) * dt) for c in (0.0, 0.5, 1.0))
        new, inflow = batch_rk4_step(heli, s, u[0], dt, u[1:], None, inflow)
        for i in range(n):
            ref = _cold_rk4(heli, s[i], (u[0][i], u[1][i], u[2][i]), dt)
            np.testing.assert_allclose(new[i], ref, rtol=0, atol=32 * eps * np.abs(ref).max(), err_msg=f"{j} {i}")
        s = new
    assert inflow[1].shape == (2, n) and np.all(inflow[1] > 0.0)
    assert batch_rk4_step(replace(heli, rotor=False), s, u[0], dt, u[1:], None, inflow)[1] is None  # no rotor


def test_each_batch_stage_starts_its_inflow_from_its_prediction(heli, hover, monkeypatch):
    """Stage 1 from the step before's end, 2 and 4 linear through half a step and a step before, 3 from 2.

    The starts change no result beyond rounding (each iteration runs to its test), only the Newton steps it takes:
    the starts themselves are checked, against the closed form 2 now - before.
    """
    import heli_lmi_ros.model.nonlinear as nonlinear

    point, _, _ = hover
    s, u = np.tile(point.state, (3, 1)), np.tile(point.inputs, (3, 1))
    before, end = np.full((2, 3), 0.02), np.full((2, 3), 0.03)
    np.testing.assert_array_equal(_ahead(end, before), 2.0 * end - before)
    assert _ahead(end, None) is end and _ahead(None, before) is None
    starts, inflows = [], []
    real = nonlinear._batch_derivative

    def spy(model, k, state, cmd, start=None, wind=None):
        starts.append(start)
        out = real(model, k, state, cmd, start, wind)
        inflows.append(out[1])
        return out

    monkeypatch.setattr(nonlinear, "_batch_derivative", spy)
    _, carried = batch_rk4_step(heli, s, u, 2e-3, (u + 0.01, u + 0.02), None, (before, end))
    lam1, lam2, lam3, lam4 = inflows
    assert starts[0] is end and starts[2] is lam2
    np.testing.assert_array_equal(starts[1], 2.0 * lam1 - before)
    np.testing.assert_array_equal(starts[3], 2.0 * lam3 - lam1)
    assert carried[0] is lam3 and carried[1] is lam4
    starts.clear()
    batch_rk4_step(heli, s, u, 2e-3)  # none carried: stage 1 cold, stage 2 from it
    assert starts[0] is None and starts[1] is not None


def test_euler_angles_of_a_scaled_quaternion_and_at_the_pitch_singularity():
    """The angles of 3 q are those of q (normalised first); at theta = +-pi/2 the rounded sine is clipped to +-1."""
    rng = np.random.default_rng(23)
    q = rng.normal(size=(5, 4))
    np.testing.assert_allclose(euler_from_quaternion(3.0 * q), euler_from_quaternion(q), rtol=0, atol=1e-14)
    a = math.sqrt(0.5)  # 2 a a rounds to 1 + 2 eps: arcsin of it is NaN without the clip
    assert 2.0 * a * a > 1.0
    theta = euler_from_quaternion(np.array([[a, 0.0, a, 0.0], [a, 0.0, -a, 0.0]]))[:, 1]
    np.testing.assert_array_equal(theta, [math.pi / 2, -math.pi / 2])


def test_linear_state_round_trip_and_heading_wrap(hover):
    point, _, _ = hover
    rng = np.random.default_rng(5)
    x = point.x + rng.normal(0.0, 0.3, (20, 11))
    assert to_linear_state(from_linear_state(x)) == pytest.approx(x, abs=1e-12)
    x_ref = point.x.copy()
    x_ref[K["psi"]] = math.pi - 0.01
    s = point.state.copy()
    s[6:10] = quaternion_from_euler(point.x[K["phi"]], point.x[K["theta"]], -math.pi + 0.01)
    assert to_linear_state(s, x_ref)[K["psi"]] == pytest.approx(0.02, abs=1e-12)
    s[FULL_NAMES.index("u")] += 5.0  # only the heading wraps: a deviation of 5 m/s stays 5 m/s (exact difference)
    assert to_linear_state(s, x_ref)[K["u"]] == s[FULL_NAMES.index("u")] - x_ref[K["u"]]


def test_cli_trim_prints_state_inputs_matrices_and_the_comparison():
    out = io.StringIO()
    with redirect_stdout(out):
        assert main(["trim", "--speed", "10", "--json"]) == 0
    rep = json.loads(out.getvalue())
    assert len(rep["state"]) == 11 and len(rep["inputs"]) == 4
    assert np.array(rep["A"]).shape == (11, 11) and np.array(rep["B"]).shape == (11, 4)
    assert rep["state"][K["u"]] == pytest.approx(10.0 * math.cos(rep["state"][K["theta"]]))
    assert set(rep["dominant"]) <= set(rep["comparison"])
    assert main(["trim", "--speed", "30"]) == EXIT_BAD_INPUT


def test_a_model_file_without_a_physical_key_is_refused_naming_it(tmp_path):
    src = default_model_path().read_text(encoding="utf-8")
    bad = tmp_path / "model.yaml"
    bad.write_text(src.replace("  S_ht:", "  S_ht_typo:"), encoding="utf-8")
    with pytest.raises(ConfigError, match=r"missing physical parameter\(s\) \['S_ht'\]"):
        load_nonlinear(bad)
