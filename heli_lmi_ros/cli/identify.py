"""``heli-lmi identify``: the model file's derivatives from a flight's odometry and commands."""

from __future__ import annotations

import argparse
import json
import math
from pathlib import Path

from heli_lmi_ros.cli.common import jsonable
from heli_lmi_ros.errors import ConfigError
from heli_lmi_ros.topics import DEFAULT_NAMESPACE


def cmd_identify(args: argparse.Namespace) -> int:
    """Run ``heli-lmi identify``: estimate the model file's derivatives from a bag's odom and cmd."""
    from heli_lmi_ros.analysis.identify import (
        BOUNDS_SIGMA,
        format_report,
        identify,
        report,
        robust_parameters,
        tail_rotor_ratios,
        write_model,
        write_robust_config,
    )
    from heli_lmi_ros.model.hover import load_model
    from heli_lmi_ros.paths import check_new_file
    from heli_lmi_ros.settings import load_config

    out = Path(args.out)
    robust = Path(args.robust_config) if args.robust_config else None
    for path, flag in ((out, "--out"), (robust, "--robust-config")):
        if path is not None:
            check_new_file(path, flag, args.force)
    if robust is not None and robust.resolve() == out.resolve():
        raise ConfigError(f"--robust-config {robust}: is the --out model file; give the parameters file its own path")
    k_sigma = BOUNDS_SIGMA if args.bounds_sigma is None else args.bounds_sigma
    if not (math.isfinite(k_sigma) and k_sigma > 0.0):
        raise ConfigError(f"--bounds-sigma must be a positive number of standard errors, got {k_sigma!r}")
    config = load_config(args.config)  # its servo dynamics and uncertainty_groups (packaged defaults without)
    servos = None
    if args.config:  # the vehicle's servo dynamics (the delay is fitted or --delay, whatever the file says)
        from heli_lmi_ros.model.actuators import from_params

        servos = from_params(config, 4, with_computation=False)
    groups = config["uncertainty_groups"]
    tail_rotor = tail_rotor_ratios(args.prior) if args.rigid_body else None
    result = identify(
        args.bag,
        load_model(args.prior),
        args.namespace,
        args.delay,
        servos=servos,
        rigid_body=args.rigid_body,
        tail_rotor=tail_rotor,
        method=args.method,
    )
    # the robust set is checked before either file is written: a refused set leaves no model file behind
    params = None if robust is None else robust_parameters(result, out, k_sigma, groups)
    write_model(result, args.bag, out, args.prior, args.force)
    rep = report(result, out, k_sigma, groups)
    if robust is not None:
        rep["robust_config"] = str(write_robust_config(params, args.bag, robust, k_sigma, args.force))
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
    s.add_argument("--force", action="store_true", help="replace existing --out and --robust-config files")
    s.add_argument(
        "--prior", metavar="MODEL.yaml", help="starting model, source of the unfitted ones (default packaged)"
    )
    s.add_argument("--namespace", default=DEFAULT_NAMESPACE, help=f"vehicle namespace (default {DEFAULT_NAMESPACE})")
    s.add_argument("--delay", type=float, metavar="S", help="input delay, s (default: estimated)")
    s.add_argument(
        "--rigid-body",
        action="store_true",
        help="a vehicle's bag (or the nonlinear plant's): estimate the trim attitude, take the kinematics and "
        "gravity exactly, and the pedal's side force and roll from the prior's tail-rotor geometry (default: the "
        "linear plant's bag)",
    )
    s.add_argument(
        "--method",
        choices=("output_error", "filter_error"),
        default="output_error",
        help="output_error (default): simulate each 10 s segment from the commands; filter_error: fit a Kalman "
        "filter's innovations, with the gusts as process noise (for a flight in turbulence)",
    )
    s.add_argument(
        "--config",
        help="the vehicle's servo dynamics and uncertainty_groups from this parameters YAML (default: no servos, "
        "the servo lag lumped in the delay; the default groups)",
    )
    s.add_argument(
        "--robust-config",
        metavar="PARAMS.yaml",
        help="also write a parameters file for 'heli-lmi synth --config': design: robust over the identified set "
        "(model_file --out, uncertainty_bounds at --bounds-sigma)",
    )
    s.add_argument(
        "--bounds-sigma",
        type=float,
        metavar="K",
        help="uncertainty_bounds hold every fitted derivative within K standard errors (default 3)",
    )
    s.add_argument("--figure", metavar="PNG", help="write the measured and predicted responses to this PNG")
    s.add_argument("--json", action="store_true", help="print one JSON object")
    s.set_defaults(func=cmd_identify)
