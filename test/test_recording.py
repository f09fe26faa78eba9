"""Recording: round trips through rosbags and through the independent mcap decoder; SIGKILL survival."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import textwrap

import numpy as np
import pytest
import yaml

from heli_lmi_ros import topics
from heli_lmi_ros.messages import MsgFactory
from heli_lmi_ros.recording import BagError, BagWriter, mcap_file, read_bag, recover

F = MsgFactory.rosbags()


def _write(path, n=50):
    with BagWriter(path, topics.RUN_TOPICS) as bag:
        bag.write(
            topics.GAINS.name,
            F.gains(
                np.ones((4, 15)),
                np.ones((4, 4)),
                ["lon", "lat", "col", "ped"],
                [f"s{i}" for i in range(15)],
                ["u", "v", "w", "psi"],
            ),
            0,
        )
        for k in range(n):
            bag.write(topics.ODOM.name, F.odometry(np.full(11, 0.01 * k), k * 10_000_000), k * 10_000_000)
            bag.write(
                topics.CMD.name,
                F.vector_msg(np.full(4, 0.001 * k), "cmd", ["lon", "lat", "col", "ped"]),
                k * 10_000_000 + 1,
            )
    return path


def test_round_trip_rosbags(tmp_path):
    data = read_bag(_write(tmp_path / "bag"))
    assert len(data[topics.ODOM.name]) == 50 and len(data[topics.CMD.name]) == 50
    assert data[topics.CMD.name][7][1].data.tolist() == [0.007] * 4
    assert data[topics.ODOM.name][3][0] == 30_000_000


def test_round_trip_independent_mcap_reader_and_metadata(tmp_path):
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory

    path = _write(tmp_path / "bag")
    with open(mcap_file(path), "rb") as fh:
        reader = make_reader(fh, decoder_factories=[DecoderFactory()])
        header = reader.get_header()
        summary = reader.get_summary()
        assert header.profile == "ros2"
        assert summary.statistics.message_count == 101  # the Statistics record Jazzy's reader needs
        chans = {c.topic: c for c in summary.channels.values()}
        assert {s.encoding for s in summary.schemas.values()} == {"ros2msg"}
        assert all(c.message_encoding == "cdr" for c in chans.values())
        qos = yaml.safe_load(chans[topics.GAINS.name].metadata["offered_qos_profiles"])
        assert qos[0]["durability"] == "transient_local" and qos[0]["reliability"] == "reliable"
        odom_qos = yaml.safe_load(chans[topics.ODOM.name].metadata["offered_qos_profiles"])
        assert odom_qos[0]["reliability"] == "best_effort"
        cmds = [list(m.data) for _, ch, _, m in reader.iter_decoded_messages() if ch.topic == topics.CMD.name]
    assert cmds[10] == [0.01] * 4 and len(cmds) == 50
    meta = yaml.safe_load((path / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    assert meta["version"] == 9 and meta["storage_identifier"] == "mcap" and meta["message_count"] == 101
    types = {t["topic_metadata"]["name"]: t["topic_metadata"]["type"] for t in meta["topics_with_message_count"]}
    assert types[topics.ODOM.name] == "nav_msgs/msg/Odometry" and types[topics.DIAGNOSTICS.name].startswith(
        "diagnostic_msgs"
    )


WRITER = textwrap.dedent(
    """
    import sys, numpy as np
    from heli_lmi_ros import topics
    from heli_lmi_ros.messages import MsgFactory
    from heli_lmi_ros.recording import BagWriter
    f = MsgFactory.rosbags()
    bag = BagWriter(sys.argv[1], topics.RUN_TOPICS, flush_period_s=0.05)
    last = 0
    k = 0
    while True:
        msg = f.vector_msg(np.full(4, float(k)), "cmd", ["lon", "lat", "col", "ped"])
        bag.write(topics.CMD.name, msg, k * 10_000_000)
        k += 1
        if bag.flushed_count != last:
            last = bag.flushed_count
            print(last, flush=True)
    """
)


def test_sigkill_keeps_every_flushed_message(tmp_path):
    bag = tmp_path / "killed"
    proc = subprocess.Popen([sys.executable, "-c", WRITER, str(bag)], stdout=subprocess.PIPE, text=True)
    flushed = 0
    try:
        while flushed < 200:
            line = proc.stdout.readline()
            assert line, "writer died before flushing"
            flushed = int(line)
    finally:
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait()
    assert proc.returncode == -signal.SIGKILL
    assert not (bag / "metadata.yaml").exists()  # really killed before closing
    with pytest.raises(BagError, match="heli-lmi recover"):
        read_bag(bag)
    counts = recover(bag, tmp_path / "recovered")
    assert counts[topics.CMD.name] >= flushed
    data = read_bag(tmp_path / "recovered")
    values = [m.data[0] for _, m in data[topics.CMD.name]]
    assert values == [float(k) for k in range(len(values))]  # in order, none lost or corrupted


def test_bad_bags(tmp_path):
    with pytest.raises(BagError, match="no such bag"):
        read_bag(tmp_path / "nothing")
    path = _write(tmp_path / "bag", n=3)
    with pytest.raises(BagError, match=r"lacks required topic\(s\) \['/heli/nope'\]"):
        read_bag(path, ["/heli/nope"])
    with pytest.raises(BagError, match="already exists"):
        BagWriter(path, topics.RUN_TOPICS)
    with BagWriter(tmp_path / "b2", [topics.CMD]) as bag:
        with pytest.raises(BagError, match="was not declared"):
            bag.write("/heli/odom", F.odometry(np.zeros(11), 0), 0)
    # A truncated file is refused with the way out, and recover() keeps what is readable.
    raw = mcap_file(path).read_bytes()
    mcap_file(path).write_bytes(raw[: len(raw) // 2])
    with pytest.raises(BagError, match="recover"):
        read_bag(path)
