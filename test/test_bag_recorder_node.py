"""The bag_recorder node: in process (isolated context) and as a child process (SIGINT/SIGTERM).

DDS traffic stays on loopback in this session's random domain (test/conftest.py).
"""
from __future__ import annotations

import signal
import subprocess
import sys
from pathlib import Path

import pytest
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from rclpy.duration import Duration
from rclpy.parameter import Parameter
from rclpy.qos import DurabilityPolicy, ReliabilityPolicy
from rclpy.serialization import serialize_message
from rosbags.rosbag2 import Reader
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import JointState
from geometry_msgs.msg import TwistStamped
from std_msgs.msg import Float64MultiArray

from dnc_mpc_ros import interface as ifc
from dnc_mpc_ros.nodes.bag_recorder import TOPIC_TYPES, BagRecorderNode
from dnc_mpc_ros.ros_common.messages import LATCHED_QOS, SAMPLE_QOS, array_to_msg, plan_msg
from dnc_mpc_ros.recording.bags import read_bag, summarize_bag
from ros_helpers import (
    NodeProcess,
    RosHarness,
    clock_msg,
    prime_recorder,
    twist_msg,
    wait_for_subscribers,
)

pytestmark = pytest.mark.ros   # ROS nodes or processes: make test, not make check

TS_NS = 10_000_000  # 10 ms sample time, ns
N_SAMPLES = 5
ACK_TIMEOUT = Duration(seconds=5)


def fq(topic: str) -> str:
    """Fully qualified name, as the recorder (root namespace) stores it in the bag."""
    return '/' + topic.lstrip('/')


def _recorder(ros: RosHarness, output: Path, **params) -> BagRecorderNode:
    overrides = [Parameter('output', value=str(output))]
    overrides += [Parameter(k, value=v) for k, v in params.items()]
    return ros.add(BagRecorderNode(context=ros.context, parameter_overrides=overrides))


def _samples(k: int) -> dict[str, object]:
    """The messages of sample k on the per-sample topics."""
    ns = k * TS_NS
    js = JointState(name=list(ifc.WHEELS), velocity=[10.0 + k] * 4, effort=[1.0 * k] * 4)
    js.header.stamp = clock_msg(ns).clock
    diag = DiagnosticArray(status=[DiagnosticStatus(name='wheel_controller', message='ok')])
    diag.header.stamp = js.header.stamp
    return {
        ifc.TOPIC_VELOCITY: twist_msg(20.0 + k),  # floats: an int here serializes as junk
        ifc.TOPIC_WHEEL_STATES: js,
        ifc.plan_topic('front_left'): plan_msg('front_left', ns, 0, [0.1 * k, 0.2 * k], TS_NS),
        ifc.TOPIC_DIAGNOSTICS: diag,
    }


def test_in_process_recording(tmp_path: Path) -> None:
    bag_dir = tmp_path / 'bag'
    with RosHarness() as ros:
        probe = ros.node('probe')
        # Published before the recorder exists: transient local must still deliver it.
        latched = probe.create_publisher(Float64MultiArray, ifc.TOPIC_LM_A, LATCHED_QOS)
        a_d = array_to_msg([[1.0, 0.01], [0.0, 0.99]], labels=('rows', 'cols'))
        latched.publish(a_d)

        # every topic (/clock too) only from probe
        recorder = _recorder(ros, bag_dir, plant_writer='probe', controllers=['probe'])
        clock_pub = probe.create_publisher(Clock, ifc.TOPIC_CLOCK, 10)
        pubs = {t: probe.create_publisher(type(m), t, SAMPLE_QOS) for t, m in _samples(0).items()}
        wait_for_subscribers(ros, [clock_pub, latched, *pubs.values()])
        ros.spin_until(lambda: recorder.counts[fq(ifc.TOPIC_LM_A)] == 1, what='latched a_d')

        published: dict[str, list[tuple[int, bytes]]] = {}
        for k in range(1, N_SAMPLES + 1):
            # DDS orders messages per topic, not across topics: let the tick land first.
            clock_pub.publish(clock_msg(k * TS_NS))
            ros.spin_until(lambda k=k: recorder.counts[ifc.TOPIC_CLOCK] == k, what=f'tick {k}')
            for topic, msg in _samples(k).items():
                # Publish pre-serialized bytes: FastCDR leaves alignment padding uninitialized,
                # so only the bytes actually sent can be compared with the bag byte for byte.
                raw = serialize_message(msg)
                pubs[topic].publish(raw)
                published.setdefault(fq(topic), []).append((k * TS_NS, raw))
            ros.spin_until(lambda k=k: recorder.counts[fq(ifc.TOPIC_VELOCITY)] == k,
                           what=f'sample {k} recorded')
        ros.spin_until(lambda: all(recorder.counts[t] == N_SAMPLES for t in published),
                       what='all samples recorded')
        assert recorder.counts[ifc.TOPIC_CLOCK] == N_SAMPLES
        assert recorder.errors == 0
        hashes = {t: probe.get_publishers_info_by_topic(t)[0].topic_type_hash
                  for t in [*published, ifc.TOPIC_CLOCK]}
        ros.remove(recorder)  # on_process_exit: flush and close
        assert recorder.bag.closed

    summary = summarize_bag(bag_dir)
    expected_types = {fq(t): msgtype for t, msgtype in TOPIC_TYPES.items()}
    assert {t: e['type'] for t, e in summary.items()} == expected_types
    assert all(entry['monotone'] for entry in summary.values())
    for topic in published:
        assert summary[topic]['count'] == N_SAMPLES, topic
        assert (summary[topic]['first_ns'], summary[topic]['last_ns']) == (TS_NS, N_SAMPLES * TS_NS)
    assert summary['/clock']['count'] == N_SAMPLES
    assert summary[fq(ifc.TOPIC_LM_A)]['count'] == 1
    assert summary[fq(ifc.TOPIC_LM_A)]['first_ns'] == 0  # before any /clock
    assert summary[fq(ifc.TOPIC_SIDESLIP)]['count'] == 0

    # The bag holds the very bytes that were published (raw subscriptions, no reserialize),
    # each stamped with the /clock of its sample.
    with Reader(bag_dir) as reader:
        stored: dict[str, list[tuple[int, bytes]]] = {}
        digests = {c.topic: c.digest for c in reader.connections}
        for conn, stamp_ns, raw in reader.messages():
            stored.setdefault(conn.topic, []).append((stamp_ns, bytes(raw)))
    for topic, items in published.items():
        assert stored[topic] == items, topic
    # The typestore's type hashes equal what the rclpy wheels advertise on the wire.
    for topic, type_hash in hashes.items():
        assert digests[topic] == str(type_hash), topic

    lm = [m for m in read_bag(bag_dir) if m.topic == fq(ifc.TOPIC_LM_A)]
    assert lm[0].msg == a_d


def test_stamps_hold_when_clock_goes_back_and_bad_bytes_do_not_crash(tmp_path: Path) -> None:
    bag_dir = tmp_path / 'bag'
    with RosHarness() as ros:
        recorder = _recorder(ros, bag_dir, topics=[ifc.TOPIC_VELOCITY, ifc.TOPIC_CLOCK])
        velocity = serialize_message(twist_msg(1.5))
        # Callbacks driven directly: the same code paths as a subscription, no DDS timing.
        recorder.on_clock(serialize_message(clock_msg(3 * TS_NS)))
        recorder.record('/vehicle/velocity', velocity)
        recorder.on_clock(serialize_message(clock_msg(1 * TS_NS)))  # sim time goes back
        recorder.record('/vehicle/velocity', velocity)
        recorder.on_clock(b'\x00\x01')  # undecodable Clock: logged, counted
        recorder.record('/vehicle/velocity', b'')  # rejected by the writer: logged, counted
        assert recorder.stamp_ns == 3 * TS_NS
        assert recorder.errors == 2
        assert recorder.counts == {'/vehicle/velocity': 3, '/clock': 2}
        ros.remove(recorder)
    messages = [(m.topic, m.stamp_ns) for m in read_bag(bag_dir)]
    assert messages == [('/clock', 3 * TS_NS), ('/vehicle/velocity', 3 * TS_NS),
                        ('/clock', 3 * TS_NS), ('/vehicle/velocity', 3 * TS_NS)]
    assert all(entry['monotone'] for entry in summarize_bag(bag_dir).values())


def test_clock_followed_even_when_not_recorded(tmp_path: Path) -> None:
    bag_dir = tmp_path / 'bag'
    with RosHarness() as ros:
        recorder = _recorder(ros, bag_dir, topics=['/vehicle/yaw_rate'])
        recorder.on_clock(serialize_message(clock_msg(7)))
        recorder.record('/vehicle/yaw_rate', serialize_message(twist_msg(0.1)))
        ros.remove(recorder)
    assert [(m.topic, m.stamp_ns) for m in read_bag(bag_dir)] == [('/vehicle/yaw_rate', 7)]


@pytest.mark.parametrize(('best_effort', 'reliability'), [
    (False, ReliabilityPolicy.RELIABLE), (True, ReliabilityPolicy.BEST_EFFORT)])
def test_clock_qos_parameter(tmp_path: Path, best_effort: bool, reliability) -> None:
    with RosHarness() as ros:
        recorder = _recorder(ros, tmp_path / 'bag', clock_best_effort=best_effort)
        ros.spin_until(lambda: '/clock' in recorder.subscriptions_by_topic, 5.0,
                       '/clock subscribed once connected')
        assert recorder.subscriptions_by_topic['/clock'].qos_profile.reliability == reliability
        latched = recorder.subscriptions_by_topic[fq(ifc.TOPIC_LM_U_SS)].qos_profile
        assert latched.durability == DurabilityPolicy.TRANSIENT_LOCAL


@pytest.mark.parametrize(('params', 'match'), [
    ({'topics': ['vehicle/velocity', 'vehicle/nope']}, r"'topics'.*'vehicle/nope'"),
    ({'output': ''}, r"'output'"),
    ({'plant_writer': ' '}, r"'plant_writer'"),
])
def test_bad_parameters_name_the_parameter(tmp_path: Path, params, match) -> None:
    with RosHarness() as ros:
        overrides = [Parameter('output', value=str(tmp_path / 'bag'))]
        overrides += [Parameter(k, value=v) for k, v in params.items()]
        with pytest.raises(ValueError, match=match):
            BagRecorderNode(context=ros.context, parameter_overrides=overrides)


def test_existing_output_is_not_overwritten(tmp_path: Path) -> None:
    (tmp_path / 'bag').mkdir()
    with RosHarness() as ros, pytest.raises(ValueError, match=r"'output'.*exists already"):
        _recorder(ros, tmp_path / 'bag')


# ---------------------------------------------------------------------------------------------
# As a separate OS process, the way `ros2 run dnc_mpc_ros bag_recorder` runs it.

def _record_five_samples(ros: RosHarness, recorder: NodeProcess, stop_signal: int) -> None:
    """Publish N_SAMPLES ticks and velocities to the recorder process, then signal it."""
    recorder.wait_for_output(f'recording {len(TOPIC_TYPES)} topics')
    probe = ros.node('probe')
    clock_pub = probe.create_publisher(Clock, ifc.TOPIC_CLOCK, 10)
    velocity_pub = probe.create_publisher(TwistStamped, ifc.TOPIC_VELOCITY, SAMPLE_QOS)
    prime_recorder(recorder, probe)                        # its graph names the probe
    wait_for_subscribers(ros, [clock_pub, velocity_pub])  # DDS discovery
    for k in range(1, N_SAMPLES + 1):
        clock_pub.publish(clock_msg(k * TS_NS))
        velocity_pub.publish(twist_msg(float(k)))
    # Reliable: acked means queued in the recorder; its shutdown drain takes it into the bag.
    # FastDDS acks fast right after matching, else only on its 3 s heartbeat: so publish at
    # once after matching (as here), and the wait is usually 0.1 s, sometimes 3 s.
    assert clock_pub.wait_for_all_acked(ACK_TIMEOUT), 'ticks not acknowledged'
    assert velocity_pub.wait_for_all_acked(ACK_TIMEOUT), 'velocities not acknowledged'
    recorder.stop(stop_signal)


@pytest.mark.parametrize('stop_signal', [signal.SIGINT, signal.SIGTERM], ids=['SIGINT', 'SIGTERM'])
def test_recorder_process_closes_bag_on_signal(tmp_path: Path, stop_signal: int) -> None:
    bag_dir = tmp_path / 'bag'
    recorder = NodeProcess.module('dnc_mpc_ros.nodes.bag_recorder', tmp_path / 'logs',
                                  ros_args=['-p', f'output:={bag_dir}',
                                            '-p', 'plant_writer:=probe',
                                            '-p', 'controllers:=[probe]'])
    with RosHarness() as ros, recorder:
        _record_five_samples(ros, recorder, stop_signal)

    assert recorder.returncode == 0, recorder.stderr
    assert not recorder.killed
    assert 'Traceback' not in recorder.stderr, recorder.stderr
    assert 'rosout' not in recorder.stderr, recorder.stderr  # no logging on a dead context
    assert f'to {bag_dir}' in recorder.stderr + recorder.stdout  # it says where it wrote
    summary = summarize_bag(bag_dir)
    assert summary['/vehicle/velocity']['count'] == N_SAMPLES
    assert summary['/clock']['count'] == N_SAMPLES
    assert summary['/clock']['last_ns'] == N_SAMPLES * TS_NS
    assert all(entry['monotone'] for entry in summary.values())
    messages = read_bag(bag_dir)
    assert [m.msg.twist.linear.x for m in messages if m.topic == '/vehicle/velocity'] == [
        float(k) for k in range(1, N_SAMPLES + 1)]
    # Across topics DDS keeps no order (a velocity may overtake its tick, e.g. while discovery
    # settles), so each stamp is *a* tick seen so far; exact stamping is tested in process.
    ticks = {0} | {k * TS_NS for k in range(1, N_SAMPLES + 1)}
    assert {m.stamp_ns for m in messages} <= ticks


def test_recorder_process_rejects_bad_parameter_without_traceback(tmp_path: Path) -> None:
    recorder = NodeProcess.module('dnc_mpc_ros.nodes.bag_recorder', tmp_path / 'logs',
                                  ros_args=['-p', 'topics:=[vehicle/nope]',
                                            '-p', f'output:={tmp_path / "bag"}'])
    with recorder:
        returncode = recorder.wait(timeout=20)
    assert returncode == 2
    assert "'vehicle/nope' is not a contract topic" in recorder.stderr
    assert 'Traceback' not in recorder.stderr
    assert not (tmp_path / 'bag').exists()


# ---------------------------------------------------------------------------------------------
# spin_node itself: a callback that never returns is left by a second signal, hook still run.

_HUNG_NODE = '''
import time
from rclpy.node import Node
from dnc_mpc_ros.ros_common.ros_main import spin_node

class Hung(Node):
    def __init__(self):
        super().__init__('hung')
        self.create_timer(0.01, self.hang)

    def hang(self):
        print('hanging', flush=True)
        while True:
            time.sleep(0.01)

    def on_process_exit(self):
        print('hook ran', flush=True)

raise SystemExit(spin_node(Hung))
'''


def test_spin_node_second_signal_forces_exit(tmp_path: Path) -> None:
    proc = NodeProcess([sys.executable, '-c', _HUNG_NODE], tmp_path, name='hung')
    with proc:
        proc.wait_for_output('hanging')
        proc.send_signal(signal.SIGINT)  # recorded; the callback does not return
        with pytest.raises(subprocess.TimeoutExpired):
            proc.wait_exit(timeout=0.3)
        assert proc.stop(signal.SIGINT) == 0  # the second one forces the way out
    assert not proc.killed
    assert 'hook ran' in proc.stdout
    assert 'Traceback' not in proc.stderr, proc.stderr


def test_with_wait_for_commands_clock_comes_only_after_the_command_publishers(tmp_path: Path):
    """The simulator waits for the recorder's /clock subscription: with wait_for_commands the
    recorder makes it only once it has matched a publisher on every torque command topic."""
    from geometry_msgs.msg import WrenchStamped
    with RosHarness() as ros:
        recorder = _recorder(ros, tmp_path / 'bag', wait_for_commands=True)
        ros.spin_for(0.6)
        assert '/clock' not in recorder.subscriptions_by_topic
        probe = ros.node('cmd_probe')
        pubs = [probe.create_publisher(WrenchStamped, ifc.torque_cmd_topic(w), SAMPLE_QOS)
                for w in ifc.WHEELS]
        ros.spin_until(lambda: '/clock' in recorder.subscriptions_by_topic, 10.0,
                       '/clock subscribed after the commands matched')
        assert all(p.get_subscription_count() >= 1 for p in pubs)


def _counts_status(name: str, counts: dict[str, int]) -> DiagnosticArray:
    from diagnostic_msgs.msg import KeyValue

    from dnc_mpc_ros.recording.delivery import published_values
    values = [KeyValue(key=k, value=str(v)) for k, v in published_values(counts).items()]
    return DiagnosticArray(status=[DiagnosticStatus(name=name, message='ok', values=values)])


@pytest.mark.parametrize('sent, code', [(5, 0), (3, 6)], ids=['complete', 'two_lost'])
def test_recorder_process_compares_counts_with_what_publishers_reported(
        tmp_path: Path, sent: int, code: int) -> None:
    """A publisher reports in /diagnostics that it published 5 velocities since its first
    status; when the bag holds fewer the recorder logs the gap and exits 6 (else 0). It also
    echoes every /clock on recording/progress (the simulator's pacing)."""
    with RosHarness() as ros, NodeProcess.module(
            'dnc_mpc_ros.nodes.bag_recorder', tmp_path,
            ros_args=['-p', f'output:={tmp_path / "bag"}',
                      '-p', 'plant_writer:=probe',
                      '-p', 'controllers:=[probe]']) as recorder:
        recorder.wait_for_output(f'recording {len(TOPIC_TYPES)} topics')
        probe = ros.node('probe')
        progress: list[Clock] = []
        probe.create_subscription(Clock, ifc.TOPIC_RECORDER_PROGRESS, progress.append,
                                  SAMPLE_QOS)
        clock_pub = probe.create_publisher(Clock, ifc.TOPIC_CLOCK, 10)
        velocity_pub = probe.create_publisher(TwistStamped, ifc.TOPIC_VELOCITY, SAMPLE_QOS)
        diag_pub = probe.create_publisher(DiagnosticArray, ifc.TOPIC_DIAGNOSTICS, SAMPLE_QOS)
        prime_recorder(recorder, probe)                    # its graph names the probe
        wait_for_subscribers(ros, [clock_pub, velocity_pub, diag_pub])
        diag_pub.publish(_counts_status('probe', {fq(ifc.TOPIC_VELOCITY): 0,
                                                  ifc.TOPIC_DIAGNOSTICS: 1}))
        for k in range(1, sent + 1):
            clock_pub.publish(clock_msg(k * TS_NS))
            velocity_pub.publish(twist_msg(float(k)))
        diag_pub.publish(_counts_status('probe', {fq(ifc.TOPIC_VELOCITY): 5,
                                                  ifc.TOPIC_DIAGNOSTICS: 2}))
        for pub in (clock_pub, velocity_pub, diag_pub):
            assert pub.wait_for_all_acked(ACK_TIMEOUT)
        ros.spin_until(lambda: len(progress) == sent, 5.0, what='progress of every clock')
        rc = recorder.stop(signal.SIGINT)
    assert rc == code, recorder.stderr
    assert [p.clock.nanosec for p in progress] == [k * TS_NS for k in range(1, sent + 1)]
    if code:
        assert ('incomplete recording: /vehicle/velocity: recorded 3 of 5 published by probe '
                '(2 lost)') in recorder.stderr
    else:
        assert 'complete: every topic holds what its publishers reported' in recorder.stderr
