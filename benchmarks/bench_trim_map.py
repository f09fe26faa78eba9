"""The trim map of ``trim_feedforward``: its start-up cost and its interpolation error (cubic against trilinear).

Run: python benchmarks/bench_trim_map.py [--repeat N]

Builds the default map (``trim_map_bounds`` ±10, ±4, ±4 m/s, 2 m/s grid: 275 trims) ``--repeat`` times, as the
controller does at start-up (:func:`heli_lmi_ros.model.trim.trim_map_from_params`), and prints the CPU and wall
time (median, range). Then the map's error on the commands, in full throws: at the centre of every grid cell
(the farthest from the nodes) and on a 0.25 m/s grid within 1 m/s of hover (each coordinate), against trims
solved afresh there (:func:`heli_lmi_ros.model.trim.trim_at_velocity`), for the map's tensor cubic spline and for
trilinear interpolation of the same nodes (``scipy.interpolate.RegularGridInterpolator``, ``linear``).
"""

from __future__ import annotations

import argparse
import itertools
import os
import platform
import statistics
import time

import numpy as np
import scipy
from machine import cpu_model
from scipy.interpolate import RegularGridInterpolator

from heli_lmi_ros.model.hover import INPUT_NAMES
from heli_lmi_ros.model.trim import load_nonlinear, trim, trim_at_velocity, trim_map_from_params
from heli_lmi_ros.settings import validate


def _errors(trim_map, heli, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Return the largest |map - trim| over ``points`` (k, 3), m/s, per command (4,): cubic, trilinear."""
    hover = trim(heli, 0.0)
    truth = np.array([trim_at_velocity(heli, v).inputs - hover.inputs for v in points])
    linear = RegularGridInterpolator(trim_map.axes, trim_map.inputs, method="linear")
    cubic = trim_map.at(points)[1]
    return np.abs(cubic - truth).max(axis=0), np.abs(linear(points) - truth).max(axis=0)


def main() -> None:
    """Run the benchmark with the command-line options and print the machine and its figures."""
    ap = argparse.ArgumentParser()
    ap.add_argument("--repeat", type=int, default=3, help="map builds timed (median and range reported)")
    args = ap.parse_args()
    print(
        f"machine: {cpu_model()}, {os.cpu_count()} CPU(s), {platform.platform()}, Python {platform.python_version()}, "
        f"numpy {np.__version__}, scipy {scipy.__version__}; load average before {os.getloadavg()}"
    )
    params = validate({"trim_feedforward": True})
    cpus, walls = [], []
    for _ in range(args.repeat):
        t0, c0 = time.perf_counter(), time.process_time()
        trim_map = trim_map_from_params(params)
        walls.append(time.perf_counter() - t0)
        cpus.append(time.process_time() - c0)
    nodes = trim_map.x[..., 0].size
    print(
        f"default map ({params['trim_map_bounds']} m/s, {nodes} trims): CPU median {statistics.median(cpus):.2f} s "
        f"({min(cpus):.2f}-{max(cpus):.2f}), wall median {statistics.median(walls):.2f} s "
        f"({min(walls):.2f}-{max(walls):.2f}), {args.repeat} builds"
    )
    heli = load_nonlinear()
    centres = np.array(list(itertools.product(*((ax[:-1] + ax[1:]) / 2 for ax in trim_map.axes))))
    near = np.array([v for v in itertools.product(np.linspace(-1.0, 1.0, 9), repeat=3) if any(v)])
    for label, points in ((f"{len(centres)} cell centres", centres), (f"{len(near)} points within 1 m/s", near)):
        cubic, linear = _errors(trim_map, heli, points)
        cells = ", ".join(f"{n} {c:.1e} / {q:.1e}" for n, c, q in zip(INPUT_NAMES, cubic, linear, strict=True))
        print(f"largest |map - trim|, full throws, cubic / trilinear, at {label}: {cells}")
    print(f"load average after {os.getloadavg()}")


if __name__ == "__main__":
    main()
