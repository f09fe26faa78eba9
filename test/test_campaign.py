"""Batched Monte-Carlo loop: equal to the single-run loop, independent of batching and of where batches run."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
import yaml
from models import write_model_with

from heli_lmi_ros.bag.messages import measured_state
from heli_lmi_ros.certify.sampled import flying_loop, spectral_radius
from heli_lmi_ros.errors import ConfigError
from heli_lmi_ros.model.actuators import IDEAL_PARAMS
from heli_lmi_ros.paths import config_file
from heli_lmi_ros.pipeline import build_design
from heli_lmi_ros.settings import load_config, validate
from heli_lmi_ros.sim import campaign
from heli_lmi_ros.sim.campaign import BatchRun, batch_metrics, batches, evaluate, prepare, run_campaign, simulate_batch
from heli_lmi_ros.sim.embedded import run_closed_loop

ROBUST = config_file("heli_lmi_robust.yaml")


@pytest.fixture(scope="module")
def task(certified):
    design, gains, _ = certified
    return prepare(load_config(ROBUST), design, gains.K, gains.L, seed=11)


@pytest.fixture(scope="module")
def singles(task, certified, tmp_path_factory):
    """Three samples of the set run one by one through embedded.run_closed_loop, from model files."""
    _, gains, certs = certified
    models = [task.uset.sample_model(i, task.seed) for i in range(3)]
    out = []
    for i, m in enumerate(models):
        params = validate(
            {**IDEAL_PARAMS, "model_file": write_model_with(m.params, tmp_path_factory.mktemp("m") / f"s{i}.yaml")}
        )
        sample_design = build_design(params)
        assert np.array_equal(sample_design.model.A, m.A) and np.array_equal(sample_design.model.B, m.B)
        out.append(run_closed_loop(params, None, sample_design, (gains, certs)))
    return np.stack([m.A for m in models]), np.stack([m.B for m in models]), out


def test_batched_loop_equals_the_single_run_loop_on_each_sample(task, singles):
    A, B, single = singles
    run = simulate_batch(A, B, task.spec)
    for i, res in enumerate(single):
        # numpy's vectorised sin/cos/atan2 differ from libm's in the last bit, and a period's one map from
        # its sub-steps (test_campaign_plant.py): over 2000 steps the round-off measured 1e-13 on states of
        # order 5.
        np.testing.assert_allclose(run.x[i], res.x, rtol=0, atol=1e-11)
        np.testing.assert_allclose(run.raw[i], res.raw, rtol=0, atol=1e-11)
        np.testing.assert_allclose(run.u[i], res.u, rtol=0, atol=1e-11)
    assert not np.allclose(run.x[0], run.x[1], atol=1e-6)  # the samples do differ


def test_saturation_clips_and_freezes_the_integrators_as_the_single_run(certified, tmp_path):
    design, gains, certs = certified
    scenario = tmp_path / "big.yaml"  # ten times the paper's step: far outside the certified set
    scenario.write_text(yaml.safe_dump({"duration": 10.0, "steps": [{"t": 1.0, "target": [50.0, 20.0, 20.0, 3.9]}]}))
    params = validate({**IDEAL_PARAMS, "scenario": str(scenario)})
    m = design.model
    run = simulate_batch(m.A[None], m.B[None], prepare(params, design, gains.K, gains.L, 0).spec)
    single = run_closed_loop(params, None, design, (gains, certs))
    assert (np.abs(single.raw) > 1.0).any(axis=1).sum() > 10  # the scenario does clip
    np.testing.assert_allclose(run.raw[0], single.raw, rtol=0, atol=1e-11)
    np.testing.assert_allclose(run.u[0], single.u, rtol=0, atol=1e-11)
    np.testing.assert_allclose(run.x[0], single.x, rtol=0, atol=1e-10)


def test_result_does_not_depend_on_the_batch_size(task):
    one = run_campaign(task, 5, batch=5)
    split = run_campaign(task, 5, batch=2)
    for key in ("ise", "peak_error", "peak_u", "saturated_fraction", "max_real_eig", "envelope_min", "envelope_max"):
        np.testing.assert_array_equal(one[key], split[key], err_msg=key)
    # the envelope sum adds the batches' partial sums in another order
    np.testing.assert_allclose(one["envelope_sum"], split["envelope_sum"], rtol=1e-14, atol=1e-14)
    assert batches(5, 2) == [(0, 2), (2, 4), (4, 5)]


def test_metrics_of_a_known_history(task):
    spec = task.spec
    k, p = spec.r.shape
    x = np.zeros((2, k, 11))
    x[1][:, spec.tracked_index] = spec.r  # sample 1 tracks perfectly
    raw = np.zeros((2, k, 4))
    raw[0, :10, 2] = 1.5  # sample 0: 10 clipped instants on col
    out = batch_metrics(BatchRun(x, raw, np.clip(raw, -1, 1)), spec)
    e = spec.r / spec.c
    np.testing.assert_allclose(out["ise"][0], (e * e).sum(axis=0) * spec.dt_c)
    np.testing.assert_array_equal(out["ise"][1], np.zeros(p))
    np.testing.assert_allclose(out["peak_error"][0], np.abs(e).max(axis=0))
    assert out["peak_error"][0] == pytest.approx(np.ones(p), abs=1e-3)  # r reaches its step c
    assert out["saturated_fraction"].tolist() == [10 / k, 0.0]
    assert out["peak_u"][0].tolist() == [0.0, 0.0, 1.5, 0.0]


def test_zero_gains_leave_the_integrators_marginal(task, model):
    law = task.spec.law
    spec0 = replace(task.spec, law=replace(law, K=np.zeros_like(law.K), L=np.zeros_like(law.L)))
    out = evaluate(replace(task, spec=spec0), model.A[None], model.B[None])
    assert out["max_real_eig"][0] >= -1e-12  # open-loop integrators and heading: not asymptotically stable
    assert evaluate(task, model.A[None], model.B[None])["max_real_eig"][0] < -0.5


def test_input_disturbance_is_refused(certified):
    design, gains, _ = certified
    with pytest.raises(ConfigError, match="'disturbance_std' must be 0 for a campaign"):
        prepare(validate({**IDEAL_PARAMS, "disturbance_std": 0.1}), design, gains.K, gains.L, 0)


def test_vectorised_attitude_round_trip_equals_the_message_one():
    rng = np.random.default_rng(4)
    x = rng.normal(size=(300, 11))
    x[:, 2] = rng.uniform(-1.5, 1.5, 300)  # theta inside (-pi/2, pi/2)
    x[:, [3, 10]] = rng.uniform(-7.0, 7.0, (300, 2))  # phi, psi beyond +-pi: wrapped like the message
    ref = np.array([measured_state(row) for row in x])
    np.testing.assert_allclose(campaign.measured_states(x), ref, rtol=0, atol=1e-14)
    assert np.abs(ref[:, 10]).max() <= np.pi and np.abs(x[:, 10]).max() > np.pi


def test_the_round_trip_passes_the_angles_through_where_it_cannot_wrap():
    """Inside ROUND_TRIP_PASS the angles are kept, within the message round trip's own rounding; beyond, wrapped.

    The bound: the quaternion's components carry a few eps each (sums of products of rounded sines and cosines),
    and the Euler angles recovered from them divide that by cos(theta) (atan2's arguments are of size cos(theta),
    asin's slope is 1 / cos(theta)): 8 eps / cos(theta), twice the largest seen over 200 000 states.
    """
    rng = np.random.default_rng(8)
    x = rng.normal(size=(2000, 11))
    phi, theta, psi = campaign._EULER
    x[:, [phi, psi]] = rng.uniform(-2.999, 2.999, (2000, 2))
    x[:, theta] = rng.uniform(-1.499, 1.499, 2000)
    x[:3, [phi, theta, psi]] = [[3.0, 0.1, 0.2], [0.1, -1.5, 0.2], [0.1, 0.2, 3.5]]  # on or past a bound
    x[3:5, [phi, theta, psi]] = [[0.1, np.pi / 2, 0.2], [0.2, -np.pi / 2, 0.2]]  # sin(theta) rounds beyond +-1
    out = campaign.measured_states(x)
    ref = np.array([measured_state(row) for row in x])
    assert out[3, theta] == np.pi / 2 and out[4, theta] == -np.pi / 2 and np.isfinite(out[3:5]).all()  # clipped
    x, out, ref = np.delete(x, [3, 4], axis=0), np.delete(out, [3, 4], axis=0), np.delete(ref, [3, 4], axis=0)
    np.testing.assert_array_equal(out[3:, [phi, theta, psi]], x[3:, [phi, theta, psi]])  # passed through
    bound = 8 * np.finfo(float).eps / np.cos(x[3:, theta])
    assert (np.abs(out[3:] - ref[3:]) <= bound[:, None]).all()
    np.testing.assert_allclose(out[:3], ref[:3], rtol=0, atol=1e-14)  # the round trip itself
    assert out[2, psi] == pytest.approx(3.5 - 2 * np.pi, abs=1e-14) and not (out[:, campaign._FLAP]).any()


def test_batched_loop_that_flies_equals_the_single_runs(flying, tmp_path):
    """Servos, delay line, replica and FIR taps in the batch: each sample is its embedded run (Plant + Controller)."""
    design, gains, certs = flying
    params = validate({"uncertainty_bounds": [0.2, 0.2, 0.2, 0.2, 0.1, 0.2], "duration": 6.0})
    task = prepare(params, design, gains.K, gains.L, seed=5, lags=gains.lags)
    assert task.spec.actuator is not None and task.spec.law.replica is not None and task.spec.law.lags == gains.lags
    models = [task.uset.sample_model(i, task.seed) for i in range(2)]
    run = simulate_batch(np.stack([m.A for m in models]), np.stack([m.B for m in models]), task.spec)
    for i, m in enumerate(models):
        p_i = validate({**params, "model_file": write_model_with(m.params, tmp_path / f"s{i}.yaml")})
        single = run_closed_loop(p_i, None, build_design(p_i), (gains, certs))
        np.testing.assert_allclose(run.x[i], single.x, rtol=0, atol=1e-11)
        np.testing.assert_allclose(run.u[i], single.u, rtol=0, atol=1e-12)
    assert not np.allclose(run.x[0], run.x[1])  # two different models
    # the loop that flies around each model: its spectral radius as a rate
    eig = campaign.max_real_eig(design, np.stack([m.A for m in models]), np.stack([m.B for m in models]), gains.K)
    assert np.all(eig < 0.0)
    assert eig[0] != eig[1]


def test_each_sample_flies_its_own_actuator_and_the_replica_stays_nominal(flying):
    """Per-sample servos and delay: max_real_eig against the flying loop built per sample with the nominal replica.

    A sample's figures do not depend on its batch (rows with other delays cut elsewhere), and the actuator's
    draws change the runs but not the models.  The nonlinear campaign refuses the actuator groups.
    """
    design, gains, _ = flying
    groups = {"uncertainty_servo_omega": 0.2, "uncertainty_actuator_delay": [0.02, 0.05]}
    params = validate({"uncertainty_bounds": [0.1], "duration": 2.0, **groups})
    task = prepare(params, design, gains.K, gains.L, seed=2, lags=gains.lags)
    out = campaign.run_batch(task, 0, 3)
    spec, C_t = design.loop, design.system.C_t[:, : design.model.A.shape[0]]
    zero = np.zeros((gains.K.shape[0], C_t.shape[0]))  # the margins' loop: K alone
    for i in range(3):
        act = task.uset.sample_actuator(i, 2, spec.actuator)
        A, B = task.uset.sample(i, 2)
        loop = flying_loop(replace(design.model, A=A, B=B), act, spec.actuator, spec.Ts, C_t, gains.K, zero)
        assert out["max_real_eig"][i] == pytest.approx(np.log(spectral_radius(loop.closed)) / spec.Ts, rel=1e-12)
    alone = campaign.run_batch(task, 2, 3)
    for key in ("ise", "peak_error", "peak_u", "max_real_eig"):
        np.testing.assert_allclose(alone[key][0], out[key][2], rtol=1e-9, atol=0)
    nominal = campaign.run_batch(
        prepare(
            validate({**params, "uncertainty_servo_omega": 0.0, "uncertainty_actuator_delay": [0.0, 0.0]}),
            design,
            gains.K,
            gains.L,
            seed=2,
            lags=gains.lags,
        ),
        0,
        3,
    )
    assert (np.abs(nominal["ise"] - out["ise"]) > 1e-6 * np.abs(out["ise"])).all()
    with pytest.raises(ConfigError, match="the actuator's uncertainty is flown on the linear plant only"):
        prepare(params, design, gains.K, gains.L, seed=2, lags=gains.lags, plant="nonlinear")
