"""The recorder records each single-writer topic only from its pinned writer, and ``dnc-mpc
run`` names those writers for every mode.

A rogue (a foreign node name) starts before the genuine writer and sends forged messages before
and after each genuine one; an impostor (the genuine writer's own name, in a participant of its
own) joins once the genuine writer is pinned and does the same. On a state topic (the
simulator's ``vehicle/velocity``) and on a command topic (``wheel/front_left/torque_cmd``): the
bag's topic holds the genuine messages only, each writer is logged at ERROR with its GID (once),
the close names the refused count, and the delivery check (the genuine writer's own published
count on /diagnostics against the bag) passes. The expectations come from what the genuine
writer sent and from the ROS graph, never from the guard. Each recorder has a node name of its
own (rcl keeps one /rosout publisher per logger name for the whole process).
"""
from __future__ import annotations

from pathlib import Path

import pytest
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from geometry_msgs.msg import TwistStamped, WrenchStamped
from rcl_interfaces.msg import Log
from rclpy.parameter import Parameter
from ros_helpers import RosoutLog, clock_msg, twist_msg
from rosgraph_msgs.msg import Clock

from dnc_mpc_ros import interface as ifc
from dnc_mpc_ros.modes import Mode
from dnc_mpc_ros.nodes.bag_recorder import BagRecorderNode
from dnc_mpc_ros.recording.bags import read_bag
from dnc_mpc_ros.recording.delivery import check_messages, published_values
from dnc_mpc_ros.ros_common.messages import SAMPLE_QOS
from dnc_mpc_ros.ros_common.pinned_subscription import gid_hex
from dnc_mpc_ros.runner.run import RunSpec, commands
from dnc_mpc_ros.interface import command_writers

TS_NS = 10_000_000
CLOCK = ifc.TOPIC_CLOCK
FORGED = 1000.0                     # a forged value: no genuine message carries it
CMD = ifc.torque_cmd_topic('front_left')


def wrench(v: float) -> WrenchStamped:
    msg = WrenchStamped()
    msg.wrench.torque.y = float(v)
    return msg


#: topic under attack -> (message type, message of a value, the value of a message, writer)
TOPICS = {
    ifc.TOPIC_VELOCITY: (TwistStamped, twist_msg, lambda m: m.twist.linear.x,
                         ifc.SIMULATOR_NODE),
    CMD: (WrenchStamped, wrench, lambda m: m.wrench.torque.y,
          ifc.wheel_node_name('front_left')),
}


def gids(node, topic: str, name: str) -> list[str]:
    return [gid_hex(bytes(i.endpoint_gid)[:16])
            for i in node.get_publishers_info_by_topic('/' + topic.lstrip('/'))
            if i.node_name == name]


@pytest.mark.ros
@pytest.mark.parametrize('topic', list(TOPICS), ids=['state', 'command'])
def test_a_rogue_and_an_impostor_are_kept_out_of_the_bag(ros, other, tmp_path: Path, topic):
    msg_type, make, value, writer = TOPICS[topic]
    fq = '/' + topic
    name = f'pin_recorder_{"cmd" if topic == CMD else "state"}'
    log = RosoutLog(ros, f'pin_rosout_{name}')
    bag = tmp_path / 'bag'
    rec = ros.add(BagRecorderNode(
        context=ros.context, cli_args=['--ros-args', '-r', f'__node:={name}'],
        parameter_overrides=[Parameter('output', value=str(bag)),
                             Parameter('topics', value=[CLOCK, topic, ifc.TOPIC_DIAGNOSTICS])]))
    ros.spin_until(lambda: CLOCK in rec.subscriptions_by_topic, 10.0, '/clock subscribed')
    # the rogue: there before the genuine writer, under a name that writes nothing here
    rogue = ros.node('pin_rogue').create_publisher(msg_type, topic, SAMPLE_QOS)
    ros.spin_until(lambda: rogue.get_subscription_count() >= 1 and gids(rec, topic, 'pin_rogue'),
                   10.0, 'the rogue matched and listed')

    forged = [0]

    def refuse(pub, v: float) -> None:
        n = rec.guard.refused_on(fq)
        pub.publish(make(v))
        forged[0] += 1
        ros.spin_until(lambda: rec.guard.refused_on(fq) == n + 1, 5.0, f'{v} refused')

    refuse(rogue, FORGED)
    sim_node = ros.node(ifc.SIMULATOR_NODE)
    tick = sim_node.create_publisher(Clock, CLOCK, SAMPLE_QOS)
    diag = sim_node.create_publisher(DiagnosticArray, ifc.TOPIC_DIAGNOSTICS, SAMPLE_QOS)
    genuine = (sim_node if writer == ifc.SIMULATOR_NODE else ros.node(writer)).create_publisher(
        msg_type, topic, SAMPLE_QOS)
    ros.spin_until(lambda: all(p.get_subscription_count() >= 1 for p in (tick, diag, genuine))
                   and len(gids(rec, topic, writer)) == 1, 10.0, 'the genuine writers listed')

    sent = [0]

    def status() -> None:
        """The genuine writer's own count of what it published (as every node reports)."""
        values = [KeyValue(key=k, value=str(v)) for k, v in published_values(
            {fq: sent[0], ifc.TOPIC_DIAGNOSTICS: 1}).items()]
        diag.publish(DiagnosticArray(status=[DiagnosticStatus(name=writer, values=values)]))

    status()

    def sample(k: int, *forgers) -> None:
        for f in forgers:
            refuse(f, FORGED + k)
        n = rec.counts[fq]
        tick.publish(clock_msg(k * TS_NS))
        genuine.publish(make(float(k)))
        sent[0] += 1
        ros.spin_until(lambda: rec.counts[fq] == n + 1, 5.0, f'genuine {k} recorded')
        for f in forgers:
            refuse(f, FORGED + 100 + k)

    sample(1, rogue)
    (pinned,) = gids(rec, topic, writer)
    assert rec.guard.pinned(fq) == {'/' + writer: pinned}
    # the impostor: the genuine writer's name, in a participant of its own, once it is pinned;
    # the genuine writer goes on sending meanwhile (one silent for REPIN_SILENCE_S could be
    # replaced: a restart)
    impostor = other.node(writer).create_publisher(msg_type, topic, SAMPLE_QOS)
    k = 1
    while not (impostor.get_subscription_count() >= 1 and len(gids(rec, topic, writer)) == 2):
        assert k < 40, 'the impostor not listed'
        k += 1
        sample(k, rogue)
        ros.spin_for(0.25)
    (forger,) = [g for g in gids(rec, topic, writer) if g != pinned]
    last = k
    for k in range(last + 1, last + 4):
        sample(k, rogue, impostor)
    status()
    ros.spin_until(lambda: rec.ledger.statuses[writer] == 2, 5.0, 'the last status recorded')
    (rogue_gid,) = gids(rec, topic, 'pin_rogue')
    refused = forged[0]
    assert rec.counts[fq] == k and rec.refused_counts == {fq: refused}
    rec.on_process_exit()
    assert rec.gaps == [] and rec.exit_code == 0
    messages = read_bag(bag)
    assert [(m.stamp_ns, value(m.msg)) for m in messages if m.topic == fq] == [
        (i * TS_NS, float(i)) for i in range(1, k + 1)]
    assert check_messages(messages, [fq, ifc.TOPIC_DIAGNOSTICS]) == []
    for gid, reason in ((rogue_gid, 'not a writer of this topic'), (forger, 'impersonation')):
        log.wait_for(name, f'foreign publisher on {fq}', gid, reason, level=Log.ERROR)
        lines = [t for t in log.texts(name, Log.ERROR) if f'(gid {gid})' in t]
        assert len([t for t in lines if reason in t]) == 1, lines   # once, not per message
    summary = log.wait_for(name, f'{fq}: refused {refused} messages', level=Log.WARN)
    assert rogue_gid in summary and forger in summary and f'only /{writer} (gid {pinned})' \
        in summary


def _argv_params(argv: list[str]) -> list[str]:
    return argv[argv.index('--ros-args'):]


def _param(argv: list[str], key: str) -> str:
    (value,) = [a.split(':=', 1)[1] for a in argv if a.startswith(f'{key}:=')]
    return value


#: mode -> the node that commands (and plans) each wheel: the processes dnc-mpc run starts
WRITERS = {
    Mode.EQUAL_TORQUE: {w: ifc.SPEED_CONTROLLER_NODE for w in ifc.WHEELS},
    Mode.CENTRALIZED: {w: ifc.CENTRALIZED_NODE for w in ifc.WHEELS},
    **{m: {w: ifc.wheel_node_name(w) for w in ifc.WHEELS}
       for m in (Mode.DNC, Mode.DNC_ITER, Mode.COOP)},
}


@pytest.mark.ros
@pytest.mark.parametrize('mode', list(WRITERS))
def test_dnc_mpc_run_gives_the_recorder_the_writers_of_the_mode(ros, tmp_path, mode):
    """The recorder of ``dnc-mpc run``'s command line, made from it, pins each wheel's command
    and plan to the node the run starts for that wheel (and the simulator takes commands from
    the same), the plant's topics to vehicle_sim and leaves /diagnostics open."""
    cmds = commands(RunSpec('x', mode, 2), tmp_path / 'bag')
    started = set()
    for name, argv in cmds.items():
        if name in (ifc.RECORDER_NODE, ifc.SIMULATOR_NODE):
            continue
        module = argv[argv.index('-m') + 1]
        started.add(ifc.wheel_node_name(_param(argv, 'wheel'))
                    if module.endswith('.wheel_controller') else module.rsplit('.', 1)[-1])
    assert started == set(WRITERS[mode].values())
    rec = ros.add(BagRecorderNode(
        context=ros.context, cli_args=[*_argv_params(cmds[ifc.RECORDER_NODE]), '-r',
                                       f'__node:=writers_{mode}']))
    for w in ifc.WHEELS:
        assert rec.writers[ifc.torque_cmd_topic(w)] == (WRITERS[mode][w],)
        assert rec.writers[ifc.plan_topic(w)] == (WRITERS[mode][w],)
    sim = cmds[ifc.SIMULATOR_NODE]
    sim_writers = command_writers('', _param(sim, 'controllers').strip('[]').split(','))
    assert {w: tuple(v) for w, v in sim_writers.items()} == {
        w: rec.writers[ifc.torque_cmd_topic(w)] for w in ifc.WHEELS}
    assert rec.writers[ifc.TOPIC_DIAGNOSTICS] is None
    for t in (CLOCK, *ifc.STATE_TOPICS, ifc.TOPIC_STEERING, ifc.TOPIC_SPEED_REQUEST,
              *ifc.LINEAR_MODEL_TOPICS):
        assert rec.writers[t] == (ifc.SIMULATOR_NODE,), t
    rec.on_process_exit()
