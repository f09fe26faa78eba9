"""Replay against bags built message by message (no SDP): a comparison that can fail, every command accounted for."""

from __future__ import annotations

import math

import numpy as np
import pytest

from heli_lmi_ros import topics
from heli_lmi_ros.control import Controller
from heli_lmi_ros.messages import MsgFactory, measured_state
from heli_lmi_ros.model import INPUT_NAMES, STATE_NAMES
from heli_lmi_ros.recording import BagError, BagWriter
from heli_lmi_ros.replay import replay

F = MsgFactory.rosbags()
TRACKED = ["u", "v", "w", "psi"]
AUGMENTED = [*STATE_NAMES, *(f"int_{t}" for t in TRACKED)]  # x_a = [x; integrals of the tracking errors]
DT, NS = 0.01, 1_000_000_000


def _bag(path, model, n=60, change=lambda k, u: u, gains_at=0):
    """A bag of n control periods whose commands come from a Controller fed the same messages.

    ``change(k, u)`` alters the k-th recorded command; the gains arrive at period ``gains_at``
    (the commands before are zeros, as nothing could compute them).
    """
    rng = np.random.default_rng(7)
    K = rng.normal(0, 0.05, (4, len(STATE_NAMES) + len(TRACKED)))
    L = rng.normal(0, 0.05, (4, len(TRACKED)))
    ctrl = Controller(model, DT, 0.1, 0.1, np.zeros(4))
    with BagWriter(path, topics.RUN_TOPICS) as bag:
        for k in range(n):
            t_ns = round(k * DT * NS)
            if k == gains_at:
                ctrl.set_gains(K, L, TRACKED)
                bag.write(topics.GAINS.name, F.gains(K, L, INPUT_NAMES, AUGMENTED, TRACKED), t_ns)
            x = rng.normal(0, 0.1, len(STATE_NAMES))
            bag.write(topics.ODOM.name, F.odometry(x, t_ns), t_ns)
            ctrl.update_state(measured_state(x), k * DT)
            r = rng.normal(0, 1, len(TRACKED))
            bag.write(topics.REFERENCE.name, F.vector_msg(r, "reference", TRACKED), t_ns)
            if ctrl.has_gains:
                ctrl.update_reference(r)
            cmd = ctrl.step(k * DT)
            u = np.zeros(4) if cmd.u is None else cmd.u
            bag.write(topics.CMD.name, F.vector_msg(np.asarray(change(k, u.copy())), "cmd", INPUT_NAMES), t_ns)
    return path


def _replay(path, model, rate=100.0):
    return replay(path, model, rate, 0.1, 0.1, np.zeros(4))


def test_an_unchanged_bag_replays_exactly(tmp_path, model):
    rep = _replay(_bag(tmp_path / "b", model), model)
    assert rep.commands == 60 and rep.not_compared == {} and rep.max_abs_diff == 0.0 and rep.passes(0.0)


@pytest.mark.parametrize(("k", "channel", "delta"), [(0, 0, 1e-3), (31, 2, -0.25), (59, 3, 4e-7)])
def test_one_changed_command_is_found_where_and_by_how_much(tmp_path, model, k, channel, delta):
    def change(j, u):
        if j == k:
            u[channel] += delta
        return u

    rep = _replay(_bag(tmp_path / "b", model, change=change), model)
    assert rep.max_abs_diff == pytest.approx(abs(delta), rel=1e-9, abs=1e-15)
    assert rep.worst_time_s == pytest.approx(k * DT)
    assert not rep.passes(abs(delta) / 2) and rep.passes(abs(delta) * 1.01)
    assert rep.commands == 60 and rep.skipped == 0


def test_the_largest_of_several_differences_is_reported(tmp_path, model):
    def change(j, u):
        u[1] += {5: 0.01, 20: -0.03, 40: 0.02}.get(j, 0.0)
        return u

    rep = _replay(_bag(tmp_path / "b", model, change=change), model)
    assert rep.max_abs_diff == pytest.approx(0.03, rel=1e-9) and rep.worst_time_s == pytest.approx(0.2)


def test_non_finite_recorded_commands_are_not_compared_and_fail_the_verdict(tmp_path, model):
    def change(j, u):
        if j in (3, 17):
            u[j % 4] = math.nan if j == 3 else math.inf
        return u

    rep = _replay(_bag(tmp_path / "b", model, change=change), model)
    assert rep.not_compared == {"cmd_non_finite": 2} and rep.skipped == 2 and rep.commands == 58
    assert rep.max_abs_diff == 0.0  # the controller still stepped at those commands: the rest agree exactly
    assert not rep.passes(1e9)


def test_commands_before_the_gains_are_counted_as_not_compared(tmp_path, model):
    rep = _replay(_bag(tmp_path / "b", model, gains_at=5), model)
    assert rep.not_compared == {"no_gains": 5} and rep.commands == 55 and not rep.passes(1.0)


def test_a_bag_with_no_comparable_command_is_refused(tmp_path, model):
    with pytest.raises(BagError, match="no command could be recomputed"):
        _replay(_bag(tmp_path / "b", model, n=3, gains_at=99), model)


def test_a_different_control_period_is_noticed(tmp_path, model):
    rep = _replay(_bag(tmp_path / "b", model), model, rate=50.0)  # the error integrals advance twice as fast
    assert rep.max_abs_diff > 1e-6 and not rep.passes(1e-6)
