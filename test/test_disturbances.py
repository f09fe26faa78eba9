"""Wind, turbulence and odometry noise: parameters, the plants' air, the sensor, the embedded run and replay."""

from __future__ import annotations

import math

import numpy as np
import pytest
from test_nonlinear_plant import _dare_gains

from heli_lmi_ros import topics
from heli_lmi_ros.bag.messages import measured_state
from heli_lmi_ros.bag.recording import read_bag
from heli_lmi_ros.bag.replay import replay
from heli_lmi_ros.errors import ConfigError
from heli_lmi_ros.model.actuators import from_params
from heli_lmi_ros.model.hover import STATE_NAMES
from heli_lmi_ros.model.nonlinear import f, quaternion_from_euler
from heli_lmi_ros.model.trim import linearise, trim
from heli_lmi_ros.model.turbulence import KT, DrydenTurbulence, low_altitude_scales
from heli_lmi_ros.pipeline import build_design
from heli_lmi_ros.runtime.disturbances import (
    ODOM_CHANNELS,
    Air,
    OdometrySensor,
    air_from_params,
    sensor_from_params,
    turbulence_w20,
)
from heli_lmi_ros.runtime.plant import Plant, Pose
from heli_lmi_ros.settings import validate
from heli_lmi_ros.sim.embedded import run_closed_loop
from heli_lmi_ros.sim.nonlinear_plant import NonlinearPlant, build_plant, hover, operating_point

EPS = np.finfo(float).eps
DT = 2e-3
VEL = [STATE_NAMES.index(n) for n in ("u", "v", "w")]
PSI = STATE_NAMES.index("psi")


@pytest.fixture(scope="module")
def heli_point():
    """The packaged model's nonlinear helicopter and its hover trim."""
    return hover(validate({}))


def _commands(k: int) -> np.ndarray:
    """Return a command sequence of k steps (one per 20 plant steps), seeded."""
    return np.random.default_rng(11).uniform(-0.2, 0.2, (k, 4))


def test_everything_is_off_by_default_and_bad_values_name_the_field_and_range():
    p = validate({})
    assert air_from_params(p) is None and sensor_from_params(p) is None and turbulence_w20(p) == 0.0
    assert turbulence_w20(validate({"turbulence_level": "moderate"})) == pytest.approx(30.0 * KT)
    assert turbulence_w20(validate({"turbulence_level": "light", "turbulence_w20": 3.0})) == 3.0
    air = air_from_params(validate({"wind_ned": [1.0, -2.0, 0.5]}))
    assert air.turbulence is None and np.array_equal(air.step(DT), [1.0, -2.0, 0.5])
    for bad, text in (
        ({"wind_ned": [0.0, 0.0, 16.0]}, "'wind_ned' must be a list of numbers in [-15.0, 15.0], length 3"),
        ({"wind_ned": [0.0, 0.0]}, "'wind_ned' must be a list of numbers in [-15.0, 15.0], length 3"),
        ({"turbulence_level": "gale"}, "'turbulence_level' must be a string in one of ['none', 'light', "),
        ({"turbulence_w20": -1.0}, "'turbulence_w20' must be a number in [0.0, 30.0]"),
        ({"turbulence_altitude": 2.0}, "'turbulence_altitude' must be a number in [3.048, 304.8]"),
        ({"turbulence_min_speed": 0.0}, "'turbulence_min_speed' must be a number in [0.1, 20.0]"),
        ({"odom_noise_std": [0.1, 0.1]}, "'odom_noise_std' must be a list of numbers in [0.0, 10.0], length 1 or 9"),
        ({"odom_noise_std": [-0.1]}, "'odom_noise_std' must be a list of numbers in [0.0, 10.0]"),
        ({"odom_bias": [11.0]}, "'odom_bias' must be a list of numbers in [-10.0, 10.0]"),
        ({"turbulence_seed": -1}, "'turbulence_seed' must be an integer in [0, 2147483647]"),
    ):
        with pytest.raises(ConfigError) as exc:
            validate(bad)
        assert text in str(exc.value)


def _zero_intensity_air() -> Air:
    """Return still air made of a running Dryden generator of intensity 0 (W_20 = 0)."""
    return Air(np.zeros(3), DrydenTurbulence(low_altitude_scales(10.0, 0.0), seed=5))


@pytest.mark.parametrize("kind", ["linear", "nonlinear"])
def test_zero_intensity_turbulence_leaves_the_run_bit_identical(kind, model, heli_point):
    """The air hook runs (gusts drawn, added, rotated) and changes no bit of the states."""
    act = from_params(validate({}), 4)
    if kind == "linear":
        plants = [Plant(model, DT, 0.02, 3, act, air) for air in (None, _zero_intensity_air())]
    else:
        plants = [NonlinearPlant(*heli_point, DT, 0.02, 3, act, air) for air in (None, _zero_intensity_air())]
    for k, u in enumerate(np.repeat(_commands(15), 20, axis=0)):
        if k % 20 == 0:
            assert all(p.set_command(u) for p in plants)
        a, b = (p.step() for p in plants)
        assert np.array_equal(a, b) and np.array_equal(plants[0].servo, plants[1].servo)
    assert plants[1].air.turbulence.rng.bit_generator.state != np.random.default_rng(5).bit_generator.state


def _phi_power_sum(plant: Plant, steps: int) -> float:
    """Return sum_k ||Phi^k||_2 for k < steps: how rounding errors of one step add up over a run."""
    total, P = 0.0, np.eye(plant.Phi.shape[0])
    for _ in range(steps):
        total += np.linalg.norm(P, 2)
        P = plant.Phi @ P
    return total


@pytest.mark.parametrize("psi", [0.0, 2.1])
def test_linear_plant_drifting_with_the_air_feels_no_force(model, psi):
    """x_dot = A (x - E w_b): moving at the wind's velocity (body axes, by the heading) is an equilibrium."""
    wind = np.array([3.0, -4.0, 1.5])
    plant = Plant(model, DT, air=Air(wind))
    c, s = math.cos(psi), math.sin(psi)
    x0 = np.zeros(plant.n)
    x0[VEL] = [c * wind[0] + s * wind[1], c * wind[1] - s * wind[0], wind[2]]
    x0[PSI] = psi
    plant.x = x0
    steps = 500
    for _ in range(steps):
        plant.step()
    # each step's ZOH rounding (a few eps of |x| through Phi and Gamma_air), carried on by the powers of Phi
    tol = 16 * EPS * np.abs(x0).max() * _phi_power_sum(plant, steps)
    assert np.abs(plant.x - x0).max() <= tol
    still = Plant(model, DT)  # without the air the same start is a gust the model responds to
    still.x = x0
    for _ in range(50):
        still.step()
    assert np.abs(still.x - x0).max() > 1e3 * tol


def test_linear_plant_in_a_vertical_wind_is_the_still_air_plant_shifted(model):
    """Wind down at w: y = x - E w obeys y_dot = A y + B u (heading-free), so x(t) = x_still(t; x0 - E w) + E w."""
    w = 2.5
    windy = Plant(model, DT, air=Air(np.array([0.0, 0.0, w])))
    still = Plant(model, DT)
    shift = np.zeros(windy.n)
    shift[VEL[2]] = w
    still.x = -shift
    steps = 500
    for k, u in enumerate(np.repeat(_commands(25), 20, axis=0)):
        if k % 20 == 0:
            windy.set_command(u)
            still.set_command(u)
        windy.step()
        still.step()
    scale = np.abs(still.x).max() + w
    tol = 16 * EPS * scale * _phi_power_sum(windy, steps)
    assert np.abs(windy.x - (still.x + shift)).max() <= tol
    assert np.abs(still.x[VEL[2]]) > 1e3 * tol  # the response is there to be compared


def test_trim_in_a_headwind_is_the_trim_at_that_airspeed(heli_point):
    """Hovering (ground speed 0) in wind -U north is the U m/s trim: same attitude, inputs, air: zero residual."""
    heli, _ = heli_point
    U = 8.0
    fwd = trim(heli, U)
    hold = fwd.state.copy()
    hold[3:6] = 0.0  # no ground velocity
    d_wind = f(heli, hold, fwd.inputs, wind=np.array([-U, 0.0, 0.0]))
    d_fwd = f(heli, fwd.state, fwd.inputs)
    assert np.array_equal(d_wind[:3], np.zeros(3))  # the vehicle holds station
    # the air velocity R^T (U, 0, 0) formed another way: a few eps of U through the velocity sensitivity
    A, _ = linearise(heli, fwd)
    tol = 8 * EPS * U * np.linalg.norm(A[:, VEL], 2) + 4 * EPS * np.abs(d_fwd).max()
    assert np.abs(d_wind[3:] - d_fwd[3:]).max() <= tol
    assert np.abs(d_fwd[3:]).max() <= 1e-9  # ... and that is a trim (the residual)
    assert np.abs(f(heli, hold, fwd.inputs)[3:6]).max() > 1e6 * tol  # in still air it is not


def test_the_loads_see_the_air_relative_velocity_and_the_kinematics_the_inertial_one(heli_point):
    """f(s, wind) - f(s with v - R^T wind, still) is exactly the kinematic terms: R R^T wind and the Coriolis terms."""
    heli, point = heli_point
    rng = np.random.default_rng(2)
    s = point.state.copy()
    s[3:6] += rng.uniform(-2.0, 2.0, 3)
    s[6:10] = quaternion_from_euler(0.2, -0.15, 1.1)
    s[10:13] = rng.uniform(-0.5, 0.5, 3)
    wind = np.array([2.0, -3.0, 0.7])
    q0, q1, q2, q3 = s[6:10]
    R = np.array(
        [
            [1 - 2 * (q2 * q2 + q3 * q3), 2 * (q1 * q2 - q0 * q3), 2 * (q1 * q3 + q0 * q2)],
            [2 * (q1 * q2 + q0 * q3), 1 - 2 * (q1 * q1 + q3 * q3), 2 * (q2 * q3 - q0 * q1)],
            [2 * (q1 * q3 - q0 * q2), 2 * (q2 * q3 + q0 * q1), 1 - 2 * (q1 * q1 + q2 * q2)],
        ]
    )
    d = R.T @ wind
    air = s.copy()
    air[3:6] -= d
    p, q, r = s[10:13]
    expected = np.zeros(15)
    expected[0:3] = R @ d
    expected[3:6] = [r * d[1] - q * d[2], p * d[2] - r * d[0], q * d[0] - p * d[1]]
    diff = f(heli, s, point.inputs, wind) - f(heli, air, point.inputs)
    # the two air velocities differ by rounding (a few eps of |v| + |wind|), seen through d f / d v
    h = 1e-6
    J = np.stack(
        [(f(heli, air + h * e, point.inputs) - f(heli, air - h * e, point.inputs)) / (2 * h) for e in np.eye(15)[3:6]],
        1,
    )
    scale = np.abs(s[3:6]).max() + np.abs(wind).max()
    tol = 8 * EPS * scale * np.linalg.norm(J, 2) + 8 * EPS * np.abs(f(heli, s, point.inputs, wind)).max()
    assert np.abs(diff - expected).max() <= tol
    assert np.abs(expected[3:6]).max() > 1e6 * tol


def test_turbulence_reaches_the_nonlinear_plant_along_the_mean_wind(model):
    """Gust axes: along the mean wind's horizontal direction, across to the right, down; convected at |wind|."""
    wind = np.array([0.0, 5.0, 0.0])  # blowing east: gust u east, v south, w down
    scales = low_altitude_scales(10.0, 30.0 * KT)
    air = Air(wind, DrydenTurbulence(scales, seed=4))
    twin = DrydenTurbulence(scales, seed=4)  # the same draws, in the gust axes
    for _ in range(200):
        g = twin.step(5.0, 0.01)
        # cos(pi / 2) is 6e-17, not 0: the rotation mixes the axes by that much
        np.testing.assert_allclose(air.step(0.01), wind + np.array([-g[1], g[0], g[2]]), rtol=0, atol=4 * EPS * 10.0)
    assert np.abs(g).max() > 0.1
    params = validate({"plant_model": "nonlinear", "wind_ned": [0.0, 5.0, 0.0], "turbulence_level": "moderate"})
    plant = build_plant(params, model, DT)
    plant.step()
    assert plant.air is not None and not np.array_equal(plant.air_velocity, wind)


def test_odometry_noise_has_its_statistics_and_the_bias_is_added_exactly():
    x = np.random.default_rng(0).uniform(-0.5, 0.5, len(STATE_NAMES))  # angles inside the Euler ranges
    pose = Pose(x, np.zeros(3), (0.0, 0.0, 0.0, 1.0))
    std = np.linspace(0.01, 0.09, 9)
    bias = np.linspace(-0.2, 0.2, 9)
    n = 20000
    sensor = OdometrySensor(std, bias, seed=7)
    draws = np.array([sensor.measure(pose).x for _ in range(n)])
    idx = [STATE_NAMES.index(c) for c in ODOM_CHANNELS]
    mean, sd = draws[:, idx].mean(axis=0), draws[:, idx].std(axis=0, ddof=1)
    # 5 standard errors: sigma / sqrt(n) for the mean, sigma / sqrt(2 (n - 1)) for the std of a Gaussian
    assert np.all(np.abs(mean - (x[idx] + bias)) <= 5 * std / math.sqrt(n))
    assert np.all(np.abs(sd - std) <= 5 * std / math.sqrt(2 * (n - 1)))
    rest = [i for i in range(len(STATE_NAMES)) if i not in idx]  # flapping: exact
    assert np.array_equal(draws[:, rest], np.broadcast_to(x[rest], (n, len(rest))))
    # seeded: the same seed, the same draws; another seed, others
    again = OdometrySensor(std, bias, seed=7)
    assert np.array_equal(np.array([again.measure(pose).x for _ in range(n)]), draws)
    assert not np.array_equal(OdometrySensor(std, bias, seed=8).measure(pose).x, draws[0])
    # bias alone: added exactly; the attitude follows the biased Euler angles through the odometry
    biased = OdometrySensor(np.zeros(1), bias, seed=0).measure(pose)
    assert np.array_equal(biased.x[idx], x[idx] + bias) and biased.attitude is None
    angles = [STATE_NAMES.index(c) for c in ("phi", "theta", "psi")]
    np.testing.assert_allclose(measured_state(biased.x)[angles], x[angles] + bias[6:], rtol=0, atol=8 * EPS)
    # velocity noise only: the real quaternion is passed on untouched
    assert OdometrySensor(np.r_[np.full(6, 0.1), np.zeros(3)], np.zeros(1), 0).measure(pose).attitude == pose.attitude


def test_noisy_turbulent_nonlinear_run_is_reproducible_and_replays_exactly(tmp_path, model):
    """Turbulence, wind and odometry noise on: the same seeds give the same run; the bag replays with difference 0."""
    params = validate(
        {
            "plant_model": "nonlinear",
            "duration": 2.0,
            "wind_ned": [2.0, 1.0, 0.0],
            "turbulence_level": "light",
            "odom_noise_std": [0.02, 0.02, 0.02, 0.005, 0.005, 0.005, 0.002, 0.002, 0.002],
            "odom_bias": [0.01],
        }
    )
    design = build_design(params)
    pre = (_dare_gains(design), {})
    bag = tmp_path / "run"
    res = run_closed_loop(params, bag, design, pre)
    again = run_closed_loop(params, None, design, pre)  # not recorded: the same draws all the same
    assert np.array_equal(res.x, again.x) and np.array_equal(res.u, again.u)
    quiet = run_closed_loop(validate({"plant_model": "nonlinear", "duration": 2.0}), None, design, pre)
    assert np.abs(res.u - quiet.u).max() > 1e-3  # the disturbances acted
    p = validate({})
    args = (model, p["control_rate"], p["state_timeout"], p["flapping_timeout"], np.zeros(4), "heli", from_params(p, 4))
    rep = replay(bag, *args, operating_point(params))
    assert rep.commands == 201 and rep.skipped == 0 and rep.max_abs_diff == 0.0
    odom = read_bag(bag, [topics.ODOM.name])[topics.ODOM.name]
    assert len(odom) == 1 + rep.commands * 5  # one message, one draw, per plant step (5 a control period)


def test_the_deviation_pose_is_the_linear_plants_convention(model, heli_point):
    """plant_sim_node's odometry: the nonlinear plant's state less its trim, the real position; the linear one as is."""
    linear = Plant(model, DT)
    linear.x = np.linspace(-0.1, 0.1, linear.n)
    pose = linear.deviation_pose()
    assert np.array_equal(pose.x, linear.x) and pose.position is None and pose.attitude is None
    plant = NonlinearPlant(*heli_point, DT)
    # at the trim: 0 to the Euler round trip's rounding (8 eps of the angles), not its 4.76 deg roll
    assert np.abs(plant.deviation_pose().x).max() <= 8 * EPS
    dx = np.linspace(-0.1, 0.1, plant.n)
    plant.x = dx
    plant.state[:3] = [1.0, 2.0, -3.0]
    pose = plant.deviation_pose()
    np.testing.assert_allclose(pose.x, dx, rtol=0, atol=8 * EPS)  # Euler -> quaternion -> Euler round trip
    assert np.array_equal(pose.position, [1.0, 2.0, -3.0]) and pose.attitude is None
    # what the controller reads back from that odometry: the deviation (flapping travels apart)
    flap = [STATE_NAMES.index(n) for n in ("a", "b")]
    seen = measured_state(pose.x)
    np.testing.assert_allclose(np.delete(seen, flap), np.delete(dx, flap), rtol=0, atol=16 * EPS)
