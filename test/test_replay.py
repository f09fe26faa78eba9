"""Replay against bags built message by message (no SDP): a comparison that can fail, every command accounted for."""

from __future__ import annotations

import math

import numpy as np
import pytest

from heli_lmi_ros import topics
from heli_lmi_ros.bag.messages import MsgFactory, measured_state
from heli_lmi_ros.bag.recording import BagError, BagWriter, read_bag
from heli_lmi_ros.bag.replay import replay
from heli_lmi_ros.model.hover import INPUT_NAMES, STATE_NAMES
from heli_lmi_ros.runtime.controller import Controller

F = MsgFactory.rosbags()
TRACKED = ["u", "v", "w", "psi"]
AUGMENTED = [*STATE_NAMES, *(f"int_{t}" for t in TRACKED)]  # x_a = [x; integrals of the tracking errors]
DT, NS = 0.01, 1_000_000_000


FAILSAFE = np.array([0.1, -0.2, 0.3, -0.4])
STATE_TIMEOUT, FLAP_TIMEOUT = 0.045, 0.025


def _bag(path, model, n=60, change=lambda k, u: u, gains_at=0, odom_until=10**9, flap_until=10**9, bad_odom=()):
    """A bag of n control periods whose commands come from a Controller fed the same messages.

    ``change(k, u)`` alters the k-th recorded command; the gains arrive at period ``gains_at``
    (the commands before are zeros, as nothing could compute them); odometry and flapping stop
    after periods ``odom_until`` and ``flap_until`` (stale state: failsafe; stale flapping: the
    estimate); the odometry of the periods in ``bad_odom`` is non-finite.
    """
    rng = np.random.default_rng(7)
    K = rng.normal(0, 0.05, (4, len(STATE_NAMES) + len(TRACKED)))
    L = rng.normal(0, 0.05, (4, len(TRACKED)))
    ctrl = Controller(model, DT, STATE_TIMEOUT, FLAP_TIMEOUT, FAILSAFE)
    with BagWriter(path, topics.RUN_TOPICS) as bag:
        for k in range(n):
            t_ns = round(k * DT * NS)
            if k == gains_at:
                ctrl.set_gains(K, L, TRACKED)
                bag.write(topics.GAINS.name, F.gains(K, L, INPUT_NAMES, AUGMENTED, TRACKED), t_ns)
            x = rng.normal(0, 0.1, len(STATE_NAMES))
            if k in bad_odom:
                bag.write(topics.ODOM.name, F.odometry(np.full(len(STATE_NAMES), math.nan), t_ns), t_ns)
            elif k <= odom_until:
                bag.write(topics.ODOM.name, F.odometry(x, t_ns), t_ns)
                ctrl.update_state(measured_state(x), k * DT)
            ab = rng.normal(0, 0.05, 2)
            if k <= flap_until:
                bag.write(topics.FLAPPING.name, F.flapping(ab, t_ns), t_ns)
                ctrl.update_flapping(ab, k * DT)
            r = rng.normal(0, 1, len(TRACKED))
            bag.write(topics.REFERENCE.name, F.vector_msg(r, "reference", TRACKED), t_ns)
            if ctrl.has_gains:
                ctrl.update_reference(r)
            cmd = ctrl.step(k * DT)
            u = np.zeros(4) if cmd.u is None else cmd.u
            bag.write(topics.CMD.name, F.vector_msg(np.asarray(change(k, u.copy())), "cmd", INPUT_NAMES), t_ns)
    return path


def _replay(path, model, rate=100.0):
    return replay(path, model, rate, STATE_TIMEOUT, FLAP_TIMEOUT, FAILSAFE)


def test_an_unchanged_bag_replays_exactly(tmp_path, model):
    rep = _replay(_bag(tmp_path / "b", model), model)
    assert rep.commands == 60 and rep.not_compared == {} and rep.max_abs_diff == 0.0 and rep.passes(0.0)
    assert rep.worst_time_s == 0.0 and rep.rejected == {}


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


@pytest.mark.parametrize(("odom_until", "flap_until"), [(30, 10**9), (10**9, 20), (25, 12)])
def test_stale_state_and_stale_flapping_replay_exactly(tmp_path, model, odom_until, flap_until):
    """The failsafe after the state stops and the flapping estimate after it stops, both as recorded."""
    rep = _replay(_bag(tmp_path / "b", model, odom_until=odom_until, flap_until=flap_until), model)
    assert rep.max_abs_diff == 0.0 and rep.commands == 60
    data = read_bag(tmp_path / "b", [topics.CMD.name])[topics.CMD.name]
    if odom_until < 60:  # the last commands are the failsafe: replay reproduced it
        assert data[-1][1].data.tolist() == FAILSAFE.tolist()


def test_timeouts_and_failsafe_are_the_ones_given(tmp_path, model):
    bag = _bag(tmp_path / "b", model, odom_until=30, flap_until=20)
    assert replay(bag, model, 100.0, STATE_TIMEOUT, FLAP_TIMEOUT, np.zeros(4)).max_abs_diff == pytest.approx(0.4)
    assert replay(bag, model, 100.0, FLAP_TIMEOUT, FLAP_TIMEOUT, FAILSAFE).max_abs_diff > 1e-6
    # flapping_timeout only marks commands as estimated (Command.estimated); it cannot change a command.


def test_rejected_inputs_are_counted_by_reason(tmp_path, model):
    rep = _replay(_bag(tmp_path / "b", model, bad_odom=(10, 11, 12)), model)
    assert rep.rejected == {"odom_non_finite": 3} and rep.max_abs_diff == 0.0


def test_the_first_of_equal_differences_is_reported(tmp_path, model):
    def change(j, u):
        u[0] += 0.05 if j in (12, 40) else 0.0
        return u

    rep = _replay(_bag(tmp_path / "b", model, change=change), model)
    assert rep.worst_time_s == pytest.approx(0.12)


def test_a_bag_without_a_required_topic_is_refused(tmp_path, model):
    with BagWriter(tmp_path / "b", [topics.ODOM, topics.CMD, topics.GAINS]) as bag:
        bag.write(topics.ODOM.name, F.odometry(np.zeros(11), 0), 0)
    with pytest.raises(BagError, match=r"lacks required topic\(s\) \['/heli/reference'\]"):
        _replay(tmp_path / "b", model)


def test_non_finite_recomputed_commands_are_counted_and_the_rest_compared(tmp_path, model, monkeypatch):
    import heli_lmi_ros.bag.replay as rp

    class Broken(Controller):
        def step(self, t):
            cmd = super().step(t)
            if abs(t - 0.2) < 1e-9 or abs(t - 0.3) < 1e-9:
                cmd.u = np.full(4, math.nan)
            return cmd

    monkeypatch.setattr(rp, "Controller", Broken)
    rep = _replay(_bag(tmp_path / "b", model), model)
    assert rep.not_compared == {"recomputed_non_finite": 2} and rep.commands == 58 and rep.max_abs_diff == 0.0
