"""identify on a rigid body's bags: the trim-attitude kinematics, and the nonlinear helicopter's truth test."""

from __future__ import annotations

import json

import numpy as np
import pytest
import yaml
from scipy.linalg import expm
from scipy.spatial.transform import Rotation

from heli_lmi_ros.analysis.excitation import default_plan
from heli_lmi_ros.analysis.excitation_flight import fly
from heli_lmi_ros.analysis.identify import (
    DOMINANT,
    attitude_terms,
    kinematic_input,
    linearisation_reference,
    tail_rotor_ratios,
)
from heli_lmi_ros.cli import main
from heli_lmi_ros.model.actuators import ActuatorModel
from heli_lmi_ros.model.hover import INPUT_NAMES, STATE_NAMES, build_matrices, default_model_path, load_model
from heli_lmi_ros.model.trim import linearise, load_nonlinear, trim

_S = {n: i for i, n in enumerate(STATE_NAMES)}
KINEMATIC = [("theta", c) for c in ("q", "r")] + [("phi", c) for c in ("p", "q", "r")] + [("psi", c) for c in "qr"]
GRAVITY = [(r, c) for r in ("u", "v", "w") for c in ("theta", "phi")]


@pytest.fixture(scope="module")
def hover():
    """The nonlinear helicopter, its hover trim and its linearisation there (central differences)."""
    heli = load_nonlinear()
    point = trim(heli, 0.0)
    return heli, point, *linearise(heli, point)


def test_attitude_terms_are_the_nonlinear_models_kinematics_and_gravity(hover):
    """The kinematic rows and gravity columns about the 4.8 degree trim roll equal the linearisation's.

    The referee is :func:`heli_lmi_ros.model.trim.linearise` (central differences of the full model): those
    entries hold no aerodynamics at hover without wind, so they agree to its truncation and rounding, 1e-8.
    """
    _, point, A_lin, _ = hover
    phi0, theta0 = point.x[_S["phi"]], point.x[_S["theta"]]
    assert abs(phi0) > 0.05  # a trim roll whose couplings are not negligible (sin(phi0) r in theta')
    model = load_model()
    A = attitude_terms(build_matrices(model.params, model.g)[0], phi0, theta0, model.g)
    for row, col in KINEMATIC + GRAVITY:
        assert A[_S[row], _S[col]] == pytest.approx(A_lin[_S[row], _S[col]], abs=1e-8), (row, col)
    level = attitude_terms(build_matrices(model.params, model.g)[0], 0.0, 0.0, model.g)
    assert np.array_equal(level, build_matrices(model.params, model.g)[0])  # the Mettler structure at level trim


def test_kinematic_input_completes_the_rigid_body_equations():
    """Linear part plus the known input = the rigid body's kinematics and gravity, at states far from trim.

    Referee: gravity ``R^T (0, 0, g)`` and ``-omega x V`` from scipy's rotation, the Euler rates by central
    differences of the Euler angles of ``R expm(+-[omega] dt)`` (error ~1e-9 at dt = 1e-5 s).
    """
    rng = np.random.default_rng(1)
    g, phi0, theta0, dt = 9.81, 0.083, 0.0024, 1e-5
    model = load_model()
    A = attitude_terms(build_matrices(model.params, model.g)[0], phi0, theta0, g)
    kin_rows = [_S[n] for n in ("u", "v", "w", "theta", "phi", "psi")]
    for _ in range(5):
        V, omega = rng.normal(0.0, 1.0, 3), rng.normal(0.0, 1.0, 3)
        euler = np.array([phi0, theta0, 0.0]) + rng.normal(0.0, 0.2, 3)  # phi theta psi
        y = np.concatenate([V, omega, euler])[None]  # MEASURED order: u v w p q r phi theta psi
        att = [_S["theta"], _S["phi"]]
        rates_in = [_S[n] for n in ("p", "q", "r")]
        linear = np.zeros(len(STATE_NAMES))  # the model's gravity (velocity rows) and kinematics (attitude rows)
        linear[kin_rows[:3]] = A[np.ix_(kin_rows[:3], att)] @ (euler[[1, 0]] - [theta0, phi0])
        linear[kin_rows[3:]] = A[np.ix_(kin_rows[3:], rates_in)] @ omega
        total = linear + kinematic_input(y, phi0, theta0, g)[0]
        R = Rotation.from_euler("ZYX", euler[::-1]).as_matrix()  # body -> NED
        gravity = R.T @ np.array([0.0, 0.0, g])
        gravity0 = Rotation.from_euler("ZYX", [0.0, theta0, phi0]).as_matrix().T @ np.array([0.0, 0.0, g])
        accel = gravity - gravity0 - np.cross(omega, V)  # about the trim, where gravity is balanced
        p, q, r = omega
        W = np.array([[0.0, -r, q], [r, 0.0, -p], [-q, p, 0.0]])
        ahead, behind = (Rotation.from_matrix(R @ expm(s * W * dt)).as_euler("ZYX")[::-1] for s in (1.0, -1.0))
        rates = (ahead - behind) / (2 * dt)
        want = np.concatenate([accel, rates[[1, 0, 2]]])  # u v w, then theta phi psi
        assert total[kin_rows] == pytest.approx(want, abs=1e-7)


#: Odometry noise of the nonlinear truth flight (as the linear truth tests'): m/s, rad/s, rad.
NOISE = (0.02, 0.005, 0.002)
#: Peak excitation on every channel: half the default plan's, where the nonlinear helicopter's responses
#: stay near the hover linearisation (at 0.08 Xu comes out 8.5 % high, at 0.04 5-6 % low).
PEAK = 0.04


def test_tail_rotor_ratios_are_the_linearisations_pedal_column(hover, tmp_path):
    """The packaged file's geometry gives the pedal's v' and p' per unit r' of the nonlinear model's linearisation.

    The referee is the linearisation's own pedal column (only the tail rotor's thrust moves with the pedal,
    so the ratios are exact to the central differences' 1e-8); a model file without ``physical`` has none.
    """
    _, _, _, B = hover
    ped = INPUT_NAMES.index("ped")
    y, r = tail_rotor_ratios()
    assert y == pytest.approx(B[_S["v"], ped] / B[_S["r"], ped], rel=1e-7)
    assert r == pytest.approx(B[_S["p"], ped] / B[_S["r"], ped], rel=1e-7)
    bare = tmp_path / "bare.yaml"
    doc = yaml.safe_load(default_model_path().read_text(encoding="utf-8"))
    del doc["physical"]
    bare.write_text(yaml.safe_dump(doc))
    assert tail_rotor_ratios(bare) is None


@pytest.mark.slow
def test_nonlinear_helicopter_identifies_within_10_percent_of_its_linearisation(hover, tmp_path, capsys):
    """A 90 s flight of the nonlinear helicopter with odometry noise: every dominant derivative within 10 %.

    The odometry carries the real pose (4.8 degrees of trim roll); identify estimates that trim, takes the
    kinematics and gravity exactly and the pedal's side force from the tail rotor's geometry
    (``--rigid-body``).  Measured (seeds 3 and 4): worst Xu -5.5 and -5.8 % with a 2.9 % standard error,
    every other dominant one within 3.4 %, each below 0.4 % standard error; the 10 % is the issue's.  Without
    the rigid-body terms Xu came out 18 % high and Yv 25 % low on such a flight.
    """
    heli, point, A, B = hover
    delay = ActuatorModel(np.zeros(4), np.ones(4), actuator_delay=0.02)
    bag = tmp_path / "bag"
    res = fly(
        load_model(), default_plan((PEAK,) * len(INPUT_NAMES)), bag, 90.0, 100.0, 100.0, delay, NOISE, seed=3,
        nonlinear=(heli, point),
    )  # fmt: skip
    assert not res.aborted
    out = tmp_path / "identified.yaml"
    assert main(["identify", str(bag), "--out", str(out), "--rigid-body", "--json"]) == 0
    rep = json.loads(capsys.readouterr().out)
    assert rep["rigid_body"] and rep["tail_rotor"] == list(tail_rotor_ratios())
    value = {k: p["value"] for k, p in rep["parameters"].items()}
    ref = linearisation_reference(A, B)
    for key in DOMINANT:
        assert value[key] == pytest.approx(ref[key], rel=0.10), key
    for name, state in (("phi0", "phi"), ("theta0", "theta")):  # measured: 2.8 and 2.3 standard errors off
        assert abs(value[name] - point.x[_S[state]]) <= 5.0 * rep["parameters"][name]["standard_error"], name
    assert value["delay"] == pytest.approx(0.02, abs=2e-3)
    description = yaml.safe_load(out.read_text(encoding="utf-8"))["description"]
    assert f"trim attitude phi0 {value['phi0']:.4f} rad, theta0 {value['theta0']:.4f} rad" in description
    assert load_model(out).params["Xu"] == value["Xu"]
