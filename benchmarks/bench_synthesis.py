"""Synthesis wall time per mode, with the cvxpy import time measured apart (fresh interpreters).

Run: python benchmarks/bench_synthesis.py [--repeat N]
"""

from __future__ import annotations

import argparse
import json
import statistics
import subprocess
import sys

SNIPPET = """
import json, time
t0 = time.perf_counter()
import cvxpy  # noqa: F401
t_import = time.perf_counter() - t0
from heli_lmi_ros.pipeline import build_design
from heli_lmi_ros.settings import validate
from heli_lmi_ros.design.hinf import synthesize
design = build_design(validate({overrides}))
t1 = time.perf_counter()
g = synthesize(design.system, design.config)
print(json.dumps({{"import_s": t_import, "synth_s": time.perf_counter() - t1, "status": g.status,
                  "gamma": g.gamma, "solves": g.solves}}))
"""

CASES = {
    "paper, tau1 = 1 (one SDP)": {"mode": "paper", "tau1": 1.0},
    "paper, tau1 = 14 (fails, with SCS fallback)": {"mode": "paper", "tau1": 14.0},
    "certified, tau1 searched": {},
    "certified, tau1 = 0.34 fixed": {"tau1": 0.34},
    "certified, tau1 in [1e-6, 1]": {"tau1_min": 1e-6, "tau1_max": 1.0},
    "certified, reference_bounds 1000 x3 / 100, invariant_scale 1": {
        "reference_bounds": [1000.0, 1000.0, 1000.0, 100.0],
        "invariant_scale": 1.0,
    },
    "certified, integral_weight 10": {"integral_weight": [10.0]},
}


def main() -> None:
    """Run the benchmark with the command-line options and print its figures."""
    ap = argparse.ArgumentParser()
    ap.add_argument("--repeat", type=int, default=3)
    args = ap.parse_args()
    print("| case | status | SDPs | synthesis wall time, median s | cvxpy import, median s |")
    print("|---|---|---|---|---|")
    for name, overrides in CASES.items():
        runs = []
        for _ in range(args.repeat):
            out = subprocess.run(
                [sys.executable, "-c", SNIPPET.format(overrides=repr(overrides))],
                capture_output=True,
                text=True,
                check=True,
            ).stdout
            runs.append(json.loads(out))
        synth = statistics.median(r["synth_s"] for r in runs)
        imp = statistics.median(r["import_s"] for r in runs)
        print(f"| {name} | {runs[0]['status']} | {runs[0]['solves']} | {synth:.2f} | {imp:.2f} |")


if __name__ == "__main__":
    main()
