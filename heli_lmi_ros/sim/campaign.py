"""Batched Monte-Carlo campaign: the embedded closed loop on N models drawn inside an uncertainty set.

Every model runs the controller semantics of :func:`heli_lmi_ros.sim.embedded.run_closed_loop`
(gains synthesised once on the nominal design), vectorised over the sample axis:

* control rate ``1/dt_c``; the plant is :class:`heli_lmi_ros.runtime.plant.Plant`'s, ``sim_rate/control_rate``
  exact-ZOH sub-steps per period holding the command, with ``Phi`` (N, n, n) and ``Gamma`` (N, n, m) per
  model; with the actuator model of the loop that flies, the servos in series (state ``[x; s]``), the delay
  line on an integer-nanosecond clock with every sub-step cut where a delayed command reaches the servos,
  the servos' travel and rate limits at each sub-step's end.  Where no limit binds within a period (checked
  on the servo states, which do not depend on the airframe), the period's sub-steps are one exact map,
  equal to them to round-off: the plant costs one batched product a period instead of one a sub-step;
* the controller sees the state after the Odometry round trip
  (:func:`heli_lmi_ros.bag.messages.measured_state`: a = b = 0, attitude through a quaternion; the identity to
  its rounding where no angle can wrap, :func:`measured_states`), then the measured flapping;
* the controller core's law, :class:`heli_lmi_ros.runtime.law.ControlLaw`, stepped for all N at once:
  ``u = clip(K x_a + L r, -1, 1)`` (eq. 4) with the replica of the servo and delay states and the FIR
  reference taps of a sampled design, conditional integration, the failsafe command and frozen
  integrators where a command overflows, the heading unwrapped and taken from its origin;
* the references come from the same reference models and scenario, one row the N models share;
* the nominal model can fly as one more row of a batch (:func:`run_campaign` ``nominal``), its figures its
  own run's, since the rows are independent.

The sample axis is split into batches; sample ``i`` is seeded by ``(seed, i)`` only, so the
result does not depend on the batch size or on where a batch runs (in process, or on a
dask.distributed cluster with ``scheduler``).

A nonlinear campaign (``prepare(..., plant="nonlinear")``, ``heli-lmi campaign --plant nonlinear``) flies the
nonlinear helicopter instead: sample ``i`` draws the same group factors, maps them onto the physical
parameters that set the groups' derivatives (:data:`PHYSICAL_OF`), trims the helicopter at hover and flies the
same law from there, N helicopters stepped together
(:class:`~heli_lmi_ros.sim.nonlinear_plant.BatchNonlinearPlant`; each row is its embedded run to round-off);
with the actuator groups, each behind its own drawn actuator (per-row delay lines and servo maps), the replica
the nominal.
Its stability is whether the run diverged (:data:`DIVERGED_SPEED`), counted in the summary's ``unstable``.
"""

from __future__ import annotations

from collections import deque
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, replace
from typing import Any

import numpy as np
from scipy.linalg import expm

from heli_lmi_ros.certify.sampled import flying_spectral_radii, spectral_radius
from heli_lmi_ros.certify.vertices import augmented
from heli_lmi_ros.core.linalg import matvec, zoh
from heli_lmi_ros.core.reference import ReferenceModel, Scenario
from heli_lmi_ros.errors import ConfigError
from heli_lmi_ros.model.actuators import ActuatorModel
from heli_lmi_ros.model.hover import STATE_NAMES
from heli_lmi_ros.model.nonlinear import NonlinearHeli
from heli_lmi_ros.model.trim import Trim, trim
from heli_lmi_ros.model.uncertainty import UncertaintySet, from_params, sample_rng
from heli_lmi_ros.pipeline import Design
from heli_lmi_ros.runtime.law import ActuatorReplica, ControlLaw
from heli_lmi_ros.runtime.plant import NS
from heli_lmi_ros.scenario_file import scenario_from
from heli_lmi_ros.settings import rate_ratio
from heli_lmi_ros.sim.nonlinear_plant import BatchNonlinearPlant, batch_heli, hover, next_arrival, take_arrived

_I = {name: k for k, name in enumerate(STATE_NAMES)}
_BODY = [_I["u"], _I["v"], _I["w"], _I["p"], _I["q"], _I["r"]]
_EULER = [_I["phi"], _I["theta"], _I["psi"]]
_FLAP = [_I["a"], _I["b"]]


@dataclass(frozen=True)
class LoopSpec:
    """What every sample shares: the control law, rates, the reference sequence (picklable for dask).

    Attributes
    ----------
    law : ControlLaw
        The gains and the controller core's rules.
    dt_c : float
        Control period, s.
    n_sub : int
        Plant sub-steps per control period.
    r : ndarray, shape (k, p)
        Shaped reference at each control instant.
    c : ndarray, shape (p,)
        Error normalisation: the largest ``|target|`` of each channel (1 where it is 0).
    """

    law: ControlLaw
    dt_c: float
    n_sub: int
    r: np.ndarray
    c: np.ndarray
    actuator: ActuatorModel | None = None  # the plant's servos and delay (None: ideal)

    @property
    def tracked_index(self) -> np.ndarray:
        """Columns of x tracked by r, (p,)."""
        return self.law.tracked


def loop_spec(
    params: Mapping[str, Any],
    design: Design,
    K: np.ndarray,
    L: np.ndarray,
    scenario: Scenario,
    lags: tuple[int, ...] = (0,),
) -> LoopSpec:
    """Build the shared part of a campaign from validated parameters, the nominal design and its gains."""
    if params["disturbance_std"] > 0.0:
        raise ConfigError("'disturbance_std' must be 0 for a campaign (it varies the model, not input noise)")
    n_sub = rate_ratio(params["sim_rate"], params["control_rate"])
    dt_c = 1.0 / params["control_rate"]
    refm = ReferenceModel(design.omega, dt_c)
    steps = round(scenario.duration / dt_c) + 1
    r, target = np.empty((steps, design.system.p)), np.empty((steps, design.system.p))
    for k in range(steps):  # the reference sequence of run_closed_loop, step for step
        target[k] = scenario.target_at(k * dt_c)
        r[k] = refm.r
        refm.step(target[k])
    c = np.abs(target).max(axis=0)
    tracked = list(design.system.tracked)
    idx = np.array([STATE_NAMES.index(s) for s in tracked])
    actuator = design.loop.actuator
    replica = None
    if K.shape[1] > design.model.A.shape[0] + design.system.p:  # gains of a sampled design: its replica
        replica = ActuatorReplica(design.model, actuator, dt_c)
    psi = (tracked.index("psi"), _I["psi"]) if "psi" in tracked else None
    law = ControlLaw(K, L, idx, dt_c, np.array(params["failsafe_command"], dtype=float), lags, replica, psi)
    return LoopSpec(law, dt_c, n_sub, r, np.where(c > 0.0, c, 1.0), None if actuator.is_ideal else actuator)


def zoh_batch(A: np.ndarray, B: np.ndarray, dt: float | np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Exact ZOH of a stack of models: A (N, n, n), B (N, n, m) -> Phi (N, n, n), Gamma (N, n, m).

    ``dt``: the step, s, one for all or one per model (N,).
    """
    N, n, m = B.shape
    M = np.zeros((N, n + m, n + m))
    M[:, :n, :n], M[:, :n, n:] = A, B
    E = expm(M * np.reshape(dt, (-1, 1, 1)))
    return E[:, :n, :n], E[:, :n, n:]


#: Bounds of ``|phi|``, ``|theta|``, ``|psi|`` (rad) below which the Odometry round trip returns the angle itself to
#: round-off, unwrapped: the closed forms' error is a few eps / cos(theta) (at most 4 eps / cos(theta) measured,
#: 1.3e-14 rad at theta = 1.5), and an angle this far from +-pi (theta from +-pi/2) is no wrap.
ROUND_TRIP_PASS = np.array([3.0, 1.5, 3.0])


def measured_states(x: np.ndarray) -> np.ndarray:
    """:func:`heli_lmi_ros.bag.messages.measured_state` of every row of x (N, n), equal to round-off.

    A row whose attitude is inside :data:`ROUND_TRIP_PASS` keeps its angles (what the round trip returns, to its
    own round-off); the others go through the array form of the closed forms of
    :func:`~heli_lmi_ros.bag.messages.euler_to_quaternion` and
    :func:`~heli_lmi_ros.bag.messages.quaternion_to_euler` (scalar there for the 500 Hz loop), which wrap them.
    """
    out = x.copy()
    out[:, _FLAP] = 0.0
    wrap = (np.abs(x[:, _EULER]) >= ROUND_TRIP_PASS).any(axis=1)
    if wrap.any():
        out[wrap] = _round_trip(x[wrap])
    return out


def _round_trip(x: np.ndarray) -> np.ndarray:
    """Return the rows of x (N, n) through the round trip: body rates and speeds kept, a = b = 0, Euler wrapped.

    scipy's Rotation does the same round trip 7x slower.
    """
    phi, theta, psi = (x[:, k] / 2 for k in _EULER)
    cr, sr, cp, sp, cy, sy = np.cos(phi), np.sin(phi), np.cos(theta), np.sin(theta), np.cos(psi), np.sin(psi)
    qx = sr * cp * cy - cr * sp * sy
    qy = cr * sp * cy + sr * cp * sy
    qz = cr * cp * sy - sr * sp * cy
    qw = cr * cp * cy + sr * sp * sy
    out = np.zeros_like(x)
    out[:, _BODY] = x[:, _BODY]
    out[:, _I["phi"]] = np.arctan2(2 * (qw * qx + qy * qz), 1 - 2 * (qx * qx + qy * qy))
    out[:, _I["theta"]] = np.arcsin(np.clip(2 * (qw * qy - qz * qx), -1.0, 1.0))
    out[:, _I["psi"]] = np.arctan2(2 * (qw * qz + qx * qy), 1 - 2 * (qy * qy + qz * qz))
    return out


@dataclass
class BatchRun:
    """Histories of a batch at the control instants.

    Attributes
    ----------
    x : ndarray, shape (N, k, n)
        True plant state.
    raw : ndarray, shape (N, k, m)
        Unclipped ``K x_a + L r``.
    u : ndarray, shape (N, k, m)
        Commands held by the plant.
    """

    x: np.ndarray
    raw: np.ndarray
    u: np.ndarray


class _BatchPlant:
    """:class:`heli_lmi_ros.runtime.plant.Plant` for N models at once (the same pieces, cuts and limits).

    ``actuator`` is one actuator model for every row, or one per row (a campaign's per-sample servos and
    delays; they share their servo channels and rate limits): row i is then Plant with its own actuator, cut
    where its own delayed commands arrive.
    """

    def __init__(
        self, A: np.ndarray, B: np.ndarray, actuator: ActuatorModel | Sequence[ActuatorModel] | None, dt: float
    ) -> None:
        N, n, m = B.shape
        rows = [actuator] * N if actuator is None or isinstance(actuator, ActuatorModel) else list(actuator)
        first = rows[0]
        self.n = n
        if first is None:
            self.A_p, self.B_p = A, B
        else:
            pairs = [act.plant(a, b) for act, a, b in zip(rows, A, B, strict=True)]
            self.A_p, self.B_p = np.stack([a for a, _ in pairs]), np.stack([b for _, b in pairs])
        self.h_ns = round(dt * NS)
        self.delay_ns = np.array([0 if act is None else round(act.delay * NS) for act in rows], dtype=np.int64)
        self.xs = np.zeros((N, self.A_p.shape[1]))
        self.u_in = np.zeros((N, m))
        self.queue: deque[tuple[np.ndarray, np.ndarray]] = deque()  # (arrival of each row, ns; commands (N, m))
        self.t_ns = 0
        self.pieces: dict[bytes, tuple[np.ndarray, np.ndarray]] = {
            np.full(N, self.h_ns).tobytes(): zoh_batch(self.A_p, self.B_p, dt)
        }
        ch = np.zeros(0, dtype=int) if first is None else first.servo_channels
        self.pos = n + 2 * np.arange(ch.size)
        self.rate_limit = np.zeros(0) if first is None else first.rate_limit[ch]
        # the servo banks: one per distinct bandwidth row (a bank does not depend on the airframe)
        omega = np.stack([np.zeros(m) if act is None else act.omega for act in rows])
        distinct, bank_of = np.unique(omega, axis=0, return_inverse=True)
        self.bank_of = bank_of.ravel()
        self.banks = [replace(first, omega=w).servo_bank()[:2] for w in distinct] if ch.size else []
        self.periods: dict[tuple[int, bytes], tuple[np.ndarray, np.ndarray]] = {}
        self.servo_maps: dict[tuple[int, int, int], np.ndarray] = {}  # (n_sub, bank, cut): a row's servo maps

    def set_command(self, u: np.ndarray) -> None:
        """Hold the commands (N, m) from now (row i's reach its servos ``delay_i`` later)."""
        self.queue.append((self.t_ns + self.delay_ns, u.copy()))

    def _take(self, t: int | np.ndarray) -> None:
        """Make each row hold the newest command that has reached its servos by ``t`` (ns, one or per row)."""
        take_arrived(self.queue, self.u_in, t)

    def _piece(self, h_ns: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """ZOH maps of row i over ``h_ns[i]`` ns, (N, n_x, n_x), (N, n_x, m); identity and zero where h is 0."""
        key = h_ns.tobytes()
        if key not in self.pieces:
            N, nx, m = self.B_p.shape
            Phi, Gamma = np.broadcast_to(np.eye(nx), (N, nx, nx)).copy(), np.zeros((N, nx, m))
            rows = h_ns > 0
            Phi[rows], Gamma[rows] = zoh_batch(self.A_p[rows], self.B_p[rows], h_ns[rows] / NS)
            self.pieces[key] = Phi, Gamma
        return self.pieces[key]

    def step(self) -> None:
        """Advance one sub-step, each row cut where its delayed commands arrive (Plant.step)."""
        end = self.t_ns + self.h_ns
        t = np.full(self.xs.shape[0], self.t_ns)
        while True:
            self._take(t)
            stop = next_arrival(self.queue, t, end)  # each row's next arrival before the sub-step's end
            Phi, Gamma = self._piece(stop - t)  # a row already at the end: I and 0, its state unchanged exactly
            self.xs = matvec(Phi, self.xs) + matvec(Gamma, np.clip(self.u_in, -1.0, 1.0))
            t = stop
            if (t >= end).all():
                break
        self.t_ns = end
        if self.pos.size:  # the servos' travel and rate limits
            self.xs[:, self.pos] = np.clip(self.xs[:, self.pos], -1.0, 1.0)
            limited = self.rate_limit > 0.0
            rate = self.pos[limited] + 1
            self.xs[:, rate] = np.clip(self.xs[:, rate], -self.rate_limit[limited], self.rate_limit[limited])

    def _period_maps(self, n_sub: int, cut: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``[Phi_T, G_old, G_new]`` (N, n_x, n_x + 2m) of a period, and the servo states' maps at its sub-step ends.

        ``cut`` (N,): where in the period (ns from its start) each row's next command reaches its servos, the
        period's length where none does.  The servo maps ``(N, n_sub, k2, k2 + 2m)`` give ``s_j`` from
        ``[s_0; u_old; u_new]``; they do not depend on the airframe, so they are computed once per distinct
        bank and cut.
        """
        key = (n_sub, cut.tobytes())
        if key not in self.periods:
            T = np.full_like(cut, n_sub * self.h_ns)
            Phi_T = self._piece(T)[0]
            Phi_b, Gamma_b = self._piece(T - cut)
            Gamma_a = self._piece(cut)[1]
            fused = np.concatenate([Phi_T, Phi_b @ Gamma_a, Gamma_b], axis=2)  # Phi_b = I, Gamma_b = 0: no arrival
            servo = np.zeros((cut.size, n_sub, 0, 0))
            if self.pos.size:
                pairs, which = np.unique(np.column_stack([self.bank_of, cut]), axis=0, return_inverse=True)
                maps = [self._servo_maps(n_sub, int(b), int(c)) for b, c in pairs]
                servo = np.stack(maps)[which.ravel()]
            self.periods[key] = (fused, servo)
        return self.periods[key]

    def _servo_maps(self, n_sub: int, bank: int, cut: int) -> np.ndarray:
        """Servo states of ``bank`` at each sub-step's end as maps of ``[s_0; u_old; u_new]``, (n_sub, k2, k2 + 2m).

        Kept per (bank, cut): a row's cut is the same in every period once its delay has passed.
        """
        key = (n_sub, bank, cut)
        if key in self.servo_maps:
            return self.servo_maps[key]
        A_s, B_s = self.banks[bank]
        k2, m = B_s.shape
        M, ends = np.eye(k2 + 2 * m)[:k2], []
        t = 0
        for j in range(1, n_sub + 1):
            end = j * self.h_ns
            for a, b, u in ((t, min(end, cut), 0), (max(t, cut), end, 1)):
                if b > a:  # a piece of this sub-step with the old (0) or the new (1) command
                    Phi_s, Gamma_s = zoh(A_s, B_s, (b - a) / NS)
                    M = Phi_s @ M
                    M[:, k2 + u * m : k2 + (u + 1) * m] += Gamma_s
            t = end
            ends.append(M.copy())
        self.servo_maps[key] = np.stack(ends)
        return self.servo_maps[key]

    def period(self, n_sub: int) -> None:
        """Advance one control period of ``n_sub`` sub-steps, as :meth:`step` ``n_sub`` times would, to round-off.

        One exact ZOH map over the period, each row's delayed command's arrival included, replaces the
        sub-steps wherever no servo travel or rate limit binds at a sub-step's end (checked on the servo
        states alone); a period in which one does, or in which a row takes two commands, is stepped sub-step
        by sub-step, so the limits act exactly as in Plant.
        """
        t, T = self.t_ns, n_sub * self.h_ns
        self._take(t)
        N = self.xs.shape[0]
        cut, u_new, count = np.full(N, T), np.zeros_like(self.u_in), np.zeros(N, dtype=int)
        for arrival, u in self.queue:  # each row's arrival inside the period
            inside = (arrival > t) & (arrival < t + T)
            count += inside
            cut = np.where(inside, arrival - t, cut)
            u_new[inside] = u[inside]
        if (count > 1).any():  # more than one command a period: only sub-steps follow them
            for _ in range(n_sub):
                self.step()
            return
        u_old, u_new = np.clip(self.u_in, -1.0, 1.0), np.clip(u_new, -1.0, 1.0)
        fused, servo = self._period_maps(n_sub, cut)
        w = np.concatenate([self.xs, u_old, u_new], axis=1)
        if self.pos.size:
            s = matvec(servo, w[:, None, self.n :])  # (N, n_sub, k2): at every sub-step's end
            k = self.pos - self.n
            limited = self.rate_limit > 0.0
            if (np.abs(s[:, :, k]) > 1.0).any() or (
                limited.any() and (np.abs(s[:, :, k[limited] + 1]) > self.rate_limit[limited]).any()
            ):
                for _ in range(n_sub):
                    self.step()
                return
        self.xs = matvec(fused, w)
        self.t_ns = t + T
        self._take(self.t_ns - 1)  # the arrivals inside the period (integer ns); one at its end waits, as in step


def simulate_batch(
    A: np.ndarray, B: np.ndarray, spec: LoopSpec, actuators: Sequence[ActuatorModel] | None = None
) -> BatchRun:
    """Simulate the closed loop of ``spec`` on N models at once.

    Parameters
    ----------
    A : ndarray, shape (N, n, n)
    B : ndarray, shape (N, n, m)
    actuators : sequence of N ActuatorModel, optional
        Each model's own actuator (None: ``spec.actuator`` for all); the controller's replica stays ``spec``'s.
    """
    N, n, m = B.shape
    plant = _BatchPlant(A, B, spec.actuator if actuators is None else actuators, spec.dt_c / spec.n_sub)
    steps = spec.r.shape[0]
    state = spec.law.start(N)
    # time-major while written (one contiguous block a period), sample-major views for the figures
    hist_x = np.empty((steps, N, n))
    hist_raw = np.empty((steps, N, m))
    hist_u = np.empty((steps, N, m))
    for k in range(steps):
        x = plant.xs[:, :n]
        xm = measured_states(x)
        xm[:, _FLAP] = x[:, _FLAP]  # the flapping measurement of the same instant
        out = spec.law.step(state, xm, spec.r[k][None])  # one reference row, shared by the N loops
        hist_x[k], hist_raw[k], hist_u[k] = x, out.raw, out.u
        plant.set_command(out.u)
        plant.period(spec.n_sub)
    return BatchRun(*(h.transpose(1, 0, 2) for h in (hist_x, hist_raw, hist_u)))


def batch_metrics(run: BatchRun, spec: LoopSpec) -> dict[str, np.ndarray]:
    """Per-sample figures of a batch.

    Returns
    -------
    dict with
        ``ise`` (N, p): ``int (e_j / c_j)^2 dt`` with ``e = r - x_t`` (rectangle rule at the control rate), s;
        ``peak_error`` (N, p): ``max |e_j| / c_j``;
        ``peak_u`` (N, m): ``max |K x_a + L r|`` (unclipped);
        ``saturated_fraction`` (N,): share of control instants with a clipped channel.
    """
    e = (spec.r[None] - run.x[:, :, spec.tracked_index]) / spec.c
    sat = np.abs(run.raw) > 1.0
    return {
        "ise": (e * e).sum(axis=1) * spec.dt_c,
        "peak_error": np.abs(e).max(axis=1),
        "peak_u": np.abs(run.raw).max(axis=1),
        "saturated_fraction": sat.any(axis=2).mean(axis=1),
    }


def closed_loop_eigenvalues(design: Design, A: np.ndarray, B: np.ndarray, K: np.ndarray) -> np.ndarray:
    """Eigenvalues of ``A_a + B2 K`` (eq. 5) of every model, shape (N, n+p)."""
    A_a, B2 = augmented(design.system, A, B)
    return np.linalg.eigvals(A_a + B2 @ K)


def max_real_eig(
    design: Design, A: np.ndarray, B: np.ndarray, K: np.ndarray, actuators: Sequence[ActuatorModel] | None = None
) -> np.ndarray:
    """Largest closed-loop real part of every model (N,), 1/s.

    The ideal loop's :func:`closed_loop_eigenvalues`; the loop that flies around each model otherwise,
    as ``ln(rho) / Ts`` of its spectral radius rho (:meth:`heli_lmi_ros.certify.flying.FlyingSpec.feedback`):
    all N at once (:func:`~heli_lmi_ros.certify.sampled.flying_spectral_radii`), or, when ``actuators`` (N) are
    given, each model with its own actuator (the replica stays the design's), one loop at a time.
    """
    spec = design.loop
    if actuators is None and spec.actuator.is_ideal and K.shape[1] == design.system.n + design.system.p:
        return closed_loop_eigenvalues(design, A, B, K).real.max(axis=1)
    n = design.model.A.shape[0]
    replica = K.shape[1] > n + design.system.p
    C_t = design.system.C_t[:, :n]
    if actuators is None:
        rho = flying_spectral_radii(A, B, spec.actuator, spec.Ts, C_t, K, replica)
    else:  # the replica's error no longer decays on its own: each whole loop
        spec = replace(spec, replica=replica)
        rho = np.array(
            [
                spectral_radius(
                    replace(spec, model=replace(design.model, A=a, B=b), plant_actuator=act).feedback(K, C_t).closed
                )
                for a, b, act in zip(A, B, actuators, strict=True)
            ]
        )
    with np.errstate(divide="ignore"):
        return np.log(rho) / spec.Ts


@dataclass(frozen=True)
class CampaignTask:
    """Everything a batch needs, shipped once to every dask worker."""

    design: Design
    uset: UncertaintySet
    spec: LoopSpec
    seed: int
    heli: NonlinearHeli | None = None  # the nominal nonlinear helicopter to fly (None: the linear models)


def _envelope(xt: np.ndarray) -> dict[str, np.ndarray]:
    """Envelope partials of tracked-state histories xt (N, k, p): min, max and sum over the rows, each (k, p)."""
    return {
        "envelope_min": xt.min(axis=0, initial=np.inf),
        "envelope_max": xt.max(axis=0, initial=-np.inf),
        "envelope_sum": xt.sum(axis=0),
    }


def _nominal_apart(out: dict[str, Any], xt: np.ndarray) -> None:
    """Move the last row of every per-sample figure of ``out`` (the nominal model's) to ``out["nominal"]``, in place.

    ``xt`` (0 or 1, k, p): the nominal's tracked states (none if its run diverged), for its envelope: its history.
    """
    nominal = {k: v[-1:] for k, v in out.items()}
    out.update({k: v[:-1] for k, v in out.items()}, nominal={**nominal, **_envelope(xt)})


def evaluate(
    task: CampaignTask,
    A: np.ndarray,
    B: np.ndarray,
    nominal: bool = False,
    actuators: Sequence[ActuatorModel] | None = None,
) -> dict[str, Any]:
    """Run the closed loop of N models (A (N, n, n), B (N, n, m)): per-sample figures, state envelope partials.

    ``nominal``: fly the nominal model too, as one more row of the batch (the rows are independent: its figures
    are those of its own N = 1 run), and return its figures (N = 1) under ``"nominal"``, out of the envelope.
    ``actuators``: each model's own actuator (None: the nominal one for all); the nominal row flies the nominal one.
    """
    N = B.shape[0]
    if nominal:
        model = task.design.model
        A, B = np.concatenate([A, model.A[None]]), np.concatenate([B, model.B[None]])
        if actuators is not None:
            actuators = [*actuators, task.design.loop.actuator]
    run = simulate_batch(A, B, task.spec, actuators)
    out = batch_metrics(run, task.spec)
    out["max_real_eig"] = max_real_eig(task.design, A, B, task.spec.law.K, actuators)
    xt = run.x[:, :, task.spec.tracked_index]
    if nominal:
        _nominal_apart(out, xt[N:])
    out.update(_envelope(xt[:N]))
    return out


def run_batch(task: CampaignTask, start: int, stop: int, nominal: bool = False) -> dict[str, Any]:
    """Evaluate samples ``start .. stop-1`` of the seeded campaign (:func:`evaluate`, :func:`evaluate_nonlinear`).

    ``nominal``: the nominal model or helicopter flies as one more row, its figures under ``"nominal"``.
    """
    actuators = None
    if task.uset.actuator.count:  # each sample's own servos and delay, drawn after its model factors
        base = task.design.loop.actuator
        actuators = [task.uset.sample_actuator(i, task.seed, base) for i in range(start, stop)]
    if task.heli is not None:
        return evaluate_nonlinear(task, [sample_heli(task, i) for i in range(start, stop)], nominal, actuators)
    AB = [task.uset.sample(i, task.seed) for i in range(start, stop)]
    return evaluate(task, np.stack([a for a, _ in AB]), np.stack([b for _, b in AB]), nominal, actuators)


def _merge(parts: Sequence[dict[str, Any]]) -> dict[str, Any]:
    out = {k: np.concatenate([q[k] for q in parts]) for k in parts[0] if not k.startswith(("envelope", "nominal"))}
    if "nominal" in parts[-1]:
        out["nominal"] = parts[-1]["nominal"]
    out["envelope_min"] = np.min([q["envelope_min"] for q in parts], axis=0)
    out["envelope_max"] = np.max([q["envelope_max"] for q in parts], axis=0)
    out["envelope_sum"] = np.sum([q["envelope_sum"] for q in parts], axis=0)
    return out


def batches(samples: int, batch: int) -> list[tuple[int, int]]:
    """``[start, stop)`` ranges covering ``range(samples)`` in order."""
    return [(i, min(i + batch, samples)) for i in range(0, samples, batch)]


def run_campaign(
    task: CampaignTask, samples: int, batch: int, scheduler: str | None = None, nominal: bool = False
) -> dict[str, Any]:
    """All batches, in process or on the dask.distributed scheduler at ``scheduler``; merged per-sample arrays.

    ``nominal``: the last batch flies the nominal model (or helicopter) as one more row, and the result carries
    its figures under ``"nominal"`` (those of :func:`evaluate` or :func:`evaluate_nonlinear` on it alone): no
    separate run of one row, which would cost a batch's per-period overhead.

    Raises
    ------
    ConfigError
        ``scheduler`` given but dask.distributed is not installed or not reachable.
    """
    ranges = batches(samples, batch)
    with_nominal = [nominal and i == len(ranges) - 1 for i in range(len(ranges))]
    if scheduler is None:
        return _merge([run_batch(task, a, b, w) for (a, b), w in zip(ranges, with_nominal, strict=True)])
    try:
        from distributed import Client
    except ImportError:
        raise ConfigError("'--scheduler' needs dask.distributed: pip install 'heli_lmi_ros[distributed]'") from None
    try:
        client = Client(scheduler, timeout=10)
    except OSError as exc:
        raise ConfigError(f"'--scheduler' {scheduler}: cannot connect ({exc})") from None
    with client:
        shared = client.scatter(task, broadcast=True)
        futures = client.map(
            run_batch, [shared] * len(ranges), [a for a, _ in ranges], [b for _, b in ranges], with_nominal
        )
        return _merge(client.gather(futures))


def _quantiles(v: np.ndarray) -> dict[str, float]:
    with np.errstate(invalid="ignore"):  # between two inf (runs that diverged) the interpolation is inf - inf
        q = np.quantile(v, [0.0, 0.5, 0.95, 1.0])
    q = np.where(np.isnan(q) & ~np.isnan(v).any(), np.inf, q)
    return {"min": float(q[0]), "median": float(q[1]), "p95": float(q[2]), "max": float(q[3])}


def summarise(result: Mapping[str, Any], design: Design, nominal: Mapping[str, Any]) -> dict[str, Any]:
    """Distribution of each figure (min / median / 95th percentile / max per channel) and the counts."""
    s = design.system
    per = {"ise": s.tracked, "peak_error": s.tracked, "peak_u": s.input_names}
    out: dict[str, Any] = {"samples": int(result["saturated_fraction"].size)}
    for key, names in per.items():
        out[key] = {
            nm: {**_quantiles(result[key][:, j]), "nominal": float(nominal[key][0, j])} for j, nm in enumerate(names)
        }
    nonlinear = "diverged" in result  # a nonlinear campaign: diverged runs instead of the linear loop's spectra
    for key in ("saturated_fraction",) if nonlinear else ("saturated_fraction", "max_real_eig"):
        out[key] = {**_quantiles(result[key]), "nominal": float(nominal[key][0])}
    out["unstable"] = int(result["diverged"].sum() if nonlinear else (result["max_real_eig"] >= 0.0).sum())
    out["saturated"] = int((result["saturated_fraction"] > 0.0).sum())
    if nonlinear:
        out["stable_fraction"] = 1.0 - out["unstable"] / out["samples"]
    return out


def prepare(
    params: Mapping[str, Any],
    design: Design,
    K: np.ndarray,
    L: np.ndarray,
    seed: int,
    lags: tuple[int, ...] = (0,),
    plant: str = "linear",
) -> CampaignTask:
    """Build a campaign's task: the uncertainty set and scenario of ``params`` around the nominal ``design``.

    ``plant``: ``linear`` flies the set's models, ``nonlinear`` the nonlinear helicopter of the model file with its
    physical parameters scaled by the same draws (:func:`sample_heli`).

    Raises
    ------
    ConfigError
        No scenario; a nonlinear campaign on a set of several model files or with ``trim_feedforward``.
    """
    scenario = scenario_from(params, design.system.p)
    if scenario is None:
        raise ConfigError("'scenario' must be 'paper' or a scenario file for a campaign, got ''")
    spec = loop_spec(params, design, K, L, scenario, lags)
    uset = from_params(params, design.model)
    if plant == "linear":
        return CampaignTask(design, uset, spec, seed)
    if len(uset.nominals) > 1:
        raise ConfigError(
            "campaign --plant nonlinear: the uncertainty set mixes model files, which has no physical parameters; "
            "drop 'uncertainty_model_files'"
        )
    if params["trim_feedforward"]:  # the batched law flies without the trim map
        raise ConfigError("campaign --plant nonlinear: 'trim_feedforward' is not in campaigns; set it false")
    return CampaignTask(design, uset, spec, seed, hover(params)[0])


# -- the nonlinear helicopter -------------------------------------------------------------------------------------
#: The physical parameter (the model file's ``physical:`` section) that sets each linear parameter, and the power of
#: its group's factor s that it takes: a nonlinear campaign scales it by ``s ** power``. Exact (the linearisation's
#: derivative moves by s) for the inertias (every moment derivative of the axis, and Ncol, Nped with Izz), tau_f,
#: the cyclic gearing and the collective / pedal ranges; the fuselage areas move only their part of Xu, Yv, Zw
#: (the rotor's H-force and inflow make the rest: ``test_nonlinear_campaign`` prints the fractions).
PHYSICAL_OF: dict[str, tuple[str, int]] = {
    "tau_f": ("tau_e_analog", -1),
    **dict.fromkeys(("Alon", "Alat", "Blon", "Blat"), ("K_cyc", 1)),
    "Zcol": ("delta_col_max", 1),
    "Ncol": ("delta_col_max", 1),
    "Nped": ("delta_ped_max", 1),
    **dict.fromkeys(("Lu", "Lv", "Lb", "Lw"), ("Ixx", -1)),
    **dict.fromkeys(("Mu", "Mv", "Ma", "Mw"), ("Iyy", -1)),
    **dict.fromkeys(("Nv", "Np", "Nw", "Nr"), ("Izz", -1)),
    "Xu": ("S_x", 1),
    "Yv": ("S_y", 1),
    "Zw": ("S_z", 1),
}
#: A run has diverged once its body speed exceeds this (m/s; twice the model's range, mu = 0.15 at 19.4 m/s), it
#: turns upside down, or its state is not finite; it is then counted, and flown no further.
DIVERGED_SPEED = 40.0


def physical_scales(uset: UncertaintySet, factors: np.ndarray) -> dict[str, float]:
    """Return the factor of each physical parameter at group factors ``factors`` (k,) (:data:`PHYSICAL_OF`).

    A parameter set by several keys of one group takes that group's factor once; by several groups, their product.
    """
    scales: dict[str, float] = {}
    for group, s in zip(uset.groups, factors, strict=True):
        for name, power in {PHYSICAL_OF[k] for k in group.keys if k in PHYSICAL_OF}:
            scales[name] = scales.get(name, 1.0) * float(s) ** power
    return scales


def unvaried_keys(uset: UncertaintySet) -> list[str]:
    """Return the uncertain linear parameters that no physical parameter of :data:`PHYSICAL_OF` varies."""
    return [k for g in uset.groups for k in g.keys if k not in PHYSICAL_OF]


def sample_heli(task: CampaignTask, index: int) -> NonlinearHeli:
    """Return sample ``index`` of a nonlinear campaign: the nominal helicopter at the sample's group factors.

    The factors are the linear campaign's sample ``index`` (the same seeded draw), mapped by :func:`physical_scales`.
    """
    _, factors = task.uset.sample_factors(sample_rng(task.seed, index))
    phys = dict(task.heli.phys)
    for name, scale in physical_scales(task.uset, factors).items():
        phys[name] = phys[name] * scale
    return replace(task.heli, phys=phys)


def simulate_nonlinear_batch(
    heli: NonlinearHeli, points: Sequence[Trim], spec: LoopSpec, actuators: Sequence[ActuatorModel] | None = None
) -> tuple[BatchRun, np.ndarray]:
    """Fly the closed loop of ``spec`` on N nonlinear helicopters at once, each from its own trim.

    :func:`heli_lmi_ros.sim.embedded.run_closed_loop` with ``plant_model: nonlinear`` for each (the controller
    sees the deviation from the helicopter's trim, flapping included), stepped together
    (:class:`~heli_lmi_ros.sim.nonlinear_plant.BatchNonlinearPlant`, the law for all N).

    Parameters
    ----------
    heli : NonlinearHeli
        Of :func:`~heli_lmi_ros.sim.nonlinear_plant.batch_heli` over the N helicopters.
    points : sequence of Trim
        Their hover trims, N.
    actuators : sequence of N ActuatorModel, optional
        Each helicopter's own servos and delay (None: ``spec.actuator`` for all); the controller's replica stays
        ``spec``'s.

    Returns
    -------
    run : BatchRun
        ``x`` the deviations from the trims; a diverged run's rows from its divergence on are its trim's (0).
    diverged : ndarray of bool, shape (N,)
        Runs that diverged (:data:`DIVERGED_SPEED`).
    """
    N = len(points)
    plant = BatchNonlinearPlant(heli, points, spec.dt_c / spec.n_sub, spec.actuator if actuators is None else actuators)
    rest, n = plant.state.copy(), len(STATE_NAMES)
    state = spec.law.start(N)
    steps, m = spec.r.shape[0], spec.law.K.shape[0]
    hist_x, hist_raw, hist_u = np.empty((steps, N, n)), np.empty((steps, N, m)), np.empty((steps, N, m))
    diverged = np.zeros(N, dtype=bool)
    with np.errstate(all="ignore"):  # a diverging run overflows on its own rows only
        for k in range(steps):
            s = plant.state
            q1, q2 = s[:, 7], s[:, 8]
            bad = ~np.isfinite(s).all(axis=1) | (np.linalg.norm(s[:, 3:6], axis=1) > DIVERGED_SPEED)
            bad |= 1.0 - 2.0 * (q1 * q1 + q2 * q2) < 0.0  # upside down
            if bad.any():  # counted, then parked at its trim so that its numbers stay finite
                diverged |= bad
                plant.state = np.where(diverged[:, None], rest, s)
                plant.servo[diverged] = 0.0
            x = plant.x
            out = spec.law.step(state, x, spec.r[k][None])
            hist_x[k], hist_raw[k], hist_u[k] = x, out.raw, out.u
            plant.set_command(np.where(diverged[:, None], 0.0, out.u))
            for _ in range(spec.n_sub):
                plant.advance()
    return BatchRun(*(h.transpose(1, 0, 2) for h in (hist_x, hist_raw, hist_u))), diverged


def evaluate_nonlinear(
    task: CampaignTask,
    helis: Sequence[NonlinearHeli],
    nominal: bool = False,
    actuators: Sequence[ActuatorModel] | None = None,
) -> dict[str, Any]:
    """Fly N nonlinear helicopters: per-sample figures (:func:`batch_metrics`), ``diverged``, state envelope partials.

    A helicopter without a hover trim, or whose run diverged, is counted in ``diverged``; its tracking figures are
    inf and it is left out of the envelope.  ``nominal``: fly the nominal helicopter too, as one more row, its
    figures (N = 1) under ``"nominal"``, out of the envelope (:func:`evaluate`).  ``actuators``: each helicopter's
    own actuator (None: the nominal one for all); the nominal row flies the nominal one.
    """
    if nominal:
        helis = [*helis, task.heli]
        if actuators is not None:
            actuators = [*actuators, task.design.loop.actuator]
    points: list[Trim | None] = []
    for h in helis:
        try:
            points.append(trim(h, 0.0))
        except ConfigError:
            points.append(None)
    ok = np.array([p is not None for p in points])
    N, spec = len(helis), task.spec
    p, m = spec.r.shape[1], spec.law.K.shape[0]
    out = {
        "ise": np.full((N, p), np.inf),
        "peak_error": np.full((N, p), np.inf),
        "peak_u": np.full((N, m), np.inf),
        "saturated_fraction": np.ones(N),
        "diverged": ~ok,
    }
    xt = xt_nominal = np.zeros((0, spec.r.shape[0], p))
    if ok.any():
        run, diverged = simulate_nonlinear_batch(
            batch_heli([h for h, good in zip(helis, ok, strict=True) if good]),
            [q for q in points if q is not None],
            spec,
            None if actuators is None else [a for a, good in zip(actuators, ok, strict=True) if good],
        )
        for key, value in batch_metrics(run, spec).items():
            out[key][ok] = value
        rows = np.flatnonzero(ok)[diverged]
        for key in ("ise", "peak_error", "peak_u"):
            out[key][rows] = np.inf
        out["saturated_fraction"][rows] = 1.0
        out["diverged"][rows] = True
        sample = np.flatnonzero(ok) < N - nominal  # the nominal row is no sample
        xt, xt_nominal = (run.x[~diverged & mask][:, :, spec.tracked_index] for mask in (sample, ~sample))
    if nominal:
        _nominal_apart(out, xt_nominal)
    out.update(_envelope(xt))
    return out
