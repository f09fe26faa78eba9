"""Wall time and accuracy of ``heli-lmi identify`` on a 90 s excitation flight (goal <= 60 s).

Flies an excitation plan (:func:`heli_lmi_ros.analysis.excitation.default_plan`, its options below) on the
linear plant with a 20 ms input delay and Gaussian odometry noise, then times
:func:`heli_lmi_ros.analysis.identify.identify` (bag read included) and prints each dominant derivative's
relative error and relative Cramér–Rao standard error.  With several seeds it flies once per seed, times
identify once each, and prints the median and range of Xu's error and standard error over the seeds.

Run: python benchmarks/bench_identify.py [--repeat N] [--odom-rate HZ] [--noise VEL RATE ATT] [--seed S ...]
     [--band W0 W1] [--sweep S] [--unit S] [--peak A A A A] [--integral-weight W]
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
from machine import cpu_model

from heli_lmi_ros.analysis.excitation import SWEEP_RANGE, default_plan
from heli_lmi_ros.analysis.excitation_flight import fly
from heli_lmi_ros.analysis.identify import DOMINANT, identify
from heli_lmi_ros.model.actuators import ActuatorModel
from heli_lmi_ros.model.hover import load_model


def main() -> None:
    """Fly once per seed, identify (``--repeat`` times for one seed), print times, errors and standard errors."""
    ap = argparse.ArgumentParser()
    ap.add_argument("--repeat", type=int, default=3, help="identify runs per flight when one seed is given")
    ap.add_argument("--odom-rate", type=float, default=100.0)
    ap.add_argument(
        "--noise",
        type=float,
        nargs=3,
        default=(0.02, 0.005, 0.002),
        metavar=("VEL", "RATE", "ATT"),
        help="odometry noise standard deviations: m/s, rad/s, rad (default GPS/INS-class 0.02 0.005 0.002)",
    )
    ap.add_argument("--seed", type=int, nargs="+", default=[3])
    ap.add_argument("--band", type=float, nargs=2, default=SWEEP_RANGE, metavar=("W0", "W1"), help="chirp band, rad/s")
    ap.add_argument("--sweep", type=float, default=15.0, help="chirp length per channel, s")
    ap.add_argument("--unit", type=float, default=0.3, help="3-2-1-1 unit, s")
    ap.add_argument("--peak", type=float, nargs=4, default=(0.08,) * 4, metavar=("LON", "LAT", "COL", "PED"))
    ap.add_argument("--integral-weight", type=float, default=1e-3, help="the stabilising LQI's integral weight")
    args = ap.parse_args()
    model = load_model()
    delay = ActuatorModel(np.zeros(4), np.ones(4), actuator_delay=0.02)
    plan = default_plan(args.peak, args.sweep, args.unit, band=tuple(args.band))
    print(f"machine: {cpu_model()}, {os.cpu_count()} CPU(s), {platform.platform()}, load {os.getloadavg()[0]:.1f}")
    print(
        f"plan: {plan.duration:.1f} s, chirps {args.sweep:g} s over {args.band[0]:g}-{args.band[1]:g} rad/s, "
        f"3-2-1-1 unit {args.unit:g} s, peaks {' '.join(map(str, args.peak))}; integral weight "
        f"{args.integral_weight:g}"
    )
    xu_err, xu_se = [], []
    for seed in args.seed:
        with tempfile.TemporaryDirectory() as d:
            bag = Path(d) / "flight"
            t0 = time.perf_counter()
            res = fly(
                model, plan, bag, 90.0, 100.0, args.odom_rate, delay, tuple(args.noise), seed=seed,
                integral_weight=args.integral_weight,
            )  # fmt: skip
            flight = time.perf_counter() - t0
            if res.aborted:
                print(f"seed {seed}: flight aborted: {res.aborted}")
                continue
            times = []
            for _ in range(args.repeat if len(args.seed) == 1 else 1):
                t0 = time.perf_counter()
                out = identify(bag)
                times.append(time.perf_counter() - t0)
        rel = {k: out.values[k] / model.params[k] - 1.0 for k in DOMINANT}
        worst = max(DOMINANT, key=lambda k: abs(rel[k]))
        print(
            f"seed {seed}: identify, 90 s flight, odom {args.odom_rate:g} Hz, noise {' '.join(map(str, args.noise))}: "
            f"median {statistics.median(times):.2f} s (runs {min(times):.2f}-{max(times):.2f} s, "
            f"{out.info['evaluations']} model evaluations; flight + recording {flight:.2f} s); worst dominant error "
            f"{worst} {100 * rel[worst]:+.2f} %; load {os.getloadavg()[0]:.1f}"
        )
        for k in DOMINANT:
            se = out.standard_errors[k] / abs(out.values[k])
            print(f"  {k:6s} error {100 * rel[k]:+7.3f} %   std error {100 * se:6.3f} %")
        print(f"  delay  {1000 * out.values['delay']:.3f} ms (true 20 ms)")
        xu_err.append(100 * rel["Xu"])
        xu_se.append(100 * out.standard_errors["Xu"] / abs(out.values["Xu"]))
    if len(xu_err) > 1:
        print(
            f"Xu over {len(xu_err)} seeds: error median {statistics.median(xu_err):+.2f} % (range "
            f"{min(xu_err):+.2f} to {max(xu_err):+.2f}, RMS {np.sqrt(np.mean(np.square(xu_err))):.2f}); standard "
            f"error median {statistics.median(xu_se):.2f} % (range {min(xu_se):.2f}-{max(xu_se):.2f})"
        )


if __name__ == "__main__":
    main()
