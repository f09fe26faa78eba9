"""The control law, one period for a batch of N loops: eq. 4 with the integrators of eq. 3.

``u = clip(K x_a + sum_j L_j r_{k - lag_j}, -1, 1)``, ``x_a = [x; eta; xi]`` and ``xi_{k+1} = xi_k + dt (r - x_t)``.
The controller core (:class:`heli_lmi_ros.runtime.controller.Controller`, N = 1) and the Monte-Carlo campaign
(:func:`heli_lmi_ros.sim.campaign.simulate_batch`) both step this one law, so their commands, failsafe,
integrator freeze, heading unwrap and reference taps are the same (the core through :meth:`ControlLaw.step_one`,
the one-loop step on Python floats, bit for bit :meth:`ControlLaw.step` at N = 1 and tested so):

* conditional integration: a loop's integrators advance only while none of its channels is clipped;
* a loop whose command or integrators are not finite (finite inputs can still overflow) sends the failsafe
  command, and its integrators stay where they were, so that one overflow cannot poison later commands;
* eta, the replica of the servo and delay states of a sampled design (:class:`ActuatorReplica`),
  follows the command sent, the failsafe included: it is what the actuators get;
* the reference taps run over the reference samples as they arrive (:meth:`ControlLaw.receive`), not
  over the commands: ``r_{k - lag}`` is the sample ``lag`` before the newest, whatever was commanded and
  whatever the phase of the reference generator's clock against the controller's (a generator at the
  control rate gives the design's taps; in lock step, as in the embedded run and the campaign, one sample
  a period);
* a tracked heading is unwrapped to within pi of ``r_psi`` and taken from the heading origin, the ``r_psi``
  of the first command (:mod:`heli_lmi_ros.runtime.controller`); a past heading tap is taken within pi of today's;
* with a trim schedule (:class:`TrimSchedule`, off by default), the law flies the deviation from the trim at the
  newest reference velocity: it adds the trim map's inputs there and takes the map's attitude and flapping from the
  measured state, each beyond what the design model's own steady state at that reference already has, so that
  the gains see the design model's steady state wherever the map is right; the replica follows the command
  without that offset (the servo states of the deviation);
* with a kinematic compensation (:class:`heli_lmi_ros.runtime.kinematics.KinematicCompensation`, off by default),
  the law adds its command offset and takes its state offset from the measured state as well, beyond their
  values at the scheduled trim attitude, both taken at the state the design closed loop predicts one transport
  delay on (when a command sent now reaches the servos), with the turn commanded by the reference (the heading
  reference's rate over the newest two samples times the forward-speed reference); the replica follows the command
  without it too.

Loops that share one reference (the campaign's N models) may be given it as one row (1, p): the reference, its
history and the taps are then kept and computed once, and broadcast to the N loops, which changes no value.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np

from heli_lmi_ros.certify.sampled import actuator_state_names, sampled_plant
from heli_lmi_ros.core.linalg import matvec
from heli_lmi_ros.model.actuators import ActuatorModel
from heli_lmi_ros.model.hover import HeliModel
from heli_lmi_ros.model.trim import MAP_AXES, TrimMap
from heli_lmi_ros.runtime.kinematics import KinematicCompensation


def wrap_angle(a: float | np.ndarray) -> float | np.ndarray:
    """Return the angle(s) ``a`` (rad) wrapped to (-pi, pi], exactly.

    ``fmod`` is exact, and so are the corrections by ``2 pi`` (Sterbenz), so the result is
    ``a - k 2pi`` for the one integer k that lands in the half-open interval: the IEEE remainder,
    with -pi taken to pi.  Scalars give floats; arrays are wrapped element-wise.
    """
    w = np.fmod(a, math.tau)
    w = np.where(w > math.pi, w - math.tau, w)
    w = np.where(w <= -math.pi, w + math.tau, w)
    return float(w) if np.ndim(w) == 0 else w


def _outside_pi(e: np.ndarray) -> np.ndarray | None:
    """Return the mask of the finite entries of ``e`` outside (-pi, pi], None if there is none.

    The usual case (none) costs three comparisons: NaN compares False, and an infinite entry, which has no
    wrap, is taken out only when some entry is outside.
    """
    out = (e <= -math.pi) | (e > math.pi)
    if not out.any():
        return None
    out &= np.isfinite(e)
    return out if out.any() else None


class ActuatorReplica:
    """The servo and delay states eta of the sampled design model: ``eta_{k+1} = A eta_k + B u_k``.

    The servo and past-command rows of :func:`heli_lmi_ros.certify.sampled.sampled_plant`, which do not depend on the
    airframe, so that the replica, driven by the commands sent, equals the design model's states whenever the
    actuator model is right.  Stateless: eta is the law's (:class:`LawState`), one row per loop.
    """

    def __init__(self, model: HeliModel, actuator: ActuatorModel, dt: float) -> None:
        sp, A_w, B_w = sampled_plant(model, actuator, dt)
        n = model.A.shape[0]
        self.A, self.B = np.ascontiguousarray(A_w[n:, n:]), B_w[n:]  # contiguous: no copy in each ndarray.dot
        #: the sampled design plant ``[x; eta]`` (read-only, shared), for the law's prediction over the delay
        self.A_w, self.B_w = A_w, B_w
        #: the loop's transport delay in whole control periods, rounded: how late a command acts on the airframe
        self.delay_periods = round(sp.d + sp.frac / dt)
        self.names = actuator_state_names(actuator, model.input_names, sp.nb)
        _, _, C_s, D_s = actuator.servo_bank()
        m, k2 = model.B.shape[1], C_s.shape[1]
        # servo output estimate: C_s s + D_s u_in, with u_in the command now reaching the servos
        self.C_y = np.hstack([C_s, np.zeros((m, self.A.shape[0] - k2))])
        if sp.d >= 1:
            self.C_y[:, k2 + m * (sp.d - 1) : k2 + m * sp.d] += D_s
        self.D_y = D_s if sp.d == 0 else np.zeros((m, m))
        #: first row of the command one period back (u_{k-1}) where, with a whole period of delay, the command
        #: enters alone: then ``B = [0; I; 0]`` and ``B u`` is a placement, not a product (None: d = 0)
        self.slot = k2 if sp.d >= 1 else None

    def output(self, eta: np.ndarray, u: np.ndarray) -> np.ndarray:
        """Return the servo-output estimate (..., m) while command u (..., m) is sent from replica states eta."""
        return matvec(self.C_y, eta) + matvec(self.D_y, u)

    def step(self, eta: np.ndarray, u: np.ndarray) -> np.ndarray:
        """Return eta (..., n_eta) one period on, the command u (..., m) sent (finite: a command is).

        ``A eta + B u``, the value of its two products (zeros' signs aside): with a whole period of delay the
        command is added to the rows of its slot, which ``A`` leaves empty, instead of a product with ``B``.
        """
        if self.slot is None:
            return matvec(self.A, eta) + matvec(self.B, u)
        out = matvec(self.A, eta)
        out[..., self.slot : self.slot + u.shape[-1]] += u
        return out


def _within_pi(ref: float, angle: float) -> float:
    """Return the angle (rad) unwrapped to within pi of ``ref``: ``ref - angle`` in (-pi, pi], exactly.

    The scalar :func:`_outside_pi` rule: an angle within pi, or whose difference is not finite, is kept.
    """
    e = ref - angle
    return ref - wrap_angle(e) if (e <= -math.pi or e > math.pi) and math.isfinite(e) else angle


@np.errstate(over="ignore", invalid="ignore")  # a non-finite command is the failsafe's, no warning
def _feedback(K: np.ndarray, x_a: np.ndarray, L: np.ndarray, taps: np.ndarray, du: np.ndarray | None) -> np.ndarray:
    """Return one loop's ``K x_a + L taps [+ du]`` (eq. 4), (m,): :meth:`ControlLaw.step`'s products and sums.

    A decorated function, not a ``with`` block: numpy then sets its error state per call at a quarter of the cost.
    """
    raw = matvec(K, x_a) + matvec(L, taps)
    if du is not None:
        raw += du
    return raw


def _deviation(u: np.ndarray, du: np.ndarray) -> np.ndarray:
    """Return the commands sent (N, m) without the trim offsets du (N, m), a non-finite offset taken as none."""
    return u - np.where(np.isfinite(du), du, 0.0)


class TrimSchedule:
    """The trim map's offsets at the reference, beyond the design model's own steady state there.

    At a constant reference r the design model ``x_dot = A x + B u`` rests at ``(x_s, u_s) = S r``, the solution of
    ``A x + B u = 0``, ``C_t x = r``; the nonlinear model at the trim of r's velocities. The law adds
    ``du(r) = u_map(r) - u_s(r)`` to its command and takes ``dx(r) = x_map(r) - x_s(r)`` (untracked states only)
    from the state, so that at the nonlinear trim of r the gains see ``(x_s, u_s)``: the integrators rest where
    they do on the design model.

    Parameters
    ----------
    trim_map : TrimMap
        Offsets from the hover trim over body velocities.
    model : HeliModel
        The design model.
    tracked : sequence of str
        The tracked states, in reference order: u, v, w and psi, as many as commands (S exists and is unique).

    Raises
    ------
    ValueError
        Tracked states the map cannot schedule, or no unique steady state of the design model (the message says).
    """

    def __init__(self, trim_map: TrimMap, model: HeliModel, tracked: Sequence[str]) -> None:
        names, (n, m) = model.state_names, model.B.shape
        if not set(tracked) <= {*MAP_AXES, "psi"} or len(tracked) != m:
            raise ValueError(
                f"a trim schedule needs {m} tracked states among {[*MAP_AXES, 'psi']}, got {list(tracked)}"
            )
        p = len(tracked)
        C_t = np.zeros((p, n))
        C_t[np.arange(p), [names.index(t) for t in tracked]] = 1.0
        M = np.block([[model.A, model.B], [C_t, np.zeros((p, m))]])
        if np.linalg.cond(M) > 1e12:  # numerically singular: no unique steady state to subtract
            raise ValueError("a trim schedule needs the design model's steady state at a reference to be unique")
        S = np.linalg.solve(M, np.vstack([np.zeros((n, p)), np.eye(p)]))  # (n + m, p): [x_s; u_s] per unit r
        self.map = trim_map
        self.S_x, self.S_u = S[:n], S[n:]
        #: the map's axes in r (-1: that velocity is not tracked and held at 0)
        self.axes = np.array([tracked.index(a) if a in tracked else -1 for a in MAP_AXES])
        untracked = np.ones(n, dtype=bool)
        untracked[[names.index(t) for t in tracked]] = False
        self.untracked = untracked
        self._attitude = [names.index("theta"), names.index("phi")]

    def offsets(self, r: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Return ``dx`` (N, n), zero on the tracked states, and ``du`` (N, m) at the references r (N, p)."""
        velocity = np.where(self.axes >= 0, r[:, np.maximum(self.axes, 0)], 0.0)
        x_map, u_map = self.map.at(velocity)
        dx = np.where(self.untracked, x_map - r @ self.S_x.T, 0.0)
        return dx, u_map - r @ self.S_u.T

    def attitude(self, r: np.ndarray, dx: np.ndarray) -> np.ndarray:
        """Return the pitch and roll (N, 2) of the trims at r (N, p) from their offsets dx (:meth:`offsets`), rad."""
        return dx[:, self._attitude] + r @ self.S_x[self._attitude].T


@dataclass
class LawState:
    """What the law carries from one period to the next, for N loops.

    Attributes
    ----------
    xi : ndarray, shape (N, p)
        Integrals of the tracking errors (eq. 3).
    eta : ndarray, shape (N, n_eta)
        Replica of the servo and delay states (n_eta = 0 for gains of the ideal loop).
    r : ndarray, shape (N, p) or (1, p), or None
        The newest reference sample, as received (absolute heading); one row when the N loops share it.
    previous : ndarray, shape (N, p) or (1, p), or None
        The sample before the newest, as received (None until a second one): the kinematic compensation's
        commanded turn.
    history : ndarray, shape (lags[-1], N, p) or (lags[-1], 1, p), or None
        The samples before it, newest first, as received; None until the first command, which fills it with
        the reference then held.  A view of ``buffer``.
    origin : ndarray, shape (N,) or (1,), or None
        Heading origin: r_psi of the first command; None before it, or when psi is not tracked.
    buffer : ndarray, shape (2 lags[-1], N or 1, p), or None
        The history's storage: ``history`` is ``buffer[start : start + lags[-1]]``, and a new sample moves the
        view one slot down instead of every sample one slot up; the samples move once every ``lags[-1]``.
    start : int
        Where ``history`` starts in ``buffer``.
    """

    xi: np.ndarray
    eta: np.ndarray
    r: np.ndarray | None = None
    previous: np.ndarray | None = None
    history: np.ndarray | None = None
    origin: np.ndarray | None = None
    buffer: np.ndarray | None = None
    start: int = 0


class LawStep(NamedTuple):
    """One period's outcome for N loops (a named tuple: built per state, at a third of a frozen dataclass's cost).

    Attributes
    ----------
    u : ndarray, shape (N, m)
        The commands sent: in [-1, 1], the failsafe command where ``finite`` is False.
    raw : ndarray, shape (N, m)
        The unclipped ``K x_a + L r`` (non-finite where ``finite`` is False).
    saturated : ndarray of bool, shape (N, m)
        Channels clipped (False on a failsafe row).
    finite : ndarray of bool, shape (N,)
        The command and the advanced integrators were finite.
    x : ndarray, shape (N, n)
        The measured state with the heading unwrapped and from the origin (before a trim schedule's offsets).
    eta : ndarray, shape (N, n_eta)
        The replica states the command was computed with (before this period's advance).
    trim : ndarray, shape (N, m), or None
        The input offset in ``raw``, the trim schedule's and the kinematic compensation's (None without either):
        the replica's command is ``u - trim``.
    """

    u: np.ndarray
    raw: np.ndarray
    saturated: np.ndarray
    finite: np.ndarray
    x: np.ndarray
    eta: np.ndarray
    trim: np.ndarray | None = None


@dataclass(frozen=True)
class ControlLaw:
    """Gains and the rules of the module docstring.

    Attributes
    ----------
    K : ndarray, shape (m, n + n_eta + p)
        State feedback on ``x_a = [x; eta; xi]``.
    L : ndarray, shape (m, p len(lags))
        Feedforward ``[L_0 L_1 ...]`` on the reference taps.
    tracked : ndarray of int, shape (p,)
        Columns of x tracked by r.
    dt : float
        Control period, s.
    failsafe : ndarray, shape (m,)
        The command of a loop whose command is not finite.
    lags : tuple of int
        The taps' delays, control periods, increasing from 0.
    replica : ActuatorReplica, optional
        The servo and delay states K weighs; None for gains of the ideal loop (n_eta = 0).
    psi : tuple of int, or None
        (reference index, state index) of a tracked heading.
    trim : TrimSchedule, optional
        The trim-map feedforward (None: off, the law of eq. 4 alone).
    kinematics : KinematicCompensation, optional
        The kinematic compensation (None: off).
    """

    K: np.ndarray
    L: np.ndarray
    tracked: np.ndarray
    dt: float
    failsafe: np.ndarray
    lags: tuple[int, ...] = (0,)
    replica: ActuatorReplica | None = None
    psi: tuple[int, int] | None = None
    trim: TrimSchedule | None = None
    kinematics: KinematicCompensation | None = None

    @property
    def m(self) -> int:
        """Number of commands."""
        return self.K.shape[0]

    @functools.cached_property
    def _prediction(self) -> tuple[np.ndarray, np.ndarray] | None:
        """Return ``(M, G)``: the design closed loop's state change over the loop's delay, None without one.

        Over ``h`` periods (the replica's transport delay) at a held reference r, the sampled design plant under
        this law (eq. 4 with the taps all r, the integrators of eq. 3, no clipping) moves ``x`` by
        ``M [x; eta; xi] + G r``: ``M`` (n, n + n_eta + p) the first n rows of ``Phi^h - I`` and ``G`` (n, p)
        those of ``sum_{i < h} Phi^i Gamma``, with ``Phi`` and ``Gamma`` the closed loop's.
        """
        if self.kinematics is None or self.replica is None or self.replica.delay_periods == 0:
            return None
        A_w, B_w, h = self.replica.A_w, self.replica.B_w, self.replica.delay_periods
        n_w, p = A_w.shape[0], self.tracked.size
        C_t = np.zeros((p, n_w))
        C_t[np.arange(p), self.tracked] = 1.0
        L_r = self.L.reshape(self.m, len(self.lags), p).sum(axis=1)  # every tap holds r
        Phi = np.block([[A_w + B_w @ self.K[:, :n_w], B_w @ self.K[:, n_w:]], [-self.dt * C_t, np.eye(p)]])
        Gamma = np.vstack([B_w @ L_r, self.dt * np.eye(p)])
        power, G = np.eye(Phi.shape[0]), np.zeros_like(Gamma)
        for _ in range(h):
            power, G = Phi @ power, Phi @ G + Gamma
        n = self.kinematics.n
        return (power - np.eye(Phi.shape[0]))[:n], G[:n]

    @functools.cached_property
    def _past_rows(self) -> np.ndarray:
        """Rows of the history that the taps after the first read, ``lags[1:] - 1``."""
        return np.subtract(self.lags[1:], 1)

    def start(self, N: int) -> LawState:
        """Return the state of N loops at engagement: integrators and replica at zero (trim), no history yet."""
        n_eta = 0 if self.replica is None else self.replica.A.shape[0]
        return LawState(np.zeros((N, self.tracked.size)), np.zeros((N, n_eta)))

    def _offsets(self, s: LawState, x: np.ndarray, r: np.ndarray) -> tuple[np.ndarray | None, np.ndarray | None]:
        """Return the state and command offsets (N, n), (N, m) of the trim schedule and the compensation (None: off).

        The compensation's are taken at the state :attr:`_prediction` expects one loop delay on, when its offsets
        reach the airframe (a Smith predictor's horizon), from the state the gains see without them.
        """
        dx, du = (None, None) if self.trim is None else self.trim.offsets(r)
        if self.kinematics is None:
            return dx, du
        prediction = self._prediction
        if prediction is not None:
            M, G = prediction
            x = x + matvec(M, np.concatenate([x if dx is None else x - dx, s.eta, s.xi], axis=1)) + matvec(G, r)
        kdx, kdu = self.kinematics.offsets(x, None if dx is None else self.trim.attitude(r, dx), self._turn(s))
        return (kdx, kdu) if dx is None else (dx + kdx, du + kdu)

    @functools.cached_property
    def _turn_references(self) -> tuple[int, int] | None:
        """Return the reference indices of the forward speed and the heading, None unless both are tracked."""
        if self.psi is None or self.kinematics is None or self.kinematics.k["u"] not in self.tracked:
            return None
        return int(np.flatnonzero(self.tracked == self.kinematics.k["u"])[0]), self.psi[0]

    def _turn(self, s: LawState) -> np.ndarray | float:
        """Return the commanded yaw rate times forward speed (N,) or (1,), m/s^2: 0 without both or one sample.

        The heading reference's rate is the difference of its two newest samples (wrapped to (-pi, pi]) over the
        period: one sample a period, as the taps assume.
        """
        refs = self._turn_references
        if refs is None or s.previous is None:
            return 0.0
        j_u, j_psi = refs
        return wrap_angle(s.r[:, j_psi] - s.previous[:, j_psi]) / self.dt * s.r[:, j_u]

    def _heading(self, s: LawState, x: np.ndarray, r: np.ndarray) -> None:
        """Unwrap x's heading to within pi of r's and take both from the origin, in place."""
        j, k = self.psi
        if s.origin is None:
            s.origin = r[:, j].copy()
        e = r[:, j] - x[:, k]  # under step's errstate: x and r are finite, so an overflow is all there can be
        out = _outside_pi(e)
        if out is not None:  # only then: the usual case stays bit for bit
            x[out, k] = np.broadcast_to(r[:, j], e.shape)[out] - wrap_angle(e[out])
        x[:, k] -= s.origin
        r[:, j] -= s.origin

    def _taps(self, s: LawState, r: np.ndarray) -> np.ndarray:
        """Return ``[r_k, r_{k - lag_1}, ...]`` (N, p len(lags)): past headings from the origin, within pi of today."""
        if s.history is None:
            return r
        N, p = r.shape
        taps = np.empty((N, len(self.lags), p))  # every lag's block at once: one gather, one wrap test
        taps[:, 0] = r
        taps[:, 1:] = s.history[self._past_rows].transpose(1, 0, 2)
        if self.psi is not None:
            j = self.psi[0]
            h = taps[:, 1:, j]  # (N, lags - 1), a view
            h -= s.origin[:, None]  # under step's errstate: an overflow is inf, never a warning
            e = r[:, j, None] - h
            out = _outside_pi(e)
            if out is not None:  # a wrap of the reference is no step
                h[out] = np.broadcast_to(r[:, j, None], e.shape)[out] - wrap_angle(e[out])
        return taps.reshape(N, -1)

    def _hold(self, s: LawState) -> None:
        """Fill the history with the newest sample, held since before the gains (the first command's)."""
        H = self.lags[-1]
        s.buffer = np.empty((2 * H, *s.r.shape))
        s.buffer[H:] = s.r
        s.start, s.history = H, s.buffer[H:]

    def receive(self, s: LawState, r: np.ndarray) -> None:
        """Take a new reference sample (N or 1, p), in the tracked states' units; the one it replaces joins history."""
        if s.history is not None and s.r is not None:
            H = self.lags[-1]
            if s.start == 0:  # the view at the buffer's bottom: its newest H - 1 samples move to the top once
                s.buffer[H + 1 :] = s.history[: H - 1]
                s.start = H + 1
            s.start -= 1
            s.history = s.buffer[s.start : s.start + H]
            s.history[0] = s.r
        s.previous, s.r = s.r, np.array(r, dtype=float)

    def step(self, s: LawState, x: np.ndarray, r: np.ndarray | None = None) -> LawStep:
        """Compute the commands of N loops from the newest reference and advance their state by one period.

        Parameters
        ----------
        s : LawState
            Advanced in place.
        x : ndarray, shape (N, n)
            The measured states (flapping included).
        r : ndarray, shape (N, p) or (1, p), optional
            A new reference sample, received first (:meth:`receive`): the lock-step caller's one per period; one
            row for loops that share it (module docstring), in every call.
        """
        if r is not None:
            self.receive(s, r)
        x, r = np.array(x, dtype=float), s.r.copy()
        if s.history is None and self.lags[-1]:
            self._hold(s)
        with np.errstate(over="ignore", invalid="ignore"):  # a non-finite command is the failsafe's, no warning
            if self.psi is not None:
                self._heading(s, x, r)
            dx, du = self._offsets(s, x, r)
            x_a = np.concatenate([x if dx is None else x - dx, s.eta, s.xi], axis=1)
            raw = matvec(self.K, x_a) + matvec(self.L, self._taps(s, r))  # eq. 4
            if du is not None:
                raw += du
            xi = s.xi + self.dt * (r - x[:, self.tracked])  # xi' = r - x_t (eq. 3)
        usual = np.isfinite(raw).all() and np.isfinite(xi).all()  # no failsafe row: the same in fewer calls
        if usual:
            finite, saturated, u = np.ones(raw.shape[0], dtype=bool), np.abs(raw) > 1.0, raw.clip(-1.0, 1.0)
        else:
            finite = np.isfinite(raw).all(axis=1) & np.isfinite(xi).all(axis=1)
            saturated = (np.abs(raw) > 1.0) & finite[:, None]
            u = np.where(finite[:, None], raw.clip(-1.0, 1.0), self.failsafe)
        if usual and not saturated.any():
            s.xi[...] = xi
        else:  # conditional integration: no wind-up while clipped
            np.copyto(s.xi, xi, where=(finite & ~saturated.any(axis=1))[:, None])  # in place: one call
        eta = s.eta
        if self.replica is not None:
            s.eta = self.replica.step(s.eta, u if du is None else _deviation(u, du))
        return LawStep(u, raw, saturated, finite, x, eta, du)

    def step_one(self, s: LawState, x: np.ndarray) -> LawStep:
        """Step one loop (N = 1) from the newest reference: :meth:`step` bit for bit, in fewer numpy calls.

        The controller's per-state path.  The matrix products are :meth:`step`'s BLAS products on the same
        vectors; the work on the m commands, the p integrators and the heading is done on Python floats,
        whose IEEE operations are numpy's element-wise ones (and never warn: an overflow is inf).

        Parameters
        ----------
        s : LawState
            The state of one loop, advanced in place.
        x : ndarray, shape (n,)
            The measured state (flapping included).

        Returns
        -------
        LawStep
            :meth:`step`'s outcome without the batch axis: u, raw, saturated (m,), x (n,), eta (n_eta,),
            trim (m,) or None, and ``finite`` a bool.
        """
        x, r = np.array(x, dtype=float), s.r[0].copy()
        if s.history is None and self.lags[-1]:
            self._hold(s)
        past = [s.history[lag - 1, 0] for lag in self.lags[1:]]
        if self.psi is not None:
            j, k = self.psi
            if s.origin is None:
                s.origin = s.r[:, j].copy()
            r_psi, origin = float(r[j]), float(s.origin[0])
            x[k] = _within_pi(r_psi, float(x[k])) - origin
            r[j] = r_psi = r_psi - origin
            for i, h in enumerate(past):  # past headings from the origin, within pi of today's
                past[i] = h = h.copy()
                h[j] = _within_pi(r_psi, float(h[j]) - origin)
        x_a = [x, s.eta[0], s.xi[0]]
        if self.trim is None and self.kinematics is None:
            du = None
        else:
            with np.errstate(over="ignore", invalid="ignore"):
                dx, du = (a[0] for a in self._offsets(s, x[None], r[None]))
                x_a[0] = x - dx
        raw = _feedback(self.K, np.concatenate(x_a), self.L, np.concatenate([r, *past]) if past else r, du)
        dt, old = self.dt, zip(s.xi[0].tolist(), r.tolist(), x[self.tracked].tolist(), strict=True)
        xi = [z + dt * (v - w) for z, v, w in old]  # xi' = r - x_t (eq. 3)
        values = raw.tolist()
        finite = all(map(math.isfinite, values)) and all(map(math.isfinite, xi))
        clipped = [v > 1.0 or v < -1.0 for v in values] if finite else []  # abs(v) > 1 of a finite v
        if True in clipped:
            saturated, u = np.array(clipped), np.minimum(np.maximum(raw, -1.0), 1.0)  # clip's values, not its wrapper
        else:
            saturated, u = np.zeros(self.m, dtype=bool), raw.copy() if finite else self.failsafe.copy()
            if finite:  # conditional integration: the integrators advance only while no channel is clipped
                s.xi[0] = xi
        eta = s.eta[0]
        if self.replica is not None:
            s.eta = self.replica.step(eta, u if du is None else _deviation(u, du))[None]
        return LawStep(u, raw, saturated, finite, x, eta, du)

    def coast(self, s: LawState) -> np.ndarray:
        """Send the failsafe command to the N loops, which have no valid state; return it, (N, m).

        The integrators stay, and the replica follows the failsafe (what the actuators get).
        """
        u = np.broadcast_to(self.failsafe, (s.xi.shape[0], self.m)).copy()
        if self.replica is not None:
            scheduled = self.trim is not None and s.r is not None
            s.eta = self.replica.step(s.eta, _deviation(u, self.trim.offsets(s.r)[1]) if scheduled else u)
        return u
