"""Wall time and accuracy of ``heli-lmi identify`` on a 90 s excitation flight (goal <= 60 s).

Flies the default excitation plan (:func:`heli_lmi_ros.analysis.excitation.default_plan`) on the linear plant
with a 20 ms input delay and Gaussian odometry noise, then times :func:`heli_lmi_ros.analysis.identify.identify`
(bag read included) and prints each dominant derivative's relative error and relative Cramér–Rao standard error.

Run: python benchmarks/bench_identify.py [--repeat N] [--odom-rate HZ] [--noise VEL RATE ATT] [--seed S]
"""

from __future__ import annotations

import argparse
import os
import statistics
import tempfile
import time
from pathlib import Path

import numpy as np

from heli_lmi_ros.analysis.excitation import default_plan
from heli_lmi_ros.analysis.excitation_flight import fly
from heli_lmi_ros.analysis.identify import DOMINANT, identify
from heli_lmi_ros.model.actuators import ActuatorModel
from heli_lmi_ros.model.hover import load_model


def main() -> None:
    """Fly once, identify ``--repeat`` times, print the median and range of the wall time and the errors."""
    ap = argparse.ArgumentParser()
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--odom-rate", type=float, default=100.0)
    ap.add_argument(
        "--noise",
        type=float,
        nargs=3,
        default=(0.02, 0.005, 0.002),
        metavar=("VEL", "RATE", "ATT"),
        help="odometry noise standard deviations: m/s, rad/s, rad (default GPS/INS-class 0.02 0.005 0.002)",
    )
    ap.add_argument("--seed", type=int, default=3)
    args = ap.parse_args()
    model = load_model()
    delay = ActuatorModel(np.zeros(4), np.ones(4), actuator_delay=0.02)
    with tempfile.TemporaryDirectory() as d:
        bag = Path(d) / "flight"
        t0 = time.perf_counter()
        fly(model, default_plan(), bag, 90.0, 100.0, args.odom_rate, delay, tuple(args.noise), seed=args.seed)
        flight = time.perf_counter() - t0
        times = []
        for _ in range(args.repeat):
            t0 = time.perf_counter()
            res = identify(bag)
            times.append(time.perf_counter() - t0)
    rel = {k: res.values[k] / model.params[k] - 1.0 for k in DOMINANT}
    worst = max(DOMINANT, key=lambda k: abs(rel[k]))
    print(
        f"identify, 90 s flight, odom {args.odom_rate:g} Hz, noise {' '.join(map(str, args.noise))}: median "
        f"{statistics.median(times):.2f} s (runs {min(times):.2f}-{max(times):.2f} s, {res.info['evaluations']} "
        f"model evaluations; flight + recording {flight:.2f} s); worst dominant error {worst} "
        f"{100 * rel[worst]:+.2f} %; load {os.getloadavg()[0]:.1f}"
    )
    for k in DOMINANT:
        se = res.standard_errors[k] / abs(res.values[k])
        print(f"  {k:6s} error {100 * rel[k]:+7.3f} %   std error {100 * se:6.3f} %")
    print(f"  delay  {1000 * res.values['delay']:.3f} ms (true 20 ms)")


if __name__ == "__main__":
    main()
