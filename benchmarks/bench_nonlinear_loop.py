"""The default gains flown on the nonlinear helicopter vs the linear model (issue 15 goals), embedded loop.

Run: python benchmarks/bench_nonlinear_loop.py [--repeat N] [--sim-rate HZ]

The default design (the sampled tracking design on the loop that flies: servos, 40 ms of delay, 100 Hz) is
synthesised once, on the packaged linear model, outside the timing. The paper scenario then runs in the
embedded loop (:func:`heli_lmi_ros.embedded.run_closed_loop`) on the linear plant and on the nonlinear one
(``plant_model: nonlinear``: RK4 at ``sim_rate``, the same actuator model in front), both at the same
``sim_rate``. Printed: per tracked channel the integral of (e/c)^2 and the peak |e|/c of both plants and
their ratio (goal: nonlinear within 1.5x of linear), the fraction of commands beyond +-1, and the wall and
CPU time of the 20 s nonlinear run with and without recording the bag (goal: >= 10x real time). The machine
and its load are printed: the times are wall-clock times on a shared machine.
"""

from __future__ import annotations

import argparse
import os
import platform
import statistics
import tempfile
import time
from pathlib import Path

import numpy as np

from heli_lmi_ros.design import build_design, run_synthesis
from heli_lmi_ros.embedded import RunResult, run_closed_loop
from heli_lmi_ros.settings import validate

GOAL_RATIO, GOAL_REAL_TIME = 1.5, 10.0


def _cpu_model() -> str:
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or "unknown CPU"


def _timed(params: dict, design, pre, record: bool) -> tuple[RunResult, float, float]:
    """Run once; return the result, the wall time and this process's CPU time, s."""
    with tempfile.TemporaryDirectory() as d:
        t0, c0 = time.perf_counter(), time.process_time()
        res = run_closed_loop(params, Path(d) / "run" if record else None, design, pre)
        return res, time.perf_counter() - t0, time.process_time() - c0


def main() -> None:
    """Run the benchmark with the command-line options and print the machine and its figures."""
    ap = argparse.ArgumentParser()
    ap.add_argument("--repeat", type=int, default=3, help="timed nonlinear runs per row (median reported)")
    ap.add_argument("--sim-rate", type=float, default=1000.0, help="plant integration rate, Hz (default 1000)")
    args = ap.parse_args()
    print(
        f"machine: {_cpu_model()}, {os.cpu_count()} CPU(s), {platform.platform()}, Python {platform.python_version()}, "
        f"numpy {np.__version__}; load average before {os.getloadavg()}"
    )
    linear = validate({"sim_rate": args.sim_rate})
    nonlinear = validate({"sim_rate": args.sim_rate, "plant_model": "nonlinear"})
    design = build_design(linear)
    pre = run_synthesis(design, arbitrary_references=False)
    assert pre[0].ok, pre[0].reason
    res_lin, _, _ = _timed(linear, design, pre, record=False)
    runs = {rec: [_timed(nonlinear, design, pre, rec) for _ in range(args.repeat)] for rec in (False, True)}
    res_nl = runs[False][0][0]
    names = design.system.tracked
    print(f"\nDefault gains ({pre[0].mode}, design {linear['design']}), paper scenario, plant at {args.sim_rate:g} Hz")
    print("| channel | ∫(e/c)² s, linear | nonlinear | ratio | peak \\|e\\|/c, linear | nonlinear | ratio |")
    print("|---|---|---|---|---|---|---|")
    worst = 0.0
    for name in names:
        a, b = res_lin.summary["tracking"][name], res_nl.summary["tracking"][name]
        r_ise, r_peak = b["ise_norm_s"] / a["ise_norm_s"], b["peak_error_norm"] / a["peak_error_norm"]
        worst = max(worst, r_ise, r_peak)
        print(
            f"| {name} | {a['ise_norm_s']:.3e} | {b['ise_norm_s']:.3e} | {r_ise:.2f} | "
            f"{a['peak_error_norm']:.4f} | {b['peak_error_norm']:.4f} | {r_peak:.2f} |"
        )
    print(f"worst ratio {worst:.2f} (goal <= {GOAL_RATIO}): {'met' if worst <= GOAL_RATIO else 'NOT met'}")
    for label, res in (("linear", res_lin), ("nonlinear", res_nl)):
        sat = res.summary["saturated_fraction"]
        peak = res.summary["peak_abs_command"]
        print(
            f"{label}: saturated fraction "
            + ", ".join(f"{k} {100 * v:.2f} %" for k, v in sat.items())
            + f"; clipped samples {res.summary['clipped_samples']}; peak |u| "
            + ", ".join(f"{k} {v:.3f}" for k, v in peak.items())
            + "; final error "
            + ", ".join(f"{n} {res.summary['tracking'][n]['final_error']:+.1e}" for n in names)
        )
    dur = res_nl.summary["duration_s"]
    print(f"\n20 s nonlinear embedded run at {args.sim_rate:g} Hz RK4 ({args.repeat} runs each, median)")
    print("| run | wall s | real-time factor | CPU s | real-time factor on CPU time |")
    print("|---|---|---|---|---|")
    for rec, rows in runs.items():
        wall, cpu = statistics.median(r[1] for r in rows), statistics.median(r[2] for r in rows)
        label = "recording every topic" if rec else "no recording"
        print(f"| {label} | {wall:.2f} | {dur / wall:.1f}x | {cpu:.2f} | {dur / cpu:.1f}x |")
    print(f"goal >= {GOAL_REAL_TIME:g}x real time; load average after {os.getloadavg()}")


if __name__ == "__main__":
    main()
