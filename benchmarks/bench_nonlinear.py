"""Speed of the nonlinear helicopter: one 20 s run at 1 kHz RK4 (the issue-15 goal: >= 10x real time), a batch.

Run: python benchmarks/bench_nonlinear.py [--repeat N] [--batch N]

The single run integrates the plant alone (no controller, no actuators) from a perturbed hover trim,
commands held at the trim, 20 000 RK4 steps of 1 ms through :func:`heli_lmi_ros.model.nonlinear.rk4_step`
(4 model evaluations each). The batch row steps N states at once for 2 s and reports the cost per sample
scaled to 20 s. Trim and linearisation are timed once each. The machine and its load are printed: the
figures are wall-clock times on a shared machine, and the 20 s run also in the process's CPU time (what
it costs when it has a core to itself).
"""

from __future__ import annotations

import argparse
import os
import platform
import statistics
import time

import numpy as np
import scipy
from machine import cpu_model

from heli_lmi_ros.model.nonlinear import f, from_linear_state, rk4_step
from heli_lmi_ros.model.trim import linearise, load_nonlinear, trim

DT, DURATION = 1e-3, 20.0


def _run(model, state: np.ndarray, controls: np.ndarray, steps: int) -> tuple[float, float]:
    """Step ``steps`` times; return the wall time and this process's CPU time, s."""
    t0, c0 = time.perf_counter(), time.process_time()
    for _ in range(steps):
        state = rk4_step(model, state, controls, DT)
    return time.perf_counter() - t0, time.process_time() - c0


def main() -> None:
    """Run the benchmark with the command-line options and print the machine and its figures."""
    ap = argparse.ArgumentParser()
    ap.add_argument("--repeat", type=int, default=3, help="20 s runs (median and min reported)")
    ap.add_argument("--batch", type=int, default=100, help="states stepped together in the batch row")
    args = ap.parse_args()
    affinity = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else None
    print(
        f"machine: {cpu_model()}, {os.cpu_count()} CPU(s) ({affinity} usable), {platform.platform()}, "
        f"Python {platform.python_version()}, numpy {np.__version__}, scipy {scipy.__version__}; "
        f"load average before {os.getloadavg()}"
    )
    t0 = time.perf_counter()
    model = load_nonlinear()
    t_load = time.perf_counter() - t0
    t0 = time.perf_counter()
    hover = trim(model, 0.0)
    t_trim = time.perf_counter() - t0
    t0 = time.perf_counter()
    linearise(model, hover)
    t_lin = time.perf_counter() - t0
    t0 = time.perf_counter()
    trim(model, 15.0)
    t_trim15 = time.perf_counter() - t0
    print(
        f"load + hover trim {t_load:.3f} s; hover trim {t_trim * 1e3:.1f} ms; linearise {t_lin * 1e3:.1f} ms; "
        f"trim at 15 m/s (continuation from hover) {t_trim15 * 1e3:.0f} ms"
    )
    s0 = from_linear_state(hover.x + np.r_[0.5, -0.5, 0.02, -0.02, 0.1, -0.1, 0.0, 0.0, 0.3, 0.1, 0.0])
    n_calls = 20000
    t0 = time.perf_counter()
    for _ in range(n_calls):
        f(model, s0, hover.inputs)
    t_f = (time.perf_counter() - t0) / n_calls
    steps = round(DURATION / DT)
    runs = [_run(model, s0, hover.inputs, steps) for _ in range(args.repeat)]
    walls, cpus = [r[0] for r in runs], [r[1] for r in runs]
    wall, cpu = statistics.median(walls), statistics.median(cpus)
    n = args.batch
    rng = np.random.default_rng(0)
    batch = from_linear_state(hover.x + rng.normal(0.0, 0.05, (n, 11)))
    batch_steps = round(2.0 / DT)
    t_batch, _ = _run(model, batch, hover.inputs, batch_steps)
    per_sample_20s = t_batch * (steps / batch_steps) / n
    print("| quantity | value |")
    print("|---|---|")
    print(f"| one model evaluation f (single state) | {t_f * 1e6:.1f} µs |")
    print(f"| one RK4 step (single state) | {wall / steps * 1e6:.1f} µs |")
    print(f"| 20 s at 1 kHz RK4, wall time, median of {args.repeat} (min) | {wall:.2f} s ({min(walls):.2f} s) |")
    print(f"| real-time factor, median (best) | {DURATION / wall:.1f}x ({DURATION / min(walls):.1f}x) |")
    print(f"| the same in CPU time of this process (load-independent), median | {cpu:.2f} s: {DURATION / cpu:.1f}x |")
    print(f"| batch of {n}, one RK4 step | {t_batch / batch_steps * 1e3:.2f} ms |")
    print(
        f"| batch of {n}, 20 s at 1 kHz per sample (from 2 s) | {per_sample_20s:.3f} s "
        f"({DURATION / per_sample_20s:.0f}x real time per sample) |"
    )
    print(f"load average after {os.getloadavg()}")


if __name__ == "__main__":
    main()
