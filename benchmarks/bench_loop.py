"""Real-time factor of the embedded closed loop (paper scenario, 20 s), with and without recording.

Run: python benchmarks/bench_loop.py [--repeat N]   (synthesis is done once, outside the timing)
"""

from __future__ import annotations

import argparse
import statistics
import tempfile
import time
from pathlib import Path

from heli_lmi_ros.pipeline import build_design, run_synthesis
from heli_lmi_ros.settings import validate
from heli_lmi_ros.sim.embedded import run_closed_loop


def main() -> None:
    """Run the benchmark with the command-line options and print its figures."""
    ap = argparse.ArgumentParser()
    ap.add_argument("--repeat", type=int, default=5)
    args = ap.parse_args()
    params = validate({})
    design = build_design(params)
    pre = run_synthesis(design, arbitrary_references=False)
    print("| run | wall time, median s | real-time factor |")
    print("|---|---|---|")
    for record in (False, True):
        times = []
        for _ in range(args.repeat):
            with tempfile.TemporaryDirectory() as d:
                t0 = time.perf_counter()
                res = run_closed_loop(params, Path(d) / "bag" if record else None, design, pre)
                times.append(time.perf_counter() - t0)
        wall = statistics.median(times)
        label = "recording every topic (500 Hz state)" if record else "no recording"
        print(f"| {label} | {wall:.3f} | {res.summary['duration_s'] / wall:.0f}x |")


if __name__ == "__main__":
    main()
