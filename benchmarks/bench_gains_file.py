"""Start-up from a gains file (read + every certificate again) against a fresh synthesis, in fresh interpreters.

Each case is synthesised once (timed) and written with ``write_gains_file``; then ``--repeat`` fresh
interpreters do what synthesis_node does at start-up with ``gains_file``: import, build the design,
``load_gains_file`` (checks, then :func:`heli_lmi_ros.pipeline.certify_gains`).  Import time is given
apart; the target is start-up from a file <= 2 s after import.

Run: python benchmarks/bench_gains_file.py [--repeat N]  (measures the package of this repository)
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import subprocess
import sys
import tempfile
from pathlib import Path

from machine import cpu_model

SYNTH = """
import json, time
t0 = time.perf_counter()
from heli_lmi_ros.pipeline import build_design, run_synthesis
from heli_lmi_ros.gains_file import write_gains_file
from heli_lmi_ros.settings import validate
t_import = time.perf_counter() - t0
params = validate({overrides})
t1 = time.perf_counter()
design = build_design(params)
gains, certs = run_synthesis(design, arbitrary_references=False)
t_synth = time.perf_counter() - t1
t2 = time.perf_counter()
write_gains_file({path!r}, design, gains, certs, params, force=True)
print(json.dumps({{"import_s": t_import, "synth_s": t_synth, "write_s": time.perf_counter() - t2,
                  "status": gains.status}}))
"""

LOAD = """
import json, time
t0 = time.perf_counter()
from heli_lmi_ros.pipeline import build_design
from heli_lmi_ros.gains_file import read_gains_file, load_gains_file
from heli_lmi_ros.settings import validate
t_import = time.perf_counter() - t0
t1 = time.perf_counter()
params = validate({overrides})
design = build_design(params)
t_build = time.perf_counter() - t1
t2 = time.perf_counter()
read_gains_file({path!r}, design, params)
t_read = time.perf_counter() - t2
t3 = time.perf_counter()
gains, certs = load_gains_file({path!r}, design, params)
t_load = time.perf_counter() - t3
print(json.dumps({{"import_s": t_import, "build_s": t_build, "read_s": t_read, "load_s": t_load,
                  "startup_s": t_build + t_load, "status": gains.status}}))
"""

#: The ideal loop's parameters (actuators.IDEAL_PARAMS), for the designs formulated on it.
IDEAL = {"servo_omega": [0.0], "actuator_delay": 0.0, "computation_delay": 0.0}
CASES = {
    "tracking (default: the sampled design of the loop that flies)": {},
    "hinf (ideal loop)": {"design": "hinf", **IDEAL},
    "paper, tau1 = 1 (ideal loop)": {"mode": "paper", "tau1": 1.0, **IDEAL},
}


#: The repository whose package is measured (not an installed copy).
ROOT = Path(__file__).resolve().parents[1]


def _run(code: str) -> dict:
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True, env=env).stdout
    return json.loads(out.splitlines()[-1])


def main() -> None:
    """Run the benchmark with the command-line options and print the machine and its figures."""
    ap = argparse.ArgumentParser()
    ap.add_argument("--repeat", type=int, default=5, help="fresh interpreters per start-up measurement")
    args = ap.parse_args()
    affinity = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else None
    load = os.getloadavg() if hasattr(os, "getloadavg") else None
    import cvxpy
    import numpy
    import scipy

    print(
        f"machine: {cpu_model()}, {os.cpu_count()} CPU(s) ({affinity} usable), {platform.platform()}, "
        f"Python {platform.python_version()}, numpy {numpy.__version__}, scipy {scipy.__version__}, "
        f"cvxpy {cvxpy.__version__}; load average before {load}"
    )
    print(
        "| case | fresh synthesis, s | start-up from file, median s (build + read + certify) | of it: read + checks, s "
        "| certify, s | import, median s | status | 1-min load after |"
    )
    print("|---|---|---|---|---|---|---|---|")
    with tempfile.TemporaryDirectory() as tmp:
        for name, overrides in CASES.items():
            path = str(Path(tmp) / "gains.yaml")
            synth = _run(SYNTH.format(overrides=repr(overrides), path=path))
            runs = [_run(LOAD.format(overrides=repr(overrides), path=path)) for _ in range(args.repeat)]
            start = statistics.median(r["startup_s"] for r in runs)
            read = statistics.median(r["read_s"] for r in runs)
            certify = statistics.median(r["load_s"] - r["read_s"] for r in runs)
            imp = statistics.median(r["import_s"] for r in runs)
            after = os.getloadavg()[0] if hasattr(os, "getloadavg") else float("nan")
            print(  # the load tells how far the figures are from an idle machine's (2 shared cores here)
                f"| {name} | {synth['synth_s']:.2f} | {start:.2f} (max {max(r['startup_s'] for r in runs):.2f}) "
                f"| {read:.3f} | {certify:.2f} | {imp:.2f} | {synth['status']} -> {runs[0]['status']} | {after:.1f} |"
            )


if __name__ == "__main__":
    main()
