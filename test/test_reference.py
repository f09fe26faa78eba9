"""Reference models against the analytic step response; scenario validation."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.linalg import expm

from heli_lmi_ros.core.linalg import zoh
from heli_lmi_ros.core.reference import ReferenceModel, omega_vector, paper_scenario, parse_scenario, state_space
from heli_lmi_ros.errors import ConfigError


def test_exact_step_response_and_no_overshoot():
    omega = np.array([2.0, 0.5, 4.0])
    dt = 0.01
    ref = ReferenceModel(omega, dt)
    c = np.array([1.0, -3.0, 0.25])
    r = np.array([ref.step(c) for _ in range(2000)])
    t = dt * np.arange(1, 2001)[:, None]
    analytic = c * (1.0 - (1.0 + omega * t) * np.exp(-omega * t))
    # ZOH is exact for a held step: only rounding of expm and 2000 products remains.
    assert np.max(np.abs(r - analytic)) < 1e-12 * 2000
    assert np.all(np.abs(r) <= np.abs(c) * (1 + 1e-12))  # monotone approach, never beyond the target
    assert np.all(np.diff(r[:, 0]) >= -1e-15)


def test_paper_scenario_is_on_the_edge_of_eq25():
    sc = paper_scenario()
    R = np.diag([1 / 10**2, 1 / 4**2, 1 / 4**2, 1 / (math.pi / 4) ** 2])
    c = sc.targets[0]
    assert c @ R @ c == pytest.approx(1.0, abs=1e-12)
    assert np.all(sc.target_at(0.5) == 0.0) and np.all(sc.target_at(1.0) == c)


@pytest.mark.parametrize(
    ("data", "needle"),
    [
        ([1, 2], "a mapping"),
        ({"duration": -1, "steps": [{"t": 0, "target": [0, 0, 0, 0]}]}, "'duration' must be a number in (0, 3600]"),
        ({"duration": 5, "steps": []}, "'steps' must be a non-empty list"),
        ({"duration": 5, "steps": [{"t": 9, "target": [0, 0, 0, 0]}]}, "steps[0].t must be in [0, duration=5]"),
        (
            {"duration": 5, "steps": [{"t": 1, "target": [0, 0, 0]}]},
            "steps[0].target must be a list of 4 finite numbers",
        ),
        ({"duration": 5, "steps": [{"t": 1, "target": [0, 0, 0, float("nan")]}]}, "steps[0].target"),
        (
            {"duration": 5, "steps": [{"t": 2, "target": [0] * 4}, {"t": 1, "target": [0] * 4}]},
            "before the previous step",
        ),
        ({"duration": 5, "steps": [{"t": 1, "target": [0] * 4, "x": 1}]}, "exactly 't' and 'target'"),
    ],
)
def test_bad_scenarios(data, needle):
    with pytest.raises(ConfigError) as exc:
        parse_scenario(data, 4, "sc.yaml")
    assert needle in str(exc.value) and "sc.yaml" in str(exc.value)


def test_bad_bandwidths():
    with pytest.raises(ConfigError, match="reference_omega"):
        omega_vector([2.0, -1.0], 2)
    with pytest.raises(ConfigError, match="reference_omega"):
        omega_vector([2.0], 3)
    with pytest.raises(ConfigError, match="'dt' must be > 0"):
        ReferenceModel(np.ones(2), 0.0)


def test_zoh_matches_the_closed_form_of_a_critically_damped_channel():
    """Phi = e^{-w dt} [[1 + w dt, dt], [-w^2 dt, 1 - w dt]], Gamma = [1 - (1 + w dt) e^{-w dt}, w^2 dt e^{-w dt}]."""
    omega, dt = np.array([2.0, 0.37, 15.0]), 0.013
    A_r, B_r, _ = state_space(omega)
    Phi, Gamma = zoh(A_r, B_r, dt)
    for j, w in enumerate(omega):
        e = math.exp(-w * dt)
        blk = np.s_[2 * j : 2 * j + 2]
        np.testing.assert_allclose(
            Phi[blk, blk], e * np.array([[1 + w * dt, dt], [-w * w * dt, 1 - w * dt]]), rtol=0, atol=1e-15
        )
        np.testing.assert_allclose(Gamma[blk, j], [1 - (1 + w * dt) * e, w * w * dt * e], rtol=0, atol=1e-15)
    off = np.ones_like(Phi, dtype=bool)
    for j in range(omega.size):
        off[2 * j : 2 * j + 2, 2 * j : 2 * j + 2] = False
    assert np.all(Phi[off] == 0.0)  # channels stay decoupled
    # Same numbers as the block-matrix exponential it replaced (scipy computes the same expm).
    n, m = B_r.shape
    E = expm(np.block([[A_r, B_r], [np.zeros((m, n + m))]]) * dt)
    np.testing.assert_allclose(Phi, E[:n, :n], rtol=0, atol=1e-16)
    np.testing.assert_allclose(Gamma, E[:n, n:], rtol=0, atol=1e-16)


def test_bandwidths_broadcast_and_their_limits():
    w = omega_vector(2.0, 3)
    assert w.tolist() == [2.0, 2.0, 2.0] and w.dtype == np.float64
    w = omega_vector([1, 3], 2)
    assert w.tolist() == [1.0, 3.0] and w.dtype == np.float64
    assert omega_vector([0.5], 1).tolist() == [0.5]
    for bad in ([2.0, math.inf], [0.0, 1.0], [2.0, math.nan]):
        with pytest.raises(ConfigError, match="reference_omega"):
            omega_vector(bad, 2)
    ref = ReferenceModel(np.array([2, 1]), 0.02)
    assert ref.omega.dtype == np.float64 and ref.dt == 0.02


def test_paper_scenario_defaults():
    sc = paper_scenario()
    assert sc.duration == 20.0 and sc.targets.shape == (1, 4) and sc.times.tolist() == [1.0]


def test_a_valid_scenario_parses_to_its_values_and_boundaries_hold():
    sc = parse_scenario(
        {
            "duration": 3600,
            "steps": [{"t": 0, "target": [1, 2]}, {"t": 0, "target": [3, 4]}, {"t": 3600, "target": [5, 6]}],
        },
        2,
    )
    assert sc.times.tolist() == [0.0, 0.0, 3600.0] and sc.duration == 3600.0
    assert sc.targets.tolist() == [[1.0, 2.0], [3.0, 4.0], [5.0, 6.0]] and sc.targets.dtype == np.float64
    assert parse_scenario({"duration": 0.5, "steps": [{"t": 0.5, "target": [1.0]}]}, 1).duration == 0.5
    with pytest.raises(ConfigError, match=r"^<scenario>: 'duration'"):
        parse_scenario({"duration": 0, "steps": [{"t": 0, "target": [1.0]}]}, 1)


@pytest.mark.parametrize(
    ("data", "needle"),
    [
        ({"steps": [{"t": 0, "target": [0.0]}]}, "'duration' must be a number"),  # no duration
        ({"duration": 1.0}, "a mapping with keys"),  # no steps
        ({"duration": 1.0, "steps": [{"t": 0, "target": [0.0]}], "x": 1}, "a mapping with keys"),
        ({"duration": True, "steps": [{"t": 0, "target": [0.0]}]}, "'duration' must be a number"),
        ({"duration": 3600.5, "steps": [{"t": 0, "target": [0.0]}]}, "'duration' must be a number"),
        ({"duration": 5, "steps": [{"t": True, "target": [0.0]}]}, "steps[0].t must be in"),
        ({"duration": 5, "steps": [{"t": -0.1, "target": [0.0]}]}, "steps[0].t must be in"),
    ],
)
def test_more_bad_scenarios(data, needle):
    with pytest.raises(ConfigError) as exc:
        parse_scenario(data, 1, "sc.yaml")
    assert needle in str(exc.value)


def test_scenario_files_and_the_scenario_parameter(tmp_path):
    from heli_lmi_ros.paths import config_file
    from heli_lmi_ros.scenario_file import load_scenario, scenario_from

    sc = load_scenario(str(config_file("scenario_paper.yaml")), 4)
    paper = scenario_from({"scenario": "paper", "duration": 20.0}, 4)
    assert np.array_equal(sc.targets, paper.targets) and np.array_equal(sc.times, paper.times)
    assert scenario_from({"scenario": "paper", "duration": 7.0}, 2).duration == 7.0
    assert scenario_from({"scenario": "paper", "duration": 7.0}, 2).targets.shape == (1, 2)
    assert scenario_from({"scenario": "", "duration": 7.0}, 4) is None
    path = tmp_path / "s.yaml"
    path.write_text("duration: 2.0\nsteps:\n  - {t: 0.5, target: [1.0]}\n")
    assert scenario_from({"scenario": str(path), "duration": 9.0}, 1).times.tolist() == [0.5]
    path.write_text("duration: [2.0\n")
    with pytest.raises(ConfigError) as exc:
        load_scenario(str(path), 1)
    assert str(exc.value) == f"{path}:2:1: not valid YAML: expected ',' or ']', but got '<stream end>'"
    with pytest.raises(ConfigError) as exc:
        load_scenario(str(tmp_path / "none.yaml"), 1)
    assert str(exc.value) == f"{tmp_path / 'none.yaml'}: cannot read scenario (No such file or directory)"


def test_a_bad_scenario_file_names_itself(tmp_path):
    from heli_lmi_ros.scenario_file import load_scenario

    path = tmp_path / "s.yaml"
    path.write_text("duration: -1.0\nsteps: []\n")
    with pytest.raises(ConfigError) as exc:
        load_scenario(str(path), 1)
    assert str(exc.value).startswith(f"{path}: 'duration'")
