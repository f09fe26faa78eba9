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

Open-loop poles on the stability boundary are fine; frequencies are always evaluated on closed-loop
realisations or away from the boundary poles, so nothing divides by zero at ``w = 0``.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any

import numpy as np
from scipy.linalg import eigvals as generalized_eigvals
from scipy.optimize import brentq, minimize

#: Relative step either side of a candidate critical gain at which the eigenvalues must show the
#: change from stable to unstable.
CONFIRM_STEP = 1e-6
#: Loop gains sampled (log-spaced, each side of 1) besides the candidates: an instability there that
#: no candidate explains is located by bisection on the eigenvalues.  Stability is not searched past
#: a gain change of ``10 ** GAIN_SAMPLE_DECADES`` unless a phase crossover points there.
GAIN_SAMPLE_DECADES = 6
#: Relative accuracy of a critical gain found by bisection on the eigenvalues.
BISECT_RTOL = 1e-10
#: Points of the log-spaced base frequency grid.
GRID_POINTS = 1500


# --------------------------------------------------------------------------------------------------
# Input checks and small helpers
# --------------------------------------------------------------------------------------------------


def _real_matrix(x: Any, name: str) -> np.ndarray:
    """``x`` as a finite real 2-D float array, or ValueError naming ``name``."""
    try:
        a = np.asarray(x)
    except Exception as exc:  # noqa: B902 - any failure to convert is a bad argument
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
    """Validated ``(A, B, C, D, Ts)`` of a square return ratio; ValueError naming the bad argument."""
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


def _is_stable(A: np.ndarray, Ts: float) -> bool:
    """Schur (``Ts > 0``) or Hurwitz (``Ts == 0``) test of A, by its eigenvalues."""
    ev = np.linalg.eigvals(A)
    if not np.all(np.isfinite(ev)):
        return False
    return bool(np.abs(ev).max() < 1.0) if Ts > 0.0 else bool(ev.real.max() < 0.0)


def _boundary_frequency(A: np.ndarray, Ts: float) -> float:
    """Frequency (rad/s) of A's eigenvalue closest to instability (the crossing one at a critical gain)."""
    ev = np.linalg.eigvals(A)
    if Ts > 0.0:
        e = ev[int(np.argmax(np.abs(ev)))]
        return abs(math.atan2(e.imag, e.real)) / Ts
    e = ev[int(np.argmax(ev.real))]
    return abs(float(e.imag))


def _points(w: np.ndarray, Ts: float) -> np.ndarray:
    """Evaluation points ``exp(j w Ts)`` or ``j w`` of the frequencies w (rad/s)."""
    return np.exp(1j * w * Ts) if Ts > 0.0 else 1j * w


def _to_s(poles: np.ndarray, Ts: float) -> np.ndarray:
    """Continuous-time equivalents ``log(z) / Ts`` of discrete poles (``Ts > 0``); z = 0 is dropped."""
    if Ts == 0.0:
        return poles
    p = poles[np.abs(poles) > 1e-300]
    return np.log(p.astype(complex)) / Ts


def _resp(A: np.ndarray, B: np.ndarray, C: np.ndarray, D: np.ndarray, z: np.ndarray) -> np.ndarray:
    """Frequency response ``C (zI - A)^-1 B + D`` at the points z, shape (N, p, m); NaN where singular."""
    n = A.shape[0]
    out = np.empty((z.size, C.shape[0], B.shape[1]), dtype=complex)
    eye = np.eye(n)
    chunk = max(1, 2**20 // (n * n))  # bound the stacked (chunk, n, n) systems to ~16 MB
    for k0 in range(0, z.size, chunk):
        zk = z[k0 : k0 + chunk]
        M = zk[:, None, None] * eye - A
        try:
            X = np.linalg.solve(M, np.broadcast_to(B, (zk.size, *B.shape)))
            out[k0 : k0 + zk.size] = C @ X + D
        except np.linalg.LinAlgError:  # a point exactly on a pole: evaluate one by one
            for j, zj in enumerate(zk):
                try:
                    out[k0 + j] = C @ np.linalg.solve(zj * eye - A, B) + D
                except np.linalg.LinAlgError:
                    out[k0 + j] = np.nan
    return out


def _frequency_grid(s_roots: np.ndarray, Ts: float, points: int = GRID_POINTS) -> np.ndarray:
    """Dense positive frequency grid (rad/s), excluding 0 and ``pi/Ts``, shape (N,).

    Log-spaced over the decades of the roots (poles and zeros, continuous equivalents ``s``), plus a
    cluster around every complex root, ``w0 + sigma sinh(t)`` with ``sigma = max(|Re s|, 1e-6 w0)``:
    a lightly damped root turns the phase by 180 degrees within a few ``sigma`` of ``w0``.
    """
    mag = np.abs(s_roots[np.isfinite(s_roots)])
    mag = mag[mag > 1e-9]
    w_hi = math.pi / Ts if Ts > 0.0 else 1e3 * max(1.0, float(mag.max()) if mag.size else 1.0)
    w_lo = 1e-3 * float(mag.min()) if mag.size else 1e-3
    w_lo = min(max(w_lo, 1e-9 * w_hi), 1e-3 * w_hi)
    grid = [np.logspace(math.log10(w_lo), math.log10(w_hi), points)]
    t = np.sinh(np.linspace(-7.0, 7.0, 121))
    for r in s_roots[np.isfinite(s_roots)]:
        w0 = abs(float(r.imag))
        if w0 > 0.0:
            grid.append(w0 + max(abs(float(r.real)), 1e-6 * w0) * t)
    w = np.unique(np.concatenate(grid))
    return w[(w > 0.0) & (w < w_hi * (1.0 - 1e-12))]


# --------------------------------------------------------------------------------------------------
# Loop-at-a-time margins
# --------------------------------------------------------------------------------------------------


def _gain_closed_loop(A: np.ndarray, B: np.ndarray, C: np.ndarray, D: np.ndarray, i: int, k: float) -> np.ndarray:
    """``A - B (I + K D)^-1 K C`` with ``K = I`` but ``K_ii = k``: all loops closed, gain k on channel i."""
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
    z = generalized_eigvals(P, Q)
    return z[np.isfinite(z)]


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
    if up:
        samples = np.logspace(0.0, GAIN_SAMPLE_DECADES, 12 * GAIN_SAMPLE_DECADES + 1)[1:]
        cands = [(c, w) for c, w in candidates if c > 1.0]
    else:
        samples = np.logspace(0.0, -GAIN_SAMPLE_DECADES, 12 * GAIN_SAMPLE_DECADES + 1)[1:]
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
    other m-1 channels.  A gain k on channel i (all else nominal) gives the closed-loop matrix
    ``A - B (I + K D)^-1 K C``, ``K = diag(1, .., k, .., 1)``; a gain margin is the k nearest to 1,
    above or below, at which its eigenvalues become unstable.  Candidate critical gains are
    ``k = -1 / L_i(w)`` at the phase crossovers (``Im L_i = 0``, ``Re L_i < 0``), including ``w = 0``,
    ``w = pi/Ts`` (discrete) and ``w = inf`` (continuous, ``k = -1/d_i``), found on a dense grid and
    refined by brentq; each is confirmed by the eigenvalues at ``k (1 -+ 1e-6)``.  Gains between
    the candidates are sampled too (log-spaced, 6 decades each side), and a loss of stability that
    no candidate explains is bisected on the eigenvalues (relative accuracy 1e-10).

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
        nominal_ok = _is_stable(_gain_closed_loop(A, B, C, D, 0, 1.0), Ts)
    except np.linalg.LinAlgError:
        nominal_ok = False
    if not nominal_ok:
        raise ValueError("A, B, C, D: the nominal closed loop A - B (I + D)^-1 C is not stable")
    w_top = math.pi / Ts if Ts > 0.0 else math.inf
    out = []
    for i in range(m):
        Ai, bi, ci, di = _channel(A, B, C, D, i)

        def L(w: float, Ai: np.ndarray = Ai, bi: np.ndarray = bi, ci: np.ndarray = ci, di: float = di) -> complex:
            return complex(_resp(Ai, bi, ci, np.array([[di]]), _points(np.array([w]), Ts))[0, 0, 0])

        roots = np.concatenate([np.linalg.eigvals(Ai), np.linalg.eigvals(A - B @ np.linalg.solve(np.eye(m) + D, C))])
        roots = np.concatenate([roots, _siso_zeros(Ai, bi, ci, di)])
        w = _frequency_grid(_to_s(roots, Ts), Ts)
        Lw = _resp(Ai, bi, ci, np.array([[di]]), _points(w, Ts))[:, 0, 0]
        ok = np.isfinite(Lw)

        # Phase crossovers: candidates k = -1 / Re L where Im L = 0 and Re L < 0 (so k > 0).
        cand: list[tuple[float, float]] = []
        ends = [0.0] + ([w_top] if Ts > 0.0 else [])
        for we in ends:  # L is real there; singular (a boundary pole) means |L| = inf: no finite k
            M = _points(np.array([we]), Ts)[0] * np.eye(Ai.shape[0]) - Ai
            if np.linalg.cond(M) < 1e12:
                Le = L(we)
                if Le.real < 0.0:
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
                wc = brentq(lambda x: L(x).imag, w[j], w[j + 1], xtol=1e-15 * w[j], rtol=4 * np.finfo(float).eps)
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
            wc = (
                float(w[j])
                if g[j] == 0.0
                else brentq(
                    lambda x: math.log(abs(L(x))), w[j], w[j + 1], xtol=1e-15 * w[j], rtol=4 * np.finfo(float).eps
                )
            )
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


def _osborne(M: np.ndarray, sweeps: int = 30) -> np.ndarray:
    """Osborne balancing scalings ``d`` (N, m) of the stacked matrices M (N, m, m), ``d_0 = 1``.

    Balances the off-diagonal row and column 2-norms of ``|D M D^-1|``: a cheap, near-optimal start of
    the D-scaling bound (exact for m = 2 up to the diagonal's influence).
    """
    N, m, _ = M.shape
    absM = np.abs(M)
    absM[:, np.arange(m), np.arange(m)] = 0.0
    d = np.ones((N, m))
    for _ in range(sweeps):
        for i in range(m):
            X = absM * d[:, :, None] / d[:, None, :]
            r = np.sqrt(np.sum(X[:, i, :] ** 2, axis=1))
            c = np.sqrt(np.sum(X[:, :, i] ** 2, axis=1))
            f = np.where((r > 0.0) & (c > 0.0), np.sqrt(np.where(r > 0.0, c, 1.0) / np.where(r > 0.0, r, 1.0)), 1.0)
            d[:, i] *= f
    return d / d[:, :1]


def _scaled(M: np.ndarray, x: np.ndarray) -> np.ndarray:
    """``D M D^-1`` with ``D = diag(1, exp(x))`` for stacked M (N, m, m) and x (N, m-1)."""
    d = np.exp(np.concatenate([np.zeros((x.shape[0], 1)), x], axis=1))
    return M * d[:, :, None] / d[:, None, :]


def _descend(M: np.ndarray, x: np.ndarray, iters: int = 60) -> tuple[np.ndarray, np.ndarray]:
    """D-scaling upper bound of mu (diagonal complex structure) for stacked M (N, m, m), from log-scalings x (N, m-1).

    ``log sigma_max(e^X M e^-X)`` is convex in the diagonal X (Sezginer and Overton 1990) with gradient
    ``|u_i|^2 - |v_i|^2`` (top singular pair) where the top singular value is simple: a batched descent
    with a step per frequency, grown on success and halved on failure.  Every D gives a valid upper bound,
    so the result (the best iterate) is one whatever the descent's accuracy.

    Returns
    -------
    ub : ndarray, shape (N,)
        ``sigma_max(D M D^-1)`` at the best D found.
    x : ndarray, shape (N, m-1)
        Its log-scalings.
    """
    x = x.copy()
    U, s, Vh = np.linalg.svd(_scaled(M, x))
    if M.shape[1] == 1:
        return s[:, 0], x
    eta = np.ones(M.shape[0])
    act = np.arange(M.shape[0])  # frequencies still descending
    for _ in range(iters):
        g = np.abs(U[act, 1:, 0]) ** 2 - np.abs(Vh[act, 0, 1:]) ** 2
        xt = x[act] - eta[act, None] * g
        Ut, st, Vht = np.linalg.svd(_scaled(M[act], xt))
        better = st[:, 0] < s[act, 0]
        idx = act[better]
        x[idx], U[idx], s[idx], Vh[idx] = xt[better], Ut[better], st[better], Vht[better]
        eta[act] = np.where(better, 1.5 * eta[act], 0.5 * eta[act])
        act = act[eta[act] > 1e-7]  # a step this small changes sigma by ~1e-14 relative where smooth
        if act.size == 0:
            break
    return s[:, 0], x


def _mu_upper(M: np.ndarray, x0: np.ndarray) -> tuple[float, np.ndarray]:
    """D-scaling upper bound of mu of one M (m, m): Nelder-Mead on ``log D`` from x0 (m-1,), after the descent.

    The non-smooth optimum (coalescing top singular values) stalls a gradient method; Nelder-Mead
    polishes it.  The result is never above the start's.
    """
    ub, x = _descend(M[None], x0[None])
    f0, x0 = float(ub[0]), x[0]
    if M.shape[0] == 1:
        return f0, x0

    def f(x: np.ndarray) -> float:
        return float(np.linalg.norm(_scaled(M[None], x[None])[0], 2))

    simplex = np.vstack([x0, x0 + 1e-3 * np.eye(x0.size)])
    res = minimize(
        f,
        x0,
        method="Nelder-Mead",
        options={"xatol": 1e-8, "fatol": 1e-14 * f0, "maxiter": 200 * M.shape[0], "initial_simplex": simplex},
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
    """Realisation of ``S = (I + L)^-1``; its state matrix is the (stable) closed loop, so S is finite on the boundary."""
    m = D.shape[0]
    Ds = np.linalg.inv(np.eye(m) + D)
    return A - B @ Ds @ C, B @ Ds, -Ds @ C, Ds


def disk_margin(A: Any, B: Any, C: Any, D: Any, Ts: float, omega: Any = None) -> dict[str, float]:
    """Multiloop symmetric disk margin (skew 0): simultaneous, independent perturbations of every channel.

    ``alpha_max = 1 / sup_w mu_Delta(S - I/2)``, ``S = (I + L)^-1``, Delta diagonal complex (Seiler,
    Packard and Gahinet 2020): every channel may carry at once any gain and phase
    ``f_i = (2 + delta_i) / (2 - delta_i)``, ``|delta_i| < alpha``, without losing stability.
    At each frequency mu lies between the D-scaling upper bound ``min_D sigma_max(D M D^-1)`` (Osborne
    balancing everywhere, then Nelder-Mead on ``log D`` wherever the bound could be the peak) and the
    lower bound ``max_Q rho(Q M)`` over diagonal unitary Q (from the top singular vectors, then a
    local search).  The peak is refined by a bounded scalar search between its grid neighbours.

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
    if not _is_stable(As, Ts):
        raise ValueError("A, B, C, D: the nominal closed loop A - B (I + D)^-1 C is not stable")
    w_top = math.pi / Ts if Ts > 0.0 else math.inf
    if omega is None:
        roots = np.concatenate([np.linalg.eigvals(As), np.linalg.eigvals(A)])
        w = np.concatenate([[0.0], _frequency_grid(_to_s(roots, Ts), Ts), [w_top]])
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
    eye = np.eye(m)
    fin = np.isfinite(w)

    def Mat(wk: np.ndarray) -> np.ndarray:
        """``S - I/2`` at the frequencies wk, shape (N, m, m); ``w = inf`` is the feedthrough's limit."""
        out = np.empty((wk.size, m, m), dtype=complex)
        f = np.isfinite(wk)
        out[f] = _resp(As, Bs, Cs, Ds, _points(wk[f], Ts)) - eye / 2.0
        out[~f] = Ds - eye / 2.0
        return out

    def lower(Mk: np.ndarray, x: np.ndarray) -> np.ndarray:
        """Aligned-phase lower bound of mu at the scalings x, shape (N,)."""
        d = np.exp(np.concatenate([np.zeros((x.shape[0], 1)), x], axis=1))
        return np.abs(np.linalg.eigvals(_aligned_phases(Mk, d)[:, :, None] * Mk)).max(axis=1)

    def bounds(wk: np.ndarray, x0: np.ndarray | None = None, floor: float = 0.0) -> tuple[np.ndarray, ...]:
        """``(M, ub, x, lb)`` at the frequencies wk: the D bound from x0 (default Osborne's), descended only
        where it could hold the peak (no lower than the best lower bound, or floor), and the lower bound."""
        Mk = Mat(wk)
        x = np.log(_osborne(Mk)[:, 1:]) if x0 is None else x0.copy()
        ub = np.linalg.norm(_scaled(Mk, x), ord=2, axis=(1, 2))
        lb = lower(Mk, x)
        top = ub >= (1.0 - 1e-12) * max(floor, float(lb.max()))
        if not top.any():
            return Mk, ub, x, lb
        ub[top], x[top] = _descend(Mk[top], x[top])
        lb[top] = np.maximum(lb[top], lower(Mk[top], x[top]))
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
    # Polish the highest upper bounds (Nelder-Mead) until the highest one left is a polished one.
    polished = np.zeros(w_all.size, dtype=bool)
    for _ in range(10):
        k = int(np.argmax(ub_all))
        if polished[k]:
            break
        ub_all[k], x_all[k] = _mu_upper(M_all[k], x_all[k])
        polished[k] = True
    k_ub = int(np.argmax(ub_all))
    best_ub, best_w = float(ub_all[k_ub]), float(w_all[k_ub])
    best_lb = float(lb_all.max())
    for k in {k_ub, int(np.argmax(lb_all))}:  # local search on the phases where the bounds peak
        dk = np.exp(np.concatenate([[0.0], x_all[k]]))[None, :]
        best_lb = max(best_lb, _mu_lower(M_all[k], _aligned_phases(M_all[k][None], dk)[0]))
    best_lb = min(best_lb, best_ub)  # both bound the same mu; guard the last rounding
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
