"""What the ``heli-lmi`` commands share: exit statuses, JSON values, parameters, gains files, arguments."""

from __future__ import annotations

import argparse
import math
from typing import Any, NoReturn

import numpy as np

from heli_lmi_ros.errors import SynthesisError

EXIT_FAILED, EXIT_BAD_INPUT = 1, 2


def jsonable(v: Any) -> Any:
    """Return ``v`` with numpy values as Python ones and non-finite floats as JSON can hold them."""
    if isinstance(v, np.ndarray):
        return jsonable(v.tolist())
    if isinstance(v, dict):
        return {k: jsonable(x) for k, x in v.items()}
    if isinstance(v, (list, tuple)):
        return [jsonable(x) for x in v]
    if isinstance(v, float) and not math.isfinite(v):
        return None if math.isnan(v) else ("inf" if v > 0 else "-inf")
    if isinstance(v, (np.floating, np.integer, np.bool_)):
        return jsonable(v.item())
    return v


def load_params(args: argparse.Namespace) -> dict[str, Any]:
    """Return the validated parameters of ``--config`` with the command line's overrides."""
    from heli_lmi_ros.settings import load_config, validate

    params = load_config(args.config)
    overrides = {k: getattr(args, k) for k in ("mode", "tau1", "plant_model") if getattr(args, k, None) is not None}
    return validate({**params, **overrides}, "command line") if overrides else params


def gains_from_file(
    path: str, params: dict[str, Any], design: Any, arbitrary_references: bool = True
) -> tuple[Any, dict[str, Any]]:
    """Load a gains file and re-certify it on the configured model and loop, as synthesis_node does.

    ``synth`` also runs the arbitrary-reference analysis SDP, so that its report (and a file written again
    with ``--out``) carries every certificate ``heli-lmi synth`` gives; ``campaign`` needs none of it.
    """
    from heli_lmi_ros.gains_file import load_gains_file

    return load_gains_file(path, design, params, arbitrary_references=arbitrary_references)


def flown_gains(args: argparse.Namespace, params: dict[str, Any], design: Any) -> tuple[Any, dict[str, Any]]:
    """Return the usable gains a command flies: ``--gains-file``'s, re-certified, or solved (no analysis SDP).

    Raises
    ------
    SynthesisError
        The gains are not usable (the message is their status and reason).
    """
    from heli_lmi_ros.pipeline import run_synthesis

    if args.gains_file:  # saved gains, re-certified on this design: the command costs only simulation
        gains, certs = gains_from_file(args.gains_file, params, design, arbitrary_references=False)
    else:
        gains, certs = run_synthesis(design, arbitrary_references=False)
    if not gains.ok:
        raise SynthesisError(f"{gains.status}: {gains.reason}")
    return gains, certs


def add_config(p: argparse.ArgumentParser, design: bool = True) -> None:
    """Add ``--config`` and, for a command that designs, ``--mode`` and ``--tau1``."""
    p.add_argument("--config", help="parameters YAML (ros__parameters format); default: packaged defaults")
    if design:
        p.add_argument("--mode", choices=("paper", "certified"), help="synthesis mode (default: certified)")
        p.add_argument("--tau1", type=float, help="fix tau1 (1/s); certified mode searches it otherwise")


def add_plant(p: argparse.ArgumentParser, what: str) -> None:
    """Add ``--plant`` (the ``plant_model`` parameter); ``what`` says what the plant is in the help."""
    p.add_argument(
        "--plant", dest="plant_model", choices=("linear", "nonlinear"), help=f"{what} (default: plant_model)"
    )


class Parser(argparse.ArgumentParser):
    """Usage errors in one line (exit 2), like every other bad input."""

    def error(self, message: str) -> NoReturn:
        """Exit with status 2 and ``message`` on one line."""
        self.exit(EXIT_BAD_INPUT, f"{self.prog}: error: {message} (see {self.prog} --help)\n")
