"""Wall time of the stability margins (heli_lmi_ros.certify.margins) on a heli-like 4x4 loop broken at the actuators.

The loop is built here, not loaded: a continuous 4-axis plant (flapping, attitude, velocity, heave and yaw, a
lightly damped airframe mode, weak cross-coupling) behind second-order servos, discretised with a zero-order
hold behind a transport-plus-computation delay of whole samples on every channel (heli_lmi_ros.certify.sampled's
discretise and with_buffer: the past commands as states, Jordan blocks at z = 0), with integrators of four
outputs, closed by a discrete LQR state feedback ``u = -K x``.  The return ratio at the actuator inputs is
``L(z) = K (zI - A)^-1 B`` (D = 0), the module's negative-feedback convention.  ``--loop FILE.npz`` (keys A,
B, C, Ts) times a given loop instead.

Prints the median wall time (time.perf_counter) of ``--repeat`` runs of loop_at_a_time and disk_margin, the
margins, and the machine (platform, CPU count, load average).

Run: python benchmarks/bench_margins.py [--repeat N] [--delay SAMPLES] [--loop FILE.npz]
"""

from __future__ import annotations

import argparse
import os
import platform
import statistics
import time
from collections.abc import Callable

import numpy as np
from scipy.linalg import block_diag, solve_discrete_are

from heli_lmi_ros.certify.margins import disk_margin, loop_at_a_time
from heli_lmi_ros.certify.sampled import discretise, with_buffer


def heli_like_loop(delay: int = 6, Ts: float = 0.01, seed: int = 0) -> tuple[np.ndarray, ...]:
    """Build ``(A, B, C, D, Ts)`` of the benchmark's return ratio at the actuator inputs (see the module docstring)."""
    rng = np.random.default_rng(seed)

    def attitude(flap: float, M: float, drag: float) -> np.ndarray:
        # states: flapping angle, body rate, attitude angle, velocity; input: cyclic
        return np.array(
            [[-1.0 / flap, 0.0, 0.0, 0.0], [M, -0.5, 0.0, 0.0], [0.0, 1.0, 0.0, 0.0], [0.0, 0.0, -9.81, drag]]
        )

    Ap = block_diag(
        attitude(0.05, 60.0, -0.05),
        attitude(0.04, 90.0, -0.08),
        np.array([[-0.8, 0.0], [1.0, 0.0]]),  # heave: vertical velocity, height
        np.array([[-1.5, 0.0], [1.0, 0.0]]),  # yaw: rate, heading
        np.array([[0.0, 1.0], [-(18.0**2), -2.0 * 0.03 * 18.0]]),  # airframe mode, 18 rad/s, 3 % damping
    )
    Bp = np.zeros((Ap.shape[0], 4))
    Bp[0, 0], Bp[4, 1], Bp[8, 2], Bp[10, 3] = 20.0, 25.0, 8.0, 6.0
    Bp[13, :] = [4.0, -3.0, 2.0, 1.0]  # every actuator excites the airframe mode
    Ap[np.ix_([1, 5, 8, 10], [1, 5, 8, 10])] += 0.2 * rng.normal(size=(4, 4)) * (1.0 - np.eye(4))  # cross-coupling
    Ap[[1, 5], 12] = [3.0, -2.0]  # and it shakes the body rates
    # Second-order servos (40 rad/s, damping 0.7) in front of the plant.
    wn, zeta = 40.0, 0.7
    As = np.kron(np.eye(4), np.array([[0.0, 1.0], [-wn * wn, -2.0 * zeta * wn]]))
    Bs = np.kron(np.eye(4), np.array([[0.0], [wn * wn]]))
    Cs = np.kron(np.eye(4), np.array([[1.0, 0.0]]))
    n_p, n_s = Ap.shape[0], As.shape[0]
    Ac = np.block([[Ap, Bp @ Cs], [np.zeros((n_s, n_p)), As]])
    Bc = np.vstack([np.zeros((n_p, 4)), Bs])
    # The exact ZOH with `delay` whole samples of delay, the past commands as states (Jordan blocks at z = 0).
    A_w, B_w = with_buffer(discretise(Ac, Bc, Ts, delay * Ts))
    n, nd = Ac.shape[0], 4 * delay
    A = np.zeros((n + nd + 4, n + nd + 4))
    B = np.zeros((n + nd + 4, 4))
    A[: n + nd, : n + nd], B[: n + nd] = A_w, B_w
    # Integrators of the velocities, height and heading (the tracked outputs).
    for j, s in enumerate((3, 7, 9, 11)):
        A[n + nd + j, n + nd + j] = 1.0
        A[n + nd + j, s] = Ts
    Q = np.diag(np.r_[np.full(n, 1.0), np.zeros(nd), np.full(4, 20.0)])
    R = 10.0 * np.eye(4)
    P = solve_discrete_are(A, B, Q, R)
    K = np.linalg.solve(R + B.T @ P @ B, B.T @ P @ A)
    return A, B, K, np.zeros((4, 4)), Ts


def _median_time(f: Callable[[], object], repeat: int) -> tuple[float, object]:
    """Median wall time of ``repeat`` calls of f (after one untimed warm-up call), and f's result."""
    result = f()
    times = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        result = f()
        times.append(time.perf_counter() - t0)
    return statistics.median(times), result


def main() -> None:
    """Run the benchmark with the command-line options and print its figures."""
    ap = argparse.ArgumentParser()
    ap.add_argument("--repeat", type=int, default=9)
    ap.add_argument("--delay", type=int, default=6, help="delay samples per channel (shift-register states)")
    ap.add_argument("--loop", help="time this loop instead: an .npz with A, B, C (D = 0) and Ts")
    args = ap.parse_args()
    if args.loop:
        f = np.load(args.loop)
        A, B, C, Ts = f["A"], f["B"], f["C"], float(f["Ts"])
        D = np.zeros((C.shape[0], B.shape[1]))
        name = args.loop
    else:
        A, B, C, D, Ts = heli_like_loop(args.delay)
        name = f"heli-like loop, {args.delay}-sample delay"
    load = os.getloadavg()[0] if hasattr(os, "getloadavg") else float("nan")
    print(f"{name}: n = {A.shape[0]} states, m = {B.shape[1]}, Ts = {Ts:g} s")
    print(f"machine: {platform.platform()}, {platform.processor() or platform.machine()}, {os.cpu_count()} CPUs")
    print(f"load average at start: {load:.2f}; median of {args.repeat} runs each")
    t_lat, lat = _median_time(lambda: loop_at_a_time(A, B, C, D, Ts), args.repeat)
    t_disk, disk = _median_time(lambda: disk_margin(A, B, C, D, Ts), args.repeat)
    print("| function | median s |")
    print("|---|---|")
    print(f"| loop_at_a_time | {t_lat:.4f} |")
    print(f"| disk_margin | {t_disk:.4f} |")
    print("| channel | GM up dB | GM down dB | PM deg | crossover rad/s |")
    print("|---|---|---|---|---|")
    for i, r in enumerate(lat):
        print(
            f"| {i} | {r['gain_margin_up_db']:.3f} | {r['gain_margin_down_db']:.3f} | {r['phase_margin_deg']:.3f} "
            f"| {r['crossover_rad_s']:.3f} |"
        )
    print(
        f"disk margin: alpha {disk['alpha']:.6f} (mu lower bound: alpha <= {disk['alpha_upper']:.6f}), "
        f"GM {disk['gain_margin_db']:.4f} dB, PM {disk['phase_margin_deg']:.3f} deg at {disk['omega_rad_s']:.3f} rad/s"
    )


if __name__ == "__main__":
    main()
