"""The default gains flown on the nonlinear helicopter vs the linear model (issue 15 goals), embedded loop.

Run: python benchmarks/bench_nonlinear_loop.py [--repeat N] [--sim-rate HZ] [--odom-rate HZ] [--no-designs]

The default design (the sampled tracking design on the loop that flies: servos, 40 ms of delay, 100 Hz) is
synthesised once, on the packaged linear model, outside the timing. The paper scenario then runs in the
embedded loop (:func:`heli_lmi_ros.sim.embedded.run_closed_loop`) on the linear plant and on the nonlinear one
(``plant_model: nonlinear``: RK4 at ``sim_rate``, the same actuator model in front), both at the same
``sim_rate``. Printed: per tracked channel the integral of (e/c)^2 and the peak |e|/c of both plants and
their ratio (goal: nonlinear within 1.5x of linear), the fraction of commands beyond +-1, and the wall and
CPU time of the 20 s nonlinear run with and without recording the bag (goal: >= 10x real time), the plant
publishing its odometry and flapping at ``--odom-rate`` (``odom_rate``; default 0: every plant step; the run is
the same at any rate, the bag holds fewer messages). The machine and its load are printed: the times are
wall-clock times on a shared machine.

Where the ratios come from (the diagnosis rows): the same gains on the linear plant of the nonlinear model's
own hover linearisation (:func:`heli_lmi_ros.model.trim.linearise`: model mismatch alone, amplitude-free), on the
nonlinear plant with the paper's steps scaled by 0.5 and 0.1 (a nonlinear effect shrinks with the amplitude,
a linear mismatch does not), and the trim's inputs at the scenario's forward speed against hover (what the
hover linearisation, whose speed derivatives of thrust and torque vanish, cannot know).

The design rows (``--designs``, default on): the same scenario for the packaged design, the design on the nonlinear
model's hover linearisation (``design_model: nonlinear_hover``, its flapping estimator from the same model), and
each with the trim-map feedforward (``trim_feedforward``), every one against its own linear plant (its design model,
feedforward off: the design's nominal response), and each with the kinematic compensation
(``kinematic_compensation``, :mod:`heli_lmi_ros.runtime.kinematics`); the consistent design with the feedforward, with
and without the compensation, also at steps x0.5, x0.1 and on some channels only (one at a time, and pairs: where the
channels couple), and the largest scale of the steps at which it meets the goal. Last, per design model, the LMI
design against the LQI of the loop that flies (:func:`heli_lmi_ros.design.lqi.flying_lqi`) with the same options:
absolute figures beside the ratios.
"""

from __future__ import annotations

import argparse
import functools
import os
import statistics
import tempfile
import time
from pathlib import Path

import numpy as np
import yaml
from machine import banner
from scipy.optimize import brentq

from heli_lmi_ros.core.reference import paper_scenario
from heli_lmi_ros.design.lqi import flying_lqi
from heli_lmi_ros.model.hover import HeliModel
from heli_lmi_ros.model.trim import linearise, trim
from heli_lmi_ros.pipeline import build_design, certify_gains, run_synthesis
from heli_lmi_ros.runtime.plant import Plant
from heli_lmi_ros.settings import validate
from heli_lmi_ros.sim.embedded import RunResult, run_closed_loop
from heli_lmi_ros.sim.nonlinear_plant import hover

GOAL_RATIO, GOAL_REAL_TIME = 1.5, 10.0


def _timed(params: dict, design, pre, record: bool) -> tuple[RunResult, float, float]:
    """Run once; return the result, the wall time and this process's CPU time, s."""
    with tempfile.TemporaryDirectory() as d:
        t0, c0 = time.perf_counter(), time.process_time()
        res = run_closed_loop(params, Path(d) / "run" if record else None, design, pre)
        return res, time.perf_counter() - t0, time.process_time() - c0


def main() -> None:
    """Run the benchmark with the command-line options and print the machine and its figures."""
    ap = argparse.ArgumentParser()
    ap.add_argument("--repeat", type=int, default=3, help="timed nonlinear runs per row (median reported)")
    ap.add_argument("--sim-rate", type=float, default=1000.0, help="plant integration rate, Hz (default 1000)")
    ap.add_argument(
        "--odom-rate",
        type=float,
        default=0.0,
        help="the timed nonlinear runs' odometry rate, Hz (default 0: every plant step)",
    )
    ap.add_argument(
        "--designs",
        action=argparse.BooleanOptionalAction,
        default=True,
        help="also the design-model and trim-feedforward rows (two more syntheses, the trim map)",
    )
    args = ap.parse_args()
    print(banner())
    linear = validate({"sim_rate": args.sim_rate})
    nonlinear = validate({"sim_rate": args.sim_rate, "plant_model": "nonlinear", "odom_rate": args.odom_rate})
    design = build_design(linear)
    pre = run_synthesis(design, arbitrary_references=False)
    assert pre[0].ok, pre[0].reason
    res_lin, _, _ = _timed(linear, design, pre, record=False)
    runs = {rec: [_timed(nonlinear, design, pre, rec) for _ in range(args.repeat)] for rec in (False, True)}
    res_nl = runs[False][0][0]
    names = design.system.tracked
    print(f"\nDefault gains ({pre[0].mode}, design {linear['design']}), paper scenario, plant at {args.sim_rate:g} Hz")
    print("| channel | ∫(e/c)² s, linear | nonlinear | ratio | peak \\|e\\|/c, linear | nonlinear | ratio |")
    print("|---|---|---|---|---|---|---|")
    worst = 0.0
    for name in names:
        a, b = res_lin.summary["tracking"][name], res_nl.summary["tracking"][name]
        r_ise, r_peak = b["ise_norm_s"] / a["ise_norm_s"], b["peak_error_norm"] / a["peak_error_norm"]
        worst = max(worst, r_ise, r_peak)
        print(
            f"| {name} | {a['ise_norm_s']:.3e} | {b['ise_norm_s']:.3e} | {r_ise:.2f} | "
            f"{a['peak_error_norm']:.4f} | {b['peak_error_norm']:.4f} | {r_peak:.2f} |"
        )
    print(f"worst ratio {worst:.2f} (goal <= {GOAL_RATIO}): {'met' if worst <= GOAL_RATIO else 'NOT met'}")
    for label, res in (("linear", res_lin), ("nonlinear", res_nl)):
        sat = res.summary["saturated_fraction"]
        peak = res.summary["peak_abs_command"]
        print(
            f"{label}: saturated fraction "
            + ", ".join(f"{k} {100 * v:.2f} %" for k, v in sat.items())
            + f"; clipped samples {res.summary['clipped_samples']}; peak |u| "
            + ", ".join(f"{k} {v:.3f}" for k, v in peak.items())
            + "; final error "
            + ", ".join(f"{n} {res.summary['tracking'][n]['final_error']:+.1e}" for n in names)
        )
    dur = res_nl.summary["duration_s"]
    odom = f"{args.odom_rate:g} Hz" if args.odom_rate else "every plant step"
    print(
        f"\n20 s nonlinear embedded run at {args.sim_rate:g} Hz RK4, odometry {odom} ({args.repeat} runs each, median)"
    )
    print("| run | wall s | real-time factor | CPU s | real-time factor on CPU time |")
    print("|---|---|---|---|---|")
    for rec, rows in runs.items():
        wall, cpu = statistics.median(r[1] for r in rows), statistics.median(r[2] for r in rows)
        label = "recording every topic" if rec else "no recording"
        print(f"| {label} | {wall:.2f} | {dur / wall:.1f}x | {cpu:.2f} | {dur / cpu:.1f}x |")
    print(f"goal >= {GOAL_REAL_TIME:g}x real time; load average after {os.getloadavg()}")
    _diagnosis(linear, nonlinear, design, pre, res_lin, args.sim_rate)
    if args.designs:
        _designs(args.sim_rate)
        _goal_scale(args.sim_rate)
        _against_lqi(args.sim_rate)


def _diagnosis(linear: dict, nonlinear: dict, design, pre, res_lin: RunResult, sim_rate: float) -> None:
    """Print where the nonlinear plant's tracking differs: model mismatch at trim, amplitude, forward-flight trim."""
    names = design.system.tracked
    heli, point = hover(nonlinear)
    A, B = linearise(heli, point)
    trim_model = HeliModel(name="hover trim linearisation", A=A, B=B, params={}, g=heli.g)
    rows = [
        (
            "linear plant, the nonlinear hover linearisation",
            linear,
            Plant(trim_model, 1.0 / sim_rate, actuator=design.loop.actuator),
        )
    ]
    scenario = paper_scenario(len(names))
    print("\nDiagnosis: ∫(e/c)² s (ratio to the packaged linear plant's), same gains")
    print("| plant | " + " | ".join(names) + " |")
    print("|---|" + "---|" * len(names))
    with tempfile.TemporaryDirectory() as d:
        for scale in (0.5, 0.1):
            path = Path(d) / f"paper_x{scale}.yaml"
            steps = [{"t": float(scenario.times[0]), "target": (scale * scenario.targets[0]).tolist()}]
            path.write_text(yaml.safe_dump({"duration": scenario.duration, "steps": steps}))
            rows.append((f"nonlinear, paper steps x{scale}", {**nonlinear, "scenario": str(path)}, None))
        for label, params, plant in rows:
            res = run_closed_loop(validate(params), None, design, pre, plant=plant)
            cells = []
            for n in names:
                a, b = res_lin.summary["tracking"][n]["ise_norm_s"], res.summary["tracking"][n]["ise_norm_s"]
                cells.append(f"{b:.2e} ({b / a:.1f}x)")
            print(f"| {label} | " + " | ".join(cells) + " |")
    _attribution(design, pre, res_lin, A, B, sim_rate)
    speed = float(scenario.targets[0][names.index("u")])
    fwd = trim(heli, speed)
    print(
        f"trim inputs at {speed:g} m/s forward minus hover (normalised): "
        + ", ".join(f"{n} {v:+.4f}" for n, v in zip(design.system.input_names, fwd.inputs - point.inputs, strict=True))
        + f"; the packaged linear model's steady state at {speed:g} m/s needs "
        + ", ".join(
            f"{n} {v:+.4f}" for n, v in zip(design.system.input_names, _steady_inputs(design, speed), strict=True)
        )
    )


#: Groups of the trim linearisation's entries that the packaged model has otherwise: (matrix, rows, columns).
_GROUPS = {
    "input: col -> u, v, q, p, a, b (thrust tilt)": ("B", ("u", "v", "q", "p", "a", "b"), ("col",)),
    "input: col -> w, r": ("B", ("w", "r"), ("col",)),
    "input: ped -> v, p (tail side force, roll)": ("B", ("v", "p"), ("ped",)),
    "input: ped -> r (Nped)": ("B", ("r",), ("ped",)),
    "state: kinematics at the trim roll": (
        "A",
        ("u", "v", "w", "theta", "phi", "psi"),
        ("theta", "phi", "q", "r", "p"),
    ),
}


def _attribution(design, pre, res_lin: RunResult, A: np.ndarray, B: np.ndarray, sim_rate: float) -> None:
    """Print the ∫(e/c)² ratios of the packaged model with one group of entries taken from the trim linearisation."""
    m, names = design.model, design.system.tracked
    k = {n: i for i, n in enumerate(m.state_names)}
    j = {n: i for i, n in enumerate(m.input_names)}
    print("\nAttribution: the packaged linear plant with one group of entries from the hover trim linearisation")
    print("| entries replaced | " + " | ".join(names) + " |")
    print("|---|" + "---|" * len(names))
    for label, (which, rows, cols) in _GROUPS.items():
        Am, Bm = m.A.copy(), m.B.copy()
        target, source, col_index = (Am, A, k) if which == "A" else (Bm, B, j)
        r_idx, c_idx = [k[r] for r in rows], [col_index[c] for c in cols]
        target[np.ix_(r_idx, c_idx)] = source[np.ix_(r_idx, c_idx)]
        plant = Plant(
            HeliModel(name=label, A=Am, B=Bm, params={}, g=m.g), 1.0 / sim_rate, actuator=design.loop.actuator
        )
        res = run_closed_loop(validate({"sim_rate": sim_rate}), None, design, pre, plant=plant)
        ratios = [
            res.summary["tracking"][n]["ise_norm_s"] / res_lin.summary["tracking"][n]["ise_norm_s"] for n in names
        ]
        print(f"| {label} | " + " | ".join(f"{r:.1f}x" for r in ratios) + " |")


#: The design rows: label -> the parameters of the design and of its controller.
_DESIGNS = {
    "packaged design": {},
    "packaged design + trim feedforward": {"trim_feedforward": True},
    "consistent design (nonlinear_hover)": {"design_model": "nonlinear_hover"},
    "consistent design + trim feedforward": {"design_model": "nonlinear_hover", "trim_feedforward": True},
    "packaged design + kinematic compensation": {"kinematic_compensation": True},
    "packaged design + trim feedforward + kinematic compensation": {
        "trim_feedforward": True,
        "kinematic_compensation": True,
    },
    "consistent design + kinematic compensation": {"design_model": "nonlinear_hover", "kinematic_compensation": True},
    "consistent design + trim feedforward + kinematic compensation": {
        "design_model": "nonlinear_hover",
        "trim_feedforward": True,
        "kinematic_compensation": True,
    },
}
#: The designs also flown at scaled steps and on some channels only.
_BEST = ("consistent design + trim feedforward", "consistent design + trim feedforward + kinematic compensation")


#: The paper's steps on some channels only (the others' errors have no step to normalise by: nan).
_SUBSETS = (("u",), ("v",), ("w",), ("psi",), ("u", "v", "w"), ("u", "psi"), ("u", "w"), ("v", "psi"))


def _scenario_file(d: Path, label: str, target: np.ndarray, duration: float, t: float) -> str:
    """Write a one-step scenario file in directory d; return its path."""
    path = d / f"{label}.yaml"
    path.write_text(yaml.safe_dump({"duration": duration, "steps": [{"t": t, "target": target.tolist()}]}))
    return str(path)


@functools.cache
def _synthesised(model_key: str) -> tuple:
    """Return the default design on the ``design_model`` named and its (gains, certificates), made once a run."""
    design = build_design(validate({"design_model": model_key}))
    pre = run_synthesis(design, arbitrary_references=False)
    assert pre[0].ok, pre[0].reason
    return design, pre


def _designs(sim_rate: float) -> None:
    """Print the per-channel ratios, nonlinear over own linear plant, of each design of :data:`_DESIGNS`."""
    print("\nDesigns: ∫(e/c)² and peak |e|/c, nonlinear plant over the design's own linear plant (feedforward off)")
    with tempfile.TemporaryDirectory() as d:
        scenario = paper_scenario(4)
        t0, target = float(scenario.times[0]), scenario.targets[0]
        cases = [(label, extra, "paper", None) for label, extra in _DESIGNS.items()]
        for best in _BEST:
            for scale in (0.5, 0.1):
                cases.append((best, _DESIGNS[best], f"steps x{scale}", scale * target))
            for subset in _SUBSETS:
                some = np.where([n in subset for n in ("u", "v", "w", "psi")], target, 0.0)
                cases.append((best, _DESIGNS[best], f"{'+'.join(subset)} only", some))
        header = None
        for label, extra, steps, tgt in cases:
            model_key = extra.get("design_model", "packaged")
            base = {"sim_rate": sim_rate, "design_model": model_key}
            if tgt is not None:
                base["scenario"] = _scenario_file(Path(d), steps.replace(" ", "_"), tgt, scenario.duration, t0)
            design, pre = _synthesised(model_key)
            lin = run_closed_loop(validate(base), None, design, pre)
            t_start = time.process_time()
            nl = run_closed_loop(validate({**base, **extra, "plant_model": "nonlinear"}), None, design, pre)
            cpu = time.process_time() - t_start
            names = design.system.tracked
            if header is None:
                header = names
                print("| design | steps | " + " | ".join(f"{n} ∫ ratio | {n} peak ratio" for n in names) + " |")
                print("|---|---|" + "---|---|" * len(names))
            cells = []
            for n in names:
                a, b = lin.summary["tracking"][n], nl.summary["tracking"][n]
                ratio_ise, ratio_peak = b["ise_norm_s"] / a["ise_norm_s"], b["peak_error_norm"] / a["peak_error_norm"]
                cells.append(f"{ratio_ise:.2f} | {ratio_peak:.2f}")
            print(f"| {label} | {steps} | " + " | ".join(cells) + " |")
            peak = nl.summary["peak_abs_command"]
            print(
                f"    {pre[0].status}; linear ∫(e/c)² "
                + ", ".join(f"{n} {lin.summary['tracking'][n]['ise_norm_s']:.2e}" for n in names)
                + "; nonlinear "
                + ", ".join(f"{n} {nl.summary['tracking'][n]['ise_norm_s']:.2e}" for n in names)
                + "; nonlinear peak |u| "
                + ", ".join(f"{k} {v:.3f}" for k, v in peak.items())
                + f"; clipped samples {nl.summary['clipped_samples']}; nonlinear run {cpu:.1f} s CPU, trim map in"
            )


def _goal_scale(sim_rate: float, bracket: tuple[float, float] = (0.1, 0.5)) -> None:
    """Print the largest scale of the paper's steps at which the best design meets the 1.5x goal on every figure.

    The worst of the eight ratios (∫(e/c)² and peak of each channel, nonlinear over own linear) as a function of
    the scale, solved for the goal by :func:`scipy.optimize.brentq` inside ``bracket`` (0.01 in the scale).
    """
    label = _BEST[-1]
    extra = _DESIGNS[label]
    base = {"sim_rate": sim_rate, "design_model": extra["design_model"]}
    design, pre = _synthesised(base["design_model"])
    names = design.system.tracked
    lin = run_closed_loop(validate(base), None, design, pre).summary["tracking"]  # amplitude-free: a linear plant
    scenario = paper_scenario(len(names))
    worst: dict[float, tuple[float, str]] = {}
    with tempfile.TemporaryDirectory() as d:

        def excess(scale: float) -> float:
            path = _scenario_file(Path(d), f"x{scale}", scale * scenario.targets[0], scenario.duration, 1.0)
            nl = run_closed_loop(
                validate({**base, **extra, "plant_model": "nonlinear", "scenario": path}), None, design, pre
            ).summary["tracking"]
            ratios = {
                f"{n} {k}": nl[n][key] / lin[n][key]
                for n in names
                for k, key in (("∫", "ise_norm_s"), ("peak", "peak_error_norm"))
            }
            which = max(ratios, key=ratios.get)
            worst[scale] = (ratios[which], which)
            return ratios[which] - GOAL_RATIO

        try:
            scale = brentq(excess, *bracket, xtol=0.01)
        except ValueError:  # the goal is met, or missed, at both ends: no crossing to solve for
            ends = ", ".join(f"x{s:g} {worst[s][0]:.2f} ({worst[s][1]})" for s in bracket)
            print(f"\n{label}: the worst ratio does not cross {GOAL_RATIO} between the scales {bracket}: {ends}")
            return
    target = ", ".join(f"{n} {v:.3g}" for n, v in zip(names, scale * scenario.targets[0], strict=True))
    print(
        f"\n{label}: the {GOAL_RATIO}x goal holds up to the paper's steps x{scale:.2f} ({target}; SI), where "
        f"{worst[scale][1]} reaches it; worst ratio at each scale tried: "
        + ", ".join(f"x{s:.3f} {w:.2f} ({n})" for s, (w, n) in sorted(worst.items()))
    )


#: The controller options the LQI rows fly both designs with, cumulatively.
_OPTIONS = (
    ("nothing", {}),
    ("trim feedforward", {"trim_feedforward": True}),
    ("trim feedforward + kinematic compensation", {"trim_feedforward": True, "kinematic_compensation": True}),
)


def _against_lqi(sim_rate: float) -> None:
    """Print the LMI tracking design against the LQI of the loop that flies, linear and nonlinear, per design model.

    The LQI (:func:`heli_lmi_ros.design.lqi.flying_lqi`: Riccati, the same margins and actuator authority, L = 0) is
    what an engineer would fly instead; a ratio to a design's own linear plant rewards a design that tracks badly
    there, so the absolute figures of both are printed beside the ratios.
    """
    print(
        "\nAgainst the LQI of the loop that flies (Riccati, same margins and authority, L = 0): ∫(e/c)² s on the own "
        "linear plant, on the nonlinear plant (its ratio to the linear), and LQI / LMI on the nonlinear plant"
    )
    for model_key in ("packaged", "nonlinear_hover"):
        base = {"sim_rate": sim_rate, "design_model": model_key}
        design, lmi = _synthesised(model_key)
        lqi = certify_gains(design, flying_lqi(design), arbitrary_references=False)
        assert lqi[0].ok, lqi[0].reason
        names = design.system.tracked
        print(
            f"\ndesign model {model_key}: LMI {lmi[0].status}, LQI {lqi[0].status} (integral weight "
            f"{lqi[0].report['integral_weight']:.3g})"
        )
        print(
            "| controller options | gains | " + " | ".join(names) + f" | peak \\|e\\|/c {', '.join(names)} | clipped |"
        )
        print("|---|---|" + "---|" * len(names) + "---|---|")
        nonlinear: dict[str, dict[str, RunResult]] = {}
        for gains_label, pre in (("LMI", lmi), ("LQI", lqi)):
            lin = run_closed_loop(validate(base), None, design, pre).summary["tracking"]
            print(
                f"| (linear plant) | {gains_label} | "
                + " | ".join(f"{lin[n]['ise_norm_s']:.2e}" for n in names)
                + " | "
                + ", ".join(f"{lin[n]['peak_error_norm']:.3f}" for n in names)
                + " | |"
            )
            for label, extra in _OPTIONS:
                res = run_closed_loop(validate({**base, **extra, "plant_model": "nonlinear"}), None, design, pre)
                nonlinear.setdefault(label, {})[gains_label] = res
                t = res.summary["tracking"]
                print(
                    f"| {label} | {gains_label} | "
                    + " | ".join(
                        f"{t[n]['ise_norm_s']:.2e} ({t[n]['ise_norm_s'] / lin[n]['ise_norm_s']:.2f}x)" for n in names
                    )
                    + " | "
                    + ", ".join(f"{t[n]['peak_error_norm']:.3f}" for n in names)
                    + f" | {res.summary['clipped_samples']} |"
                )
        for label, runs in nonlinear.items():
            a, b = runs["LMI"].summary["tracking"], runs["LQI"].summary["tracking"]
            print(
                f"nonlinear, {label}: LQI / LMI ∫(e/c)² "
                + ", ".join(f"{n} {b[n]['ise_norm_s'] / a[n]['ise_norm_s']:.1f}" for n in names)
                + "; peak "
                + ", ".join(f"{n} {b[n]['peak_error_norm'] / a[n]['peak_error_norm']:.2f}" for n in names)
            )


def _steady_inputs(design, speed: float) -> np.ndarray:
    """Return the inputs holding the packaged linear model at u = speed, level, every other velocity and rate 0.

    Solves ``A x + B u = 0`` for (theta, phi, a, b, u) with the forward speed given (least squares: exact when
    the linear model has such an equilibrium).
    """
    m = design.model
    k = {n: i for i, n in enumerate(m.state_names)}
    free = [k[n] for n in ("theta", "phi", "a", "b")]
    x = np.zeros(len(m.state_names))
    x[k["u"]] = speed
    M = np.hstack([m.A[:, free], m.B])
    z = np.linalg.lstsq(M, -m.A @ x, rcond=None)[0]
    return z[len(free) :]


if __name__ == "__main__":
    main()
