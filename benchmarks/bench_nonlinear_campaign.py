"""A nonlinear campaign against one nonlinear run of the same scenario, same process (issue 15 goal: <= 10x).

Run: python benchmarks/bench_nonlinear_campaign.py [--samples 100 ...] [--bound 0.2] [--repeat 3] [--sim-rate HZ]

The default design (the sampled tracking design on the loop that flies: servos, 40 ms, 100 Hz) is synthesised
once, outside the timing. Timed, CPU and wall:

1. one embedded run of the paper scenario on the nonlinear helicopter (``plant_model: nonlinear``), ``--repeat``
   times before the campaigns and as many after (the median of all: a shared machine's speed drifts);
2. ``heli-lmi campaign --plant nonlinear``'s work for each ``--samples`` N (one batch of N): the N hover trims and the
   batched closed loop (:func:`heli_lmi_ros.sim.campaign.run_campaign`), the default uncertainty groups at
   ``--bound`` mapped onto physical parameters (:data:`heli_lmi_ros.sim.campaign.PHYSICAL_OF`).

Printed: the ratio campaign / run for each N (goal for N = 100: <= 10), its cost per sample, and the campaign's
summary (stable fraction, tracking and command quantiles); then one plant step of N helicopters (the campaign's
samples from their trims behind the loop's servos and delay, commands alternating, as the campaign flies them: the
batch's inflows carried from step to step) against one of a single helicopter (:class:`NonlinearPlant`), CPU,
median of 5 rounds. The machine and its load are printed: CPU and wall times on a shared machine.
"""

from __future__ import annotations

import argparse
import os
import statistics
import time
from collections.abc import Callable

import numpy as np
from machine import banner

from heli_lmi_ros.model.trim import trim
from heli_lmi_ros.pipeline import build_design, run_synthesis
from heli_lmi_ros.settings import validate
from heli_lmi_ros.sim.campaign import CampaignTask, evaluate_nonlinear, prepare, run_campaign, sample_heli, summarise
from heli_lmi_ros.sim.embedded import run_closed_loop
from heli_lmi_ros.sim.nonlinear_plant import BatchNonlinearPlant, NonlinearPlant, batch_heli

GOAL = 10.0


def _clock() -> tuple[float, float]:
    return time.perf_counter(), time.process_time()


def _cpu_per_call(call: Callable[[], object], number: int) -> float:
    """Return the median over 5 rounds of ``call()``'s CPU time, s (``number`` calls a round)."""
    rounds = []
    for _ in range(5):
        c0 = time.process_time()
        for _ in range(number):
            call()
        rounds.append((time.process_time() - c0) / number)
    return statistics.median(rounds)


def step_times(task: CampaignTask, n: int, dt: float) -> tuple[float, float]:
    """Return the CPU time of one plant step of ``n`` helicopters (the campaign's samples) and of one, s.

    Each plant starts at its trims behind the loop's actuator; the commands alternate +-0.02 every 50 steps (the
    servos always moving), as in flight; 200 steps a round, the plants flying on from round to round.
    """
    helis = [sample_heli(task, i) for i in range(n)]
    points = [trim(h, 0.0) for h in helis]
    batch = BatchNonlinearPlant(batch_heli(helis), points, dt, task.spec.actuator)
    one = NonlinearPlant(helis[0], points[0], dt, actuator=task.spec.actuator)

    def fly(plant: NonlinearPlant) -> None:
        for j in range(200):
            if j % 50 == 0:
                plant.set_command(np.full(plant.u.shape, 0.02 if j % 100 else -0.02))
            plant.advance()

    return _cpu_per_call(lambda: fly(batch), 1) / 200, _cpu_per_call(lambda: fly(one), 1) / 200


def main() -> None:
    """Run the benchmark with the command-line options and print the machine and its figures."""
    ap = argparse.ArgumentParser()
    ap.add_argument("--samples", type=int, nargs="+", default=[100], help="campaign sizes (one batch each)")
    ap.add_argument("--bound", type=float, default=0.2, help="relative bound of every uncertainty group")
    ap.add_argument("--repeat", type=int, default=3, help="timed single runs before and after (median reported)")
    ap.add_argument("--sim-rate", type=float, default=None, help="plant integration rate, Hz (default: the settings')")
    args = ap.parse_args()
    print(banner())
    rate = {} if args.sim_rate is None else {"sim_rate": args.sim_rate}
    params = validate({**rate, "plant_model": "nonlinear", "uncertainty_bounds": [args.bound]})
    design = build_design(params)
    gains, certs = run_synthesis(design, arbitrary_references=False)
    assert gains.ok, gains.reason

    def single_runs() -> list[tuple[float, float]]:
        runs = []
        for _ in range(args.repeat):
            (w0, c0) = _clock()
            run_closed_loop(params, None, design, (gains, certs))
            (w1, c1) = _clock()
            runs.append((w1 - w0, c1 - c0))
        return runs

    before = single_runs()
    task = prepare(params, design, gains.K, gains.L, params["seed"], gains.lags, plant="nonlinear")
    nominal = evaluate_nonlinear(task, [task.heli])
    campaigns = {}
    for n in args.samples:
        (w0, c0) = _clock()
        result = run_campaign(task, n, n)
        (w1, c1) = _clock()
        campaigns[n] = (w1 - w0, c1 - c0, result)
    after = single_runs()  # the one run timed on both sides of the campaigns: the machine's drift in the median
    singles = before + after
    wall_1, cpu_1 = statistics.median(w for w, _ in singles), statistics.median(c for _, c in singles)
    print(
        f"\none nonlinear embedded run, paper scenario, plant at {params['sim_rate']:g} Hz: "
        f"wall {wall_1:.2f} s, CPU {cpu_1:.2f} s (median of {len(singles)}: CPU "
        f"{statistics.median(c for _, c in before):.2f} s before the campaigns, "
        f"{statistics.median(c for _, c in after):.2f} s after)"
    )
    print("| samples | wall s | CPU s | CPU / one run | wall / one run | CPU per sample / one run |")
    print("|---|---|---|---|---|---|")
    summaries, ratios = {}, {}
    for n, (wall, cpu, result) in campaigns.items():
        summaries[n], ratios[n] = summarise(result, design, nominal), cpu / cpu_1
        print(f"| {n} | {wall:.1f} | {cpu:.1f} | {cpu / cpu_1:.1f}x | {wall / wall_1:.1f}x | {cpu / cpu_1 / n:.3f} |")
    if 100 in ratios:
        verdict = "met" if ratios[100] <= GOAL else "NOT met"
        print(f"goal: 100 samples <= {GOAL:g}x one run (CPU): {ratios[100]:.1f}x, {verdict}")
    dt = task.spec.dt_c / task.spec.n_sub
    for n in args.samples:
        batch, one = step_times(task, n, dt)
        print(
            f"one plant step ({dt * 1e3:g} ms): {n} helicopters {batch * 1e6:.0f} us, one {one * 1e6:.1f} us, "
            f"{batch / one:.1f}x (CPU, median of 5)"
        )
    print(f"load average after {os.getloadavg()}")
    for n, s in summaries.items():
        print(
            f"\n{n} samples, bound {args.bound:g}: {s['unstable']} diverged "
            f"(stable fraction {s['stable_fraction']:.3f}), {s['saturated']} saturated"
        )
        for key, label in (("ise", "∫(e/c)² s"), ("peak_error", "peak |e|/c"), ("peak_u", "peak |u|")):
            print(
                f"  {label}: "
                + ", ".join(
                    f"{nm} median {q['median']:.3g} p95 {q['p95']:.3g} max {q['max']:.3g} (nominal {q['nominal']:.3g})"
                    for nm, q in s[key].items()
                )
            )


if __name__ == "__main__":
    main()
