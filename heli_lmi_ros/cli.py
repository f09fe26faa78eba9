"""The ``heli-lmi`` command: synth, simulate, replay, recover, campaign, trim.

Exit status: 0 success; 1 synthesis gave no gains, a certificate or the replay check failed;
2 bad input (the one-line reason names the field or file).
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any, NoReturn

import numpy as np

from heli_lmi_ros.errors import ConfigError, SynthesisError
from heli_lmi_ros.metrics import number_text
from heli_lmi_ros.recording import BagError
from heli_lmi_ros.topics import DEFAULT_NAMESPACE

EXIT_FAILED, EXIT_BAD_INPUT = 1, 2


def _jsonable(v: Any) -> Any:
    if isinstance(v, np.ndarray):
        return _jsonable(v.tolist())
    if isinstance(v, dict):
        return {k: _jsonable(x) for k, x in v.items()}
    if isinstance(v, (list, tuple)):
        return [_jsonable(x) for x in v]
    if isinstance(v, float) and not math.isfinite(v):
        return None if math.isnan(v) else ("inf" if v > 0 else "-inf")
    if isinstance(v, (np.floating, np.integer, np.bool_)):
        return _jsonable(v.item())
    return v


def _params(args: argparse.Namespace) -> dict[str, Any]:
    from heli_lmi_ros.settings import load_config, validate

    params = load_config(args.config)
    overrides = {k: getattr(args, k) for k in ("mode", "tau1", "plant_model") if getattr(args, k, None) is not None}
    return validate({**params, **overrides}, "command line") if overrides else params


def synth_report(design: Any, gains: Any, certs: dict[str, Any] | None) -> dict[str, Any]:
    """Build the JSON object of ``heli-lmi synth --json`` (field names are the DESIGN.md contract)."""
    s = design.system
    return _jsonable(
        {
            "status": gains.status.value,
            "reason": gains.reason,
            "mode": gains.mode,
            "design": gains.design or ("hinf" if gains.mode == "certified" else None),
            "gamma": gains.gamma,
            "tau1": gains.tau1,
            "tau2": gains.tau2,
            "K": gains.K,
            "L": gains.L,
            "X": gains.X,
            "P": gains.P,
            "A_a": s.A_a,
            "B1": s.B1,
            "B2": s.B2,
            "C": s.C,
            "D1": s.D1,
            "D2": s.D2,
            "R": design.R,
            "state_names": s.state_names,
            "input_names": s.input_names,
            "reference_names": s.tracked,
            "reference_omega": design.omega,
            "feedforward_lags": list(gains.lags),
            # 0: A_a, B1, B2 are eq. 3's continuous model; > 0: the sampled design model of the loop that flies
            # (x_{k+1} = A_a x_k + B1 r_k + B2 u_k, state_names with the servo and past-command states)
            "sampling_period_s": s.Ts,
            "invariant_scale": gains.report.get("invariant_scale"),
            "solver": gains.solver,
            "solver_status": gains.solver_status,
            "solve_time_s": gains.solve_time_s,
            "solves": gains.solves,
            "tau1_search": gains.report.get("tau1_search"),
            "tau1_search_cut_by_budget": gains.report.get("tau1_search_cut_by_budget"),
            "phase1_margins": gains.report.get("phase1_margins"),
            "cutting_plane": gains.report.get("cutting_plane"),  # design: robust, the active vertex sets
            "certificates": certs,
        }
    )


def _print_summary(rep: dict[str, Any]) -> None:
    print(
        f"mode {rep['mode']}: {rep['status']}  "
        f"(solver {rep['solver']}, {rep['solves']} SDP(s), {rep['solve_time_s']:.2f} s)"
    )
    if rep["reason"]:
        print(f"  reason: {rep['reason']}")
    c = rep["certificates"]
    if c is None:
        return
    if rep["tau1"] is None:  # the tracking design has no S-procedure multipliers; its gamma is the computed norm
        print(f"  tracking design: gamma = computed ||T_rz||_inf = {rep['gamma']:.6g}")
    else:
        print(f"  gamma = {rep['gamma']:.6g}   tau1 = {rep['tau1']:.4g}   tau2 = {rep['tau2']:.4g}")
        if rep["tau1_search_cut_by_budget"]:
            print("  the tau1 search stopped at its time budget: gamma is the best verified point, maybe not the least")
    print(f"  closed loop Hurwitz: {c['hurwitz']}  (decay rate {c['decay_rate']:.4g} 1/s)")
    claim = c["gamma_is_upper_bound"]
    print(
        f"  ||T_rz||_inf = {c['hinf_norm']:.6g} at {c['hinf_omega']:.4g} rad/s"
        + (f" (sweep {c['hinf_sweep']:.6g})" if "hinf_sweep" in c else " (sampled design model)")
        + ("" if claim is None else f"; gamma is an upper bound: {claim}")
    )
    names = rep["input_names"]
    print(
        "  worst |u_i| over step targets c^T R c <= 1: "
        + ", ".join(f"{n} {v:.4f}" for n, v in zip(names, c["step_set_bound"], strict=False))
        + f"  ({c['step_set_inter_sample']} inter-sample bound)"
    )
    if "ellipsoid_bound" in c:
        print(
            "  |u_i| bound on E(P) x its reference set:   "
            + ", ".join(f"{n} {v:.4f}" for n, v in zip(names, c["ellipsoid_bound"], strict=False))
        )
        print(
            f"  E(P) invariant for its reference set: {c['ellipsoid_invariant']} "
            f"(margin {c['ellipsoid_invariance_margin']:.3g})"
        )
    vc = c.get("vertex_certificates")
    if vc:  # design: robust
        print(f"  {vc['vertex_count']} vertices, all passed: {vc['all_passed']}; worst vertex of each check:")
        cp, qs = rep.get("cutting_plane"), vc["quadratic_stability"]
        if cp:
            print(
                f"    cutting planes (rounds / vertices used of {cp['vertices']}): stage 1 {cp['stage1_rounds']} / "
                f"{len(cp['stage1_vertices'])}, stage 2 {cp['stage2_rounds']} / {len(cp['stage2_vertices'])}, "
                f"common P {qs['rounds']} / {len(qs['active_vertices'])}; every vertex re-checked"
            )
        for name, chk in vc["checks"].items():
            ok, lim = "passed" if chk["passed"] else "FAILED", chk["limit"]  # JSON-ready: inf is a string
            lim = f"{lim:.6g}" if isinstance(lim, (int, float)) else lim
            print(f"    {name:34s} {chk['value']:.6g} (limit {lim}) {ok} at {chk['vertex']}")
        tc = vc["tracking_cost"]
        print(f"    tracking cost nominal {tc['nominal']:.4g} s, worst vertex {tc['worst_vertex']:.4g} s")
    ar = c.get("arbitrary_reference")
    if ar and not ar.get("bound"):
        print(f"  arbitrary r(t) in E(R): no bound ({ar['reason']})")
    elif ar:
        print(
            f"  arbitrary r(t) in E(R): |u_i| <= {max(ar['bound']):.4f}; saturation-free for r(t) in "
            f"{ar['reference_scale']:.4f} x E(R)"
        )
    print("  checks: " + ", ".join(f"{k} {'passed' if v['passed'] else 'FAILED'}" for k, v in c["checks"].items()))
    if "flying_loop" in c:
        _print_flying(c["flying_loop"], c.get("flying_checks", {}), names, rep["reference_names"])


def _print_flying(f: dict[str, Any], checks: dict[str, Any], names: list[str], refs: list[str]) -> None:
    """Print the loop-that-flies block of the text summary: stability, authority, tracking and margins."""
    print(
        f"  loop that flies: {f['control_rate_hz']:g} Hz, {f['delay_s'] * 1e3:.4g} ms delay; "
        f"spectral radius {f['spectral_radius']:.5f} (stable: {f['stable']})"
    )
    if not f["stable"]:
        return
    print(
        "    worst step-set |u_i| (command; servo output between samples): "
        + ", ".join(
            f"{n} {a:.4f}; {b:.4f}" for n, a, b in zip(names, f["step_set_command"], f["step_set_servo"], strict=True)
        )
    )
    print(
        "    step-set tracking, ellipsoid average int e^2 / c^2 and worst peak |e|/c: "
        + ", ".join(
            f"{n} {a:.4g}, {b:.3f}" for n, a, b in zip(refs, f["tracking_ise"], f["tracking_peak_error"], strict=True)
        )
    )
    mg = f["margins"]
    print(f"    margins at the {mg['break_point']}, loop at a time (other loops closed):")
    t = number_text
    for n, v in mg["loop_at_a_time"].items():
        print(
            f"      {n:4s} GM {t(v['gain_margin_up_db'], '+.2f')} / {t(v['gain_margin_down_db'], '+.2f')} dB, "
            f"PM {t(v['phase_margin_deg'], '.1f')} deg at {t(v['crossover_rad_s'], '.3g')} rad/s"
        )
    d = mg["disk"]
    print(
        f"      multiloop disk margin: +-{t(d['gain_margin_db'], '.2f')} dB, {t(d['phase_margin_deg'], '.1f')} "
        f"deg (alpha {t(d['alpha'], '.4f')} at {t(d['omega_rad_s'], '.3g')} rad/s); extra common delay "
        f"{'>= ' if mg['extra_delay_is_lower_bound'] else ''}{t(mg['extra_delay_s'] * 1e3, '.1f')} ms"
    )
    failed = [k for k, v in checks.items() if not v["passed"]]
    print("    flying-loop checks: " + ("all passed" if not failed else "FAILED " + ", ".join(failed)))


def cmd_synth(args: argparse.Namespace) -> int:
    """Run ``heli-lmi synth``: the gains (solved, or ``--gains-file``), certificates and status; exit 1 unless usable.

    ``--out FILE`` then writes usable gains as a gains file (:mod:`heli_lmi_ros.gains_file`).
    """
    from heli_lmi_ros.design import build_design, run_synthesis

    params = _params(args)
    design = build_design(params)
    if args.out:  # refused before the synthesis, not after it
        from heli_lmi_ros.paths import check_new_file

        check_new_file(Path(args.out), "--out", args.force)
    gains, certs = _gains_from_file(args.gains_file, params, design) if args.gains_file else run_synthesis(design)
    rep = synth_report(design, gains, certs)
    if args.json:
        print(json.dumps(rep))
    else:
        _print_summary(rep)
    if not gains.ok:
        not_written = f"; --out {args.out} not written" if args.out else ""
        what = "gains" if args.gains_file else "synthesis"
        print(f"heli-lmi: {what} {gains.status}: {gains.reason}{not_written}", file=sys.stderr)
        return EXIT_FAILED
    if args.out:
        from heli_lmi_ros.gains_file import write_gains_file

        write_gains_file(args.out, design, gains, certs, params, force=args.force, what="--out")
        if not args.json:  # --json prints one object and nothing else
            print(f"  gains file: {args.out}")
    return 0


def _gains_from_file(
    path: str, params: dict[str, Any], design: Any, arbitrary_references: bool = True
) -> tuple[Any, dict[str, Any]]:
    """Load a gains file and re-certify it on the configured model and loop, as synthesis_node does.

    ``synth`` also runs the arbitrary-reference analysis SDP, so that its report (and a file written again
    with ``--out``) carries every certificate ``heli-lmi synth`` gives; ``campaign`` needs none of it.
    """
    from heli_lmi_ros.gains_file import load_gains_file

    return load_gains_file(path, design, params, arbitrary_references=arbitrary_references)


def cmd_simulate(args: argparse.Namespace) -> int:
    """Run ``heli-lmi simulate``: synthesis, the embedded closed loop, bag, figures and summary."""
    from heli_lmi_ros.design import build_design, run_synthesis
    from heli_lmi_ros.embedded import run_closed_loop
    from heli_lmi_ros.figures import write_figures
    from heli_lmi_ros.paths import staged_output

    params = _params(args)
    out = Path(args.out)
    # Everything is written into a staging directory that becomes --out only when the run completed.
    with staged_output(out, "--out", args.force) as stage:
        design = build_design(params)
        gains, certs = run_synthesis(design)
        if not gains.ok:
            raise SynthesisError(gains.reason)
        t0 = time.perf_counter()
        res = run_closed_loop(params, None if args.no_record else stage / "run", design, (gains, certs))
        wall = time.perf_counter() - t0
        figures = [] if args.no_figures else write_figures(res, design.system.tracked, design.system.input_names, stage)
        figures = [out / p.name for p in figures]
        summary = _jsonable(
            {
                **res.summary,
                "mode": gains.mode,
                "gamma": gains.gamma,
                "plant_model": params["plant_model"],
                "certificates": certs,
                "loop_wall_time_s": wall,
                "real_time_factor": res.summary["duration_s"] / wall,
                "bag": None if args.no_record else str(out / "run"),
                "figures": [str(p) for p in figures],
            }
        )
        (stage / "summary.json").write_text(json.dumps(summary, indent=2))
    print(
        f"{gains.mode} gains: gamma = {gains.gamma:.6g}; closed loop on the {params['plant_model']} plant "
        f"{res.summary['duration_s']:.1f} s simulated "
        f"in {wall:.2f} s ({summary['real_time_factor']:.0f}x real time)"
    )
    for name, m in res.summary["tracking"].items():
        print(
            f"  {name:4s} overshoot {m['overshoot_pct']:6.3f} %   settling {m['settling_time_s']:6.2f} s   "
            f"final error {m['final_error']:+.2e}   int e^2/c^2 {m['ise_norm_s']:.2e} s   "
            f"peak |e|/c {m['peak_error_norm']:.3f}   lag {m['lag_s']:.3f} s"
        )
    for name in design.system.input_names:
        print(
            f"  u_{name:4s} peak |u| {res.summary['peak_abs_command'][name]:.4f}   "
            f"saturated {100 * res.summary['saturated_fraction'][name]:.1f} % of the time"
        )
    print(
        f"  outputs in {out}: "
        + ", ".join(["run/ (rosbag2 MCAP)"] * (not args.no_record) + [p.name for p in figures] + ["summary.json"])
    )
    return 0


def cmd_compare(args: argparse.Namespace) -> int:
    """Run ``heli-lmi compare``: paper, H-inf, tracking and LQI designs on the same scenarios."""
    from heli_lmi_ros.compare import overlay_figure, report, run_scenarios, synthesise_all, table
    from heli_lmi_ros.design import build_design
    from heli_lmi_ros.settings import validate

    params = _params(args)
    scenarios = args.scenario or ["paper"]
    for s in scenarios:  # bad scenario files are refused before the minutes of synthesis
        validate({**params, "scenario": s})
        if s != "paper":
            from heli_lmi_ros.reference import load_scenario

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
    rep = _jsonable(rep)
    print(json.dumps(rep) if args.json else table(rep))
    if rep["status"] != "ok":
        failed = [n for n, e in entries.items() if e.gains.K is None]
        print(f"heli-lmi: compare: no gains from {', '.join(failed)}", file=sys.stderr)
        return EXIT_FAILED
    return 0


def cmd_replay(args: argparse.Namespace) -> int:
    """Run ``heli-lmi replay``: recompute every recorded command; exit 1 unless all compared and within tolerance."""
    from heli_lmi_ros.actuators import from_params as actuator_from_params
    from heli_lmi_ros.model import load_model
    from heli_lmi_ros.nonlinear_plant import operating_point
    from heli_lmi_ros.replay import replay

    tol = args.tolerance
    if not (math.isfinite(tol) and tol >= 0.0):
        raise ConfigError(f"--tolerance must be a finite number >= 0, got {tol!r}")
    p = _params(args)
    model = load_model(p["model_file"] or None)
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


def cmd_recover(args: argparse.Namespace) -> int:
    """Run ``heli-lmi recover``: copy every complete record of a killed recording into a new bag."""
    from heli_lmi_ros.recording import recover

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


def cmd_campaign(args: argparse.Namespace) -> int:
    """Run ``heli-lmi campaign``: the closed loop on models drawn inside the uncertainty set."""
    from heli_lmi_ros.campaign import evaluate, prepare, run_campaign, summarise
    from heli_lmi_ros.design import build_design, run_synthesis
    from heli_lmi_ros.figures_campaign import write_campaign_figure
    from heli_lmi_ros.robust_certify import certify_vertices
    from heli_lmi_ros.uncertainty import from_params

    params = _params(args)
    samples = params["campaign_samples"] if args.samples is None else args.samples
    seed = params["seed"] if args.seed is None else args.seed
    batch = params["campaign_batch"] if args.batch is None else args.batch
    for name, value, low in (("--samples", samples, 1), ("--seed", seed, 0), ("--batch", batch, 1)):
        if value < low:
            raise ConfigError(f"{name} must be an integer >= {low}, got {value}")
    design = build_design(params)
    if args.vertices and design.sampled:  # before the synthesis: say it at once
        raise ConfigError("campaign --vertices: the vertex certificates are those of the ideal loop's designs")
    if from_params(params, design.model).vertex_count == 1:
        raise ConfigError(
            "campaign: the uncertainty set is the nominal model alone (every 'uncertainty_bounds' 0, no further "
            "'uncertainty_model_files'), so every sample would be the same model; set uncertainty_bounds, e.g. "
            "[0.2], or --config config/heli_lmi_robust.yaml"
        )
    if args.gains_file:  # saved gains, re-certified on this design: the campaign costs only simulation
        gains, certs = _gains_from_file(args.gains_file, params, design, arbitrary_references=False)
    else:
        gains, certs = run_synthesis(design, arbitrary_references=False)
    if not gains.ok:
        raise SynthesisError(f"{gains.status}: {gains.reason}")
    task = prepare(params, design, gains.K, gains.L, seed, gains.lags)
    t0 = time.perf_counter()
    result = run_campaign(task, samples, batch, args.scheduler)
    wall = time.perf_counter() - t0
    m = design.model
    nominal = evaluate(task, m.A[None], m.B[None])
    s = design.system
    report: dict[str, Any] = {
        "samples": samples,
        "seed": seed,
        "vertex_count": task.uset.vertex_count,
        "groups": {g.name: {"keys": list(g.keys), "delta": g.delta} for g in task.uset.groups},
        "model_files": [nom.name for nom in task.uset.nominals],
        "gamma": gains.gamma,
        "gains": args.gains_file or "synthesised",
        "campaign_wall_time_s": wall,
        "summary": summarise(result, design, nominal),
    }
    if args.vertices:
        report["vertex_certificates"] = certs.get("vertex_certificates") or certify_vertices(
            s, gains.K, gains.L, design.R, design.omega, task.uset.vertices()
        )  # a robust design's run_synthesis has them already
    if args.out:
        out = Path(args.out)
        out.mkdir(parents=True, exist_ok=True)
        per_sample = {k: v for k, v in result.items() if not k.startswith("envelope")}
        (out / "campaign.json").write_text(json.dumps(_jsonable({**report, "per_sample": per_sample})))
        if not args.no_figures:
            report["figure"] = str(write_campaign_figure(result, nominal, task.spec, s, out / "campaign.png"))
    if args.json:
        print(json.dumps(_jsonable(report)))
    else:  # from the floats: an unstable vertex's inf norms print as inf
        _print_campaign(report, s.tracked, s.input_names)
    vc = report.get("vertex_certificates")
    return EXIT_FAILED if report["summary"]["unstable"] or (vc is not None and not vc["all_passed"]) else 0


def _print_campaign(rep: dict[str, Any], tracked: Sequence[str], inputs: Sequence[str]) -> None:
    s = rep["summary"]
    print(
        f"campaign: {rep['samples']} models (seed {rep['seed']}, {len(rep['groups'])} uncertain group(s), "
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
    q = s["max_real_eig"]
    print(f"  max Re(eig) of the closed loop: worst {q['max']:.4g} 1/s (nominal {q['nominal']:.4g})")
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


def cmd_trim(args: argparse.Namespace) -> int:
    """Run ``heli-lmi trim``: trim the nonlinear model, linearise it, compare with the model file's linear model."""
    from heli_lmi_ros.model import INPUT_NAMES, STATE_NAMES, load_model
    from heli_lmi_ros.trim import DOMINANT, compare_with_linear, linearise, load_nonlinear, trim

    model_file = _params(args)["model_file"] or None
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
        print(json.dumps(_jsonable(rep)))
        return 0
    print(f"trim at {point.speed:g} m/s (mu {rep['advance_ratio']:.3f}), residual {rep['trim_residual_max']:.2g}")
    print("  state  " + "  ".join(f"{n} {v:.5g}" for n, v in zip(STATE_NAMES, point.x, strict=True)))
    print("  inputs " + "  ".join(f"{n} {v:.5g}" for n, v in zip(INPUT_NAMES, point.inputs, strict=True)))
    for name, row in rep["comparison"].items():
        diff = "-" if row["rel_diff"] is None else f"{100 * row['rel_diff']:+.1f} %"
        print(f"  {name:11s} nonlinear {row['nonlinear']:10.5g}  linear model {row['linear']:10.5g}  {diff}")
    return 0


def cmd_identify(args: argparse.Namespace) -> int:
    """Run ``heli-lmi identify``: estimate the model file's derivatives from a bag's odom and cmd."""
    from heli_lmi_ros.identify import format_report, identify, report, write_model
    from heli_lmi_ros.model import load_model

    out = Path(args.out)
    if out.exists() and not args.force:
        raise ConfigError(f"{out}: already exists; use --force to replace it")
    servos = None
    if args.config:  # the vehicle's servo dynamics (the delay is fitted or --delay, whatever the file says)
        from heli_lmi_ros.actuators import from_params
        from heli_lmi_ros.settings import load_config

        servos = from_params(load_config(args.config), 4, with_computation=False)
    result = identify(args.bag, load_model(args.prior), args.namespace, args.delay, servos=servos)
    write_model(result, args.bag, out, args.prior)
    rep = report(result, out)
    if args.figure:
        from heli_lmi_ros.figures_identify import write_identify_figure

        rep["figure"] = str(write_identify_figure(result, args.figure))
    print(json.dumps(_jsonable(rep)) if args.json else format_report(rep))
    return 0


class _Parser(argparse.ArgumentParser):
    """Usage errors in one line (exit 2), like every other bad input."""

    def error(self, message: str) -> NoReturn:
        self.exit(EXIT_BAD_INPUT, f"{self.prog}: error: {message} (see {self.prog} --help)\n")


def build_parser() -> argparse.ArgumentParser:
    """Build the argument parser of every subcommand (usage errors in one line, exit 2)."""
    parser = _Parser(prog="heli-lmi", description="LMI H-infinity tracking control of a small helicopter")
    sub = parser.add_subparsers(dest="command", required=True)

    def add_config(p: argparse.ArgumentParser, design: bool = True) -> None:
        p.add_argument("--config", help="parameters YAML (ros__parameters format); default: packaged defaults")
        if design:
            p.add_argument("--mode", choices=("paper", "certified"), help="synthesis mode (default: certified)")
            p.add_argument("--tau1", type=float, help="fix tau1 (1/s); certified mode searches it otherwise")

    def add_plant(p: argparse.ArgumentParser, what: str) -> None:
        p.add_argument(
            "--plant", dest="plant_model", choices=("linear", "nonlinear"), help=f"{what} (default: plant_model)"
        )

    s = sub.add_parser("synth", help="compute K, L and their certificates")
    add_config(s)
    s.add_argument("--json", action="store_true", help="print one JSON object")
    s.add_argument("--out", metavar="FILE", help="write usable gains and their certificates as a gains file (YAML)")
    s.add_argument("--force", action="store_true", help="replace an existing --out file")
    s.add_argument("--gains-file", metavar="FILE", help="re-certify a gains file's gains here instead of solving")
    s.set_defaults(func=cmd_synth)

    s = sub.add_parser("simulate", help="embedded closed loop of the paper's scenario, recorded to MCAP")
    add_config(s)
    s.add_argument("--out", default="heli_lmi_run", help="output directory (default: heli_lmi_run)")
    s.add_argument("--no-record", action="store_true", help="do not write the bag")
    s.add_argument("--no-figures", action="store_true", help="do not write the PNG figures")
    s.add_argument("--force", action="store_true", help="replace a non-empty --out directory (at the end of the run)")
    add_plant(s, "the simulated airframe")
    s.set_defaults(func=cmd_simulate)

    s = sub.add_parser("compare", help="paper, H-inf, tracking and LQI designs side by side on the same scenarios")
    add_config(s, design=False)
    s.add_argument("--scenario", action="append", help="'paper' or a scenario YAML; repeatable (default: paper)")
    s.add_argument("--json", action="store_true", help="print one JSON object")
    s.add_argument("--out", help="directory for the overlay figure(s) compare_<k>.png")
    s.set_defaults(func=cmd_compare)

    s = sub.add_parser("replay", help="re-run the controller core over a bag and compare commands")
    add_config(s, design=False)
    s.add_argument("bag")
    s.add_argument("--tolerance", type=float, default=1e-6, help="largest allowed difference (default 1e-6)")
    s.add_argument("--namespace", default=DEFAULT_NAMESPACE, help=f"vehicle namespace (default {DEFAULT_NAMESPACE})")
    add_plant(s, "the airframe the bag was flown on (nonlinear: the odometry is measured from its hover trim)")
    s.set_defaults(func=cmd_replay)

    s = sub.add_parser("campaign", help="Monte-Carlo closed loop on models drawn inside the uncertainty set")
    add_config(s)
    s.add_argument("--samples", type=int, help="number of models (default: campaign_samples)")
    s.add_argument("--seed", type=int, help="campaign seed (default: seed)")
    s.add_argument("--batch", type=int, help="samples per batch (default: campaign_batch)")
    s.add_argument("--scheduler", help="dask.distributed scheduler address; default: in process")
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

    s = sub.add_parser("trim", help="trim and linearise the nonlinear model; compare with the linear model")
    add_config(s, design=False)
    s.add_argument("--speed", type=float, default=0.0, help="forward speed, m/s (default 0: hover)")
    s.add_argument("--json", action="store_true", help="print one JSON object")
    s.set_defaults(func=cmd_trim)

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

    s = sub.add_parser("recover", help="rebuild a complete bag from a killed recording")
    s.add_argument("bag")
    s.add_argument("out")
    s.set_defaults(func=cmd_recover)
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


if __name__ == "__main__":
    sys.exit(main())
