"""Certified H-inf synthesis (design: hinf) over a grid of weights and reference bandwidths: status, gamma, tau1, time.

Run: python benchmarks/bench_weight_grid.py [--full]
Default: the corners and centre of W_e, W_i in [0, 100], W_u in [0, 10], omega in [0.5, 10] rad/s
varied one at a time from the defaults; --full: the whole 3 x 3 x 2 x 2 grid.
"""

from __future__ import annotations

import argparse
import itertools
import time

from heli_lmi_ros.pipeline import build_design, run_synthesis
from heli_lmi_ros.settings import validate

AXES = {
    "error_weight": (0.0, 1.0, 100.0),
    "integral_weight": (0.0, 1.0, 10.0, 100.0),
    "control_weight": (0.0, 10.0),
    "reference_omega": (0.5, 10.0),
}


def cases(full: bool) -> list[dict[str, float]]:
    """List the weight cases: the full grid of ``AXES``, or one axis at a time varied around a base case."""
    if full:
        return [dict(zip(AXES, v, strict=True)) for v in itertools.product(*AXES.values())]
    base = {"error_weight": 1.0, "integral_weight": 1.0, "control_weight": 0.0, "reference_omega": 2.0}
    return [base] + [{**base, k: v} for k, vals in AXES.items() for v in vals if v != base[k]]


def main() -> None:
    """Run the benchmark with the command-line options and print its figures."""
    ap = argparse.ArgumentParser()
    ap.add_argument("--full", action="store_true")
    args = ap.parse_args()
    print("| W_e | W_i | W_u | omega | status | gamma | tau1 | SDPs | solve s | wall s | reason |")
    print("|---|---|---|---|---|---|---|---|---|---|---|")
    for c in cases(args.full):
        t0 = time.perf_counter()
        design = build_design(validate({"design": "hinf", **{k: [v] for k, v in c.items()}}))
        g, _ = run_synthesis(design, arbitrary_references=False)
        wall = time.perf_counter() - t0
        gamma = f"{g.gamma:.4f}" if g.gamma is not None else "-"
        tau1 = f"{g.tau1:.3g}" if g.tau1 is not None else "-"
        print(
            f"| {c['error_weight']:g} | {c['integral_weight']:g} | {c['control_weight']:g} | {c['reference_omega']:g} "
            f"| {g.status} | {gamma} | {tau1} | {g.solves} | {g.solve_time_s:.1f} | {wall:.1f} | {g.reason[:90]} |",
            flush=True,
        )


if __name__ == "__main__":
    main()
