"""Recording runs as rosbag2 bags (metadata.yaml + MCAP).

A bag is a rosbag2 directory: ``metadata.yaml`` plus one MCAP (default) or SQLite3 storage
file, written with the ``rosbags`` library from CDR bytes as produced by
``rclpy.serialization.serialize_message`` or received by a ``raw=True`` subscription.
Timestamps are simulation time in integer nanoseconds, non-decreasing across the bag.

This module holds no rclpy node code: :class:`BagWriter` is used by the ``bag_recorder``
node, :func:`read_bag` and :func:`summarize_bag` by tests and reports.
"""
from __future__ import annotations

import importlib
import threading
from collections.abc import Iterable, Mapping
from itertools import pairwise
from pathlib import Path
from types import TracebackType
from typing import Any, NamedTuple, Self

import yaml
from rosbags.interfaces import (
    Qos,
    QosDurability,
    QosHistory,
    QosLiveliness,
    QosReliability,
    QosTime,
)
from rosbags.rosbag2 import Reader, StoragePlugin, Writer, WriterError
from rosbags.typesys import Stores, get_typestore

#: rosbag2 metadata version written by ROS 2 Jazzy's rosbag2 (string QoS enums).
ROSBAG2_VERSION = 9
#: Storage plugins by their rosbag2 ``storage_identifier``.
STORAGE_PLUGINS: dict[str, StoragePlugin] = {
    'mcap': StoragePlugin.MCAP,
    'sqlite3': StoragePlugin.SQLITE3,
}
#: Smallest valid CDR payload: the 4-byte encapsulation header.
_CDR_HEADER_BYTES = 4

_INFINITE = QosTime(sec=0, nsec=0)  # rosbag2 writes 0/0 for "default / infinite" durations


def _offered_qos(latched: bool) -> Qos:
    """The QoS profile stored in the bag metadata (``ros2 bag play`` republishes with it).

    Latched topics are reliable transient-local depth 1 (``LATCHED_QOS``); the rest reliable
    volatile depth 10 (``SAMPLE_QOS``), see ``dnc_mpc_ros/nodes/messages.py``.
    """
    return Qos(
        history=QosHistory.KEEP_LAST,
        depth=1 if latched else 10,
        reliability=QosReliability.RELIABLE,
        durability=QosDurability.TRANSIENT_LOCAL if latched else QosDurability.VOLATILE,
        deadline=_INFINITE,
        lifespan=_INFINITE,
        liveliness=QosLiveliness.AUTOMATIC,
        liveliness_lease_duration=_INFINITE,
        avoid_ros_namespace_conventions=False,
    )


def message_class(msgtype: str) -> type:
    """The rclpy message class for a ROS type string such as ``'std_msgs/msg/Float64'``.

    Raises ValueError naming ``msgtype`` if it is malformed or its package is not installed.
    """
    parts = msgtype.split('/')
    if len(parts) != 3 or parts[1] != 'msg' or not all(parts):
        raise ValueError(f"message type {msgtype!r}: expected '<package>/msg/<Name>'")
    package, _, name = parts
    try:
        module = importlib.import_module(f'{package}.msg')
        return getattr(module, name)
    except (ImportError, AttributeError) as exc:
        raise ValueError(f'message type {msgtype!r}: no such installed message ({exc})') from exc


class BagWriter:
    """Write CDR-serialized messages into a new rosbag2 directory.

    Every topic is registered up front with its ROS type string; the message definitions and
    type hashes come from the rosbags ROS 2 Jazzy typestore, so standard readers (``ros2 bag``,
    Foxglove, ``mcap``) can decode the bag without our code.

    Usage::

        with BagWriter('runs/bag_x', {'/vehicle/velocity': 'std_msgs/msg/Float64'}) as bag:
            bag.write('/vehicle/velocity', stamp_ns, serialize_message(msg))

    Not reentrant across processes; within a process, ``write`` and ``close`` are guarded by a
    lock, so a callback thread and a shutdown path may race safely.
    """

    path: Path
    topics: dict[str, str]          # topic -> ROS type string
    storage: str                    # 'mcap' or 'sqlite3'
    counts: dict[str, int]          # messages written per topic
    last_stamp_ns: int | None       # the latest stamp written, sim time ns

    def __init__(self, path: str | Path, topics: Mapping[str, str], storage: str = 'mcap',
                 *, latched: Iterable[str] = ()) -> None:
        """Create the bag directory and register every topic.

        Args:
            path: The bag directory to create; must not exist (bags are never overwritten).
                Missing parent directories are created.
            topics: Topic name -> ROS type string (``'std_msgs/msg/Float64'``).
            storage: ``'mcap'`` (default) or ``'sqlite3'``.
            latched: Topics whose offered QoS is stored as transient-local (late joiners of a
                ``ros2 bag play`` still receive them); each must be in ``topics``.

        Raises:
            ValueError: Unknown storage, no topics, a type not in the Jazzy typestore, or a
                latched topic that is not in ``topics``; the message names it.
            FileExistsError: ``path`` exists already.
        """
        self.path = Path(path)
        self.topics = dict(topics)
        self.storage = storage
        self.counts = {topic: 0 for topic in self.topics}
        self.last_stamp_ns = None
        self._lock = threading.Lock()
        self._writer: Writer | None = None
        self._connections: dict[str, Any] = {}

        if storage not in STORAGE_PLUGINS:
            raise ValueError(f'BagWriter: storage {storage!r} is not one of '
                             f'{", ".join(STORAGE_PLUGINS)}')
        if not self.topics:
            raise ValueError('BagWriter: no topics given')
        latched = set(latched)
        unknown = sorted(latched - self.topics.keys())
        if unknown:
            raise ValueError(f'BagWriter: latched topic {unknown[0]!r} is not among the bag '
                             'topics')
        typestore = get_typestore(Stores.ROS2_JAZZY)
        for topic, msgtype in self.topics.items():
            if not isinstance(topic, str) or not topic:
                raise ValueError(f'BagWriter: invalid topic name {topic!r}')
            if msgtype not in typestore.fielddefs:
                raise ValueError(f'BagWriter: topic {topic!r}: message type {msgtype!r} is not '
                                 'in the ROS 2 Jazzy typestore')
        if self.path.exists():
            raise FileExistsError(f'BagWriter: {self.path} exists already; bags are never '
                                  'overwritten')

        writer = Writer(self.path, version=ROSBAG2_VERSION,
                        storage_plugin=STORAGE_PLUGINS[storage])
        try:
            writer.open()
        except WriterError as exc:  # raced with another creator of the same path
            raise FileExistsError(f'BagWriter: {exc}') from exc
        try:
            for topic, msgtype in self.topics.items():
                self._connections[topic] = writer.add_connection(
                    topic, msgtype, typestore=typestore,
                    offered_qos_profiles=[_offered_qos(topic in latched)])
        except Exception:
            writer.close()
            raise
        self._writer = writer

    @property
    def closed(self) -> bool:
        """True once :meth:`close` has run."""
        return self._writer is None

    def write(self, topic: str, stamp_ns: int, cdr_bytes: bytes | bytearray | memoryview) -> None:
        """Append one serialized message.

        Args:
            topic: A topic registered at construction.
            stamp_ns: Simulation time in integer nanoseconds, >= 0 and not smaller than the
                previous stamp written to this bag (any topic).
            cdr_bytes: The CDR-serialized message (``serialize_message`` or a raw subscription).

        Raises:
            ValueError: Unknown topic, a negative or decreasing stamp, or data too short for
                CDR; the message names the topic.
            TypeError: ``stamp_ns`` is not an int or ``cdr_bytes`` not bytes-like.
            RuntimeError: The bag is closed.
        """
        if topic not in self._connections:
            raise ValueError(f'BagWriter.write: topic {topic!r} is not in this bag (registered: '
                             f'{", ".join(sorted(self._connections))})')
        if isinstance(stamp_ns, bool) or not isinstance(stamp_ns, int):
            raise TypeError(f'BagWriter.write: topic {topic!r}: stamp_ns must be int '
                             f'nanoseconds, got {type(stamp_ns).__name__} {stamp_ns!r}')
        if stamp_ns < 0:
            raise ValueError(f'BagWriter.write: topic {topic!r}: negative stamp_ns {stamp_ns}')
        if not isinstance(cdr_bytes, (bytes, bytearray, memoryview)):
            raise TypeError(f'BagWriter.write: topic {topic!r}: expected CDR bytes, got '
                             f'{type(cdr_bytes).__name__}')
        if len(cdr_bytes) < _CDR_HEADER_BYTES:
            raise ValueError(f'BagWriter.write: topic {topic!r}: {len(cdr_bytes)} bytes is '
                             'shorter than a CDR encapsulation header')
        with self._lock:
            if self._writer is None:
                raise RuntimeError(f'BagWriter.write: topic {topic!r}: bag {self.path} is closed')
            if self.last_stamp_ns is not None and stamp_ns < self.last_stamp_ns:
                raise ValueError(f'BagWriter.write: topic {topic!r}: stamp_ns {stamp_ns} is '
                                 f'before the previous stamp {self.last_stamp_ns}')
            self._writer.write(self._connections[topic], stamp_ns, bytes(cdr_bytes))
            self.counts[topic] += 1
            self.last_stamp_ns = stamp_ns

    def close(self) -> None:
        """Flush the storage and write ``metadata.yaml``; calling it again does nothing."""
        with self._lock:
            writer, self._writer = self._writer, None
            if writer is not None:
                writer.close()

    def __enter__(self) -> Self:
        """Return self; the bag is already open."""
        return self

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                 tb: TracebackType | None) -> None:
        """Close the bag, also on error, so what was written stays readable."""
        self.close()

    def __repr__(self) -> str:
        """Path, storage and state, for logs."""
        state = 'closed' if self.closed else 'open'
        return f'BagWriter({str(self.path)!r}, storage={self.storage!r}, {state})'


class BagMessage(NamedTuple):
    """One message read back from a bag."""

    topic: str
    msgtype: str
    stamp_ns: int
    msg: Any  # the rclpy message instance


def read_bag(path: str | Path) -> list[BagMessage]:
    """All messages of a rosbag2 directory, deserialized to rclpy messages, in stamp order.

    Uses the rosbags Reader for the storage and ``rclpy.serialization.deserialize_message``
    for the payload, so it checks both the container and the CDR bytes.
    """
    from rclpy.serialization import deserialize_message

    out: list[BagMessage] = []
    with Reader(Path(path)) as reader:
        classes = {c.msgtype: message_class(c.msgtype) for c in reader.connections}
        for conn, stamp_ns, raw in reader.messages():
            try:
                msg = deserialize_message(raw, classes[conn.msgtype])
            except Exception as exc:
                raise ValueError(f'{path}: topic {conn.topic!r} at {stamp_ns} ns: cannot '
                                 f'deserialize {conn.msgtype}: {exc}') from exc
            out.append(BagMessage(conn.topic, conn.msgtype, stamp_ns, msg))
    return out


def _storage_order_stamps(path: Path) -> dict[str, list[int]] | None:
    """Per-topic stamps in the order they are stored in the MCAP files, or None if not MCAP.

    The rosbags Reader merges messages by timestamp, so monotonicity can only be judged in
    storage (log) order, which the ``mcap`` package reader gives.
    """
    from mcap.reader import make_reader

    meta = yaml.safe_load((path / 'metadata.yaml').read_text(encoding='utf8'))
    info = meta['rosbag2_bagfile_information']
    if info.get('storage_identifier') != 'mcap':
        return None
    stamps: dict[str, list[int]] = {}
    for rel in info['relative_file_paths']:
        with open(path / rel, 'rb') as stream:
            for _, channel, message in make_reader(stream).iter_messages(log_time_order=False):
                stamps.setdefault(channel.topic, []).append(message.log_time)
    return stamps


def summarize_bag(path: str | Path) -> dict[str, dict[str, Any]]:
    """Per-topic summary of a rosbag2 directory.

    Returns ``topic -> {'type', 'count', 'first_ns', 'last_ns', 'monotone'}`` for every
    topic in the bag (topics without messages have count 0 and None stamps). ``monotone``
    says stamps never decrease in storage order (MCAP; for SQLite3 the reader's order).
    Counts are of messages actually read, not the metadata's claim.
    """
    path = Path(path)
    summary: dict[str, dict[str, Any]] = {}
    with Reader(path) as reader:
        for conn in reader.connections:
            summary[conn.topic] = {'type': conn.msgtype, 'count': 0, 'first_ns': None,
                                   'last_ns': None, 'monotone': True}
        for conn, stamp_ns, _ in reader.messages():
            entry = summary[conn.topic]
            entry['count'] += 1
            if entry['first_ns'] is None or stamp_ns < entry['first_ns']:
                entry['first_ns'] = stamp_ns
            if entry['last_ns'] is None or stamp_ns > entry['last_ns']:
                entry['last_ns'] = stamp_ns
    stored = _storage_order_stamps(path)
    if stored is not None:
        for topic, stamps in stored.items():
            summary[topic]['monotone'] = all(a <= b for a, b in pairwise(stamps))
    return summary
