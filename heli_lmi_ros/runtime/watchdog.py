"""When controller_node's two timers send a command and how long they may sleep: ROS-free, so it is unit-tested.

The node has a timer on its own clock (sim time under ``use_sim_time``) and a watchdog on the steady clock.

* ``control_trigger: timer``: the node-clock timer sends a command every period; the watchdog ticks every period
  and speaks only when the node's clock has stopped (see below).
* ``control_trigger: state``: a fresh state has produced its command on arrival, so each timer sleeps until
  the last state would go stale (``state_timeout`` after it, on its clock) and only then ticks every period.
  The watchdog waits one period more, so that while the node's clock runs its timer sends the (regular)
  failsafe first and the watchdog stays silent.
* The watchdog speaks when both the last state and the last regular command are older than its limit on the
  steady clock: the node's clock has stopped (a paused or dead /clock), so only the steady clock can send the
  failsafe.

Times are integer nanoseconds (the steady clock's ``time.monotonic_ns``) and seconds of the node's clock.
"""

from __future__ import annotations

from dataclasses import dataclass

NS = 1_000_000_000
#: Past the deadline by this much, so that the check then finds the state stale (its test is ``age > limit``).
WAKE_MARGIN_NS = 1000


@dataclass
class Watchdog:
    """The staleness rules of the module docstring for one controller.

    Attributes
    ----------
    period_ns : int
        Control period, ns.
    on_state : bool
        ``control_trigger: state``.
    state_ns, regular_ns : int
        Steady-clock times of the last valid state and of the last regular (node-clock) command.
    """

    period_ns: int
    on_state: bool
    state_ns: int
    regular_ns: int

    @classmethod
    def start(cls, period: float, on_state: bool, now_ns: int) -> Watchdog:
        """Return the rules of a node started at steady time ``now_ns``: as if a state and a command came then."""
        return cls(round(period * NS), on_state, now_ns, now_ns)

    def state(self, now_ns: int) -> None:
        """Note a valid state at steady time ``now_ns``."""
        self.state_ns = now_ns

    def regular_command(self, now_ns: int) -> None:
        """Note a command sent by the node-clock path at steady time ``now_ns``."""
        self.regular_ns = now_ns

    def _next(self, left: float) -> int:
        """Return the next period of a timer: the control period while stale, else wake just past the deadline."""
        return self.period_ns if left < 0 else round(left * NS) + WAKE_MARGIN_NS

    def on_timer(self, state_age: float, state_timeout: float) -> tuple[bool, int | None]:
        """Decide the node-clock timer's tick, the last state ``state_age`` s old on the node's clock.

        ``state_timeout`` (s) is the controller's, a run-time parameter read at each tick.

        Returns
        -------
        send : bool
            Send a command now.
        period_ns : int or None
            The timer's next period (None: keep the control period, timer mode).
        """
        if not self.on_state:
            return True, None
        return state_age > state_timeout, self._next(state_timeout - state_age)

    def on_watchdog(self, now_ns: int, state_timeout: float) -> tuple[bool, int | None]:
        """Decide the steady-clock watchdog's tick at steady time ``now_ns``: ``(send the failsafe, next period)``.

        Its age is that of the later of the last state and the last regular command; in state mode its limit
        is one period longer than the timeout.
        """
        age = (now_ns - max(self.state_ns, self.regular_ns)) / NS
        limit = state_timeout + (self.period_ns / NS if self.on_state else 0.0)
        return age > limit, self._next(limit - age) if self.on_state else None
