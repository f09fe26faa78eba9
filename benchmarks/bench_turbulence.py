"""The default gains in Dryden turbulence (issue 15 goal: moderate turbulence, saturated at most 1 % of the time).

Run: python benchmarks/bench_turbulence.py [--seeds N] [--level moderate]

The default design is synthesised once on the packaged linear model (outside the figures). The paper scenario
then runs in the embedded loop on the linear and the nonlinear plant in MIL-F-8785C low-altitude turbulence
(``turbulence_level``, at the default 10 m altitude) in a steady wind from the north of 0, 5 and 10 m/s
(``wind_ned`` south: the mean wind sets the gusts' convection speed, floored at 1 m/s, and so their
bandwidth), one run per turbulence seed. Printed per plant and wind: the fraction of control instants with
any command channel beyond +-1 (the goal's "saturated"), its worst over the seeds, the peak |u| per channel
(mean and worst over the seeds) against the certified step-set bound, and the peak tracking error per channel.
"""

from __future__ import annotations

import argparse
import os

import numpy as np
from machine import banner

from heli_lmi_ros.pipeline import build_design, run_synthesis
from heli_lmi_ros.settings import validate
from heli_lmi_ros.sim.embedded import run_closed_loop

GOAL_SATURATED = 0.01
WINDS = (0.0, 5.0, 10.0)  # m/s, from the north


def main() -> None:
    """Run the benchmark with the command-line options and print the machine and its figures."""
    ap = argparse.ArgumentParser()
    ap.add_argument("--seeds", type=int, default=5, help="turbulence seeds per row")
    ap.add_argument("--level", default="moderate", choices=("light", "moderate", "severe"))
    args = ap.parse_args()
    print(banner())
    design = build_design(validate({}))
    pre = run_synthesis(design, arbitrary_references=False)
    assert pre[0].ok, pre[0].reason
    bound = np.array(pre[1]["step_set_bound"])
    sys = design.system
    print(
        f"\nDefault gains, paper scenario, {args.level} turbulence, {args.seeds} seeds per row; certified "
        "step-set bound on |u| " + ", ".join(f"{n} {b:.3f}" for n, b in zip(sys.input_names, bound, strict=True))
    )
    print(
        "| plant | wind m/s | saturated, mean (worst) | peak \\|u\\| mean (worst) "
        + " ".join(sys.input_names)
        + " | peak \\|e\\| mean "
        + " ".join(sys.tracked)
        + " |"
    )
    print("|---|---|---|---|---|")
    worst_nonlinear = 0.0
    for plant in ("linear", "nonlinear"):
        for wind in WINDS:
            sat, peak_u, peak_e = [], [], []
            for seed in range(args.seeds):
                params = validate(
                    {
                        "plant_model": plant,
                        "turbulence_level": args.level,
                        "turbulence_seed": seed,
                        "wind_ned": [-wind, 0.0, 0.0],
                    }
                )
                res = run_closed_loop(params, None, design, pre)
                sat.append(float((np.abs(res.raw) > 1.0).any(axis=1).mean()))
                peak_u.append(np.abs(res.raw).max(axis=0))
                peak_e.append(np.abs(res.x[:, res.tracked_index] - res.r).max(axis=0))
            pu, pe = np.array(peak_u), np.array(peak_e)
            if plant == "nonlinear":
                worst_nonlinear = max(worst_nonlinear, max(sat))
            print(
                f"| {plant} | {wind:g} | {100 * np.mean(sat):.2f} % ({100 * max(sat):.2f} %) | "
                + " ".join(f"{m:.3f} ({w:.3f})" for m, w in zip(pu.mean(axis=0), pu.max(axis=0), strict=True))
                + " | "
                + " ".join(f"{m:.3f}" for m in pe.mean(axis=0))
                + " |"
            )
    verdict = "met" if worst_nonlinear <= GOAL_SATURATED else "NOT met"
    print(
        f"nonlinear plant: worst saturated fraction {100 * worst_nonlinear:.2f} % "
        f"(goal <= {100 * GOAL_SATURATED:g} %): {verdict}; load average after {os.getloadavg()}"
    )


if __name__ == "__main__":
    main()
