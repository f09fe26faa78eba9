"""Designs side by side on the paper scenario, the sequence and four steps on the boundary of E(R): README tables.

Prints, per scenario, int e^2/c^2 and peak |e|/c for every design and channel, the ratio
tracking / LQI of int e^2/c^2 (goal <= 0.5), and a synthesis table (worst |u|, decay, norms,
scatter robustness).

Run: python benchmarks/compare_designs.py [--json FILE]
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from heli_lmi_ros.analysis.compare import report, run_scenarios, synthesise_all
from heli_lmi_ros.cli.common import jsonable
from heli_lmi_ros.pipeline import build_design
from heli_lmi_ros.settings import validate

CONFIG = Path(__file__).resolve().parent.parent / "config"
SCENARIOS = ["paper"] + [
    str(CONFIG / f"scenario_{n}.yaml")
    for n in ("sequence", "boundary_forward", "boundary_climb", "boundary_side", "boundary_mix")
]


def main() -> None:
    """Compare the designs with the command-line options and print the report."""
    ap = argparse.ArgumentParser()
    ap.add_argument("--json", help="also write the full report here")
    args = ap.parse_args()
    params = validate({})
    entries = synthesise_all(params)
    run_scenarios(params, entries, SCENARIOS)
    rep = jsonable(report(entries, build_design(params)))
    if args.json:
        Path(args.json).write_text(json.dumps(rep, indent=1))
    d = rep["designs"]
    print(
        "| design | synthesis s | worst \\|u_i\\| (step set, rigorous) lon lat col ped | decay 1/s | gamma | "
        "\\|\\|T_rz\\|\\|inf | stable of 500 scattered |"
    )
    print("|---|---|---|---|---|---|---|")
    for name, e in d.items():
        worst = " ".join(f"{v:.3f}" for v in e["step_set_bound"].values())
        gamma = "-" if e["gamma"] is None else f"{e['gamma']:.4g}"
        print(
            f"| {name} | {e['synthesis_time_s']:.2f} | {worst} | {e['decay_rate']:.3g} | {gamma} | "
            f"{e['hinf_norm']:.4g} | {round(500 * e['scatter_stable_fraction'])} |"
        )
    for s in SCENARIOS:
        label = Path(s).stem if s != "paper" else "paper"
        print(f"\n**{label}**: int e^2/c^2 (s) / peak |e|/c per channel u v w psi; overshoot %; ratio tracking/LQI")
        print(
            "\n| design | int e^2/c^2 u v w psi | peak \\|e\\|/c u v w psi | overshoot % (max) | lag s (max) | "
            "peak \\|u\\| (max) | clipped |"
        )
        print("|---|---|---|---|---|---|---|")
        for name, e in d.items():
            tr = e["scenarios"][s]["tracking"]
            ise = " ".join(f"{m['ise_norm_s']:.2e}" for m in tr.values())
            pk = " ".join(f"{m['peak_error_norm']:.3f}" for m in tr.values())
            ov = max(m["overshoot_pct"] for m in tr.values())
            lag = max(m["lag_s"] for m in tr.values())
            u = max(e["scenarios"][s]["peak_abs_command"].values())
            print(
                f"| {name} | {ise} | {pk} | {ov:.3f} | {lag:.3f} | {u:.3f} | {e['scenarios'][s]['clipped_samples']} |"
            )
        ratio = [
            d["tracking"]["scenarios"][s]["tracking"][ch]["ise_norm_s"]
            / d["lqi"]["scenarios"][s]["tracking"][ch]["ise_norm_s"]
            for ch in d["tracking"]["scenarios"][s]["tracking"]
        ]
        print(f"\nratio tracking / LQI of int e^2/c^2, u v w psi: {' '.join(f'{r:.3f}' for r in ratio)}")


if __name__ == "__main__":
    main()
