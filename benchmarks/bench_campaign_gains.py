"""A campaign of saved gains against one nominal synthesis, measured in one run.

Run: python benchmarks/bench_campaign_gains.py [--samples 1000] [--batch 250] [--bound 0.2]

1. the default synthesis (the sampled tracking design on the loop that flies), after import;
2. ``heli-lmi synth --out F`` of the same design (not timed);
3. ``heli-lmi campaign --gains F`` end to end: the file read and re-certified, the nominal run, N samples
   of the default uncertainty groups at ``--bound`` on the loop that flies (servos, delay, replica, taps),
   and the loop-that-flies spectral radius of every sample; the nominal model flies as one more row.
It prints both wall times and their ratio (the goal: at most 3), both CPU times and theirs (what a shared
machine's load moves less), and the machine.
"""

from __future__ import annotations

import argparse
import contextlib
import io
import json
import os
import tempfile
import time
from pathlib import Path

import yaml
from machine import cpu_model

from heli_lmi_ros.cli import main as heli_lmi
from heli_lmi_ros.pipeline import build_design, run_synthesis
from heli_lmi_ros.settings import validate


def main() -> None:
    """Run the benchmark with the command-line options and print its figures."""
    ap = argparse.ArgumentParser()
    ap.add_argument("--samples", type=int, default=1000)
    ap.add_argument("--batch", type=int, default=250)
    ap.add_argument("--bound", type=float, default=0.2)
    args = ap.parse_args()
    load = os.getloadavg()
    t0, c0 = time.perf_counter(), time.process_time()
    gains, _ = run_synthesis(build_design(validate({})), arbitrary_references=False)
    synthesis, synthesis_cpu = time.perf_counter() - t0, time.process_time() - c0
    assert gains.ok, gains.reason
    with tempfile.TemporaryDirectory() as d:
        cfg = Path(d) / "set.yaml"
        cfg.write_text(yaml.safe_dump({"/**": {"ros__parameters": {"uncertainty_bounds": [args.bound]}}}))
        path = Path(d) / "gains.yaml"
        with contextlib.redirect_stdout(io.StringIO()):
            assert heli_lmi(["synth", "--out", str(path)]) == 0
        out = io.StringIO()
        t0, c0 = time.perf_counter(), time.process_time()
        with contextlib.redirect_stdout(out):
            rc = heli_lmi(
                [
                    "campaign",
                    "--config",
                    str(cfg),
                    "--gains",
                    str(path),
                    "--samples",
                    str(args.samples),
                    "--batch",
                    str(args.batch),
                    "--json",
                    "--no-figures",
                ]
            )
        campaign, campaign_cpu = time.perf_counter() - t0, time.process_time() - c0
    rep = json.loads(out.getvalue())
    s = rep["summary"]
    print(f"{cpu_model()}; load average at start: {load[0]:.1f}, {load[1]:.1f}, {load[2]:.1f} on {os.cpu_count()} CPUs")
    print("| run | wall time, s | CPU time, s |")
    print("|---|---|---|")
    print(f"| default synthesis (after import) | {synthesis:.2f} | {synthesis_cpu:.2f} |")
    print(
        f"| campaign --gains FILE: {args.samples} samples, {len(rep['groups'])} groups at +-{args.bound:g}, "
        f"loop that flies, end to end | {campaign:.2f} | {campaign_cpu:.2f} |"
    )
    print(
        f"ratio {campaign / synthesis:.2f} (goal <= 3; CPU {campaign_cpu / synthesis_cpu:.2f}); exit {rc}; unstable "
        f"{s['unstable']}, saturated {s['saturated']}; of which the samples' loop {rep['campaign_wall_time_s']:.2f} s"
    )


if __name__ == "__main__":
    main()
