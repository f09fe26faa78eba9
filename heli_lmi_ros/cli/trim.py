"""``heli-lmi trim``: trim and linearise the nonlinear model, compared with the linear one."""

from __future__ import annotations

import argparse
import json

import numpy as np

from heli_lmi_ros.cli.common import add_config, jsonable, load_params


def cmd_trim(args: argparse.Namespace) -> int:
    """Run ``heli-lmi trim``: trim the nonlinear model, linearise it, compare with the model file's linear model."""
    from heli_lmi_ros.model.hover import INPUT_NAMES, STATE_NAMES, load_model
    from heli_lmi_ros.model.trim import DOMINANT, compare_with_linear, linearise, load_nonlinear, trim

    model_file = load_params(args)["model_file"] or None
    nonlinear = load_nonlinear(model_file)
    point = trim(nonlinear, args.speed)
    A, B = linearise(nonlinear, point)
    rep = {
        "speed": point.speed,
        "advance_ratio": abs(point.speed) / nonlinear.tip_speed,
        "state_names": STATE_NAMES,
        "state": point.x,
        "input_names": INPUT_NAMES,
        "inputs": point.inputs,
        "hover_pitch_rad": {"col": nonlinear.col_trim, "ped": nonlinear.ped_trim},
        "trim_residual_max": float(np.abs(point.residual).max()),
        "A": A,
        "B": B,
        "dominant": list(DOMINANT),
        "comparison": compare_with_linear(A, B, load_model(model_file)),
    }
    if args.json:
        print(json.dumps(jsonable(rep)))
        return 0
    print(f"trim at {point.speed:g} m/s (mu {rep['advance_ratio']:.3f}), residual {rep['trim_residual_max']:.2g}")
    print("  state  " + "  ".join(f"{n} {v:.5g}" for n, v in zip(STATE_NAMES, point.x, strict=True)))
    print("  inputs " + "  ".join(f"{n} {v:.5g}" for n, v in zip(INPUT_NAMES, point.inputs, strict=True)))
    for name, row in rep["comparison"].items():
        diff = "-" if row["rel_diff"] is None else f"{100 * row['rel_diff']:+.1f} %"
        print(f"  {name:11s} nonlinear {row['nonlinear']:10.5g}  linear model {row['linear']:10.5g}  {diff}")
    return 0


def add_parser(sub: argparse._SubParsersAction) -> None:
    """Add ``heli-lmi trim`` and its arguments to the subcommands ``sub``."""
    s = sub.add_parser("trim", help="trim and linearise the nonlinear model; compare with the linear model")
    add_config(s, design=False)
    s.add_argument("--speed", type=float, default=0.0, help="forward speed, m/s (default 0: hover)")
    s.add_argument("--json", action="store_true", help="print one JSON object")
    s.set_defaults(func=cmd_trim)
