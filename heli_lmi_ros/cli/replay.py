"""``heli-lmi replay``: re-run the controller core over a bag and compare the commands."""

from __future__ import annotations

import argparse
import math
import sys

import numpy as np

from heli_lmi_ros.cli.common import EXIT_FAILED, add_config, add_plant, load_params
from heli_lmi_ros.errors import ConfigError
from heli_lmi_ros.topics import DEFAULT_NAMESPACE


def cmd_replay(args: argparse.Namespace) -> int:
    """Run ``heli-lmi replay``: recompute every recorded command; exit 1 unless all compared and within tolerance."""
    from heli_lmi_ros.bag.replay import replay
    from heli_lmi_ros.model.actuators import from_params as actuator_from_params
    from heli_lmi_ros.model.trim import design_model_from_params, trim_map_from_params
    from heli_lmi_ros.runtime.kinematics import kinematics_from_params
    from heli_lmi_ros.sim.nonlinear_plant import operating_point

    tol = args.tolerance
    if not (math.isfinite(tol) and tol >= 0.0):
        raise ConfigError(f"--tolerance must be a finite number >= 0, got {tol!r}")
    p = load_params(args)
    model = design_model_from_params(p)  # the controller's: its flapping estimator and trim schedule
    rep = replay(
        args.bag,
        model,
        p["control_rate"],
        p["state_timeout"],
        p["flapping_timeout"],
        np.array(p["failsafe_command"]),
        args.namespace,
        actuator_from_params(p, model.B.shape[1]),
        operating_point(p),
        trim_map_from_params(p),
        kinematics_from_params(p, model),
    )
    not_compared = ", ".join(f"{k} {n}" for k, n in sorted(rep.not_compared.items())) or "none"
    print(
        f"replayed {rep.commands} commands (not compared: {not_compared}): largest |recorded - recomputed| = "
        f"{rep.max_abs_diff:.3g} at t = {rep.worst_time_s:.3f} s; dropped inputs: {rep.rejected or 'none'}"
    )
    if rep.skipped:
        print(f"heli-lmi: replay failed: {rep.skipped} recorded command(s) could not be compared", file=sys.stderr)
        return EXIT_FAILED
    if not rep.passes(tol):
        print(f"heli-lmi: replay differs by {rep.max_abs_diff:.3g} > tolerance {tol:g}", file=sys.stderr)
        return EXIT_FAILED
    return 0


def add_parser(sub: argparse._SubParsersAction) -> None:
    """Add ``heli-lmi replay`` and its arguments to the subcommands ``sub``."""
    s = sub.add_parser("replay", help="re-run the controller core over a bag and compare commands")
    add_config(s, design=False)
    s.add_argument("bag")
    s.add_argument("--tolerance", type=float, default=1e-6, help="largest allowed difference (default 1e-6)")
    s.add_argument("--namespace", default=DEFAULT_NAMESPACE, help=f"vehicle namespace (default {DEFAULT_NAMESPACE})")
    add_plant(s, "the airframe the bag was flown on (nonlinear: the odometry is measured from its hover trim)")
    s.set_defaults(func=cmd_replay)
