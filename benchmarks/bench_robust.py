"""Wall time of the robust design (``design: robust``, config/heli_lmi_robust.yaml: 64 vertices) by stage.

Three designs in one run, so that their ratios share the machine's load: the nominal design (``design:
tracking``), the robust design with its cutting planes (the default) and the robust design with every vertex
active from the start (``--full``: stage 2 without its cutting plane; stage 1 takes every vertex by default).
Each row gives the rounds and the vertices each cutting plane used (stage 1, stage 2, the common-Lyapunov
check of the certificates).

Each run is a fresh interpreter: imports first (not timed), then build_design + run_synthesis
(arbitrary_references=False, as synthesis_node and ``heli-lmi campaign``) timed as a whole, with the
stage-1 SDPs, the stage-2 response maps and cone programs, and the certificates timed by wrapping
their functions.  The nominal design (``design: tracking``) on the same config is run the same way.

Also the exact step-set worst |u_i| of the nominal model, the worst vertex and the worst of ``--interior``
seeded samples inside the set (outside the timing).

``--eight``: also the robust design over eight groups (256 vertices), the stated set with its moment group split
into roll (Lu, Lv, Lb, Lw), pitch (Mu, Mv, Ma, Mw) and yaw (Nv, Np, Nw, Nr) moments, each at +-20 %.

Run: python benchmarks/bench_robust.py [--repeat N] [--interior N] [--full] [--eight]
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import subprocess
import sys

from machine import cpu_model

SNIPPET = """
import json, os, sys, time
from dataclasses import replace
import cvxpy  # noqa: F401
from heli_lmi_ros import pipeline as dm
from heli_lmi_ros.design import tracking as td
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
for name in ("step_sets_at", "step_set_at"):  # the stacked loops, or one loop at a time (the code before them)
    if hasattr(td, name):
        timed(td, name, "rigorous_step_bound_s")
timed(dm, "certify", "nominal_certificates_s")
timed(dm, "robust_certificates", "vertex_certificates_s")
params = validate({**load_config("config/heli_lmi_robust.yaml"), "design": sys.argv[1].split("-")[0],
                   **json.loads(sys.argv[3])})
t0, c0 = time.perf_counter(), time.process_time()
design = dm.build_design(params)
if sys.argv[1].endswith("-full"):
    design = replace(design, tracking=replace(design.tracking, stage1_cuts=False, stage2_cuts=False))
gains, certs = dm.run_synthesis(design, arbitrary_references=False)
total, cpu = time.perf_counter() - t0, time.process_time() - c0
vc = certs.get("vertex_certificates") or {}
# interior models: the step-set bound is shown at the vertices only (not affine in (A, B)); sample the hull
from heli_lmi_ros.certify.continuous import step_set_worst_cases
from heli_lmi_ros.certify.vertices import vertex_system
from heli_lmi_ros.model.uncertainty import from_params
uset = from_params(params, design.model)
inner = [float(wc.bound.max()) for wc in step_set_worst_cases(
    [vertex_system(design.system, uset.sample_model(i, 0)) for i in range(int(sys.argv[2]))], gains.K, gains.L,
    design.R, design.omega)]
cp = gains.report.get("cutting_plane") or {}
qs = vc.get("quadratic_stability") or {}
used = {"stage1": [cp.get("stage1_rounds"), len(cp.get("stage1_vertices", []))],
        "stage2": [cp.get("stage2_rounds"), len(cp.get("stage2_vertices", []))],
        "lyapunov": [qs.get("rounds"), len(qs.get("active_vertices", []))]}
print(json.dumps({"total_s": total, "cpu_s": cpu, "status": gains.status, "solves": gains.solves,
                  "vertices": len(design.vertices),
                  "q_search": [round(q, 2) for q, _ in gains.report.get("q_search", [])],
                  "q_predictor": gains.report.get("q_predictor"), "q": gains.report.get("integral_weight_q"),
                  "used": used,
                  "worst_vertex_step": (vc.get("worst") or {}).get("step_set_bound", {}).get("value"),
                  "nominal_step": max(certs["step_set_bound"]), "interior_step_max": max(inner),
                  "load": os.getloadavg()[0], **spent}))
"""

#: The stated set with its moment group split in three: eight groups, 256 vertices (``--eight``).
EIGHT_GROUPS = {
    "uncertainty_groups": [
        "force:Xu,Xa,Yv,Yb,Za,Zb,Zw,Zr",
        "roll_moment:Lu,Lv,Lb,Lw",
        "pitch_moment:Mu,Mv,Ma,Mw",
        "yaw_moment:Nv,Np,Nw,Nr",
        "rotor_lag:tau_f",
        "rotor_coupling:Ab,Ba",
        "cyclic:Alon,Alat,Blon,Blat",
        "collective_pedal:Zcol,Ncol,Nped",
    ],
    "uncertainty_bounds": [0.2, 0.2, 0.2, 0.2, 0.2, 0.2, 0.1, 0.2],
}

KEYS = (
    "stage1_sdps_s",
    "stage2_maps_s",
    "stage2_cone_programs_s",
    "rigorous_step_bound_s",
    "nominal_certificates_s",
    "vertex_certificates_s",
)


def main() -> None:
    """Time the nominal and robust designs on the robust config in one run and print the table and ratios."""
    ap = argparse.ArgumentParser()
    ap.add_argument("--repeat", type=int, default=1)
    ap.add_argument("--interior", type=int, default=200, help="interior samples (seed 0) for the step-set bound")
    ap.add_argument("--full", action="store_true", help="also the robust design with every vertex active")
    ap.add_argument("--eight", action="store_true", help="also the robust design over eight groups (256 vertices)")
    args = ap.parse_args()
    env = {**os.environ, "PYTHONPATH": os.getcwd()}
    print(
        f"machine: {cpu_model()}, {os.cpu_count()} CPU(s), {platform.platform()}, 1-min load {os.getloadavg()[0]:.1f}"
    )
    head = " | ".join(KEYS) + " | step-set max |u_i|: nominal, worst vertex, worst interior sample"
    used = "rounds / vertices used: stage 1, stage 2, common P"
    path = "q of the full stage-1 SDPs (sorted) -> q; predictor SDP: vertices at q"
    print(
        f"| design | vertices | SDPs | {path} | total s (median) | x nominal | CPU s, all threads | x nominal | {used} "
        + f"| {head} | status | 1-min load |"
    )
    print("|---" * (len(KEYS) + 12) + "|")
    nominal = None
    rows = [("tracking", {}), ("robust", {})]
    rows += [("robust-full", {})] * args.full + [("robust-eight", EIGHT_GROUPS)] * args.eight
    for name, extra in rows:
        runs = []
        for _ in range(args.repeat):
            cmd = [sys.executable, "-c", SNIPPET, name, str(args.interior), json.dumps(extra)]
            out = subprocess.run(cmd, capture_output=True, text=True, check=True, env=env)
            runs.append(json.loads(out.stdout.strip().splitlines()[-1]))
        med = {k: statistics.median(r.get(k, 0.0) for r in runs) for k in ("total_s", "cpu_s", *KEYS)}
        nominal = nominal or (med["total_s"], med["cpu_s"])
        u = runs[0]["used"]
        rounds = (
            ", ".join(f"{u[k][0]} / {u[k][1]}" for k in ("stage1", "stage2", "lyapunov"))
            if runs[0]["vertices"]
            else "-"
        )
        pred = runs[0].get("q_predictor")
        q_path = " ".join(f"{q:g}" for q in runs[0]["q_search"]) + f" -> {runs[0]['q']:.4g}"
        q_path += f"; {pred['vertices']} at {pred['q']:.4g}" if pred else ""
        print(
            f"| {name} | {runs[0]['vertices']} | {runs[0]['solves']} | {q_path} | {med['total_s']:.1f} | "
            + f"{med['total_s'] / nominal[0]:.1f} | {med['cpu_s']:.1f} | {med['cpu_s'] / nominal[1]:.1f} | {rounds} | "
            + " | ".join(f"{med[k]:.1f}" for k in KEYS)
            + f" | {runs[0]['nominal_step']:.4f}, {runs[0]['worst_vertex_step'] or float('nan'):.4f}, "
            + f"{runs[0]['interior_step_max']:.4f} | {runs[0]['status']} | "
            + ", ".join(format(r["load"], ".1f") for r in runs)
            + " |",
            flush=True,
        )


if __name__ == "__main__":
    main()
