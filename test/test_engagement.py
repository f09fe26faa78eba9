"""Engage / hold of the reference generator: modes, refusals, relative headings, bumpless changes, the loop."""

from __future__ import annotations

import numpy as np
import pytest

from heli_lmi_ros.core.reference import ReferenceModel, Scenario, paper_scenario
from heli_lmi_ros.runtime.controller import OK, Controller
from heli_lmi_ros.runtime.engagement import ENGAGED, HOLDING, WAITING, Engagement
from heli_lmi_ros.runtime.law import wrap_angle
from heli_lmi_ros.runtime.plant import Plant

TRACKED = ["u", "v", "w", "psi"]
DT = 0.01
STEP = paper_scenario().targets[0]  # [5, 2, 2, pi/8], the step 1 s after the engagement


def _eng(scenario: Scenario | None = None, engage_on_start: bool = False, tracked=TRACKED) -> Engagement:
    refm = ReferenceModel(np.full(len(tracked), 2.0), DT)
    return Engagement(tracked, refm, paper_scenario() if scenario is None else scenario, engage_on_start, 0.1)


def _state(psi: float = 0.0, u: float = 0.0) -> np.ndarray:
    return np.array([u, 0.0, 0.0, psi])


def _run(e: Engagement, t0: float, seconds: float, psi: float | None = None) -> tuple[np.ndarray, float]:
    """Step ``e`` for ``seconds`` (the vehicle at heading psi, if given, else as last seen); returns (r history, t)."""
    out = []
    t = t0
    for _ in range(round(seconds / DT)):
        if psi is not None:
            e.observe(_state(psi), t)
        out.append(e.step(t))
        t += DT
    return np.array(out), t


def test_nothing_before_the_gains_and_a_state_then_a_hold_in_either_order():
    for order in ("gains_first", "state_first"):
        e = _eng()
        assert e.step(0.0) is None and e.mode == WAITING
        if order == "gains_first":
            e.gains_arrived(0.0)
            assert e.step(0.01) is None and e.source == "waiting for a valid odometry"
            e.observe(_state(3.0), 0.02)
        else:
            e.observe(_state(3.0), 0.0)
            assert e.step(0.01) is None and e.source == "waiting for the gains"
            e.gains_arrived(0.02)
        assert e.mode == HOLDING
        np.testing.assert_array_equal(e.step(0.03), [0.0, 0.0, 0.0, 3.0])


def test_the_hold_is_zero_velocity_at_the_heading_of_its_start():
    e = _eng()
    e.gains_arrived(0.0)
    e.observe(np.array([2.0, -1.0, 0.5, 3.0]), 0.0)  # moving when the hold begins
    r, _ = _run(e, 0.0, 8.0)
    np.testing.assert_allclose(r[0], [2.0, -1.0, 0.5, 3.0])  # from the vehicle's state: no step in r
    np.testing.assert_allclose(r[-1], [0.0, 0.0, 0.0, 3.0], atol=1e-5)  # to hover at the held heading
    assert np.all(r[:, 3] == 3.0)
    assert np.all(np.abs(np.diff(r[:, 0])) < 0.05)  # shaped by the reference models


def test_engage_runs_the_scenario_from_the_engagement_relative_to_its_heading():
    e = _eng()
    e.gains_arrived(0.0)
    _, t = _run(e, 0.0, 3.0, psi=1.0)  # held for 3 s: the scenario's time has not started
    assert e.mode == HOLDING and np.all(e.target == 0.0)
    ok, message = e.engage(t)
    assert ok and e.mode == ENGAGED and "engaged at heading 1.0000 rad" in message
    r, _ = _run(e, t, 12.0, psi=1.0)
    assert np.allclose(r[:95], [0.0, 0.0, 0.0, 1.0])  # nothing moves until 1 s after the engagement
    np.testing.assert_allclose(e.target, STEP)
    np.testing.assert_allclose(r[-1], STEP + np.array([0.0, 0.0, 0.0, 1.0]), atol=1e-3)  # heading: 1.0 + pi/8


def test_refusals_say_why():
    e = _eng()
    ok, message = e.engage(0.0)
    assert not ok and "no gains have arrived" in message
    ok, message = e.hold(0.0)
    assert not ok and "waiting for the gains" in message
    e.gains_arrived(0.0)
    ok, message = e.engage(0.0)
    assert not ok and "no valid odometry yet" in message
    e.observe(_state(), 0.0)
    ok, message = e.hold(0.0)
    assert not ok and message == "not engaged: already holding"
    ok, message = e.engage(0.5)  # the newest odometry is 0.5 s old
    assert not ok and "0.500 s old (> state_timeout 0.1 s)" in message and e.mode == HOLDING
    e.observe(_state(), 0.5)
    assert e.engage(0.55)[0]
    ok, message = e.engage(0.6)
    assert not ok and "already engaged (since t = 0.550 s)" in message
    assert e.hold(0.7)[0] and e.mode == HOLDING


def test_hold_back_holds_the_heading_of_that_moment_and_r_stays_continuous():
    e = _eng()
    e.gains_arrived(0.0)
    e.observe(_state(0.5), 0.0)
    e.engage(0.0)
    r1, t = _run(e, 0.0, 2.0)  # mid-step: r moving toward the targets
    e.observe(_state(0.6), t)  # the vehicle's heading now
    assert e.hold(t)[0] and e.base == pytest.approx(0.6)
    r2, _ = _run(e, t + DT, 10.0)
    assert np.all(np.abs(r2[0] - r1[-1]) < 0.1)  # one step of the models, no jump
    np.testing.assert_allclose(r2[-1], [0.0, 0.0, 0.0, 0.6], atol=1e-4)


def test_headings_stay_continuous_across_pi():
    """Engaged at 3.0, the +pi/8 step goes to 3.39 (not -2.89); a hold there takes the odometry's -2.89 as 3.39."""
    e = _eng()
    e.gains_arrived(0.0)
    e.observe(_state(3.0), 0.0)
    e.engage(0.0)
    r, t = _run(e, 0.0, 12.0)
    assert r[-1][3] == pytest.approx(3.0 + np.pi / 8, abs=1e-3) and np.all(np.abs(np.diff(r[:, 3])) < 0.01)
    e.observe(_state(wrap_angle(3.0 + np.pi / 8)), t)  # the odometry's heading is in (-pi, pi]
    assert e.hold(t)[0]
    assert e.base == pytest.approx(3.0 + np.pi / 8)
    r2, _ = _run(e, t, 1.0)
    assert np.abs(r2[:, 3] - (3.0 + np.pi / 8)).max() < 1e-3
    # re-engaging takes the scenario again, relative to that heading
    t += 1.0
    e.observe(_state(wrap_angle(3.0 + np.pi / 8)), t)
    assert e.engage(t)[0]
    r3, _ = _run(e, t, 12.0)
    assert r3[-1][3] == pytest.approx(3.0 + np.pi / 4, abs=1e-3)


def test_a_small_heading_change_at_engagement_does_not_jump_r():
    e = _eng()
    e.gains_arrived(0.0)
    e.observe(_state(0.0), 0.0)
    r1, t = _run(e, 0.0, 1.0)
    e.observe(_state(0.02), t)  # the hold's small error
    assert e.engage(t)[0] and e.base == pytest.approx(0.02)
    r2 = e.step(t)
    assert r2[3] == pytest.approx(r1[-1][3], abs=1e-12)  # the base moved, r did not


def test_setpoints_only_while_engaged_relative_and_forgotten_on_hold():
    e = _eng()
    e.scenario = None  # no scenario: hover at the engagement heading until a setpoint comes
    e.gains_arrived(0.0)
    e.observe(_state(-1.0), 0.0)
    assert not e.offer_setpoint(np.array([1.0, 0.0, 0.0, 0.5]))
    assert e.rejected == {"setpoint_not_engaged": 1}
    assert e.engage(0.0)[0] and e.source == "engaged: hover (no scenario)"
    assert not e.offer_setpoint(np.array([1.0, 0.0, np.nan, 0.5])) and e.rejected["setpoint_invalid"] == 1
    assert e.offer_setpoint(np.array([1.0, 0.0, 0.0, 0.5])) and e.source == "engaged: setpoint"
    r, t = _run(e, 0.0, 10.0)
    np.testing.assert_allclose(r[-1], [1.0, 0.0, 0.0, -0.5], atol=1e-4)  # -1.0 + 0.5
    assert e.hold(t)[0] and e.setpoint is None
    e.observe(_state(-0.5), t)
    assert e.engage(t)[0] and e.source == "engaged: hover (no scenario)"


def test_engage_on_start_engages_with_the_first_fresh_state():
    e = _eng(engage_on_start=True)
    e.observe(_state(2.0), 0.0)
    e.gains_arrived(1.0)  # the state is 1 s old: holding, not engaged
    assert e.mode == HOLDING
    e.observe(_state(2.0), 1.01)
    assert e.mode == ENGAGED and e.t_engaged == 1.01 and e.base == 2.0
    assert e.hold(1.02)[0]
    e.observe(_state(2.0), 1.03)
    assert e.mode == HOLDING  # only the first engagement is automatic


def test_bad_states_are_dropped_and_counted():
    e = _eng()
    assert not e.observe(np.zeros(3), 0.0)
    assert not e.observe(np.array([0.0, np.inf, 0.0, 0.0]), 0.0)
    assert not e.observe(_state(), float("nan"))
    assert e.observe(_state(), 1.0)
    assert not e.observe(_state(), 0.5)
    assert e.rejected == {"state_wrong_size": 1, "state_non_finite": 2, "state_out_of_order": 1}
    assert e.t_measured == 1.0


def test_without_a_tracked_heading_there_is_no_base():
    e = _eng(scenario=Scenario(np.array([0.0]), np.array([[1.0, 2.0]]), 5.0), tracked=["u", "w"])
    e.gains_arrived(0.0)
    e.observe(np.array([0.0, 0.0]), 0.0)
    assert e.engage(0.0)[0]
    r, _ = _run(e, 0.0, 10.0)
    np.testing.assert_allclose(r[-1], [1.0, 2.0], atol=1e-4)


def test_the_loop_holds_at_psi_3_then_follows_the_steps_across_pi(model, tracking):
    """Engagement + controller core + plant from psi = 3.0, wrapped odometry headings: as in controller.launch.py."""
    design, gains, _ = tracking
    plant = Plant(model, 0.002)
    plant.x[10] = 3.0
    ctrl = Controller(model, DT)
    e = Engagement(TRACKED, ReferenceModel(design.omega, DT), paper_scenario(), False, 0.1)
    assert ctrl.set_gains(np.asarray(gains.K), np.asarray(gains.L), TRACKED)
    e.gains_arrived(0.0)
    peak_ped_hold = 0.0
    for k in range(round(20.0 / DT)):
        t = k * DT
        x = plant.x.copy()
        x[10] = wrap_angle(x[10])  # as the odometry's quaternion gives it
        e.observe(x[[0, 1, 8, 10]], t)
        ctrl.update_state(x, t)
        if k == 300:
            assert e.engage(t)[0]
        r = e.step(t)
        ctrl.update_reference(r)
        cmd = ctrl.step(t)
        assert cmd.status == OK and not cmd.saturated.any()
        if k < 300:
            peak_ped_hold = max(peak_ped_hold, abs(cmd.u[3]))
            assert np.abs(plant.x[[0, 1, 8]]).max() < 1e-9 and plant.x[10] == pytest.approx(3.0, abs=1e-9)
        plant.set_command(cmd.u)
        for _ in range(5):
            plant.step()
    assert peak_ped_hold < 1e-9  # held at psi = 3.0: no pedal, no yaw toward 0
    np.testing.assert_allclose(plant.x[[0, 1, 8]], STEP[:3], rtol=2e-3)
    assert plant.x[10] == pytest.approx(3.0 + np.pi / 8, abs=2e-3)  # through the +-pi boundary
