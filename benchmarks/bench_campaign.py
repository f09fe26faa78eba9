"""Batched campaign vs separate single runs: N models of the robust set, 20 s paper scenario each.

Run: python benchmarks/bench_campaign.py [--samples 1000] [--singles 5] [--batch 250]
The single-run loop (embedded.run_closed_loop without recording, one model file per sample) is
timed on ``--singles`` samples and extrapolated to N; its results are compared with the batch's.
Synthesis is done once, outside the timing.
"""

from __future__ import annotations

import argparse
import statistics
import tempfile
import time
from pathlib import Path

import numpy as np
import yaml

from heli_lmi_ros.paths import config_file
from heli_lmi_ros.pipeline import build_design, run_synthesis
from heli_lmi_ros.settings import load_config, validate
from heli_lmi_ros.sim.campaign import prepare, run_campaign, simulate_batch
from heli_lmi_ros.sim.embedded import run_closed_loop


def main() -> None:
    """Run the benchmark with the command-line options and print its figures."""
    ap = argparse.ArgumentParser()
    ap.add_argument("--samples", type=int, default=1000)
    ap.add_argument("--singles", type=int, default=5)
    ap.add_argument("--batch", type=int, default=250)
    args = ap.parse_args()
    params = load_config(config_file("heli_lmi_robust.yaml"))
    design = build_design(params)
    gains, certs = run_synthesis(design, arbitrary_references=False)
    task = prepare(params, design, gains.K, gains.L, seed=0)

    t0 = time.perf_counter()
    result = run_campaign(task, args.samples, args.batch)
    batched = time.perf_counter() - t0

    base = yaml.safe_load(config_file("raptor90se_hover.yaml").read_text())
    times, diffs = [], []
    with tempfile.TemporaryDirectory() as d:
        models = [task.uset.sample_model(i, task.seed) for i in range(args.singles)]
        for i, m in enumerate(models):
            for key, value in m.params.items():
                base["parameters"][key]["value"] = value
            path = Path(d) / f"s{i}.yaml"
            path.write_text(yaml.safe_dump(base))
            p = validate({**params, "model_file": str(path)})
            t0 = time.perf_counter()
            res = run_closed_loop(p, None, build_design(p), (gains, certs))
            times.append(time.perf_counter() - t0)
            diffs.append((res.x, res.raw))
        run = simulate_batch(np.stack([m.A for m in models]), np.stack([m.B for m in models]), task.spec)
    max_dx = max(float(np.abs(run.x[i] - x).max()) for i, (x, _) in enumerate(diffs))
    max_du = max(float(np.abs(run.raw[i] - raw).max()) for i, (_, raw) in enumerate(diffs))
    single = statistics.median(times)
    print(f"| run ({args.samples} x {task.spec.r.shape[0] - 1} control steps of 20 s) | wall time, s |")
    print("|---|---|")
    print(f"| batched campaign (batch {args.batch}, in process) | {batched:.2f} |")
    print(
        f"| {args.samples} separate single runs (median of {args.singles}: {single:.3f} s each, extrapolated) "
        f"| {single * args.samples:.0f} |"
    )
    print(
        f"speed-up {single * args.samples / batched:.0f}x; unstable {int((result['max_real_eig'] >= 0).sum())}, "
        f"saturated {int((result['saturated_fraction'] > 0).sum())}"
    )
    print(f"largest |batch - single run| over {args.singles} samples: state {max_dx:.2g}, command {max_du:.2g}")


if __name__ == "__main__":
    main()
