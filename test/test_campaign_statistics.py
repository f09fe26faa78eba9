"""The campaign's figures, eigenvalues, batching and summary, on Riccati gains (no SDP, no synthesis).

Referees: per-sample loops by hand for the figures, numpy's eigenvalues of eq. 5 built from
:func:`heli_lmi_ros.tracking.augment`, the sampled design model's spectral radius for the loop that
flies, and quantiles read off sorted data.
"""

from __future__ import annotations

import sys

import numpy as np
import pytest
import yaml
from models import write_model_with
from scipy.linalg import solve_continuous_are, solve_discrete_are

from heli_lmi_ros.core.augmentation import augment
from heli_lmi_ros.errors import ConfigError
from heli_lmi_ros.model.actuators import IDEAL_PARAMS
from heli_lmi_ros.model.uncertainty import from_params
from heli_lmi_ros.pipeline import build_design
from heli_lmi_ros.settings import validate
from heli_lmi_ros.sim.campaign import (
    BatchRun,
    CampaignTask,
    batch_metrics,
    batches,
    closed_loop_eigenvalues,
    evaluate,
    max_real_eig,
    prepare,
    run_batch,
    run_campaign,
    simulate_batch,
    summarise,
)

GROUPS = {"uncertainty_groups": ["cyclic:Alon,Alat,Blon,Blat", "heave:Zw,Zcol"], "uncertainty_bounds": [0.3]}


def _params(tmp_path, **extra):
    scenario = tmp_path / "step.yaml"
    scenario.write_text(yaml.safe_dump({"duration": 1.0, "steps": [{"t": 0.1, "target": [1.0, -0.5, 0.3, 0.4]}]}))
    return validate({**IDEAL_PARAMS, **GROUPS, "scenario": str(scenario), **extra})


def _lqr(design):
    """Continuous LQR on eq. 3's augmentation (m, n+p): a stable law without an SDP."""
    sys_ = design.system
    Q = np.eye(sys_.A_a.shape[0]) * 1e-2
    Q[-sys_.p :, -sys_.p :] = np.eye(sys_.p)
    P = solve_continuous_are(sys_.A_a, sys_.B2, Q, np.eye(sys_.m) * 10.0)
    return -(sys_.B2.T @ P) / 10.0


@pytest.fixture
def task(tmp_path) -> CampaignTask:
    params = _params(tmp_path)
    design = build_design(params)
    K = _lqr(design)
    return prepare(params, design, K, -K[:, [0, 1, 8, 10]], seed=7)


def test_figures_of_a_hand_made_history(task):
    spec = task.spec
    k, p = spec.r.shape
    rng = np.random.default_rng(3)
    x = rng.normal(0.0, 1.0, (3, k, 11))
    raw = rng.uniform(-0.9, 0.9, (3, k, 4))
    raw[0, 5, 1] = -1.5  # clipped below
    raw[1, 7, 2] = 1.0  # on the limit: not clipped
    raw[2, [2, 9], 3] = [1.2, -1.01]  # two clipped instants
    out = batch_metrics(BatchRun(x, raw, np.clip(raw, -1.0, 1.0)), spec)
    for i in range(3):
        e = [[(spec.r[t, j] - x[i, t, spec.tracked_index[j]]) / spec.c[j] for t in range(k)] for j in range(p)]
        assert out["ise"][i] == pytest.approx([sum(v * v for v in ej) * spec.dt_c for ej in e], rel=1e-12)
        assert out["peak_error"][i].tolist() == [max(abs(v) for v in ej) for ej in e]
        assert out["peak_u"][i].tolist() == [max(abs(raw[i, t, j]) for t in range(k)) for j in range(4)]
    assert out["saturated_fraction"].tolist() == [1 / k, 0.0, 2 / k]


def test_closed_loop_eigenvalues_of_each_model(task):
    design, K = task.design, task.spec.law.K
    verts = task.uset.vertices()
    A, B = np.stack([v.A for v in verts]), np.stack([v.B for v in verts])
    eig = closed_loop_eigenvalues(design, A, B, K)
    assert eig.shape == (4, 15)
    for row, v in zip(eig, verts, strict=True):
        sys_v = augment(v, design.system.tracked)
        ref = np.linalg.eigvals(sys_v.A_a + sys_v.B2 @ K)
        np.testing.assert_allclose(np.sort_complex(row), np.sort_complex(ref), rtol=1e-10, atol=1e-12)
    np.testing.assert_array_equal(max_real_eig(design, A, B, K), eig.real.max(axis=1))
    assert len(set(eig.real.max(axis=1).tolist())) == 4  # the vertices do differ


def test_the_loop_that_flies_decays_at_its_spectral_radius(tmp_path):
    params = validate(GROUPS)
    design = build_design(params)  # the sampled design model of the loop that flies: Ts, servos, delay
    s = design.system
    Ts = s.Ts
    assert Ts > 0.0 and s.n > design.model.A.shape[0]  # servo and delay states in the plant block
    P = solve_discrete_are(s.A_a, s.B2, np.eye(s.A_a.shape[0]) * 1e-2, np.eye(s.m))
    K = -np.linalg.solve(np.eye(s.m) + s.B2.T @ P @ s.B2, s.B2.T @ P @ s.A_a)
    verts = from_params(params, design.model).vertices()
    rates = max_real_eig(design, np.stack([v.A for v in verts]), np.stack([v.B for v in verts]), K)
    for rate, v in zip(rates, verts, strict=True):
        # each vertex's own sampled design model, built from its model file
        d_v = build_design(validate({**params, "model_file": write_model_with(v.params, tmp_path / "v.yaml")}))
        rho = np.abs(np.linalg.eigvals(d_v.system.A_a + d_v.system.B2 @ K)).max()
        assert rate == pytest.approx(np.log(rho) / Ts, rel=1e-9)
    assert np.all(rates < 0.0) and len(set(rates.tolist())) == 4
    # gains on [x; xi] only (an ideal-loop design) fly without the replica: zero gain on the servo and delay states
    ideal = build_design(validate({**IDEAL_PARAMS, **GROUPS}))
    K15 = _lqr(ideal)
    K_full = np.zeros((s.m, s.A_a.shape[0]))
    K_full[:, :11], K_full[:, -s.p :] = K15[:, :11], K15[:, -s.p :]
    rate = max_real_eig(design, design.model.A[None], design.model.B[None], K15)
    rho = np.abs(np.linalg.eigvals(s.A_a + s.B2 @ K_full)).max()
    assert rate[0] == pytest.approx(np.log(rho) / Ts, rel=1e-9)


def test_a_batch_is_its_samples_evaluated_together(task):
    AB = [task.uset.sample(i, task.seed) for i in (2, 3, 4)]
    A, B = np.stack([a for a, _ in AB]), np.stack([b for _, b in AB])
    out = run_batch(task, 2, 5)
    ref = evaluate(task, A, B)
    assert set(out) == set(ref)
    for key in out:
        np.testing.assert_array_equal(out[key], ref[key], err_msg=key)
    run = simulate_batch(A, B, task.spec)
    xt = run.x[:, :, task.spec.tracked_index]
    for j in range(task.design.system.p):
        assert out["envelope_min"][:, j].tolist() == [min(xt[:, t, j]) for t in range(xt.shape[1])]
        assert out["envelope_max"][:, j].tolist() == [max(xt[:, t, j]) for t in range(xt.shape[1])]
        np.testing.assert_allclose(out["envelope_sum"][:, j], [sum(xt[:, t, j]) for t in range(xt.shape[1])])
    np.testing.assert_array_equal(out["max_real_eig"], max_real_eig(task.design, A, B, task.spec.law.K))
    np.testing.assert_array_equal(out["peak_u"], batch_metrics(run, task.spec)["peak_u"])


def test_the_campaign_merges_its_batches_in_order(task):
    whole = run_batch(task, 0, 5)
    split = run_campaign(task, 5, batch=2)
    assert set(whole) == set(split)
    for key in whole:
        np.testing.assert_allclose(split[key], whole[key], rtol=1e-14, atol=1e-14, err_msg=key)
    assert batches(5, 2) == [(0, 2), (2, 4), (4, 5)]
    one = run_campaign(task, 2, batch=5)  # a single batch
    for key in one:
        np.testing.assert_array_equal(one[key], run_batch(task, 0, 2)[key], err_msg=key)
    assert batches(4, 2) == [(0, 2), (2, 4)] and batches(3, 5) == [(0, 3)] and batches(0, 2) == []


def test_the_nominal_flies_as_one_more_row_of_the_last_batch(task):
    """With ``nominal``: the samples' figures and envelopes bit for bit as without, the nominal's its own run's.

    The rows of a batch are independent (one product per row), so the nominal's figures are those of
    ``evaluate`` on it alone, and leaving its row out leaves the samples' envelope as it was.
    """
    plain = run_campaign(task, 5, batch=2)
    both = run_campaign(task, 5, batch=2, nominal=True)
    nominal = both.pop("nominal")
    assert set(both) == set(plain)
    for key in plain:
        np.testing.assert_array_equal(both[key], plain[key], err_msg=key)
    m = task.design.model
    alone = evaluate(task, m.A[None], m.B[None])
    assert set(nominal) == set(alone)
    for key in alone:
        np.testing.assert_array_equal(nominal[key], alone[key], err_msg=key)
    assert nominal["ise"].shape == (1, task.design.system.p)
    assert not np.array_equal(nominal["ise"][0], plain["ise"][-1])  # a model of its own, not the last sample
    one = run_campaign(task, 2, batch=5, nominal=True)  # one batch: the nominal is its third row
    np.testing.assert_array_equal(one.pop("nominal")["ise"], alone["ise"])
    np.testing.assert_array_equal(one["ise"], plain["ise"][:2])
    assert set(one) == set(plain)


def test_a_scheduler_without_dask_is_a_config_error(task, monkeypatch):
    monkeypatch.setitem(sys.modules, "distributed", None)  # as if the extra were not installed
    with pytest.raises(ConfigError, match=r"^'--scheduler' needs dask\.distributed: pip install"):
        run_campaign(task, 2, batch=1, scheduler="tcp://127.0.0.1:9")


def test_a_dask_cluster_gives_the_local_result(task):
    distributed = pytest.importorskip("distributed", reason="dask.distributed not installed (extra 'distributed')")
    local = run_campaign(task, 3, batch=2, nominal=True)
    # two workers talking TCP on the loopback interface only
    with distributed.LocalCluster(
        n_workers=2, threads_per_worker=1, processes=False, protocol="tcp", host="127.0.0.1", dashboard_address=None
    ) as cluster:
        assert cluster.scheduler_address.startswith("tcp://127.0.0.1:")
        assert len(cluster.scheduler_info["workers"]) == 2
        assert all(w.startswith("tcp://127.0.0.1:") for w in cluster.scheduler_info["workers"])
        remote = run_campaign(task, 3, batch=2, scheduler=cluster.scheduler_address, nominal=True)
    assert set(remote) == set(local)
    for key in local:
        if key != "nominal":
            np.testing.assert_array_equal(remote[key], local[key], err_msg=key)
    for key in local["nominal"]:
        np.testing.assert_array_equal(remote["nominal"][key], local["nominal"][key], err_msg=key)


def test_an_unreachable_scheduler_is_a_config_error(task):
    pytest.importorskip("distributed", reason="dask.distributed not installed (extra 'distributed')")
    with pytest.raises(ConfigError, match=r"^'--scheduler' tcp://127\.0\.0\.1:9: cannot connect \("):
        run_campaign(task, 2, batch=1, scheduler="tcp://127.0.0.1:9")


def test_summary_quantiles_and_counts(task):
    design = task.design
    n = 21
    v = np.arange(n, dtype=float)  # quantile q of 0..20 is 20 q (linear interpolation)
    result = {
        "ise": np.stack([v, 2 * v, 3 * v, -v], axis=1),
        "peak_error": np.stack([v + 1, v + 2, v + 3, v + 4], axis=1),
        "peak_u": np.stack([v[::-1], v, 0 * v, v * v], axis=1),
        "saturated_fraction": np.where(v < 3, 0.0, v / 100.0),
        "max_real_eig": np.concatenate([[0.0, 1e-300, -1e-300], -v[3:] - 1.0]),
    }
    nominal = {key: val[:1] for key, val in result.items()}
    out = summarise(result, design, nominal)
    assert out["samples"] == n
    assert out["unstable"] == 2  # a zero real part counts: the integrators are not asymptotically stable
    assert out["saturated"] == n - 3
    assert list(out["ise"]) == ["u", "v", "w", "psi"] and list(out["peak_u"]) == list(design.system.input_names)
    assert out["ise"]["v"] == {"min": 0.0, "median": 20.0, "p95": 38.0, "max": 40.0, "nominal": 0.0}
    assert out["ise"]["psi"] == {"min": -20.0, "median": -10.0, "p95": -1.0, "max": 0.0, "nominal": 0.0}
    assert out["peak_error"]["w"] == {"min": 3.0, "median": 13.0, "p95": 22.0, "max": 23.0, "nominal": 3.0}
    col = design.system.input_names
    assert out["peak_u"][col[0]] == {"min": 0.0, "median": 10.0, "p95": 19.0, "max": 20.0, "nominal": 20.0}
    assert out["peak_u"][col[3]]["p95"] == pytest.approx(361.0, rel=1e-12)  # 19^2: the 95 % point is sample 19
    assert out["saturated_fraction"] == pytest.approx(
        {"min": 0.0, "median": 0.1, "p95": 0.19, "max": 0.2, "nominal": 0.0}, rel=1e-12
    )
    assert out["max_real_eig"]["max"] == 1e-300 and out["max_real_eig"]["nominal"] == 0.0
    assert out["max_real_eig"]["min"] == -21.0


def test_prepare_needs_a_scenario_and_keeps_the_seed_and_set(tmp_path, task):
    params = _params(tmp_path)
    design, K = task.design, task.spec.law.K
    again = prepare(params, design, K, task.spec.law.L, seed=7)
    assert again.seed == 7 and again.design is design
    assert [v.name for v in again.uset.vertices()] == [v.name for v in from_params(params, design.model).vertices()]
    assert again.uset.vertex_count == 4
    with pytest.raises(ConfigError, match=r"^'scenario' must be 'paper' or a scenario file for a campaign, got ''$"):
        prepare({**params, "scenario": ""}, design, K, task.spec.law.L, seed=7)
    lagged = prepare(params, design, K, np.zeros((4, 8)), seed=1, lags=(0, 3))
    assert lagged.spec.law.lags == (0, 3) and lagged.seed == 1
