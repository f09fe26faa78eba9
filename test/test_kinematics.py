"""Kinematic compensation: the rigid body's remainders, their cancellation on the nonlinear model, the law's wiring."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest
import yaml
from models import assert_one_loop_step_is_batch_step, assert_replays_exactly_and_not_without

from heli_lmi_ros import cli
from heli_lmi_ros.design.lqi import flying_lqi
from heli_lmi_ros.errors import ConfigError
from heli_lmi_ros.model.actuators import ActuatorModel
from heli_lmi_ros.model.hover import STATE_NAMES, default_model_path, load_model
from heli_lmi_ros.model.nonlinear import linear_derivative
from heli_lmi_ros.model.trim import TrimMap, hover_linear_model, load_nonlinear, trim
from heli_lmi_ros.pipeline import build_design, certify_gains, run_synthesis
from heli_lmi_ros.runtime.controller import Controller
from heli_lmi_ros.runtime.kinematics import KinematicCompensation, kinematics_from_params
from heli_lmi_ros.runtime.law import ActuatorReplica, ControlLaw, TrimSchedule, wrap_angle
from heli_lmi_ros.settings import validate
from heli_lmi_ros.sim.embedded import run_closed_loop

K = {name: i for i, name in enumerate(STATE_NAMES)}
TRACKED = ["u", "v", "w", "psi"]
IDX = np.array([K[t] for t in TRACKED])
EPS = np.finfo(float).eps


def _state(**values: float) -> np.ndarray:
    x = np.zeros(len(STATE_NAMES))
    for name, value in values.items():
        x[K[name]] = value
    return x


#: A deviation from hover in the paper's forward step: pitched down, banked, turning, climbing, every rate non-zero.
MANOEUVRE = _state(u=3.0, v=1.5, w=1.0, q=-0.4, p=0.3, r=0.35, theta=-0.3, phi=0.2, psi=0.1)


@pytest.fixture(scope="module")
def heli():
    return load_nonlinear()


@pytest.fixture(scope="module")
def hover(heli):
    return trim(heli, 0.0)


@pytest.fixture(scope="module")
def model():
    """The consistent design model: the nonlinear model's own hover linearisation."""
    return hover_linear_model()


@pytest.fixture
def comp(model, hover, heli):
    """Built per test: mutation testing maps the constructor to every test that calls it."""
    return KinematicCompensation(model, hover.x[K["theta"]], hover.x[K["phi"]], heli.g)


def test_the_remainders_are_the_rigid_body_terms_beyond_their_hover_linearisation(heli, hover, comp):
    """Against the nonlinear model with rotor and airframe off (rigid body and gravity alone), by central differences.

    Its u, v, w and heading rates minus their value and first-order expansion at the trim are the compensation's
    remainders plus the rotation terms it leaves out (``r v - q w``, ``p w``, ``-p v``) and ``-r u``, which it takes
    from the reference (module docstring).
    """
    body = replace(heli, rotor=False, airframe=False)

    def rates(x: np.ndarray) -> np.ndarray:
        return linear_derivative(body, x[None], np.zeros(4))[0][[K["u"], K["v"], K["w"], K["psi"]]]

    h = 1e-5
    J = np.column_stack([(rates(hover.x + h * e) - rates(hover.x - h * e)) / (2.0 * h) for e in np.eye(11)])
    x = MANOEUVRE
    remainder = rates(hover.x + x) - rates(hover.x) - J @ x
    u, v, w, p, q, r = (x[K[n]] for n in ("u", "v", "w", "p", "q", "r"))
    left_out = np.array([r * v - q * w, p * w - r * u, -p * v, 0.0])
    # the difference quotient's rounding (eps |f| / h, |f| <= 2 g) and truncation (h^2 |f'''| / 6, |f'''| <= g), per
    # entry of J, times |x|_1
    tol = 10.0 * (EPS * 2.0 * heli.g / h + h * h * heli.g) * np.abs(x).sum()
    np.testing.assert_allclose(comp.remainders(x[None])[0] + left_out, remainder, rtol=0.0, atol=tol)
    assert np.abs(remainder).min() > 1e3 * tol  # every remainder is there to cancel


def test_the_offsets_vanish_at_the_trim_with_a_zero_jacobian(comp):
    """Zero at the hover trim; central differences of width h there are within h^2 of 0: second order by construction.

    The same differences at the manoeuvre are of order one (the offsets are not trivially zero), and with a base
    attitude the gravity remainder at that attitude is taken away: zero at a state with it and no rates.
    """

    def both(x: np.ndarray, base: np.ndarray | None = None) -> np.ndarray:
        return np.concatenate(comp.offsets(x[None], base), axis=1)[0]

    assert np.array_equal(both(np.zeros(11)), np.zeros(15))
    h = 1e-3
    slope = np.column_stack([(both(h * e) - both(-h * e)) / (2.0 * h) for e in np.eye(11)])
    # the offsets' third derivatives are gravity's and the heading's over their divisors, below 2 here
    assert np.abs(slope).max() <= 2.0 * h * h
    moving = np.column_stack([(both(MANOEUVRE + h * e) - both(MANOEUVRE - h * e)) / (2.0 * h) for e in np.eye(11)])
    assert np.abs(moving).max() > 0.1
    attitude = _state(theta=-0.2, phi=0.1, u=4.0, v=1.0, w=1.0)
    base = attitude[[K["theta"], K["phi"]]][None]
    assert np.allclose(both(attitude, base), 0.0, rtol=0.0, atol=1e-15)
    assert np.abs(both(attitude)).max() > 1e-3


def test_the_compensated_command_cancels_the_remainder_on_the_nonlinear_model_to_the_neglected_order(heli, hover, comp):
    """On the nonlinear model (rotor on, servos at steady state), the offset command moves w_dot by -N_w, r_dot by 0.

    To the neglected order: the collective's local effectiveness away from hover differs by O(|x|) from the design
    model's, so along x = s d the error left is O(s^3) against N_w = O(s^2): halving s divides the relative error by
    about 2.  The pedal's share holds the collective's yaw torque: without it r_dot would move by O(s^2).
    """

    def rates(x: np.ndarray, du: np.ndarray) -> np.ndarray:
        return linear_derivative(heli, (hover.x + x)[None], hover.inputs + du)[0][[K["w"], K["r"]]]

    relative, scales = [], 0.1 / 2.0 ** np.arange(4)
    for s in scales:
        x = s * MANOEUVRE
        _, du = comp.offsets(x[None])
        moved = rates(x, du[0]) - rates(x, np.zeros(4))
        n_w = comp.remainders(x[None])[0, 2]
        relative.append((abs(moved[0] + n_w) / abs(n_w), abs(moved[1]) / abs(n_w)))
        col_only = du[0] * [0.0, 0.0, 1.0, 0.0]
        yaw_without_pedal = abs(rates(x, col_only)[1] - rates(x, np.zeros(4))[1]) / abs(n_w)
        assert yaw_without_pedal > 0.01  # the pedal's share is needed
    relative = np.array(relative)
    assert np.all(relative < 0.1 * scales[:, None])  # a tenth of s: what is left is of the next order
    assert np.all(relative[2:] < 0.7 * relative[1:-1])  # and it halves with s (a mix of orders at the largest s)


def test_turn_coordination_gives_the_gains_the_bank_of_the_commanded_level_turn(comp, model):
    """A commanded turn r u at trim attitude: the roll offset is r u / A[v, phi], the coordinated bank.

    The measured yaw rate gives none: the turn is the reference's, not the state's.
    """
    x = _state(u=5.0, r=0.2)
    dx, du = comp.offsets(x[None], None, 5.0 * 0.2)
    assert math.isclose(dx[0, K["phi"]], 5.0 * 0.2 / model.A[K["v"], K["phi"]], rel_tol=1e-15)
    assert dx[0, K["phi"]] > 0.0  # banked into a right turn
    assert np.array_equal(du, np.zeros((1, 4)))  # no collective: q u = 0 at level
    assert np.array_equal(comp.offsets(x[None])[0], np.zeros((1, 11)))


def test_the_heading_rate_the_gains_see_is_the_euler_rate(comp, model, hover):
    """At a pitched, banked state the gains' yaw rate times A[psi, r], with q's share, is the Euler heading rate."""
    x = _state(theta=-0.5, phi=0.3, q=0.2, r=0.3)
    dx, _ = comp.offsets(x[None])
    seen = x - dx[0]
    T, F = hover.x[K["theta"]] + x[K["theta"]], hover.x[K["phi"]] + x[K["phi"]]
    euler = (x[K["q"]] * math.sin(F) + x[K["r"]] * math.cos(F)) / math.cos(T)
    linear = model.A[K["psi"], K["q"]] * seen[K["q"]] + model.A[K["psi"], K["r"]] * seen[K["r"]]
    assert math.isclose(linear, euler, rel_tol=0.0, abs_tol=1e-7)  # the design model's A[psi, q]: rounded to 1e-8


def test_tilted_at_rest_the_gains_see_the_tilted_gravity_and_the_collective_cancels_its_vertical_share(
    heli, hover, comp, model
):
    """Tilted at rest, the gains' u and v rates are gravity's, and the collective leaves w's the design model's.

    The design model's u and v rows at the attitude the gains see are gravity's body components; the plant's w rate
    with the collective offset is the design model's.

    Referee: the nonlinear model with rotor and airframe off (rigid body and gravity), its u, v, w rates from the
    trim's. Each row's own offset (A[u, theta], A[v, phi], B[w, col]) closes the gap; the other offsets' entries in
    the row (e.g. A[u, phi], B[w, ped]) see them too, which bounds what is left.
    """
    body = replace(heli, rotor=False, airframe=False)
    x = _state(theta=-0.5, phi=0.35)
    dx, du = comp.offsets(x[None])
    rows = [K["u"], K["v"], K["w"]]
    A, B = model.A[rows], model.B[rows]
    f = linear_derivative(body, np.stack([hover.x + x, hover.x]), np.zeros(4))
    gravity = f[0, rows] - f[1, rows]
    seen = A[:2] @ (x - dx[0])  # the rates the gains' model gives the state they see
    cancelled = gravity[2] + B[2] @ du[0]  # the plant's w rate with the offset command: the design model's
    own = np.abs([A[0, K["theta"]] * dx[0, K["theta"]], A[1, K["phi"]] * dx[0, K["phi"]], B[2, 2] * du[0, 2]])
    cross = np.r_[np.abs(A[:2]) @ np.abs(dx[0]), np.abs(B[2]) @ np.abs(du[0])] - own
    tol = cross + 1e-7  # 1e-7: the design model's central differences
    assert np.all(np.abs(np.r_[seen, cancelled] - np.r_[gravity[:2], A[2] @ x]) <= tol)
    assert np.all(own > 0.1) and np.all(cross < 0.05 * own)  # the offsets close the gap, their cross terms small


def test_the_compensation_is_about_the_model_files_hover_trim(tmp_path, model, hover):
    """Another model file (a heavier airframe: more thrust, another tail-rotor balance) gives that file's trim."""
    data = yaml.safe_load(default_model_path().read_text(encoding="utf-8"))
    data["physical"]["mass"]["value"] *= 1.3
    path = tmp_path / "heavy.yaml"
    path.write_text(yaml.safe_dump(data))
    heavy = trim(load_nonlinear(path), 0.0)
    on = kinematics_from_params(validate({"kinematic_compensation": True, "model_file": str(path)}), model)
    assert (on.theta0, on.phi0) == (heavy.x[K["theta"]], heavy.x[K["phi"]])
    assert abs(on.phi0 - hover.x[K["phi"]]) > 1e-3


def test_a_design_model_without_a_divisor_is_refused(hover, heli):
    """An entry the offsets divide by that is zero is named, and the parameter too."""
    packaged = load_model()
    B = packaged.B.copy()
    B[K["w"], 2] = 0.0
    with pytest.raises(ValueError, match=r"B\[w, col\]"):
        KinematicCompensation(replace(packaged, B=B), hover.x[K["theta"]], hover.x[K["phi"]], heli.g)
    with pytest.raises(ConfigError, match=r"'kinematic_compensation': .*B\[w, col\]"):  # the parameter's message
        kinematics_from_params(validate({"kinematic_compensation": True}), replace(packaged, B=B))


def _gains(rng: np.random.Generator, n_eta: int = 0) -> tuple[np.ndarray, np.ndarray]:
    return rng.normal(0.0, 0.05, (4, 11 + n_eta + 4)), rng.normal(0.0, 0.05, (4, 4))


def _constant_map(rng: np.random.Generator) -> TrimMap:
    """A trim map whose trims are all one (a cubic spline through equal values is that value): the same everywhere."""
    x, inputs = rng.normal(0.0, 0.1, 11), rng.normal(0.0, 0.1, 4)
    axes = (np.linspace(-8.0, 8.0, 5), np.zeros(1), np.zeros(1))
    return TrimMap(axes, np.tile(x, (5, 1, 1, 1)), np.tile(inputs, (5, 1, 1, 1)))


def test_the_law_adds_the_offsets_beyond_the_scheduled_trim_and_its_one_loop_step_is_the_batch_step(comp, model, rng):
    """raw(trim + compensation) - raw(trim) = du - K_x dx of the compensation at the scheduled trim attitude.

    The schedule's trim attitude is the map's; step_one is step at N = 1 bit for bit (replica fed u - du, some steps
    clipping, one overflowing), without a warning.
    """
    trim_map = _constant_map(rng)
    schedule = TrimSchedule(trim_map, model, TRACKED)
    r = np.array([[4.0, 1.0, 1.5, 0.2], [2.0, 0.5, -1.0, -0.1]])
    dx_t, _ = schedule.offsets(r)
    np.testing.assert_allclose(
        schedule.attitude(r, dx_t), trim_map.x[0, 0, 0, [K["theta"], K["phi"]]][None].repeat(2, 0), atol=1e-15
    )
    Kg, L = _gains(rng)
    plain = ControlLaw(Kg, L, IDX, 0.01, np.zeros(4), (0,), None, (3, 10), schedule)
    both = ControlLaw(Kg, L, IDX, 0.01, np.zeros(4), (0,), None, (3, 10), schedule, comp)
    s_plain, s_both = plain.start(2), both.start(2)
    for _ in range(4):
        x = rng.normal(0.0, 0.2, (2, 11))
        a, b = plain.step(s_plain, x, r), both.step(s_both, x, r)
        dx, du = comp.offsets(b.x, schedule.attitude(r - np.column_stack([np.zeros((2, 3)), s_both.origin]), dx_t))
        np.testing.assert_allclose(b.raw - a.raw, du - dx @ Kg[:, :11].T, rtol=0.0, atol=1e-14)
        np.testing.assert_allclose(b.trim - a.trim, du, rtol=0.0, atol=1e-15)
    act = ActuatorModel(np.array([36.0, 36.0, 36.0, 44.0]), np.array([0.5, 0.5, 0.5, 0.6]), actuator_delay=0.03)
    replica = ActuatorReplica(model, act, 0.01)
    Kg, L = _gains(rng, replica.A.shape[0])
    for trim_schedule in (None, schedule):
        law = ControlLaw(Kg, L, IDX, 0.01, np.zeros(4), (0,), replica, (3, 10), trim_schedule, comp)
        assert_one_loop_step_is_batch_step(law, rng, 10, replica)


def _delayed_replica(model, delay: float = 0.03, computation: float = 0.01) -> ActuatorReplica:
    act = ActuatorModel(
        np.array([36.0, 36.0, 36.0, 44.0]),
        np.array([0.5, 0.5, 0.5, 0.6]),
        actuator_delay=delay,
        computation_delay=computation,
    )
    return ActuatorReplica(model, act, 0.01)


def test_the_prediction_is_the_design_closed_loop_one_transport_delay_on(comp, model, rng):
    """M z + G r is what h periods of the law itself (no compensation) on the sampled design plant add to x.

    The referee steps the plant ``[x; eta]`` of ``sampled_plant`` under ``ControlLaw.step`` (taps at lags 0 and 2,
    the reference held since before the first command), the law's own replica being the plant's servo and delay
    states; h = 37 ms / 10 ms rounded, 4, so the first command of the four reaches the airframe for 3 ms and the gains
    count (G is not zero). No command clips (gains and states small), so eq. 4 is linear along the way.
    """
    assert _delayed_replica(model).delay_periods == 4  # 40 ms
    assert _delayed_replica(model, 0.022).delay_periods == 3  # 32 ms
    replica = _delayed_replica(model, 0.027)
    assert replica.delay_periods == 4
    n, n_eta = 11, replica.A.shape[0]
    Kg = rng.normal(0.0, 0.02, (4, n + n_eta + 4))
    L = rng.normal(0.0, 0.02, (4, 8))
    plain = ControlLaw(Kg, L, IDX, 0.01, np.zeros(4), (0, 2), replica)
    law = replace(plain, kinematics=comp)
    assert plain._prediction is None  # no compensation: no prediction
    M, G = law._prediction
    for _ in range(3):
        s = plain.start(1)
        x, r = rng.normal(0.0, 0.1, n), rng.normal(0.0, 1.0, 4)
        s.eta[0], s.xi[0] = rng.normal(0.0, 0.1, n_eta), rng.normal(0.0, 0.3, 4)
        z = np.concatenate([x, s.eta[0], s.xi[0]])
        x_k = x.copy()
        for _ in range(4):
            eta = s.eta[0].copy()
            out = plain.step(s, x_k[None], r[None])
            assert not out.saturated.any()
            x_k = replica.A_w[:n] @ np.concatenate([x_k, eta]) + replica.B_w[:n] @ out.u[0]
        # h products on each side, each rounding by a few eps of its rows' absolute sums (measured: < 0.4 of this)
        scale = np.abs(M).sum(axis=1) * np.abs(z).max() + np.abs(G).sum(axis=1) * np.abs(r).max()
        np.testing.assert_allclose(M @ z + G @ r, x_k - x, rtol=0.0, atol=10 * 4 * EPS * scale.max())
        assert np.abs(G @ r).max() > 1e6 * EPS * scale.max()


def test_the_law_takes_the_offsets_at_the_predicted_state_and_none_without_a_delay(comp, model, rng):
    """With a delayed replica the offsets are the compensation's at x + M [x - dx_trim; eta; xi] + G r, not at x.

    raw(compensated) - raw(plain) = du - K_x dx there, which differs from the offsets at the measured state, with
    and without a trim schedule (whose state offset the prediction starts from and whose trim attitude the
    offsets are taken beyond); a replica without delay (servos only) predicts nothing: the offsets at x.
    """
    schedule = TrimSchedule(_constant_map(rng), model, TRACKED)
    cases = [(_delayed_replica(model, 0.027), True, None), (_delayed_replica(model, 0.027), True, schedule)]
    for replica, predicted, trim_schedule in [*cases, (_delayed_replica(model, 0.0, 0.0), False, None)]:
        Kg, L = _gains(rng, replica.A.shape[0])
        plain = ControlLaw(Kg, L, IDX, 0.01, np.zeros(4), (0,), replica, None, trim_schedule)
        law = replace(plain, kinematics=comp)
        assert (law._prediction is not None) is predicted
        s_plain, s_law = plain.start(2), law.start(2)
        for _ in range(3):
            x = MANOEUVRE + rng.normal(0.0, 0.05, (2, 11))
            r = np.array([[4.0, 1.0, 1.5, 0.0]]).repeat(2, 0)
            dx_t, base = np.zeros((2, 11)), None
            if trim_schedule is not None:
                dx_t = trim_schedule.offsets(r)[0]
                base = trim_schedule.attitude(r, dx_t)
            z = np.concatenate([x - dx_t, s_law.eta, s_law.xi], axis=1)
            a, b = plain.step(s_plain, x, r), law.step(s_law, x, r)
            at = x + z @ law._prediction[0].T + r @ law._prediction[1].T if predicted else x
            dx, du = comp.offsets(at, base)
            np.testing.assert_allclose(b.raw - a.raw, du - dx @ Kg[:, :11].T, rtol=0.0, atol=1e-14)
            if predicted:
                dx0, du0 = comp.offsets(x)
                assert np.abs(du - du0).max() > 1e-3 and np.abs(dx - dx0).max() > 1e-3
            s_plain.eta, s_plain.xi = s_law.eta.copy(), s_law.xi.copy()  # one replica and integrators for both


def test_the_law_takes_the_commanded_turn_from_the_two_newest_heading_references(comp, model, rng):
    """raw(compensated) - raw(plain) = du - K_x dx of the offsets with turn = wrap(psi_k - psi_{k-1}) / dt u_ref.

    The heading reference crosses pi (a wrapped sample is 0.02 rad on, not 2 pi back); the first command has no
    sample before it (no turn); without a tracked heading there is none either.
    """
    Kg, L = _gains(rng)
    dt = 0.01
    headings = [3.10, 3.12, 3.14, wrap_angle(3.16), wrap_angle(3.18)]
    for psi, expect_turn in (((3, 10), True), (None, False)):
        plain = ControlLaw(Kg, L, IDX, dt, np.zeros(4), (0,), None, psi)
        law = replace(plain, kinematics=comp)
        s_plain, s_law = plain.start(1), law.start(1)
        turns = []
        for k, heading in enumerate(headings):
            x = MANOEUVRE + rng.normal(0.0, 0.05, 11)
            r = np.array([[4.0 + 0.1 * k, 1.0, 1.5, heading]])
            a, b = plain.step(s_plain, x[None], r), law.step(s_law, x[None], r)
            turn = 0.0 if k == 0 or not expect_turn else 0.02 / dt * r[0, 0]  # the wrapped step too
            turns.append(turn)
            dx, du = comp.offsets(b.x, None, turn)
            np.testing.assert_allclose(b.raw - a.raw, du - dx @ Kg[:, :11].T, rtol=0.0, atol=1e-12)
            s_plain.xi = s_law.xi.copy()
        assert bool(max(turns) > 5.0) is expect_turn  # 2 rad/s at 4 m/s and more


def test_compensation_is_off_by_default_and_on_from_the_parameter_about_the_hover_trim(model, hover):
    """The default builds none and the controller's law has none; on, it is taken about the model file's hover trim."""
    assert kinematics_from_params(validate({}), model) is None
    assert Controller(model, 0.01).kinematics is None
    on = kinematics_from_params(validate({"kinematic_compensation": True}), model)
    assert (on.theta0, on.phi0) == (hover.x[K["theta"]], hover.x[K["phi"]])
    ctrl = Controller(model, 0.01, kinematics=on)
    assert ctrl.set_gains(*_gains(np.random.default_rng(0)), TRACKED) and ctrl.law.kinematics is on


def test_a_campaign_refuses_the_compensation(tmp_path, capsys):
    """The batched law flies without it: heli-lmi campaign says so and exits with the configuration error."""
    config = tmp_path / "config.yaml"
    config.write_text(yaml.safe_dump({"/**": {"ros__parameters": {"kinematic_compensation": True}}}))
    assert cli.main(["campaign", "--config", str(config)]) == 2
    assert "'kinematic_compensation' is not in campaigns" in capsys.readouterr().err


@pytest.mark.slow
def test_a_run_with_the_compensation_replays_exactly(tmp_path):
    """The run's controller (with the compensation) is the one replay rebuilds from the same config: difference 0."""
    values = {"plant_model": "nonlinear", "duration": 3.0, "kinematic_compensation": True}
    assert_replays_exactly_and_not_without(tmp_path, values, {"kinematic_compensation": False}, 1e-6)


@pytest.mark.slow
def test_the_option_keeps_control_in_turbulence_where_the_measured_turn_lost_it():
    """Moderate turbulence and odometry noise, seed 8, 500 Hz: no command beyond +-1 (peak 0.62).

    With v's -r u from the measured yaw rate the same run clipped 1262 of its 2001 commands (peak |u| 798): the
    gusts' yaw rate fed into the roll the gains see (doc/nonlinear.md, benchmarks/bench_kinematic_turbulence.py).
    """
    values = {
        "sim_rate": 500.0,
        "design_model": "nonlinear_hover",
        "plant_model": "nonlinear",
        "trim_feedforward": True,
        "kinematic_compensation": True,
        "turbulence_level": "moderate",
        "turbulence_seed": 8,
        "odom_noise_std": [0.05, 0.05, 0.05, 0.01, 0.01, 0.01, 0.005, 0.005, 0.005],
        "odom_noise_seed": 8,
    }
    summary = run_closed_loop(validate(values)).summary
    assert summary["clipped_samples"] == 0
    assert max(summary["peak_abs_command"].values()) < 1.0


@pytest.mark.slow
def test_on_the_nonlinear_paper_run_the_options_improve_every_channel_and_beat_the_lqi_of_the_loop_that_flies():
    """Consistent design, paper scenario on the nonlinear plant at 500 Hz: ∫(e/c)² and peak |e|/c of every channel.

    Trim feedforward + compensation against neither (at 1 kHz: ∫ u 3.6e-3 against 4.2e-3, v 2.6e-3 / 3.7e-2,
    w 1.1e-3 / 5.7e-2, psi 1.6e-3 / 3.3e-2), and against the LQI of the loop that flies with the same options
    (0.75, 0.85, 0.27, 1.5: the LQI has no reference feedforward; benchmarks/bench_nonlinear_loop.py).
    """
    base = {"sim_rate": 500.0, "design_model": "nonlinear_hover", "plant_model": "nonlinear"}
    options = {"trim_feedforward": True, "kinematic_compensation": True}
    design = build_design(validate(base))
    lmi = run_synthesis(design, arbitrary_references=False)
    lqi = certify_gains(design, flying_lqi(design), arbitrary_references=False)
    assert lmi[0].ok and lqi[0].ok
    best, plain, other = (
        run_closed_loop(validate(values), None, design, gains).summary["tracking"]
        for values, gains in (({**base, **options}, lmi), (base, lmi), ({**base, **options}, lqi))
    )
    for n in design.system.tracked:
        for key in ("ise_norm_s", "peak_error_norm"):
            assert best[n][key] < plain[n][key] and best[n][key] < other[n][key], (n, key)
