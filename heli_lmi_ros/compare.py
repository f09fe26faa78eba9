"""Side-by-side comparison of designs on the same scenarios (``heli-lmi compare``).

Designs: ``paper`` (eq. 23-24, the best feasible tau1 of a small scan), ``hinf`` (today's
certified L2-gain SDP), ``tracking`` (the tracking design) and ``lqi`` (Riccati baseline with its
integral weight tuned to the tracking design's exact step-set worst case).  Every design runs
through the same embedded loop and the same independent certificates.
"""

from __future__ import annotations

import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np

from heli_lmi_ros.certify import certify
from heli_lmi_ros.design import Design, build_design, run_synthesis
from heli_lmi_ros.embedded import RunResult, run_closed_loop
from heli_lmi_ros.lqi import tuned_lqi
from heli_lmi_ros.model import HeliModel
from heli_lmi_ros.settings import validate
from heli_lmi_ros.synthesis import Gains
from heli_lmi_ros.tracking import TrackingSystem

#: Seeded model scatter of the robustness check: every A and B entry times an independent U[1 - s, 1 + s].
SCATTER_SAMPLES, SCATTER_SPREAD, SCATTER_SEED = 500, 0.2, 0

#: tau1 values (1/s) scanned for the paper design; the paper's own 14 is infeasible (README).
PAPER_TAU1_SCAN: tuple[float, ...] = (0.3, 1.0, 3.0)
DESIGNS: tuple[str, ...] = ("paper", "hinf", "tracking", "lqi")


@dataclass
class Entry:
    """One design: gains, certificates, wall time, and its runs per scenario."""

    name: str
    gains: Gains
    certificates: dict[str, Any] | None
    synthesis_time_s: float
    note: str = ""
    runs: dict[str, RunResult] | None = None


def scatter_max_real_eig(
    model: HeliModel,
    sys: TrackingSystem,
    K: np.ndarray,
    samples: int = SCATTER_SAMPLES,
    spread: float = SCATTER_SPREAD,
    seed: int = SCATTER_SEED,
) -> np.ndarray:
    """Largest real part of the closed-loop poles ``A_a' + B2' K`` for each scattered model, shape (samples,).

    ``A' = A * F_A``, ``B' = B * F_B`` (elementwise) with independent factors uniform in
    ``[1 - spread, 1 + spread]``; the augmentation (eq. 3) is rebuilt around each.
    """
    rng = np.random.default_rng(seed)
    n, p = sys.n, sys.p
    out = np.empty(samples)
    for k in range(samples):
        A = model.A * rng.uniform(1 - spread, 1 + spread, model.A.shape)
        B = model.B * rng.uniform(1 - spread, 1 + spread, model.B.shape)
        A_a = np.block([[A, np.zeros((n, p))], [-sys.C_t, np.zeros((p, p))]])  # eq. 3
        B2 = np.vstack([B, np.zeros((p, sys.m))])
        out[k] = np.linalg.eigvals(A_a + B2 @ K).real.max()
    return out


def _timed(design: Design) -> tuple[Gains, dict[str, Any] | None, float]:
    t0 = time.perf_counter()
    gains, certs = run_synthesis(design, arbitrary_references=False)
    return gains, certs, time.perf_counter() - t0


def synthesise_all(params: Mapping[str, Any]) -> dict[str, Entry]:
    """Run the four designs on the parameters' model, weights and reference set."""
    base = {k: v for k, v in params.items() if k not in ("mode", "tau1", "design")}
    out: dict[str, Entry] = {}
    # paper: the best (smallest gamma) of the feasible scanned tau1, without the slow fallback solver
    t0 = time.perf_counter()
    best: tuple[Gains, dict[str, Any] | None] | None = None
    last: tuple[Gains, dict[str, Any] | None] | None = None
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
        lqi = tuned_lqi(d.system, d.R, d.omega, float(max(tr.certificates["step_set_bound"])))
        hinf_free = certify(d.system, lqi.K, lqi.L, d.R, d.omega, None, None, None, False)
        g = Gains(status="optimal", reason="", mode="lqi", K=lqi.K, L=lqi.L, solver="scipy ARE")
        g.extra["integral_weight"] = lqi.weight
        out["lqi"] = Entry("lqi", g, hinf_free, time.perf_counter() - t0, f"integral weight {lqi.weight:.4g}")
    else:
        out["lqi"] = Entry("lqi", Gains(status="not_run", reason="the tracking design failed", mode="lqi"), None, 0.0)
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
        scatter = scatter_max_real_eig(design.model, design.system, e.gains.K) if e.gains.ok else None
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
            "scenarios": {},
        }
        for s, res in (e.runs or {}).items():
            item["scenarios"][s] = {
                "tracking": res.summary["tracking"],
                "peak_abs_command": res.summary["peak_abs_command"],
                "clipped_samples": res.summary["clipped_samples"],
            }
        designs[name] = item
    return {"status": "ok" if all(e.gains.ok for e in entries.values()) else "failed", "designs": designs}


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
                    f"  {name:8s} {ch:4s} {m['ise_norm_s']:13.3e} {m['peak_error_norm']:9.4f} {m['lag_s']:6.3f} "
                    f"{m['settling_time_s']:8.2f} {m['overshoot_pct']:11.3f}"
                )
            lines.append(
                f"  {name:8s} peak |u| "
                + " ".join(f"{k} {v:.3f}" for k, v in sc["peak_abs_command"].items())
                + f"   clipped samples {sc['clipped_samples']}"
            )
    return "\n".join(lines)


def overlay_figure(
    entries: dict[str, Entry], scenario: str, tracked: Sequence[str], inputs: Sequence[str], path: Path
) -> Path:
    """Tracking (p rows) and commands (m rows) of every design on one scenario, overlaid."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from heli_lmi_ros.figures import save_figure

    rows = len(tracked) + len(inputs)
    fig, ax = plt.subplots(rows, 1, figsize=(8, 1.6 * rows + 0.8), sharex=True, squeeze=False)
    ax = ax[:, 0]
    fig.suptitle(f"designs compared on scenario {scenario}")
    drawn_ref = False
    for k, (name, e) in enumerate(entries.items()):
        if not e.runs:
            continue
        res = e.runs[scenario]
        for j, ch in enumerate(tracked):
            if not drawn_ref:
                ax[j].plot(res.t, res.r[:, j], "k--", lw=1, label="reference r")
            ax[j].plot(res.t, res.x[:, res.tracked_index[j]], f"C{k}", lw=1, label=name)
            ax[j].set_ylabel(ch)
        for i, u in enumerate(inputs):
            ax[len(tracked) + i].plot(res.t, res.raw[:, i], f"C{k}", lw=1)
            ax[len(tracked) + i].set_ylabel(f"u_{u}")
        drawn_ref = True
    ax[0].legend(loc="lower right", fontsize=7, ncol=3)
    return save_figure(plt, fig, ax, path)
