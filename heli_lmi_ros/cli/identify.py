"""``heli-lmi identify``: the model file's derivatives from a flight's odometry and commands."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from heli_lmi_ros.cli.common import jsonable
from heli_lmi_ros.errors import ConfigError
from heli_lmi_ros.topics import DEFAULT_NAMESPACE


def cmd_identify(args: argparse.Namespace) -> int:
    """Run ``heli-lmi identify``: estimate the model file's derivatives from a bag's odom and cmd."""
    from heli_lmi_ros.analysis.identify import format_report, identify, report, write_model
    from heli_lmi_ros.model.hover import load_model

    out = Path(args.out)
    if out.exists() and not args.force:
        raise ConfigError(f"{out}: already exists; use --force to replace it")
    servos = None
    if args.config:  # the vehicle's servo dynamics (the delay is fitted or --delay, whatever the file says)
        from heli_lmi_ros.model.actuators import from_params
        from heli_lmi_ros.settings import load_config

        servos = from_params(load_config(args.config), 4, with_computation=False)
    result = identify(args.bag, load_model(args.prior), args.namespace, args.delay, servos=servos)
    write_model(result, args.bag, out, args.prior)
    rep = report(result, out)
    if args.figure:
        from heli_lmi_ros.figures.identify import write_identify_figure

        rep["figure"] = str(write_identify_figure(result, args.figure))
    print(json.dumps(jsonable(rep)) if args.json else format_report(rep))
    return 0


def add_parser(sub: argparse._SubParsersAction) -> None:
    """Add ``heli-lmi identify`` and its arguments to the subcommands ``sub``."""
    s = sub.add_parser("identify", help="estimate the model file's derivatives from a flight's odom and cmd")
    s.add_argument("bag")
    s.add_argument("--out", required=True, metavar="MODEL.yaml", help="identified model file to write")
    s.add_argument("--force", action="store_true", help="replace an existing --out file")
    s.add_argument(
        "--prior", metavar="MODEL.yaml", help="starting model, source of the unfitted ones (default packaged)"
    )
    s.add_argument("--namespace", default=DEFAULT_NAMESPACE, help=f"vehicle namespace (default {DEFAULT_NAMESPACE})")
    s.add_argument("--delay", type=float, metavar="S", help="input delay, s (default: estimated)")
    s.add_argument(
        "--config", help="take the servo dynamics from this parameters YAML (default: none, lumped in the delay)"
    )
    s.add_argument("--figure", metavar="PNG", help="write the measured and predicted responses to this PNG")
    s.add_argument("--json", action="store_true", help="print one JSON object")
    s.set_defaults(func=cmd_identify)
