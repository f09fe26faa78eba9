"""The ``heli-lmi`` command: synth, simulate, compare, replay, recover, campaign, trim, identify.

Exit status: 0 success; 1 synthesis gave no gains, a certificate or the replay check failed;
2 bad input (the one-line reason names the field or file).

One module a command (``add_parser`` and its ``cmd_<name>``); :mod:`heli_lmi_ros.cli.common` holds what they share.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence

from heli_lmi_ros.bag.recording import BagError
from heli_lmi_ros.cli import campaign, compare, identify, recover, replay, simulate, synth, trim
from heli_lmi_ros.cli.common import EXIT_BAD_INPUT, EXIT_FAILED, Parser
from heli_lmi_ros.errors import ConfigError, SynthesisError

__all__ = ["EXIT_BAD_INPUT", "EXIT_FAILED", "build_parser", "main"]


def build_parser() -> argparse.ArgumentParser:
    """Build the argument parser of every subcommand (usage errors in one line, exit 2)."""
    parser = Parser(prog="heli-lmi", description="LMI H-infinity tracking control of a small helicopter")
    sub = parser.add_subparsers(dest="command", required=True)
    for command in (synth, simulate, compare, replay, campaign, trim, identify, recover):
        command.add_parser(sub)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Run ``heli-lmi``; return the exit status (0 ok, 1 failed, 2 bad input)."""
    try:
        args = build_parser().parse_args(argv)
    except SystemExit as exc:  # --help (0) or a usage error (2, one line): a status, as every other outcome
        return int(exc.code or 0)
    try:
        return args.func(args)
    except (ConfigError, BagError, FileNotFoundError) as exc:
        print(f"heli-lmi: error: {exc}", file=sys.stderr)
        return EXIT_BAD_INPUT
    except SynthesisError as exc:
        print(f"heli-lmi: synthesis failed: {exc}", file=sys.stderr)
        return EXIT_FAILED
