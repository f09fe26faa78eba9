"""Side-by-side comparison of designs on the same scenarios (``heli-lmi compare``).

Designs: ``paper`` (eq. 23-24, the best feasible tau1 of a small scan), ``hinf`` (today's
certified L2-gain SDP), ``tracking`` (the tracking design) and ``lqi`` (Riccati baseline with its
integral weight tuned to the tracking design's exact step-set worst case).  Every design runs
through the same embedded loop and the same independent certificates.
"""

from __future__ import annotations

import math
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, replace
from typing import Any

import numpy as np

from heli_lmi_ros.certify.continuous import certify
from heli_lmi_ros.certify.sampled import spectral_radius
from heli_lmi_ros.core.metrics import number_text
from heli_lmi_ros.design.lqi import flying_lqi, tuned_lqi
from heli_lmi_ros.design.result import Status, SynthesisResult
from heli_lmi_ros.pipeline import Design, build_design, certify_gains, run_synthesis
from heli_lmi_ros.settings import validate
from heli_lmi_ros.sim.embedded import RunResult, run_closed_loop

#: Seeded model scatter of the robustness check: every A and B entry times an independent U[1 - s, 1 + s].
SCATTER_SAMPLES, SCATTER_SPREAD, SCATTER_SEED = 500, 0.2, 0

#: tau1 values (1/s) scanned for the paper design; the paper's own 14 is infeasible (README).
PAPER_TAU1_SCAN: tuple[float, ...] = (0.3, 1.0, 3.0)
DESIGNS: tuple[str, ...] = ("paper", "hinf", "tracking", "lqi")


@dataclass
class Entry:
    """One design: gains, certificates, wall time, and its runs per scenario."""

    name: str
    gains: SynthesisResult
    certificates: dict[str, Any] | None
    synthesis_time_s: float
    note: str = ""
    runs: dict[str, RunResult] | None = None


def scatter_max_real_eig(
    design: Design,
    K: np.ndarray,
    samples: int = SCATTER_SAMPLES,
    spread: float = SCATTER_SPREAD,
    seed: int = SCATTER_SEED,
) -> np.ndarray:
    """Largest real part of the closed-loop poles for each scattered model, shape (samples,).

    ``A' = A * F_A``, ``B' = B * F_B`` (elementwise) with independent factors uniform in
    ``[1 - spread, 1 + spread]``.  With ideal actuators, the poles of ``A_a' + B2' K`` (eq. 3 rebuilt around
    each model); otherwise those of the loop that flies around each, as ``ln(rho) / Ts`` (its spectral
    radius rho as a continuous-time rate).
    """
    rng = np.random.default_rng(seed)
    model, sys, spec = design.model, design.system, design.loop
    n, p = model.A.shape[0], sys.p
    C_t = sys.C_t[:, :n]
    flying = not spec.actuator.is_ideal
    spec = replace(spec, replica=K.shape[1] > n + p)  # a design of the ideal loop holds no actuator states
    out = np.empty(samples)
    for k in range(samples):
        A = model.A * rng.uniform(1 - spread, 1 + spread, model.A.shape)
        B = model.B * rng.uniform(1 - spread, 1 + spread, model.B.shape)
        if flying:
            rho = spectral_radius(replace(spec, model=replace(model, A=A, B=B)).feedback(K, C_t).closed)
            out[k] = math.log(rho) / spec.Ts if rho > 0.0 else -math.inf
            continue
        A_a = np.block([[A, np.zeros((n, p))], [-C_t, np.zeros((p, p))]])  # eq. 3
        B2 = np.vstack([B, np.zeros((p, sys.m))])
        out[k] = np.linalg.eigvals(A_a + B2 @ K).real.max()
    return out


def _timed(design: Design) -> tuple[SynthesisResult, dict[str, Any] | None, float]:
    t0 = time.perf_counter()
    gains, certs = run_synthesis(design, arbitrary_references=False)
    return gains, certs, time.perf_counter() - t0


def synthesise_all(params: Mapping[str, Any]) -> dict[str, Entry]:
    """Run the four designs on the parameters' model, weights and reference set."""
    base = {k: v for k, v in params.items() if k not in ("mode", "tau1", "design")}
    out: dict[str, Entry] = {}
    # paper: the best (smallest gamma) of the feasible scanned tau1, without the slow fallback solver
    t0 = time.perf_counter()
    best: tuple[SynthesisResult, dict[str, Any] | None] | None = None
    last: tuple[SynthesisResult, dict[str, Any] | None] | None = None
    for tau1 in PAPER_TAU1_SCAN:
        d = build_design(validate({**base, "mode": "paper", "tau1": tau1}))
        d = replace(d, config=replace(d.config, fallback_solvers=()))
        last = run_synthesis(d, arbitrary_references=False)
        if last[0].ok and (best is None or last[0].gamma < best[0].gamma):
            best = last
    paper = best or last
    out["paper"] = Entry(
        "paper", paper[0], paper[1], time.perf_counter() - t0, f"best of tau1 in {list(PAPER_TAU1_SCAN)}"
    )
    for name in ("hinf", "tracking"):
        g, c, t = _timed(build_design(validate({**base, "mode": "certified", "design": name})))
        out[name] = Entry(name, g, c, t)
    tr = out["tracking"]
    if tr.gains.ok:
        d = build_design(validate({**base, "mode": "certified", "design": "tracking"}))
        t0 = time.perf_counter()
        if d.sampled:  # on the loop that flies: the same margins and authority as the tracking design
            g = flying_lqi(d)
            g, c = certify_gains(d, g, arbitrary_references=False) if g.K is not None else (g, None)
            note = f"integral weight {g.report['integral_weight']:.4g}, the largest meeting the margins and authority"
        else:
            lqi = tuned_lqi(d.system, d.R, d.omega, float(max(tr.certificates["step_set_bound"])))
            c = certify(d.system, lqi.K, lqi.L, d.R, d.omega, None, None, None, False)
            g = SynthesisResult(
                status=Status.OPTIMAL,
                reason="",
                mode="lqi",
                K=lqi.K,
                L=lqi.L,
                solver="scipy ARE",
                report={"integral_weight": lqi.weight},
            )
            note = f"integral weight {lqi.weight:.4g}"
        out["lqi"] = Entry("lqi", g, c, time.perf_counter() - t0, note)
    else:
        failed = SynthesisResult(status=Status.NOT_RUN, reason="the tracking design failed", mode="lqi")
        out["lqi"] = Entry("lqi", failed, None, 0.0)
    return out


def run_scenarios(params: Mapping[str, Any], entries: dict[str, Entry], scenarios: Sequence[str]) -> None:
    """Simulate every design that has gains on every scenario ('paper' or a YAML path)."""
    design = build_design(params)
    for e in entries.values():
        if not e.gains.ok:
            continue
        e.runs = {}
        for s in scenarios:
            p = validate({**params, "scenario": s})
            e.runs[s] = run_closed_loop(p, None, design, (e.gains, e.certificates or {}))


def report(entries: dict[str, Entry], design: Design) -> dict[str, Any]:
    """Build the JSON object of ``heli-lmi compare --json``."""
    designs = {}
    for name, e in entries.items():
        c = e.certificates or {}
        scatter = scatter_max_real_eig(design, e.gains.K) if e.gains.ok else None
        item: dict[str, Any] = {
            "status": e.gains.status,
            "reason": e.gains.reason,
            "note": e.note,
            "synthesis_time_s": e.synthesis_time_s,
            "gamma": e.gains.gamma,
            "tau1": e.gains.tau1,
            "hinf_norm": c.get("hinf_norm"),
            "decay_rate": c.get("decay_rate"),
            "step_set_bound": dict(zip(design.system.input_names, c["step_set_bound"], strict=True)) if c else None,
            "scatter_stable_fraction": None if scatter is None else float(np.mean(scatter < 0.0)),
            "scatter_max_real_eig": None if scatter is None else float(scatter.max()),
            "flying_loop": flying_summary(c.get("flying_loop"), c.get("flying_checks")),
            "scenarios": {},
        }
        for s, res in (e.runs or {}).items():
            item["scenarios"][s] = {
                "tracking": res.summary["tracking"],
                "peak_abs_command": res.summary["peak_abs_command"],
                "clipped_samples": res.summary["clipped_samples"],
            }
        designs[name] = item
    # a design whose gains fail certification is a finding of the comparison; one that gave no gains is a failure
    produced = all(e.gains.K is not None for e in entries.values())
    return {"status": "ok" if produced else "failed", "designs": designs}


def flying_summary(f: dict[str, Any] | None, checks: dict[str, Any] | None) -> dict[str, Any] | None:
    """Stability, worst margins and step-set figures of the loop that flies, for the comparison."""
    if f is None:
        return None
    out: dict[str, Any] = {"spectral_radius": f["spectral_radius"], "stable": f["stable"]}
    if f["stable"]:
        mg = f["margins"]
        lat = list(mg["loop_at_a_time"].values())
        out.update(
            gain_margin_up_db=min(float(v["gain_margin_up_db"]) for v in lat),
            gain_margin_down_db=max(float(v["gain_margin_down_db"]) for v in lat),
            phase_margin_deg=min(float(v["phase_margin_deg"]) for v in lat),
            disk_gain_margin_db=float(mg["disk"]["gain_margin_db"]),
            extra_delay_s=mg["extra_delay_s"],
            step_set_bound=max(f["step_set_bound"]),
        )
    out["failed_checks"] = [k for k, v in (checks or {}).items() if not v["passed"]]
    return out


def table(rep: dict[str, Any]) -> str:
    """Plain-text table of :func:`report` (one block per scenario)."""
    lines = []
    for name, d in rep["designs"].items():
        gam = "n/a" if d["gamma"] is None else f"{d['gamma']:.4g}"
        hin = "n/a" if d["hinf_norm"] is None else f"{d['hinf_norm']:.4g}"
        dec = "n/a" if d["decay_rate"] is None else f"{d['decay_rate']:.3g}"
        worst = "n/a" if d["step_set_bound"] is None else " ".join(f"{v:.3f}" for v in d["step_set_bound"].values())
        lines.append(
            f"{name:8s} {d['status']:9s} synth {d['synthesis_time_s']:6.2f} s  gamma {gam}  ||T_rz||inf {hin}  "
            f"decay {dec} 1/s  step-set worst |u| {worst}" + (f"  ({d['note']})" if d["note"] else "")
        )
        if d["scatter_stable_fraction"] is not None:
            lines.append(
                f"         stable on {100 * d['scatter_stable_fraction']:.1f} % of {SCATTER_SAMPLES} models with A, B "
                f"entries scaled in [{1 - SCATTER_SPREAD:g}, {1 + SCATTER_SPREAD:g}] "
                f"(largest real pole {d['scatter_max_real_eig']:.3g} 1/s)"
            )
        f = d["flying_loop"]
        if f is not None and f["stable"]:
            lines.append(
                f"         loop that flies: rho {f['spectral_radius']:.4f}, GM {f['gain_margin_up_db']:+.1f} / "
                f"{f['gain_margin_down_db']:+.1f} dB, PM {f['phase_margin_deg']:.1f} deg, disk "
                f"+-{f['disk_gain_margin_db']:.2f} dB, extra delay {1e3 * f['extra_delay_s']:.0f} ms, "
                f"step-set |u| {f['step_set_bound']:.3f}; failed: {', '.join(f['failed_checks']) or 'none'}"
            )
        elif f is not None:
            lines.append(f"         loop that flies: UNSTABLE (spectral radius {f['spectral_radius']:.4f})")
        if d["reason"]:
            lines.append(f"         reason: {d['reason']}")
    scenarios = next((list(d["scenarios"]) for d in rep["designs"].values() if d["scenarios"]), [])
    for s in scenarios:
        lines.append(f"\nscenario {s}")
        lines.append(
            f"  {'design':8s} {'chan':4s} {'int e^2/c^2 s':>13s} {'peak|e|/c':>9s} {'lag s':>6s} "
            f"{'settle s':>8s} {'overshoot %':>11s}"
        )
        for name, d in rep["designs"].items():
            if s not in d["scenarios"]:
                continue
            sc = d["scenarios"][s]
            for ch, m in sc["tracking"].items():
                lines.append(
                    f"  {name:8s} {ch:4s} {number_text(m['ise_norm_s'], '13.3e')} "
                    f"{number_text(m['peak_error_norm'], '9.4f')} {number_text(m['lag_s'], '6.3f')} "
                    f"{number_text(m['settling_time_s'], '8.2f')} {number_text(m['overshoot_pct'], '11.3f')}"
                )
            lines.append(
                f"  {name:8s} peak |u| "
                + " ".join(f"{k} {v:.3f}" for k, v in sc["peak_abs_command"].items())
                + f"   clipped samples {sc['clipped_samples']}"
            )
    return "\n".join(lines)
