"""Margins and tracking of every design on the loop that flies: the table of README "The loop that flies".

Each design is made on its own loop (paper, hinf and robust on the ideal loop, as they are formulated;
tracking, the default, on the loop that flies), then certified and flown on the default loop that flies
(X-Cell servos, 30 ms transport delay, one 10 ms control period of computation delay, 100 Hz), and on the
ideal loop for the price of the servos and delays.  The LQI is tuned to the same margins and authority.

Run: python benchmarks/flying_table.py [--robust]   (the robust design takes minutes)
"""

from __future__ import annotations

import argparse
import json
import platform
import time
from dataclasses import replace
from typing import Any

from heli_lmi_ros.design.lqi import flying_lqi
from heli_lmi_ros.design.result import SynthesisResult
from heli_lmi_ros.model.actuators import IDEAL_PARAMS
from heli_lmi_ros.paths import config_file
from heli_lmi_ros.pipeline import Design, build_design, certify_gains, run_synthesis
from heli_lmi_ros.settings import load_config, validate
from heli_lmi_ros.sim.embedded import run_closed_loop


def on_loop(made: Design, loop: Design) -> Design:
    """``made``'s design model and claims with the loop (actuators, rate, requirements) of ``loop``."""
    return replace(loop, system=made.system, loop=replace(loop.loop, replica=made.sampled), tracking=made.tracking)


def row(name: str, design: Design, gains: SynthesisResult, params: dict[str, Any]) -> dict[str, Any]:
    """Certificates and the paper scenario of ``gains`` on ``design``'s loop."""
    g, certs = certify_gains(design, gains, arbitrary_references=False)
    f = certs["flying_loop"]
    out: dict[str, Any] = {"design": name, "status": g.status, "spectral_radius": f["spectral_radius"]}
    out["failed"] = [k for k, v in {**certs["checks"], **certs.get("flying_checks", {})}.items() if not v["passed"]]
    if f["stable"]:
        lat = f["margins"]["loop_at_a_time"].values()
        out.update(
            gm_up_db=min(v["gain_margin_up_db"] for v in lat),
            gm_down_db=max(v["gain_margin_down_db"] for v in lat),
            pm_deg=min(v["phase_margin_deg"] for v in lat),
            disk_db=f["margins"]["disk"]["gain_margin_db"],
            extra_delay_ms=1e3 * f["margins"]["extra_delay_s"],
            step_set_bound=max(f["step_set_bound"]),
        )
    # flown whatever the status (the embedded run refuses unusable gains): what the loop does with them
    run = run_closed_loop(params, None, design, (replace(g, status="optimal"), certs)).summary
    tr = run["tracking"]
    out["ise"] = {ch: m["ise_norm_s"] for ch, m in tr.items()}
    out["peak_error"] = {ch: m["peak_error_norm"] for ch, m in tr.items()}
    out["clipped_samples"] = run["clipped_samples"]
    return out


def main() -> None:
    """Print every design's row as JSON, then as text."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--robust", action="store_true", help="include the robust design (minutes)")
    args = ap.parse_args()
    flying_params, ideal_params = validate({}), validate(IDEAL_PARAMS)
    flying, ideal = build_design(flying_params), build_design(ideal_params)
    cases = {
        "paper (tau1 = 1)": {"mode": "paper", "tau1": 1.0},
        "hinf": {"design": "hinf"},
        "tracking, ideal-loop design": {},
    }
    if args.robust:  # the 64-vertex set of config/heli_lmi_robust.yaml (ideal loop)
        cases["robust (config/heli_lmi_robust.yaml)"] = load_config(config_file("heli_lmi_robust.yaml"))
    rows = []
    for name, overrides in cases.items():
        made = build_design(validate({**overrides, **IDEAL_PARAMS}))  # load_config's values are validated
        t0 = time.perf_counter()
        gains, _ = run_synthesis(made, arbitrary_references=False)
        dt = time.perf_counter() - t0
        for loop_name, loop, params in (("flying", flying, flying_params), ("ideal", ideal, ideal_params)):
            r = row(name, on_loop(made, loop), gains, params)
            rows.append({**r, "loop": loop_name, "synthesis_s": dt})
    t0 = time.perf_counter()
    gains, _ = run_synthesis(flying, arbitrary_references=False)
    dt = time.perf_counter() - t0
    rows.append(
        {**row("tracking (default, sampled)", flying, gains, flying_params), "loop": "flying", "synthesis_s": dt}
    )
    lqi = flying_lqi(flying)
    rows.append(
        {**row("LQI, same margins", flying, lqi, flying_params), "loop": "flying", "synthesis_s": lqi.solve_time_s}
    )
    print(json.dumps({"machine": platform.processor() or platform.machine(), "rows": rows}, default=float))
    for r in rows:
        m = (
            f"GM +{r['gm_up_db']:.1f}/{r['gm_down_db']:.1f} dB, PM {r['pm_deg']:.1f} deg, disk {r['disk_db']:.2f} dB, "
            f"+{r['extra_delay_ms']:.0f} ms, |u| {r['step_set_bound']:.3f}"
            if "pm_deg" in r
            else "unstable"
        )
        ise = " ".join(f"{v:.2g}" for v in r["ise"].values())
        pk = " ".join(f"{v:.3f}" for v in r["peak_error"].values())
        print(
            f"{r['design']:30s} {r['loop']:6s} {r['status']:12s} rho {r['spectral_radius']:.4f}  {m}  ise [{ise}]  "
            f"peak [{pk}]  clipped {r['clipped_samples']}  ({r['synthesis_s']:.1f} s)  "
            f"failed: {', '.join(r['failed']) or '-'}"
        )


if __name__ == "__main__":
    main()
