"""Controller core: integrator, ``u = K x_a + L r`` (eq. 4), saturation check, staleness, input hygiene.

Gains of a sampled design (the loop that flies, :func:`heli_lmi_ros.sampled.design_system`) also weigh the
servo and delay states; the controller holds an exact replica of them (:class:`ActuatorReplica`), driven by
the commands it sends, so ``x_a = [x; eta; xi]`` is complete without any new measurement.

It never emits a non-finite value: every input is checked before it can reach the state,
rejected inputs are counted by reason, a state older than ``state_timeout`` gives the
documented failsafe command (default zero = hover trim of the linear model), and so does a
computed command that is not finite (finite inputs can still overflow, e.g. a state of 1e308).

The command ``u`` is the model's input: an offset from the hover trim (0 = trim, not "servo
centred"), each channel normalised so that +-1 is the model's full throw about trim
(``delta_cyc_max``, ``delta_col_max``, ``delta_ped_max`` in the model file); the vehicle's
actuator interface adds its own trim and scales.

Heading: a tracked ``psi`` enters the law as a deviation of the linear model, like every other
state.  The measured heading is unwrapped to within pi of the reference (``r_psi - psi`` in
(-pi, pi], :func:`wrap_angle`), and both are taken from the heading origin, the reference
heading of the first command after :meth:`Controller.set_gains` (the heading the loop started
from: trim).  Without the origin, ``(K_psi + L_psi) psi`` would add an absolute-heading term
(0.054 pedal per rad with the default gains) that the integrators need seconds to remove.
"""

from __future__ import annotations

import itertools
import math
from collections import Counter
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

from heli_lmi_ros.actuators import ActuatorModel
from heli_lmi_ros.model import HeliModel
from heli_lmi_ros.reference import zoh
from heli_lmi_ros.sampled import actuator_state_names, sampled_plant

# Status words of a command, also the diagnostics' vocabulary.
NO_GAINS = "no_gains"
NO_STATE = "no_state"
STALE = "stale_state"
COMMAND_NON_FINITE = "command_non_finite"
OK = "ok"
#: Statuses whose command is the failsafe one (diagnostics ERROR).
FAILSAFE_STATUSES: tuple[str, ...] = (NO_STATE, STALE, COMMAND_NON_FINITE)


@dataclass
class Command:
    """One controller output.

    Attributes
    ----------
    u : ndarray, shape (m,) or None
        Command in [-1, 1]; None when nothing may be published (no gains yet).
    status : str
        ``ok``, ``stale_state``, ``no_state``, ``command_non_finite`` or ``no_gains``.
    saturated : ndarray of bool, shape (m,)
        Channels whose unclipped value exceeded +-1.
    raw : ndarray, shape (m,) or None
        The unclipped ``K x_a + L r`` (possibly non-finite when the status is ``command_non_finite``).
    flapping_estimated : bool
        The flapping states came from the model estimate, not from a measurement.
    """

    u: np.ndarray | None
    status: str
    saturated: np.ndarray
    raw: np.ndarray | None = None
    flapping_estimated: bool = False


@dataclass
class Counters:
    """Running counts, reported on /diagnostics."""

    rejected: Counter = field(default_factory=Counter)
    commands: int = 0
    saturated_commands: int = 0
    saturated_per_channel: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=int))
    failsafe_commands: int = 0
    non_finite_commands: int = 0
    peak_abs_raw: np.ndarray = field(default_factory=lambda: np.zeros(0))


def wrap_angle(a: float) -> float:
    """Return angle ``a`` (rad) wrapped to (-pi, pi]."""
    w = math.remainder(a, math.tau)  # exact, in [-pi, pi]
    return math.pi if w <= -math.pi else w


class FlappingEstimator:
    """Open-loop estimate of the flapping states (a, b) from the model's flapping rows.

    Driven by the measured remaining states (q, p, ...) and the controller's own commands,
    discretised exactly (ZOH) at the control step, as DESIGN.md asks for vehicles without a
    flapping measurement.
    """

    def __init__(self, model: HeliModel, dt: float) -> None:
        names = model.state_names
        self.idx = np.array([names.index("a"), names.index("b")])
        rest = np.setdiff1d(np.arange(model.A.shape[0]), self.idx)
        self.rest = rest
        A_ff = model.A[np.ix_(self.idx, self.idx)]
        B_ext = np.hstack([model.A[np.ix_(self.idx, rest)], model.B[self.idx]])
        self.Phi, self.Gamma = zoh(A_ff, B_ext, dt)
        self.ab = np.zeros(2)

    def reset(self, ab: np.ndarray) -> None:
        """Restart the estimate from a measured (a, b), rad."""
        self.ab = np.array(ab, dtype=float)

    def step(self, x: np.ndarray, u: np.ndarray) -> np.ndarray:
        """Advance one control step with x (n,) and the held command u (m,); returns (a, b)."""
        self.ab = self.Phi @ self.ab + self.Gamma @ np.concatenate([x[self.rest], u])
        return self.ab


class ActuatorReplica:
    """The servo and delay states eta of the sampled design model, advanced by the commands sent.

    ``eta_{k+1} = A_e eta_k + B_e u_k``: the servo and past-command rows of
    :func:`heli_lmi_ros.sampled.sampled_plant`, which do not depend on the airframe, so the replica equals
    the design model's states whenever the actuator model is right.
    """

    def __init__(self, model: HeliModel, actuator: ActuatorModel, dt: float) -> None:
        sp, A_w, B_w = sampled_plant(model, actuator, dt)
        n = model.A.shape[0]
        self.A, self.B = A_w[n:, n:], B_w[n:]
        self.names = actuator_state_names(actuator, model.input_names, sp.nb)
        _, _, C_s, D_s = actuator.servo_bank()
        m, k2 = model.B.shape[1], C_s.shape[1]
        # servo output estimate: C_s s + D_s u_in, with u_in the command now reaching the servos
        self.C_y = np.hstack([C_s, np.zeros((m, self.A.shape[0] - k2))])
        if sp.d >= 1:
            self.C_y[:, k2 + m * (sp.d - 1) : k2 + m * sp.d] += D_s
        self.D_y = D_s if sp.d == 0 else np.zeros((m, m))
        self.eta = np.zeros(self.A.shape[0])

    def output(self, u: np.ndarray) -> np.ndarray:
        """Estimate of the servo outputs (m,) while command u is sent (the flapping estimator's input)."""
        return self.C_y @ self.eta + self.D_y @ u

    def step(self, u: np.ndarray) -> None:
        """Advance one period with the command sent, u (m,)."""
        self.eta = self.A @ self.eta + self.B @ u


class Controller:
    """Discrete state-feedback + feedforward tracking controller.

    Parameters
    ----------
    model : HeliModel
        For sizes and the flapping estimator.
    dt : float
        Control period, s.
    state_timeout : float
        A state older than this gives the failsafe command, s.
    flapping_timeout : float
        A flapping measurement older than this is replaced by the estimate, s.
    failsafe : ndarray, shape (m,)
        Command on stale state, inside [-1, 1].
    actuator : ActuatorModel, optional
        The loop's actuator model: gains of a sampled design for it carry its servo and delay states.
    """

    def __init__(
        self,
        model: HeliModel,
        dt: float,
        state_timeout: float = 0.1,
        flapping_timeout: float = 0.1,
        failsafe: np.ndarray | None = None,
        actuator: ActuatorModel | None = None,
    ) -> None:
        self.n, self.m = model.A.shape[0], model.B.shape[1]
        self.dt = dt
        self.state_timeout = state_timeout
        self.flapping_timeout = flapping_timeout
        self.failsafe = np.zeros(self.m) if failsafe is None else np.asarray(failsafe, dtype=float)
        self.estimator = FlappingEstimator(model, dt)
        self.state_names = model.state_names
        self._replica = None if actuator is None or actuator.is_ideal else ActuatorReplica(model, actuator, dt)
        self.replica: ActuatorReplica | None = None  # in use: the installed gains weigh the actuator states
        self.K: np.ndarray | None = None
        self.L: np.ndarray | None = None
        self.C_t: np.ndarray | None = None
        self.tracked: list[str] = []  # reference channels of the installed gains
        self._psi: tuple[int, int] | None = None  # (reference, state) index of a tracked heading
        self.heading_origin: float | None = None  # r_psi of the first command after the gains
        self.xi = np.zeros(0)
        self.r = np.zeros(0)
        self.x: np.ndarray | None = None
        self.t_state = -np.inf
        self.t_flap = -np.inf
        self.counters = Counters(saturated_per_channel=np.zeros(self.m, dtype=int), peak_abs_raw=np.zeros(self.m))

    @property
    def has_gains(self) -> bool:
        """Whether gains are installed (no command is computed before)."""
        return self.K is not None

    def reject(self, reason: str) -> bool:
        """Count a dropped input; always returns False so callers can ``return self.reject(...)``."""
        self.counters.rejected[reason] += 1
        return False

    @property
    def replica_names(self) -> tuple[str, ...]:
        """Names of the actuator states gains for this controller's loop may weigh (empty: an ideal loop)."""
        return () if self._replica is None else self._replica.names

    def set_gains(
        self, K: np.ndarray, L: np.ndarray, tracked: list[str] | tuple[str, ...], lags: Sequence[int] = (0,)
    ) -> bool:
        """Install gains for the tracked states; resets the integrators, the actuator replica and the taps.

        K is (m, n+p) on ``[x; xi]`` (a design of the ideal loop) or (m, n+n_eta+p) on ``[x; eta; xi]``
        (a sampled design of this controller's actuator model); L is (m, p len(lags)), ``[L_0 L_1 ...]``:
        the feedforward ``sum_j L_j r_{k - lags[j]}`` (lags in control periods, increasing from 0).
        """
        K, L = np.asarray(K, dtype=float), np.asarray(L, dtype=float)
        p, lags = len(tracked), tuple(int(v) for v in lags)
        if not set(tracked) <= set(self.state_names) or len(set(tracked)) != p:
            return self.reject("gains_bad_tracked_states")
        if not lags or lags[0] != 0 or any(b <= a for a, b in itertools.pairwise(lags)):
            return self.reject("gains_bad_lags")
        n_eta = len(self.replica_names)
        if K.shape not in ((self.m, self.n + p), (self.m, self.n + n_eta + p)) or L.shape != (self.m, p * len(lags)):
            return self.reject("gains_wrong_shape")
        if not (np.all(np.isfinite(K)) and np.all(np.isfinite(L))):
            return self.reject("gains_non_finite")
        C_t = np.zeros((p, self.n))
        C_t[np.arange(p), [self.state_names.index(t) for t in tracked]] = 1.0
        if self.C_t is None or self.r.size != p:  # keep a reference only for the same channel count
            self.r = np.zeros(p)
        self.K, self.L, self.C_t, self.tracked = K, L, C_t, list(tracked)
        self.xi = np.zeros(p)
        self.replica = self._replica if n_eta and K.shape[1] == self.n + n_eta + p else None
        if self.replica is not None:
            self.replica.eta = np.zeros_like(self.replica.eta)  # from trim, as the design's responses
        self._psi = (tracked.index("psi"), self.state_names.index("psi")) if "psi" in tracked else None
        self.heading_origin = None
        self.lags, self.history = lags, None
        return True

    def update_state(self, x: np.ndarray, t: float) -> bool:
        """Accept a state (n,) measured at time t (s); its a, b entries are replaced in :meth:`step`."""
        x = np.asarray(x, dtype=float)
        if x.shape != (self.n,):
            return self.reject("state_wrong_size")
        if not (np.isfinite(x).all() and math.isfinite(t)):  # per state: the methods cost half of np.all
            return self.reject("state_non_finite")
        if t < self.t_state:
            return self.reject("state_out_of_order")
        self.x, self.t_state = x, t
        return True

    def update_flapping(self, ab: np.ndarray, t: float) -> bool:
        """Accept a flapping measurement (a, b) in rad at time t."""
        ab = np.asarray(ab, dtype=float)
        if ab.shape != (2,):
            return self.reject("flapping_wrong_size")
        if not np.all(np.isfinite(ab)) or not np.isfinite(t):
            return self.reject("flapping_non_finite")
        if t < self.t_flap:
            return self.reject("flapping_out_of_order")
        self.t_flap = t
        self.estimator.reset(ab)
        return True

    def update_reference(self, r: np.ndarray) -> bool:
        """Accept a shaped reference (p,) in the tracked states' units."""
        r = np.asarray(r, dtype=float)
        if self.C_t is not None and r.shape != (self.C_t.shape[0],):
            return self.reject("reference_wrong_size")
        if r.ndim != 1 or not np.all(np.isfinite(r)):
            return self.reject("reference_non_finite")
        self.r = r
        return True

    def step(self, t: float) -> Command:
        """Compute the command at time t (s) and advance the integrators by one period."""
        none = np.zeros(self.m, dtype=bool)
        if not self.has_gains:
            return Command(None, NO_GAINS, none)
        if self.x is None or t - self.t_state > self.state_timeout:
            self.counters.failsafe_commands += 1
            return self._failsafe(NO_STATE if self.x is None else STALE, none)
        x = self.x.copy()
        estimated = t - self.t_flap > self.flapping_timeout
        x[self.estimator.idx] = self.estimator.ab  # the last measurement, or the running estimate
        r = self.r
        if self._psi is not None:  # heading within pi of r_psi, both from the origin (module docstring)
            j, k = self._psi
            r_psi, psi = float(r[j]), float(x[k])  # Python floats: an overflow is inf, never a warning
            if self.heading_origin is None:
                self.heading_origin = r_psi
            e = r_psi - psi
            if math.isfinite(e) and not -math.pi < e <= math.pi:  # only then: the usual case stays bit for bit
                psi = r_psi - wrap_angle(e)
            x[k] = psi - self.heading_origin
            r = r.copy()
            r[j] = r_psi - self.heading_origin
        if self.history is None and self.lags[-1]:  # a reference held since before the gains
            self.history = np.tile(r, (self.lags[-1], 1))
        taps = r if self.history is None else np.concatenate([r, *(self._past(r, lag) for lag in self.lags[1:])])
        x_a = (x, self.xi) if self.replica is None else (x, self.replica.eta, self.xi)
        with np.errstate(over="ignore", invalid="ignore"):
            raw = self.K @ np.concatenate(x_a) + self.L @ taps  # eq. 4, with the FIR taps of a sampled design
            xi = self.xi + self.dt * (r - self.C_t @ x)  # xi' = r - x_t (eq. 3)
        c = self.counters
        # Overflow (of the command, or of the integrators, which would poison every later command):
        # failsafe, and neither the integrators nor the estimate advance.
        if not (np.isfinite(raw).all() and np.isfinite(xi).all()):
            c.non_finite_commands += 1
            c.failsafe_commands += 1
            return self._failsafe(COMMAND_NON_FINITE, none, raw, estimated)
        saturated = np.abs(raw) > 1.0
        u = raw.clip(-1.0, 1.0)
        c.commands += 1
        c.peak_abs_raw = np.maximum(c.peak_abs_raw, np.abs(raw))
        if saturated.any():
            c.saturated_commands += 1
            c.saturated_per_channel += saturated
        else:  # conditional integration: no wind-up while a channel is clipped
            self.xi = xi
        if self.replica is None:
            self.estimator.step(x, u)
        else:  # the rotor sees the servo outputs, not the command
            self.estimator.step(x, self.replica.output(u))
            self.replica.step(u)
        if self.history is not None:
            self.history = np.roll(self.history, 1, axis=0)
            self.history[0] = r
        return Command(u, OK, saturated, raw, estimated)

    def _past(self, r: np.ndarray, lag: int) -> np.ndarray:
        """Return the reference ``lag`` periods ago, a tracked heading within pi of today's (a wrap is no step)."""
        past = self.history[lag - 1]
        if self._psi is not None:
            j = self._psi[0]
            e = float(r[j]) - float(past[j])
            if math.isfinite(e) and not -math.pi < e <= math.pi:
                past = past.copy()
                past[j] = float(r[j]) - wrap_angle(e)
        return past

    def _failsafe(
        self, status: str, none: np.ndarray, raw: np.ndarray | None = None, estimated: bool = False
    ) -> Command:
        """Return the failsafe command; the actuator replica follows it, since it is what the actuators get."""
        u = self.failsafe.copy()
        if self.replica is not None:
            self.replica.step(u)
        return Command(u, status, none, raw, estimated)
