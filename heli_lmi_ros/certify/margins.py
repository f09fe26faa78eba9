"""Stability margins of a loop broken at the plant (actuator) input.

The return ratio is given in state space, ``L = C (zI - A)^-1 B + D`` (discrete, sampling period
``Ts > 0``, ``z = exp(j w Ts)``, ``0 <= w <= pi/Ts``) or ``L = C (sI - A)^-1 B + D`` (continuous,
``Ts == 0``, ``s = j w``), with as many inputs as outputs (m = 4 here: lon, lat, col, ped).  The
feedback is negative: the nominal closed loop is ``u = -L u``, stable iff ``A - B (I + D)^-1 C`` is
Schur (discrete) or Hurwitz (continuous).

* :func:`loop_at_a_time`: gain and phase margins of one channel with the other loops closed.  The
  critical gains come from the phase crossovers of the frequency response, and every reported gain
  margin is a gain at which the closed-loop *eigenvalues* change from stable to unstable: the
  frequency response only places the candidates, so integrators (``z = 1``, ``s = 0``), lightly
  damped poles or a missed crossing cannot produce a wrong margin silently.
* :func:`disk_margin`: the multiloop symmetric disk margin (skew 0; Seiler, Packard and Gahinet,
  "An introduction to disk margins", IEEE Control Systems 2020), with an upper and a lower bound of
  the structured singular value.
* :func:`first_instability`: scan-then-bisect for the first unstable value of a parameter (e.g. an
  extra delay, by re-discretising the plant).

Frequency responses come from the complex Schur form of the state matrix, by back substitution
(O(n^2) per frequency, all inputs at once; unitary, so the delay lines' Jordan blocks at ``z = 0`` cost
no accuracy, as an eigendecomposition's eigenvectors would).  The loop-at-a-time margins use the open
loop's MIMO response ``L(w)`` once per frequency for every channel: channel i's return ratio with the
other loops closed is its Schur complement ``L_i = L_ii - L_ir (I + L_rr)^-1 L_ri``
(``= 1 / [(I + L)^-1]_ii - 1``).  Its poles on the stability boundary are fine: a grid point exactly on
one is skipped (NaN), and at the ends ``w = 0`` and ``w = pi/Ts`` an infinite or huge ``L_i`` (``>= 1e12``)
is a pole, not a critical gain.  The disk margin uses the sensitivity ``S = (I + L)^-1``, whose state
matrix is the stable closed loop: finite everywhere.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Callable
from typing import Any

import numpy as np
from scipy.linalg import eigvals as generalized_eigvals
from scipy.linalg import schur
from scipy.linalg.blas import ztrsv
from scipy.optimize import brentq, minimize

#: Relative step either side of a candidate critical gain at which the eigenvalues must show the
#: change from stable to unstable.
CONFIRM_STEP = 1e-6
#: Loop gains sampled (log-spaced, each side of 1) besides the candidates: an instability there that
#: no candidate explains is located by bisection on the eigenvalues.  Stability is not searched past
#: a gain change of ``10 ** GAIN_SAMPLE_DECADES`` unless a phase crossover points there.
GAIN_SAMPLE_DECADES = 6
#: Sampled loop gains per decade (a safety net under the candidates, one eigenvalue test each).
GAIN_SAMPLES_PER_DECADE = 2
#: Relative accuracy of a critical gain found by bisection on the eigenvalues.
BISECT_RTOL = 1e-10
#: Points of the log-spaced base frequency grid of the loop-at-a-time margins (cheap SISO responses).
GRID_POINTS = 1500
#: Points of the base grid of the disk margin, whose peak is then zoomed on (a D-scaling per point).
DISK_GRID_POINTS = 800
#: Newton steps on the D-scaling of the mu upper bound, and the relative gap between the bounds at
#: which a frequency is settled.
MU_NEWTON_STEPS = 20
MU_GAP = 1e-12

# Back substitution in chunks of _COLUMNS (point, input) columns, by elementwise array operations, not
# BLAS calls: OpenBLAS may hand products of this size to its threads, which on a busy 2-core machine
# were seen to take milliseconds per call instead of microseconds.  The result does not depend on it.
_COLUMNS = 1024
# Frequencies of a disk-margin grid whose mu bounds are refined first (the highest upper bounds).
_FIRST_REFINED = 8
# The sinh cluster around a complex root (see _frequency_grid), and its spacing in units of sigma.
_CLUSTER = np.sinh(np.linspace(-7.0, 7.0, 121))
_CLUSTER_SPACING = np.sqrt(1.0 + _CLUSTER**2) * (14.0 / 120.0)


# --------------------------------------------------------------------------------------------------
# Input checks and small helpers
# --------------------------------------------------------------------------------------------------


def _real_matrix(x: Any, name: str) -> np.ndarray:
    """``x`` as a finite real 2-D float array, or ValueError naming ``name``."""
    try:
        a = np.asarray(x)
    except (TypeError, ValueError) as exc:  # e.g. a ragged nested list
        raise ValueError(f"{name}: not an array ({exc})") from exc
    if a.ndim != 2:
        raise ValueError(f"{name}: expected a 2-D array, got shape {a.shape}")
    if np.iscomplexobj(a) or not np.issubdtype(a.dtype, np.number):
        raise ValueError(f"{name}: expected a real numeric array, got dtype {a.dtype}")
    a = a.astype(float)
    if not np.all(np.isfinite(a)):
        raise ValueError(f"{name}: contains NaN or inf")
    return a


def _check_loop(
    A: Any, B: Any, C: Any, D: Any, Ts: Any
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, float]:
    """Check and convert ``(A, B, C, D, Ts)`` of a square return ratio; ValueError naming the bad argument."""
    A, B, C, D = (_real_matrix(x, name) for x, name in ((A, "A"), (B, "B"), (C, "C"), (D, "D")))
    n = A.shape[0]
    if n < 1 or A.shape != (n, n):
        raise ValueError(f"A: expected a square (n, n) array with n >= 1, got shape {A.shape}")
    if B.shape[0] != n or B.shape[1] < 1:
        raise ValueError(f"B: expected shape ({n}, m) with m >= 1, got {B.shape}")
    m = B.shape[1]
    if C.shape[1] != n:
        raise ValueError(f"C: expected {n} columns (the states of A), got shape {C.shape}")
    if C.shape[0] != m:
        raise ValueError(f"C: L must be square: C has {C.shape[0]} outputs but B has {m} inputs")
    if D.shape != (m, m):
        raise ValueError(f"D: expected shape ({m}, {m}), got {D.shape}")
    try:
        Ts = float(Ts)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"Ts: expected a number, got {Ts!r}") from exc
    if not math.isfinite(Ts) or Ts < 0.0:
        raise ValueError(f"Ts: expected a finite sampling period >= 0 (0: continuous), got {Ts}")
    return A, B, C, D, Ts


def _stable_eigenvalues(ev: np.ndarray, Ts: float) -> bool:
    """Whether the eigenvalues ev are all inside the unit circle (``Ts > 0``) or the left half plane."""
    if not np.all(np.isfinite(ev)):
        return False
    return bool(np.abs(ev).max() < 1.0) if Ts > 0.0 else bool(ev.real.max() < 0.0)


def _is_stable(A: np.ndarray, Ts: float) -> bool:
    """Schur (``Ts > 0``) or Hurwitz (``Ts == 0``) test of A, by its eigenvalues."""
    return _stable_eigenvalues(np.linalg.eigvals(A), Ts)


def _boundary_frequency(A: np.ndarray, Ts: float) -> float:
    """Frequency (rad/s) of A's eigenvalue closest to instability (the crossing one at a critical gain)."""
    ev = np.linalg.eigvals(A)
    if Ts > 0.0:
        e = ev[int(np.argmax(np.abs(ev)))]
        return abs(math.atan2(e.imag, e.real)) / Ts
    e = ev[int(np.argmax(ev.real))]
    return abs(float(e.imag))


def _points(w: np.ndarray, Ts: float) -> np.ndarray:
    """Map the frequencies w (rad/s) to the evaluation points ``exp(j w Ts)`` or ``j w``."""
    return np.exp(1j * w * Ts) if Ts > 0.0 else 1j * w


def _point(w: float, Ts: float) -> complex:
    """Map one frequency w (rad/s) to its evaluation point, as :func:`_points`."""
    return complex(np.exp(1j * w * Ts)) if Ts > 0.0 else 1j * w


def _to_s(poles: np.ndarray, Ts: float) -> np.ndarray:
    """Continuous-time equivalents ``log(z) / Ts`` of discrete poles (``Ts > 0``); z = 0 is dropped."""
    if Ts == 0.0:
        return poles
    p = poles[np.abs(poles) > 1e-300]
    return np.log(p.astype(complex)) / Ts


class _Response:
    """Frequency response ``C (zI - A)^-1 B + D`` of a realisation, from the complex Schur form of A.

    ``A = Z T Z^H`` (Z unitary, T upper triangular) makes each point one back substitution with
    ``zI - T``, O(n^2) and shared by all inputs: backward stable like an LU solve, and unlike an
    eigendecomposition indifferent to defective eigenvalues.  A point on an eigenvalue of A gives
    inf or NaN there.
    """

    def __init__(self, A: np.ndarray, B: np.ndarray, C: np.ndarray, D: np.ndarray) -> None:
        T, Z = schur(A.astype(complex), output="complex", check_finite=False)
        self._T = np.asfortranarray(T)  # contiguous columns for the sweep, and BLAS's layout
        self._diag = np.diag(T).copy()
        self._B = Z.conj().T @ B
        self._C = C @ Z
        self._D = D

    def __call__(self, z: np.ndarray) -> np.ndarray:
        """Evaluate the response at the points z (N,), shape (N, p, m)."""
        T, Bt, Ct = self._T, self._B, self._C
        n, m = Bt.shape
        out = np.empty((z.size, Ct.shape[0], m), dtype=complex)
        chunk = max(1, _COLUMNS // m)
        work = np.empty((n, chunk * m), dtype=complex)
        for k0 in range(0, z.size, chunk):
            zk = z[k0 : k0 + chunk]
            N = zk.size
            # All (point, input) columns side by side: row k of X is x_k at every point.  Column sweep: once
            # x_k is final, its multiples by column k of T go into the rows above.
            X = np.repeat(Bt[:, None, :], N, axis=1).reshape(n, N * m)
            inv = np.repeat(1.0 / (zk[None, :] - self._diag[:, None]), m, axis=1)
            tmp = work[:, : N * m]
            for k in range(n - 1, 0, -1):
                X[k] *= inv[k]
                np.multiply(T[:k, k : k + 1], X[k], out=tmp[:k])
                X[:k] += tmp[:k]
            X[0] *= inv[0]
            out[k0 : k0 + N] = np.einsum("pn,nc->pc", Ct, X).reshape(-1, N, m).transpose(1, 0, 2) + self._D
        return out

    def matrix(self, z: complex) -> np.ndarray:
        """Evaluate the response at one point z, shape (p, m): a triangular solve per input; inf or NaN on a pole."""
        M = -self._T
        M.flat[:: M.shape[0] + 1] += z
        # BLAS ztrsv directly, a column at a time: solve_triangular's checks cost more than the solve, and
        # LAPACK's multi-column solve may go to OpenBLAS's threads (milliseconds on a busy machine).
        X = np.empty(self._B.shape, dtype=complex)
        for j in range(X.shape[1]):
            X[:, j] = ztrsv(M, self._B[:, j])
        return self._C @ X + self._D


def _grid_span(s_roots: np.ndarray, Ts: float) -> tuple[float, float]:
    """Return the ends ``(w_lo, w_hi)`` (rad/s) of the log-spaced grid over the decades of the roots s_roots."""
    mag = np.abs(s_roots[np.isfinite(s_roots)])
    mag = mag[mag > 1e-9]
    w_hi = math.pi / Ts if Ts > 0.0 else 1e3 * max(1.0, float(mag.max()) if mag.size else 1.0)
    w_lo = 1e-3 * float(mag.min()) if mag.size else 1e-3
    return min(max(w_lo, 1e-9 * w_hi), 1e-3 * w_hi), w_hi


def _frequency_grid(
    s_roots: np.ndarray, Ts: float, points: int = GRID_POINTS, span: tuple[float, float] | None = None
) -> np.ndarray:
    """Dense positive frequency grid (rad/s), excluding 0 and ``pi/Ts``, shape (N,).

    Log-spaced (``points`` over ``span``, default :func:`_grid_span` of the roots: poles and zeros,
    continuous equivalents ``s``), plus a cluster around every complex root, ``w0 + sigma sinh(t)``
    with ``sigma = max(|Re s|, 1e-6 w0)``: a lightly damped root turns the phase by 180 degrees within
    a few ``sigma`` of ``w0``.  Only the cluster points denser than the log grid are kept: elsewhere
    the log grid resolves the root at least as finely.
    """
    w_lo, w_hi = _grid_span(s_roots, Ts) if span is None else span
    grid = [np.logspace(math.log10(w_lo), math.log10(w_hi), points)]
    step = math.log(w_hi / w_lo) / (points - 1)  # relative spacing of the log grid
    r = s_roots[np.isfinite(s_roots) & (s_roots.imag != 0.0)]
    if r.size:
        w0 = np.abs(r.imag)
        w0, sigma = np.unique(np.stack([w0, np.maximum(np.abs(r.real), 1e-6 * w0)], axis=1), axis=0).T
        wc = w0[:, None] + sigma[:, None] * _CLUSTER
        grid.append(wc[sigma[:, None] * _CLUSTER_SPACING < step * wc])
    w = np.unique(np.concatenate(grid))
    return w[(w > 0.0) & (w < w_hi * (1.0 - 1e-12))]


# --------------------------------------------------------------------------------------------------
# Loop-at-a-time margins
# --------------------------------------------------------------------------------------------------


def _gain_closed_loop(A: np.ndarray, B: np.ndarray, C: np.ndarray, D: np.ndarray, i: int, k: float) -> np.ndarray:
    """Closed-loop matrix ``A - B (I + K D)^-1 K C``, ``K = I`` but ``K_ii = k``: gain k on channel i."""
    K = np.eye(D.shape[0])
    K[i, i] = k
    return A - B @ np.linalg.solve(np.eye(D.shape[0]) + K @ D, K @ C)


def _channel(
    A: np.ndarray, B: np.ndarray, C: np.ndarray, D: np.ndarray, i: int
) -> tuple[np.ndarray, np.ndarray, np.ndarray, float]:
    """SISO return ratio ``L_i`` at input i with the other loops closed: ``(A_i, b_i (n, 1), c_i (1, n), d_i)``.

    With ``E = I - e_i e_i^T`` and ``u = e_i v - E y``, ``y = C x + D u``: ``u = M (e_i v - E C x)``,
    ``M = (I + E D)^-1``, and ``L_i = y_i / v``.
    """
    m = D.shape[0]
    E = np.eye(m)
    E[i, i] = 0.0
    M = np.linalg.inv(np.eye(m) + E @ D)
    Ai = A - B @ M @ E @ C
    bi = B @ M[:, i : i + 1]
    ci = (C - D @ M @ E @ C)[i : i + 1, :]
    di = float((D @ M)[i, i])
    return Ai, bi, ci, di


def _siso_zeros(A: np.ndarray, b: np.ndarray, c: np.ndarray, d: float) -> np.ndarray:
    """Finite transmission zeros of ``c (zI - A)^-1 b + d`` (generalised eigenvalues of the system pencil)."""
    n = A.shape[0]
    P = np.block([[A, b], [c, np.array([[d]])]])
    Q = np.zeros((n + 1, n + 1))
    Q[:n, :n] = np.eye(n)
    z = generalized_eigvals(P, Q, check_finite=False)
    return z[np.isfinite(z)]


def _channel_ratios(Lz: np.ndarray) -> np.ndarray:
    """Every channel's return ratio with the other loops closed, from stacked MIMO responses Lz (N, m, m).

    ``L_i = L_ii - L_ir (I + L_rr)^-1 L_ri`` (r: the other channels; equal to ``1 / [(I + L)^-1]_ii - 1``
    without its cancellation where ``|L_i|`` is small), shape (N, m); NaN where L is not finite or
    ``I + L_rr`` is singular (a pole of L_i).
    """
    N, m, _ = Lz.shape
    out = np.full((N, m), complex(math.nan, math.nan))
    fin = np.flatnonzero(np.all(np.isfinite(Lz), axis=(1, 2)))
    Lf = Lz[fin]
    for i in range(m):
        r = np.array([j for j in range(m) if j != i], dtype=int)
        if r.size == 0:
            out[fin, i] = Lf[:, i, i]
            continue
        M = np.eye(m - 1) + Lf[:, r[:, None], r[None, :]]
        rhs = Lf[:, r, i]
        try:
            X = np.linalg.solve(M, rhs[:, :, None])[:, :, 0]
        except np.linalg.LinAlgError:  # one singular point spoils the batch: solve one by one
            X = np.full(rhs.shape, complex(math.nan, math.nan))
            for k in range(M.shape[0]):
                try:
                    X[k] = np.linalg.solve(M[k], rhs[k])
                except np.linalg.LinAlgError:
                    pass
        out[fin, i] = Lf[:, i, i] - np.einsum("nj,nj->n", Lf[:, i, r], X)
    return out


@functools.cache
def _others(m: int, i: int) -> tuple[list[int], tuple[np.ndarray, np.ndarray], np.ndarray]:
    """Return the channels other than i of m, their (r, r) block index, and the identity of that size."""
    r = [j for j in range(m) if j != i]
    return r, np.ix_(r, r), np.eye(len(r))


def _channel_ratio(Lm: np.ndarray, i: int) -> complex:
    """Channel i's return ratio with the other loops closed, from one MIMO response Lm (m, m); see _channel_ratios."""
    if not np.all(np.isfinite(Lm)):
        return complex(math.nan, math.nan)
    r, rr, eye = _others(Lm.shape[0], i)
    if not r:
        return complex(Lm[i, i])
    try:
        x = np.linalg.solve(eye + Lm[rr], Lm[r, i])
    except np.linalg.LinAlgError:  # I + L_rr singular: a pole of L_i
        return complex(math.nan, math.nan)
    return complex(Lm[i, i] - Lm[i, r] @ x)


def _crossing(f: Callable[[float], float], a: float, b: float) -> float:
    """Locate the zero of f in the grid bracket ``[a, b]`` (brentq, to rounding).

    The bracket comes from the batched response; where the one-point evaluation does not change sign
    across it (f at the level of rounding at one end), that end.
    """
    try:
        return float(brentq(f, a, b, xtol=1e-15 * a, rtol=4 * np.finfo(float).eps))
    except ValueError:
        return a if abs(f(a)) <= abs(f(b)) else b


def _gain_loss(
    stable: Callable[[float], bool],
    closed: Callable[[float], np.ndarray],
    candidates: list[tuple[float, float]],
    Ts: float,
    up: bool,
) -> tuple[float, float]:
    """Nearest gain beyond 1 (``up``) or below 1 at which the closed loop loses stability.

    Walks away from k = 1 through the confirmation points ``c (1 -+ CONFIRM_STEP)`` of every
    candidate ``(c, w)`` and log-spaced samples.  At the first unstable point, the previous point was
    stable: if the two bracket one candidate, that candidate (its frequency w) is the margin, else
    the loss is bisected on the eigenvalues.  Returns ``(k, w)``; ``(inf or 0, nan)`` if none.
    """
    count = GAIN_SAMPLES_PER_DECADE * GAIN_SAMPLE_DECADES
    if up:
        samples = np.logspace(0.0, GAIN_SAMPLE_DECADES, count + 1)[1:]
        cands = [(c, w) for c, w in candidates if c > 1.0]
    else:
        samples = np.logspace(0.0, -GAIN_SAMPLE_DECADES, count + 1)[1:]
        cands = [(c, w) for c, w in candidates if 0.0 < c < 1.0]
    inner, outer = (1.0 - CONFIRM_STEP, 1.0 + CONFIRM_STEP) if up else (1.0 + CONFIRM_STEP, 1.0 - CONFIRM_STEP)
    walk: list[tuple[float, int]] = [(float(s), -1) for s in samples]
    for j, (c, _) in enumerate(cands):
        walk += [(c * inner, j), (c * outer, j)]
    walk.sort(key=lambda t: t[0], reverse=not up)
    prev_k, prev_tag = 1.0, -1
    for k, tag in walk:
        if stable(k):
            prev_k, prev_tag = k, tag
            continue
        if tag >= 0 and prev_tag == tag:  # stable just inside the candidate, unstable just outside it
            return cands[tag]
        lo, hi = prev_k, k  # stable at lo, unstable at hi
        while abs(hi / lo - 1.0) > BISECT_RTOL:
            mid = math.sqrt(lo * hi)
            lo, hi = (mid, hi) if stable(mid) else (lo, mid)
        k_c = math.sqrt(lo * hi)
        try:
            w_c = _boundary_frequency(closed(hi), Ts)
        except np.linalg.LinAlgError:  # ill-posed just past the loss: a pole through infinity
            w_c = math.inf
        return k_c, w_c
    return (math.inf if up else 0.0), math.nan


def _db(k: float) -> float:
    """``20 log10(k)``, with ``-inf`` for 0 and ``inf`` for inf."""
    if k == 0.0:
        return -math.inf
    return 20.0 * math.log10(k)


def loop_at_a_time(A: Any, B: Any, C: Any, D: Any, Ts: float) -> list[dict[str, float]]:
    """Gain and phase margins of each input channel with the other loops closed.

    Channel i's return ratio ``L_i`` is the loop seen at input i with unity negative feedback on the
    other m-1 channels, ``L_i = L_ii - L_ir (I + L_rr)^-1 L_ri`` (r: the others).  A gain k on channel i (all
    else nominal) gives the closed-loop matrix ``A - B (I + K D)^-1 K C``, ``K = diag(1, .., k, .., 1)``;
    a gain margin is the k nearest to 1, above or below, at which its eigenvalues become unstable.
    Candidate critical gains are ``k = -1 / L_i(w)`` at the phase crossovers (``Im L_i = 0``,
    ``Re L_i < 0``), including ``w = 0``, ``w = pi/Ts`` (discrete) and ``w = inf`` (continuous,
    ``k = -1/d_i``), found on a dense grid (shared by the channels: log-spaced over the decades of
    every channel's poles and zeros, with clusters at the lightly damped ones) and refined by brentq;
    each is confirmed by the eigenvalues at ``k (1 -+ 1e-6)``, nearest first, until one is.  Gains
    between the candidates are sampled too (log-spaced, ``GAIN_SAMPLES_PER_DECADE`` a decade, 6
    decades each side), and a loss of stability that no candidate explains is bisected on the
    eigenvalues (relative accuracy 1e-10).

    Parameters
    ----------
    A : array_like, shape (n, n)
        State matrix of L.
    B : array_like, shape (n, m)
        Input matrix (the m plant inputs where the loop is broken).
    C : array_like, shape (m, n)
        Output matrix.
    D : array_like, shape (m, m)
        Feedthrough.
    Ts : float
        Sampling period, s (``> 0``: discrete, ``z = exp(j w Ts)``; ``0``: continuous).

    Returns
    -------
    list of dict, length m
        Per channel: ``gain_margin_up_db`` (smallest destabilising k > 1, dB; ``inf`` if none),
        ``gain_margin_down_db`` (largest destabilising k < 1, dB, negative; ``-inf`` if stable down to
        k = 0), ``gain_margin_up_rad_s`` and ``gain_margin_down_rad_s`` (their phase-crossover
        frequencies, rad/s; NaN for an infinite margin, inf for a pole through infinity),
        ``phase_margin_deg`` (smallest phase change, either sign, that brings ``L_i`` to -1 at a gain
        crossover ``|L_i| = 1``, degrees in [0, 180]: ``|180 + angle L_i|`` with the angle in
        [-360, 0]; ``inf`` if ``|L_i|`` never crosses 1) and ``crossover_rad_s`` (that crossover's
        frequency; NaN if none).

    Raises
    ------
    ValueError
        Bad shapes, a non-square L, non-finite entries (naming the argument), or an unstable nominal
        closed loop.
    """
    A, B, C, D, Ts = _check_loop(A, B, C, D, Ts)
    m = D.shape[0]
    try:
        cl_poles = np.linalg.eigvals(_gain_closed_loop(A, B, C, D, 0, 1.0))
        nominal_ok = _stable_eigenvalues(cl_poles, Ts)
    except np.linalg.LinAlgError:
        nominal_ok = False
    if not nominal_ok:
        raise ValueError("A, B, C, D: the nominal closed loop A - B (I + D)^-1 C is not stable")
    G = _Response(A, B, C, D)  # the open loop, boundary poles and all (see the module docstring)
    w_top = math.pi / Ts if Ts > 0.0 else math.inf
    channels = [_channel(A, B, C, D, i) for i in range(m)]
    # One grid for all channels: every channel's roots, and no coarser anywhere than its own grid would be.
    roots = [
        _to_s(np.concatenate([np.linalg.eigvals(Ai), cl_poles, _siso_zeros(Ai, bi, ci, di)]), Ts)
        for Ai, bi, ci, di in channels
    ]
    spans = [_grid_span(r, Ts) for r in roots]
    span = (min(lo for lo, _ in spans), max(hi for _, hi in spans))
    narrowest = min(math.log(hi / lo) for lo, hi in spans)
    points = 1 + math.ceil((GRID_POINTS - 1) * math.log(span[1] / span[0]) / narrowest - 1e-9)
    w = _frequency_grid(np.concatenate(roots), Ts, points, span)
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
        L_all = _channel_ratios(G(_points(w, Ts)))
    out = []
    for i, (_, _, _, di) in enumerate(channels):

        def L(x: float, i: int = i) -> complex:
            with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
                return _channel_ratio(G.matrix(_point(x, Ts)), i)

        Lw = L_all[:, i]
        ok = np.isfinite(Lw)

        # Phase crossovers: candidates k = -1 / Re L where Im L = 0 and Re L < 0 (so k > 0).
        cand: list[tuple[float, float]] = []
        ends = [0.0] + ([w_top] if Ts > 0.0 else [])
        for we in ends:  # L is real there; a boundary pole (inf, or huge by rounding) means no finite k
            Le = L(we)
            if abs(Le) < 1e12 and Le.real < 0.0:
                cand.append((-1.0 / Le.real, we))
        if Ts == 0.0 and di < 0.0:  # 1 + k d_i = 0: a pole passes through infinity
            cand.append((-1.0 / di, math.inf))
        im = Lw.imag
        for j in np.flatnonzero(ok[:-1] & ok[1:] & (np.sign(im[:-1]) * np.sign(im[1:]) <= 0.0)):
            if im[j] == 0.0:
                wc = float(w[j])
            elif im[j + 1] == 0.0:
                continue  # counted as the next bracket's left end
            else:
                wc = _crossing(lambda x: L(x).imag, w[j], w[j + 1])
            Lc = L(wc)
            if np.isfinite(Lc) and Lc.real < 0.0:  # a bracket around a pole gives a huge |L|: rejected below
                cand.append((-1.0 / Lc.real, wc))

        def stable(k: float, i: int = i) -> bool:
            try:
                return _is_stable(_gain_closed_loop(A, B, C, D, i, k), Ts)
            except np.linalg.LinAlgError:  # 1 + k d singular: ill-posed, not stable
                return False

        def closed(k: float, i: int = i) -> np.ndarray:
            return _gain_closed_loop(A, B, C, D, i, k)

        k_up, w_up = _gain_loss(stable, closed, cand, Ts, up=True)
        k_dn, w_dn = _gain_loss(stable, closed, cand, Ts, up=False)

        # Gain crossovers |L| = 1: sign changes of log|L| on the grid, refined by brentq.
        pm, w_pm = math.inf, math.nan
        with np.errstate(divide="ignore"):
            g = np.log(np.abs(Lw))
        for j in np.flatnonzero(ok[:-1] & ok[1:] & np.isfinite(g[:-1]) & np.isfinite(g[1:]) & (g[:-1] * g[1:] <= 0.0)):
            if g[j + 1] == 0.0 and g[j] != 0.0:
                continue
            wc = float(w[j]) if g[j] == 0.0 else _crossing(lambda x: math.log(abs(L(x))), w[j], w[j + 1])
            phase = math.degrees(abs(np.angle(L(wc))))  # in [0, 180]
            if 180.0 - phase < pm:
                pm, w_pm = 180.0 - phase, wc
        out.append(
            {
                "gain_margin_up_db": _db(k_up),
                "gain_margin_down_db": _db(k_dn),
                "gain_margin_up_rad_s": float(w_up),
                "gain_margin_down_rad_s": float(w_dn),
                "phase_margin_deg": pm,
                "crossover_rad_s": w_pm,
            }
        )
    return out


# --------------------------------------------------------------------------------------------------
# Disk margin
# --------------------------------------------------------------------------------------------------


def _osborne(M: np.ndarray, sweeps: int = 30, tol: float = 1e-6) -> np.ndarray:
    """Osborne balancing scalings ``d`` (N, m) of the stacked matrices M (N, m, m), ``d_0 = 1``.

    Balances the off-diagonal row and column 2-norms of ``|D M D^-1|``: a cheap, near-optimal start of
    the D-scaling bound (exact for m = 2 up to the diagonal's influence).  Stops once a sweep changes
    no scaling by more than the relative ``tol``.
    """
    N, m, _ = M.shape
    P = np.abs(M) ** 2
    P[:, np.arange(m), np.arange(m)] = 0.0
    d = np.ones((N, m))
    for _ in range(sweeps):
        change = 0.0
        for i in range(m):
            d2 = d * d
            r = d2[:, i] * np.einsum("nj,nj->n", P[:, i, :], 1.0 / d2)  # squared row norm of |D M D^-1|
            c = np.einsum("nj,nj->n", P[:, :, i], d2) / d2[:, i]  # squared column norm
            f = np.where(
                (r > 0.0) & (c > 0.0), np.sqrt(np.sqrt(np.where(r > 0.0, c, 1.0) / np.where(r > 0.0, r, 1.0))), 1.0
            )
            d[:, i] *= f
            change = max(change, float(np.abs(f - 1.0).max()))
        if change < tol:
            break
    return d / d[:, :1]


def _scaled(M: np.ndarray, x: np.ndarray) -> np.ndarray:
    """``D M D^-1`` with ``D = diag(1, exp(x))`` for stacked M (N, m, m) and x (N, m-1)."""
    d = np.exp(np.concatenate([np.zeros((x.shape[0], 1)), x], axis=1))
    return M * d[:, :, None] / d[:, None, :]


def _sigma_max(M: np.ndarray, x: np.ndarray) -> np.ndarray:
    """``sigma_max(D M D^-1)`` for stacked M (N, m, m) and log-scalings x (N, m-1), shape (N,).

    From the top eigenvalue of ``X^H X`` (twice as fast as a batched SVD; relative error ~eps).
    """
    X = _scaled(M, x)
    return np.sqrt(np.maximum(np.linalg.eigvalsh(np.conj(np.swapaxes(X, 1, 2)) @ X)[:, -1], 0.0))


def _mu_upper(M: np.ndarray, x0: np.ndarray) -> tuple[float, np.ndarray]:
    """D-scaling upper bound of mu of one M (m, m): Nelder-Mead on ``log D`` from x0 (m-1,).

    For a non-smooth optimum (coalescing top singular values), where Newton's method stalls.  The result
    is never above the start's.
    """
    f0 = float(_sigma_max(M[None], x0[None])[0])
    if M.shape[0] == 1:
        return f0, x0

    def f(x: np.ndarray) -> float:
        return float(np.linalg.norm(_scaled(M[None], x[None])[0], 2))

    simplex = np.vstack([x0, x0 + 1e-3 * np.eye(x0.size)])
    res = minimize(
        f,
        x0,
        method="Nelder-Mead",
        options={"xatol": 1e-8, "fatol": 1e-14 * f0, "maxiter": 100 * M.shape[0], "initial_simplex": simplex},
    )
    return (float(res.fun), np.asarray(res.x)) if res.fun < f0 else (f0, x0)


def _aligned_phases(M: np.ndarray, d: np.ndarray) -> np.ndarray:
    """Phases ``q`` (N, m) of ``v_i / u_i`` from the top singular pair of ``D M D^-1`` (stacked).

    At an optimal D with a simple top singular value, ``|u_i| = |v_i|`` and ``Q = diag(q)`` gives
    ``rho(Q M) = sigma_max(D M D^-1)``: the lower bound then meets the upper one.
    """
    U, _, Vh = np.linalg.svd(M * d[:, :, None] / d[:, None, :])
    r = Vh[:, 0, :].conj() / np.where(np.abs(U[:, :, 0]) > 0.0, U[:, :, 0], 1.0)
    return np.where(np.abs(r) > 0.0, r / np.where(np.abs(r) > 0.0, np.abs(r), 1.0), 1.0)


def _log_sigma_derivatives(U: np.ndarray, s: np.ndarray, Vh: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Gradient (N, m-1) and Hessian (N, m-1, m-1) of ``log sigma_max(D M D^-1)`` in ``x = log D[1:]``.

    From the SVD ``U diag(s) Vh`` of the scaled matrices N (stacked): the gradient is ``|u_i|^2 - |v_i|^2``
    (top singular pair); the Hessian its first-order change, with ``dN = E_j N - N E_j`` for ``x_j`` and
    the singular-vector perturbations ``du = sum_k u_k (s_1 a_k + s_k b_k) / (s_1^2 - s_k^2)``,
    ``dv = sum_k v_k (s_k a_k + s_1 b_k) / (s_1^2 - s_k^2)``, ``a_k = u_k^H dN v``, ``b_k = conj(u^H dN v_k)``
    (k > 1).  Valid where the top singular value is simple (else inf or NaN).
    """
    V = np.conj(np.swapaxes(Vh, 1, 2))
    u, v, s1 = U[:, :, 0], V[:, :, 0], s[:, 0]
    grad = np.abs(u) ** 2 - np.abs(v) ** 2
    # a[n, j, k] = u_k^H dN_j v and b[n, j, k] = conj(u^H dN_j v_k), from N v = s_1 u and u_k^H N = s_k v_k^H.
    a = np.conj(U) * (s1[:, None] * u)[:, :, None] - s[:, None, :] * np.conj(V) * v[:, :, None]
    b = np.conj(np.conj(u)[:, :, None] * s[:, None, :] * U - (s1[:, None] * np.conj(v))[:, :, None] * V)
    with np.errstate(divide="ignore", invalid="ignore"):
        den = s1[:, None] ** 2 - s**2
        den[:, 0] = np.inf  # no k = 1 term
        du = np.einsum("nik,njk->nij", U, (s1[:, None, None] * a + s[:, None, :] * b) / den[:, None, :])
        dv = np.einsum("nik,njk->nij", V, (s[:, None, :] * a + s1[:, None, None] * b) / den[:, None, :])
    hess = 2.0 * np.real(np.conj(u)[:, :, None] * du - np.conj(v)[:, :, None] * dv)[:, 1:, 1:]
    return grad[:, 1:], 0.5 * (hess + np.swapaxes(hess, 1, 2))


def _refine(M: np.ndarray, x: np.ndarray, floor: float = 0.0) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Both bounds of mu (diagonal complex structure) at stacked M (N, m, m), from log-scalings x (N, m-1).

    ``log sigma_max(e^X M e^-X)`` is convex in the diagonal X (Sezginer and Overton 1990), and smooth at its
    minimum wherever mu equals the bound with a simple top singular value (always for m <= 3 but
    degenerate cases; usually for m = 4): batched Newton steps with the analytic Hessian (a gradient step
    where it is not a descent direction), halved until sigma decreases, converge there in a few steps;
    the aligned phases of the final top singular pair then give a lower bound ``rho(Q M)`` equal to it.
    Every D gives a valid upper bound and every Q a valid lower bound, whatever the convergence.  A
    frequency stops when a step gains less than rounding, or once its upper bound is below ``floor`` (the
    best lower bound so far: it cannot hold the peak), or after ``MU_NEWTON_STEPS``.

    Returns
    -------
    ub : ndarray, shape (N,)
        The least ``sigma_max(D M D^-1)`` found.
    x : ndarray, shape (N, m-1)
        Its log-scalings.
    lb : ndarray, shape (N,)
        ``rho(Q M)`` with Q from the final scaling.
    """
    N, m, _ = M.shape
    x = x.copy()
    if N == 0:
        return np.zeros(0), x, np.zeros(0)
    U, s, Vh = np.linalg.svd(_scaled(M, x))
    f = np.log(s[:, 0])
    act = np.arange(N)
    for _ in range(MU_NEWTON_STEPS):
        if act.size == 0:
            break
        g, H = _log_sigma_derivatives(U[act], s[act], Vh[act])
        step = np.full(g.shape, np.nan)
        fine = np.all(np.isfinite(H), axis=(1, 2))
        if fine.any():
            try:
                step[fine] = -np.linalg.solve(H[fine] + 1e-12 * np.eye(m - 1), g[fine][:, :, None])[:, :, 0]
            except np.linalg.LinAlgError:  # a singular Hessian: gradient steps below
                pass
        steep = ~np.all(np.isfinite(step), axis=1) | (np.einsum("ni,ni->n", step, g) >= 0.0)
        step[steep] = -g[steep]
        f_old = f[act].copy()
        t = np.ones(act.size)
        pend = np.arange(act.size)  # points still halving their step
        for _ in range(30):
            xt = x[act[pend]] + t[pend, None] * step[pend]
            Ut, st, Vht = np.linalg.svd(_scaled(M[act[pend]], xt))
            lower = np.log(st[:, 0]) < f[act[pend]]
            k = act[pend[lower]]
            x[k], f[k], U[k], s[k], Vh[k] = xt[lower], np.log(st[lower, 0]), Ut[lower], st[lower], Vht[lower]
            pend = pend[~lower]
            if pend.size == 0:
                break
            t[pend] *= 0.5
        gain = f_old - f[act]
        act = act[(gain > 4.0 * np.finfo(float).eps) & (np.exp(f[act]) >= floor)]
    return np.exp(f), x, _aligned_lower(M, x)


def _aligned_lower(M: np.ndarray, x: np.ndarray) -> np.ndarray:
    """Aligned-phase lower bound ``rho(Q M)`` of mu at stacked M (N, m, m) and log-scalings x (N, m-1), shape (N,)."""
    d = np.exp(np.concatenate([np.zeros((x.shape[0], 1)), x], axis=1))
    return np.abs(np.linalg.eigvals(_aligned_phases(M, d)[:, :, None] * M)).max(axis=1)


def _rho(M: np.ndarray, theta: np.ndarray) -> float:
    """Spectral radius of ``diag(1, exp(j theta)) M`` (a lower bound of mu), for one (m, m) matrix."""
    q = np.exp(1j * np.concatenate([[0.0], theta]))
    return float(np.abs(np.linalg.eigvals(q[:, None] * M)).max())


def _mu_lower(M: np.ndarray, q0: np.ndarray) -> float:
    """Lower bound of mu (diagonal complex structure): ``max rho(Q M)`` over diagonal unitary Q, from ``q0`` (m,).

    ``mu = max_Q rho(Q M)`` exactly; a local search from the aligned phases gives a lower bound.
    """
    th0 = np.angle(q0[1:] / q0[0])
    f0 = _rho(M, th0)
    if M.shape[0] == 1:
        return f0
    res = minimize(lambda t: -_rho(M, t), th0, method="Nelder-Mead", options={"xatol": 1e-9, "maxiter": 300})
    return max(f0, -float(res.fun))


def _sensitivity(
    A: np.ndarray, B: np.ndarray, C: np.ndarray, D: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Realisation of ``S = (I + L)^-1``: its state matrix is the stable closed loop, so S is finite at w = 0."""
    m = D.shape[0]
    Ds = np.linalg.inv(np.eye(m) + D)
    return A - B @ Ds @ C, B @ Ds, -Ds @ C, Ds


def disk_margin(A: Any, B: Any, C: Any, D: Any, Ts: float, omega: Any = None) -> dict[str, float]:
    """Multiloop symmetric disk margin (skew 0): simultaneous, independent perturbations of every channel.

    ``alpha_max = 1 / sup_w mu_Delta(S - I/2)``, ``S = (I + L)^-1``, Delta diagonal complex (Seiler,
    Packard and Gahinet 2020): every channel may carry at once any gain and phase
    ``f_i = (2 + delta_i) / (2 - delta_i)``, ``|delta_i| < alpha``, without losing stability.
    At each frequency mu lies between the D-scaling upper bound ``min_D sigma_max(D M D^-1)`` and the
    lower bound ``max_Q rho(Q M)`` over diagonal unitary Q.  Osborne balancing gives an upper bound
    everywhere; wherever it could be the peak (not below the best lower bound so far), Newton's method
    on ``log D`` minimises it, and the aligned phases of its top singular pair give the lower bound,
    which then meets it (a smooth optimum); where they still do not meet (a non-smooth optimum, or a
    gap of mu, possible for m >= 4), the highest upper bounds are polished by Nelder-Mead on ``log D``
    and the lower bound by a local search on the phases.  The peak is refined by two zooms of 33 points
    between the grid neighbours of each of the three highest local maxima.

    Parameters
    ----------
    A, B, C, D : array_like, shapes (n, n), (n, m), (m, n), (m, m)
        Return ratio L at the plant input, as in :func:`loop_at_a_time`.
    Ts : float
        Sampling period, s (0: continuous).
    omega : array_like, shape (N,), optional
        Frequencies, rad/s (``0 <= w <= pi/Ts`` if discrete); default a dense grid over the decades
        of the closed-loop poles and the open-loop poles and zeros, with clusters at resonances, plus
        ``w = 0`` and ``w = pi/Ts`` (discrete) or ``w = inf`` (continuous).

    Returns
    -------
    dict
        ``alpha`` (from the mu upper bound: a lower bound of the disk margin, up to the frequency
        sampling between grid points, which the refinement around the peak covers in practice),
        ``alpha_upper`` (from the mu lower bound: a guaranteed upper bound of the disk margin, since
        the destabilising Delta is attained), ``gain_margin_db`` (``20 log10((2 + alpha) /
        (2 - alpha))``; inf if alpha >= 2), ``phase_margin_deg`` (``2 atan(alpha / 2)``, degrees) and
        ``omega_rad_s`` (frequency of the mu peak, rad/s).

    Raises
    ------
    ValueError
        Bad shapes, a non-square L, non-finite entries or bad ``omega`` (naming the argument), or an
        unstable nominal closed loop.
    """
    A, B, C, D, Ts = _check_loop(A, B, C, D, Ts)
    m = D.shape[0]
    try:
        As, Bs, Cs, Ds = _sensitivity(A, B, C, D)
    except np.linalg.LinAlgError as exc:
        raise ValueError("D: I + D is singular (an ill-posed loop)") from exc
    cl_poles = np.linalg.eigvals(As)
    if not _stable_eigenvalues(cl_poles, Ts):
        raise ValueError("A, B, C, D: the nominal closed loop A - B (I + D)^-1 C is not stable")
    w_top = math.pi / Ts if Ts > 0.0 else math.inf
    if omega is None:
        roots = np.concatenate([cl_poles, np.linalg.eigvals(A)])
        w = np.concatenate([[0.0], _frequency_grid(_to_s(roots, Ts), Ts, DISK_GRID_POINTS), [w_top]])
    else:
        try:
            w = np.asarray(omega, dtype=float).ravel()
        except (TypeError, ValueError) as exc:
            raise ValueError(f"omega: expected an array of frequencies ({exc})") from exc
        if w.size == 0 or np.isnan(w).any() or (w < 0.0).any():
            raise ValueError("omega: expected a non-empty array of frequencies >= 0 (rad/s), no NaN")
        if Ts > 0.0 and (w > w_top * (1.0 + 1e-12)).any():
            raise ValueError(f"omega: discrete frequencies must not exceed pi/Ts = {w_top:g} rad/s")
        w = np.unique(np.minimum(w, w_top))
    S = _Response(As, Bs, Cs, Ds)
    eye = np.eye(m)
    fin = np.isfinite(w)

    def Mat(wk: np.ndarray) -> np.ndarray:
        """``S - I/2`` at the frequencies wk, shape (N, m, m); ``w = inf`` is the feedthrough's limit."""
        out = np.empty((wk.size, m, m), dtype=complex)
        f = np.isfinite(wk)
        out[f] = S(_points(wk[f], Ts)) - eye / 2.0
        out[~f] = Ds - eye / 2.0
        return out

    def bounds(wk: np.ndarray, x0: np.ndarray | None = None, floor: float = 0.0) -> tuple[np.ndarray, ...]:
        """Bounds ``(M, ub, x, lb)`` of mu at the frequencies wk.

        The D bound starts from Osborne's scalings (or x0 where better: a warm start) and is refined only
        where it could hold the peak (no lower than the best lower bound so far, or floor).
        """
        Mk = Mat(wk)
        x = np.log(_osborne(Mk)[:, 1:])
        ub = _sigma_max(Mk, x)
        if x0 is not None:
            u0 = _sigma_max(Mk, x0)
            use = u0 < ub
            ub[use], x[use] = u0[use], x0[use]
        if m == 1:  # 1x1: ub = lb = |M|
            return Mk, ub, x, ub.copy()
        # Both bounds where the upper one is highest first: their lower bound is a floor that settles
        # most other frequencies at once (an upper bound below it cannot hold the peak).  Elsewhere the
        # lower bound is left at 0 (valid: mu >= 0).
        lb = np.zeros(wk.size)
        for top in (np.argsort(ub)[-_FIRST_REFINED:], None):
            if top is None:
                top = np.flatnonzero((ub >= (1.0 - 1e-12) * floor) & (lb == 0.0))
            ub[top], x[top], lb[top] = _refine(Mk[top], x[top], floor)
            floor = max(floor, float(lb.max()))
        return Mk, ub, x, lb

    Mw, ub, x_log, lb = bounds(w)
    parts = [(w, Mw, ub, x_log, lb)]
    # Zoom on the three highest local maxima: two rounds of 33 points between the best point's neighbours.
    peaks = [k for k in range(w.size) if (k == 0 or ub[k] >= ub[k - 1]) and (k == w.size - 1 or ub[k] >= ub[k + 1])]
    for k in sorted(peaks, key=lambda k: -ub[k])[:3]:
        lo = w[k - 1] if k > 0 else w[k]
        hi = w[k + 1] if k < w.size - 1 and fin[k + 1] else w[k]
        x0 = x_log[k]
        for _ in range(2):
            if not (fin[k] and hi > lo):
                break
            wz = np.linspace(lo, hi, 33)
            part = bounds(wz, np.repeat(x0[None], wz.size, axis=0), float(lb.max()))
            parts.append((wz, *part))
            j = int(np.argmax(part[1]))
            lo, hi, x0 = wz[max(j - 1, 0)], wz[min(j + 1, wz.size - 1)], part[2][j]
    w_all, M_all, ub_all, x_all, lb_all = (np.concatenate(c) for c in zip(*parts, strict=True))
    best_lb = float(lb_all.max())
    # Where the bounds have not met (a non-smooth optimum, or a gap of mu): polish the highest upper bounds
    # (Nelder-Mead) until the highest one left is a polished one or meets the best lower bound.
    polished = np.zeros(w_all.size, dtype=bool)
    for _ in range(5):
        k = int(np.argmax(ub_all))
        if m == 1 or polished[k] or ub_all[k] <= best_lb * (1.0 + MU_GAP):
            break
        ub_all[k], x_all[k] = _mu_upper(M_all[k], x_all[k])
        polished[k] = True
    k_ub = int(np.argmax(ub_all))
    best_ub, best_w = float(ub_all[k_ub]), float(w_all[k_ub])
    if best_lb < best_ub / (1.0 + MU_GAP):  # local search on the phases where the bounds peak
        for k in {k_ub, int(np.argmax(lb_all))}:
            dk = np.exp(np.concatenate([[0.0], x_all[k]]))[None, :]
            best_lb = max(best_lb, _mu_lower(M_all[k], _aligned_phases(M_all[k][None], dk)[0]))
    alpha = 1.0 / best_ub
    return {
        "alpha": alpha,
        "alpha_upper": 1.0 / best_lb,
        "gain_margin_db": disk_gain_margin_db(alpha),
        "phase_margin_deg": disk_phase_margin_deg(alpha),
        "omega_rad_s": best_w,
    }


def disk_gain_margin_db(alpha: float) -> float:
    """Symmetric disk's gain margin ``20 log10((2 + alpha) / (2 - alpha))``, dB (inf for alpha >= 2)."""
    return math.inf if alpha >= 2.0 else 20.0 * math.log10((2.0 + alpha) / (2.0 - alpha))


def disk_phase_margin_deg(alpha: float) -> float:
    """Symmetric disk's phase margin ``2 atan(alpha / 2)``, degrees."""
    return math.degrees(2.0 * math.atan(alpha / 2.0))


# --------------------------------------------------------------------------------------------------
# Scan then bisect
# --------------------------------------------------------------------------------------------------


def first_instability(radius: Callable[[float], float], start: float, stop: float, step: float, tol: float) -> float:
    """Smallest x in ``[start, stop]`` at which ``radius(x) >= 1`` (unstable), to within tol.

    Scans ``start, start + step, ..., stop`` and bisects the first bracket (stable, unstable); a NaN
    radius counts as unstable.  Assumes one stable-to-unstable change inside a bracket: an
    instability window narrower than ``step`` can be missed.

    Parameters
    ----------
    radius : callable
        ``radius(x) -> float``: a closed-loop stability measure, e.g. the spectral radius of a
        discrete closed loop re-discretised with an extra delay x (s).
    start, stop : float
        Search interval, ``start <= stop``.
    step : float
        Scan step, > 0.
    tol : float
        Bisection tolerance on x, > 0.

    Returns
    -------
    float
        An x with ``radius(x) >= 1`` within tol above the last stable x found (``start`` if unstable
        already there); ``inf`` if stable at every scanned point.
    """
    vals = {"start": start, "stop": stop, "step": step, "tol": tol}
    for name, v in vals.items():
        if not isinstance(v, (int, float, np.floating, np.integer)) or not math.isfinite(v):
            raise ValueError(f"{name}: expected a finite number, got {v!r}")
    if stop < start:
        raise ValueError(f"stop: must be >= start ({stop} < {start})")
    if step <= 0.0:
        raise ValueError(f"step: must be > 0, got {step}")
    if tol <= 0.0:
        raise ValueError(f"tol: must be > 0, got {tol}")
    if not callable(radius):
        raise ValueError("radius: expected a callable radius(x) -> float")

    def unstable(x: float) -> bool:
        return not float(radius(x)) < 1.0  # NaN: unstable

    n = math.ceil((stop - start) / step - 1e-12)
    prev = None
    for j in range(n + 1):
        x = min(start + j * step, stop)
        if unstable(x):
            if prev is None:
                return float(x)
            lo, hi = prev, x
            while hi - lo > tol:
                mid = 0.5 * (lo + hi)
                lo, hi = (lo, mid) if unstable(mid) else (mid, hi)
            return float(hi)
        prev = x
    return math.inf
