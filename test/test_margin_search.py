"""The sampled design's stage-1 Riccati gains and its margin search, without any SDP.

Referees: scipy's ``solve_discrete_are`` / the continuous Riccati residual on hand-built weights, a brute-force
grid of integral weights for :func:`margin_search.margin_weight`, the requirement arithmetic recomputed by hand for
:func:`margin_search.meets_margins`, and :func:`flying.margin_estimates` with the step set for :func:`lqi.flying_lqi`.
Every test builds its own design (nothing is solved): nothing is shared between tests.
"""

from __future__ import annotations

import math
import time
from dataclasses import replace

import numpy as np
import pytest
from scipy.linalg import solve_discrete_are

from heli_lmi_ros.certify import flying
from heli_lmi_ros.certify.flying import MarginRequirements
from heli_lmi_ros.certify.sampled import step_set
from heli_lmi_ros.design import lqi
from heli_lmi_ros.design.lqi import SampledLQI, flying_lqi, lqi_gain
from heli_lmi_ros.design.margin_search import margin_weight, meets_margins
from heli_lmi_ros.design.tracking import SampledStateFeedback
from heli_lmi_ros.model.actuators import IDEAL_PARAMS
from heli_lmi_ros.pipeline import build_design
from heli_lmi_ros.settings import validate

#: The search's buffers over the requirements (gain, phase, disk; dB, deg, dB), from the design's documentation.
BUFFER_GAIN, BUFFER_PHASE, BUFFER_DISK = 1.0, 3.0, 0.5
#: The search's bracket walk on q: steps of a factor 3; the bracket [q0, first changed verdict] is then
#: bisected 4 times, so its final width is the walk's length / 16 on log q.
STEP, BISECTIONS = 3.0, 4
#: Relative agreement of two DARE solutions from the same weights built by two float paths (a few eps apart):
#: the DARE's relative condition here is about 1e3 (4e-13 seen); 1e-9 is 1e7 eps, far below the 1e-3 and
#: more that any wrong weight, scale or discount moves the gains.
RICCATI_RTOL = 1e-9


def _design():
    """The default design problem: the sampled design model of the loop that flies (nothing is solved)."""
    return build_design(validate({}))


def _C_t(design) -> np.ndarray:
    return design.system.C_t[:, : design.model.A.shape[0]]


def _dlqr(A: np.ndarray, B: np.ndarray, Q: np.ndarray, R: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Discrete LQR gain ``u = K x`` and Riccati solution (scipy), the referee of both stage-1 solvers."""
    P = solve_discrete_are(A, B, Q, R)
    return -np.linalg.inv(R + B.T @ P @ B) @ B.T @ P @ A, P


def _close(K: np.ndarray, ref: np.ndarray) -> bool:
    return float(np.linalg.norm(K - ref)) <= RICCATI_RTOL * float(np.linalg.norm(ref))


def _spd(rng: np.random.Generator, p: int) -> np.ndarray:
    """A full (non-diagonal) symmetric positive definite tracking weight R."""
    M = rng.normal(size=(p, p))
    return M @ M.T + p * np.eye(p)


@pytest.mark.parametrize(
    ("decay", "weight", "q"),
    [(1.0, None, 3.0), (0.0, 7.0, [0.5, 2.0, 4.0, 1.0])],
)
def test_sampled_state_feedback_is_the_discounted_dlqr(rng, decay, weight, q):
    """Stage 1 on the sampled model: the LQR of (A/rho, B/rho), rho = e^{-alpha Ts}, with z's weights.

    A full R (its Cholesky factor's side matters with per-channel q) and a scalar control weight (broadcast).
    """
    design = _design()
    sys = design.system
    cfg = replace(design.tracking, decay_rate=decay)
    if weight is not None:
        cfg = replace(cfg, control_weight=weight)
    R = _spd(rng, sys.p)
    n, p = sys.n, sys.p
    U = np.linalg.cholesky(R).T  # R = U^T U, U upper
    E = np.zeros((p, n + p))
    E[:, n:] = np.eye(p)
    T = np.zeros((p, n + p))
    T[:, :n] = sys.C_t
    qv = np.broadcast_to(np.asarray(q, dtype=float), (p,))
    Q = sys.Ts * (T.T @ R @ T + E.T @ U.T @ np.diag(qv**2) @ U @ E)
    Ru = sys.Ts * np.diag(np.broadcast_to(np.asarray(cfg.control_weight, dtype=float) ** 2, (sys.m,)))
    rho = math.exp(-decay * sys.Ts)
    K_ref, P_ref = _dlqr(sys.A_a / rho, sys.B2 / rho, Q, Ru)
    K, P, status = SampledStateFeedback(sys, R, cfg).solve(np.asarray(q) if isinstance(q, list) else q)
    assert status == "riccati"
    assert _close(K, K_ref) and _close(P, P_ref)
    # the discount: the closed loop decays at least at rho per period
    assert np.abs(np.linalg.eigvals(sys.A_a + sys.B2 @ K)).max() < rho


@pytest.mark.parametrize("solver", ["state_feedback", "lqi"])
def test_a_riccati_failure_is_reported_not_raised(solver):
    """A non-finite weight: scipy refuses it (ValueError), and the solver returns (None, None, reason)."""
    design = _design()
    if solver == "lqi":
        s = SampledLQI(design.system, design.model.A.shape[0])
    else:
        s = SampledStateFeedback(design.system, design.R, design.tracking)
    K, P, status = s.solve(math.nan)
    assert K is None and P is None and status.startswith("riccati_failed: ")
    assert len(status) > len("riccati_failed: ")  # scipy's message follows


@pytest.mark.parametrize(("weight", "state_weight"), [(0.3, None), (50.0, 0.02)])
def test_sampled_lqi_weighs_the_plant_and_the_integrals_only(weight, state_weight):
    """``sum Ts (x^T Q x + |u|^2)``: state_weight (default 1e-3) on the plant, none on servo and delay states."""
    design = _design()
    sys, n_plant = design.system, design.model.A.shape[0]
    assert sys.n > n_plant  # the servo and delay states are there to leave unweighted
    sw = 1e-3 if state_weight is None else state_weight
    diag = np.concatenate([np.full(n_plant, sw), np.zeros(sys.n - n_plant), np.full(sys.p, weight)])
    K_ref, P_ref = _dlqr(sys.A_a, sys.B2, sys.Ts * np.diag(diag), sys.Ts * np.eye(sys.m))
    s = SampledLQI(sys, n_plant) if state_weight is None else SampledLQI(sys, n_plant, state_weight)
    K, P, status = s.solve(weight)
    assert status == "riccati"
    assert _close(K, K_ref) and _close(P, P_ref)
    assert np.abs(np.linalg.eigvals(sys.A_a + sys.B2 @ K)).max() < 1.0


@pytest.mark.parametrize(("weight", "state_weight"), [(10.0, None), (1e3, 0.5)])
def test_lqi_gain_solves_the_continuous_riccati_equation(weight, state_weight):
    """The residual of ``A^T P + P A - P B B^T P + Q`` on the continuous ideal-loop model, K = -B^T P stabilising."""
    sys = build_design(validate(IDEAL_PARAMS)).system
    assert sys.Ts == 0.0
    sw = 1e-3 if state_weight is None else state_weight
    K, P = lqi_gain(sys, weight) if state_weight is None else lqi_gain(sys, weight, state_weight)
    Q = np.diag(np.concatenate([np.full(sys.n, sw), np.full(sys.p, weight)]))
    A, B = sys.A_a, sys.B2
    res = A.T @ P + P @ A - P @ B @ B.T @ P + Q
    # each term's rounding is a few eps of its own size
    scale = 2 * np.linalg.norm(A.T @ P, 2) + np.linalg.norm(P @ B, 2) ** 2 + np.linalg.norm(Q, 2)
    assert np.abs(res).max() <= 1e-10 * scale
    np.testing.assert_array_equal(K, -B.T @ P)
    assert np.linalg.eigvals(A + B @ K).real.max() < 0.0


def _thresholds(req: MarginRequirements) -> dict[str, float]:
    """Each estimate's pass boundary, by hand: the requirement plus its search buffer (rho: strictly below 1)."""
    return {
        "gain_up_db": req.gain_db + BUFFER_GAIN,
        "gain_down_db": -req.gain_db - BUFFER_GAIN,
        "phase_deg": req.phase_deg + BUFFER_PHASE,
        "disk_gain_db": req.disk_gain_db + BUFFER_DISK,
        "rho_at_delay": 1.0,
    }


#: Which way a value may move from its boundary and still pass.
_SAFE_SIDE = {"gain_up_db": 1.0, "gain_down_db": -1.0, "phase_deg": 1.0, "disk_gain_db": 1.0, "rho_at_delay": -1.0}


@pytest.mark.parametrize("key", sorted(_SAFE_SIDE))
def test_meets_margins_fails_one_ulp_past_each_boundary_alone(monkeypatch, key):
    """Every estimate at its boundary passes (rho: one ulp below 1); one ulp past it (rho: 1) fails alone.

    Distinct requirements (none equal, none the defaults), so no threshold can stand in for another.
    """
    design = _design()
    req = MarginRequirements(gain_db=5.0, phase_deg=40.0, disk_gain_db=7.5, delay=0.02)
    spec = replace(design.loop, requirements=req)
    bounds = _thresholds(req)
    edge = {k: (np.nextafter(1.0, 0.0) if k == "rho_at_delay" else v) for k, v in bounds.items()}
    C_t, K = _C_t(design), np.ones((4, 39))
    calls = []

    def estimates(spec_, K_, C_t_):
        calls.append((spec_, K_, C_t_))
        return dict(values)

    monkeypatch.setattr(flying, "margin_estimates", estimates)
    values = dict(edge)
    assert meets_margins(spec, K, C_t)
    assert calls[0][0] is spec and calls[0][1] is K and calls[0][2] is C_t
    values[key] = 1.0 if key == "rho_at_delay" else float(np.nextafter(edge[key], edge[key] - _SAFE_SIDE[key]))
    assert not meets_margins(spec, K, C_t)
    values[key] = edge[key] - _SAFE_SIDE[key]  # well past
    assert not meets_margins(spec, K, C_t)


@pytest.mark.parametrize("q", [0.3, 3.0, 30.0])
def test_meets_margins_is_the_estimates_against_the_buffered_requirements(q):
    """On real stage-1 gains: the verdict is the hand comparison of :func:`flying.margin_estimates`."""
    design = _design()
    spec, C_t = design.loop, _C_t(design)
    K, _, _ = SampledStateFeedback(design.system, design.R, design.tracking).solve(q)
    e, t = flying.margin_estimates(spec, K, C_t), _thresholds(spec.requirements)
    expected = all((e[k] - t[k]) * _SAFE_SIDE[k] >= 0.0 for k in t) and e["rho_at_delay"] < 1.0
    assert meets_margins(spec, K, C_t) == expected


def test_meets_margins_verdicts_on_real_gains_differ():
    """The real-gain test above sees both verdicts (q = 0.3 passes, 3 misses the phase buffer)."""
    design = _design()
    spec, C_t = design.loop, _C_t(design)
    solver = SampledStateFeedback(design.system, design.R, design.tracking)
    assert meets_margins(spec, solver.solve(0.3)[0], C_t)
    K3 = solver.solve(3.0)[0]
    e = flying.margin_estimates(spec, K3, C_t)
    assert e["phase_deg"] < spec.requirements.phase_deg + BUFFER_PHASE and not meets_margins(spec, K3, C_t)


class _Threshold:
    """A fake stage-1 solver: K = [[q]], P = [[-q]]; ``K is None`` (a failed solve) above ``broken``."""

    def __init__(self, broken: float = math.inf) -> None:
        self.broken, self.calls = broken, []

    def solve(self, q: float) -> tuple[np.ndarray | None, np.ndarray | None, str]:
        self.calls.append(q)
        if q >= self.broken:
            return None, None, "riccati_failed: fake"
        return np.array([[q]]), np.array([[-q]]), f"riccati {q!r}"


def _walk_length(q0: float, q_range: tuple[float, float], top: float) -> float:
    """Log-length of the bracket walk from q0 (clipped into the range) to the first q past ``top``, by hand."""
    lo, hi = math.log(q_range[0]), math.log(q_range[1])
    a, t, step = min(max(math.log(q0), lo), hi), math.log(top), math.log(STEP)
    if a <= t:  # good at the start: up to the first failing step (or the top of the range)
        return min(a + (math.floor((t - a) / step) + 1) * step, hi) - a
    return a - max(a - math.ceil((a - t) / step) * step, lo)


def _brute_force(good, q_range: tuple[float, float]) -> float | None:
    """The largest good q on a grid of 200001 log-spaced points over the range (None: no good point)."""
    grid = np.geomspace(*q_range, 200001)
    ok = np.array([good(q) for q in grid])
    return float(grid[np.flatnonzero(ok)[-1]]) if ok.any() else None


#: (q0, q_range, the largest good q, the solver's failure threshold) for the fake: bracketing up, down,
#: from outside the range, into either clipped end, through failed solves.
SEARCHES = [
    (3.0, (0.01, 100.0), 20.0, math.inf),
    (3.0, (0.01, 100.0), 0.5, math.inf),
    (3.0, (0.01, 100.0), 0.0105, math.inf),
    (3.0, (0.01, 100.0), 95.0, math.inf),
    (1e-5, (0.01, 100.0), 0.2, math.inf),
    (1e3, (0.01, 100.0), 7.0, math.inf),
    (0.01, (0.01, 100.0), 2.0, math.inf),
    (100.0, (0.01, 100.0), 0.1, math.inf),
    (1.0, (1e-4, 1e6), 4e4, math.inf),
    (3.0, (0.01, 100.0), math.inf, 8.0),
]


@pytest.mark.parametrize(("q0", "q_range", "top", "broken"), SEARCHES)
def test_margin_weight_finds_the_largest_good_weight_to_its_resolution(q0, q_range, top, broken):
    """Against a brute-force grid: the result is good and within the final bracket (walk / 16) of the largest."""
    lmi = _Threshold(broken)

    def ok(K: np.ndarray) -> bool:
        assert K is not None  # a failed solve is never judged
        return float(K[0, 0]) <= top

    found = margin_weight(lmi, ok, q0, q_range)
    best = _brute_force(lambda q: q < broken and q <= top, q_range)
    q, K, P, status, solves = found
    grid_step = (q_range[1] / q_range[0]) ** (1.0 / 200000)
    assert q_range[0] <= q * (1 + 1e-12) and q <= q_range[1] * (1 + 1e-12)
    assert q < broken and q <= top  # good
    resolution = math.exp(_walk_length(q0, q_range, min(top, broken)) / 2**BISECTIONS)
    assert best / resolution < q < best * grid_step
    # K, P and the status are the solver's at that very q
    assert float(K[0, 0]) == q and float(P[0, 0]) == -q and status == f"riccati {q!r}"
    # each weight solved once, and every solve counted
    assert len(set(lmi.calls)) == len(lmi.calls) == solves


@pytest.mark.parametrize("q0", [1e-3, 3.0, 1e3])
def test_margin_weight_of_all_good_takes_the_top_and_of_none_gives_none(q0):
    """No verdict change in range: all good gives the top of the range, none good gives None."""
    lmi = _Threshold()
    q, K, _, _, solves = margin_weight(lmi, lambda K: True, q0, (0.01, 100.0))
    assert q == pytest.approx(100.0, rel=1e-12) and K[0, 0] == pytest.approx(100.0, rel=1e-12)
    assert len(set(lmi.calls)) == len(lmi.calls) == solves
    # a walk in steps of 3 from q0 (clipped into the range) to the top: every step one solve
    start = min(max(q0, 0.01), 100.0)
    assert solves == 1 + math.ceil(math.log(100.0 / start) / math.log(3.0) - 1e-9)
    assert margin_weight(_Threshold(), lambda K: False, q0, (0.01, 100.0)) is None
    assert margin_weight(_Threshold(broken=0.0), lambda K: True, q0, (0.01, 100.0)) is None


def _lqi_ok(design, K: np.ndarray) -> bool:
    """The LQI's acceptance by hand: estimates past the buffered requirements, step set within the authority."""
    spec, C_t = design.loop, _C_t(design)
    e, t = flying.margin_estimates(spec, K, C_t), _thresholds(spec.requirements)
    if not (all((e[k] - t[k]) * _SAFE_SIDE[k] >= 0.0 for k in t) and e["rho_at_delay"] < 1.0):
        return False
    L = np.zeros((design.system.m, design.system.p))
    return float(step_set(spec.loop(K, L, C_t), design.R, design.omega, C_t).bound.max()) <= (
        design.tracking.authority_margin
    )


def _lqi_K(design, w: float) -> np.ndarray:
    sys, n_plant = design.system, design.model.A.shape[0]
    diag = np.concatenate([np.full(n_plant, 1e-3), np.zeros(sys.n - n_plant), np.full(sys.p, w)])
    return _dlqr(sys.A_a, sys.B2, sys.Ts * np.diag(diag), sys.Ts * np.eye(sys.m))[0]


def test_flying_lqi_is_the_largest_weight_with_the_margins_and_the_authority(monkeypatch):
    """Its K is the DARE's at its weight, which passes by hand; one final bracket more fails; every DARE counted.

    The walk starts at 1, fails there and goes down in factors of 3 to the first weight that passes (by hand);
    its length / 16 is the final bracket.  An authority equal to the found gain's bound keeps the same result.
    """
    design = _design()
    weights = []

    def counted(A, B, Q, R):
        weights.append(Q[-1, -1] / R[0, 0])  # Ts w / Ts
        return solve_discrete_are(A, B, Q, R)

    monkeypatch.setattr(lqi, "solve_discrete_are", counted)
    before = time.perf_counter()
    res = flying_lqi(design)
    elapsed = time.perf_counter() - before
    assert res.status == "optimal" and res.reason == "" and res.ok
    assert (res.mode, res.design, res.solver, res.solver_status) == ("lqi", "lqi", "scipy DARE", "riccati")
    assert res.solves == len(weights) == len(set(weights))
    assert 0.0 < res.solve_time_s <= elapsed
    assert res.decay_rate == 0.0 and res.authority_margin == design.tracking.authority_margin
    assert res.lags == (0,)
    np.testing.assert_array_equal(res.L, np.zeros((4, 4)))
    w = res.report["integral_weight"]
    assert _close(res.K, _lqi_K(design, w))
    assert _lqi_ok(design, res.K)
    assert not _lqi_ok(design, _lqi_K(design, 1.0))
    k = next(k for k in range(1, 9) if _lqi_ok(design, _lqi_K(design, STEP**-k)))  # 3^-8 > 1e-4: unclipped
    assert weights[: k + 1] == pytest.approx([STEP**-j for j in range(k + 1)], rel=1e-12)
    assert STEP**-k <= w < STEP ** (1 - k)
    # the failing end, a rounding of the bisection's mids above (1e-12 covers their few ulps on log q)
    assert not _lqi_ok(design, _lqi_K(design, w * STEP ** (k / 2**BISECTIONS) * (1 + 1e-12)))
    # the authority is inclusive: at exactly the found gain's bound the same weight passes again
    L = np.zeros((design.system.m, design.system.p))
    spec, C_t = design.loop, _C_t(design)
    used = float(step_set(spec.loop(res.K, L, C_t), design.R, design.omega, C_t).bound.max())
    again = flying_lqi(replace(design, tracking=replace(design.tracking, authority_margin=used)))
    assert again.report["integral_weight"] == w


def test_flying_lqi_without_a_weight_in_range_is_infeasible():
    """An authority nothing meets (1e-6 of full scale): no weight in range, INFEASIBLE with the range named."""
    design = _design()
    design = replace(design, tracking=replace(design.tracking, authority_margin=1e-6))
    res = flying_lqi(design)
    assert res.status == "infeasible" and not res.ok and res.K is None
    assert res.reason == "no LQI integral weight in (0.0001, 1000000.0) meets the margins and the authority"
    assert (res.mode, res.design) == ("lqi", "lqi")
