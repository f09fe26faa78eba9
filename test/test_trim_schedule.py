"""Design model and trim-map feedforward: body-velocity trims, the map, the law's schedule, on and off."""

from __future__ import annotations

import itertools

import numpy as np
import pytest
from models import assert_one_loop_step_is_batch_step, assert_replays_exactly_and_not_without

from heli_lmi_ros.errors import ConfigError
from heli_lmi_ros.model import trim as trim_module
from heli_lmi_ros.model.actuators import ActuatorModel
from heli_lmi_ros.model.trim import (
    FD_NOISE,
    MU_MAX,
    _body_equations,
    _fd_jacobian,
    build_trim_map,
    hover_linear_model,
    linearise,
    load_nonlinear,
    map_axes,
    trim,
    trim_at_velocity,
    trim_map_from_params,
)
from heli_lmi_ros.pipeline import build_design, run_synthesis
from heli_lmi_ros.runtime.controller import Controller
from heli_lmi_ros.runtime.law import ActuatorReplica, ControlLaw, TrimSchedule
from heli_lmi_ros.settings import validate

TRACKED = ["u", "v", "w", "psi"]
IDX = np.array([0, 1, 8, 10])
VELOCITY = np.array([0, 1, 8])  # u, v, w in the linear model's state order
#: A small map around the paper's step (5, 2, 2) m/s: 5 x 5 x 5 trims; CENTRE is the centre of an inner cell.
AXES = (np.array([2.0, 3.5, 5.0, 6.5, 8.0]), np.linspace(0.0, 4.0, 5), np.linspace(0.0, 4.0, 5))
CENTRE = np.array([5.75, 1.5, 1.5])


def _bound(values):
    """Return the cubic spline's error bound sum_k 5/384 h_k^4 max |d^4 f / dv_k^4| per entry of the map values.

    The complete cubic spline's constant (Hall & Meyer 1976); h_k^4 times the fourth derivative is estimated by the
    fourth differences along axis k (one per grid line: five points), and a factor 2 allows for the not-a-knot ends
    and for the curvature between the nodes that the differences do not see.
    """
    return 2.0 * 5.0 / 384.0 * sum(np.abs(np.diff(values, 4, axis=k)).max(axis=(0, 1, 2)) for k in range(3))


@pytest.fixture(scope="module")
def heli():
    return load_nonlinear()


@pytest.fixture(scope="module")
def trim_map(heli):
    return build_trim_map(heli, AXES)


def test_a_body_velocity_trim_is_the_level_trim_at_its_velocity(heli):
    """Trimming at the body velocity of the 5 m/s level trim finds that trim: two parametrisations, one condition."""
    level = trim(heli, 5.0)
    body = trim_at_velocity(heli, level.x[VELOCITY])
    J = _fd_jacobian(lambda z: _body_equations(heli, level.x[VELOCITY], z), body.unknowns)
    # both solve the same nonsingular equations: |dz| <= |J^-1| (|f(z_level)| + |f(z_body)|), with the FD Jacobian
    bound = np.linalg.norm(np.linalg.inv(J), 2) * (np.linalg.norm(level.residual) + np.linalg.norm(body.residual))
    assert np.linalg.norm(body.unknowns - level.unknowns) <= 2.0 * bound + 1e-15
    assert np.array_equal(body.x[VELOCITY], level.x[VELOCITY])


def test_a_body_velocity_trim_from_hover_reaches_every_direction_of_a_map(heli):
    """From hover (no start), every node of a +-2 m/s map and its +-4 m/s corners: the map's trims, to 1e-9.

    The map reaches each node from its nearest solved neighbour, another path to the same root of the same
    equations; straight from hover, ``hybr`` fails where v and w are both negative.
    """
    hover_map = build_trim_map(heli, map_axes([4.0, 4.0, 4.0]))
    hover = trim(heli, 0.0)
    index = [np.flatnonzero(np.isin(ax, (-4.0, -2.0, 0.0, 2.0, 4.0))) for ax in hover_map.axes]
    for i, j, k in itertools.product(*index):
        v = np.array([hover_map.axes[a][n] for a, n in enumerate((i, j, k))])
        if not v.any() or (np.abs(v).max() == 4.0 and np.abs(v).min() < 4.0):  # the nodes at 2 m/s, and corners
            continue
        point = trim_at_velocity(heli, v)
        assert np.allclose(point.inputs - hover.inputs, hover_map.inputs[i, j, k], rtol=0.0, atol=1e-9), v
        assert np.allclose(point.x - hover.x, hover_map.x[i, j, k], rtol=0.0, atol=1e-9), v


def test_a_body_velocity_trim_outside_the_range_is_refused(heli):
    """Beyond mu = 0.15 the trim refuses and names the advance ratio."""
    with pytest.raises(ConfigError, match="advance ratio"):
        trim_at_velocity(heli, np.array([20.0, 0.0, 0.0]))


def test_the_map_holds_the_trims_at_its_nodes_and_interpolates_within_its_error_bound(heli, trim_map):
    """At a node the map is the trim; inside, its cubic spline errs by at most sum_k 5/384 h_k^4 max |f_kkkk|."""
    hover = trim(heli, 0.0)
    node = trim_at_velocity(heli, np.array([5.0, 2.0, 1.0]))
    x, u = trim_map.at(np.array([[5.0, 2.0, 1.0]]))
    assert np.allclose(u[0], node.inputs - hover.inputs, atol=1e-9)  # continuation vs a fresh start: the same root
    assert np.allclose(x[0], node.x - hover.x, atol=1e-9)
    bound = _bound(trim_map.inputs)
    truth = trim_at_velocity(heli, CENTRE).inputs - hover.inputs
    _, u = trim_map.at(CENTRE[None])
    assert np.all(np.abs(u[0] - truth) <= bound), (u[0] - truth, bound)
    assert np.abs(truth[2]) > 50.0 * bound[2]  # the test sees the collective it schedules


def test_a_map_of_one_node_holds_its_trim_at_every_velocity(heli):
    """trim_map_bounds 0, 0, 0 (no velocity scheduled): the map is the hover trim's node, wherever it is read."""
    one = build_trim_map(heli, map_axes([0.0, 0.0, 0.0]))
    x, u = one.at(np.array([[3.0, -1.0, 2.0], [0.0, 0.0, 0.0]]))
    assert x.shape == (2, 11) and u.shape == (2, 4)
    hover, node = trim(heli, 0.0), trim_at_velocity(heli, np.zeros(3))
    assert np.allclose(x, node.x - hover.x, atol=1e-9) and np.allclose(u, node.inputs - hover.inputs, atol=1e-9)


def test_the_feedforward_at_a_constant_reference_is_the_trim_solution(heli, trim_map, model):
    """At a constant r the schedule's inputs plus the design model's own steady inputs are the trim's (scipy root).

    And ``S r`` is the design model's steady state there: ``A x + B u = 0``, ``C_t x = r``.
    """
    schedule = TrimSchedule(trim_map, model, TRACKED)
    r = np.array([[*CENTRE, 0.3]])
    dx, du = schedule.offsets(r)
    x_s, u_s = schedule.S_x @ r[0], schedule.S_u @ r[0]
    assert np.allclose(model.A @ x_s + model.B @ u_s, 0.0, atol=1e-12)
    assert np.allclose(x_s[IDX], r[0], atol=1e-12)
    hover, point = trim(heli, 0.0), trim_at_velocity(heli, CENTRE)
    assert np.all(np.abs(du[0] + u_s - (point.inputs - hover.inputs)) <= _bound(trim_map.inputs) + 1e-12)
    assert np.array_equal(dx[0, IDX], np.zeros(4))  # the tracked states are the law's own
    untracked = np.setdiff1d(np.arange(11), IDX)
    error = dx[0, untracked] + x_s[untracked] - (point.x - hover.x)[untracked]
    assert np.all(np.abs(error) <= _bound(trim_map.x)[untracked] + 1e-12)


def _gains(rng, n_eta=0):
    K = rng.normal(0.0, 0.05, (4, 11 + n_eta + 4))
    L = rng.normal(0.0, 0.05, (4, 4))
    return K, L


def test_the_law_adds_the_offsets_and_takes_them_from_the_untracked_states(trim_map, model, rng):
    """raw(on) - raw(off) = du - K_x dx exactly to rounding, at any state and reference; the integrators agree."""
    K, L = _gains(rng)
    schedule = TrimSchedule(trim_map, model, TRACKED)
    off = ControlLaw(K, L, IDX, 0.01, np.zeros(4), (0,), None, (3, 10))
    on = ControlLaw(K, L, IDX, 0.01, np.zeros(4), (0,), None, (3, 10), schedule)
    s_off, s_on = off.start(3), on.start(3)
    for _ in range(5):
        x = rng.normal(0.0, 0.2, (3, 11))
        r = np.column_stack([rng.uniform(2.0, 6.0, 3), rng.uniform(0.0, 2.5, (3, 2)), rng.uniform(-1.0, 1.0, 3)])
        a, b = off.step(s_off, x, r), on.step(s_on, x, r)
        dx, du = schedule.offsets(r - np.column_stack([np.zeros((3, 3)), s_on.origin]))
        assert np.allclose(b.raw - a.raw, du - dx @ K[:, :11].T, rtol=0.0, atol=1e-14)
        assert np.array_equal(b.trim, du)
        assert np.array_equal(s_on.xi, s_off.xi) or not (a.saturated.any() or b.saturated.any())


def test_the_one_loop_step_of_a_scheduled_law_is_its_batch_step_bit_for_bit(trim_map, model, rng):
    """step_one with the trim schedule (offsets in the command and the state, the replica fed u - du) is step at N = 1.

    Some steps clip, one overflows; no warning in either path.
    """
    act = ActuatorModel(np.array([36.0, 36.0, 36.0, 44.0]), np.array([0.5, 0.5, 0.5, 0.6]), actuator_delay=0.03)
    replica = ActuatorReplica(model, act, 0.01)
    K, L = _gains(rng, replica.A.shape[0])
    L = np.hstack([L, rng.normal(0.0, 0.05, (4, 4))])
    law = ControlLaw(K, L, IDX, 0.01, np.zeros(4), (0, 2), replica, (3, 10), TrimSchedule(trim_map, model, TRACKED))
    assert_one_loop_step_is_batch_step(law, rng, 12)


def test_feedforward_off_is_the_law_of_eq_4_and_on_at_hover_agrees_with_it_to_rounding(model, rng):
    """Off (the default) builds no map and the law has no schedule: its step is eq. 4's branch, unchanged.

    On, at r = 0 (a node of the map, where every offset is a rounding of 0): the same commands to 1e-15.
    """
    assert trim_map_from_params(validate({})) is None
    hover_map = build_trim_map(load_nonlinear(), map_axes([2.0, 0.0, 0.0]))
    assert np.abs(hover_map.at(np.zeros((1, 3)))[1]).max() < 1e-16
    K, L = _gains(rng)
    plain = Controller(model, 0.01)
    scheduled = Controller(model, 0.01, trim_map=hover_map)
    for c in (plain, scheduled):
        assert c.set_gains(K, L, TRACKED)
    assert plain.law.trim is None and scheduled.law.trim is not None
    for k in range(20):
        x = rng.normal(0.0, 0.3, 11)
        for c in (plain, scheduled):
            c.update_state(x, 0.01 * k)
            c.update_reference(np.zeros(4))
        a, b = plain.step(0.01 * k), scheduled.step(0.01 * k)
        assert np.allclose(a.raw, b.raw, rtol=0.0, atol=1e-15) and np.allclose(a.u, b.u, rtol=0.0, atol=1e-15)
    assert np.allclose(plain.estimator.ab, scheduled.estimator.ab, rtol=0.0, atol=1e-15)
    assert np.allclose(plain.xi, scheduled.xi, rtol=0.0, atol=1e-15)


def test_gains_the_map_cannot_schedule_are_refused(trim_map, model, rng):
    """Tracked states other than u, v, w, psi (four) have no trim in the map: the controller refuses the gains."""
    K = rng.normal(0.0, 0.05, (4, 11 + 3))
    L = rng.normal(0.0, 0.05, (4, 3))
    ctrl = Controller(model, 0.01, trim_map=trim_map)
    assert not ctrl.set_gains(K, L, ["u", "v", "theta"])
    assert ctrl.counters.rejected["gains_not_trim_scheduled"] == 1


@pytest.mark.parametrize(
    "tracked", [["psi", "w", "v", "u"], ["u", "v", "w"], ["u", "v", "theta", "psi"], ["u", "v", "w", "psi", "r"]]
)
def test_the_settings_refuse_the_tracked_states_the_schedule_refuses(trim_map, model, tracked):
    """validate refuses trim_feedforward with exactly the tracked states TrimSchedule cannot schedule, naming both."""
    try:
        TrimSchedule(trim_map, model, tracked)
        schedulable = True
    except ValueError:
        schedulable = False
    per_reference = ("reference_bounds", "error_weight", "integral_weight", "reference_omega")
    values = {"tracked_states": tracked, "trim_feedforward": True, **{k: validate({})[k][:1] for k in per_reference}}
    if schedulable:
        assert validate(values)["tracked_states"] == tracked
    else:
        with pytest.raises(ConfigError, match="'trim_feedforward' needs 'tracked_states'"):
            validate(values)
    assert validate({**values, "trim_feedforward": False})["tracked_states"] == tracked  # off: any tracked states


def test_a_trim_map_beyond_the_range_is_refused_at_its_corner_naming_the_bounds(heli, monkeypatch):
    """Each bound is inside mu <= 0.15, the corner (19, 19, 0) m/s is not: refused before the map is built."""
    bounds = [19.0, 19.0, 0.0]
    assert max(bounds) / heli.tip_speed <= MU_MAX < np.linalg.norm(bounds) / heli.tip_speed
    params = validate({"trim_feedforward": True, "trim_map_bounds": bounds})

    def never(*args):
        raise AssertionError("the map was built")

    monkeypatch.setattr(trim_module, "build_trim_map", never)
    with pytest.raises(ConfigError, match=r"'trim_map_bounds' \[19.0, 19.0, 0.0\] m/s: .*advance ratio"):
        trim_map_from_params(params)


def test_the_hover_design_model_is_the_linearisation_without_its_rounding(heli):
    """Each entry of the design model is the linearisation's, 0 where that is below FD_NOISE; psi acts on nothing."""
    A, B = linearise(heli, trim(heli, 0.0))
    m = hover_linear_model()
    for full, kept in ((A, m.A), (B, m.B)):
        small = np.abs(full) < FD_NOISE
        assert np.array_equal(kept[~small], full[~small]) and not kept[small].any()
    assert not m.A[:, m.state_names.index("psi")].any()
    assert m.A[m.state_names.index("theta"), m.state_names.index("r")] == pytest.approx(-np.sin(trim(heli).x[3]))


def test_the_design_model_setting_builds_the_design_on_that_model_and_robust_refuses_it():
    """design_model: nonlinear_hover designs on the linearisation; the robust design's set needs the packaged one."""
    design = build_design(validate({"design_model": "nonlinear_hover"}))
    assert np.array_equal(design.model.A, hover_linear_model().A)
    assert design.loop.model is design.model  # the certificates run on the design model
    with pytest.raises(ConfigError, match="design_model"):
        validate({"design": "robust", "design_model": "nonlinear_hover"})


@pytest.mark.slow
def test_the_design_on_the_hover_linearisation_is_certified_on_it():
    """The default design on the linearisation certifies: every check on the design model and its loop that flies."""
    design = build_design(validate({"design_model": "nonlinear_hover"}))
    gains, certificates = run_synthesis(design, arbitrary_references=False)
    assert gains.ok, gains.reason
    assert all(c["passed"] for c in certificates["checks"].values())
    assert all(c["passed"] for c in certificates["flying_checks"].values())
    # the loop is stable on this model: the closed loop's spectral radius of the flying loop is below 1
    assert certificates["flying_loop"]["spectral_radius"] < 1.0


@pytest.mark.slow
def test_a_run_with_the_consistent_design_and_the_feedforward_replays_exactly(tmp_path):
    """The run's controller (design model, schedule) is the one replay rebuilds from the same config: difference 0."""
    values = {
        "plant_model": "nonlinear",
        "duration": 3.0,
        "design_model": "nonlinear_hover",
        "trim_feedforward": True,
        "trim_map_bounds": [2.0, 0.0, 2.0],  # v held at 0: a single-point axis, and 25 trims
    }
    assert_replays_exactly_and_not_without(tmp_path, values, {"trim_feedforward": False}, 1e-3)
