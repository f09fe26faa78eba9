"""Wall time of the default synthesis (tracking design) as synthesis_node runs it at start-up, after imports.

Each run is a fresh interpreter: imports first (not timed), then build_design + run_synthesis
(arbitrary_references=False, as the node) timed; the tracking stages are also reported alone.

Run: python benchmarks/bench_tracking.py [--repeat N]
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys

SNIPPET = """
import json, time
import heli_lmi_ros  # first, as synthesis_node imports it: it pins the BLAS threads before numpy loads
import cvxpy  # noqa: F401
from heli_lmi_ros.pipeline import build_design, flying_tracking, run_synthesis
from heli_lmi_ros.settings import validate
t0 = time.perf_counter()
design = build_design(validate({}))
gains, certs = run_synthesis(design, arbitrary_references=False)
t_total = time.perf_counter() - t0
t1 = time.perf_counter()
flying_tracking(design)  # the default is the sampled design of the loop that flies
t_design = time.perf_counter() - t1
print(json.dumps({"total_s": t_total, "design_s": t_design, "status": gains.status, "solves": gains.solves,
                  "worst": max(certs["step_set_bound"]), "load": __import__("os").getloadavg()[0]}))
"""


def main() -> None:
    """Run the benchmark with the command-line options and print its figures."""
    ap = argparse.ArgumentParser()
    ap.add_argument("--repeat", type=int, default=3)
    args = ap.parse_args()
    env = {**os.environ, "PYTHONPATH": os.getcwd()}
    runs = []
    for _ in range(args.repeat):
        out = subprocess.run([sys.executable, "-c", SNIPPET], capture_output=True, text=True, check=True, env=env)
        runs.append(json.loads(out.stdout.strip().splitlines()[-1]))
    total = statistics.median(r["total_s"] for r in runs)
    design = statistics.median(r["design_s"] for r in runs)

    def joined(key: str, fmt: str) -> str:
        return ", ".join(format(r[key], fmt) for r in runs)

    print(f"| what | median wall s (of {args.repeat}) | runs, s | 1-min load average |")
    print("|---|---|---|---|")
    print(
        f"| default synthesis (build_design + run_synthesis, as synthesis_node) | {total:.2f} | "
        f"{joined('total_s', '.2f')} | {joined('load', '.1f')} |"
    )
    print(
        f"| tracking design stages alone ({runs[0]['solves']} SDPs + the stage-2 cone program) | {design:.2f} | "
        f"{joined('design_s', '.2f')} | |"
    )
    print(f"status {runs[0]['status']}, step-set worst |u| {runs[0]['worst']:.4f}; machine: {os.cpu_count()} cores")


if __name__ == "__main__":
    main()
