"""Excitation signals, excitation flights and ``heli-lmi identify`` against the linear plant's true model."""

from __future__ import annotations

import json
import math
import re

import numpy as np
import pytest
import yaml
from scipy.integrate import quad

from heli_lmi_ros import topics
from heli_lmi_ros.analysis.excitation import Manoeuvre, Plan, default_plan, doublet_3211, log_chirp, multisine
from heli_lmi_ros.analysis.excitation_flight import EXCITATION, fly
from heli_lmi_ros.analysis.identify import (
    DOMINANT,
    FITTED,
    REQUIRED,
    identify,
    robust_parameters,
    uncertainty_bounds,
)
from heli_lmi_ros.bag.recording import BagError, BagWriter, read_bag
from heli_lmi_ros.cli import main
from heli_lmi_ros.errors import ConfigError
from heli_lmi_ros.model.actuators import ActuatorModel
from heli_lmi_ros.model.hover import HeliModel, build_matrices, load_model
from heli_lmi_ros.model.uncertainty import DEFAULT_GROUPS, from_params
from heli_lmi_ros.pipeline import build_design
from heli_lmi_ros.settings import load_config, validate

#: Odometry noise of the truth flights: velocity m/s, rate rad/s, attitude rad (GPS/INS-class).
NOISE = (0.02, 0.005, 0.002)
#: Noisier odometry (a small vehicle's INS): 0.05 m/s, 0.01 rad/s, 0.005 rad.
NOISE_REALISTIC = (0.05, 0.01, 0.005)
DELAY = 0.02  # s, transport delay of the plant (no servo)
#: The perturbed true model: +-15 % on every dominant derivative but two, and on Nv.
PERTURBATION = {
    "Xu": 0.15,
    "Yv": -0.15,
    "Lb": -0.15,
    "Ma": 0.15,
    "tau_f": 0.15,
    "Alon": -0.15,
    "Blat": 0.15,
    "Zw": 0.15,
    "Zcol": -0.15,
    "Nr": 0.15,
    "Nped": -0.15,
    "Nv": -0.15,
}


def perturbed(model: HeliModel, rel: dict[str, float]) -> HeliModel:
    params = {k: v * (1.0 + rel.get(k, 0.0)) for k, v in model.params.items()}
    A, B = build_matrices(params, model.g)
    return HeliModel("perturbed", A, B, params, model.g)


def delay_plant() -> ActuatorModel:
    return ActuatorModel(np.zeros(4), np.ones(4), actuator_delay=DELAY)


# -- signals ---------------------------------------------------------------------------------------------
def test_log_chirp_phase_is_the_integral_of_its_frequency():
    """Zero crossings over the sweep = (integral of w0 (w1/w0)^(t/T) dt) / pi, within one."""
    T, w0, w1 = 20.0, 0.3, 15.0
    t = np.linspace(0.0, T, 400_001)[:-1]
    s = log_chirp(t, 0.1, T, w0, w1)
    crossings = np.count_nonzero(np.signbit(s[1:]) != np.signbit(s[:-1]))
    phase, _ = quad(lambda x: w0 * (w1 / w0) ** (x / T), 0.0, T)
    assert abs(crossings - phase / math.pi) <= 1.0
    assert np.abs(s).max() <= 0.1
    assert np.all(log_chirp(np.array([-0.01, T, T + 1.0]), 0.1, T, w0, w1) == 0.0)


def test_3211_pulses_and_integral():
    """+A 3 units, -A 2, +A 1, -A 1: the integral is A * unit, and 0 after 7 units."""
    unit, amp = 0.4, 0.05
    mids = (np.array([0.5, 1.5, 2.5, 3.5, 4.5, 5.5, 6.5, 7.5]) * unit).tolist()
    assert doublet_3211(np.array(mids), amp, unit).tolist() == [amp, amp, amp, -amp, -amp, amp, -amp, 0.0]
    t = np.linspace(0.0, 8 * unit, 80_001)
    assert np.trapezoid(doublet_3211(t, amp, unit), t) == pytest.approx(amp * unit, rel=1e-3)


def test_multisine_spectrum_is_the_band_and_its_peak_the_amplitude():
    """One period sampled at 100 Hz: the DFT is nonzero exactly at the harmonics inside [w0, w1].

    Outside the band only the clipping at the peak found on the 8192-point grid leaks (a sample moves by the
    grid's peak error, about 1e-6 A here), so those bins are below 1e-5 of the in-band ones.
    """
    T, w0, w1, amp = 20.0, 0.3, 15.0, 0.07
    n = 2000
    s = multisine(np.arange(n) * T / n, amp, T, w0, w1)
    spectrum = np.abs(np.fft.rfft(s)) / n
    k = np.arange(spectrum.size)
    inside = (k * 2 * math.pi / T >= w0) & (k * 2 * math.pi / T <= w1)
    assert spectrum[~inside].max() < 1e-5 * spectrum[inside].min()
    assert np.abs(s).max() <= amp and np.abs(s).max() > 0.9 * amp


def test_plan_excites_one_channel_at_a_time():
    plan = default_plan()
    t = np.arange(0.0, plan.duration + 1.0, 0.01)
    e = np.array([plan.value(v) for v in t])
    assert np.count_nonzero(e, axis=1).max() == 1
    assert np.all(np.abs(e).max(axis=0) == pytest.approx(0.08))
    with pytest.raises(ValueError, match="overlap"):
        Plan((Manoeuvre("lon", "chirp", 0.0, 0.1, 5.0), Manoeuvre("lat", "3211", 4.0, 0.1, 2.0)))


# -- flights ---------------------------------------------------------------------------------------------
def test_flight_aborts_at_the_attitude_limit(model, tmp_path):
    """A sweep too large for a 0.05 rad limit stops the flight: no recorded state passes it, ERROR says why."""
    plan = Plan((Manoeuvre("lon", "chirp", 0.5, 0.5, 10.0),))
    res = fly(model, plan, tmp_path / "bag", attitude_limit=0.05)
    assert res.aborted.startswith("attitude limit 0.05 rad passed")
    assert np.abs(res.x[:, [2, 3]]).max() <= 0.05
    assert res.t[-1] < plan.duration
    diag = read_bag(tmp_path / "bag", [topics.DIAGNOSTICS.name])[topics.DIAGNOSTICS.name]
    assert diag[-1][1].status[0].level == 2 and diag[-1][1].status[0].message == res.aborted


def test_flight_records_cmd_as_controller_plus_excitation(model, tmp_path):
    """The recorded excitation is the plan at each command time; it is in the recorded cmd."""
    plan = Plan((Manoeuvre("col", "3211", 0.2, 0.1, 1.4),))
    res = fly(model, plan, tmp_path / "bag", duration=2.0, start_time=50.0)
    data = read_bag(tmp_path / "bag", [topics.CMD.name, EXCITATION.name])
    times = np.array([t for t, _ in data[EXCITATION.name]])
    assert np.array_equal(times, np.round((res.t + 50.0) * 1e9).astype(np.int64))
    recorded = np.array([m.data for _, m in data[EXCITATION.name]])
    assert np.array_equal(recorded, [plan.value(t) for t in res.t]) and np.abs(recorded[:, 2]).max() == 0.1
    assert np.array_equal(np.array([m.data for _, m in data[topics.CMD.name]]), res.cmd)


# -- refusals --------------------------------------------------------------------------------------------
def test_identify_refuses_a_short_bag(model, tmp_path):
    fly(model, default_plan(), tmp_path / "bag", duration=15.0)
    with pytest.raises(BagError, match=r"too short to identify: 15\.0 s"):
        identify(tmp_path / "bag")


def test_identify_refuses_a_bag_without_excitation(model, tmp_path, capsys):
    """The library raises BagError; the command says so in one line (exit 2) and writes nothing."""
    fly(model, Plan(()), tmp_path / "bag", duration=30.0, noise=NOISE)
    with pytest.raises(BagError, match="no excitation"):
        identify(tmp_path / "bag")
    out = tmp_path / "m.yaml"
    assert main(["identify", str(tmp_path / "bag"), "--out", str(out), "--robust-config", str(tmp_path / "r")]) == 2
    err = capsys.readouterr().err
    assert "no excitation (its excitation topic is zero throughout)" in err and err.count("\n") == 1
    assert not out.exists() and not (tmp_path / "r").exists()


def test_identify_refuses_a_control_derivative_it_cannot_pin_down(model, tmp_path, capsys, monkeypatch):
    """Only the lateral cyclic swept: the worst-known control derivative is refused by name.

    The first-pass errors of the derivatives the flight leaves unexcited are a few percent (the closed loop's
    noise feedback excites them a little; which is worst depends on the noise draw), so the 10 % rule lets
    them pass; at a 2 % rule the worst is refused, in one line, before anything is written.
    """
    fly(model, Plan((Manoeuvre("lat", "chirp", 1.0, 0.08, 20.0),)), tmp_path / "bag", duration=25.0, noise=NOISE)
    monkeypatch.setattr("heli_lmi_ros.analysis.identify.MAX_RELATIVE_ERROR", 0.02)
    out = tmp_path / "m.yaml"
    assert main(["identify", str(tmp_path / "bag"), "--out", str(out)]) == 2
    err = capsys.readouterr().err
    names = "|".join(REQUIRED)
    assert re.search(rf"too little excitation to identify: ({names}) would have a \d+ % standard error \(> 2 %\)", err)
    assert err.count("\n") == 1 and not out.exists()


def test_identify_refuses_a_flight_whose_response_is_noise(model, tmp_path):
    """Without the excitation topic (another recorder), a hover's response is its noise: the fit explains little."""
    fly(model, Plan(()), tmp_path / "bag", duration=21.0, noise=NOISE)
    data = read_bag(tmp_path / "bag", [topics.ODOM.name, topics.CMD.name])
    with BagWriter(tmp_path / "copy", (topics.ODOM, topics.CMD)) as out:
        for topic, msgs in data.items():
            for t_ns, msg in msgs:
                out.write(topic, msg, t_ns)
    with pytest.raises(BagError, match=r"too little excitation to identify: the model explains \d+ % of [pqr] \(VAF"):
        identify(tmp_path / "copy")


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["--delay", "-0.01"], "--delay must be in [0, 0.2] s, got -0.01"),
        (["--delay", "nan"], "--delay must be in [0, 0.2] s, got nan"),
        ([], "no such bag"),
        (["--bounds-sigma", "0"], "--bounds-sigma must be a positive number of standard errors, got 0.0"),
        (["--bounds-sigma", "inf"], "--bounds-sigma must be a positive number of standard errors, got inf"),
    ],
)
def test_cli_bad_input_exits_2_in_one_line(tmp_path, capsys, args, message):
    assert main(["identify", str(tmp_path / "missing"), "--out", str(tmp_path / "m.yaml"), *args]) == 2
    err = capsys.readouterr().err
    assert message in err and err.count("\n") == 1
    assert not (tmp_path / "m.yaml").exists()


def test_cli_refuses_robust_config_paths_before_reading_the_bag(tmp_path, capsys):
    """An existing --robust-config (without --force), or the --out file itself: exit 2, one line, no bag read."""
    existing = tmp_path / "robust.yaml"
    existing.write_text("keep")
    base = ["identify", str(tmp_path / "missing"), "--out", str(tmp_path / "m.yaml"), "--robust-config"]
    assert main([*base, str(existing)]) == 2
    assert f"--robust-config {existing}: file exists; choose a new name or pass --force" in capsys.readouterr().err
    assert main([*base, str(tmp_path / "m.yaml")]) == 2
    assert "is the --out model file" in capsys.readouterr().err
    assert existing.read_text() == "keep" and not (tmp_path / "m.yaml").exists()


#: The plan of the noisier flight: longer cyclic pulses (3-2-1-1 unit 0.6 s) at peak 0.12, and a looser velocity
#: hold, so that u and v wander more (up to 3.2 m/s; attitude up to 0.36 rad of the 0.5 rad limit).  With
#: the default plan Xu's standard error is 3.4 % at this noise; with this one 1.5 %.
SPEED_PLAN = default_plan((0.12, 0.12, 0.08, 0.08), unit=0.6)
SPEED_INTEGRAL_WEIGHT = 1e-4


# -- truth tests (a 90 s flight and the fit each take 10-20 s) --------------------------------------------
@pytest.fixture(scope="module")
def truth_bags(tmp_path_factory) -> dict[str, tuple]:
    """The packaged model at 100 Hz odometry; a +-15 % perturbed one at 200 Hz from t = 1000 s, and noisier."""
    root = tmp_path_factory.mktemp("identify")
    nominal = load_model()
    bags = {}
    for name, true, rate, start, noise, plan, weight in (
        ("nominal", nominal, 100.0, 0.0, NOISE, default_plan(), 1e-3),
        ("perturbed", perturbed(nominal, PERTURBATION), 200.0, 1000.0, NOISE, default_plan(), 1e-3),
        ("noisy", perturbed(nominal, PERTURBATION), 100.0, 0.0, NOISE_REALISTIC, SPEED_PLAN, SPEED_INTEGRAL_WEIGHT),
    ):
        path = root / name
        res = fly(
            true, plan, path, 90.0, 100.0, rate, delay_plant(), noise, start_time=start, seed=3, integral_weight=weight
        )
        assert not res.aborted
        bags[name] = (path, true)
    return bags


@pytest.fixture(scope="module")
def identified(truth_bags) -> dict[str, object]:
    """identify's result on each truth bag (the delay estimated)."""
    return {name: identify(path) for name, (path, _) in truth_bags.items()}


@pytest.mark.slow
@pytest.mark.parametrize("case", ["nominal", "perturbed"])
def test_identify_recovers_the_true_model(truth_bags, identified, case):
    """Dominant derivatives within 3 %, every fitted one within 4 standard errors, the delay within 1 ms.

    The perturbed case starts 15 % away, so a fit that returned its prior would fail by 15 %.
    """
    _, true = truth_bags[case]
    res = identified[case]
    for key in DOMINANT:
        assert res.values[key] == pytest.approx(true.params[key], rel=0.03), key
    for key in FITTED:  # the Cramér-Rao bound describes the scatter (white noise, exact model structure)
        assert abs(res.values[key] - true.params[key]) <= 4.0 * res.standard_errors[key], key
    assert res.values["delay"] == pytest.approx(DELAY, abs=1e-3)
    assert min(v["vaf_percent"] for v in res.fit.values()) > 95.0


@pytest.mark.slow
def test_identify_with_noisier_odometry_meets_the_3_percent_goal(truth_bags, identified):
    """0.05 m/s, 0.01 rad/s, 0.005 rad on the speed plan: dominant ones within 3 %, every fitted within 4 sigma.

    Xu's standard error is 1.5 % here (seeds 3-5; its information is the velocities' slow wander, under the
    largest noise), so 3 % is two of them; the others' errors are below 0.6 %.
    """
    _, true = truth_bags["noisy"]
    res = identified["noisy"]
    assert res.standard_errors["Xu"] / abs(res.values["Xu"]) < 0.02  # the plan's point: below the 3.4 % of the default
    for key in DOMINANT:
        assert res.values[key] == pytest.approx(true.params[key], rel=0.03), key
    for key in FITTED:
        assert abs(res.values[key] - true.params[key]) <= 4.0 * res.standard_errors[key], key
    assert res.values["delay"] == pytest.approx(DELAY, abs=1e-3)


@pytest.mark.slow
def test_uncertainty_bounds_hold_every_fitted_key_within_k_sigma(identified, tmp_path):
    """The set's vertices span each fitted key's estimate +- k se, exactly so for each group's worst key.

    The referee is the vertex models of :mod:`heli_lmi_ros.model.uncertainty` (tau_f through 1/tau_f), not the
    bound formula; the plain groups' bounds are also k se / |value| of their worst key, as the brief states.
    """
    res, k = identified["noisy"], 2.0
    bounds = uncertainty_bounds(res, k)
    params = validate(robust_parameters(res, tmp_path / "model.yaml", k))
    assert params["design"] == "robust" and params["uncertainty_bounds"] == bounds
    assert params["uncertainty_groups"] == list(DEFAULT_GROUPS)
    vertices = from_params(params, res.model).vertices()
    assert len(vertices) == 64
    for group, bound in zip(DEFAULT_GROUPS, bounds, strict=True):
        keys = [key for key in group.partition(":")[2].split(",") if key in FITTED]
        rel = {key: k * res.standard_errors[key] / abs(res.values[key]) for key in keys}
        if "tau_f" not in keys:
            assert bound == max(rel.values())
        tight = []
        for key in keys:
            span = [v.params[key] for v in vertices]
            lo, hi = res.values[key] - k * res.standard_errors[key], res.values[key] + k * res.standard_errors[key]
            eps = 1e-12 * abs(res.values[key])  # a few roundings of p (1 +- delta), or of tau_f / (1 +- delta)
            assert min(span) <= lo + eps and max(span) >= hi - eps, key
            tight.append(abs(min(span) - lo) <= eps or abs(max(span) - hi) <= eps)
        assert any(tight), group  # not wider than the worst key needs


@pytest.mark.slow
def test_robust_parameters_refuse_a_bound_of_one(identified, tmp_path):
    """At 100 sigma Xu's +-150 % leaves its sign open: refused in one line naming the group."""
    with pytest.raises(ConfigError, match=r"^uncertainty group 'force' would need a bound of [\d.]+ at 100 sigma"):
        robust_parameters(identified["noisy"], tmp_path / "model.yaml", 100.0)


@pytest.mark.slow
def test_servos_known_or_lumped_into_the_delay(model, tmp_path):
    """The packaged loop's servos (36/44 rad/s) and 40 ms: given the servos, within 3 % and the delay to 1 ms.

    Lumped into the delay instead, the servo lag biases the rotor derivatives beyond 3 % (the negative control:
    the servo model matters, and the test can tell).
    """
    servos = ActuatorModel(np.array([36.0, 36.0, 36.0, 44.0]), np.array([0.5, 0.5, 0.5, 0.6]), actuator_delay=0.04)
    fly(model, default_plan(), tmp_path / "bag", 90.0, actuator=servos, noise=NOISE, seed=3)
    known = identify(tmp_path / "bag", servos=servos)
    for key in DOMINANT:
        assert known.values[key] == pytest.approx(model.params[key], rel=0.03), key
    assert known.values["delay"] == pytest.approx(0.04, abs=1e-3)
    lumped = identify(tmp_path / "bag")
    assert max(abs(lumped.values[k] / model.params[k] - 1.0) for k in ("Lb", "tau_f", "Alon", "Blat")) > 0.03
    assert lumped.values["delay"] > 0.05  # the servos' lag, about 2 zeta / omega = 28 ms, added


@pytest.mark.slow
def test_cli_writes_a_model_file_that_loads(truth_bags, tmp_path, capsys):
    """--delay given; the file loads to the identified values, its sources name the bag, --out is not overwritten."""
    path, true = truth_bags["perturbed"]
    out = tmp_path / "identified.yaml"
    args = [
        "identify",
        str(path),
        "--out",
        str(out),
        "--delay",
        str(DELAY),
        "--json",
        "--figure",
        str(tmp_path / "f.png"),
    ]
    assert main(args) == 0
    rep = json.loads(capsys.readouterr().out)
    assert (tmp_path / "f.png").stat().st_size > 0 and rep["figure"] == str(tmp_path / "f.png")
    identified = load_model(out)
    for key in FITTED:
        assert identified.params[key] == rep["parameters"][key]["value"]
    assert identified.params["Lb"] == pytest.approx(true.params["Lb"], rel=0.03)
    text = out.read_text()
    assert f"IDENTIFIED from {path}" in text and text.count(f"identified from {path}") == len(FITTED)
    assert rep["parameters"]["delay"] == {"prior": DELAY, "value": DELAY, "standard_error": 0.0}
    # 3 sigma of the worst fitted key per default group, relative to its value
    force = [k for k in DEFAULT_GROUPS[0].partition(":")[2].split(",") if k in FITTED]
    rel = [3 * rep["parameters"][k]["standard_error"] / abs(rep["parameters"][k]["value"]) for k in force]
    assert rep["bounds_sigma"] == 3.0 and rep["uncertainty_bounds"][0] == max(rel)
    assert main(["identify", str(path), "--out", str(out)]) == 2
    assert f"--out {out}: file exists; choose a new name or pass --force" in capsys.readouterr().err


#: Two groups (4 vertices): the robust SDP test's set, whose synthesis takes seconds, not the minutes of 64.
TWO_GROUPS = (
    "airframe:" + ",".join(k for k in FITTED if k != "tau_f"),
    "rotor_lag:tau_f",
)


@pytest.mark.slow
def test_identified_model_synthesises_certified_gains(truth_bags, identified, tmp_path, capsys):
    """The identified (noisier) model: the default design certified, and design: robust over its set.

    The command takes the groups from ``--config`` (two groups, 4 vertices: a robust synthesis of seconds,
    not the minutes of 64); the default groups' parameters validate and build their 64 vertex models.
    """
    path, _ = truth_bags["noisy"]
    groups = tmp_path / "groups.yaml"
    vehicle = {"servo_omega": [0.0], "uncertainty_groups": list(TWO_GROUPS)}  # the flight's ideal servos
    groups.write_text(yaml.safe_dump({"/**": {"ros__parameters": vehicle}}))
    out, robust = tmp_path / "identified.yaml", tmp_path / "robust.yaml"
    args = ["identify", str(path), "--out", str(out), "--config", str(groups), "--robust-config", str(robust)]
    assert main([*args, "--json"]) == 0
    rep = json.loads(capsys.readouterr().out)
    assert rep["robust_config"] == str(robust) and rep["uncertainty_groups"] == list(TWO_GROUPS)
    params = load_config(robust)  # the file validates as the nodes read it
    assert params["design"] == "robust" and params["uncertainty_groups"] == list(TWO_GROUPS)
    assert params["uncertainty_bounds"] == rep["uncertainty_bounds"]
    assert load_model(params["model_file"]).params == load_model(out).params
    config = tmp_path / "params.yaml"
    config.write_text(f"/**:\n  ros__parameters:\n    model_file: {out}\n")
    assert main(["synth", "--config", str(config), "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["status"] == "certified"
    assert main(["synth", "--config", str(robust), "--json"]) == 0
    synth = json.loads(capsys.readouterr().out)
    assert synth["design"] == "robust" and synth["status"] == "certified"
    assert len(build_design(validate(robust_parameters(identified["noisy"], out))).vertices) == 64
