"""``heli-lmi envelope``: the boundary steps of E(R) scaled past the certified set, linear and nonlinear plant."""

from __future__ import annotations

import argparse
import json
from dataclasses import asdict
from pathlib import Path

from heli_lmi_ros.cli.common import add_config, flown_gains, jsonable, load_params


def cmd_envelope(args: argparse.Namespace) -> int:
    """Run ``heli-lmi envelope``: the same gains on every scaled boundary step and plant; a table and a figure."""
    from heli_lmi_ros.analysis.envelope import SCALES, envelope
    from heli_lmi_ros.figures.envelope import write_envelope_figure
    from heli_lmi_ros.paths import check_new_file
    from heli_lmi_ros.pipeline import build_design

    params = load_params(args)
    if args.figure:  # refused before the runs, not after them
        check_new_file(Path(args.figure), "--figure", args.force)
    design = build_design(params)
    gains = flown_gains(args, params, design)
    plants = ("linear", "nonlinear") if args.plant == "both" else (args.plant,)
    points = envelope(params, design, gains, args.scales or SCALES, plants)
    rep = {"scales": args.scales or list(SCALES), "plants": list(plants), "points": [asdict(p) for p in points]}
    if args.figure:
        rep["figure"] = str(write_envelope_figure(points, args.figure))
    if args.json:
        print(json.dumps(jsonable(rep)))
        return 0
    print("plant      axis  scale  peak |e|/b  peak |u|  saturated")
    for p in points:
        tail = (
            f"{p.peak_error:10.3f}  {p.peak_command:8.3f}  {100 * p.saturated_fraction:7.1f} %"
            if p.finite
            else "  diverged"
        )
        print(f"{p.plant:9s}  {p.axis:4s}  {p.scale:5.2f}  {tail}")
    if args.figure:
        print(f"  figure: {args.figure}")
    return 0


def add_parser(sub: argparse._SubParsersAction) -> None:
    """Add ``heli-lmi envelope`` and its arguments to the subcommands ``sub``."""
    s = sub.add_parser("envelope", help="boundary steps of E(R) scaled by s, on the linear and nonlinear plant")
    add_config(s)
    s.add_argument("--scales", type=float, nargs="+", metavar="S", help="scales of the boundary step (default 0.25-3)")
    s.add_argument("--plant", choices=("linear", "nonlinear", "both"), default="both", help="plants (default both)")
    s.add_argument(
        "--gains-file", metavar="FILE", help="fly a gains file's gains, re-certified here, instead of solving"
    )
    s.add_argument("--figure", metavar="PNG", help="write the envelope figure to this PNG")
    s.add_argument("--force", action="store_true", help="replace an existing --figure file")
    s.add_argument("--json", action="store_true", help="print one JSON object")
    s.set_defaults(func=cmd_envelope)
