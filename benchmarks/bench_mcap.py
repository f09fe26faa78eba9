"""MCAP write and read throughput: heli_lmi_ros.bag.recording (rosbags) against mcap-ros2-support, same messages.

Run: python benchmarks/bench_mcap.py [--messages N]
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

import numpy as np

from heli_lmi_ros import topics
from heli_lmi_ros.bag.messages import MsgFactory
from heli_lmi_ros.bag.recording import TYPESTORE, BagWriter, mcap_file, read_bag


def _messages(n: int) -> list[tuple[str, object, int]]:
    f = MsgFactory.rosbags()
    rng = np.random.default_rng(0)
    out = []
    for k in range(n // 2):
        x = rng.normal(0, 0.1, 11)
        out.append((topics.ODOM.name, f.odometry(x, k * 2_000_000), k * 2_000_000))
        out.append((topics.CMD.name, f.vector_msg(x[:4], "cmd", ["lon", "lat", "col", "ped"]), k * 2_000_000 + 1))
    return out


def main() -> None:
    """Run the benchmark with the command-line options and print its figures."""
    ap = argparse.ArgumentParser()
    ap.add_argument("--messages", type=int, default=40000)
    args = ap.parse_args()
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory
    from mcap_ros2.writer import Writer as Ros2Writer

    msgtypes = {t.name: t.msgtype for t in (topics.ODOM, topics.CMD)}
    msgs = _messages(args.messages)
    n = len(msgs)
    with tempfile.TemporaryDirectory() as d:
        d = Path(d)
        t0 = time.perf_counter()
        with BagWriter(d / "ours", [topics.ODOM, topics.CMD]) as bag:
            for topic, m, t in msgs:
                bag.write(topic, m, t)
        w_ours = n / (time.perf_counter() - t0)

        schemas = {}
        t0 = time.perf_counter()
        with open(d / "ref.mcap", "wb") as fh:
            w = Ros2Writer(fh)
            for topic, m, t in msgs:
                msgtype = msgtypes[topic]
                if msgtype not in schemas:
                    text, _ = TYPESTORE.generate_msgdef(msgtype, ros_version=2)
                    schemas[msgtype] = w.register_msgdef(msgtype, text)
                w.write_message(topic, schemas[msgtype], _as_dict(m), log_time=t, publish_time=t)
            w.finish()
        w_ref = n / (time.perf_counter() - t0)

        t0 = time.perf_counter()
        count = sum(len(v) for v in read_bag(d / "ours").values())
        r_ours = count / (time.perf_counter() - t0)
        t0 = time.perf_counter()
        with open(mcap_file(d / "ours"), "rb") as fh:
            count2 = sum(1 for _ in make_reader(fh, decoder_factories=[DecoderFactory()]).iter_decoded_messages())
        r_ref = count2 / (time.perf_counter() - t0)
    assert count == count2 == n
    print(f"| operation ({n} messages: half Odometry, half Float64MultiArray) | messages/s |")
    print("|---|---|")
    print(f"| write, heli_lmi_ros BagWriter (rosbags CDR, rosbag2 bag + metadata) | {w_ours:,.0f} |")
    print(f"| write, mcap-ros2-support Writer (dict messages) | {w_ref:,.0f} |")
    print(f"| read + decode, heli_lmi_ros read_bag (rosbags AnyReader) | {r_ours:,.0f} |")
    print(f"| read + decode, mcap + mcap-ros2-support decoder | {r_ref:,.0f} |")


def _as_dict(m: object) -> object:
    """Convert a rosbags message to the nested dicts mcap-ros2-support serialises."""
    if hasattr(m, "__dataclass_fields__"):
        return {k: _as_dict(getattr(m, k)) for k in m.__dataclass_fields__ if k != "__msgtype__"}
    if isinstance(m, np.ndarray):
        return m.tolist()
    if isinstance(m, list):
        return [_as_dict(v) for v in m]
    return m


if __name__ == "__main__":
    main()
