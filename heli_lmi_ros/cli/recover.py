"""``heli-lmi recover``: rebuild a complete bag from a killed recording."""

from __future__ import annotations

import argparse


def cmd_recover(args: argparse.Namespace) -> int:
    """Run ``heli-lmi recover``: copy every complete record of a killed recording into a new bag."""
    from heli_lmi_ros.bag.recording import recover

    rep = recover(args.bag, args.out)
    last = "-" if rep.last_time_ns is None else f"{rep.last_time_ns / 1e9:.3f} s"
    print(
        f"recovered {rep.messages} messages into {args.out} (last time stamp {last}): "
        + ", ".join(f"{t} {n}" for t, n in sorted(rep.counts.items()))
    )
    if rep.complete:
        print(f"  {args.bag} was complete: nothing lost")
    else:
        print(
            f"  lost: the last {rep.bytes_lost} of {rep.bytes_total} bytes of {rep.source} "
            "(an unfinished chunk: the messages after the last time stamp above)"
        )
    return 0


def add_parser(sub: argparse._SubParsersAction) -> None:
    """Add ``heli-lmi recover`` and its arguments to the subcommands ``sub``."""
    s = sub.add_parser("recover", help="rebuild a complete bag from a killed recording")
    s.add_argument("bag")
    s.add_argument("out")
    s.set_defaults(func=cmd_recover)
