"""Controller latency: the core alone, and the controller node under rclpy (state -> command).

Run: python benchmarks/bench_controller.py            (core only, no ROS needed)
     python benchmarks/bench_controller.py --ros      (also the node; needs a sourced ROS 2 Jazzy)

The node benchmark starts controller_node in its own process with gains whose only non-zero
entry is K[lon, u] = 1, so every command names the state sample it was computed from
(u_k = k * 1e-7, far from the +-1 clip).  Latency = command arrival - publish time of that state; it includes the wait
for the next control tick (up to one period) and the DDS transport both ways.
"""

from __future__ import annotations

import argparse
import statistics
import subprocess
import sys
import time

import numpy as np

from heli_lmi_ros.control import Controller
from heli_lmi_ros.design import build_design, run_synthesis
from heli_lmi_ros.model import INPUT_NAMES, STATE_NAMES
from heli_lmi_ros.settings import validate


def core(n: int = 20000) -> None:
    design = build_design(validate({}))
    gains, _ = run_synthesis(design, arbitrary_references=False)
    ctrl = Controller(design.model, 0.01)
    ctrl.set_gains(gains.K, gains.L, design.system.tracked)
    rng = np.random.default_rng(0)
    xs = rng.normal(0, 0.01, (n, 11))
    lat = np.empty(n)
    for k in range(n):
        t0 = time.perf_counter_ns()
        ctrl.update_state(xs[k], k * 0.01)
        ctrl.update_reference(xs[k, :4])
        ctrl.step(k * 0.01)
        lat[k] = time.perf_counter_ns() - t0
    print(
        f"| controller core: state + reference in, command out | {np.median(lat) / 1e3:.1f} µs | "
        f"{np.percentile(lat, 99) / 1e3:.1f} µs | - |"
    )


def node(rate: float, seconds: float = 5.0) -> tuple[float, float, float, float]:
    import rclpy
    from nav_msgs.msg import Odometry
    from std_msgs.msg import Float64MultiArray

    from heli_lmi_ros import topics
    from heli_lmi_ros.nodes.common import FACTORY, qos

    proc = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "heli_lmi_ros.nodes.controller_node",
            "--ros-args",
            "-p",
            f"control_rate:={rate}",
            "-p",
            "state_timeout:=1.0",
        ],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    rclpy.init()
    n = rclpy.create_node("bench_controller")
    K = np.zeros((4, 15))
    K[0, 0] = 1.0
    names = [*STATE_NAMES, "int_u", "int_v", "int_w", "int_psi"]
    gains_pub = n.create_publisher(Float64MultiArray, topics.GAINS.name, qos(topics.GAINS))
    gains_pub.publish(FACTORY.gains(K, np.zeros((4, 4)), INPUT_NAMES, names, ["u", "v", "w", "psi"]))
    odom_pub = n.create_publisher(Odometry, topics.ODOM.name, qos(topics.ODOM))
    sent: dict[int, float] = {}
    arrivals: list[tuple[float, int]] = []
    n.create_subscription(
        Float64MultiArray,
        topics.CMD.name,
        lambda m: arrivals.append((time.perf_counter(), round(m.data[0] * 1e7))),
        qos(topics.CMD),
    )
    x = np.zeros(11)
    k = 0

    def publish_state() -> None:
        nonlocal k
        k += 1
        x[0] = k * 1e-7
        sent[k] = time.perf_counter()
        odom_pub.publish(FACTORY.odometry(x, n.get_clock().now().nanoseconds))

    n.create_timer(1.0 / 2000.0, publish_state)  # state at 2 kHz, faster than any control rate tried
    end = time.perf_counter() + 20.0
    while time.perf_counter() < end and len(arrivals) < 50:  # discovery, gains, the first commands
        rclpy.spin_once(n, timeout_sec=0.01)
    arrivals.clear()
    t_start = time.perf_counter()
    while time.perf_counter() < t_start + seconds:
        rclpy.spin_once(n, timeout_sec=0.001)
    proc.terminate()
    proc.wait(timeout=10)
    n.destroy_node()
    rclpy.shutdown()
    lat = [t - sent[j] for t, j in arrivals if j in sent]
    gaps = np.diff([t for t, _ in arrivals])
    late = float(np.mean(gaps > 1.5 / rate)) if gaps.size else 1.0
    return statistics.median(lat), float(np.percentile(lat, 99)), len(arrivals) / seconds, late


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--ros", action="store_true")
    args = ap.parse_args()
    print("| measurement | median | p99 | achieved rate / late ticks |")
    print("|---|---|---|---|")
    core()
    if args.ros:
        for rate in (100.0, 250.0, 500.0, 1000.0):
            med, p99, achieved, late = node(rate)
            print(
                f"| controller_node at {rate:.0f} Hz: state published -> command received | {med * 1e3:.2f} ms | "
                f"{p99 * 1e3:.2f} ms | {achieved:.0f} Hz, {100 * late:.1f} % of periods > 1.5 T |"
            )


if __name__ == "__main__":
    main()
