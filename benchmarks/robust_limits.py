"""How well any K of the tracking design's families can track nominally under the robust set's authority cones.

For a state feedback K, stage 2 of the tracking design (:func:`tracking_design.feedforward`) gives the L of
least nominal tracking cost under the authority cones of the nominal model and of every vertex of the
uncertainty set: the best nominal tracking that K allows while every vertex stays inside the authority
margin.  This script sweeps K over the design families and reports the paper scenario's nominal
``int e^2 dt / c^2`` per channel (the closed loop of ``heli-lmi campaign`` on the nominal model) as a
ratio to the nominal default design (``design: tracking``, packaged defaults):

1. one integral weight q for all channels, with control weight w_u and decay rate alpha of stage 1;
2. one integral weight per channel (:func:`tracking_design.per_channel_weights`, nominal stage 1);
3. the best of the q sweep with one group's bound set to 0, and with that group alone.

K comes from the nominal stage-1 LMI here (one SDP of 0.1 s instead of 25 s with the 64 vertices'
common X); ``--robust`` adds the certified robust design (``design: robust``) on the set and on the
set without the group whose removal helps most in section 3 (2-4 min each).

Run: python benchmarks/robust_limits.py [--config config/heli_lmi_robust.yaml] [--bounds 0.2] [--robust]
"""

from __future__ import annotations

import argparse
import dataclasses
import math
import os
import time
from collections.abc import Sequence
from typing import Any

import numpy as np

from heli_lmi_ros.certify.vertices import common_lyapunov
from heli_lmi_ros.design import tracking as td
from heli_lmi_ros.design.robust_checks import vertex_systems
from heli_lmi_ros.pipeline import Design, build_design, run_synthesis
from heli_lmi_ros.settings import load_config, validate
from heli_lmi_ros.sim import campaign
from heli_lmi_ros.sim.embedded import scenario_from


def paper_ise(params: dict[str, Any], design: Design, K: np.ndarray, L: np.ndarray) -> np.ndarray:
    """Nominal paper-scenario ``int (e_j / c_j)^2 dt`` per channel (s), shape (p,)."""
    spec = campaign.loop_spec(params, design, K, L, scenario_from(params, design.system.p))
    run = campaign.simulate_batch(design.model.A[None], design.model.B[None], spec)
    return campaign.batch_metrics(run, spec)["ise"][0]


class Cones:
    """Stage 2 under every vertex's cones for the K of the nominal stage-1 LMI at given settings."""

    def __init__(self, design: Design) -> None:
        self.design = design
        self.systems = [design.system, *vertex_systems(design.system, design.vertices)]
        self.u_max = design.tracking.authority_margin * (1.0 - td.GRID_MARGIN)
        self.lmis: dict[tuple[float, float], td.StateFeedbackLMI] = {}

    def gains(self, q: float | np.ndarray, w_u: float = 1.0, alpha: float = 1.0) -> tuple[Any, Any, float]:
        """(K, L, stage-2 cost) at integral weight(s) q; (None, None, inf) when a stage fails."""
        d = self.design
        cfg = dataclasses.replace(d.tracking, control_weight=w_u, decay_rate=alpha)
        if (w_u, alpha) not in self.lmis:  # one cvxpy problem per stage-1 setting, re-solved for each q
            self.lmis[w_u, alpha] = td.StateFeedbackLMI(d.system, d.R, cfg)
        cost, K, _, _, L = td.cone_limited_gains(self.lmis[w_u, alpha], q, self.systems, d.R, d.omega, cfg, self.u_max)
        return K, L, cost


def row(label: str, ise: np.ndarray, ref: np.ndarray, extra: str = "") -> str:
    """One table row: ratios per channel, their largest, the total."""
    ratio = ise / ref
    cells = " | ".join(f"{v:.2f}" for v in ratio)
    return f"| {label} | {cells} | {ratio.max():.2f} | {ise.sum() / ref.sum():.2f} | {extra} |"


def best_scalar(cones: Cones, qs: Sequence[float]) -> tuple[float, Any, Any]:
    """Return the q of ``qs`` with the least stage-2 cost, and its gains."""
    results = [(q, *cones.gains(q)) for q in qs]
    q, K, L, _ = min(results, key=lambda r: r[3])
    return q, K, L


def main() -> None:
    """Run the three sweeps and print their tables."""
    ap = argparse.ArgumentParser()
    ap.add_argument("--config", default="config/heli_lmi_robust.yaml")
    ap.add_argument(
        "--bounds", type=float, nargs="+", help="uncertainty_bounds instead of the config's (0.2: all +-20 %%)"
    )
    ap.add_argument("--robust", action="store_true", help="also the certified robust designs (2-4 min each)")
    args = ap.parse_args()
    base = {**load_config(args.config), **({"uncertainty_bounds": args.bounds} if args.bounds else {})}
    params = validate(base)
    design = build_design(params)
    nominal_params = validate({})
    nominal = build_design(nominal_params)
    g0, _ = run_synthesis(nominal, arbitrary_references=False)
    ref = paper_ise(nominal_params, nominal, g0.K, g0.L)
    names = design.system.tracked
    print(f"load average at start: {os.getloadavg()[0]:.1f}; {len(design.vertices)} vertices; nominal default")
    q0 = g0.report["integral_weight_q"]
    print(f"int e^2/c^2 ({', '.join(names)}): {', '.join(f'{v:.3g}' for v in ref)} s (q = {q0:.3g})")
    head = f"| K | {' | '.join(names)} | largest | total | note |\n|---|{'---|' * len(names)}---|---|---|"
    cones = Cones(design)
    t0 = time.perf_counter()
    print("\n1. One integral weight q; ratios of the nominal paper-scenario int e^2/c^2 to the nominal default's")
    print(head)
    for w_u in (0.3, 1.0, 3.0):
        for alpha in (0.3, 1.0, 2.0):
            for q in (10.0, 25.0, 41.0, 90.0):
                K, L, _ = cones.gains(q, w_u, alpha)
                if K is not None:
                    print(row(f"q = {q:g}, w_u = {w_u:g}, alpha = {alpha:g}", paper_ise(params, design, K, L), ref))
    print("\n2. One integral weight per channel (coordinate search on the stage-2 cost)")
    print(head)
    lmi = td.StateFeedbackLMI(design.system, design.R, design.tracking)  # nominal stage 1
    q, *_, evals = td.per_channel_weights(lmi, cones.systems, design.R, design.omega, design.tracking, q0, cones.u_max)
    K, L, _ = cones.gains(q)
    A_cl = [v.A_a + v.B2 @ K for v in cones.systems[1:]]
    eig = max(float(np.linalg.eigvals(A).real.max()) for A in A_cl)
    qs = common_lyapunov(A_cl)
    note = (
        f"q = ({', '.join(f'{v:.3g}' for v in q)}), {evals} stage-1 solves; worst vertex max Re(eig) {eig:.3g} 1/s, "
        f"common Lyapunov P: {qs['holds']}"
    )
    print(row("per-channel q", paper_ise(params, design, K, L), ref, note))
    print("\n3. Which group costs the tracking: best q of (25, 41, 65) with one group's bound 0 / that group alone")
    print(head)
    groups = params["uncertainty_groups"]
    bounds = list(params["uncertainty_bounds"]) * (len(groups) if len(params["uncertainty_bounds"]) == 1 else 1)
    costliest: tuple[float, str, list[float]] = (math.inf, "", bounds)  # (largest ratio without it, group, bounds)
    for i, g in enumerate(groups):
        for label, b in (
            ("without", [0.0 if j == i else v for j, v in enumerate(bounds)]),
            ("only", [v if j == i else 0.0 for j, v in enumerate(bounds)]),
        ):
            p = validate({**base, "uncertainty_bounds": b})
            d = build_design(p)
            qb, K, L = best_scalar(Cones(d), (25.0, 41.0, 65.0))
            ise = paper_ise(p, d, K, L)
            print(row(f"{label} {g.split(':')[0]}", ise, ref, f"q = {qb:g}, {len(d.vertices)} vertices"))
            if label == "without" and (ise / ref).max() < costliest[0]:
                costliest = ((ise / ref).max(), g.split(":")[0], b)
    print(f"\nsweeps: {time.perf_counter() - t0:.0f} s")
    if args.robust:  # the certified design on the set, and on the set without its costliest group
        print(head)
        for label, b in (("the set", bounds), (f"the set without {costliest[1]}", costliest[2])):
            p = validate({**base, "uncertainty_bounds": b})
            d = build_design(p)
            t = time.perf_counter()
            gains, certs = run_synthesis(d, arbitrary_references=False)
            worst = certs["vertex_certificates"]["worst"]["step_set_bound"]["value"] if certs else math.nan
            note = f"{len(d.vertices)} vertices, worst-vertex step set {worst:.3f}, {time.perf_counter() - t:.0f} s"
            print(row(f"robust design ({gains.status}), {label}", paper_ise(p, d, gains.K, gains.L), ref, note))


if __name__ == "__main__":
    main()
