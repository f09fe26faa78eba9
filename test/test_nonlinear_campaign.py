"""Nonlinear campaigns: batch rows are single NonlinearPlant runs, divergence is counted, the physical mapping."""

from __future__ import annotations

import json
from dataclasses import replace

import numpy as np
import pytest
import yaml

from heli_lmi_ros.cli import main
from heli_lmi_ros.errors import ConfigError
from heli_lmi_ros.model.hover import INPUT_NAMES, STATE_NAMES
from heli_lmi_ros.model.trim import linearise, trim
from heli_lmi_ros.model.uncertainty import Group, UncertaintySet
from heli_lmi_ros.settings import validate
from heli_lmi_ros.sim.campaign import (
    PHYSICAL_OF,
    evaluate_nonlinear,
    physical_scales,
    prepare,
    run_batch,
    sample_heli,
    simulate_nonlinear_batch,
    summarise,
)
from heli_lmi_ros.sim.embedded import run_closed_loop
from heli_lmi_ros.sim.nonlinear_plant import NonlinearPlant, batch_heli, hover

K = {n: i for i, n in enumerate(STATE_NAMES)}
J = {n: i for i, n in enumerate(INPUT_NAMES)}
#: The paper steps at 1 s, flown 1.5 s on; RK4 at 5 ms (the delay and the control period whole steps): quick.
PARAMS = {"uncertainty_bounds": [0.2], "duration": 2.5, "sim_rate": 200.0, "plant_model": "nonlinear"}


@pytest.fixture(scope="module")
def nominal():
    heli, point = hover(validate({"plant_model": "nonlinear"}))
    return heli, point, linearise(heli, point)


def _factor_of(heli, scales: dict[str, float]):
    """Return the linearisation of ``heli`` with physical parameters scaled, about its own hover trim."""
    scaled = replace(heli, phys={**heli.phys, **{k: heli.phys[k] * s for k, s in scales.items()}})
    return linearise(scaled, trim(scaled, 0.0))


@pytest.mark.parametrize(
    ("keys", "entries"),
    [
        (("Lb", "Ma", "Nr"), [("A", "p", "b"), ("A", "q", "a"), ("A", "r", "r"), ("A", "p", "v"), ("A", "q", "u")]),
        (("tau_f",), [("A", "a", "a"), ("A", "b", "b")]),
        (("Alon", "Blat"), [("B", "a", "lon"), ("B", "b", "lat")]),
        (("Zcol", "Nped"), [("B", "w", "col"), ("B", "r", "ped")]),
    ],
)
def test_the_exact_mappings_move_the_linearisation_by_the_group_factor(nominal, keys, entries):
    """Inertias, tau_f, cyclic gearing, collective / pedal ranges: the derivatives they set scale by s exactly."""
    heli, _, (A0, B0) = nominal
    s = 1.2
    uset = UncertaintySet(nominals=(), groups=(Group("g", keys, 0.2),))
    A, B = _factor_of(heli, physical_scales(uset, np.array([s])))
    for which, row, col in entries:
        new, old = (A[K[row], K[col]], A0[K[row], K[col]]) if which == "A" else (B[K[row], J[col]], B0[K[row], J[col]])
        # central differences of step 1e-6 on derivatives of order 1..400: truncation and rounding below 1e-7 relative
        assert new / old == pytest.approx(s, rel=1e-7), (which, row, col)


def test_the_fuselage_areas_move_their_part_of_the_drag_derivatives(nominal):
    """Xu, Yv, Zw by S_x, S_y, S_z: in the factor's direction, by less than it (the rotor makes the rest)."""
    heli, _, (A0, _) = nominal
    s = 1.2
    uset = UncertaintySet(nominals=(), groups=(Group("force", ("Xu", "Yv", "Zw"), 0.2),))
    A, _ = _factor_of(heli, physical_scales(uset, np.array([s])))
    for name in ("u", "v", "w"):
        ratio = A[K[name], K[name]] / A0[K[name], K[name]]
        assert 1.0 < ratio < s, name
    assert {PHYSICAL_OF[k][0] for k in ("Xu", "Yv", "Zw")} == {"S_x", "S_y", "S_z"}


def test_a_parameter_of_two_groups_takes_the_product_and_one_group_counts_once():
    uset = UncertaintySet(nominals=(), groups=(Group("a", ("Lb", "Lu"), 0.2), Group("b", ("Lv",), 0.2)))
    assert physical_scales(uset, np.array([1.25, 0.8])) == pytest.approx({"Ixx": 1.0 / (1.25 * 0.8)})


def test_batch_rows_equal_single_nonlinear_plant_runs(flying):
    """Each row of the batch is run_closed_loop on a NonlinearPlant of that helicopter (servos, delay, replica)."""
    design, gains, certs = flying
    params = validate(PARAMS)
    task = prepare(params, design, gains.K, gains.L, seed=3, lags=gains.lags, plant="nonlinear")
    helis = [sample_heli(task, i) for i in range(2)]
    points = [trim(h, 0.0) for h in helis]
    run, diverged = simulate_nonlinear_batch(batch_heli(helis), points, task.spec)
    assert not diverged.any()
    dt = task.spec.dt_c / task.spec.n_sub
    for i, (h, point) in enumerate(zip(helis, points, strict=True)):
        plant = NonlinearPlant(h, point, dt, actuator=design.loop.actuator)
        single = run_closed_loop(params, None, design, (gains, certs), plant=plant)
        # numpy's vectorised sin, cos, atan2 against libm's (last bit) and a batch's inflow iterations, set by its
        # slowest row: round-off of 1e-15 a step grown by the closed loop over 500 steps stays below 1e-11
        np.testing.assert_allclose(run.x[i], single.x, rtol=0, atol=1e-11)
        np.testing.assert_allclose(run.u[i], single.u, rtol=0, atol=1e-11)
    assert np.abs(run.x[0] - run.x[1]).max() > 1e-4  # two different helicopters


def test_a_nonlinear_batch_is_its_samples_and_the_nominal_flown_together(flying):
    """run_batch of a nonlinear campaign: samples 1 and 2 (sample_heli) and the nominal as a last row."""
    design, gains, _ = flying
    task = prepare(validate(PARAMS), design, gains.K, gains.L, seed=3, lags=gains.lags, plant="nonlinear")
    out = run_batch(task, 1, 3, nominal=True)
    ref = evaluate_nonlinear(task, [sample_heli(task, 1), sample_heli(task, 2)], nominal=True)
    assert set(out) == set(ref) and set(out["nominal"]) == set(ref["nominal"])
    for key in ref:
        if key != "nominal":
            np.testing.assert_array_equal(out[key], ref[key], err_msg=key)
    for key in ref["nominal"]:
        np.testing.assert_array_equal(out["nominal"][key], ref["nominal"][key], err_msg=key)
    assert out["ise"].shape == (2, 4) and np.abs(out["ise"][0] - out["ise"][1]).max() > 0.0


def test_a_diverging_or_untrimmable_sample_is_counted_not_a_crash(flying):
    design, gains, _ = flying
    task = prepare(validate(PARAMS), design, gains.K, gains.L, seed=3, lags=gains.lags, plant="nonlinear")
    heli = task.heli
    reversed_cyclic = replace(heli, phys={**heli.phys, "K_cyc": -heli.phys["K_cyc"]})  # positive attitude feedback
    no_cyclic = replace(heli, phys={**heli.phys, "K_cyc": 0.0})  # nothing tilts the rotor: no hover trim
    with pytest.raises(ConfigError, match="no trim found"):
        trim(no_cyclic, 0.0)
    out = evaluate_nonlinear(task, [heli, reversed_cyclic, no_cyclic])
    alone = evaluate_nonlinear(task, [heli])
    assert out["diverged"].tolist() == [False, True, True]
    assert np.isinf(out["ise"][1:]).all() and np.isfinite(out["ise"][0]).all()
    np.testing.assert_allclose(out["ise"][0], alone["ise"][0], rtol=1e-12)  # rows do not leak into each other
    np.testing.assert_allclose(out["envelope_sum"], alone["envelope_sum"], rtol=0, atol=1e-12)  # diverged left out
    # the nominal as a row after them: its figures its own run's (to the batch's round-off), and out of the envelope
    both = evaluate_nonlinear(task, [reversed_cyclic, no_cyclic], nominal=True)
    assert both["diverged"].tolist() == [True, True] and both["nominal"]["diverged"].tolist() == [False]
    for key in ("ise", "peak_error", "peak_u", "saturated_fraction", "envelope_sum"):
        np.testing.assert_allclose(both["nominal"][key], alone[key], rtol=1e-12, atol=1e-12, err_msg=key)
    assert np.isinf(both["envelope_min"]).all() and not both["envelope_sum"].any()  # no sample flew to the end
    summary = summarise(out, design, alone)
    assert summary["unstable"] == 2 and summary["stable_fraction"] == pytest.approx(1.0 / 3.0)
    assert summary["ise"]["u"]["max"] == np.inf and "max_real_eig" not in summary


@pytest.mark.slow
def test_cli_campaign_plant_nonlinear_reports_the_nonlinear_summary(tmp_path, capsys):
    config = tmp_path / "set.yaml"
    config.write_text(yaml.safe_dump({"/**": {"ros__parameters": {"uncertainty_bounds": [0.2], "duration": 1.5}}}))
    out = tmp_path / "out"
    args = ["campaign", "--config", str(config), "--plant", "nonlinear", "--samples", "2", "--json", "--out", str(out)]
    assert main(args) == 0
    rep = json.loads(capsys.readouterr().out)
    assert rep["figure"] == str(out / "campaign.png") and (out / "campaign.png").stat().st_size > 10_000
    s = rep["summary"]
    assert rep["plant"] == "nonlinear" and s["samples"] == 2 and s["unstable"] == 0 and s["stable_fraction"] == 1.0
    assert "max_real_eig" not in s and set(rep["not_varied"]) == {"Xa", "Yb", "Za", "Zb", "Zr", "Ab", "Ba"}
    assert s["ise"]["u"]["min"] <= s["ise"]["u"]["max"] < np.inf


def test_a_nonlinear_campaign_refuses_the_trim_map_it_does_not_fly(flying):
    design, gains, _ = flying
    with pytest.raises(ConfigError, match="trim_feedforward"):
        prepare(validate({**PARAMS, "trim_feedforward": True}), design, gains.K, gains.L, 0, gains.lags, "nonlinear")
