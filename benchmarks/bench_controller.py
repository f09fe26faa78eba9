"""Controller latency: the core alone, and the controller node under rclpy (state -> command).

Run: python benchmarks/bench_controller.py                 (core only, no ROS needed)
     python benchmarks/bench_controller.py --ros           (also the node; needs a sourced ROS 2 Jazzy)
     python benchmarks/bench_controller.py --spin-cost     (only the executor's CPU per idle spin, by node)
     python benchmarks/bench_controller.py --ros --fifo 50 (both processes SCHED_FIFO 50, as root; how a
                                                            vehicle computer would run its control loop)
     python benchmarks/bench_controller.py --ros --rates 500 --triggers state --executors single_threaded events
                                                           (a subset of the modes; --receiver events: the
                                                            commands received on the EventsExecutor)

The node benchmark starts controller_node in its own process with gains whose only non-zero
entry is K[lon, u] = 1, so every command names the state sample it was computed from
(u_k = k * 1e-7, far from the +-1 clip), and publishes the state at the control rate, paced
on the clock (not on an executor timer).  Latency = command arrival - publish time of that state: the DDS transport
both ways, the executors, and in ``timer`` mode the wait for the next control tick (up to one
period, at a phase between state and tick that is fixed for a run, so a timer row's median moves
by up to a period from run to run); in ``state`` mode the command is computed on the state's arrival.

``--publisher process`` (the default) publishes the states from a process of their own, which
hands its send times back when the run ends; ``--publisher thread`` publishes them from a thread
of the measuring process, as the first version of this benchmark did (publisher and receiving
executor then share one GIL; the own process avoids that but puts a third busy process on the
cores); ``--publisher process thread`` measures both.  Send and arrival times are
time.monotonic(), CLOCK_MONOTONIC on Linux: one clock for every process.  The measuring process
freezes its start-up heap and collects no garbage while it measures (a collection there, 0.4-3 ms
with the synthesis modules loaded, was seen every second or so).  ``--repeat N`` runs every row
N times, interleaved (a drift of the machine's load hits every row alike), and ends with the
min / median / max over the runs of each row's figures; ``--node-files`` adds rows for other
versions of controller_node.py (an A/B of two versions on the same machine).  Each node row also gives the
node's CPU time per command (its process, all threads, from /proc), which the machine's load moves far less
than the latencies.  Run it from outside the source tree: ``-m heli_lmi_ros.nodes.controller_node`` imports
the package of the working directory first.
"""

from __future__ import annotations

import argparse
import gc
import os
import statistics
import subprocess
import sys
import threading
import time
from importlib.util import find_spec

import numpy as np
from machine import cpu_model

from heli_lmi_ros.model.hover import INPUT_NAMES, STATE_NAMES
from heli_lmi_ros.pipeline import build_design, run_synthesis
from heli_lmi_ros.runtime.controller import OK, Controller
from heli_lmi_ros.settings import SPEC_BY_NAME, validate


def core(n: int = 20000) -> None:
    """Time ``n`` steps of the controller core with the default design's gains and print the figures.

    The default design is the loop that flies: its K weighs the actuator replica's states and its L
    several reference taps, so the core runs with that actuator model (as controller_node does);
    gains the core refused would time the no-gains shortcut instead, hence the check.
    """
    params = validate({})
    design = build_design(params)
    gains, _ = run_synthesis(design, arbitrary_references=False)
    dt = 1.0 / params["control_rate"]
    ctrl = Controller(design.model, dt, actuator=design.loop.actuator)
    if not ctrl.set_gains(gains.K, gains.L, design.system.tracked, gains.lags):
        raise RuntimeError(f"the core refused the default design's gains: {dict(ctrl.counters.rejected)}")
    rng = np.random.default_rng(0)
    xs = rng.normal(0, 0.01, (n, 11))
    lat = np.empty(n)
    for k in range(n):
        t0 = time.perf_counter_ns()
        ctrl.update_state(xs[k], k * dt)
        ctrl.update_reference(xs[k, :4])
        cmd = ctrl.step(k * dt)
        lat[k] = time.perf_counter_ns() - t0
    if cmd.status != OK:
        raise RuntimeError(f"the core's last command is {cmd.status}, not a computed one")
    print(
        f"| controller core: state + reference in, command out | - | - | {np.median(lat) / 1e3:.1f} µs | "
        f"{np.percentile(lat, 99) / 1e3:.1f} µs | - | - | {os.getloadavg()[0]:.1f} |"
    )


#: The floor: an rclpy node that only copies odom's u into a cmd message (no controller, no checks),
#: spun by the executor named by its first argument.
ECHO = """
import array, sys, rclpy
from nav_msgs.msg import Odometry
from std_msgs.msg import Float64MultiArray
from heli_lmi_ros import topics
from heli_lmi_ros.nodes.common import make_executor, qos
rclpy.init()
n = rclpy.create_node("echo", namespace=topics.DEFAULT_NAMESPACE)
pub = n.create_publisher(Float64MultiArray, topics.CMD.relative, qos(topics.CMD))
def cb(m):
    pub.publish(Float64MultiArray(data=array.array("d", [m.twist.twist.linear.x, 0.0, 0.0, 0.0])))
n.create_subscription(Odometry, topics.ODOM.relative, cb, qos(topics.ODOM))
ex = make_executor(sys.argv[1])
ex.add_node(n)
ex.spin()
"""

#: What :func:`node` measures: median s, p99 s, command rate Hz, late fraction, node CPU s per command.
Figures = tuple[float, float, float, float, float]

PUBLISHED_FROM = {"process": "a process of their own", "thread": "a thread of the measuring process"}

#: The state publisher of ``--publisher process``: odometry with u = k * 1e-7 at the rate of its
#: first argument, paced on CLOCK_MONOTONIC, until its standard input closes; then the send
#: times of k = 1, 2, ... go to its standard output as float64.
PUBLISHER = """
import array, sys, threading, time, numpy as np, rclpy
from heli_lmi_ros import topics
from heli_lmi_ros.nodes.common import FACTORY, qos
rclpy.init()
n = rclpy.create_node("bench_state_publisher")
pub = n.create_publisher(FACTORY.cls(topics.ODOM.msgtype), topics.ODOM.name, qos(topics.ODOM))
stop = threading.Event()
threading.Thread(target=lambda: (sys.stdin.read(), stop.set()), daemon=True).start()
sent = array.array("d")
x, period = np.zeros(11), 1.0 / float(sys.argv[1])
due = time.monotonic()
while not stop.is_set():
    x[0] = (len(sent) + 1) * 1e-7
    msg = FACTORY.odometry(x, time.time_ns())
    sent.append(time.monotonic())
    pub.publish(msg)
    due += period
    time.sleep(max(0.0, due - time.monotonic()))
sys.stdout.buffer.write(sent.tobytes())
sys.stdout.flush()
n.destroy_node()
rclpy.shutdown()
"""


def node(
    rate: float,
    trigger: str,
    executor: str,
    seconds: float = 10.0,
    fifo: int = 0,
    receiver: str = "single_threaded",
    publisher: str = "process",
    node_file: str | None = None,
) -> Figures:
    """(median s, p99 s, achieved command rate Hz, fraction of command gaps > 1.5 periods, node CPU s per command).

    The CPU time (user + system, all threads, from /proc) of the node's process over the measuring window
    is a figure the load of the machine moves far less than the latencies: what the node itself spends.

    ``trigger`` ``echo`` runs :data:`ECHO` instead of controller_node (``node_file``: that
    controller_node.py instead of the package's); ``receiver`` is the executor of this process,
    which receives the commands (its delay is part of the latency); ``publisher`` ``process`` or
    ``thread``: where the states are published from (module docstring).
    """
    import rclpy

    from heli_lmi_ros import topics
    from heli_lmi_ros.nodes.common import FACTORY, make_executor, qos

    args = {"control_rate": rate, "state_timeout": 1.0, "control_trigger": trigger, "executor": executor}
    chrt = ["chrt", "-f", str(fifo)] if fifo else []
    cmd = [*chrt, sys.executable]
    if trigger == "echo":
        cmd += ["-c", ECHO, executor]
    else:
        cmd += [node_file] if node_file else ["-m", "heli_lmi_ros.nodes.controller_node"]
        cmd += ["--ros-args"]
        for k, v in args.items():
            cmd += ["-p", f"{k}:={v}"]
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    rclpy.init()
    n = rclpy.create_node("bench_controller")
    tracked = ["u", "v", "w", "psi"]
    K = np.zeros((4, len(STATE_NAMES) + len(tracked)))
    K[0, 0] = 1.0
    names = [*STATE_NAMES, *(f"int_{t}" for t in tracked)]
    gains_pub = n.create_publisher(FACTORY.cls(topics.GAINS.msgtype), topics.GAINS.name, qos(topics.GAINS))
    gains_pub.publish(FACTORY.gains(K, np.zeros((4, len(tracked))), INPUT_NAMES, names, tracked))
    arrivals: list[tuple[float, int]] = []
    n.create_subscription(
        FACTORY.cls(topics.CMD.msgtype),
        topics.CMD.name,
        lambda m: arrivals.append((time.monotonic(), round(m.data[0] * 1e7))),
        qos(topics.CMD),
    )
    sent: dict[int, float] = {}
    stop = threading.Event()
    if publisher == "process":
        pub_proc = subprocess.Popen(
            [*chrt, sys.executable, "-c", PUBLISHER, str(rate)], stdin=subprocess.PIPE, stdout=subprocess.PIPE
        )
    else:
        odom_pub = n.create_publisher(FACTORY.cls(topics.ODOM.msgtype), topics.ODOM.name, qos(topics.ODOM))

        def publish_states() -> None:  # paced on CLOCK_MONOTONIC, not on an executor timer
            x, k, period = np.zeros(11), 0, 1.0 / rate
            due = time.monotonic()
            while not stop.is_set():
                k += 1
                x[0] = k * 1e-7
                msg = FACTORY.odometry(x, time.time_ns())
                sent[k] = time.monotonic()
                odom_pub.publish(msg)
                due += period
                time.sleep(max(0.0, due - time.monotonic()))

        pub_thread = threading.Thread(target=publish_states, daemon=True)
        pub_thread.start()
    # controller_node commands nothing until a reference for the gains' tracked states has come (volatile
    # QoS, accepted only after the gains): one every 0.1 s until the commands start
    ref_pub = n.create_publisher(FACTORY.cls(topics.REFERENCE.msgtype), topics.REFERENCE.name, qos(topics.REFERENCE))
    reference = FACTORY.vector_msg(np.zeros(len(tracked)), "reference", tracked)
    ex = make_executor(receiver)
    ex.add_node(n)
    end = next_ref = time.monotonic()
    end += 30.0
    while time.monotonic() < end and len(arrivals) < 100:  # discovery, gains, reference, the first commands
        if not arrivals and time.monotonic() >= next_ref:
            ref_pub.publish(reference)
            next_ref += 0.1
        ex.spin_once(timeout_sec=0.01)
    arrivals.clear()
    gc.freeze()  # the start-up heap (numpy, rclpy, the synthesis modules) is never scanned again
    gc.disable()  # and nothing is collected while measuring: the arrivals list is the only growth
    cpu_start = _cpu_seconds(proc.pid)
    t_start = time.monotonic()
    while time.monotonic() < t_start + seconds:
        ex.spin_once(timeout_sec=0.01)
    got = list(arrivals)
    cpu = _cpu_seconds(proc.pid) - cpu_start
    gc.enable()
    stop.set()
    if publisher == "process":
        out, _ = pub_proc.communicate(timeout=30)
        sent = dict(enumerate(np.frombuffer(out, dtype=np.float64).tolist(), start=1))
    else:
        pub_thread.join()
    proc.terminate()
    try:
        proc.wait(timeout=10)
    except subprocess.TimeoutExpired:  # seen under a load of 6 on 2 cores: the figures are in, so no hang
        proc.kill()
        proc.wait()
    ex.shutdown()
    n.destroy_node()
    rclpy.shutdown()
    lat = [t - sent[j] for t, j in got if j in sent]
    if not lat:
        raise RuntimeError(f"no commands from controller_node ({trigger}, {executor}, {rate} Hz)")
    gaps = np.diff([t for t, _ in got])
    late = float(np.mean(gaps > 1.5 / rate)) if gaps.size else 1.0
    return statistics.median(lat), float(np.percentile(lat, 99)), len(got) / seconds, late, cpu / len(got)


def spin_cost(spins: int = 2000, repeat: int = 7) -> None:
    """Print the CPU time of an idle ``spin_once`` (nothing ready) of controller_node and of bare nodes.

    The single-threaded executor builds a new wait set at every spin, in Python, from every entity of its
    nodes; rclpy's default QoS event handlers (two per publisher and subscription) are entities too.  Medians
    of ``repeat`` runs of ``spins`` spins, process CPU time (this process's DDS threads included).
    """
    import rclpy
    from rclpy.event_handler import PublisherEventCallbacks, SubscriptionEventCallbacks
    from rclpy.executors import SingleThreadedExecutor
    from std_msgs.msg import Float64MultiArray

    from heli_lmi_ros.nodes.controller_node import ControllerNode

    def bare(name: str, pairs: int, events: bool) -> rclpy.node.Node:
        n = rclpy.create_node(name, namespace="/bench_spin_cost")
        for i in range(pairs):  # the echo node's entities: a subscription and a publisher
            n.create_subscription(
                Float64MultiArray,
                f"s{i}",
                lambda m: None,
                10,
                event_callbacks=SubscriptionEventCallbacks(use_default_callbacks=events),
            )
            n.create_publisher(
                Float64MultiArray, f"p{i}", 10, event_callbacks=PublisherEventCallbacks(use_default_callbacks=events)
            )
        return n

    rclpy.init()
    nodes = [
        ("controller_node (the package's)", ControllerNode),
        ("bare node: 1 subscription, 1 publisher (the echo node's)", lambda: bare("echo", 1, True)),
        ("bare node: 4 subscriptions, 4 publishers", lambda: bare("four", 4, True)),
        ("bare node: 4 subscriptions, 4 publishers, no default QoS event handlers", lambda: bare("none", 4, False)),
    ]
    print("\n| node | waitables | CPU per idle spin_once |\n|---|---|---|")
    for label, make in nodes:
        node = make()
        ex = SingleThreadedExecutor()
        ex.add_node(node)
        for _ in range(200):
            ex.spin_once(timeout_sec=0)
        costs = []
        for _ in range(repeat):
            t0 = time.process_time()
            for _ in range(spins):
                ex.spin_once(timeout_sec=0)
            costs.append((time.process_time() - t0) / spins)
        print(f"| {label} | {len(list(node.waitables))} | {statistics.median(costs) * 1e6:.1f} µs |", flush=True)
        ex.shutdown()
        node.destroy_node()
    rclpy.shutdown()


def _cpu_seconds(pid: int) -> float:
    """User + system CPU time of process ``pid`` so far, s (``/proc/<pid>/stat`` fields 14 and 15)."""
    with open(f"/proc/{pid}/stat") as f:
        fields = f.read().rsplit(")", 1)[1].split()  # after the command name, which may hold spaces
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def main() -> None:
    """Run the benchmark with the command-line options and print its figures."""
    ap = argparse.ArgumentParser()
    ap.add_argument("--ros", action="store_true")
    ap.add_argument("--rates", type=float, nargs="+", default=[100.0, 250.0, 500.0, 1000.0])
    ap.add_argument("--seconds", type=float, default=10.0)
    ap.add_argument("--fifo", type=int, default=0, help="SCHED_FIFO priority of every process (0: normal)")
    triggers, executors = SPEC_BY_NAME["control_trigger"].choices, SPEC_BY_NAME["executor"].choices
    ap.add_argument("--triggers", nargs="+", choices=triggers, default=list(triggers))
    ap.add_argument("--executors", nargs="+", choices=executors, help="default: every one this rclpy has")
    ap.add_argument("--receiver", choices=executors, default="single_threaded", help="this process's executor")
    ap.add_argument(
        "--publisher", nargs="+", choices=("process", "thread"), default=["process"], help="where states come from"
    )
    ap.add_argument("--repeat", type=int, default=1, help="runs of every row, interleaved")
    ap.add_argument("--node-files", nargs="+", default=[], help="other controller_node.py versions to measure too")
    ap.add_argument("--no-echo", action="store_true", help="skip the echo rows")
    ap.add_argument("--spin-cost", action="store_true", help="only the CPU of an idle executor spin, per node")
    args = ap.parse_args()
    if args.spin_cost:
        print(f"machine: {cpu_model()}, {os.cpu_count()} CPUs; load average {os.getloadavg()[0]:.1f}")
        spin_cost()
        return
    wanted = {*(args.executors or ()), args.receiver}
    if args.ros and "events" in wanted and find_spec("rclpy.experimental") is None:
        ap.error("events executor: rclpy.experimental (EventsExecutor) is not in this rclpy")
    if args.fifo:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(args.fifo))  # inherited by the DDS threads
    load = ", ".join(f"{v:.1f}" for v in os.getloadavg())
    sched = f"SCHED_FIFO {args.fifo}" if args.fifo else "normal"
    print(
        f"load average at start: {load} on {os.cpu_count()} CPUs; scheduling: {sched}; receiver: {args.receiver}; "
        f"states published from: {' and '.join(PUBLISHED_FROM[p] for p in args.publisher)}"
    )
    print(
        "| measurement | control_trigger | executor | median | p99 | achieved rate, late periods "
        "| node CPU per command | load (1 min) |"
    )
    print("|---|---|---|---|---|---|---|---|")
    core()
    if not args.ros:
        return
    executors = list(args.executors or executors)
    if not args.executors and find_spec("rclpy.experimental") is None:
        executors.remove("events")
        print("\nrclpy.experimental (EventsExecutor) is not in this rclpy: the events executor is not measured.\n")
    for rate in args.rates:
        kinds = [] if args.no_echo else [("echo", executor, None) for executor in executors]
        kinds += [(t, e, f) for t in args.triggers for e in executors for f in [None, *args.node_files]]
        rows = [(*kind, publisher) for publisher in args.publisher for kind in kinds]
        runs: dict[tuple[str, str, str | None, str], list[Figures]] = {r: [] for r in rows}
        for _ in range(args.repeat):
            for row in rows:
                trigger, executor, node_file, publisher = row
                fig = node(rate, trigger, executor, args.seconds, args.fifo, args.receiver, publisher, node_file)
                runs[row].append(fig)
                med, p99, achieved, late, cpu = fig
                print(
                    f"| {_label(rate, row)} | {'-' if trigger == 'echo' else trigger} | {executor} | "
                    f"{med * 1e3:.2f} ms | {p99 * 1e3:.2f} ms | {achieved:.0f} Hz, {100 * late:.1f} % of periods > "
                    f"1.5 T | {cpu * 1e6:.0f} µs | {os.getloadavg()[0]:.1f} |",
                    flush=True,
                )
        if args.repeat > 1:
            print(f"\n{args.repeat} runs of each row at {rate:.0f} Hz (min / median / max over the runs):\n")
            print(
                "| measurement | control_trigger | executor | p99, ms | median, ms | rate, Hz | late periods, % "
                "| node CPU per command, µs |"
            )
            print("|---|---|---|---|---|---|---|---|")
            for row, figs in runs.items():
                trigger, executor = row[:2]
                med, p99, achieved, late, cpu = (np.array(c) for c in zip(*figs, strict=True))
                print(
                    f"| {_label(rate, row)} | {'-' if trigger == 'echo' else trigger} | {executor} | "
                    f"{_spread(p99 * 1e3, 2)} | {_spread(med * 1e3, 2)} | {_spread(achieved, 0)} | "
                    f"{_spread(late * 100, 1)} | {_spread(cpu * 1e6, 0)} |"
                )


def _spread(values: np.ndarray, digits: int) -> str:
    """``min / median / max`` of ``values`` with ``digits`` decimals."""
    return " / ".join(f"{v:.{digits}f}" for v in (values.min(), np.median(values), values.max()))


def _label(rate: float, row: tuple[str, str, str | None, str]) -> str:
    trigger, _, node_file, publisher = row
    source = f"states from {PUBLISHED_FROM[publisher]}"
    if trigger == "echo":
        return f"echo node at {rate:.0f} Hz (odom u -> cmd, nothing else): the rclpy + DDS floor; {source}"
    version = f" ({node_file})" if node_file else ""
    return f"controller_node{version} at {rate:.0f} Hz: state published -> command received; {source}"


if __name__ == "__main__":
    main()
