"""``heli-lmi synth``: K and L, solved or from a gains file, with their certificates and status."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any

from heli_lmi_ros.cli.common import EXIT_FAILED, add_config, gains_from_file, jsonable, load_params
from heli_lmi_ros.core.metrics import number_text


def synth_report(design: Any, gains: Any, certs: dict[str, Any] | None) -> dict[str, Any]:
    """Build the JSON object of ``heli-lmi synth --json`` (field names are the DESIGN.md contract)."""
    s = design.system
    return jsonable(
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
    corners = c.get("actuator_corners")
    if corners:
        print(
            f"  actuator corners ({len(corners['corners'])}, nominal airframe), all passed: {corners['all_passed']}; "
            "worst corner of each check:"
        )
        for name, chk in corners["worst"].items():
            print(
                f"    {name:34s} {chk['value']:.6g} (limit {chk['limit']:.6g}) "
                f"{'passed' if chk['passed'] else 'FAILED'} at {chk['corner']}"
            )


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
    from heli_lmi_ros.pipeline import build_design, run_synthesis

    params = load_params(args)
    design = build_design(params)
    if args.out:  # refused before the synthesis, not after it
        from heli_lmi_ros.paths import check_new_file

        check_new_file(Path(args.out), "--out", args.force)
    gains, certs = gains_from_file(args.gains_file, params, design) if args.gains_file else run_synthesis(design)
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


def add_parser(sub: argparse._SubParsersAction) -> None:
    """Add ``heli-lmi synth`` and its arguments to the subcommands ``sub``."""
    s = sub.add_parser("synth", help="compute K, L and their certificates")
    add_config(s)
    s.add_argument("--json", action="store_true", help="print one JSON object")
    s.add_argument("--out", metavar="FILE", help="write usable gains and their certificates as a gains file (YAML)")
    s.add_argument("--force", action="store_true", help="replace an existing --out file")
    s.add_argument("--gains-file", metavar="FILE", help="re-certify a gains file's gains here instead of solving")
    s.set_defaults(func=cmd_synth)
