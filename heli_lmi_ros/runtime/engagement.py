"""Engage and hold: what the reference generator asks of the vehicle, ROS-free (reference_node adapts it).

Modes:

* ``waiting``: no gains yet (the controller is not flying) or no valid state yet; no reference.
* ``holding``: every target 0 (velocities: hover) and the heading held at the heading measured
  when the hold began.  The first hold begins as soon as the gains and a valid state are both in.
* ``engaged``: targets from the scenario (its time counted from the engagement) or from the
  newest setpoint; heading targets are relative to the heading measured at engagement, velocity
  targets are the model's body velocities (u forward, v right, w down; hover = 0).

The published reference is in the units of the tracked states with an absolute heading (the
odometry's, kept continuous), so the controller's wrapped heading error applies to it.  Each
change of mode takes the newest measured heading as the new base, unwrapped to within pi of the
current reference heading, and shifts the reference models by the difference: r stays continuous
and only the targets change.  The first hold starts the models at the measured values (rates
0), so r goes from the vehicle's state to the hold along the reference models, without a step.
"""

from __future__ import annotations

import math
from collections import Counter
from collections.abc import Sequence

import numpy as np

from heli_lmi_ros.core.reference import ReferenceModel, Scenario
from heli_lmi_ros.runtime.law import wrap_angle

WAITING = "waiting"
HOLDING = "holding"
ENGAGED = "engaged"


class Engagement:
    """The engage / hold state machine of the module docstring, advanced once per reference step.

    Parameters
    ----------
    tracked : sequence of str
        Tracked state names, in reference order (a ``psi`` among them is the heading).
    refm : ReferenceModel
        The reference models; their state is in relative coordinates (heading from the base).
    scenario : Scenario or None
        Step targets of an engagement (heading relative); None: hover at the engagement heading
        until a setpoint comes.
    engage_on_start : bool
        Engage as soon as the first hold begins (simulation), instead of waiting for :meth:`engage`.
    state_timeout : float
        :meth:`engage` is refused when the newest valid state is older than this, s.
    """

    def __init__(
        self,
        tracked: Sequence[str],
        refm: ReferenceModel,
        scenario: Scenario | None,
        engage_on_start: bool = False,
        state_timeout: float = 0.1,
    ) -> None:
        self.tracked = list(tracked)
        self.p = len(self.tracked)
        self.j_psi = self.tracked.index("psi") if "psi" in self.tracked else None
        self.refm = refm
        self.scenario = scenario
        self.pending_engage = engage_on_start  # until the first engagement
        self.state_timeout = state_timeout
        self.mode = WAITING
        self.flying = False  # gains have been seen: the controller commands from now on
        self.base = 0.0  # heading the heading targets are relative to, rad (absolute, continuous)
        self.measured: np.ndarray | None = None  # newest valid tracked values, shape (p,)
        self.t_measured = -math.inf
        self.t_engaged: float | None = None
        self.setpoint: np.ndarray | None = None
        self.target = np.zeros(self.p)  # relative target in force
        self.rejected: Counter[str] = Counter()

    # -- inputs ---------------------------------------------------------------------------------
    def reject(self, reason: str) -> bool:
        """Count a dropped input; always returns False."""
        self.rejected[reason] += 1
        return False

    def observe(self, values: np.ndarray, t: float) -> bool:
        """Accept the measured tracked values (p,) at time t (s); a bad or out-of-order one is dropped and counted."""
        values = np.asarray(values, dtype=float)
        if values.shape != (self.p,):
            return self.reject("state_wrong_size")
        if not (np.isfinite(values).all() and math.isfinite(t)):
            return self.reject("state_non_finite")
        if t < self.t_measured:
            return self.reject("state_out_of_order")
        self.measured, self.t_measured = values, t
        self._start(t)
        return True

    def gains_arrived(self, t: float) -> None:
        """Note that the controller has gains (it flies from now on): the first hold may begin."""
        self.flying = True
        self._start(t)

    def offer_setpoint(self, values: np.ndarray) -> bool:
        """Take a setpoint (p,), heading relative to the engagement heading; only while engaged."""
        values = np.asarray(values, dtype=float)
        if values.shape != (self.p,) or not np.isfinite(values).all():
            return self.reject("setpoint_invalid")
        if self.mode != ENGAGED:
            return self.reject("setpoint_not_engaged")  # a hold is not left by a setpoint
        self.setpoint = values
        return True

    # -- commands (the engage / hold services) --------------------------------------------------
    def engage(self, t: float) -> tuple[bool, str]:
        """Leave the hold for the scenario or setpoints, relative to the heading measured now; (success, message)."""
        if self.mode == ENGAGED:
            return False, f"already engaged (since t = {self.t_engaged:.3f} s); call hold first to re-engage"
        if not self.flying:
            return False, "not flying yet: no gains have arrived (synthesis_node publishes them); nothing to engage"
        if self.measured is None:
            return False, "no valid odometry yet: the engagement heading is unknown"
        age = t - self.t_measured
        if age > self.state_timeout:
            return False, (
                f"the newest valid odometry is {age:.3f} s old (> state_timeout {self.state_timeout} s): "
                "the engagement heading is unknown"
            )
        self._rebase()
        self.mode, self.t_engaged, self.setpoint = ENGAGED, t, None
        self.pending_engage = False
        what = "the scenario" if self.scenario is not None else "hover until a setpoint comes"
        return True, f"engaged at heading {self.base:.4f} rad: {what}, headings relative to it"

    def hold(self, t: float) -> tuple[bool, str]:
        """Leave the engagement: zero velocity targets, heading held at the newest measured heading."""
        if self.mode != ENGAGED:
            if self.mode == HOLDING:
                return False, "not engaged: already holding"
            return False, "not engaged: waiting for the gains and a valid odometry (the hold begins then)"
        self._rebase()
        self.mode, self.setpoint = HOLDING, None
        return True, f"holding at heading {self.base:.4f} rad, zero velocity"

    # -- output ---------------------------------------------------------------------------------
    @property
    def reference(self) -> np.ndarray | None:
        """The shaped reference with the absolute heading, shape (p,); None while waiting."""
        if self.mode == WAITING:
            return None
        r = self.refm.r
        if self.j_psi is not None:
            r[self.j_psi] += self.base
        return r

    @property
    def source(self) -> str:
        """What the targets come from, for diagnostics."""
        if self.mode == WAITING:
            return "waiting for the gains" if not self.flying else "waiting for a valid odometry"
        if self.mode == HOLDING:
            return "holding"
        if self.setpoint is not None:
            return "engaged: setpoint"
        return "engaged: scenario" if self.scenario is not None else "engaged: hover (no scenario)"

    def step(self, t: float) -> np.ndarray | None:
        """Return the reference to publish at t (None while waiting), then advance the models one step."""
        r = self.reference
        if r is None:
            return None
        self.target = self._target(t)
        self.refm.step(self.target)
        return r

    # -- internals ------------------------------------------------------------------------------
    def _target(self, t: float) -> np.ndarray:
        if self.mode == HOLDING:
            return np.zeros(self.p)
        if self.setpoint is not None:
            return self.setpoint
        if self.scenario is not None:
            return self.scenario.target_at(t - self.t_engaged)
        return np.zeros(self.p)

    def _start(self, t: float) -> None:
        """Begin the first hold once the gains and a valid state are in; engage then with ``engage_on_start``."""
        if self.mode == WAITING and self.flying and self.measured is not None:
            state = np.zeros(2 * self.p)
            state[0::2] = self.measured  # r starts at the vehicle's state, rates 0
            if self.j_psi is not None:
                self.base = float(self.measured[self.j_psi])
                state[2 * self.j_psi] = 0.0
            self.refm.state = state
            self.mode = HOLDING
        if self.pending_engage and self.mode == HOLDING:
            self.engage(t)  # refused while the state is stale: tried again with the next state

    def _rebase(self) -> None:
        """Make the newest measured heading the base, unwrapped to within pi of the reference heading; r unchanged."""
        if self.j_psi is None or self.measured is None:
            return
        k = 2 * self.j_psi
        r_psi = self.refm.state[k] + self.base
        new = r_psi - wrap_angle(r_psi - float(self.measured[self.j_psi]))
        self.refm.state[k] += self.base - new
        self.base = new
