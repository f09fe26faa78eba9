"""``heli-lmi simulate``: synthesis, the embedded closed loop, its bag, figures and summary."""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

from heli_lmi_ros.cli.common import add_config, add_plant, jsonable, load_params
from heli_lmi_ros.errors import SynthesisError


def cmd_simulate(args: argparse.Namespace) -> int:
    """Run ``heli-lmi simulate``: synthesis, the embedded closed loop, bag, figures and summary."""
    from heli_lmi_ros.figures.run import write_figures
    from heli_lmi_ros.paths import staged_output
    from heli_lmi_ros.pipeline import build_design, run_synthesis
    from heli_lmi_ros.sim.embedded import run_closed_loop

    params = load_params(args)
    out = Path(args.out)
    # Everything is written into a staging directory that becomes --out only when the run completed.
    with staged_output(out, "--out", args.force) as stage:
        design = build_design(params)
        gains, certs = run_synthesis(design)
        if not gains.ok:
            raise SynthesisError(gains.reason)
        t0 = time.perf_counter()
        res = run_closed_loop(params, None if args.no_record else stage / "run", design, (gains, certs))
        wall = time.perf_counter() - t0
        figures = [] if args.no_figures else write_figures(res, design.system.tracked, design.system.input_names, stage)
        figures = [out / p.name for p in figures]
        summary = jsonable(
            {
                **res.summary,
                "mode": gains.mode,
                "gamma": gains.gamma,
                "plant_model": params["plant_model"],
                "certificates": certs,
                "loop_wall_time_s": wall,
                "real_time_factor": res.summary["duration_s"] / wall,
                "bag": None if args.no_record else str(out / "run"),
                "figures": [str(p) for p in figures],
            }
        )
        (stage / "summary.json").write_text(json.dumps(summary, indent=2))
    print(
        f"{gains.mode} gains: gamma = {gains.gamma:.6g}; closed loop on the {params['plant_model']} plant "
        f"{res.summary['duration_s']:.1f} s simulated "
        f"in {wall:.2f} s ({summary['real_time_factor']:.0f}x real time)"
    )
    for name, m in res.summary["tracking"].items():
        print(
            f"  {name:4s} overshoot {m['overshoot_pct']:6.3f} %   settling {m['settling_time_s']:6.2f} s   "
            f"final error {m['final_error']:+.2e}   int e^2/c^2 {m['ise_norm_s']:.2e} s   "
            f"peak |e|/c {m['peak_error_norm']:.3f}   lag {m['lag_s']:.3f} s"
        )
    for name in design.system.input_names:
        print(
            f"  u_{name:4s} peak |u| {res.summary['peak_abs_command'][name]:.4f}   "
            f"saturated {100 * res.summary['saturated_fraction'][name]:.1f} % of the time"
        )
    print(
        f"  outputs in {out}: "
        + ", ".join(["run/ (rosbag2 MCAP)"] * (not args.no_record) + [p.name for p in figures] + ["summary.json"])
    )
    return 0


def add_parser(sub: argparse._SubParsersAction) -> None:
    """Add ``heli-lmi simulate`` and its arguments to the subcommands ``sub``."""
    s = sub.add_parser("simulate", help="embedded closed loop of the paper's scenario, recorded to MCAP")
    add_config(s)
    s.add_argument("--out", default="heli_lmi_run", help="output directory (default: heli_lmi_run)")
    s.add_argument("--no-record", action="store_true", help="do not write the bag")
    s.add_argument("--no-figures", action="store_true", help="do not write the PNG figures")
    s.add_argument("--force", action="store_true", help="replace a non-empty --out directory (at the end of the run)")
    add_plant(s, "the simulated airframe")
    s.set_defaults(func=cmd_simulate)
