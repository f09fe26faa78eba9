"""controller_node's timer and watchdog rules, without ROS: when a command goes out and how long a timer sleeps."""

from __future__ import annotations

import math

import pytest

from heli_lmi_ros.runtime.watchdog import NS, WAKE_MARGIN_NS, Watchdog

PERIOD, TIMEOUT = 0.01, 0.2  # s: 100 Hz, the launch tests' state_timeout
T0 = 5 * NS  # steady clock at start, ns


def _rules(on_state: bool) -> Watchdog:
    return Watchdog.start(PERIOD, on_state, T0)


def test_timer_mode_sends_every_period_and_keeps_its_period():
    w = _rules(on_state=False)
    for age in (0.0, 0.05, TIMEOUT, 10.0, math.inf):
        assert w.on_timer(age, TIMEOUT) == (True, None)


def test_state_mode_timer_sleeps_until_the_state_would_go_stale_then_ticks():
    w = _rules(on_state=True)
    assert w.period_ns == 10_000_000
    # fresh: no command (the state's arrival sent one), wake 1 us past the deadline
    assert w.on_timer(0.05, TIMEOUT) == (False, round((TIMEOUT - 0.05) * NS) + WAKE_MARGIN_NS)
    # exactly at the timeout: not yet stale (the test is age > timeout), wake just past it
    assert w.on_timer(TIMEOUT, TIMEOUT) == (False, WAKE_MARGIN_NS)
    # stale, or no state yet: the failsafe every period
    assert w.on_timer(TIMEOUT + 1e-9, TIMEOUT) == (True, w.period_ns)
    assert w.on_timer(math.inf, TIMEOUT) == (True, w.period_ns)


def test_watchdog_is_silent_while_states_or_regular_commands_come():
    """The age is that of the later of the last state and the last regular command, on the steady clock."""
    w = _rules(on_state=False)
    limit_ns = round(TIMEOUT * NS)
    assert w.on_watchdog(T0 + limit_ns, TIMEOUT) == (False, None)  # exactly the limit: not older
    assert w.on_watchdog(T0 + limit_ns + 1, TIMEOUT) == (True, None)
    w.state(T0 + 150_000_000)  # a state 0.15 s in: 0.2 s of silence from then
    assert w.on_watchdog(T0 + limit_ns + 1, TIMEOUT)[0] is False
    assert w.on_watchdog(T0 + 150_000_000 + limit_ns + 1, TIMEOUT)[0] is True
    w.regular_command(T0 + 300_000_000)  # the node-clock timer still runs (stale state, its failsafe): silent
    assert w.on_watchdog(T0 + 300_000_000 + limit_ns, TIMEOUT)[0] is False
    assert w.on_watchdog(T0 + 300_000_000 + limit_ns + 1, TIMEOUT)[0] is True


def test_state_mode_watchdog_waits_one_period_more_and_sleeps_until_then():
    """Both timers fall due at the same moment; the period's grace lets the node-clock one speak first."""
    w = _rules(on_state=True)
    limit_ns = round(TIMEOUT * NS) + w.period_ns
    send, period_ns = w.on_watchdog(T0 + 50_000_000, TIMEOUT)
    assert not send and period_ns == limit_ns - 50_000_000 + WAKE_MARGIN_NS
    assert w.on_watchdog(T0 + round(TIMEOUT * NS) + 1, TIMEOUT)[0] is False  # past the timeout, within the grace
    assert w.on_watchdog(T0 + limit_ns + 1, TIMEOUT) == (True, w.period_ns)  # the node's clock stopped: every period


def test_a_changed_timeout_applies_at_the_next_check():
    w = _rules(on_state=True)
    assert w.on_timer(0.1, TIMEOUT)[0] is False
    # ros2 param set state_timeout 0.05: the controller's new timeout, read at the next tick
    assert w.on_timer(0.1, 0.05) == (True, w.period_ns)
    assert w.on_watchdog(T0 + 70_000_000, 0.05)[0] is True  # 0.07 s > 0.05 + one period
    assert w.on_watchdog(T0 + 70_000_000, TIMEOUT)[0] is False


@pytest.mark.parametrize("period", [0.002, 0.01, 0.1])
def test_the_period_is_whole_nanoseconds(period):
    assert Watchdog.start(period, True, 0).period_ns == round(period * NS)
