"""The margin search of the designs on the loop that flies: the largest integral weight whose K meets the margins."""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any

import numpy as np

from heli_lmi_ros.certify import flying
from heli_lmi_ros.design.tracking import SampledStateFeedback

#: What the estimates of the margin search must clear beyond the requirements (gain dB, phase deg,
#: disk dB): the grid estimates are not the certificates, which decide afterwards.
SEARCH_BUFFER = (1.0, 3.0, 0.5)
#: Bisection steps on log q of the margin search, and its bracket's step.
SEARCH_BISECTIONS, SEARCH_STEP = 4, math.log(3.0)


def meets_margins(spec: flying.FlyingSpec, K: np.ndarray, C_t: np.ndarray) -> bool:
    """Whether the margin estimates of K (:func:`flying.margin_estimates`) clear the requirements with SEARCH_BUFFER."""
    req, (b_g, b_p, b_d) = spec.requirements, SEARCH_BUFFER
    e = flying.margin_estimates(spec, K, C_t)
    return (
        e["gain_up_db"] >= req.gain_db + b_g
        and e["gain_down_db"] <= -req.gain_db - b_g
        and e["phase_deg"] >= req.phase_deg + b_p
        and e["disk_gain_db"] >= req.disk_gain_db + b_d
        and e["rho_at_delay"] < 1.0
    )


def margin_weight(
    lmi: SampledStateFeedback, ok: Callable[[np.ndarray], bool], q0: float, q_range: tuple[float, float]
) -> tuple[float, np.ndarray, Any, str, int] | None:
    """Find the largest stage-1 integral weight q in ``q_range`` (to a bisection's resolution) whose K is ``ok``.

    The integral weight is the loop gain the margins pay for; the FIR feedforward then does the tracking,
    nearly independently of q.  Brackets from ``q0`` in steps of SEARCH_STEP on log q, then bisects.

    Returns
    -------
    (q, K, P, stage-1 status, solves), or None if no q in range gives an acceptable K.
    """
    seen: dict[float, tuple[np.ndarray | None, Any, str, bool]] = {}

    def good(log_q: float) -> bool:
        if log_q not in seen:
            K, P, status = lmi.solve(math.exp(log_q))
            seen[log_q] = (K, P, status, K is not None and ok(K))
        return seen[log_q][3]

    lo, hi = (math.log(v) for v in q_range)
    a = min(max(math.log(q0), lo), hi)
    up = good(a)
    b = a
    while lo < b < hi or b == a:  # walk until the verdict changes or the range ends
        b = min(max(b + (SEARCH_STEP if up else -SEARCH_STEP), lo), hi)
        if good(b) != up or b in (lo, hi):
            break
    if good(b) == up:  # no change in range: all good (take the top) or none
        best = hi if up else None
    else:
        g, f = (a, b) if up else (b, a)  # good, failing ends
        for _ in range(SEARCH_BISECTIONS):
            mid = 0.5 * (g + f)
            g, f = (mid, f) if good(mid) else (g, mid)
        best = g
    if best is None:
        return None
    K, P, status, _ = seen[best]
    return math.exp(best), K, P, status, len(seen)
