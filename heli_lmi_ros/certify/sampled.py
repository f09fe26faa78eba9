"""The sampled-data loop that flies: exact discretisation with servos and a fractional delay, its certificates.

A controller running at ``Ts = 1 / control_rate`` holds its command (zero-order hold); the command reaches
the servos ``tau = d Ts + tau'`` later (``0 <= tau' < Ts``).  Over one period the servo input is
``u_{k-d-1}`` for the first ``tau'`` and ``u_{k-d}`` after it, so (Astrom & Wittenmark, Computer-Controlled
Systems, 3rd ed., sec. 2.3)

    x_{k+1} = Phi x_k + Gamma0 u_{k-d} + Gamma1 u_{k-d-1},
    Gamma0 = int_0^{Ts-tau'} e^{A s} ds B,   Gamma1 = e^{A (Ts-tau')} int_0^{tau'} e^{A s} ds B,

exact for the airframe in series with the servos (:meth:`actuators.ActuatorModel.plant`).  The past
commands ``u_{k-1} ... u_{k-nb}`` are states of the sampled plant.

The controller of the loop that flies (:class:`heli_lmi_ros.runtime.controller.Controller`) runs a replica of the
servo and delay states, driven by its own commands, so the design state ``[x; s; b; xi]`` is known to it
exactly when the model is right.  :func:`flying_loop` closes the true sampled plant with that controller and
leaves the loop open at the actuator input (the signal entering the delay line): the margins are taken
there, and the certificates below on its closure, from K and L alone.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np
from scipy.linalg import cholesky, expm, solve_discrete_lyapunov, solve_triangular
from scipy.optimize import minimize_scalar

from heli_lmi_ros.certify.continuous import ClosedLoop, _interval_growth, closed_loop, frequency_response, hinf_norm
from heli_lmi_ros.core.augmentation import TrackingSystem, augment
from heli_lmi_ros.core.linalg import inverse_sqrt, zoh
from heli_lmi_ros.core.reference import state_space
from heli_lmi_ros.model.actuators import ActuatorModel
from heli_lmi_ros.model.hover import HeliModel


@dataclass(frozen=True)
class SampledPlant:
    """``x_{k+1} = Phi x_k + Gamma0 u_{k-d} + Gamma1 u_{k-d-1}`` of a continuous plant with input delay.

    Attributes
    ----------
    Phi : ndarray, shape (N, N)
    Gamma0, Gamma1 : ndarray, shape (N, m)
    d : int
        Whole periods of delay.
    frac : float
        tau' in [0, Ts), s.
    Ts : float
        Sampling period, s.
    """

    Phi: np.ndarray
    Gamma0: np.ndarray
    Gamma1: np.ndarray
    d: int
    frac: float
    Ts: float

    @property
    def nb(self) -> int:
        """Past commands the plant's next state depends on."""
        return self.d + (1 if self.frac > 0.0 else 0)


def _integrals(A: np.ndarray, B: np.ndarray, h: float) -> tuple[np.ndarray, np.ndarray]:
    """``(e^{A h}, int_0^h e^{A s} ds B)`` by one exponential of the block matrix (Van Loan); A, B may be stacks."""
    N, m = B.shape[-2:]
    M = np.zeros((*B.shape[:-2], N + m, N + m))
    M[..., :N, :N], M[..., :N, N:] = A * h, B * h
    E = expm(M)
    return E[..., :N, :N], E[..., :N, N:]


def discretise(A: np.ndarray, B: np.ndarray, Ts: float, delay: float) -> SampledPlant:
    """Exact ZOH discretisation of ``x' = A x + B u(t - delay)`` at period Ts (module docstring).

    A (..., N, N) and B (..., N, m) may be stacks of plants (scipy's expm of a stack is that of each); the
    matrices of the result then carry the same leading axes.
    """
    d = math.floor(delay / Ts + 1e-9)
    frac = delay - d * Ts
    if frac <= 1e-9 * Ts:
        frac = 0.0
    Phi, Gamma = _integrals(A, B, Ts)
    if frac == 0.0:  # the same exponentials: once (the integral over no time is zero)
        E0, Gamma0, G = Phi, Gamma, np.zeros_like(B)
    else:
        E0, Gamma0 = _integrals(A, B, Ts - frac)
        _, G = _integrals(A, B, frac)
    return SampledPlant(Phi=Phi, Gamma0=Gamma0, Gamma1=E0 @ G, d=d, frac=frac, Ts=Ts)


def with_buffer(sp: SampledPlant) -> tuple[np.ndarray, np.ndarray]:
    """Append the past commands to the sampled plant as states: ``w = [x; u_{k-1}; ...; u_{k-nb}]``.

    Returns
    -------
    A_w : ndarray, shape (..., N + m nb, N + m nb)
    B_w : ndarray, shape (..., N + m nb, m)
        Input u_k; the leading axes are those of a stack of plants (:func:`discretise`).
    """
    *stack, N, m = sp.Gamma0.shape
    nb = sp.nb
    A_w = np.zeros((*stack, N + m * nb, N + m * nb))
    B_w = np.zeros((*stack, N + m * nb, m))
    A_w[..., :N, :N] = sp.Phi

    def slot(j: int) -> slice:  # u_{k-j}
        return slice(N + m * (j - 1), N + m * j)

    if sp.d == 0:
        B_w[..., :N, :] = sp.Gamma0
    else:
        A_w[..., :N, slot(sp.d)] = sp.Gamma0
    if sp.frac > 0.0:
        A_w[..., :N, slot(sp.d + 1)] = sp.Gamma1
    if nb:
        B_w[..., slot(1), :] = np.eye(m)
        for j in range(2, nb + 1):
            A_w[..., slot(j), slot(j - 1)] = np.eye(m)
    return A_w, B_w


@dataclass(frozen=True)
class _Plant:
    """Duck-typed model for :func:`tracking.augment`: A, B and the state and input names."""

    A: np.ndarray
    B: np.ndarray
    state_names: tuple[str, ...]
    input_names: tuple[str, ...]


#: Sampled plants already computed (the margin and delay searches rebuild the same loops), at most this many.
_CACHE: dict[tuple[bytes, bytes, str, float], tuple[SampledPlant, np.ndarray, np.ndarray]] = {}
CACHE_SIZE = 64


def sampled_plant(model: HeliModel, actuator: ActuatorModel, Ts: float) -> tuple[SampledPlant, np.ndarray, np.ndarray]:
    """Sample the airframe with its servos and delay: (SampledPlant, A_w, B_w) of :func:`with_buffer`.

    The arrays are read-only: they are shared by every caller asking for the same model, actuators and period.
    """
    key = (model.A.tobytes(), model.B.tobytes(), actuator.digest(), float(Ts))
    if key not in _CACHE:
        A_p, B_p = actuator.plant(model.A, model.B)
        sp = discretise(A_p, B_p, Ts, actuator.delay)
        A_w, B_w = with_buffer(sp)
        for a in (A_w, B_w):
            a.setflags(write=False)
        if len(_CACHE) >= CACHE_SIZE:
            _CACHE.pop(next(iter(_CACHE)))
        _CACHE[key] = (sp, A_w, B_w)
    return _CACHE[key]


def actuator_state_names(actuator: ActuatorModel, input_names: tuple[str, ...], nb: int) -> tuple[str, ...]:
    """Names of the servo states and of the past commands ``cmd_<input>_k-<j>``, in state order."""
    past = (f"cmd_{u}_k-{j}" for j in range(1, nb + 1) for u in input_names)
    return (*actuator.servo_state_names(input_names), *past)


def design_system(
    model: HeliModel,
    actuator: ActuatorModel,
    Ts: float,
    tracked: tuple[str, ...],
    error_weight: np.ndarray,
    integral_weight: np.ndarray,
    control_weight: np.ndarray,
) -> TrackingSystem:
    """Build the sampled design model of eq. 2-3: state ``[x; s; b; xi]``, ``xi_{k+1} = xi_k + Ts (r_k - x_t,k)``.

    The integrator is the controller's own (forward Euler at its period), so the design state is
    exactly what the controller holds.  The controlled output z is that of :func:`tracking.augment`.
    """
    sp, A_w, B_w = sampled_plant(model, actuator, Ts)
    names = (*model.state_names, *actuator_state_names(actuator, model.input_names, sp.nb))
    base = augment(_Plant(A_w, B_w, names, model.input_names), tracked, error_weight, integral_weight, control_weight)
    Nw, p = A_w.shape[0], base.p
    A_a = np.block([[A_w, np.zeros((Nw, p))], [-Ts * base.C_t, np.eye(p)]])
    B1 = np.vstack([np.zeros((Nw, p)), Ts * np.eye(p)])
    return replace(base, A_a=A_a, B1=B1, Ts=Ts)


@dataclass(frozen=True)
class FlyingLoop:
    """The true sampled plant and the controller, open at the actuator input v (the delay line's input).

    State ``w = [x; s; b (true plant); eta (the controller's replica of s, b); xi]``; with v = y it is the
    loop that flies, ``w_{k+1} = (A + B C) w_k + (Br + B L) r_k``, command ``y_k = C w_k + L r_k``.

    Attributes
    ----------
    A : ndarray, shape (N, N)
    B : ndarray, shape (N, m)
    C : ndarray, shape (m, N)
    Br : ndarray, shape (N, p)
    L : ndarray, shape (m, p)
        The feedforward of the current reference, ``L_0`` (the older taps act through the history states).
    Ts : float
    n_true : int
        Size of the true plant's part ``[x; s; b]``.
    servo : tuple of (channel, position index, rate index, wn, zeta)
        The true servos, for the inter-sample servo output.
    seg : tuple of (int or None, int or None)
        State index of the servo input on the first (``tau'``) and second part of each period, per channel
        offset: ``base + i``; None for the second means ``y_k`` itself (no whole period of delay).
    frac : float
        tau', s.
    x_index : ndarray
        Indices of the airframe states x in w.
    """

    A: np.ndarray
    B: np.ndarray
    C: np.ndarray
    Br: np.ndarray
    L: np.ndarray
    Ts: float
    n_true: int
    servo: tuple[tuple[int, int, int, float, float], ...]
    seg: tuple[int | None, int | None]
    frac: float
    x_index: np.ndarray

    @property
    def closed(self) -> np.ndarray:
        """``A + B C``: the loop that flies."""
        return self.A + self.B @ self.C


def flying_loop(
    model: HeliModel,
    plant_actuator: ActuatorModel,
    design_actuator: ActuatorModel | None,
    Ts: float,
    C_t: np.ndarray,
    K: np.ndarray,
    L: np.ndarray,
    lags: tuple[int, ...] = (0,),
) -> FlyingLoop:
    """Close the true sampled plant with the controller ``y = K [x; eta; xi] + sum_j L_j r_{k-lags[j]}``.

    The reference history ``r_{k-1} ... r_{k-max(lags)}`` is then part of the state (the controller's own).

    Parameters
    ----------
    model : HeliModel
        The true airframe (n states).
    plant_actuator : ActuatorModel
        The true servos and total delay.
    design_actuator : ActuatorModel or None
        The controller's replica (the design's); None: a gain K on ``[x; xi]`` only (a design of the ideal loop).
    C_t : ndarray, shape (p, n)
        Tracked airframe states.
    K : ndarray, shape (m, n + n_eta + p)
    L : ndarray, shape (m, p len(lags))
        ``[L_0 L_1 ...]``, one block per lag (samples, ``lags[0] == 0``).
    """
    n, m, p = model.A.shape[0], model.B.shape[1], C_t.shape[0]
    sp, A_w, B_w = sampled_plant(model, plant_actuator, Ts)
    if design_actuator is None:
        A_e, B_e = np.zeros((0, 0)), np.zeros((0, m))
    else:
        _, A_wd, B_wd = sampled_plant(model, design_actuator, Ts)
        A_e, B_e = A_wd[n:, n:], B_wd[n:]  # servo and delay rows: independent of x (block triangular)
    Nw, Ne = A_w.shape[0], A_e.shape[0]
    if K.shape != (m, n + Ne + p):
        raise ValueError(f"K must have shape ({m}, {n + Ne + p}) for this actuator model, got {K.shape}")
    if L.shape != (m, p * len(lags)) or lags[0] != 0:
        raise ValueError(f"L must have shape ({m}, {p * len(lags)}) for lags {lags} starting at 0, got {L.shape}")
    Kx, Ke, Kxi = K[:, :n], K[:, n : n + Ne], K[:, n + Ne :]
    nh = max(lags)
    N = Nw + Ne + p + p * nh
    ix, ie, ixi = slice(0, n), slice(Nw, Nw + Ne), slice(Nw + Ne, Nw + Ne + p)
    h0 = Nw + Ne + p  # r_{k-1} .. r_{k-nh}: the controller's reference history

    def hist(lag: int) -> slice:
        return slice(h0 + p * (lag - 1), h0 + p * lag)

    C = np.zeros((m, N))
    C[:, ix], C[:, ie], C[:, ixi] = Kx, Ke, Kxi
    for j, lag in enumerate(lags[1:], start=1):
        C[:, hist(lag)] += L[:, j * p : (j + 1) * p]
    L0 = L[:, :p]
    A = np.zeros((N, N))
    A[:Nw, :Nw] = A_w
    A[ie] = B_e @ C  # the replica is driven by the controller's own command
    A[ie, ie] += A_e
    A[ixi, ix] = -Ts * C_t
    A[ixi, ixi] = np.eye(p)
    for lag in range(2, nh + 1):
        A[hist(lag), hist(lag - 1)] = np.eye(p)
    B = np.zeros((N, m))
    B[:Nw] = B_w
    Br = np.zeros((N, p))
    Br[ie] = B_e @ L0
    Br[ixi] = Ts * np.eye(p)
    if nh:
        Br[hist(1)] = np.eye(p)
    k2 = plant_actuator.servo_channels.size
    servo = tuple(
        (int(i), n + 2 * j, n + 2 * j + 1, float(plant_actuator.omega[i]), float(plant_actuator.damping[i]))
        for j, i in enumerate(plant_actuator.servo_channels)
    )
    base = n + 2 * k2  # first buffer slot (u_{k-1})
    seg2 = base + m * (sp.d - 1) if sp.d >= 1 else None
    seg1 = base + m * sp.d if sp.frac > 0.0 else None
    return FlyingLoop(A, B, C, Br, L0, Ts, Nw, servo, (seg1, seg2), sp.frac, np.arange(n))


def spectral_radius(M: np.ndarray) -> float:
    """Largest ``|eig|``."""
    return float(np.abs(np.linalg.eigvals(M)).max()) if M.size else 0.0


def flying_spectral_radii(
    A: np.ndarray, B: np.ndarray, actuator: ActuatorModel, Ts: float, C_t: np.ndarray, K: np.ndarray, replica: bool
) -> np.ndarray:
    """Spectral radius of the loop that flies, closed by K alone, around each of N airframes, shape (N,).

    That of :func:`flying_loop` ``(model, actuator, actuator if replica else None, Ts, C_t, K, 0)`` for each
    airframe, with every airframe discretised in one batch (:func:`discretise` of the stack).  With the replica,
    the error ``e = eta - [s; b]`` between the replica and the true servo and delay states, both driven by the
    command sent, obeys ``e_{k+1} = A_e e_k`` on its own: in the coordinates ``[x; s; b; e; xi]`` the loop is
    block triangular, and its eigenvalues are those of ``A_e`` (the servo and delay rows of the sampled plant,
    the same for every airframe) with those of the loop on ``[x; s; b; xi]`` in which K reads the true servo
    and delay states: the sampled design model's ``A_a + B_2 K`` (:func:`design_system`).  The eigenvalue
    problems are then of size ``n_w + p`` instead of ``n_w + n_eta + p``, a quarter of the cost.

    Parameters
    ----------
    A : ndarray, shape (N, n, n)
    B : ndarray, shape (N, n, m)
        The airframes.
    actuator : ActuatorModel
        The true servos and total delay, which the replica (if any) copies.
    C_t : ndarray, shape (p, n)
        Tracked airframe states.
    K : ndarray, shape (m, n + n_eta + p)
        n_eta the size of the servo and delay states with the replica, 0 without (a gain on ``[x; xi]``).
    replica : bool
        The controller holds the replica of the servo and delay states.
    """
    N, n, m = B.shape
    A_w, B_w = with_buffer(discretise(*actuator.plant(A, B), Ts, actuator.delay))
    Nw, p = A_w.shape[1], C_t.shape[0]
    Ne = Nw - n if replica else 0
    if K.shape != (m, n + Ne + p):
        raise ValueError(f"K must have shape ({m}, {n + Ne + p}) for this actuator model, got {K.shape}")
    K_w = np.zeros((m, Nw))  # K on the true [x; s; b]: the replica's columns read the true states
    K_w[:, : n + Ne] = K[:, : n + Ne]
    M = np.zeros((N, Nw + p, Nw + p))
    M[:, :Nw, :Nw] = A_w + B_w @ K_w
    M[:, :Nw, Nw:] = B_w @ K[:, n + Ne :]
    M[:, Nw:, :n] = -Ts * C_t
    M[:, Nw:, Nw:] = np.eye(p)
    rho = np.abs(np.linalg.eigvals(M)).max(axis=1)
    return np.maximum(rho, spectral_radius(A_w[0, n:, n:])) if replica else rho


@dataclass(frozen=True)
class SampledStepSet:
    """Worst cases over the step targets ``c^T R c <= 1`` on the loop that flies, from trim.

    Attributes
    ----------
    command : ndarray, shape (m,)
        Exact ``max_k |u_i,k|`` (the command is held between samples), with the tail bound.
    servo : ndarray, shape (m,)
        Rigorous bound of the servo output ``|y_i(t)|`` for all t, between samples included (the command
        bound on a channel without a servo).
    servo_rate : ndarray, shape (m,)
        Rigorous bound of ``|y_i'(t)|`` (0 on a channel without a servo), 1/s.
    t_peak : ndarray, shape (m,)
        Time of the largest command, s.
    horizon : float
        Simulated horizon, s.
    ise : ndarray, shape (p,)
        ``sum_k Ts e_j,k^2 / c_j^2`` of a step on channel j alone (the integral of e^2 / c^2), s: summed to
        the horizon, plus a Lyapunov bound of the rest (an upper bound).
    peak_error : ndarray, shape (p,)
        ``max_k |e_j,k| / c_j`` of that step.
    """

    command: np.ndarray
    servo: np.ndarray
    servo_rate: np.ndarray
    t_peak: np.ndarray
    horizon: float
    ise: np.ndarray
    peak_error: np.ndarray

    @property
    def bound(self) -> np.ndarray:
        """``max(command, servo)`` per channel: the authority the loop uses."""
        return np.maximum(self.command, self.servo)


#: Sub-intervals per control period for the servo output between samples.
SUB_STEPS = 16


def _servo_maps(loop: FlyingLoop, Cy: np.ndarray, NW: int) -> list[tuple[int, np.ndarray, np.ndarray, float]]:
    """Per true servo: (channel, maps (pts, 3, NW) of ``w_s = [y, y', u_in]`` at the sub-grid points, F_s, spacing).

    The servo with its held input is ``w_s' = F_s w_s``, ``F_s = [[0, 1, 0], [-wn^2, -2 zeta wn, wn^2], [0, 0, 0]]``;
    at ``tau'`` the held input switches from ``u_{k-d-1}`` to ``u_{k-d}`` (y and y' are continuous there).  The
    points cover [0, Ts); the spacing returned is the largest sub-interval.
    """
    Ts, (seg1, seg2) = loop.Ts, loop.seg
    segments = [loop.frac, Ts - loop.frac] if seg1 is not None else [Ts]
    out = []
    for i, ip, ir, wn, z in loop.servo:
        F = np.array([[0.0, 1.0, 0.0], [-wn * wn, -2.0 * z * wn, wn * wn], [0.0, 0.0, 0.0]])
        u2 = Cy[i] if seg2 is None else np.eye(NW)[seg2 + i]
        M = np.zeros((3, NW))
        M[0, ip] = M[1, ir] = 1.0
        if seg1 is None:
            M[2] = u2
        else:
            M[2, seg1 + i] = 1.0
        maps, spacing = [], 0.0
        for s, length in enumerate(segments):
            if s == 1:  # the newer command takes over at tau'
                M = M.copy()
                M[2] = u2
            n_sub = max(1, math.ceil(length * SUB_STEPS / Ts))
            h = length / n_sub
            spacing = max(spacing, h)
            E = expm(F * h)
            for _ in range(n_sub):
                maps.append(M)
                M = E @ M
        out.append((i, np.stack(maps), F, spacing))
    return out


def step_set(
    loop: FlyingLoop, R: np.ndarray, omega: np.ndarray, C_t: np.ndarray, max_horizon: float = 600.0
) -> SampledStepSet:
    """Worst command, servo output and servo rate over the step set on the loop that flies (SampledStepSet).

    The command ``u_k = H_k c`` is linear in the step target, so its worst case is ``||h_i,k R^-1/2||``
    exactly.  Between samples the servo output on each sub-interval of length delta is within
    ``delta^2 / 8 sup|y''|`` of the chord between its ends, and ``sup|y''|`` is bounded by a matrix-exponential
    growth bound (:func:`certify._interval_growth`).  Past the horizon a discrete Lyapunov tail bound
    holds for every later sample; the horizon grows in 1 s blocks until the tail is below the peaks.
    """
    Ts = loop.Ts
    A_r, B_r, C_r = state_space(omega)
    Phi_r, Gam_r = zoh(A_r, B_r, Ts)
    F = loop.closed
    N, p, m = F.shape[0], omega.size, loop.C.shape[0]
    FF = np.block([[F, (loop.Br + loop.B @ loop.L) @ C_r], [np.zeros((2 * p, N)), Phi_r]])
    GG = np.vstack([np.zeros((N, p)), Gam_r])
    NW = FF.shape[0]
    Cy = np.hstack([loop.C, loop.L @ C_r])  # u_k = Cy W_k
    Ce = np.hstack([-C_t @ np.eye(N)[loop.x_index], C_r])  # e_k = r_k - x_t,k
    Rm12 = inverse_sqrt(R)
    servos = _servo_maps(loop, Cy, NW)
    Z_inf = np.linalg.solve(np.eye(NW) - FF, GG)
    PL = cholesky(solve_discrete_lyapunov(FF.T, np.eye(NW)), lower=True)  # FF^T P FF - P = -I, P = PL PL^T

    def tail_gain(rows: np.ndarray) -> np.ndarray:  # ||h P^-1/2|| per row
        return np.linalg.norm(solve_triangular(PL, rows.T, lower=True), axis=0)

    block = max(1, round(1.0 / Ts))
    Zs = np.empty((block, NW, p))  # W at samples k .. k+block-1 (stepped: NW p per sample, not NW^2 powers)
    cmd = np.zeros(m)
    t_peak = np.zeros(m)
    sv = {i: np.zeros(2) for i, *_ in servos}  # peak |y|, |y'| on the sub-grid
    curv = {i: np.zeros(2) for i, *_ in servos}  # sup |y''|, |y'''|
    growth = {}
    for i, _maps, Fs, delta in servos:
        rows2 = np.stack([(Fs @ Fs)[0], (Fs @ Fs @ Fs)[0]])  # y'' and y''' = (y')'' rows of w_s
        growth[i] = (rows2, _interval_growth(rows2, Fs, delta))
    ise = np.zeros(p)
    peak_e = np.zeros(p)
    Z = np.zeros((NW, p))
    k = 0
    while True:
        Zs[0] = Z
        for j in range(1, block):
            Zs[j] = FF @ Zs[j - 1] + GG
        H = Cy @ Zs @ Rm12
        val = np.linalg.norm(H, axis=2)
        jmax = np.argmax(val, axis=0)
        better = val[jmax, np.arange(m)] > cmd
        cmd[better] = val[jmax[better], better]
        t_peak[better] = (k + jmax[better]) * Ts
        E = Ce @ Zs  # (block, p, p): error on channel a for a unit step on b
        diag = np.einsum("bjj->bj", E)
        ise += Ts * (diag**2).sum(axis=0)
        peak_e = np.maximum(peak_e, np.abs(diag).max(axis=0))
        for i, maps, _Fs, _delta in servos:
            Ws = (maps.reshape(-1, NW) @ Zs @ Rm12).reshape(block, *maps.shape[:2], p)  # (block, pts, 3, p)
            sv[i] = np.maximum(sv[i], np.linalg.norm(Ws[:, :, :2, :], axis=3).max(axis=(0, 1)))
            rows2, gsup = growth[i]
            second = np.linalg.norm((rows2 @ Ws), axis=3)  # |y''|, |y'''| at the points
            size = np.sqrt((Ws**2).sum(axis=(2, 3)))  # Frobenius >= spectral norm of w_s's map
            curv[i] = np.maximum(curv[i], (second + gsup[None, None, :] * size[:, :, None]).max(axis=(0, 1)))
        Z = FF @ Zs[-1] + GG
        k += block
        e_T = np.linalg.norm(PL.T @ (Z - Z_inf) @ Rm12, 2)
        tail_cmd = np.linalg.norm(Cy @ Z_inf @ Rm12, axis=1) + tail_gain(Cy) * e_T
        done = bool(np.all(tail_cmd <= cmd * (1.0 + 1e-9) + 1e-9)) or k * Ts >= max_horizon
        if done:
            break
    command = np.maximum(cmd, tail_cmd)
    servo_out, rate_out = command.copy(), np.zeros(m)

    def tail(rows: np.ndarray) -> np.ndarray:  # bound of ||h W_k R^-1/2|| for every k past the horizon
        return np.linalg.norm(rows @ Z_inf @ Rm12, axis=1) + tail_gain(rows) * e_T

    for i, maps, _Fs, delta in servos:
        pts = maps.shape[0]
        rows2, gsup = growth[i]
        level = tail(maps[:, :2].reshape(-1, NW)).reshape(pts, 2)
        second = tail(np.einsum("rs,gsn->grn", rows2, maps).reshape(-1, NW)).reshape(pts, 2)
        # Frobenius: ||M P^-1/2 X||_F <= ||M P^-1/2||_F ||X||_2, for every point's map M at once
        scaled = solve_triangular(PL, maps.reshape(-1, NW).T, lower=True).reshape(NW, pts, -1)
        sizes = np.linalg.norm(maps @ Z_inf @ Rm12, axis=(1, 2)) + np.sqrt((scaled**2).sum(axis=(0, 2))) * e_T
        curv_tail = (second + gsup[None, :] * sizes[:, None]).max(axis=0)
        slack = delta * delta / 8.0 * np.maximum(curv[i], curv_tail)
        servo_out[i], rate_out[i] = np.maximum(sv[i], level.max(axis=0)) + slack
    # the rest of the error energy: sum_k |d_k|^2 <= d_T^T P d_T for d_k = W_k - W_inf (e_inf = 0 with the integrators)
    delta = PL.T @ (Z - Z_inf)  # (NW, p): column j, a unit step on channel j
    ise_tail = Ts * np.einsum("jn,jn->j", Ce, Ce) * np.einsum("nj,nj->j", delta, delta)
    return SampledStepSet(command, servo_out, rate_out, t_peak, k * Ts, ise + ise_tail, peak_e)


def fir_closed_loop(sys: TrackingSystem, K: np.ndarray, L: np.ndarray, lags: tuple[int, ...]) -> ClosedLoop:
    """Close eq. 5 on a sampled design model with the FIR feedforward ``sum_j L_j r_{k-lags[j]}``.

    State ``[x_a; r_{k-1}; ...; r_{k-max(lags)}]``; with ``lags == (0,)`` it is :func:`certify.closed_loop`.
    """
    cl = closed_loop(sys, K, L[:, : sys.p])
    nh, p = max(lags), sys.p
    if nh == 0:
        return cl
    N = cl.A.shape[0]
    Lh = np.zeros((sys.m, p * nh))  # the taps' gains on the history states
    for j, lag in enumerate(lags[1:], start=1):
        Lh[:, p * (lag - 1) : p * lag] += L[:, j * p : (j + 1) * p]
    shift = np.eye(p * nh, k=-p)  # r_{k-i} <- r_{k-i+1}
    A = np.block([[cl.A, sys.B2 @ Lh], [np.zeros((p * nh, N)), shift]])
    B = np.vstack([cl.B, np.eye(p * nh, p)])
    C = np.hstack([cl.C, sys.D2 @ Lh])
    return ClosedLoop(A=A, B=B, C=C, D=cl.D)


def sampled_hinf_norm(cl: ClosedLoop, Ts: float) -> tuple[float, float]:
    """``max_w sigma_max(G(e^{j w Ts}))`` of a discrete system, and its w in rad/s.

    The bilinear map ``z = (1 + s) / (1 - s)`` takes the unit circle onto the imaginary axis and keeps the
    norm, so :func:`certify.hinf_norm` (BBBS) computes it on ``A_c = (A - I)(A + I)^-1``,
    ``B_c = sqrt2 (A + I)^-1 B``, ``C_c = sqrt2 C (A + I)^-1``, ``D_c = D - C (A + I)^-1 B``.  A peak at
    ``s = inf`` (``||D_c||``, where :func:`certify.hinf_norm` names no frequency) is at z = -1: w = pi / Ts.
    """
    if spectral_radius(cl.A) >= 1.0:
        return math.inf, math.nan
    N = cl.A.shape[0]
    Mi = np.linalg.inv(cl.A + np.eye(N))
    s2 = math.sqrt(2.0)
    cc = ClosedLoop(A=(cl.A - np.eye(N)) @ Mi, B=s2 * Mi @ cl.B, C=s2 * cl.C @ Mi, D=cl.D - cl.C @ Mi @ cl.B)
    norm, w_c = hinf_norm(cc)
    if norm <= np.linalg.norm(cc.D, 2):  # the peak is D_c = G(-1), at s = inf: the Nyquist frequency
        return norm, math.pi / Ts
    return norm, 2.0 * math.atan(w_c) / Ts


#: Sweep of :func:`fir_hinf_norm`: log-spaced points from this fraction of the Nyquist frequency up to it,
#: and the number of local peaks refined.
FIR_SWEEP, FIR_PEAKS = (1e-5, 4000), 3


def fir_hinf_norm(sys: TrackingSystem, K: np.ndarray, L: np.ndarray, lags: tuple[int, ...]) -> tuple[float, float, str]:
    """``||T_rz||_inf`` of the sampled design model with FIR feedforward, its frequency (rad/s), the method.

    Without taps (``lags == (0,)``) :func:`sampled_hinf_norm` (the bilinear map and the Hamiltonian
    iteration).  With taps the reference history adds ``p max(lags)`` states, which makes the Hamiltonian
    eigenproblem the cost of the whole design; instead ``T(z) = G_1(z) + G_2(z) sum_j L_j z^-lag_j`` with
    ``G_1, G_2`` the responses from r and from u of the closed loop of K (:func:`certify.frequency_response`),
    the delays exact, on a log sweep to the Nyquist frequency with the FIR_PEAKS highest local peaks refined
    by a bounded scalar search: a lower bound of the norm, converged at the peaks it refines.
    """
    cl = closed_loop(sys, K, L[:, : sys.p])
    if max(lags) == 0:
        norm, w = sampled_hinf_norm(cl, sys.Ts)
        return norm, w, "bilinear map + Hamiltonian iteration"
    if spectral_radius(cl.A) >= 1.0:
        return math.inf, math.nan, "unstable"
    p, Ts = sys.p, sys.Ts
    Lj = np.stack([L[:, j * p : (j + 1) * p] for j in range(len(lags))])  # (J, m, p)
    lag = np.asarray(lags, dtype=float)
    Bu = np.hstack([sys.B1, sys.B2])

    def sigma(w: np.ndarray) -> np.ndarray:
        z = np.exp(1j * w * Ts)
        M = frequency_response(cl.A, Bu, cl.C, z)  # (nw, nz, p + m)
        taps = np.einsum("wj,jmp->wmp", z[:, None] ** -lag[None, :], Lj)  # sum_j L_j z^-lag_j
        G = M[:, :, :p] + sys.D1 + (M[:, :, p:] + sys.D2) @ taps
        return np.linalg.norm(G, ord=2, axis=(1, 2))

    nyquist = math.pi / Ts
    w = np.concatenate([[0.0], np.geomspace(FIR_SWEEP[0] * nyquist, nyquist, FIR_SWEEP[1])])
    s = sigma(w)
    peaks = [k for k in range(w.size) if s[k] >= s[max(k - 1, 0)] and s[k] >= s[min(k + 1, w.size - 1)]]
    best, w_best = float(s.max()), float(w[int(np.argmax(s))])
    for k in sorted(peaks, key=lambda i: -s[i])[:FIR_PEAKS]:
        lo, hi = w[max(k - 1, 0)], w[min(k + 1, w.size - 1)]
        if hi > lo:
            res = minimize_scalar(
                lambda x: -sigma(np.array([x]))[0], bounds=(lo, hi), method="bounded", options={"xatol": 1e-10 * hi}
            )
            if -res.fun > best:
                best, w_best = float(-res.fun), float(res.x)
    return best, w_best, f"{FIR_SWEEP[1]}-point sweep with its {FIR_PEAKS} highest peaks refined (a lower bound)"
