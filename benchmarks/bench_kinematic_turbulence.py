"""The kinematic compensation in turbulence: whether it keeps control where the loop without it does.

Run: python benchmarks/bench_kinematic_turbulence.py [--seeds N] [--level moderate]

The consistent design (``design_model: nonlinear_hover``) is synthesised once; the paper scenario then flies on the
nonlinear plant at 1 kHz with the trim-map feedforward, in MIL-F-8785C turbulence and with odometry noise (per channel
[u v w p q r phi theta psi]: 0.05 m/s, 0.01 rad/s, 0.005 rad; one seed for both per run), without and with
``kinematic_compensation``. Printed per seed: the fraction of commands beyond +-1, the peak |u| and the peak |e|/c per
tracked channel; then how many seeds of each kept every command within +-1.
"""

from __future__ import annotations

import argparse
import os

from machine import banner

from heli_lmi_ros.pipeline import build_design, run_synthesis
from heli_lmi_ros.settings import validate
from heli_lmi_ros.sim.embedded import run_closed_loop

NOISE = [0.05, 0.05, 0.05, 0.01, 0.01, 0.01, 0.005, 0.005, 0.005]


def main() -> None:
    """Run the benchmark with the command-line options and print the machine and its figures."""
    ap = argparse.ArgumentParser()
    ap.add_argument("--seeds", type=int, default=10, help="turbulence and noise seeds")
    ap.add_argument("--level", default="moderate", choices=("light", "moderate", "severe"))
    args = ap.parse_args()
    print(banner())
    base = {"sim_rate": 1000.0, "design_model": "nonlinear_hover"}
    design = build_design(validate(base))
    pre = run_synthesis(design, arbitrary_references=False)
    assert pre[0].ok, pre[0].reason
    names = design.system.tracked
    print(f"\n{args.level} turbulence, consistent design + trim feedforward, paper scenario, nonlinear plant at 1 kHz")
    columns = " | ".join(f"peak \\|e\\|/c {n}" for n in names)
    print(f"| seed | compensation | beyond ±1 | peak \\|u\\| | {columns} |")
    print("|---|---|---|---|" + "---|" * len(names))
    within = {False: 0, True: 0}
    for seed in range(args.seeds):
        for comp in (False, True):
            values = {
                **base,
                "plant_model": "nonlinear",
                "trim_feedforward": True,
                "kinematic_compensation": comp,
                "turbulence_level": args.level,
                "turbulence_seed": seed,
                "odom_noise_std": NOISE,
                "odom_noise_seed": seed,
            }
            s = run_closed_loop(validate(values), None, design, pre).summary
            beyond, peak = max(s["saturated_fraction"].values()), max(s["peak_abs_command"].values())
            within[comp] += beyond == 0.0
            errors = " | ".join(f"{s['tracking'][n]['peak_error_norm']:.3f}" for n in names)
            print(f"| {seed} | {'on' if comp else 'off'} | {100 * beyond:.2f} % | {peak:.3f} | {errors} |")
    print(
        f"every command within ±1: without the compensation {within[False]} of {args.seeds} seeds, "
        f"with it {within[True]} of {args.seeds}; load average after {os.getloadavg()}"
    )


if __name__ == "__main__":
    main()
