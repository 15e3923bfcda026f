"""Recording runs as rosbag2 bags (metadata.yaml + MCAP), crash-safe.

A bag is a rosbag2 directory: ``metadata.yaml`` plus one MCAP (default) or SQLite3 storage
file, written from CDR bytes as produced by ``rclpy.serialization.serialize_message`` or
received by a ``raw=True`` subscription. Timestamps are simulation time in integer nanoseconds,
non-decreasing across the bag.

MCAP bags are written by :class:`~dnc_mpc_ros.recording.mcap_storage.McapWriter` and
*checkpointed*: at least every ``flush_interval`` seconds of wall time (and whenever a chunk
reaches 1 MiB) the pending messages go to disk as a complete chunk with a valid MCAP summary and
footer, and ``metadata.yaml`` is replaced atomically. An MCAP bag directory appears complete (it
is built beside its path and renamed into place), so whenever the writing process is killed, the
directory opens in rosbags and in mcap's reader and holds everything up to the last checkpoint;
see docs/recording.md, "Crash-safe recording", and ``dnc-mpc bag repair`` for the torn-tail
case. SQLite3 bags are written by rosbags' writer in place (SQLite keeps its file's path),
committed and described in ``metadata.yaml`` at the same checkpoints.

This module holds no rclpy node code: :class:`BagWriter` is used by the ``bag_recorder``
node, :func:`read_bag` and :func:`summarize_bag` by tests and reports; :func:`open_bag` is the
package's one way to open a bag with rosbags' Reader.
"""
from __future__ import annotations

import importlib
import math
import os
import shutil
import tempfile
import threading
import time
from collections.abc import Callable, Iterable, Iterator, Mapping
from contextlib import contextmanager
from itertools import pairwise
from pathlib import Path
from types import TracebackType
from typing import Any, NamedTuple, Protocol, Self, TypeVar

import yaml
from mcap.records import Channel, Schema
from rosbags.interfaces import (
    Qos,
    QosDurability,
    QosHistory,
    QosLiveliness,
    QosReliability,
    QosTime,
)
from rosbags.rosbag2 import Reader, StoragePlugin, Writer, WriterError

from dnc_mpc_ros import __version__
from dnc_mpc_ros.errors import RecordingError
from dnc_mpc_ros.recording.mcap_storage import Committed, McapWriter
from dnc_mpc_ros.recording.metadata import (
    ROSBAG2_VERSION,
    FileStats,
    TopicInfo,
    bag_info,
    dump_info,
    jazzy_typestore,
    qos_channel_metadata,
    write_metadata,
)

#: Storage plugins by their rosbag2 ``storage_identifier``.
STORAGE_PLUGINS: dict[str, StoragePlugin] = {
    'mcap': StoragePlugin.MCAP,
    'sqlite3': StoragePlugin.SQLITE3,
}
#: Default seconds of wall time between checkpoints (see :class:`BagWriter`).
FLUSH_INTERVAL_S = 1.0
#: The MCAP Header's ``library``.
MCAP_LIBRARY = f'dnc_mpc_ros-{__version__}'
#: Smallest valid CDR payload: the 4-byte encapsulation header.
_CDR_HEADER_BYTES = 4

_INFINITE = QosTime(sec=0, nsec=0)  # rosbag2 writes 0/0 for "default / infinite" durations


def offered_qos(latched: bool) -> Qos:
    """The QoS profile stored in the bag metadata (``ros2 bag play`` republishes with it).

    Latched topics are reliable transient-local depth 1 (``LATCHED_QOS``); the rest reliable
    volatile depth 10 (``SAMPLE_QOS``), see ``dnc_mpc_ros/ros_common/messages.py``.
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


class _Storage(Protocol):
    """What :class:`BagWriter` needs of a storage file (MCAP: :class:`McapWriter`)."""

    bytes_written: int

    @property
    def pending(self) -> int: ...
    @property
    def committed_counts(self) -> dict[int, int]: ...
    @property
    def committed_span(self) -> tuple[int, int] | None: ...
    def write(self, channel_id: int, log_time: int, data: bytes) -> bool: ...
    def checkpoint(self) -> bool: ...
    def close(self, rosbag2_metadata: str | None = None) -> None: ...


class _Sqlite3Storage(Committed):
    """rosbags' SQLite3 writer, committed at every checkpoint (rosbags alone commits only at
    close). A kill between checkpoints leaves SQLite's journal of the open transaction, which
    the next read-write open (``dnc-mpc bag repair``) rolls back."""

    bytes_written = 0   # not measured for SQLite3

    def __init__(self, path: Path, topics: list[TopicInfo]) -> None:
        self._writer = Writer(path, version=ROSBAG2_VERSION, storage_plugin=StoragePlugin.SQLITE3)
        try:
            self._writer.open()
        except WriterError as exc:  # raced with another creator of the same path
            raise FileExistsError(f'BagWriter: {exc}') from exc
        try:
            self._connections = [
                self._writer.add_connection(t.name, t.msgtype, typestore=jazzy_typestore(),
                                            offered_qos_profiles=list(t.offered_qos_profiles))
                for t in topics]
            self._writer.storage.conn.commit()
        except Exception:
            self._writer.close()
            raise
        self._counts = {c.id: 0 for c in self._connections}
        self._committed_counts = dict(self._counts)
        self._span: tuple[int, int] | None = None
        self._committed_span: tuple[int, int] | None = None

    @property
    def pending(self) -> int:
        return sum(self._counts.values()) - sum(self._committed_counts.values())

    def write(self, channel_id: int, log_time: int, data: bytes) -> bool:
        self._writer.write(self._connections[channel_id - 1], log_time, data)
        self._counts[channel_id] += 1
        span = self._span
        self._span = (log_time, log_time) if span is None else (span[0], max(span[1], log_time))
        return False

    def checkpoint(self) -> bool:
        if not self.pending:
            return False
        self._writer.storage.conn.commit()
        self._committed_counts = dict(self._counts)
        self._committed_span = self._span
        return True

    def close(self, rosbag2_metadata: str | None = None) -> None:
        self._writer.close()   # commits, writes rosbags' metadata.yaml (ours replaces it)
        self._committed_counts = dict(self._counts)
        self._committed_span = self._span


_T = TypeVar('_T')


def _build_in_place(path: Path, build: Callable[[Path], _T], abort: Callable[[_T], None]) -> _T:
    """Build a bag directory in a hidden staging directory beside ``path`` (``build(staging)``),
    then rename it to ``path``: the bag appears complete or not at all. A kill while building
    leaves only ``.<name>.*.partial`` beside it."""
    path.parent.mkdir(parents=True, exist_ok=True)
    staging = Path(tempfile.mkdtemp(prefix=f'.{path.name}.', suffix='.partial', dir=path.parent))
    try:
        os.chmod(staging, 0o755)   # like rosbags' writer, not mkdtemp's 0o700
        built = build(staging)
        try:
            os.rename(staging, path)
        except OSError as exc:
            abort(built)
            raise FileExistsError(f'BagWriter: {path} exists already; bags are never '
                                  f'overwritten ({exc.strerror})') from exc
        return built
    except BaseException:
        shutil.rmtree(staging, ignore_errors=True)
        raise


class BagWriter:
    """Write CDR-serialized messages into a new rosbag2 directory, checkpointed.

    Every topic is registered up front with its ROS type string; the message definitions and
    type hashes come from the rosbags ROS 2 Jazzy typestore, so standard readers (``ros2 bag``,
    Foxglove, ``mcap``) can decode the bag without our code.

    Checkpoints (crash safety): the messages written are put on disk as one complete MCAP
    chunk with a valid summary and footer, and ``metadata.yaml`` is replaced, at the latest
    ``flush_interval`` seconds of **wall time** (monotonic clock) after the first message not
    yet on disk, by the write that finds it due or by a background thread when no write comes;
    and at once when a chunk passes 1 MiB. Wall time, not the messages' sim-time stamps: what a
    crash loses is recording time, sim time may stand still (stamps are 0 until the first
    ``/clock``) or run many times faster than wall time (lock-step), and the bound then holds
    for a lock-step run (at ~100 samples/s, at most ~100 samples) and a 10 Hz real-time run
    (at most ~10 samples) alike. :meth:`checkpoint` forces one.

    Usage::

        with BagWriter('runs/bag_x', {'/vehicle/velocity': 'std_msgs/msg/Float64'}) as bag:
            bag.write('/vehicle/velocity', stamp_ns, serialize_message(msg))

    Not reentrant across processes; within a process, every method is guarded by a lock, so a
    callback thread, the checkpoint thread and a shutdown path may race safely.
    """

    path: Path
    topics: dict[str, str]          # topic -> ROS type string
    storage: str                    # 'mcap' or 'sqlite3'
    flush_interval: float | None    # wall s between checkpoints; None: only size and checkpoint()
    counts: dict[str, int]          # messages written per topic
    last_stamp_ns: int | None       # the latest stamp written, sim time ns
    checkpoints: int                # checkpoints written (each also rewrote metadata.yaml)

    def __init__(self, path: str | Path, topics: Mapping[str, str], storage: str = 'mcap',
                 *, latched: Iterable[str] = (),
                 flush_interval: float | None = FLUSH_INTERVAL_S) -> None:
        """Create the bag directory, register every topic and write the first checkpoint.

        Args:
            path: The bag directory to create; must not exist (bags are never overwritten).
                Missing parent directories are created.
            topics: Topic name -> ROS type string (``'std_msgs/msg/Float64'``).
            storage: ``'mcap'`` (default) or ``'sqlite3'``.
            latched: Topics whose offered QoS is stored as transient-local (late joiners of a
                ``ros2 bag play`` still receive them); each must be in ``topics``.
            flush_interval: Longest wall time, s, that a written message waits for its
                checkpoint (> 0); None checkpoints only on full chunks and :meth:`checkpoint`.

        Raises:
            ValueError: Unknown storage, no topics, a type not in the Jazzy typestore, a
                latched topic that is not in ``topics`` or a bad ``flush_interval``; the message
                names it.
            FileExistsError: ``path`` exists already.
        """
        self.path = Path(path)
        self.topics = dict(topics)
        self.storage = storage
        self.counts = {topic: 0 for topic in self.topics}
        self.last_stamp_ns = None
        self.checkpoints = 0
        self._first_stamp_ns: int | None = None
        self._cond = threading.Condition(threading.Lock())
        self._storage: _Storage | None = None
        self._metadata_stale = False   # a checkpoint without metadata.yaml came since the last
        self._pending_since: float | None = None    # monotonic time of the oldest unflushed
        self._flusher: threading.Thread | None = None
        self._metadata_bytes = 0
        self._storage_bytes = 0     # the closed storage's bytes_written

        if storage not in STORAGE_PLUGINS:
            raise ValueError(f'BagWriter: storage {storage!r} is not one of '
                             f'{", ".join(STORAGE_PLUGINS)}')
        if not self.topics:
            raise ValueError('BagWriter: no topics given')
        if flush_interval is not None and (isinstance(flush_interval, bool) or not isinstance(
                flush_interval, (int, float)) or not math.isfinite(flush_interval)
                or flush_interval <= 0):
            raise ValueError(f'BagWriter: flush_interval must be a finite number of seconds > 0 '
                             f'or None, got {flush_interval!r}')
        self.flush_interval = None if flush_interval is None else float(flush_interval)
        latched = set(latched)
        unknown = sorted(latched - self.topics.keys())
        if unknown:
            raise ValueError(f'BagWriter: latched topic {unknown[0]!r} is not among the bag '
                             'topics')
        typestore = jazzy_typestore()
        for topic, msgtype in self.topics.items():
            if not isinstance(topic, str) or not topic:
                raise ValueError(f'BagWriter: invalid topic name {topic!r}')
            if msgtype not in typestore.fielddefs:
                raise ValueError(f'BagWriter: topic {topic!r}: message type {msgtype!r} is not '
                                 'in the ROS 2 Jazzy typestore')
        if self.path.exists():
            raise FileExistsError(f'BagWriter: {self.path} exists already; bags are never '
                                  'overwritten')

        self._topic_infos = [
            TopicInfo(topic, msgtype, 'cdr', (offered_qos(topic in latched),),
                      typestore.hash_rihs01(msgtype))
            for topic, msgtype in self.topics.items()]
        self._channel_ids = {t.name: i for i, t in enumerate(self._topic_infos, start=1)}
        self._file_name = f'{self.path.name}.{"mcap" if storage == "mcap" else "db3"}'
        if storage == 'mcap':
            writer = _build_in_place(self.path, self._create_mcap, lambda w: w.close())
            writer.path = self.path / self._file_name   # renamed with its directory
            self._storage = writer
        else:
            self._storage = _Sqlite3Storage(self.path, self._topic_infos)
            self._write_metadata(self.path)
        if self.flush_interval is not None:
            self._flusher = threading.Thread(target=self._flush_loop, daemon=True,
                                             name=f'BagWriter checkpoints {self.path.name}')
            self._flusher.start()

    def _create_mcap(self, directory: Path) -> McapWriter:
        """The MCAP file and the first metadata.yaml in ``directory`` (the staging directory)."""
        typestore = jazzy_typestore()
        schemas: dict[str, Schema] = {}
        channels: list[Channel] = []
        for topic in self._topic_infos:
            if topic.msgtype not in schemas:
                msgdef, _ = typestore.generate_msgdef(topic.msgtype, ros_version=2)
                encoding = 'ros2idl' if msgdef.startswith('=' * 80 + '\nIDL: ') else 'ros2msg'
                schemas[topic.msgtype] = Schema(id=len(schemas) + 1, name=topic.msgtype,
                                                encoding=encoding, data=msgdef.encode())
            channels.append(Channel(
                id=self._channel_ids[topic.name], topic=topic.name,
                message_encoding=topic.serialization_format,
                metadata={'offered_qos_profiles':
                          qos_channel_metadata(topic.offered_qos_profiles)},
                schema_id=schemas[topic.msgtype].id))
        writer = McapWriter(directory / self._file_name, list(schemas.values()), channels,
                            library=MCAP_LIBRARY)
        self._storage = writer
        try:
            self._write_metadata(directory)
        except BaseException:
            writer.close()
            raise
        return writer

    # -- state ----------------------------------------------------------------------------

    @property
    def closed(self) -> bool:
        """True once :meth:`close` has run."""
        return self._storage is None

    @property
    def checkpointed(self) -> int:
        """Messages on disk as of the last checkpoint (all of them once closed)."""
        with self._cond:
            if self._storage is None:
                return sum(self.counts.values())
            return sum(self._storage.committed_counts.values())

    @property
    def bytes_written(self) -> int:
        """Bytes handed to the OS so far, rewrites included: the MCAP file's (not measured for
        SQLite3) plus every metadata.yaml."""
        storage = self._storage
        return self._storage_bytes + (storage.bytes_written if storage is not None else 0) + \
            self._metadata_bytes

    def _info(self, final: bool) -> dict[str, Any]:
        """The bag's metadata: of what is on disk, or (``final``) of everything written."""
        assert self._storage is not None
        if final:
            counts = dict(self.counts)
            span = None if self._first_stamp_ns is None else (self._first_stamp_ns,
                                                              self.last_stamp_ns)
        else:
            by_id = self._storage.committed_counts
            counts = {t.name: by_id[self._channel_ids[t.name]] for t in self._topic_infos}
            span = self._storage.committed_span
        total = sum(counts.values())
        files = [FileStats(self._file_name, total, *(span or (None, None)))]
        return bag_info(self.storage, self._topic_infos, counts, files)

    def _write_metadata(self, directory: Path, final: bool = False) -> None:
        self._metadata_bytes += write_metadata(directory, self._info(final))

    # -- writing and checkpoints ----------------------------------------------------------

    def write(self, topic: str, stamp_ns: int, cdr_bytes: bytes | bytearray | memoryview) -> None:
        """Append one serialized message (on disk at the next checkpoint).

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
            OSError: A checkpoint due now could not be written (it is tried again later).
        """
        if topic not in self._channel_ids:
            raise ValueError(f'BagWriter.write: topic {topic!r} is not in this bag (registered: '
                             f'{", ".join(sorted(self._channel_ids))})')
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
        with self._cond:
            if self._storage is None:
                raise RuntimeError(f'BagWriter.write: topic {topic!r}: bag {self.path} is closed')
            if self.last_stamp_ns is not None and stamp_ns < self.last_stamp_ns:
                raise ValueError(f'BagWriter.write: topic {topic!r}: stamp_ns {stamp_ns} is '
                                 f'before the previous stamp {self.last_stamp_ns}')
            now = time.monotonic()
            if self._pending_since is None:
                self._pending_since = now
                self._cond.notify()
            full = self._storage.write(self._channel_ids[topic], stamp_ns, bytes(cdr_bytes))
            self.counts[topic] += 1
            self.last_stamp_ns = stamp_ns
            if self._first_stamp_ns is None:
                self._first_stamp_ns = stamp_ns
            if full:
                self._checkpointed()
            elif self._due(now):
                self._checkpoint()

    def checkpoint(self, metadata: bool = True) -> bool:
        """Put every message written so far on disk now (one chunk, a new tail, metadata.yaml);
        False if there was nothing new or the bag is closed. ``metadata=False``: the chunk and
        the tail only (a fraction of the time: most of a checkpoint is metadata.yaml); the
        storage file then opens with every message written, and metadata.yaml follows at the
        next full checkpoint, at most ``flush_interval`` later."""
        with self._cond:
            if self._storage is None:
                return False
            if metadata:
                return self._checkpoint()
            wrote = self._storage.checkpoint()
            self._metadata_stale |= wrote
            return wrote

    def _due(self, now: float) -> bool:
        return (self.flush_interval is not None and self._pending_since is not None
                and now - self._pending_since >= self.flush_interval)

    def _checkpoint(self) -> bool:
        """Checkpoint the storage and then metadata.yaml; the lock is held."""
        assert self._storage is not None
        if not self._storage.checkpoint() and not self._metadata_stale:
            return False
        self._checkpointed()
        return True

    def _checkpointed(self) -> None:
        self._pending_since = None
        self._write_metadata(self.path)
        self._metadata_stale = False
        self.checkpoints += 1

    def _flush_loop(self) -> None:
        """The checkpoint thread: checkpoints when ``flush_interval`` passed without a write
        that found it due. An OSError is retried one interval later (a write then raises it)."""
        assert self.flush_interval is not None
        with self._cond:
            while self._storage is not None:
                if self._pending_since is None:
                    self._cond.wait()
                    continue
                delay = self._pending_since + self.flush_interval - time.monotonic()
                if delay > 0:
                    self._cond.wait(delay)
                    continue
                try:
                    self._checkpoint()
                except OSError:
                    self._pending_since = time.monotonic()

    def close(self) -> None:
        """Write the last chunk, the full MCAP index and ``metadata.yaml``; again: nothing."""
        with self._cond:
            storage = self._storage
            if storage is None:
                return
            try:
                info = self._info(final=True)
                storage.close(dump_info(info))
                self._metadata_bytes += write_metadata(self.path, info)
            finally:
                self._storage_bytes = storage.bytes_written
                self._storage = None
                self._cond.notify_all()
        if self._flusher is not None and self._flusher is not threading.current_thread():
            self._flusher.join()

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
    size: int = 0  # bytes of the serialized (CDR) payload


class BagNeedsRepairError(RecordingError):
    """A bag's storage does not open as it is: its recorder was killed in the middle of a
    checkpoint's write (a window of microseconds per checkpoint) or the file was cut. One line
    naming the file, what is wrong and ``dnc-mpc bag repair``, which recovers every complete
    chunk (everything up to the checkpoint before the kill)."""


class BagBeingWrittenError(RecordingError):
    """A bag did not open because a running recorder (it holds the file's lock) rewrote its
    tail while it was read: with ``durable_ack`` that is every sample. One line naming the file;
    read it again, or once the recorder has stopped."""


@contextmanager
def open_bag(path: str | Path) -> Iterator[Reader]:
    """rosbags' Reader of the bag directory ``path``, opened.

    Raises:
        BagNeedsRepairError: The storage does not open as it is and a look at it (the scan of
            ``dnc-mpc bag repair``) finds it torn or cut; rosbags' own error otherwise.
        BagBeingWrittenError: It did not open and a running recorder is writing it.
    """
    path = Path(path)
    reader = Reader(path)
    try:
        reader.open()
    except Exception as exc:  # noqa: BLE001 - rosbags fails on a torn tail in many ways
        raise _unopened(path, exc) from exc
    try:
        yield reader
    finally:
        reader.close()


def _unopened(path: Path, exc: BaseException) -> BaseException:
    """The error for a bag rosbags did not open: :class:`BagBeingWrittenError` for a file a
    running recorder holds, :class:`BagNeedsRepairError` when the repair's look at it finds a
    torn or cut storage file, else ``exc`` itself."""
    from dnc_mpc_ros.recording.repair import BagRepairError, diagnose
    from dnc_mpc_ros.recording.scan import is_locked
    for live in (p for p in sorted(path.glob('*.mcap')) if is_locked(p)):
        return BagBeingWrittenError(
            f'{live}: did not open ({type(exc).__name__}): a running recorder rewrote it '
            'while it was read; read it again, or after the recorder stopped')
    try:
        diagnosis = diagnose(path)
    except BagRepairError:
        return exc
    for storage_file in diagnosis.files:
        if storage_file.problem and storage_file.scan is not None \
                and not storage_file.scan.readable:
            return BagNeedsRepairError(
                f'{storage_file.path}: does not open as it is ({storage_file.problem}); '
                f'`dnc-mpc bag repair {path}` recovers its '
                f'{storage_file.stats.message_count} messages in complete chunks')
    return exc


def read_bag(path: str | Path) -> list[BagMessage]:
    """All messages of a rosbag2 directory, deserialized to rclpy messages, in stamp order.

    Uses the rosbags Reader for the storage and ``rclpy.serialization.deserialize_message``
    for the payload, so it checks both the container and the CDR bytes.
    """
    from rclpy.serialization import deserialize_message

    out: list[BagMessage] = []
    with open_bag(path) as reader:
        classes = {c.msgtype: message_class(c.msgtype) for c in reader.connections}
        for conn, stamp_ns, raw in reader.messages():
            try:
                msg = deserialize_message(raw, classes[conn.msgtype])
            except Exception as exc:
                raise ValueError(f'{path}: topic {conn.topic!r} at {stamp_ns} ns: cannot '
                                 f'deserialize {conn.msgtype}: {exc}') from exc
            out.append(BagMessage(conn.topic, conn.msgtype, stamp_ns, msg, len(raw)))
    return out


def read_bag_as_left(path: str | Path) -> tuple[list[BagMessage], list[str]]:
    """:func:`read_bag` of a bag as its recorder left it (killed, crashed); one that the kill
    tore (:class:`BagNeedsRepairError`) is repaired first, as ``dnc-mpc bag repair`` does it
    (the old files kept as ``<name>.bak``). The messages, and the repair's lines (none when
    the bag opened as it was).

    Raises:
        BagRepairError: The bag is torn and the repair recovers nothing of it; rosbags' own
            error for a directory that is no bag (:func:`open_bag`).
    """
    try:
        return read_bag(path), []
    except BagNeedsRepairError:
        from dnc_mpc_ros.recording.repair import diagnose, repair
        lines = repair(diagnose(path))
        return read_bag(path), lines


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
    with open_bag(path) as reader:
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
