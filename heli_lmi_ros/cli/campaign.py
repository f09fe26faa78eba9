"""``heli-lmi campaign``: the closed loop on models drawn inside the uncertainty set."""

from __future__ import annotations

import argparse
import json
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from heli_lmi_ros.cli.common import EXIT_FAILED, add_config, add_plant, flown_gains, jsonable, load_params
from heli_lmi_ros.errors import ConfigError


def cmd_campaign(args: argparse.Namespace) -> int:
    """Run ``heli-lmi campaign``: the closed loop on models drawn inside the uncertainty set."""
    from heli_lmi_ros.certify.vertices import certify_vertices
    from heli_lmi_ros.figures.campaign import write_campaign_figure
    from heli_lmi_ros.model.uncertainty import from_params
    from heli_lmi_ros.pipeline import build_design
    from heli_lmi_ros.sim.campaign import prepare, run_campaign, summarise, unvaried_keys

    params = load_params(args)
    samples = params["campaign_samples"] if args.samples is None else args.samples
    seed = params["seed"] if args.seed is None else args.seed
    batch = params["campaign_batch"] if args.batch is None else args.batch
    for name, value, low in (("--samples", samples, 1), ("--seed", seed, 0), ("--batch", batch, 1)):
        if value < low:
            raise ConfigError(f"{name} must be an integer >= {low}, got {value}")
    if params["kinematic_compensation"]:  # the batched law flies without it
        raise ConfigError("campaign: 'kinematic_compensation' is not in campaigns; set it false")
    design = build_design(params)
    if args.vertices and design.sampled:  # before the synthesis: say it at once
        raise ConfigError("campaign --vertices: the vertex certificates are those of the ideal loop's designs")
    if from_params(params, design.model).vertex_count == 1:
        raise ConfigError(
            "campaign: the uncertainty set is the nominal model alone (every 'uncertainty_bounds' 0, no further "
            "'uncertainty_model_files'), so every sample would be the same model; set uncertainty_bounds, e.g. "
            "[0.2], or --config config/heli_lmi_robust.yaml"
        )
    gains, certs = flown_gains(args, params, design)
    task = prepare(params, design, gains.K, gains.L, seed, gains.lags, params["plant_model"])
    t0 = time.perf_counter()
    result = run_campaign(task, samples, batch, args.scheduler, nominal=True)
    wall = time.perf_counter() - t0
    nominal = result.pop("nominal")
    s = design.system
    report: dict[str, Any] = {
        "samples": samples,
        "seed": seed,
        "plant": params["plant_model"],
        "vertex_count": task.uset.vertex_count,
        "groups": {g.name: {"keys": list(g.keys), "delta": g.delta} for g in task.uset.groups},
        "actuator_groups": task.uset.actuator.describe(),  # each sample's servo factor and delay ranges
        "model_files": [nom.name for nom in task.uset.nominals],
        "gamma": gains.gamma,
        "gains": args.gains_file or "synthesised",
        "campaign_wall_time_s": wall,
        "summary": summarise(result, design, nominal),
    }
    if task.heli is not None:  # what the physical parameters leave fixed (sim.campaign.PHYSICAL_OF)
        report["not_varied"] = unvaried_keys(task.uset)
    if args.vertices:
        report["vertex_certificates"] = certs.get("vertex_certificates") or certify_vertices(
            s, gains.K, gains.L, design.R, design.omega, task.uset.vertices()
        )  # a robust design's run_synthesis has them already
    if args.out:
        out = Path(args.out)
        out.mkdir(parents=True, exist_ok=True)
        per_sample = {k: v for k, v in result.items() if not k.startswith("envelope")}
        (out / "campaign.json").write_text(json.dumps(jsonable({**report, "per_sample": per_sample})))
        if not args.no_figures:
            report["figure"] = str(write_campaign_figure(result, nominal, task.spec, s, out / "campaign.png"))
    if args.json:
        print(json.dumps(jsonable(report)))
    else:  # from the floats: an unstable vertex's inf norms print as inf
        _print_campaign(report, s.tracked, s.input_names)
    vc = report.get("vertex_certificates")
    return EXIT_FAILED if report["summary"]["unstable"] or (vc is not None and not vc["all_passed"]) else 0


def _print_campaign(rep: dict[str, Any], tracked: Sequence[str], inputs: Sequence[str]) -> None:
    s = rep["summary"]
    print(
        f"campaign: {rep['samples']} models (seed {rep['seed']}, "
        f"{len(rep['groups']) + len(rep['actuator_groups'])} uncertain group(s), "
        f"{rep['vertex_count']} vertices) in {rep['campaign_wall_time_s']:.2f} s: "
        f"{s['unstable']} unstable, {s['saturated']} saturated; gains {rep['gains']}"
    )
    for key, names, label in (("ise", tracked, "int (e/c)^2 dt"), ("peak_error", tracked, "peak |e|/c")):
        for nm in names:
            q = s[key][nm]
            print(
                f"  {label:15s} {nm:4s} median {q['median']:.4g}  p95 {q['p95']:.4g}  max {q['max']:.4g}  "
                f"(nominal {q['nominal']:.4g})"
            )
    for nm in inputs:
        q = s["peak_u"][nm]
        print(f"  peak |u_{nm}|{'':6s} median {q['median']:.4f}  p95 {q['p95']:.4f}  max {q['max']:.4f}")
    if "max_real_eig" in s:
        q = s["max_real_eig"]
        print(f"  max Re(eig) of the closed loop: worst {q['max']:.4g} 1/s (nominal {q['nominal']:.4g})")
    else:
        print(
            f"  nonlinear plant: {s['unstable']} of {s['samples']} runs diverged (stable fraction "
            f"{s['stable_fraction']:.3f}); not varied (no physical parameter): {', '.join(rep['not_varied']) or '-'}"
        )
    vc = rep.get("vertex_certificates")
    if vc:
        w = vc["worst"]
        qs = vc["quadratic_stability"]
        print(
            f"  vertices: worst max Re(eig) {w['max_real_eig']['value']:.4g}, worst ||T_rz||_inf "
            f"{w['hinf_norm']['value']:.5g} (nominal gamma {rep['gamma']:.5g}), worst step-set |u_i| "
            f"{w['step_set_bound']['value']:.4f}; common Lyapunov P: {qs['holds']}"
            + (f" (hull decay rate >= {qs['decay_rate']:.4g} 1/s)" if qs["holds"] else f" ({qs['reason']})")
            + f"; all vertices passed: {vc['all_passed']}"
        )


def add_parser(sub: argparse._SubParsersAction) -> None:
    """Add ``heli-lmi campaign`` and its arguments to the subcommands ``sub``."""
    s = sub.add_parser("campaign", help="Monte-Carlo closed loop on models drawn inside the uncertainty set")
    add_config(s)
    s.add_argument("--samples", type=int, help="number of models (default: campaign_samples)")
    s.add_argument("--seed", type=int, help="campaign seed (default: seed)")
    s.add_argument("--batch", type=int, help="samples per batch (default: campaign_batch)")
    s.add_argument("--scheduler", help="dask.distributed scheduler address; default: in process")
    add_plant(
        s,
        "fly the set's linear models, or the nonlinear helicopter with its physical parameters scaled by the same "
        "draws (doc/nonlinear.md)",
    )
    s.add_argument("--vertices", action="store_true", help="also certify the gains at every vertex of the set")
    s.add_argument(
        "--gains",
        "--gains-file",
        dest="gains_file",
        metavar="FILE",
        help="fly a gains file's gains (heli-lmi synth --out), re-certified here, instead of solving",
    )
    s.add_argument("--json", action="store_true", help="print one JSON object")
    s.add_argument("--out", help="directory for campaign.json (with per-sample figures) and campaign.png")
    s.add_argument("--no-figures", action="store_true", help="do not write campaign.png")
    s.set_defaults(func=cmd_campaign)
