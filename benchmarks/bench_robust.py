"""Wall time of the robust design (``design: robust``, config/heli_lmi_robust.yaml: 64 vertices) by stage.

Each run is a fresh interpreter: imports first (not timed), then build_design + run_synthesis
(arbitrary_references=False, as synthesis_node and ``heli-lmi campaign``) timed as a whole, with the
stage-1 SDPs, the stage-2 response maps and cone programs, and the certificates timed by wrapping
their functions.  The nominal design (``design: tracking``) on the same config is run the same way.

Also the exact step-set worst |u_i| of the nominal model, the worst vertex and the worst of ``--interior``
seeded samples inside the set (outside the timing).

Run: python benchmarks/bench_robust.py [--repeat N] [--interior N]
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys

SNIPPET = """
import json, os, sys, time
import cvxpy  # noqa: F401
from heli_lmi_ros import design as dm, robust_design as rd, tracking_design as td
from heli_lmi_ros.settings import load_config, validate
spent = {}
def timed(owner, name, key):
    f = getattr(owner, name)
    def wrapper(*a, **k):
        t = time.perf_counter()
        try:
            return f(*a, **k)
        finally:
            spent[key] = spent.get(key, 0.0) + time.perf_counter() - t
    setattr(owner, name, wrapper)
timed(td.StateFeedbackLMI, "solve", "stage1_sdps_s")
timed(td, "stacked_maps", "stage2_maps_s")
timed(td, "feedforward", "stage2_cone_programs_s")
timed(td, "step_set_worst_case", "rigorous_step_bound_s")
timed(dm, "certify", "nominal_certificates_s")
timed(dm, "robust_certificates", "vertex_certificates_s")
params = validate({**load_config("config/heli_lmi_robust.yaml"), "design": sys.argv[1]})
t0 = time.perf_counter()
design = dm.build_design(params)
gains, certs = dm.run_synthesis(design, arbitrary_references=False)
total = time.perf_counter() - t0
vc = certs.get("vertex_certificates") or {}
# interior models: the step-set bound is shown at the vertices only (not affine in (A, B)); sample the hull
from heli_lmi_ros.certify.continuous import step_set_worst_case
from heli_lmi_ros.certify.vertices import vertex_system
from heli_lmi_ros.model.uncertainty import from_params
uset = from_params(params, design.model)
inner = [float(step_set_worst_case(vertex_system(design.system, uset.sample_model(i, 0)), gains.K, gains.L,
                                   design.R, design.omega).bound.max()) for i in range(int(sys.argv[2]))]
print(json.dumps({"total_s": total, "status": gains.status, "solves": gains.solves, "vertices": len(design.vertices),
                  "worst_vertex_step": (vc.get("worst") or {}).get("step_set_bound", {}).get("value"),
                  "nominal_step": max(certs["step_set_bound"]), "interior_step_max": max(inner),
                  "load": os.getloadavg()[0], **spent}))
"""

KEYS = (
    "stage1_sdps_s",
    "stage2_maps_s",
    "stage2_cone_programs_s",
    "rigorous_step_bound_s",
    "nominal_certificates_s",
    "vertex_certificates_s",
)


def main() -> None:
    """Time the robust and nominal designs on the robust config and print the table."""
    ap = argparse.ArgumentParser()
    ap.add_argument("--repeat", type=int, default=1)
    ap.add_argument("--interior", type=int, default=200, help="interior samples (seed 0) for the step-set bound")
    args = ap.parse_args()
    env = {**os.environ, "PYTHONPATH": os.getcwd()}
    head = " | ".join(KEYS) + " | step-set max |u_i|: nominal, worst vertex, worst interior sample"
    print(f"| design | vertices | SDPs | total s (median) | {head} | status | 1-min load |")
    print("|---" * (len(KEYS) + 7) + "|")
    for name in ("tracking", "robust"):
        runs = []
        for _ in range(args.repeat):
            cmd = [sys.executable, "-c", SNIPPET, name, str(args.interior)]
            out = subprocess.run(cmd, capture_output=True, text=True, check=True, env=env)
            runs.append(json.loads(out.stdout.strip().splitlines()[-1]))
        med = {k: statistics.median(r.get(k, 0.0) for r in runs) for k in ("total_s", *KEYS)}
        print(
            f"| {name} | {runs[0]['vertices']} | {runs[0]['solves']} | {med['total_s']:.1f} | "
            + " | ".join(f"{med[k]:.1f}" for k in KEYS)
            + f" | {runs[0]['nominal_step']:.4f}, {runs[0]['worst_vertex_step'] or float('nan'):.4f}, "
            + f"{runs[0]['interior_step_max']:.4f} | {runs[0]['status']} | "
            + ", ".join(format(r["load"], ".1f") for r in runs)
            + " |"
        )


if __name__ == "__main__":
    main()
