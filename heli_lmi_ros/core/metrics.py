"""Tracking figures of one channel: step metrics of the last step and error integrals over the run."""

from __future__ import annotations

import math

import numpy as np
from scipy.integrate import trapezoid
from scipy.optimize import minimize_scalar

#: Largest time shift considered by :func:`lag`, s.
MAX_LAG = 5.0


def step_metrics(
    t: np.ndarray, y: np.ndarray, target: np.ndarray, t_step: float, band: float = 0.02
) -> dict[str, float]:
    """Overshoot (% of the step), 2 % settling time after the step (s) and final error of one channel."""
    after = t >= t_step
    step = target[-1] - y[after][0]
    final_err = float(target[-1] - y[-1])
    if abs(step) < 1e-12:
        return {"overshoot_pct": 0.0, "settling_time_s": 0.0, "final_error": final_err}
    e = (y[after] - target[-1]) / step
    overshoot = max(0.0, float(np.max(e)) * 100.0)
    outside = np.nonzero(np.abs(e) > band)[0]
    ta = t[after]
    settle = (
        0.0 if outside.size == 0 else (float(ta[outside[-1] + 1] - t_step) if outside[-1] + 1 < ta.size else math.inf)
    )
    return {"overshoot_pct": overshoot, "settling_time_s": settle, "final_error": final_err}


def step_size(target: np.ndarray) -> float:
    """Largest target change of the run (from trim, 0, on): the normaliser c of the error figures."""
    return float(np.abs(np.diff(np.concatenate([[0.0], target]))).max())


def lag(t: np.ndarray, y: np.ndarray, r: np.ndarray) -> float:
    """Time shift tau in [0, MAX_LAG] s minimising ``int (y(t) - r(t - tau))^2 dt`` (r held at r[0] before t[0])."""

    def mismatch(tau: float) -> float:
        return float(trapezoid((y - np.interp(t - tau, t, r)) ** 2, t))

    res = minimize_scalar(mismatch, bounds=(0.0, MAX_LAG), method="bounded", options={"xatol": 1e-4})
    return float(res.x)


def error_metrics(t: np.ndarray, y: np.ndarray, r: np.ndarray, target: np.ndarray) -> dict[str, float]:
    """``int e^2 dt / c^2`` (s), ``max |e| / c`` and the lag (s) of ``e = r - y``, c = :func:`step_size`.

    The normalised figures are nan when the channel has no step (c = 0).
    """
    e = r - y
    c = step_size(target)
    norm = c if c > 0.0 else math.nan
    return {
        "ise_norm_s": float(trapezoid(e**2, t)) / norm**2,
        "peak_error_norm": float(np.abs(e).max()) / norm,
        "lag_s": lag(t, y, r) if c > 0.0 else math.nan,
    }


def channel_metrics(t: np.ndarray, y: np.ndarray, r: np.ndarray, target: np.ndarray, t_step: float) -> dict[str, float]:
    """:func:`step_metrics` of the step at ``t_step`` and :func:`error_metrics` over the run, one mapping."""
    return {**step_metrics(t, y, target, t_step), **error_metrics(t, y, r, target)}


def number_text(v: float | str, spec: str) -> str:
    """Format a JSON-ready number (where inf and nan are strings) with the format ``spec``."""
    return format(v, spec) if isinstance(v, (int, float)) else str(v)
