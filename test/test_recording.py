"""Recording: round trips through rosbags and through the independent mcap decoder; SIGKILL survival."""

from __future__ import annotations

import errno
import os
import re
import shlex
import signal
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest
import yaml
from rosbags.rosbag2 import StoragePlugin

from heli_lmi_ros import topics
from heli_lmi_ros.bag.messages import MsgFactory
from heli_lmi_ros.bag.recording import (
    TYPESTORE,
    BagError,
    BagWriter,
    mcap_file,
    qos_of,
    read_bag,
    recover,
    recovered_name,
)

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

    DecoderFactory = pytest.importorskip(
        "mcap_ros2.decoder", reason="mcap-ros2-support is a test-only dependency (pip install .[test])"
    ).DecoderFactory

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
    assert meta["ros_distro"] == "jazzy"
    assert meta["version"] == 9 and meta["storage_identifier"] == "mcap" and meta["message_count"] == 101
    types = {t["topic_metadata"]["name"]: t["topic_metadata"]["type"] for t in meta["topics_with_message_count"]}
    assert types[topics.ODOM.name] == "nav_msgs/msg/Odometry" and types[topics.DIAGNOSTICS.name].startswith(
        "diagnostic_msgs"
    )


WRITER = textwrap.dedent(
    """
    import sys, numpy as np
    from heli_lmi_ros import topics
    from heli_lmi_ros.bag.messages import MsgFactory
    from heli_lmi_ros.bag.recording import BagWriter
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
    rep = recover(bag, tmp_path / "recovered")
    assert rep.counts[topics.CMD.name] >= flushed and not rep.complete
    data = read_bag(tmp_path / "recovered")
    values = [m.data[0] for _, m in data[topics.CMD.name]]
    assert values == [float(k) for k in range(len(values))]  # in order, none lost or corrupted
    assert rep.last_time_ns == (len(values) - 1) * 10_000_000
    assert 0 <= rep.bytes_lost < rep.bytes_total == mcap_file(bag).stat().st_size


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


def test_the_recover_hint_is_a_command_that_works(tmp_path, capsys):
    from heli_lmi_ros.cli import main

    path = _write(tmp_path / "bag", n=2000)
    raw = mcap_file(path).read_bytes()
    mcap_file(path).write_bytes(raw[: len(raw) * 3 // 4])
    with pytest.raises(BagError) as exc:
        read_bag(path)
    hint = re.search(r"run '(heli-lmi recover [^']+)'", str(exc.value)).group(1)
    assert main(shlex.split(hint)[1:]) == 0
    out = capsys.readouterr().out
    assert "lost: the last" in out and "recovered" in out
    assert len(read_bag(tmp_path / "bag_recovered")[topics.CMD.name]) > 0


def test_a_recovered_bag_keeps_every_message_qos_and_time(tmp_path):
    src = _write(tmp_path / "bag", n=30)
    rep = recover(src, tmp_path / "rec")
    assert rep.complete and rep.bytes_lost == 0 and rep.bytes_read == rep.bytes_total
    assert rep.counts == {topics.GAINS.name: 1, topics.ODOM.name: 30, topics.CMD.name: 30}
    assert rep.last_time_ns == 29 * 10_000_000 + 1

    def qos_and_meta(bag):
        meta = yaml.safe_load((bag / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
        return meta["ros_distro"], {
            t["topic_metadata"]["name"]: (t["topic_metadata"]["offered_qos_profiles"], t["message_count"])
            for t in meta["topics_with_message_count"]
            if t["message_count"]
        }

    assert qos_and_meta(tmp_path / "rec") == qos_and_meta(src)  # QoS (latched gains, best-effort odom) kept
    a, b = read_bag(src), read_bag(tmp_path / "rec")
    for topic in b:
        assert [t for t, _ in a[topic]] == [t for t, _ in b[topic]]
    assert [m.data.tolist() for _, m in a[topics.CMD.name]] == [m.data.tolist() for _, m in b[topics.CMD.name]]


@pytest.mark.parametrize(
    ("content", "needle"),
    [
        (b"", "not an MCAP file (empty;"),
        (b"hello, not a bag\n", "not an MCAP file (starts with b'hello, n'"),
        (bytes(range(256)) * 8, "not an MCAP file (starts with b'\\x00\\x01"),
        (b"\x89MCAP0\r\n", "no complete message to recover (8 bytes)"),
    ],
)
def test_recover_refuses_what_is_not_a_recording(tmp_path, content, needle):
    src = tmp_path / "x.mcap"
    src.write_bytes(content)
    with pytest.raises(BagError) as exc:
        recover(src, tmp_path / "out")
    assert needle in str(exc.value) and "\n" not in str(exc.value)
    assert not (tmp_path / "out").exists()  # nothing partial


def test_recover_into_an_unwritable_place_leaves_nothing(tmp_path):
    src = _write(tmp_path / "bag", n=3)
    (tmp_path / "file").write_text("x")
    for dst in (tmp_path / "file" / "rec", Path("/proc/heli_lmi_rec")):
        with pytest.raises(BagError, match=rf"^{re.escape(str(dst))}: cannot create the bag \("):
            recover(src, dst)
        assert not dst.exists()
    with pytest.raises(BagError, match="already exists"):
        recover(src, src)


def test_a_write_failure_after_the_start_leaves_nothing(tmp_path, monkeypatch):
    """A disk that fills up mid-recovery: one-line error, no half bag."""
    src = _write(tmp_path / "bag", n=3)
    from rosbags.rosbag2 import Writer

    def full(*_args):
        raise OSError(errno.ENOSPC, "No space left on device")

    monkeypatch.setattr(Writer, "write", full)
    with pytest.raises(BagError, match=r"cannot write the recovered bag \(No space left on device\); nothing was kept"):
        recover(src, tmp_path / "rec")
    assert not (tmp_path / "rec").exists()


def test_bag_writer_refuses_an_existing_path_as_bad_input(tmp_path):
    """The recorder node exits 2 with one line (ConfigError) rather than a traceback when bag_path exists."""
    from heli_lmi_ros.errors import ConfigError

    (tmp_path / "b").mkdir()
    with pytest.raises(ConfigError, match=r"already exists \(a bag is never overwritten\)"):
        BagWriter(tmp_path / "b", topics.RUN_TOPICS)
    (tmp_path / "f").write_text("x")
    with pytest.raises(ConfigError, match="cannot create the bag"):
        BagWriter(tmp_path / "f" / "b", topics.RUN_TOPICS)


def test_the_private_rosbags_api_the_writer_relies_on_is_there(tmp_path):
    """Fails loudly when a rosbags release drops the internals recording.py uses (setup.py pins the range)."""
    from rosbags.rosbag2 import Writer
    from rosbags.rosbag2.metadata import parse_qos

    w = Writer(tmp_path / "b", version=9, storage_plugin=StoragePlugin.MCAP)
    w.open()
    w.add_connection(
        topics.GAINS.name, topics.GAINS.msgtype, typestore=TYPESTORE, offered_qos_profiles=[qos_of(topics.GAINS)]
    )
    storage = w.storage
    assert hasattr(storage.chunk, "msgs") and callable(storage.close_chunk) and storage.bio.fileno() >= 0
    w.close()
    assert "ros_distro: rosbags" in (tmp_path / "b" / "metadata.yaml").read_text()  # what _close_writer replaces
    from mcap.reader import make_reader

    with open(tmp_path / "b" / "b.mcap", "rb") as fh:
        (channel,) = make_reader(fh).get_summary().channels.values()
    assert parse_qos(channel.metadata["offered_qos_profiles"]) == [qos_of(topics.GAINS)]


def test_reading_a_file_that_is_no_mcap_says_so(tmp_path):
    (tmp_path / "notes.mcap").write_text("hello\n")
    with pytest.raises(BagError, match=r"notes.mcap: not an MCAP file \(starts with b'hello\\n'"):
        read_bag(tmp_path / "notes.mcap")
    with pytest.raises(BagError, match="not an MCAP file"):
        read_bag(tmp_path)  # a directory holding it


@pytest.mark.parametrize(
    ("given", "expected"), [("bag", "bag_recovered"), ("bag/bag.mcap", "bag/bag_recovered"), (".", "../w_recovered")]
)
def test_recovered_name_is_beside_the_bag(tmp_path, monkeypatch, given, expected):
    (tmp_path / "w" / "bag").mkdir(parents=True)
    (tmp_path / "w" / "bag" / "bag.mcap").write_bytes(b"")
    monkeypatch.chdir(tmp_path / "w")
    assert recovered_name(Path(given)).resolve() == (tmp_path / "w" / expected).resolve()


def test_writer_counts_and_flushes_on_the_message_clock(tmp_path):
    """A flush (chunk closed, file synced) each time flush_period of message time has passed since the last one."""
    msg = F.vector_msg(np.zeros(4), "cmd", ["lon", "lat", "col", "ped"])
    bag = BagWriter(tmp_path / "b", [topics.CMD], flush_period_s=0.1)
    flushed = []
    for t in (0.0, 0.05, 0.1, 0.15, 0.199, 0.2, 0.35):
        bag.write(topics.CMD.name, msg, round(t * 1e9))
        flushed.append(bag.flushed_count)
    assert bag.count == 7
    assert flushed == [0, 0, 3, 3, 3, 6, 7]  # at exactly one period: flushed; in between: not
    bag.close()
    assert len(read_bag(tmp_path / "b")[topics.CMD.name]) == 7


def test_mcap_file_messages(tmp_path):
    with pytest.raises(BagError) as exc:
        mcap_file(tmp_path / "none")
    assert str(exc.value) == f"{tmp_path / 'none'}: no such bag"
    with pytest.raises(BagError) as exc:
        mcap_file(tmp_path)
    assert str(exc.value) == f"{tmp_path}: no .mcap file (is it a bag directory?)"


def test_recovered_name_of_a_directory_with_a_dot(tmp_path):
    (tmp_path / "run.v2").mkdir()
    assert recovered_name(tmp_path / "run.v2") == tmp_path / "run.v2_recovered"


def test_recover_reports_the_largest_time_stamp_and_its_source(tmp_path):
    msg = F.vector_msg(np.zeros(4), "cmd", ["lon", "lat", "col", "ped"])
    with BagWriter(tmp_path / "b", [topics.CMD]) as bag:
        for t in (2_000_000_000, 1_000_000_000, 1_500_000_000):  # receive order is not time order
            bag.write(topics.CMD.name, msg, t)
    rep = recover(tmp_path / "b", tmp_path / "r")
    assert rep.last_time_ns == 2_000_000_000 and rep.source == mcap_file(tmp_path / "b") and rep.messages == 3


def test_recover_a_foreign_mcap_whose_channel_has_no_qos(tmp_path):
    """An MCAP from another writer (no offered_qos_profiles metadata) is recovered with an empty QoS list."""
    from mcap.writer import Writer as McapWriter

    text, _ = TYPESTORE.generate_msgdef(topics.CMD.msgtype, ros_version=2)
    raw = TYPESTORE.serialize_cdr(F.vector_msg(np.ones(4), "cmd", ["lon", "lat", "col", "ped"]), topics.CMD.msgtype)
    with open(tmp_path / "f.mcap", "wb") as fh:
        w = McapWriter(fh)
        w.start(profile="ros2")
        schema = w.register_schema(topics.CMD.msgtype, "ros2msg", text.encode())
        channel = w.register_channel(topics.CMD.name, "cdr", schema)
        for k in range(3):
            w.add_message(channel, log_time=k, data=raw, publish_time=k)
        w.finish()
    rep = recover(tmp_path / "f.mcap", tmp_path / "r")
    assert rep.counts == {topics.CMD.name: 3} and rep.complete
    meta = yaml.safe_load((tmp_path / "r" / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    assert meta["topics_with_message_count"][0]["topic_metadata"]["offered_qos_profiles"] == []
    assert read_bag(tmp_path / "r")[topics.CMD.name][2][1].data.tolist() == [1.0] * 4


def test_offered_qos_per_topic_as_rosbag2_records_it():
    from rosbags.interfaces import QosDurability, QosHistory, QosReliability

    for spec in topics.RUN_TOPICS:
        q = qos_of(spec)
        assert (
            q.history == QosHistory.KEEP_LAST and q.depth == spec.depth and q.avoid_ros_namespace_conventions is False
        )
        assert q.reliability == (QosReliability.RELIABLE if spec.reliable else QosReliability.BEST_EFFORT)
        assert q.durability == (QosDurability.TRANSIENT_LOCAL if spec.transient_local else QosDurability.VOLATILE)


def test_read_bag_returns_the_required_and_the_present_optional_topics(tmp_path):
    path = _write(tmp_path / "bag", n=4)
    data = read_bag(path, [topics.CMD.name], optional=[topics.ODOM.name, topics.FLAPPING.name])
    assert set(data) == {topics.CMD.name, topics.ODOM.name} and len(data[topics.CMD.name]) == 4
    assert set(read_bag(path, [topics.GAINS.name])) == {topics.GAINS.name}


def test_the_default_flush_period_is_one_second(tmp_path):
    with BagWriter(tmp_path / "b", [topics.CMD]) as bag:
        assert bag.flush_period_ns == 1_000_000_000 and bag.count == 0 and bag.flushed_count == 0


def test_unreadable_bag_message_names_the_reader_error(tmp_path):
    path = _write(tmp_path / "bag", n=50)
    raw = mcap_file(path).read_bytes()
    mcap_file(path).write_bytes(raw[: len(raw) // 2])
    (path / "metadata.yaml").unlink()
    with pytest.raises(BagError) as exc:
        read_bag(path)
    assert re.search(r"cannot read bag \([A-Z]\w+: ", str(exc.value)) and "NoneType" not in str(exc.value)


def test_a_rosbags_metadata_layout_change_fails_loudly(tmp_path, monkeypatch):
    from rosbags.rosbag2 import Writer

    close = Writer.close

    def other_layout(self):
        close(self)
        self.metapath.write_text(self.metapath.read_text().replace("ros_distro: rosbags", "distro: rosbags"))

    monkeypatch.setattr(Writer, "close", other_layout)
    bag = BagWriter(tmp_path / "b", [topics.CMD])
    with pytest.raises(BagError) as exc:
        bag.close()
    assert str(exc.value) == (
        f"{tmp_path / 'b' / 'metadata.yaml'}: no 'ros_distro: rosbags' line to set"
        " (rosbags changed its metadata layout)"
    )
