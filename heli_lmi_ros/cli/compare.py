"""``heli-lmi compare``: paper, H-inf, tracking and LQI designs side by side on the same scenarios."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from heli_lmi_ros.cli.common import EXIT_FAILED, add_config, jsonable, load_params


def cmd_compare(args: argparse.Namespace) -> int:
    """Run ``heli-lmi compare``: paper, H-inf, tracking and LQI designs on the same scenarios."""
    from heli_lmi_ros.analysis.compare import report, run_scenarios, synthesise_all, table
    from heli_lmi_ros.figures.compare import overlay_figure
    from heli_lmi_ros.pipeline import build_design
    from heli_lmi_ros.settings import validate

    params = load_params(args)
    scenarios = args.scenario or ["paper"]
    for s in scenarios:  # bad scenario files are refused before the minutes of synthesis
        validate({**params, "scenario": s})
        if s != "paper":
            from heli_lmi_ros.scenario_file import load_scenario

            load_scenario(s, len(params["tracked_states"]))
    entries = synthesise_all(params)
    run_scenarios(params, entries, scenarios)
    design = build_design(params)
    sys_ = design.system
    rep = report(entries, design)
    if args.out:
        out = Path(args.out)
        out.mkdir(parents=True, exist_ok=True)
        rep["figures"] = [
            str(overlay_figure(entries, s, sys_.tracked, sys_.input_names, out / f"compare_{k}.png"))
            for k, s in enumerate(scenarios)
        ]
    rep = jsonable(rep)
    print(json.dumps(rep) if args.json else table(rep))
    if rep["status"] != "ok":
        failed = [n for n, e in entries.items() if e.gains.K is None]
        print(f"heli-lmi: compare: no gains from {', '.join(failed)}", file=sys.stderr)
        return EXIT_FAILED
    return 0


def add_parser(sub: argparse._SubParsersAction) -> None:
    """Add ``heli-lmi compare`` and its arguments to the subcommands ``sub``."""
    s = sub.add_parser("compare", help="paper, H-inf, tracking and LQI designs side by side on the same scenarios")
    add_config(s, design=False)
    s.add_argument("--scenario", action="append", help="'paper' or a scenario YAML; repeatable (default: paper)")
    s.add_argument("--json", action="store_true", help="print one JSON object")
    s.add_argument("--out", help="directory for the overlay figure(s) compare_<k>.png")
    s.set_defaults(func=cmd_compare)
