"""The loop that flies: servos, delays and sampling in the design and in every certificate."""

from __future__ import annotations

import json
import math
from dataclasses import replace

import numpy as np
import pytest

from heli_lmi_ros import cli
from heli_lmi_ros.bag.messages import MsgFactory, gains_from_msg
from heli_lmi_ros.certify.continuous import HINF_RTOL
from heli_lmi_ros.certify.flying import DELAY_TOL, FlyingSpec, corner_certificates
from heli_lmi_ros.certify.sampled import (
    fir_closed_loop,
    fir_hinf_norm,
    flying_loop,
    sampled_hinf_norm,
    spectral_radius,
    step_set,
)
from heli_lmi_ros.core.linalg import zoh
from heli_lmi_ros.core.reference import ReferenceModel
from heli_lmi_ros.design.lqi import flying_lqi
from heli_lmi_ros.model.actuators import IDEAL_PARAMS, ActuatorModel, ActuatorUncertainty
from heli_lmi_ros.pipeline import build_design, certify_gains, decide_status, run_synthesis
from heli_lmi_ros.runtime.controller import Controller
from heli_lmi_ros.runtime.plant import Plant
from heli_lmi_ros.settings import validate
from heli_lmi_ros.sim.embedded import run_closed_loop


def _C_t(design) -> np.ndarray:
    return design.system.C_t[:, : design.model.A.shape[0]]


def test_ideal_loop_gains_are_unstable_with_the_servos(tracking):
    """Today's gains (the continuous design of the ideal loop) with the X-Cell servos: unstable, reported."""
    design, gains, _ = tracking
    servos = ActuatorModel(
        omega=np.array([36.0, 36.0, 36.0, 44.0]),
        damping=np.array([0.5, 0.5, 0.5, 0.6]),
        actuator_delay=0.0,
        computation_delay=0.0,
        rate_limit=np.zeros(4),
    )
    # continuous time, no delay: [x; s; xi] closed by u = K [x; xi] + L r
    A_p, B_p = servos.plant(design.model.A, design.model.B)
    n, ns, p = design.model.A.shape[0], A_p.shape[0], design.system.p
    C_t = _C_t(design)
    A_cl = np.zeros((ns + p, ns + p))
    A_cl[:ns, :ns] = A_p
    A_cl[:ns, :n] += B_p @ gains.K[:, :n]
    A_cl[:ns, ns:] = B_p @ gains.K[:, n:]
    A_cl[ns:, :n] = -C_t
    assert np.linalg.eigvals(A_cl).real.max() > 1.0  # the issue measured +4.97 1/s
    # the certificates of the loop that flies say so, and the status names the rate and the delay
    flying = build_design(validate({"actuator_delay": 0.0, "computation_delay": 0.0}))
    assert not flying.loop.actuator.is_ideal
    g = replace(gains, status="optimal", reason="")
    flying = replace(flying, system=design.system, loop=replace(flying.loop, replica=False))
    g, certs = certify_gains(flying, g, arbitrary_references=False)
    assert certs["flying_loop"]["spectral_radius"] > 1.0
    assert g.status == "uncertified"
    assert "not certified on the loop that flies at 100 Hz with 0 ms of delay: flying_stable" in g.reason


def test_the_ideal_loop_is_todays_loop(tracking):
    """Ideal actuators, no delay: the continuous design, and a flying loop that is its exact ZOH sample."""
    design, gains, _ = tracking
    assert design.system.Ts == 0.0 and not design.sampled and design.loop.actuator.is_ideal
    loop = design.loop.loop(gains.K, gains.L, _C_t(design))
    n = design.model.A.shape[0]
    Phi, Gamma = zoh(design.model.A, design.model.B, design.loop.Ts)
    np.testing.assert_array_equal(loop.A[:n, :n], Phi)
    np.testing.assert_array_equal(loop.B[:n], Gamma)
    assert loop.A.shape[0] == n + design.system.p  # no servo, buffer or replica states


def test_10_hz_is_not_certified_and_says_where(tmp_path, capsys):
    cfg = tmp_path / "slow.yaml"
    cfg.write_text("/**:\n  ros__parameters:\n    control_rate: 10.0\n    sim_rate: 1000.0\n")
    assert cli.main(["synth", "--config", str(cfg)]) == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1
    assert "uncertified" in err[0] and "at 10 Hz with 130 ms of delay" in err[0]


def test_50_hz_with_a_period_of_computation_delay(tracking):
    """Ideal-loop gains at 50 Hz with one period of computation delay: spectral radius > 1 (issue: 1.05).

    The design made on that loop is certified there, every margin included.
    """
    design, gains, _ = tracking
    timer = ActuatorModel.ideal(4)
    timer = replace(timer, computation_delay=0.02)
    spec = FlyingSpec(design.model, timer, 0.02, design.loop.requirements, replica=False)
    assert spectral_radius(spec.loop(gains.K, gains.L, _C_t(design)).closed) > 1.0
    d50 = build_design(validate({"control_rate": 50.0, "servo_omega": [0.0], "actuator_delay": 0.0}))
    assert d50.sampled and d50.loop.actuator.delay == pytest.approx(0.02)
    g50, c50 = run_synthesis(d50, arbitrary_references=False)
    assert g50.status == "certified", g50.reason
    assert c50["flying_loop"]["spectral_radius"] < 1.0
    assert all(v["passed"] for v in c50["flying_checks"].values())


def test_default_design_meets_the_requirements_on_the_loop_that_flies(flying):
    design, gains, certs = flying
    f, req = certs["flying_loop"], design.loop.requirements
    assert gains.status == "certified"
    assert design.sampled and gains.lags[0] == 0 and len(gains.lags) > 1
    lat = f["margins"]["loop_at_a_time"].values()
    assert min(v["gain_margin_up_db"] for v in lat) >= req.gain_db
    assert max(v["gain_margin_down_db"] for v in lat) <= -req.gain_db
    assert min(v["phase_margin_deg"] for v in lat) >= req.phase_deg
    assert f["margins"]["disk"]["gain_margin_db"] >= req.disk_gain_db
    assert f["margins"]["extra_delay_s"] >= req.delay
    assert max(f["step_set_bound"]) <= gains.authority_margin
    # the certificates are the design's own at 100 Hz with 30 ms + one period of delay
    assert f["control_rate_hz"] == 100.0 and f["delay_s"] == pytest.approx(0.04)


def test_paper_scenario_on_the_loop_that_flies_meets_the_tracking_goals(flying):
    """Issue 14's goals, simulated with servos and delays; at most half the integral of e^2 of the LQI."""
    design, gains, certs = flying
    params = validate({})
    ours = run_closed_loop(params, None, design, (gains, certs)).summary["tracking"]
    lqi = flying_lqi(design)
    assert lqi.ok
    theirs = run_closed_loop(params, None, design, (lqi, {})).summary["tracking"]
    for ch, limit in (("u", 0.15), ("v", 0.15), ("w", 0.08), ("psi", 0.08)):
        assert ours[ch]["peak_error_norm"] <= limit, ch
        assert ours[ch]["ise_norm_s"] <= 0.01, ch
        assert ours[ch]["ise_norm_s"] <= 0.5 * theirs[ch]["ise_norm_s"], ch


def test_lqi_is_tuned_to_the_same_margins_and_authority(flying):
    design, _, _ = flying
    lqi = flying_lqi(design)
    lqi, certs = certify_gains(design, lqi, arbitrary_references=False)
    failed = [k for k, v in certs["flying_checks"].items() if not v["passed"]]
    assert failed == []
    assert max(certs["flying_loop"]["step_set_bound"]) <= design.tracking.authority_margin


def test_sampled_step_set_is_the_command_of_the_simulated_loop(flying):
    """Plant (exact ZOH, delay line, servos) + Controller (replica, FIR taps) = the sampled loop, at every sample."""
    design, gains, _ = flying
    C_t, Ts = _C_t(design), design.loop.Ts
    ss = step_set(design.loop.loop(gains.K, gains.L, C_t, lags=gains.lags), design.R, design.omega, C_t)
    steps = round(ss.horizon / Ts)
    p, m = C_t.shape[0], 4
    H = np.zeros((steps, m, p))  # command per unit step on each channel
    for j in range(p):
        plant = Plant(design.model, Ts / 4, actuator=design.loop.actuator)
        ctrl = Controller(design.model, Ts, actuator=design.loop.actuator)
        assert ctrl.set_gains(gains.K, gains.L, design.system.tracked, gains.lags)
        refm = ReferenceModel(design.omega, Ts)
        target = np.eye(p)[j]
        for k in range(steps):
            r = refm.r
            refm.step(target)
            ctrl.update_state(plant.x.copy(), k * Ts)
            ctrl.update_flapping(plant.x[[6, 7]], k * Ts)
            ctrl.update_reference(r)
            cmd = ctrl.step(k * Ts)
            H[k, :, j] = cmd.u
            plant.set_command(cmd.u)
            for _ in range(4):
                plant.step()
    Rm12 = np.linalg.inv(np.linalg.cholesky(design.R).T)
    simulated = np.linalg.norm(H @ Rm12, axis=2).max(axis=0)
    # the step set is exact at the samples (its tail bound can only be larger)
    assert np.all(simulated <= ss.command * (1 + 1e-9))
    peak_inside = ss.t_peak < ss.horizon
    np.testing.assert_allclose(simulated[peak_inside], ss.command[peak_inside], rtol=1e-8)


def test_fir_closed_loop_is_the_flying_loop_on_the_design_model(flying):
    """The FIR design closed loop and the flying loop (true plant = replica) move the airframe alike."""
    design, gains, _ = flying
    cl = fir_closed_loop(design.system, gains.K, gains.L, gains.lags)
    loop = design.loop.loop(gains.K, gains.L, _C_t(design), lags=gains.lags)
    n, p = design.model.A.shape[0], design.system.p
    x1, x2 = np.zeros(cl.A.shape[0]), np.zeros(loop.A.shape[0])
    rng = np.random.default_rng(3)
    for _ in range(80):
        r = rng.normal(size=p)
        x1 = cl.A @ x1 + cl.B @ r
        x2 = loop.closed @ x2 + (loop.Br + loop.B @ loop.L) @ r
        np.testing.assert_allclose(x1[:n], x2[:n], rtol=1e-9, atol=1e-12)


def test_gains_message_carries_the_taps():
    f = MsgFactory.rosbags()
    K, L = np.arange(6.0).reshape(2, 3), np.arange(6.0).reshape(2, 3)
    msg = f.gains(K, L, ["a", "b"], ["x", "y", "int_x"], ["x"], (0, 5, 9))
    K2, L2, tracked, lags = gains_from_msg(msg, ["a", "b"], ["x", "y"])
    np.testing.assert_array_equal(K2, K)
    np.testing.assert_array_equal(L2, L)
    assert tracked == ["x"] and lags == (0, 5, 9)


def test_controller_taps_use_the_reference_history():
    """u = sum_j L_j r_{k - lag_j}: a reference step shows in the command lag_j periods later, once per tap."""
    from heli_lmi_ros.model.hover import load_model

    model = load_model()
    ctrl = Controller(model, 0.01)
    n, m = model.A.shape[0], model.B.shape[1]
    L = np.zeros((m, 3))
    L[0] = [1.0, 10.0, 100.0]  # lon: taps at lags 0, 2, 5 on one tracked state (u)
    assert ctrl.set_gains(np.zeros((m, n + 1)), L, ["u"], (0, 2, 5))
    assert not ctrl.set_gains(np.zeros((m, n + 1)), L, ["u"], (0, 5, 2))  # lags must increase
    assert ctrl.set_gains(np.zeros((m, n + 1)), L, ["u"], (0, 2, 5))
    out = []
    for k in range(8):
        ctrl.update_state(np.zeros(n), k * 0.01)
        ctrl.update_reference(np.array([0.0 if k < 1 else 0.001]))
        out.append(ctrl.step(k * 0.01).u[0])
    # the history starts as the first reference (held since before the gains)
    expected = [0.0, 0.001, 0.001, 0.011, 0.011, 0.011, 0.111, 0.111]
    np.testing.assert_allclose(out, expected, rtol=1e-12)


def test_delay_margin_is_where_the_loop_goes_unstable():
    """The extra common delay reported is the first one (to the bisection's tolerance) that destabilises."""
    design = build_design(validate({"control_rate": 50.0, "feedforward_lags": [0.0]}))
    gains, certs = run_synthesis(design, arbitrary_references=False)
    mg = certs["flying_loop"]["margins"]
    C_t, spec = _C_t(design), design.loop
    if mg["extra_delay_is_lower_bound"]:  # stable over the whole range searched
        assert spectral_radius(spec.feedback(gains.K, C_t, mg["extra_delay_s"]).closed) < 1.0
    else:
        d, tol = mg["extra_delay_s"], DELAY_TOL
        assert spectral_radius(spec.feedback(gains.K, C_t, d).closed) >= 1.0
        assert spectral_radius(spec.feedback(gains.K, C_t, d - 2 * tol).closed) < 1.0
    assert gains.lags == (0,)


@pytest.mark.parametrize("params", [{"design": "robust"}])
def test_robust_design_needs_the_ideal_loop(params):
    from heli_lmi_ros.errors import ConfigError

    with pytest.raises(ConfigError, match="servo_omega"):
        build_design(validate(params))
    assert build_design(validate({**params, **IDEAL_PARAMS})).loop.actuator.is_ideal


def test_fir_norm_sweep_agrees_with_the_hamiltonian_iteration_on_the_whole_state(flying):
    """The sweep of the FIR design's ||T_rz||inf equals BBBS on the closed loop with its history states."""
    design, gains, certs = flying
    norm, w, method = fir_hinf_norm(design.system, gains.K, gains.L, gains.lags)
    ref, w_ref = sampled_hinf_norm(fir_closed_loop(design.system, gains.K, gains.L, gains.lags), design.loop.Ts)
    assert "sweep" in method and certs["hinf_norm"] == norm
    # BBBS is accurate to 2 HINF_RTOL (relative); the sweep is a lower bound of the true norm
    assert ref <= norm * (1 + 2 * HINF_RTOL) and norm <= ref * (1 + 2 * HINF_RTOL)
    assert w == pytest.approx(w_ref, rel=1e-4)


def test_synth_json_reports_the_margins_and_the_loop(capsys):
    assert cli.main(["synth", "--json"]) == 0
    rep = json.loads(capsys.readouterr().out)
    c = rep["certificates"]
    assert c["margins"] == c["flying_loop"]["margins"]
    assert set(c["margins"]["loop_at_a_time"]) == {"lon", "lat", "col", "ped"}
    for v in c["margins"]["loop_at_a_time"].values():
        assert {"gain_margin_up_db", "gain_margin_down_db", "phase_margin_deg", "crossover_rad_s"} <= set(v)
    assert {"gain_margin_db", "phase_margin_deg", "alpha"} <= set(c["margins"]["disk"])
    assert c["flying_loop"]["control_rate_hz"] == 100.0 and rep["feedforward_lags"] == [0, 5, 10, 20, 40]
    assert all(v["passed"] for v in c["flying_checks"].values())


def test_a_servo_rate_limit_is_designed_for_and_certified():
    """With 3 /s of servo rate the design tightens its authority until the rigorous rate bound holds."""
    design = build_design(validate({"servo_rate_limit": [3.0]}))
    gains, certs = run_synthesis(design, arbitrary_references=False)
    f = certs["flying_loop"]
    assert gains.status == "certified", gains.reason
    assert max(f["step_set_servo_rate"]) <= 3.0
    assert certs["flying_checks"]["flying_servo_rate_within_limit"]["passed"]


def test_a_heading_reference_across_pi_is_no_step_for_the_taps():
    """A reference heading wrapped from +pi to -pi moves the FIR taps as the continuous heading does."""
    from heli_lmi_ros.model.hover import load_model

    model = load_model()
    n, m = model.A.shape[0], model.B.shape[1]
    out = {}
    for wrapped in (False, True):
        ctrl = Controller(model, 0.01)
        L = np.zeros((m, 2))
        L[3] = [1.0, -1.0]  # pedal: r_psi now minus r_psi 2 periods ago
        assert ctrl.set_gains(np.zeros((m, n + 1)), L, ["psi"], (0, 2))
        cmds = []
        for k in range(6):
            psi = 3.1 + 0.02 * k  # crosses pi at k = 3
            r = math.remainder(psi, math.tau) if wrapped else psi
            ctrl.update_state(np.zeros(n), k * 0.01)
            ctrl.update_reference(np.array([r]))
            cmds.append(ctrl.step(k * 0.01).u[3])
        out[wrapped] = np.array(cmds)
    np.testing.assert_allclose(out[True], out[False], atol=1e-12)
    assert np.abs(out[True]).max() < 0.05  # 0.04 rad over two periods, not 2 pi


#: Checks whose limit is an upper bound (the rest are lower bounds): the worst corner is the largest value.
_AT_MOST = {"flying_stable", "flying_step_set_within_authority", "gain_margin_down"}


def _corners(flying, unc: ActuatorUncertainty) -> tuple[object, dict]:
    """Return the status the default gains' corner certificates decide (the fixture's others kept), and those."""
    design, gains, certs = flying
    spec = design.loop
    ac = corner_certificates(
        spec,
        unc.corners(spec.actuator),
        unc.delay_range,
        gains.K,
        gains.L,
        _C_t(design),
        design.R,
        design.omega,
        gains.lags,
        gains.authority_margin,
    )
    certs = {**certs, "actuator_corners": ac}
    return decide_status(gains, certs, (), replace(design, actuator_uncertainty=unc)), ac


def test_the_actuator_corners_are_certified_with_the_nominal_replica(flying):
    """Each corner is the loop with that plant actuator and the design's replica; the worst corner of each check.

    Referees: the spectral radius of :func:`sampled.flying_loop` built directly at each corner (a replica with the
    corner's servos instead gives another one, so the test tells them apart); the delay range, covered by the
    extra-delay margin at lo, against the spectral radius on a 2.5 ms grid over [lo, hi + margin_delay].
    """
    design, gains, _ = flying
    unc = ActuatorUncertainty(0.2, (0.02, 0.05))
    out, ac = _corners(flying, unc)
    C_t, spec = _C_t(design), design.loop
    assert out.status == "uncertified" and "not certified at the actuator corners (nominal airframe)" in out.reason
    assert not ac["all_passed"] and "corner servo_omega_factor=0.8,actuator_delay=0.05" in out.reason
    rows = ac["corners"]
    assert list(rows) == [label for label, _ in unc.corners(spec.actuator)]
    for label, act in unc.corners(spec.actuator):
        loop = flying_loop(design.model, act, spec.actuator, spec.Ts, C_t, gains.K, gains.L, gains.lags)
        assert rows[label]["spectral_radius"] == spectral_radius(loop.closed)
        assert rows[label]["actuators"] == act.describe()
        own = replace(spec.actuator, omega=act.omega)  # the replica with the corner's servos, the nominal delay
        other = flying_loop(design.model, act, own, spec.Ts, C_t, gains.K, gains.L, gains.lags)
        assert abs(spectral_radius(other.closed) - rows[label]["spectral_radius"]) > 1e-6
        if act.actuator_delay != 0.02:  # the range is covered from its lower end
            assert "flying_delay_range_covered" not in rows[label]["checks"]
        else:
            covered = rows[label]["checks"]["flying_delay_range_covered"]
            assert covered["passed"] and covered["limit"] == 0.05 - 0.02 + spec.requirements.delay
            for d in np.arange(0.02, 0.05 + spec.requirements.delay + 1e-9, 0.0025):
                grid = replace(spec, plant_actuator=replace(act, actuator_delay=d))
                assert spectral_radius(grid.feedback(gains.K, C_t).closed) < 1.0
    for name, worst in ac["worst"].items():
        values = [r["checks"][name]["value"] for r in rows.values() if name in r["checks"]]
        assert worst["value"] == (max(values) if name in _AT_MOST else min(values))
        assert worst["passed"] == all(r["checks"][name]["passed"] for r in rows.values() if name in r["checks"])
    assert not ac["worst"]["phase_margin"]["passed"] and ac["worst"]["flying_stable"]["passed"]
    # both lower ends are stable past the 0.1 s searched: on a tie the first corner is the worst
    assert ac["worst"]["flying_delay_range_covered"]["corner"] == "servo_omega_factor=0.8,actuator_delay=0.02"
    assert ac["covers"].startswith("the actuator corners at the nominal airframe; the delay range exactly")
    assert ac["covers"].endswith("the servo bandwidth between its corners: checked at them only")
    assert "actuator_corners" not in flying[2]  # off by default: the default certificates have none


def test_a_delay_range_the_design_meets_at_both_ends_is_certified(flying, capsys, tmp_path):
    """[20, 30] ms around the default 30 ms: the corner at 20 ms passes too; ``heli-lmi synth`` prints both."""
    out, ac = _corners(flying, ActuatorUncertainty(0.0, (0.02, 0.03)))
    assert out.status == "certified" and ac["all_passed"], out.reason
    assert list(ac["corners"]) == ["actuator_delay=0.02", "actuator_delay=0.03"]
    cfg = tmp_path / "delay.yaml"
    cfg.write_text("/**:\n  ros__parameters:\n    uncertainty_actuator_delay: [0.02, 0.03]\n", encoding="utf-8")
    assert cli.main(["synth", "--config", str(cfg)]) == 0
    text = capsys.readouterr().out
    assert "actuator corners (2, nominal airframe), all passed: True" in text
    assert "flying_delay_range_covered" in text and "at actuator_delay=0.02" in text


def test_a_servo_factor_alone_has_no_delay_range_to_cover(flying):
    """+-5 % on omega: two corners, each with the nominal loop's checks and no delay-range check."""
    out, ac = _corners(flying, ActuatorUncertainty(0.05))
    assert list(ac["corners"]) == ["servo_omega_factor=0.95", "servo_omega_factor=1.05"]
    assert all("flying_delay_range_covered" not in r["checks"] for r in ac["corners"].values())
    assert set(ac["corners"]["servo_omega_factor=1.05"]["checks"]) == set(flying[2]["flying_checks"])
    # the design fills its authority margin on the nominal servos: 5 % slower ones pass it
    assert out.status == "uncertified" and not ac["all_passed"]
    assert "flying_step_set_within_authority" in out.reason and "corner servo_omega_factor=0.95)" in out.reason
