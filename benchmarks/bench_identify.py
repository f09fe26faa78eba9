"""Wall time and accuracy of ``heli-lmi identify`` on a 90 s excitation flight (goal <= 60 s).

Flies an excitation plan (:func:`heli_lmi_ros.analysis.excitation.default_plan`, its options below) on the
linear plant with a 20 ms input delay and Gaussian odometry noise, then times
:func:`heli_lmi_ros.analysis.identify.identify` (bag read included) and prints each dominant derivative's
relative error and relative Cramér–Rao standard error.  With several seeds it flies once per seed, times
identify once each, and prints the median and range of Xu's error and standard error over the seeds.
``--nonlinear`` flies the nonlinear helicopter instead (identified with ``rigid_body``, compared with its
hover linearisation, :func:`~heli_lmi_ros.analysis.identify.linearisation_reference`), ``--w20`` in Dryden
turbulence at 10 m (the turbulence seeded with the flight's seed), ``--method`` picks identify's method.

Run: python benchmarks/bench_identify.py [--repeat N] [--odom-rate HZ] [--noise VEL RATE ATT] [--seed S ...]
     [--band W0 W1] [--sweep S] [--unit S] [--peak A A A A] [--integral-weight W] [--nonlinear] [--w20 M/S]
     [--method output_error|filter_error]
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
from heli_lmi_ros.analysis.identify import (
    DOMINANT,
    METHODS,
    TAIL_RATE,
    identify,
    linearisation_reference,
    tail_rotor_ratios,
)
from heli_lmi_ros.model.actuators import ActuatorModel
from heli_lmi_ros.model.hover import load_model
from heli_lmi_ros.model.trim import linearise, load_nonlinear, trim
from heli_lmi_ros.model.turbulence import DrydenTurbulence, low_altitude_scales
from heli_lmi_ros.runtime.disturbances import Air

#: Altitude of the turbulence (m): MIL-F-8785C low altitude, where the scales are shortest.
ALTITUDE = 10.0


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
    ap.add_argument("--nonlinear", action="store_true", help="fly the nonlinear helicopter (identify as a rigid body)")
    ap.add_argument("--w20", type=float, default=0.0, help="Dryden turbulence's wind at 20 ft, m/s (0: still air)")
    ap.add_argument("--method", choices=METHODS, nargs="+", default=[METHODS[0]], help="each on the same flights")
    args = ap.parse_args()
    model = load_model()
    nonlinear, truth, tail_rotor = None, model.params, None
    if args.nonlinear:
        heli = load_nonlinear()
        point = trim(heli, 0.0)
        nonlinear, truth, tail_rotor = (
            (heli, point),
            linearisation_reference(*linearise(heli, point)),
            tail_rotor_ratios(),
        )
    delay = ActuatorModel(np.zeros(4), np.ones(4), actuator_delay=0.02)
    plan = default_plan(args.peak, args.sweep, args.unit, band=tuple(args.band))
    print(f"machine: {cpu_model()}, {os.cpu_count()} CPU(s), {platform.platform()}, load {os.getloadavg()[0]:.1f}")
    print(
        f"plan: {plan.duration:.1f} s, chirps {args.sweep:g} s over {args.band[0]:g}-{args.band[1]:g} rad/s, "
        f"3-2-1-1 unit {args.unit:g} s, peaks {' '.join(map(str, args.peak))}; integral weight "
        f"{args.integral_weight:g}; {'nonlinear' if args.nonlinear else 'linear'} plant, W20 {args.w20:g} m/s at "
        f"{ALTITUDE:g} m, method {' and '.join(args.method)}"
    )
    xu_err: dict[str, list[float]] = {m: [] for m in args.method}
    xu_se: dict[str, list[float]] = {m: [] for m in args.method}
    for seed in args.seed:
        with tempfile.TemporaryDirectory() as d:
            bag = Path(d) / "flight"
            t0 = time.perf_counter()
            air = None
            if args.w20 > 0.0:
                air = Air(np.zeros(3), DrydenTurbulence(low_altitude_scales(ALTITUDE, args.w20), seed))
            res = fly(
                model, plan, bag, 90.0, 100.0, args.odom_rate, delay, tuple(args.noise), seed=seed,
                integral_weight=args.integral_weight, nonlinear=nonlinear, air=air,
            )  # fmt: skip
            flight = time.perf_counter() - t0
            if res.aborted:
                print(f"seed {seed}: flight aborted: {res.aborted}")
                continue
            for method in args.method:
                times = []
                for _ in range(args.repeat if len(args.seed) == 1 else 1):
                    t0 = time.perf_counter()
                    out = identify(bag, rigid_body=args.nonlinear, tail_rotor=tail_rotor, method=method)
                    times.append(time.perf_counter() - t0)
                rel = {k: out.values[k] / truth[k] - 1.0 for k in DOMINANT}
                worst = max(DOMINANT, key=lambda k: abs(rel[k]))
                print(
                    f"seed {seed}, {method}: identify, 90 s flight, odom {args.odom_rate:g} Hz, noise "
                    f"{' '.join(map(str, args.noise))}: median {statistics.median(times):.2f} s (runs "
                    f"{min(times):.2f}-{max(times):.2f} s, {out.info['evaluations']} model evaluations; flight + "
                    f"recording {flight:.2f} s); worst dominant error {worst} {100 * rel[worst]:+.2f} %; load "
                    f"{os.getloadavg()[0]:.1f}"
                )
                for k in DOMINANT:
                    se = out.standard_errors[k] / abs(out.values[k])
                    print(f"  {k:6s} error {100 * rel[k]:+7.3f} %   std error {100 * se:6.3f} %")
                print(f"  delay  {1000 * out.values['delay']:.3f} ms (true 20 ms)")
                if TAIL_RATE in out.values:  # the filter error's tail-rotor share of Nr (rad/s^2 per rad/s)
                    print(f"  {TAIL_RATE} {out.values[TAIL_RATE]:.4f} (std error {out.standard_errors[TAIL_RATE]:.4f})")
                xu_err[method].append(100 * rel["Xu"])
                xu_se[method].append(100 * out.standard_errors["Xu"] / abs(out.values["Xu"]))
    for method in args.method:
        err, se = xu_err[method], xu_se[method]
        if len(err) > 1:
            print(
                f"Xu over {len(err)} seeds, {method}: error median {statistics.median(err):+.2f} % (range "
                f"{min(err):+.2f} to {max(err):+.2f}, RMS {np.sqrt(np.mean(np.square(err))):.2f}); standard "
                f"error median {statistics.median(se):.2f} % (range {min(se):.2f}-{max(se):.2f})"
            )


if __name__ == "__main__":
    main()
