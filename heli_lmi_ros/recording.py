"""rosbag2 MCAP recording and reading, without ROS (rosbags, typestore ROS2_JAZZY).

A bag is a directory ``DIR`` holding ``DIR.mcap`` ... as rosbag2 lays it out:
``<bag>/<bag>.mcap`` plus ``metadata.yaml`` (version 9, ros2 profile, ros2msg schemas, cdr
messages, the Statistics record, ``offered_qos_profiles`` per topic).

Crash safety: rosbags keeps the open chunk in memory until it reaches 1 MiB.  The
:class:`BagWriter` closes the chunk and flushes the file every ``flush_period_s`` of message
time (and fsyncs it), so a process killed with SIGKILL leaves a file whose every complete
chunk is readable.  Such a file has no summary and the directory no ``metadata.yaml``;
:func:`recover` (``heli-lmi recover BAG``) rebuilds a complete bag from it.
"""

from __future__ import annotations

import os
import shutil
from collections import defaultdict
from collections.abc import Iterable, Iterator
from pathlib import Path
from typing import Any

from rosbags.interfaces import Qos, QosDurability, QosHistory, QosLiveliness, QosReliability, QosTime
from rosbags.rosbag2 import StoragePlugin, Writer
from rosbags.typesys import Stores, get_typestore

from heli_lmi_ros.topics import TopicSpec

TYPESTORE = get_typestore(Stores.ROS2_JAZZY)
# rosbag2's encoding of an unset (infinite) QoS duration.
_INFINITE = QosTime(sec=9223372036, nsec=854775807)


class BagError(RuntimeError):
    """A bag is missing, unreadable or lacks a required topic (the message says which)."""


def qos_of(spec: TopicSpec) -> Qos:
    """The offered QoS of a topic, as rosbag2 records it."""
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
        if self.path.exists():
            raise BagError(f"{self.path}: bag directory already exists; choose a new path")
        self.writer = Writer(self.path, version=9, storage_plugin=StoragePlugin.MCAP)
        self.writer.open()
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
        self.writer.close()

    def __enter__(self) -> BagWriter:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def mcap_file(path: str | Path) -> Path:
    """The .mcap file of a bag directory (or the file itself)."""
    path = Path(path)
    if path.is_file():
        return path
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
            f"run 'heli-lmi recover {path}'"
        ) from None
    return dict(out)


def iter_complete_chunks(path: str | Path) -> Iterator[tuple[str, str, str, Any, int]]:
    """Messages of every complete record of a (possibly truncated) MCAP file.

    Yields ``(topic, msgtype, offered_qos_profiles yaml, raw cdr bytes, log_time ns)`` in file
    order, stopping silently at the first incomplete record.
    """
    from mcap.exceptions import McapError
    from mcap.records import Channel, Message, Schema
    from mcap.stream_reader import StreamReader

    schemas: dict[int, str] = {}
    channels: dict[int, tuple[str, str, str]] = {}
    with open(mcap_file(path), "rb") as fh:
        reader = StreamReader(fh, skip_magic=False, emit_chunks=False)
        try:
            for record in reader.records:
                if isinstance(record, Schema):
                    schemas[record.id] = record.name
                elif isinstance(record, Channel):
                    qos = record.metadata.get("offered_qos_profiles", "")
                    channels[record.id] = (record.topic, schemas.get(record.schema_id, ""), qos)
                elif isinstance(record, Message) and record.channel_id in channels:
                    topic, msgtype, qos = channels[record.channel_id]
                    yield topic, msgtype, qos, record.data, record.log_time
        except (McapError, EOFError, ValueError, OSError, Exception):  # noqa: BLE001 - truncation ends the scan
            return


def recover(src: str | Path, dst: str | Path) -> dict[str, int]:
    """Rebuild a complete bag ``dst`` from the readable chunks of a killed recording ``src``.

    Returns
    -------
    dict
        Messages recovered per topic.
    """
    from rosbags.rosbag2.metadata import parse_qos  # type: ignore[attr-defined]

    dst = Path(dst)
    if dst.exists():
        raise BagError(f"{dst}: destination already exists")
    counts: dict[str, int] = defaultdict(int)
    writer = Writer(dst, version=9, storage_plugin=StoragePlugin.MCAP)
    writer.open()
    conns: dict[str, Any] = {}
    try:
        for topic, msgtype, qos, raw, t_ns in iter_complete_chunks(src):
            if topic not in conns:
                conns[topic] = writer.add_connection(
                    topic, msgtype, typestore=TYPESTORE, offered_qos_profiles=parse_qos(qos) if qos else []
                )
            writer.write(conns[topic], t_ns, raw)
            counts[topic] += 1
    except Exception:
        writer.close()
        shutil.rmtree(dst, ignore_errors=True)
        raise
    writer.close()
    return dict(counts)
