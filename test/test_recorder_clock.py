"""The recorder takes /clock only from its pinned writer (``plant_writer``, ``vehicle_sim``).

/clock gives the bag its stamps and, echoed on ``recording/progress``, the acknowledgements a
paced lock-step simulator waits for. Here a rogue /clock writer under a foreign name, an
impostor named ``vehicle_sim`` in a participant of its own (a second context, sending) and one
in a process of its own (``dnc_mpc_ros.faults.impostor``) send forged ticks before and after
the genuine writer: the expectations (the stamps in the bag, the acknowledgements, the GIDs in
the log) come from what the genuine writer sent and from the ROS graph, never from the guard.
Each recorder has a node name of its own: rcl keeps one /rosout publisher per logger name for
the whole process.
"""
from __future__ import annotations

import sys
from pathlib import Path

import pytest
from builtin_interfaces.msg import Time
from geometry_msgs.msg import TwistStamped
from rcl_interfaces.msg import Log
from rclpy.parameter import Parameter
from rclpy.serialization import serialize_message
from ros_helpers import NodeProcess, RosHarness, RosoutLog
from rosgraph_msgs.msg import Clock

from dnc_mpc_ros import interface as ifc
from dnc_mpc_ros.faults.impostor import READY
from dnc_mpc_ros.nodes.bag_recorder import BagRecorderNode
from dnc_mpc_ros.recording.bags import read_bag
from dnc_mpc_ros.ros_common import sources
from dnc_mpc_ros.ros_common.messages import SAMPLE_QOS
from dnc_mpc_ros.ros_common.pinned_subscription import gid_hex

pytestmark = pytest.mark.ros   # ROS nodes or processes: make test, not make check

TS_NS = 10_000_000               # 10 ms sample time, ns
#: a forged tick: far ahead of every genuine one (a stamp taken from it would never come back)
FORGED_NS = 1_000_000 * TS_NS
CLOCK = ifc.TOPIC_CLOCK
VELOCITY = '/' + ifc.TOPIC_VELOCITY


def clock(ns: int) -> Clock:
    return Clock(clock=Time(sec=ns // 1_000_000_000, nanosec=ns % 1_000_000_000))


def clock_ns(msg: Clock) -> int:
    return msg.clock.sec * 1_000_000_000 + msg.clock.nanosec


def velocity(v: float) -> bytes:
    msg = TwistStamped()
    msg.twist.linear.x = float(v)
    return serialize_message(msg)


def clock_gids(node, name: str) -> list[str]:
    """The GIDs (dotted hex) of the /clock publishers the graph names ``name``."""
    return [gid_hex(bytes(i.endpoint_gid)[:16]) for i in node.get_publishers_info_by_topic(CLOCK)
            if i.node_name == name]


class Sim:
    """A simulator's /clock and velocity publishers on one node (the recorder takes both only
    from its ``plant_writer``, ``vehicle_sim``)."""

    def __init__(self, node) -> None:
        self.clock = node.create_publisher(Clock, CLOCK, SAMPLE_QOS)
        self.velocity = node.create_publisher(TwistStamped, ifc.TOPIC_VELOCITY, SAMPLE_QOS)

    def publish(self, msg: Clock) -> None:
        self.clock.publish(msg)

    def get_subscription_count(self) -> int:
        return min(self.clock.get_subscription_count(),
                   self.velocity.get_subscription_count())


class Rig:
    """An in-process recorder of /clock and the velocity (acknowledging each /clock at once:
    no wheel states recorded) with a node name of its own, its /rosout lines and what it
    acknowledged on recording/progress."""

    made = 0

    def __init__(self, ros: RosHarness, tmp_path: Path) -> None:
        Rig.made += 1
        self.ros = ros
        self.name = f'clock_recorder_{Rig.made}'
        self.log = RosoutLog(ros, f'clock_rosout_{Rig.made}')
        self.bag = tmp_path / 'bag'
        self.recorder = ros.add(BagRecorderNode(
            context=ros.context, cli_args=['--ros-args', '-r', f'__node:={self.name}'],
            parameter_overrides=[Parameter('output', value=str(self.bag)),
                                 Parameter('topics', value=[CLOCK, ifc.TOPIC_VELOCITY])]))
        self.acks: list[int] = []
        probe = ros.node(f'ack_probe_{Rig.made}')
        self.ack_sub = probe.create_subscription(
            Clock, ifc.TOPIC_RECORDER_PROGRESS, lambda m: self.acks.append(clock_ns(m)),
            SAMPLE_QOS)
        ros.spin_until(lambda: CLOCK in self.recorder.subscriptions_by_topic
                       and self.ack_sub.get_publisher_count() >= 1, 10.0,
                       'the recorder subscribed /clock')

    @property
    def refused(self) -> int:
        return self.recorder.guard.refused_on(CLOCK)

    def listed(self, *pubs) -> None:
        """Until the recorder's graph names as many /clock publishers as ``pubs`` and each
        has matched."""
        self.ros.spin_until(lambda: all(p.get_subscription_count() >= 1 for p in pubs)
                            and len([i for i in self.recorder.get_publishers_info_by_topic(
                                CLOCK) if i.node_name != sources.UNKNOWN_NODE]) == len(pubs),
                            10.0, 'the /clock writers listed')

    def refuse(self, pub, ns: int) -> None:
        """``pub`` sends the tick ``ns``; until the recorder has refused it."""
        n = self.refused
        pub.publish(clock(ns))
        self.ros.spin_until(lambda: self.refused == n + 1, 5.0, f'the tick {ns} refused')

    def genuine(self, pub: Sim, k: int) -> None:
        """Sample k: ``pub``'s tick, acknowledged, then its velocity k (recorded at its
        stamp)."""
        acked = len(self.acks)
        pub.publish(clock(k * TS_NS))
        self.ros.spin_until(lambda: len(self.acks) == acked + 1, 5.0, f'tick {k} acknowledged')
        recorded = self.recorder.counts[VELOCITY]
        pub.velocity.publish(velocity(k))
        self.ros.spin_until(lambda: self.recorder.counts[VELOCITY] == recorded + 1, 5.0,
                            f'velocity {k} recorded')

    def errors(self, gid: str) -> list[str]:
        """The recorder's ERROR lines naming ``gid``."""
        return [t for t in self.log.texts(self.name, Log.ERROR) if f'(gid {gid})' in t]

    def close(self) -> tuple[list[tuple[int, int]], list[tuple[int, float]]]:
        """Close the bag (the node still spinning, so its summary reaches /rosout); the bag's
        /clock as (stamp, tick) and velocities as (stamp, value)."""
        self.recorder.on_process_exit()
        msgs = read_bag(self.bag)
        return ([(m.stamp_ns, clock_ns(m.msg)) for m in msgs if m.topic == CLOCK],
                [(m.stamp_ns, m.msg.twist.linear.x) for m in msgs if m.topic == VELOCITY])


def test_a_foreign_clock_writer_before_and_after_the_genuine_one_is_refused(ros, tmp_path):
    """The recorder is ready before any /clock writer exists (the simulator is pinned at its
    first tick). A rogue sends a forged tick before the simulator exists, and one before and
    after each genuine tick: the bag's stamps and the acknowledgements are the genuine ticks
    only, the rogue is logged once at ERROR with its GID, and the close names it."""
    rig = Rig(ros, tmp_path)
    rogue = ros.node('rogue_clock').create_publisher(Clock, CLOCK, SAMPLE_QOS)
    rig.listed(rogue)
    rig.refuse(rogue, FORGED_NS)
    ros.spin_for(0.2)
    assert rig.acks == [] and rig.recorder.stamp_ns == 0
    sim = Sim(ros.node(ifc.SIMULATOR_NODE))
    rig.listed(rogue, sim)
    for k in range(1, 6):
        rig.refuse(rogue, FORGED_NS + k)
        rig.genuine(sim, k)
        rig.refuse(rogue, FORGED_NS + 100 + k)
    assert rig.acks == [k * TS_NS for k in range(1, 6)]
    (genuine,) = clock_gids(rig.recorder, ifc.SIMULATOR_NODE)
    (forger,) = clock_gids(rig.recorder, 'rogue_clock')
    assert rig.recorder.guard.pinned(CLOCK) == {'/vehicle_sim': genuine}
    assert rig.recorder.guard.refusals(CLOCK)[forger] == (
        '/rogue_clock', 'not a writer of this topic', 11)
    bag_clock, velocities = rig.close()
    assert bag_clock == [(k * TS_NS, k * TS_NS) for k in range(1, 6)]
    assert velocities == [(k * TS_NS, float(k)) for k in range(1, 6)]
    refusal = rig.log.wait_for(rig.name, 'foreign publisher on /clock: /rogue_clock',
                               forger, 'not a writer of this topic', level=Log.ERROR)
    assert f'only /vehicle_sim (gid {genuine})' in refusal or 'not pinned yet' in refusal
    # once, not per message: 11 refused, one line with the reason (and, if the graph showed
    # the rogue before it sent, one more at its appearance)
    lines = rig.errors(forger)
    assert len([t for t in lines if 'not a writer of this topic' in t]) == 1
    assert len(lines) <= 2
    summary = rig.log.wait_for(rig.name, 'refused 11 messages', level=Log.WARN)
    assert f'of /rogue_clock (gid {forger}); only /vehicle_sim (gid {genuine})' in summary


def test_an_impostor_named_vehicle_sim_after_the_genuine_one_is_refused(ros, other, tmp_path):
    """The simulator is there before the recorder (pinned when the recorder subscribes
    /clock); an impostor of its name in a participant of its own then sends a forged tick
    before and after each genuine one: refused as an impersonation (ERROR with its GID),
    the stamps and acknowledgements are the genuine ones."""
    sim = Sim(ros.node(ifc.SIMULATOR_NODE))
    rig = Rig(ros, tmp_path)
    rig.listed(sim)
    (genuine,) = clock_gids(rig.recorder, ifc.SIMULATOR_NODE)
    assert rig.recorder.guard.pinned(CLOCK) == {'/vehicle_sim': genuine}   # before any tick
    rig.genuine(sim, 1)
    impostor = other.node(ifc.SIMULATOR_NODE).create_publisher(Clock, CLOCK, SAMPLE_QOS)
    rig.listed(sim, impostor)
    (forger,) = [g for g in clock_gids(rig.recorder, ifc.SIMULATOR_NODE) if g != genuine]
    for k in range(2, 6):
        rig.refuse(impostor, FORGED_NS + k)
        rig.genuine(sim, k)
        rig.refuse(impostor, FORGED_NS + 100 + k)
    assert rig.acks == [k * TS_NS for k in range(1, 6)]
    assert rig.recorder.guard.pinned(CLOCK) == {'/vehicle_sim': genuine}
    name, reason, count = rig.recorder.guard.refusals(CLOCK)[forger]
    assert (name, count) == ('/vehicle_sim', 8) and 'impersonation' in reason
    bag_clock, velocities = rig.close()
    assert bag_clock == [(k * TS_NS, k * TS_NS) for k in range(1, 6)]
    assert velocities == [(k * TS_NS, float(k)) for k in range(1, 6)]
    rig.log.wait_for(rig.name, 'foreign publisher on /clock: /vehicle_sim', forger,
                     'impersonation', level=Log.ERROR)
    assert len([t for t in rig.errors(forger) if 'impersonation' in t]) == 1


def test_an_impostor_process_before_the_genuine_one_is_a_duplicate(ros, tmp_path):
    """The recorder first, then a process named vehicle_sim (publishing nothing), then the
    genuine simulator: two endpoints under the name and none pinned, so the genuine ticks are
    refused too (ERROR, a duplicate node name) and nothing is stamped or acknowledged; once
    the impostor is gone the genuine writer is pinned and followed."""
    rig = Rig(ros, tmp_path)
    impostor = NodeProcess([sys.executable, '-m', 'dnc_mpc_ros.faults.impostor',
                            ifc.SIMULATOR_NODE, f'{CLOCK}={ifc.TYPE_CLOCK}'],
                           tmp_path / 'logs', name='impostor')
    with impostor:
        impostor.wait_for_output(READY, timeout=30.0)
        ros.spin_until(lambda: clock_gids(rig.recorder, ifc.SIMULATOR_NODE), 10.0,
                       'the impostor listed')
        (forger,) = clock_gids(rig.recorder, ifc.SIMULATOR_NODE)
        sim = Sim(ros.node(ifc.SIMULATOR_NODE))
        ros.spin_until(lambda: len(clock_gids(rig.recorder, ifc.SIMULATOR_NODE)) == 2
                       and sim.get_subscription_count() >= 1, 10.0, 'both listed')
        (genuine,) = [g for g in clock_gids(rig.recorder, ifc.SIMULATOR_NODE) if g != forger]
        rig.refuse(sim, 1 * TS_NS)
        ros.spin_for(0.2)
        assert rig.acks == [] and rig.recorder.stamp_ns == 0
        assert rig.recorder.guard.pinned(CLOCK) == {}
        rig.log.wait_for(rig.name, 'foreign publisher on /clock: /vehicle_sim', genuine,
                         'a duplicate node name', level=Log.ERROR)
        assert impostor.stop() == 0
    ros.spin_until(lambda: clock_gids(rig.recorder, ifc.SIMULATOR_NODE) == [genuine], 10.0,
                   'the impostor gone from the graph')
    ros.spin_for(sources.RECHECK_S)          # the genuine writer's refusal is looked up again
    for k in (2, 3):
        rig.genuine(sim, k)
    assert rig.acks == [2 * TS_NS, 3 * TS_NS]
    assert rig.recorder.guard.pinned(CLOCK) == {'/vehicle_sim': genuine}
    bag_clock, velocities = rig.close()
    assert bag_clock == [(2 * TS_NS, 2 * TS_NS), (3 * TS_NS, 3 * TS_NS)]
    assert velocities == [(2 * TS_NS, 2.0), (3 * TS_NS, 3.0)]
    rig.log.wait_for(rig.name, 'writer /vehicle_sim pinned', genuine, level=Log.INFO)


def test_a_restarted_simulator_is_re_pinned(ros, tmp_path):
    """The simulator goes (its endpoint leaves the graph) and a new one starts a new run:
    its endpoint is pinned instead (WARN naming both GIDs) and its ticks acknowledged; the
    stamps hold at the old run's latest (the bag stays monotone)."""
    rig = Rig(ros, tmp_path)
    first = ros.node(ifc.SIMULATOR_NODE)
    sim = Sim(first)
    rig.listed(sim)
    for k in (1, 2, 3):
        rig.genuine(sim, k)
    (old,) = clock_gids(rig.recorder, ifc.SIMULATOR_NODE)
    ros.remove(first)
    ros.spin_until(lambda: not rig.recorder.get_publishers_info_by_topic(CLOCK), 10.0,
                   'the old endpoint gone')
    restarted = Sim(ros.node(ifc.SIMULATOR_NODE))
    rig.listed(restarted)
    (new,) = clock_gids(rig.recorder, ifc.SIMULATOR_NODE)
    for k in (1, 2):                      # the new run's sim time starts again
        rig.genuine(restarted, k)
    assert rig.acks == [TS_NS, 2 * TS_NS, 3 * TS_NS, TS_NS, 2 * TS_NS]
    assert new != old and rig.recorder.guard.pinned(CLOCK) == {'/vehicle_sim': new}
    assert rig.refused == 0
    line = rig.log.wait_for(rig.name, 're-pinned', old, new)
    assert 'gone from the graph' in line
    bag_clock, velocities = rig.close()
    held = 3 * TS_NS
    assert sorted(bag_clock) == sorted([(TS_NS, TS_NS), (2 * TS_NS, 2 * TS_NS),
                                        (held, held), (held, TS_NS), (held, 2 * TS_NS)])
    assert sorted(velocities) == sorted([(TS_NS, 1.0), (2 * TS_NS, 2.0), (held, 3.0),
                                         (held, 1.0), (held, 2.0)])


def test_a_tick_before_the_graph_names_its_writer_is_kept_and_acknowledged(ros, tmp_path,
                                                                          monkeypatch):
    """The simulator's first tick comes while the recorder's graph does not list its writer
    yet (the graph is hidden from the recorder here): refused without an alarm and kept, then
    delivered, recorded and acknowledged by the survey once the graph names the writer, with
    no second tick to carry it."""
    rig = Rig(ros, tmp_path)
    sim = Sim(ros.node(ifc.SIMULATOR_NODE))
    rig.listed(sim)
    (genuine,) = clock_gids(rig.recorder, ifc.SIMULATOR_NODE)
    graph = rig.recorder.get_publishers_info_by_topic
    hidden = [True]
    monkeypatch.setattr(rig.recorder, 'get_publishers_info_by_topic',
                        lambda topic: [] if hidden[0] else graph(topic))
    rig.refuse(sim, 1 * TS_NS)
    ros.spin_for(0.3)                     # three surveys
    assert rig.acks == [] and rig.recorder.guard.pinned(CLOCK) == {}
    hidden[0] = False
    ros.spin_until(lambda: rig.acks == [TS_NS], 5.0, 'the kept tick acknowledged')
    assert rig.recorder.guard.pinned(CLOCK) == {'/vehicle_sim': genuine}
    assert rig.recorder.stamp_ns == TS_NS
    assert not rig.errors(genuine)
    bag_clock, _ = rig.close()
    assert bag_clock == [(TS_NS, TS_NS)]
    ros.spin_for(0.2)
    assert not [t for t in rig.log.texts(rig.name) if 'refused' in t]   # no writer to name
