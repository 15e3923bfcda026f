"""Crash safety of recorded bags: SIGKILL at any moment leaves a bag that opens as it is,
holding every message up to the last checkpoint; ``dnc-mpc bag repair`` rebuilds cut and torn
files (docs/recording.md, "Crash-safe recording").

A writer child process (``test/bag_crash_writer.py``) prints how many messages are on disk
after each checkpoint; it is SIGKILLed at chosen and at random moments. The bag must then
open in rosbags' Reader and in mcap's reader (``make_reader(f).iter_messages()`` and
``get_summary()``) without repair, hold exactly a prefix of what was written, at least up to
the last checkpoint reported, and after ``bag repair`` at least as much, monotone. Finished
bags cut at many byte offsets, corrupted, or torn the way a kill during a checkpoint's write
tears them must be repaired to a prefix, never crash the repair. Speed is not asserted.
"""
from __future__ import annotations

import argparse
import contextlib
import io
import os
import random
import re
import shutil
import signal
import struct
import subprocess
import sys
import time
from pathlib import Path

import pytest
from mcap.reader import NonSeekingReader, make_reader
from rosbags.rosbag2 import Reader, Writer
from rosbags.rosbag2.enums import StoragePlugin

from bag_crash_writer import AT_ZERO, TOPICS, index_of, message
from dnc_mpc_ros.interface import TOPIC_TYPES
from dnc_mpc_ros.cli import bag as bag_cli
from dnc_mpc_ros.recording import mcap_storage as bag_mcap
from dnc_mpc_ros import interface as ifc
from dnc_mpc_ros.recording.metadata import jazzy_typestore
from dnc_mpc_ros.recording.scan import scan_mcap
from dnc_mpc_ros.recording.bags import (BagBeingWrittenError, BagNeedsRepairError, BagWriter,
                                        open_bag, read_bag, summarize_bag)
from ros_helpers import (
    REPO_ROOT,
    NodeProcess,
    RosHarness,
    clock_msg,
    prime_recorder,
    twist_msg,
    wait_for_subscribers,
)

WRITER = str(Path(__file__).with_name('bag_crash_writer.py'))
RANDOM_KILLS = 20
SEED = int(os.environ.get('BAG_CRASH_SEED', time.time_ns() % 2**32))


# ---------------------------------------------------------------------------------------------
# Reading back

def read_indices(bag_dir: Path) -> list[int]:
    """The message indices a bag holds, read with rosbags and with mcap's reader (both must
    agree), in storage order; raises if either cannot open the bag as it is."""
    with Reader(bag_dir) as reader:
        by_rosbags = [index_of(c.topic, raw) for c, _, raw in reader.messages()]
        assert reader.message_count <= len(by_rosbags), 'metadata.yaml claims too many'
    files = list(bag_dir.glob('*.mcap'))
    if files:
        (path,) = files
        with open(path, 'rb') as stream:
            mcap_reader = make_reader(stream)
            summary = mcap_reader.get_summary()
            assert summary is not None and summary.statistics is not None
            assert summary.statistics.message_count == len(by_rosbags)
            by_mcap = [index_of(ch.topic, m.data) for _, ch, m in mcap_reader.iter_messages()]
        with open(path, 'rb') as stream:   # every CRC of what is on disk checks out
            crc_checked = sum(1 for _ in NonSeekingReader(stream, validate_crcs=True)
                              .iter_messages(log_time_order=False))
        assert by_mcap == by_rosbags and crc_checked == len(by_rosbags)
    return by_rosbags


def assert_prefix(indices: list[int], at_least: int, what: str) -> None:
    """``indices`` is 0, 1, ..., n-1 with n >= at_least."""
    assert indices == list(range(len(indices))), f'{what}: not a prefix of what was written'
    assert len(indices) >= at_least, f'{what}: {len(indices)} messages, expected >= {at_least}'


def run_repair(bag_dir: Path, dry_run: bool = False) -> tuple[int, str, str]:
    """``dnc-mpc bag repair DIR`` in process: (exit code, stdout, stderr)."""
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        code = bag_cli.run(argparse.Namespace(action='repair', bag=str(bag_dir),
                                              dry_run=dry_run))
    return code, out.getvalue(), err.getvalue()


def repair_and_check(bag_dir: Path, at_least: int) -> int:
    """Repair, then check the bag: a prefix of >= at_least messages, monotone stamps, and a
    second repair has nothing to do. Returns the message count."""
    code, out, err = run_repair(bag_dir)
    assert code == 0, err
    assert len(out.strip().splitlines()) >= 1 and 'Traceback' not in out + err
    indices = read_indices(bag_dir)
    assert_prefix(indices, at_least, f'{bag_dir} after repair')
    summary = summarize_bag(bag_dir)
    assert all(entry['monotone'] for entry in summary.values()), summary
    assert sum(entry['count'] for entry in summary.values()) == len(indices)
    code, out, _ = run_repair(bag_dir)
    assert code == 0 and 'nothing to repair' in out, out
    return len(indices)


# ---------------------------------------------------------------------------------------------
# Killing a writer process

def reported_checkpoint(child: NodeProcess) -> int:
    """The last ``checkpoint <n>`` the child printed (0 if none)."""
    found = re.findall(r'^checkpoint (\d+)$', child.read_stdout(), re.MULTILINE)
    return int(found[-1]) if found else 0


def start_writer(tmp_path: Path, name: str, *args: str) -> tuple[NodeProcess, Path]:
    bag_dir = tmp_path / name
    child = NodeProcess([sys.executable, WRITER, str(bag_dir), *args], tmp_path / 'logs',
                        name=name, env={'PYTHONPATH': os.pathsep.join(
                            [str(REPO_ROOT), os.environ.get('PYTHONPATH', '')])})
    return child.start(), bag_dir


def kill(child: NodeProcess) -> int:
    """SIGKILL the child; the last checkpoint it reported before it died."""
    child.send_signal(signal.SIGKILL)
    assert child.stop(signal.SIGKILL) == -signal.SIGKILL, child.read_stderr()
    return reported_checkpoint(child)


def wait_for_checkpoints(child: NodeProcess, count: int, timeout: float = 60.0) -> None:
    deadline = time.monotonic() + timeout
    while len(re.findall(r'^checkpoint ', child.read_stdout(), re.MULTILINE)) < count:
        assert child.poll() is None, child.read_stderr()
        assert time.monotonic() < deadline, f'{count} checkpoints not reported'
        time.sleep(0.01)


def test_kill_before_the_first_message(tmp_path: Path) -> None:
    child, bag_dir = start_writer(tmp_path, 'paused', '--pause')
    try:
        child.wait_for_output('open', timeout=60)
        assert kill(child) == 0
    finally:
        child.stop(signal.SIGKILL)
    assert read_indices(bag_dir) == []
    assert sorted(p.name for p in bag_dir.iterdir()) == ['metadata.yaml', 'paused.mcap']
    assert list(tmp_path.glob('.paused.*')) == []   # the staging directory was renamed
    repair_and_check(bag_dir, 0)


def test_kill_right_after_open(tmp_path: Path) -> None:
    child, bag_dir = start_writer(tmp_path, 'just_open')
    try:
        child.wait_for_output('open', timeout=60)
        at_least = kill(child)
    finally:
        child.stop(signal.SIGKILL)
    assert_prefix(read_indices(bag_dir), at_least, 'right after open')
    repair_and_check(bag_dir, at_least)


@pytest.mark.parametrize('index_budget', [None, 500], ids=['indexed', 'index-over-budget'])
def test_kill_mid_run_after_several_checkpoints(tmp_path: Path, index_budget) -> None:
    args = [] if index_budget is None else ['--index-budget', str(index_budget)]
    child, bag_dir = start_writer(tmp_path, 'mid_run', *args)
    try:
        wait_for_checkpoints(child, 12)
        at_least = kill(child)
    finally:
        child.stop(signal.SIGKILL)
    assert at_least > AT_ZERO
    indices = read_indices(bag_dir)
    assert_prefix(indices, at_least, 'mid-run')
    scan = scan_mcap(next(bag_dir.glob('*.mcap')))
    assert scan.readable and not scan.complete    # left at a checkpoint, not closed
    assert scan.indexed == (index_budget is None)
    assert repair_and_check(bag_dir, len(indices)) == len(indices)
    assert scan_mcap(next(bag_dir.glob('*.mcap'))).complete
    assert list(bag_dir.glob('*.mcap.bak'))        # the replaced file was kept


@pytest.mark.slow   # 6 to 30 s
def test_kill_at_random_moments(tmp_path: Path) -> None:
    """Kills at random times after open and, a few, during start-up; at most one may land in
    a checkpoint's write (a window of some 0.1 ms per checkpoint, see docs/recording.md) and
    need the repair to open."""
    rng = random.Random(SEED)
    needed_repair: list[str] = []
    for k in range(RANDOM_KILLS):
        args = ['--index-budget', '500'] if k % 2 else []
        name = f'random_{k}'
        child, bag_dir = start_writer(tmp_path, name, *args)
        during_start = k % 7 == 3
        try:
            if during_start:
                time.sleep(rng.uniform(0.0, 1.0))
            else:
                child.wait_for_output('open', timeout=60)
                time.sleep(rng.uniform(0.0, 0.8))
            opened = 'open' in child.read_stdout()
            at_least = kill(child)
        finally:
            child.stop(signal.SIGKILL)
        what = f'kill {k} (seed {SEED})'
        if not bag_dir.exists():
            assert not opened, f'{what}: the bag was reported open but is gone'
            continue
        try:
            indices = read_indices(bag_dir)
        except Exception as exc:  # noqa: BLE001 - counted, and the repair must recover it
            needed_repair.append(f'{what}: {type(exc).__name__}: {exc}')
        else:
            assert_prefix(indices, at_least, what)
        repair_and_check(bag_dir, at_least)
    assert len(needed_repair) <= 1, needed_repair
    print(f'seed {SEED}: {len(needed_repair)} of {RANDOM_KILLS} kills needed the repair')


def test_idle_messages_at_stamp_zero_are_flushed_by_the_thread(tmp_path: Path) -> None:
    """Five messages at stamp 0 and then nothing (a recorder before the first /clock): the
    checkpoint thread puts them on disk without another write."""
    child, bag_dir = start_writer(tmp_path, 'idle', '--idle-after', '5',
                                  '--flush-interval', '0.2')
    try:
        wait_for_checkpoints(child, 1)
        at_least = kill(child)
    finally:
        child.stop(signal.SIGKILL)
    assert at_least == 5
    assert read_indices(bag_dir) == [0, 1, 2, 3, 4]


def test_sqlite3_kill_mid_run(tmp_path: Path) -> None:
    child, bag_dir = start_writer(tmp_path, 'sqlite', '--storage', 'sqlite3')
    try:
        wait_for_checkpoints(child, 5)
        at_least = kill(child)
    finally:
        child.stop(signal.SIGKILL)
    assert_prefix(read_indices(bag_dir), at_least, 'sqlite3 mid-run')
    repair_and_check(bag_dir, at_least)


def _recorded_velocities(bag_dir: Path) -> list[float]:
    return [m.msg.twist.linear.x for m in read_bag(bag_dir) if m.topic == '/vehicle/velocity']


@pytest.mark.ros
def test_recorder_node_killed_during_a_run(tmp_path: Path) -> None:
    """The real bag_recorder, SIGKILLed while samples come in: its bag opens as it is (or, if
    the kill tore the checkpoint being written, after the repair) and
    holds every sample the recorder had checkpointed (it is read while the recorder runs)."""
    from geometry_msgs.msg import TwistStamped
    from rclpy.duration import Duration
    from rosgraph_msgs.msg import Clock

    from dnc_mpc_ros.ros_common.messages import SAMPLE_QOS

    ts_ns = 10_000_000
    bag_dir = tmp_path / 'bag'
    recorder = NodeProcess.module('dnc_mpc_ros.nodes.bag_recorder', tmp_path / 'logs',
                                  ros_args=['-p', f'output:={bag_dir}',
                                            '-p', 'flush_interval:=0.2',
                                            '-p', 'plant_writer:=probe',
                                            '-p', 'controllers:=[probe]'])

    def publish(pubs, k: int) -> None:
        clock, velocity = pubs
        clock.publish(clock_msg(k * ts_ns))
        velocity.publish(twist_msg(float(k)))

    with RosHarness() as ros, recorder:
        recorder.wait_for_output(f'recording {len(TOPIC_TYPES)} topics', timeout=60)
        probe = ros.node('probe')
        pubs = (probe.create_publisher(Clock, ifc.TOPIC_CLOCK, 10),
                probe.create_publisher(TwistStamped, ifc.TOPIC_VELOCITY, SAMPLE_QOS))
        prime_recorder(recorder, probe)      # its graph names the probe (a discovery lag)
        wait_for_subscribers(ros, pubs, timeout=60)
        for k in range(1, 21):
            publish(pubs, k)
        assert all(p.wait_for_all_acked(Duration(seconds=10)) for p in pubs)
        deadline = time.monotonic() + 60       # a wait for the checkpoint, not a timing check
        on_disk: list[float] = []
        while len(on_disk) < 20:
            assert time.monotonic() < deadline, f'only {on_disk} on disk'
            assert recorder.poll() is None, recorder.read_stderr()
            try:
                on_disk = _recorded_velocities(bag_dir)   # the live bag opens as it is
            except Exception:  # noqa: BLE001 - a read during a checkpoint's write: again
                pass
            time.sleep(0.05)
        for k in range(21, 61):
            publish(pubs, k)
        recorder.send_signal(signal.SIGKILL)
        assert recorder.stop(signal.SIGKILL) == -signal.SIGKILL

    try:
        velocities = _recorded_velocities(bag_dir)
    except BagNeedsRepairError:
        # the kill landed in a checkpoint's write (microseconds of each of the recorder's
        # checkpoints, one per sample with durable_ack): the repair must recover them all
        velocities = None
    else:
        assert all(entry['monotone'] for entry in summarize_bag(bag_dir).values())
    code, out, err = run_repair(bag_dir)
    assert code == 0, err
    repaired = _recorded_velocities(bag_dir)
    if velocities is None:
        velocities = repaired
    assert velocities == [float(k) for k in range(1, len(velocities) + 1)]
    assert len(velocities) >= 20
    assert repaired[:len(velocities)] == velocities
    assert run_repair(bag_dir)[1].count('nothing to repair') == 1


@pytest.mark.ros
def test_recorder_flush_interval_parameter(tmp_path: Path) -> None:
    from rclpy.exceptions import InvalidParameterValueException
    from rclpy.parameter import Parameter

    from dnc_mpc_ros.nodes.bag_recorder import BagRecorderNode

    def recorder(ros: RosHarness, name: str, value: float) -> BagRecorderNode:
        return BagRecorderNode(context=ros.context, parameter_overrides=[
            Parameter('output', value=str(tmp_path / name)),
            Parameter('flush_interval', value=value)])

    with RosHarness() as ros:
        node = ros.add(recorder(ros, 'bag', 0.5))
        assert node.bag.flush_interval == 0.5
        descriptor = node.describe_parameter('flush_interval')
        assert descriptor.read_only and descriptor.description
        assert descriptor.floating_point_range[0].from_value > 0
        with pytest.raises(InvalidParameterValueException):
            recorder(ros, 'bad', 0.0)
    assert not (tmp_path / 'bad').exists()


# ---------------------------------------------------------------------------------------------
# In process: checkpoint states, cut, torn and corrupted files

def _write(bag: BagWriter, start: int, count: int) -> int:
    for i in range(start, start + count):
        bag.write(*message(i))
    return start + count


@pytest.mark.parametrize('index_budget', [None, 600], ids=['indexed', 'index-over-budget'])
def test_every_checkpoint_state_opens(tmp_path: Path, monkeypatch, index_budget) -> None:
    """What is on disk after each checkpoint (a kill at that moment) opens and holds exactly
    the messages checkpointed; messages written after it are not claimed."""
    if index_budget is not None:
        monkeypatch.setattr(bag_mcap, 'CHECKPOINT_INDEX_BYTES', index_budget)
    bag = BagWriter(tmp_path / 'bag', TOPICS, flush_interval=None)
    n = 0
    for k in range(12):
        snapshot = tmp_path / f'state_{k}'
        shutil.copytree(bag.path, snapshot)
        assert read_indices(snapshot) == list(range(n)), k
        n = _write(bag, n, 7 + 13 * k)
        assert bag.checkpointed == n - 7 - 13 * k     # written, not yet on disk
        assert bag.checkpoint()
        assert not bag.checkpoint()                  # nothing new: no rewrite
    bag.close()
    assert read_indices(bag.path) == list(range(n))
    assert scan_mcap(bag.path / 'bag.mcap').complete
    code, out, _ = run_repair(bag.path)
    assert code == 0 and 'nothing to repair' in out


def test_full_chunk_is_checkpointed_without_a_timer(tmp_path: Path) -> None:
    with BagWriter(tmp_path / 'bag', TOPICS, flush_interval=None) as bag:
        n = 1200                      # ~1.2 MB of records
        for i in range(n):
            text = f'{i}:'.encode() + b'y' * 1000 + b'\x00'
            bag.write('/s', i, b'\x00\x01\x00\x00' + struct.pack('<I', len(text)) + text)
        assert bag.checkpoints >= 1 and 0 < bag.checkpointed < n
        snapshot = tmp_path / 'snapshot'
        shutil.copytree(bag.path, snapshot)
    assert read_indices(snapshot) == list(range(len(read_indices(snapshot))))
    assert len(read_indices(bag.path)) == n


def test_writer_thread_flushes_within_the_interval_without_writes(tmp_path: Path) -> None:
    with BagWriter(tmp_path / 'bag', TOPICS, flush_interval=0.1) as bag:
        _write(bag, 0, 3)
        deadline = time.monotonic() + 30   # a wait, not a timing assertion
        while bag.checkpointed < 3 and time.monotonic() < deadline:
            time.sleep(0.01)
        assert bag.checkpointed == 3
        snapshot = tmp_path / 'snapshot'
        shutil.copytree(bag.path, snapshot)
    assert read_indices(snapshot) == [0, 1, 2]


def _finished_bag(tmp_path: Path, chunks: int = 25) -> tuple[Path, list[tuple[int, int]]]:
    """A closed bag of ``chunks`` checkpoints; (its MCAP file, [(chunk record end, messages
    in chunks up to it)])."""
    bag = BagWriter(tmp_path / 'bag', TOPICS, flush_interval=None)
    n = 0
    for k in range(chunks):
        n = _write(bag, n, 5 + 3 * k)
        bag.checkpoint()
    bag.close()
    path = bag.path / 'bag.mcap'
    scan = scan_mcap(path)
    ends, total = [], 0
    with open(path, 'rb') as stream:
        for _, offset, length in scan.spans:
            stream.seek(offset + 1 + 8)
            body = stream.read(length)
            total += sum(1 for _ in _chunk_messages(body))
            ends.append((offset + 9 + length, total))
    assert total == n
    return path, ends


def _chunk_messages(body: bytes):
    from dnc_mpc_ros.recording.scan import chunk_record_spans, chunk_records
    for opcode, _, _ in chunk_record_spans(chunk_records(body)):
        if opcode == 0x05:
            yield opcode


def _header_end(path: Path) -> int:
    data = path.read_bytes()
    (length,) = struct.unpack_from('<Q', data, 9)
    return 8 + 9 + length


def _expected_after_cut(ends: list[tuple[int, int]], cut: int) -> int:
    return max((count for end, count in ends if end <= cut), default=0)


@pytest.mark.slow   # 6 to 30 s
def test_truncated_at_many_offsets_repairs_to_a_prefix(tmp_path: Path) -> None:
    path, ends = _finished_bag(tmp_path)
    data = path.read_bytes()
    header_end = _header_end(path)
    rng = random.Random(SEED)
    cuts = set(range(0, 400, 13)) | {end + d for end, _ in ends for d in (-1, 0)}
    cuts |= {rng.randrange(len(data)) for _ in range(40)} | {len(data) - d for d in range(1, 12)}
    for k, cut in enumerate(sorted(c for c in cuts if 0 <= c < len(data))):
        bag_dir = tmp_path / f'cut_{cut}'
        bag_dir.mkdir()
        (bag_dir / 'bag.mcap').write_bytes(data[:cut])
        if cut % 2:   # with and without the metadata.yaml of the whole bag
            shutil.copy(path.parent / 'metadata.yaml', bag_dir)
        code, out, err = run_repair(bag_dir)
        if cut < header_end:
            assert code == 2 and len(err.strip().splitlines()) == 1, (cut, out, err)
            assert 'nothing to recover' in err and 'Traceback' not in err
        else:
            assert code == 0, (cut, err)
            indices = read_indices(bag_dir)
            assert_prefix(indices, _expected_after_cut(ends, cut), f'cut at {cut}')
            if k % 5 == 0:
                assert all(e['monotone'] for e in summarize_bag(bag_dir).values())
        shutil.rmtree(bag_dir)


@pytest.mark.slow   # 6 to 30 s
def test_torn_checkpoint_write_is_repaired(tmp_path: Path) -> None:
    """A kill during a checkpoint's pwrite leaves the new bytes up to some point over the old
    tail: reading it as it is gives the previous checkpoint's messages or is refused with the
    repair named (never rosbags' own failure, which can be a MemoryError), and bag repair
    recovers at least everything of the previous checkpoint."""
    bag = BagWriter(tmp_path / 'bag', TOPICS, flush_interval=None)
    n, states = 0, []
    for k in range(6):
        n = _write(bag, n, 300 + 50 * k)
        bag.checkpoint()
        states.append(((bag.path / 'bag.mcap').read_bytes(),
                       (bag.path / 'metadata.yaml').read_text(), n))
    bag.close()
    rng = random.Random(SEED)
    refused = 0
    for (old, meta, old_count), (new, _, _) in zip(states, states[1:]):
        tail_start = next(i for i, (a, b) in enumerate(zip(old, new)) if a != b)
        for written in sorted({1, 9, 100, len(new) - tail_start - 1,
                               *(rng.randrange(len(new) - tail_start) for _ in range(3))}):
            torn = new[:tail_start + written] + old[tail_start + written:]
            bag_dir = tmp_path / f'torn_{old_count}_{written}'
            bag_dir.mkdir()
            (bag_dir / 'bag.mcap').write_bytes(torn)
            (bag_dir / 'metadata.yaml').write_text(meta)
            try:
                with open_bag(bag_dir) as reader:
                    as_left = [index_of(c.topic, raw) for c, _, raw in reader.messages()]
            except BagNeedsRepairError as exc:
                refused += 1
                assert str(exc).startswith(f'{bag_dir / "bag.mcap"}: does not open as it is')
                assert f'`dnc-mpc bag repair {bag_dir}`' in str(exc), exc
            else:
                assert_prefix(as_left, old_count, f'torn after {written} bytes, as left')
            assert repair_and_check(bag_dir, old_count) >= old_count
            shutil.rmtree(bag_dir)
    assert refused      # most tears do not open as they are


def test_corrupted_chunk_ends_the_recovered_prefix(tmp_path: Path) -> None:
    path, ends = _finished_bag(tmp_path, chunks=8)
    data = bytearray(path.read_bytes())
    end, _ = ends[4]
    data[end - 20] ^= 0xFF          # inside the 5th chunk's records: its CRC no longer holds
    path.write_bytes(bytes(data))
    (path.parent / 'metadata.yaml').unlink()
    code, out, err = run_repair(path.parent)
    assert code == 0, err
    assert 'CRC32 mismatch' in out
    assert_prefix(read_indices(path.parent), ends[3][1], 'corrupted')
    assert len(read_indices(path.parent)) == ends[3][1]


# ---------------------------------------------------------------------------------------------
# Repair: what it refuses, and healthy bags

def test_repair_refuses_a_bag_being_written(tmp_path: Path) -> None:
    with BagWriter(tmp_path / 'bag', TOPICS, flush_interval=None) as bag:
        _write(bag, 0, 10)
        bag.checkpoint()
        code, _, err = run_repair(bag.path)
        assert code == 2 and 'open for writing' in err
        out = io.StringIO()
        with contextlib.redirect_stdout(out):
            assert bag_cli.run(argparse.Namespace(action='info', bag=str(bag.path),
                                                  dry_run=False)) == 0
        assert 'being written' in out.getvalue() and '10 messages' in out.getvalue()


def test_repair_leaves_a_rosbags_written_bag_alone(tmp_path: Path) -> None:
    store = jazzy_typestore()
    with Writer(tmp_path / 'bag', version=9, storage_plugin=StoragePlugin.MCAP) as writer:
        conns = {t: writer.add_connection(t, ty, typestore=store) for t, ty in TOPICS.items()}
        for i in range(100):
            topic, stamp, raw = message(i)
            writer.write(conns[topic], stamp, raw)
    code, out, _ = run_repair(tmp_path / 'bag')
    assert code == 0 and 'nothing to repair (100 messages' in out, out
    # and cut in its middle (rosbags keeps schemas and channels in the first chunk)
    mcap = tmp_path / 'bag' / 'bag.mcap'
    mcap.write_bytes(mcap.read_bytes()[:-500])
    assert repair_and_check(tmp_path / 'bag', 100) == 100


@pytest.mark.parametrize(('setup', 'message_part'), [
    ('missing', 'does not exist'),
    ('empty', 'not a rosbag2 bag'),
    ('file', 'is not a directory'),
    ('garbage', 'does not start with the MCAP magic'),
    ('zero', 'is empty'),
])
def test_repair_errors_are_one_line_exit_2(tmp_path: Path, setup: str, message_part: str):
    target = tmp_path / 'bag'
    if setup == 'empty':
        target.mkdir()
    elif setup == 'file':
        target.write_text('x')
    elif setup in ('garbage', 'zero'):
        target.mkdir()
        (target / 'bag.mcap').write_bytes(b'not an mcap file at all' if setup == 'garbage'
                                          else b'')
    proc = subprocess.run([sys.executable, '-m', 'dnc_mpc_ros.cli.main', 'bag', 'repair',
                           str(target)], capture_output=True, text=True, timeout=120,
                          cwd=REPO_ROOT)
    assert proc.returncode == 2
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and message_part in lines[0], proc.stderr
    assert str(target) in lines[0] and 'Traceback' not in proc.stderr


def test_dry_run_and_info_change_nothing(tmp_path: Path) -> None:
    path, _ = _finished_bag(tmp_path, chunks=4)
    path.write_bytes(path.read_bytes()[:-100])
    before = sorted((p.name, p.stat().st_size) for p in path.parent.iterdir())
    code, out, _ = run_repair(path.parent, dry_run=True)
    assert code == 0 and 'would recover' in out
    proc = subprocess.run([sys.executable, '-m', 'dnc_mpc_ros.cli.main', 'bag', 'info',
                           str(path.parent)], capture_output=True, text=True, timeout=120,
                          cwd=REPO_ROOT)
    assert proc.returncode == 0 and 'needs repair' in proc.stdout, proc.stderr
    assert sorted((p.name, p.stat().st_size) for p in path.parent.iterdir()) == before


def test_a_bag_being_written_that_does_not_open_is_named_so(tmp_path: Path) -> None:
    """A reader that meets a tail being rewritten (the lock held by the writer) is told the
    bag is being written, not rosbags' own error and not the repair."""
    with BagWriter(tmp_path / 'bag', TOPICS, flush_interval=None) as bag:
        _write(bag, 0, 30)
        bag.checkpoint()
        mcap = bag.path / 'bag.mcap'
        data = mcap.read_bytes()
        cut = mcap.stat().st_size - 40
        with open(mcap, 'r+b') as fh:     # a tail in the middle of its rewrite
            fh.seek(cut)
            fh.write(b'\xff' * 40)
        with pytest.raises(BagBeingWrittenError, match='a running recorder rewrote it'):
            read_bag(bag.path)
        with open(mcap, 'r+b') as fh:
            fh.write(data)
    assert read_indices(bag.path) == list(range(30))
