"""Controller core: integrator, ``u = K x_a + L r`` (eq. 4), saturation check, staleness, input hygiene.

Gains of a sampled design (the loop that flies, :func:`heli_lmi_ros.certify.sampled.design_system`) also weigh the
servo and delay states; the controller holds an exact replica of them
(:class:`heli_lmi_ros.runtime.law.ActuatorReplica`), driven by the commands it sends, so ``x_a = [x; eta; xi]`` is
complete without any new measurement.  The law itself, with its failsafe and integrator freeze, is
:class:`heli_lmi_ros.runtime.law.ControlLaw`, which the campaign steps too; this class adds the input hygiene.

It never emits a non-finite value: every input is checked before it can reach the state,
rejected inputs are counted by reason, a state older than ``state_timeout`` gives the
documented failsafe command (default zero = hover trim of the linear model), and so does a
computed command that is not finite (finite inputs can still overflow, e.g. a state of 1e308).

The command ``u`` is the model's input: an offset from the hover trim (0 = trim, not "servo
centred"), each channel normalised so that +-1 is the model's full throw about trim
(``delta_cyc_max``, ``delta_col_max``, ``delta_ped_max`` in the model file); the vehicle's
actuator interface adds its own trim and scales.

With a trim map (``trim_feedforward``) the law flies the deviation from the nonlinear model's trim at the
reference velocity (:class:`heli_lmi_ros.runtime.law.TrimSchedule`); with ``kinematic_compensation`` it cancels
the rigid body's kinematic remainders (:mod:`heli_lmi_ros.runtime.kinematics`); the flapping estimator, on the
design model's flapping rows, still sees the whole servo output.

Heading: a tracked ``psi`` enters the law as a deviation of the linear model, like every other
state.  The measured heading is unwrapped to within pi of the reference (``r_psi - psi`` in
(-pi, pi], :func:`heli_lmi_ros.runtime.law.wrap_angle`), and both are taken from the heading origin, the reference
heading of the first command after :meth:`Controller.set_gains` (the heading the loop started
from: trim).  Without the origin, ``(K_psi + L_psi) psi`` would add an absolute-heading term
(0.054 pedal per rad with the default gains) that the integrators need seconds to remove.
"""

from __future__ import annotations

import itertools
import math
from collections import Counter
from collections.abc import Sequence
from dataclasses import dataclass, field, replace

import numpy as np

from heli_lmi_ros.core.linalg import matvec, zoh
from heli_lmi_ros.model.actuators import ActuatorModel
from heli_lmi_ros.model.hover import HeliModel
from heli_lmi_ros.model.trim import TrimMap
from heli_lmi_ros.runtime.kinematics import KinematicCompensation
from heli_lmi_ros.runtime.law import ActuatorReplica, ControlLaw, LawState, TrimSchedule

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
        # contiguous: ndarray.dot (matvec of one vector) would copy a strided view at every step
        self.Phi, self.Gamma = (np.ascontiguousarray(M) for M in zoh(A_ff, B_ext, dt))
        self.ab = np.zeros(2)

    def reset(self, ab: np.ndarray) -> None:
        """Restart the estimate from a measured (a, b), rad."""
        self.ab = np.array(ab, dtype=float)

    def step(self, x: np.ndarray, u: np.ndarray) -> np.ndarray:
        """Advance one control step with x (n,) and the held command u (m,); returns (a, b)."""
        self.ab = matvec(self.Phi, self.ab) + matvec(self.Gamma, np.concatenate([x[self.rest], u]))
        return self.ab


class Controller:
    """Discrete state-feedback + feedforward tracking controller: input hygiene around :class:`ControlLaw`.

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
    trim_map : TrimMap, optional
        The trim-map feedforward (:class:`heli_lmi_ros.runtime.law.TrimSchedule`) for every gains installed; None: off.
    kinematics : KinematicCompensation, optional
        The kinematic compensation (``kinematic_compensation``) for every gains installed; None: off.
    """

    def __init__(
        self,
        model: HeliModel,
        dt: float,
        state_timeout: float = 0.1,
        flapping_timeout: float = 0.1,
        failsafe: np.ndarray | None = None,
        actuator: ActuatorModel | None = None,
        trim_map: TrimMap | None = None,
        kinematics: KinematicCompensation | None = None,
    ) -> None:
        self.model, self.trim_map, self.kinematics = model, trim_map, kinematics
        self.n, self.m = model.A.shape[0], model.B.shape[1]
        self.dt = dt
        self.state_timeout = state_timeout
        self.flapping_timeout = flapping_timeout
        self._failsafe = np.zeros(self.m) if failsafe is None else np.asarray(failsafe, dtype=float)
        self.estimator = FlappingEstimator(model, dt)
        self.state_names = model.state_names
        self._replica = None if actuator is None or actuator.is_ideal else ActuatorReplica(model, actuator, dt)
        self.law: ControlLaw | None = None
        self._s: LawState | None = None  # the law's state, N = 1
        self.C_t: np.ndarray | None = None
        self.tracked: list[str] = []  # reference channels of the installed gains
        self.r = np.zeros(0)
        self.x: np.ndarray | None = None
        self.t_state = -np.inf
        self.t_flap = -np.inf
        self.counters = Counters(saturated_per_channel=np.zeros(self.m, dtype=int), peak_abs_raw=np.zeros(self.m))

    @property
    def has_gains(self) -> bool:
        """Whether gains are installed (no command is computed before)."""
        return self.law is not None

    @property
    def K(self) -> np.ndarray | None:
        """The installed state feedback, (m, n [+ n_eta] + p)."""
        return None if self.law is None else self.law.K

    @property
    def L(self) -> np.ndarray | None:
        """The installed feedforward, (m, p len(lags))."""
        return None if self.law is None else self.law.L

    @property
    def lags(self) -> tuple[int, ...]:
        """The installed taps' lags, control periods."""
        return (0,) if self.law is None else self.law.lags

    @property
    def replica(self) -> ActuatorReplica | None:
        """The actuator replica in use: the installed gains weigh its states."""
        return None if self.law is None else self.law.replica

    @property
    def failsafe(self) -> np.ndarray:
        """The failsafe command, (m,)."""
        return self._failsafe

    @failsafe.setter
    def failsafe(self, u: np.ndarray) -> None:
        self._failsafe = np.asarray(u, dtype=float)
        if self.law is not None:
            self.law = replace(self.law, failsafe=self._failsafe)

    @property
    def xi(self) -> np.ndarray:
        """The integrators, (p,) (empty before gains)."""
        return np.zeros(0) if self._s is None else self._s.xi[0]

    @property
    def eta(self) -> np.ndarray:
        """The replica's servo and delay states, (n_eta,) (empty without a replica in use)."""
        return np.zeros(0) if self._s is None else self._s.eta[0]

    @property
    def history(self) -> np.ndarray | None:
        """The reference samples before the newest, newest first, (lags[-1], p), as received; None before a command."""
        return None if self._s is None or self._s.history is None else self._s.history[:, 0]

    @property
    def heading_origin(self) -> float | None:
        """r_psi of the first command after the gains (a tracked heading only)."""
        return None if self._s is None or self._s.origin is None else float(self._s.origin[0])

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
        schedule = None
        if self.trim_map is not None:
            try:
                schedule = TrimSchedule(self.trim_map, self.model, tracked)
            except ValueError:
                return self.reject("gains_not_trim_scheduled")
        idx = np.array([self.state_names.index(t) for t in tracked], dtype=int)
        C_t = np.zeros((p, self.n))
        C_t[np.arange(p), idx] = 1.0
        if self.C_t is None or self.r.size != p:  # keep a reference only for the same channel count
            self.r = np.zeros(p)
        self.C_t, self.tracked = C_t, list(tracked)
        replica = self._replica if n_eta and K.shape[1] == self.n + n_eta + p else None
        psi = (tracked.index("psi"), self.state_names.index("psi")) if "psi" in tracked else None
        self.law = ControlLaw(K, L, idx, self.dt, self._failsafe, lags, replica, psi, schedule, self.kinematics)
        self._s = self.law.start(1)  # from trim, as the design's responses
        self.law.receive(self._s, self.r[None])  # the reference now held
        return True

    def update_state(self, x: np.ndarray, t: float) -> bool:
        """Accept a state (n,) measured at time t (s); its a, b entries are replaced in :meth:`step`."""
        x = np.asarray(x, dtype=float)
        if x.shape != (self.n,):
            return self.reject("state_wrong_size")
        if not (all(map(math.isfinite, x.tolist())) and math.isfinite(t)):  # per state: no ndarray.all wrapper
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
        if self.law is not None:  # the taps run over the samples as they arrive, not over the steps
            self.law.receive(self._s, r[None])
        return True

    def step(self, t: float) -> Command:
        """Compute the command at time t (s) and advance the law's state by one period."""
        if self.law is None:
            return Command(None, NO_GAINS, np.zeros(self.m, dtype=bool))
        c = self.counters
        if self.x is None or t - self.t_state > self.state_timeout:
            c.failsafe_commands += 1
            u = self.law.coast(self._s)[0]
            return Command(u, NO_STATE if self.x is None else STALE, np.zeros(self.m, dtype=bool))
        x = self.x.copy()
        estimated = t - self.t_flap > self.flapping_timeout
        x[self.estimator.idx] = self.estimator.ab  # the last measurement, or the running estimate
        out = self.law.step_one(self._s, x)
        u, raw = out.u, out.raw
        if not out.finite:  # the failsafe went out, and neither the integrators nor the estimate advance
            c.non_finite_commands += 1
            c.failsafe_commands += 1
            return Command(u, COMMAND_NON_FINITE, out.saturated, raw, estimated)  # no channel is marked
        saturated = out.saturated
        c.commands += 1
        c.peak_abs_raw = np.maximum(c.peak_abs_raw, np.abs(raw))
        if np.count_nonzero(saturated):  # not ndarray.any, which goes through a Python wrapper
            c.saturated_commands += 1
            c.saturated_per_channel += saturated
        # the rotor sees the servo outputs, not the command; the replica's are those of the command without the trim
        # offset, which reaches the rotor too (held: it follows the shaped reference, slow against the servos)
        if self.replica is None:
            servo = u
        elif out.trim is None:
            servo = self.replica.output(out.eta, u)
        else:
            servo = self.replica.output(out.eta, u - out.trim) + out.trim
        self.estimator.step(out.x, servo)
        return Command(u, OK, saturated, raw, estimated)
