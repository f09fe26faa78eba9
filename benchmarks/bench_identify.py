"""Wall time of ``heli-lmi identify`` on a 90 s excitation flight (goal <= 60 s).

Flies the default excitation plan (:func:`heli_lmi_ros.analysis.excitation.default_plan`) on the linear plant with a
20 ms input delay and GPS/INS-class odometry noise, then times :func:`heli_lmi_ros.analysis.identify.identify` (bag
read included) and prints the worst relative error of the dominant derivatives.

Run: python benchmarks/bench_identify.py [--repeat N] [--odom-rate HZ]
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
    """Fly once, identify ``--repeat`` times, print the median and range of the wall time."""
    ap = argparse.ArgumentParser()
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--odom-rate", type=float, default=100.0)
    args = ap.parse_args()
    model = load_model()
    delay = ActuatorModel(np.zeros(4), np.ones(4), actuator_delay=0.02)
    with tempfile.TemporaryDirectory() as d:
        bag = Path(d) / "flight"
        t0 = time.perf_counter()
        fly(model, default_plan(), bag, 90.0, 100.0, args.odom_rate, delay, (0.02, 0.005, 0.002), seed=3)
        flight = time.perf_counter() - t0
        times = []
        for _ in range(args.repeat):
            t0 = time.perf_counter()
            res = identify(bag)
            times.append(time.perf_counter() - t0)
    worst = max(DOMINANT, key=lambda k: abs(res.values[k] / model.params[k] - 1.0))
    print(
        f"identify, 90 s flight, odom {args.odom_rate:g} Hz: median {statistics.median(times):.2f} s "
        f"(runs {min(times):.2f}-{max(times):.2f} s, {res.info['evaluations']} model evaluations; "
        f"flight + recording {flight:.2f} s); worst dominant error {worst} "
        f"{100 * (res.values[worst] / model.params[worst] - 1):+.2f} %; load {os.getloadavg()[0]:.1f}"
    )


if __name__ == "__main__":
    main()
