"""rosbag2 MCAP recording and reading, without ROS (rosbags, typestore ROS2_JAZZY).

A bag is a directory ``DIR`` holding ``DIR.mcap`` ... as rosbag2 lays it out:
``<bag>/<bag>.mcap`` plus ``metadata.yaml`` (version 9, ros2 profile, ros2msg schemas, cdr
messages, the Statistics record, ``offered_qos_profiles`` per topic).

Bags say ``ros_distro: jazzy`` (rosbags writes its own name there): they hold Jazzy's message
definitions (typestore ROS2_JAZZY) and are what a Jazzy ``ros2 bag record`` would write.

Crash safety: rosbags keeps the open chunk in memory until it reaches 1 MiB.  The
:class:`BagWriter` closes the chunk and flushes the file every ``flush_period_s`` of message
time (and fsyncs it), so a process killed with SIGKILL leaves a file whose every complete
chunk is readable.  Such a file has no summary and the directory no ``metadata.yaml``;
:func:`recover` (``heli-lmi recover BAG OUT``) rebuilds a complete bag from it.

Private rosbags API: the durable flush uses ``Writer.storage`` (rosbags' McapWriter) and its
``chunk``, ``close_chunk()`` and ``bio``; :func:`recover` uses ``rosbags.rosbag2.metadata.parse_qos``.
setup.py pins rosbags to the tested minor release and test_recording checks these names exist.
"""

from __future__ import annotations

import os
import re
import shutil
from collections import defaultdict
from collections.abc import Iterable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from rosbags.interfaces import Qos, QosDurability, QosHistory, QosLiveliness, QosReliability, QosTime
from rosbags.rosbag2 import StoragePlugin, Writer

from heli_lmi_ros.bag.messages import jazzy_typestore
from heli_lmi_ros.errors import ConfigError
from heli_lmi_ros.topics import TopicSpec

TYPESTORE = jazzy_typestore()
ROS_DISTRO = "jazzy"  # of TYPESTORE's message definitions
MCAP_MAGIC = b"\x89MCAP0\r\n"
# rosbag2's encoding of an unset (infinite) QoS duration.
_INFINITE = QosTime(sec=9223372036, nsec=854775807)


class BagError(ConfigError):
    """A bag is missing, unreadable, lacks a required topic or cannot be written (the message says which).

    A bad input like a bad parameter: exit status 2 in the CLI and in the nodes.
    """


def _open_writer(path: Path) -> Writer:
    """Open a new rosbags MCAP writer at ``path`` (a new directory), or BagError in one line."""
    if path.exists() or path.is_symlink():
        raise BagError(f"{path}: already exists (a bag is never overwritten); choose a new path")
    writer = Writer(path, version=9, storage_plugin=StoragePlugin.MCAP)
    try:
        writer.open()
    except OSError as exc:
        shutil.rmtree(path, ignore_errors=True)
        raise BagError(f"{path}: cannot create the bag ({exc.strerror or exc})") from None
    return writer


def _close_writer(writer: Writer) -> None:
    """Close (summary, statistics, metadata.yaml) and record the ROS distribution in metadata.yaml."""
    writer.close()
    meta = writer.metapath
    text, n = re.subn(r"^(\s*ros_distro:) rosbags$", rf"\1 {ROS_DISTRO}", meta.read_text("utf-8"), flags=re.M)
    if n != 1:
        raise BagError(f"{meta}: no 'ros_distro: rosbags' line to set (rosbags changed its metadata layout)")
    tmp = meta.with_suffix(".yaml.tmp")
    tmp.write_text(text, "utf-8")
    tmp.replace(meta)


def qos_of(spec: TopicSpec) -> Qos:
    """Return the offered QoS of a topic, as rosbag2 records it."""
    return Qos(
        history=QosHistory.KEEP_LAST,
        depth=spec.depth,
        reliability=QosReliability.RELIABLE if spec.reliable else QosReliability.BEST_EFFORT,
        durability=QosDurability.TRANSIENT_LOCAL if spec.transient_local else QosDurability.VOLATILE,
        deadline=_INFINITE,
        lifespan=_INFINITE,
        liveliness=QosLiveliness.AUTOMATIC,
        liveliness_lease_duration=_INFINITE,
        avoid_ros_namespace_conventions=False,
    )


class BagWriter:
    """Write messages (rosbags classes) of the given topics to a new rosbag2 MCAP bag.

    Parameters
    ----------
    path : path
        Bag directory; must not exist.
    topics : iterable of TopicSpec
    flush_period_s : float
        Close the chunk and flush to disk after this much message time, s.
    """

    def __init__(self, path: str | Path, topics: Iterable[TopicSpec], flush_period_s: float = 1.0) -> None:
        self.path = Path(path)
        self.writer = _open_writer(self.path)
        self.connections = {
            t.name: self.writer.add_connection(t.name, t.msgtype, typestore=TYPESTORE, offered_qos_profiles=[qos_of(t)])
            for t in topics
        }
        self.flush_period_ns = int(flush_period_s * 1e9)
        self._last_flush_ns: int | None = None
        self.count = 0
        self.flushed_count = 0  # messages certainly on disk

    def write(self, topic: str, msg: Any, t_ns: int) -> None:
        """Serialise a rosbags message to CDR and write it at receive time ``t_ns``."""
        conn = self._connection(topic)
        self.write_raw(topic, TYPESTORE.serialize_cdr(msg, conn.msgtype), t_ns)

    def write_raw(self, topic: str, data: bytes | memoryview, t_ns: int) -> None:
        """Write an already serialised CDR message (what an rclpy ``raw=True`` subscription gives)."""
        self.writer.write(self._connection(topic), t_ns, data)
        self.count += 1
        if self._last_flush_ns is None:
            self._last_flush_ns = t_ns
        elif t_ns - self._last_flush_ns >= self.flush_period_ns:
            self.flush()
            self._last_flush_ns = t_ns

    def _connection(self, topic: str) -> Any:
        conn = self.connections.get(topic)
        if conn is None:
            raise BagError(f"topic {topic!r} was not declared for this bag; declared: {sorted(self.connections)}")
        return conn

    def flush(self) -> None:
        """Close the open chunk (if any) and push the file to disk."""
        storage = self.writer.storage  # rosbags' McapWriter: chunk API used for durability
        if storage.chunk.msgs:  # a chunk without messages has no message index: Jazzy's player refuses it
            storage.close_chunk()
        storage.bio.flush()
        os.fsync(storage.bio.fileno())
        self.flushed_count = self.count

    def close(self) -> None:
        """Write the summary, statistics and metadata.yaml."""
        _close_writer(self.writer)

    def __enter__(self) -> BagWriter:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def mcap_file(path: str | Path) -> Path:
    """Find the .mcap file of a bag directory (or the file itself)."""
    path = Path(path)
    if path.is_file():
        return path
    if not path.exists():
        raise BagError(f"{path}: no such bag")
    files = sorted(path.glob("*.mcap"))
    if not files:
        raise BagError(f"{path}: no .mcap file (is it a bag directory?)")
    return files[0]


def read_bag(
    path: str | Path, topics: Iterable[str] | None = None, optional: Iterable[str] = ()
) -> dict[str, list[tuple[int, Any]]]:
    """Messages of a complete bag, per topic, as ``(receive time ns, rosbags message)``.

    ``topics`` are required (all topics when None); ``optional`` ones are read if present.

    Raises
    ------
    BagError
        Unreadable, truncated (use :func:`recover`) or missing a requested topic.
    """
    from rosbags.highlevel import AnyReader

    path = Path(path)
    if not path.exists():
        raise BagError(f"{path}: no such bag")
    mcaps = [path] if path.is_file() else sorted(path.glob("*.mcap"))
    if mcaps:
        check_mcap(mcaps[0])  # not a recording at all: say so rather than suggest recovering it
    required = None if topics is None else set(topics)
    out: dict[str, list[tuple[int, Any]]] = defaultdict(list)
    try:
        with AnyReader([path], default_typestore=TYPESTORE) as reader:
            present = {c.topic for c in reader.connections}
            missing = sorted((required or set()) - present)
            if missing:
                raise BagError(f"{path}: bag lacks required topic(s) {missing}; it has {sorted(present)}")
            wanted = None if required is None else required | set(optional)
            conns = [c for c in reader.connections if wanted is None or c.topic in wanted]
            for conn, t_ns, raw in reader.messages(connections=conns):
                out[conn.topic].append((t_ns, reader.deserialize(raw, conn.msgtype)))
    except BagError:
        raise
    except Exception as exc:  # noqa: BLE001 - every reader failure becomes one clear error
        raise BagError(
            f"{path}: cannot read bag ({type(exc).__name__}: {exc}); if the recording was killed, "
            f"run 'heli-lmi recover {path} {recovered_name(path)}'"
        ) from None
    return dict(out)


def recovered_name(path: Path) -> Path:
    """Name a default destination for :func:`recover`: ``<bag>_recovered`` beside the bag."""
    path = Path(path)
    if not (path.name if path.is_dir() else path.stem):  # '.', '..': name it after the resolved directory
        path = path.resolve()
    return path.with_name((path.name if path.is_dir() else path.stem) + "_recovered")


@dataclass(frozen=True)
class Recovery:
    """What :func:`recover` kept and what it could not.

    Attributes
    ----------
    source : Path
        The .mcap file read.
    counts : dict[str, int]
        Messages recovered per topic.
    last_time_ns : int or None
        Largest receive time stamp recovered, ns (None: no message).
    bytes_total, bytes_read : int
        Size of the source file, and the bytes of it in complete records (all recovered).
    complete : bool
        The source ended with its footer (nothing lost).
    """

    source: Path
    counts: dict[str, int]
    last_time_ns: int | None
    bytes_total: int
    bytes_read: int
    complete: bool

    @property
    def messages(self) -> int:
        """Number of messages recovered, all topics."""
        return sum(self.counts.values())

    @property
    def bytes_lost(self) -> int:
        """Bytes of the input not read into complete records."""
        return self.bytes_total - self.bytes_read


class CompleteRecords:
    """Messages of every complete record of a (possibly truncated) MCAP file, and how far they reach."""

    def __init__(self, path: Path) -> None:
        self.path = path
        self.bytes_read = 0
        self.complete = False

    def __iter__(self) -> Iterator[tuple[str, str, str, Any, int]]:
        """Yield ``(topic, msgtype, offered_qos_profiles yaml, raw cdr bytes, log_time ns)`` in file order.

        Stops at the first incomplete record; ``bytes_read`` is then the end of the last complete one.
        """
        from mcap.records import Channel, Footer, Message, Schema
        from mcap.stream_reader import StreamReader

        schemas: dict[int, str] = {}
        channels: dict[int, tuple[str, str, str]] = {}
        with open(self.path, "rb") as fh:
            reader = StreamReader(fh, skip_magic=False, emit_chunks=False)
            records = iter(reader.records)
            while True:
                try:
                    record = next(records)
                except StopIteration:
                    return
                except Exception:  # noqa: BLE001 - whatever the reader raises on a cut record, the scan ends there
                    return
                if isinstance(record, Schema):
                    schemas[record.id] = record.name
                elif isinstance(record, Channel):
                    qos = record.metadata.get("offered_qos_profiles", "")
                    channels[record.id] = (record.topic, schemas.get(record.schema_id, ""), qos)
                elif isinstance(record, Message) and record.channel_id in channels:
                    topic, msgtype, qos = channels[record.channel_id]
                    yield topic, msgtype, qos, record.data, record.log_time
                elif isinstance(record, Footer):
                    self.complete = True
                self.bytes_read = fh.tell() + 8 * self.complete  # the closing magic follows the footer


def check_mcap(path: Path) -> None:
    """Refuse a file that does not start with the MCAP magic (one line, naming what it holds)."""
    with open(path, "rb") as fh:
        head = fh.read(len(MCAP_MAGIC))
    if head != MCAP_MAGIC:
        what = "empty" if not head else f"starts with {head!r}"
        raise BagError(f"{path}: not an MCAP file ({what}; an MCAP file starts with {MCAP_MAGIC!r})")


def recover(src: str | Path, dst: str | Path) -> Recovery:
    """Rebuild a complete bag ``dst`` from the readable chunks of a killed recording ``src``.

    Returns
    -------
    Recovery
        Messages recovered per topic, the last time stamp, and the bytes that could not be read.

    Raises
    ------
    BagError
        ``src`` is not an MCAP file or holds no complete message; ``dst`` exists or cannot be
        written (nothing is left at ``dst`` then).
    """
    from rosbags.rosbag2.metadata import parse_qos  # type: ignore[attr-defined]  # private: pinned in setup.py

    source = mcap_file(src)
    check_mcap(source)
    dst = Path(dst)
    writer = _open_writer(dst)
    counts: dict[str, int] = defaultdict(int)
    conns: dict[str, Any] = {}
    last: int | None = None
    scan = CompleteRecords(source)
    try:
        for topic, msgtype, qos, raw, t_ns in scan:
            if topic not in conns:
                conns[topic] = writer.add_connection(
                    topic, msgtype, typestore=TYPESTORE, offered_qos_profiles=parse_qos(qos) if qos else []
                )
            writer.write(conns[topic], t_ns, raw)
            counts[topic] += 1
            last = t_ns if last is None else max(last, t_ns)
        if not counts:
            raise BagError(f"{source}: no complete message to recover ({source.stat().st_size} bytes)")
        _close_writer(writer)
    except BaseException as exc:  # noqa: B902  (any failure, Ctrl-C too, removes dst; re-raised below)
        writer.abort()
        shutil.rmtree(dst, ignore_errors=True)
        if isinstance(exc, OSError):
            raise BagError(f"{dst}: cannot write the recovered bag ({exc.strerror or exc}); nothing was kept") from None
        raise
    return Recovery(source, dict(counts), last, source.stat().st_size, scan.bytes_read, scan.complete)
