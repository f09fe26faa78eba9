"""What the actuator's uncertainty costs: the corner certificates of a synthesis, and a campaign's samples.

Run: python benchmarks/bench_actuator_uncertainty.py [--omega 0.2] [--delay 0.02 0.05] [--samples 250] [--repeat 3]

In one run, on the default design's gains: ``certify_gains`` without and with the actuator groups (the
difference is the corners), and a linear campaign of ``--samples`` models of the default groups at +-20 %
without and with a per-sample actuator.  Medians of ``--repeat``; the machine and its load are printed.
"""

from __future__ import annotations

import argparse
import os
import statistics
import time
from dataclasses import replace

from machine import cpu_model

from heli_lmi_ros.model.actuators import ActuatorUncertainty
from heli_lmi_ros.pipeline import build_design, certify_gains, run_synthesis
from heli_lmi_ros.settings import validate
from heli_lmi_ros.sim.campaign import prepare, run_campaign


def _median_time(run, repeat: int) -> float:
    times = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        run()
        times.append(time.perf_counter() - t0)
    return statistics.median(times)


def main() -> None:
    """Run the benchmark with the command-line options and print its figures."""
    ap = argparse.ArgumentParser()
    ap.add_argument("--omega", type=float, default=0.2)
    ap.add_argument("--delay", type=float, nargs=2, default=[0.02, 0.05])
    ap.add_argument("--samples", type=int, default=250)
    ap.add_argument("--repeat", type=int, default=3)
    args = ap.parse_args()
    print(f"machine: {cpu_model()}, {os.cpu_count()} cores, load {os.getloadavg()[0]:.2f}")
    design = build_design(validate({}))
    t0 = time.perf_counter()
    gains, _ = run_synthesis(design)
    synthesis = time.perf_counter() - t0
    unc = ActuatorUncertainty(args.omega, tuple(args.delay))
    with_corners = replace(design, actuator_uncertainty=unc)
    off = _median_time(lambda: certify_gains(design, gains), args.repeat)
    on = _median_time(lambda: certify_gains(with_corners, gains), args.repeat)
    print(
        f"synthesis {synthesis:.2f} s; certify_gains off {off:.2f} s, with {len(unc.corners(design.loop.actuator))} "
        f"actuator corners {on:.2f} s: +{on - off:.2f} s"
    )
    base = {"uncertainty_bounds": [0.2], "duration": 10.0}
    groups = {"uncertainty_servo_omega": args.omega, "uncertainty_actuator_delay": list(args.delay)}
    for label, extra in (("nominal actuator", {}), ("per-sample actuator", groups)):
        task = prepare(validate({**base, **extra}), design, gains.K, gains.L, 0, gains.lags)
        wall = _median_time(lambda task=task: run_campaign(task, args.samples, args.samples), args.repeat)
        print(f"campaign, {args.samples} samples, 10 s scenario, {label}: {wall:.2f} s")
    print(f"load at the end {os.getloadavg()[0]:.2f}")


if __name__ == "__main__":
    main()
