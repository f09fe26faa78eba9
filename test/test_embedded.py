"""The paper's scenario in the embedded loop; replay of the produced bag; replay errors."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
from models import dare_result

from heli_lmi_ros import topics
from heli_lmi_ros.bag.messages import MsgFactory
from heli_lmi_ros.bag.recording import BagError, BagWriter, read_bag
from heli_lmi_ros.bag.replay import replay
from heli_lmi_ros.core.metrics import step_metrics
from heli_lmi_ros.errors import ConfigError
from heli_lmi_ros.pipeline import build_design
from heli_lmi_ros.runtime.plant import Plant
from heli_lmi_ros.settings import rate_ratio, validate
from heli_lmi_ros.sim.embedded import run_closed_loop


@pytest.fixture(scope="module")
def run(tracking, tmp_path_factory):
    design, gains, certs = tracking
    bag = tmp_path_factory.mktemp("sim") / "run"
    res = run_closed_loop(validate({}), bag, design, (gains, certs))
    return res, bag, design, certs


def test_paper_scenario_tracks_and_never_saturates(run):
    res, _, _design, certs = run
    for name, m in res.summary["tracking"].items():
        # The loop has integral action on every tracked state: the error decays to the rounding level.
        assert abs(m["final_error"]) < 1e-4, name
        assert m["overshoot_pct"] < 1.0 and m["settling_time_s"] < 10.0, name
        # the tracking goals of the default design on the paper scenario
        assert m["peak_error_norm"] <= (0.05 if name == "w" else 0.10), name
        assert m["ise_norm_s"] <= 0.005 and 0.0 <= m["lag_s"] < 0.2, name
    assert res.summary["clipped_samples"] == 0
    peak = np.abs(res.raw).max(axis=0)
    # The scenario's step is on the edge of E(R): the certificate bounds its peak (up to the 100 Hz sampling).
    assert np.all(peak <= np.array(certs["step_set_bound"]) * 1.02)


def test_bag_has_every_topic_and_replays_exactly(run, model):
    _, bag, _, _ = run
    data = read_bag(bag)
    assert set(data) == {t.name for t in topics.RUN_TOPICS}
    assert len(data[topics.CMD.name]) == 2001 and len(data[topics.ODOM.name]) == 5 * 2001 + 1
    rep = replay(bag, model, 100.0, 0.1, 0.1, np.zeros(4))
    assert rep.commands == 2001 and rep.skipped == 0 and rep.rejected == {}
    assert rep.max_abs_diff == 0.0  # the same float operations on the same recorded values


def test_replay_detects_a_different_controller(run, model):
    _, bag, _, _ = run
    # At a different control period the integrator differs: replay must notice.
    rep = replay(bag, model, 50.0, 0.1, 0.1, np.zeros(4))
    assert rep.max_abs_diff > 1e-6


def test_replay_of_a_bag_missing_a_topic(tmp_path, model):
    f = MsgFactory.rosbags()
    with BagWriter(tmp_path / "partial", [topics.ODOM, topics.CMD]) as bag:
        bag.write(topics.ODOM.name, f.odometry(np.zeros(11), 0), 0)
    with pytest.raises(BagError, match=r"lacks required topic\(s\) \['/heli/gains', '/heli/reference'\]"):
        replay(tmp_path / "partial", model, 100.0, 0.1, 0.1, np.zeros(4))


def test_step_metrics_on_a_known_response():
    t = np.linspace(0, 10, 1001)
    y = np.where(t < 1, 0.0, 1.0 - np.exp(-(t - 1)))  # first order, no overshoot
    m = step_metrics(t, y, np.ones_like(t), 1.0)
    assert m["overshoot_pct"] == 0.0 and m["settling_time_s"] == pytest.approx(np.log(50), abs=0.011)


def test_rates_must_divide():
    assert rate_ratio(500.0, 100.0) == 5
    with pytest.raises(ConfigError, match="integer multiple"):
        rate_ratio(500.0, 300.0)


def test_a_plant_that_blows_up_ends_the_run_with_the_failsafe_and_no_made_up_command():
    """Refuse the non-finite odometry of a plant that overflows, and record no made-up command.

    A hover model made violently unstable (A + 400 I) overflows in about 1.8 s; the controller refuses the
    non-finite odometry, the failsafe goes out, and the run's unclipped command there is NaN, not a number.
    """
    params = validate({"duration": 3.0, "sim_rate": 400.0})
    design = build_design(params)
    m = design.model
    unstable = replace(m, A=m.A + 400.0 * np.eye(m.A.shape[0]))
    plant = Plant(unstable, 1.0 / params["sim_rate"], actuator=design.loop.actuator)
    with np.errstate(all="ignore"):
        res = run_closed_loop(params, None, design, (dare_result(design), {}), plant=plant)
    lost = np.isnan(res.raw).all(axis=1)
    assert 0 < lost.sum() < lost.size and lost[-1]  # it flew, then lost the state for good
    np.testing.assert_array_equal(res.u[lost], np.tile(params["failsafe_command"], (lost.sum(), 1)))
    assert np.isfinite(res.raw[~lost]).all()
