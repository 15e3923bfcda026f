"""Writers pinned by DDS endpoint (ros_common/sources.py, ros_common/pinned_subscription.py).

The expectations come from the ROS graph (``get_publishers_info_by_topic``: each publisher's
endpoint GID and node name) and from what each test's publishers sent, never from the guard.
An impostor is a node of a legitimate writer's name in a second context (a DDS participant of
its own, as another process would be): the impersonation an attacker on the same domain can
stage. (Two nodes of one name in one context share the graph's name entry: removing one leaves
the other's endpoints unnamed, an artefact no separate process shows.)
"""
from __future__ import annotations

import pytest
from rclpy.context import Context
from rclpy.executors import SingleThreadedExecutor
from rclpy.serialization import serialize_message
from ros_helpers import RosoutLog
from std_msgs.msg import Float64

from dnc_mpc_ros.ros_common import sources
from dnc_mpc_ros.ros_common.messages import PUBLISH_QOS, SAMPLE_QOS
from dnc_mpc_ros.ros_common.pinned_subscription import create_gid_subscription, gid_hex
from dnc_mpc_ros.ros_common.sources import SourceGuard

TOPIC = '/pinning/value'


def graph_gids(node, topic: str = TOPIC) -> dict[bytes, str]:
    """Endpoint GID -> node name of every publisher the graph lists on ``topic``."""
    return {bytes(i.endpoint_gid)[:16]: i.node_name
            for i in node.get_publishers_info_by_topic(topic)}


def wait_listed(ros, node, pubs, topic: str = TOPIC) -> None:
    """Until the graph names every publisher of ``pubs`` and each has matched."""
    ros.spin_until(lambda: all(p.get_subscription_count() >= 1 for p in pubs)
                   and len([n for n in graph_gids(node, topic).values()
                            if n != sources.UNKNOWN_NODE]) >= len(pubs), 5.0, 'graph')


def genuine_and_rogue(ros, consumer) -> tuple:
    """Publishers on TOPIC of /sim (the legitimate writer) and of /rogue, both listed."""
    sim, rogue = ros.node('sim'), ros.node('rogue')
    ps = sim.create_publisher(Float64, TOPIC, PUBLISH_QOS)
    pr = rogue.create_publisher(Float64, TOPIC, PUBLISH_QOS)
    wait_listed(ros, consumer.node, [ps, pr])
    return ps, pr


def first_writer(ros, consumer) -> tuple:
    """/sim with a publisher on TOPIC whose first message the consumer took (pinned)."""
    node = ros.node('sim')
    pub = node.create_publisher(Float64, TOPIC, PUBLISH_QOS)
    wait_listed(ros, consumer.node, [pub])
    pub.publish(Float64(data=1.0))
    ros.spin_until(lambda: consumer.got == [1.0], 5.0, 'the first writer')
    return node, pub


class Consumer:
    """A node with one guarded subscription on TOPIC whose legitimate writer is /sim. Each
    has a name of its own: rcl keeps one /rosout publisher per logger name for the whole
    process, and a node of the same name destroyed by an earlier test takes it away."""

    made = 0

    def __init__(self, ros, writers=('sim',)):
        Consumer.made += 1
        self.name = f'consumer_{Consumer.made}'
        self.node = ros.node(self.name)
        self.got: list[float] = []
        self.guard = SourceGuard(self.node)
        self.sub = self.guard.subscribe(Float64, TOPIC, lambda m: self.got.append(m.data),
                                        SAMPLE_QOS, writers)


_GID_RUNS: list[str] = []


@pytest.mark.parametrize('executor', ['single_threaded', 'events'])
def test_each_message_carries_the_graph_gid_of_its_writer(executor):
    """Two writers: each message's GID is the one the graph lists for its publisher, under
    both of rclpy's executors; raw gives the serialized bytes."""
    import time

    import rclpy
    ctx = Context()
    rclpy.init(context=ctx)
    _GID_RUNS.append(executor)
    topic = f'{TOPIC}_{len(_GID_RUNS)}'     # no endpoint of an earlier run on it
    nodes = []
    try:
        if executor == 'events':
            from rclpy.experimental import EventsExecutor
            ex = EventsExecutor(context=ctx)
        else:
            ex = SingleThreadedExecutor(context=ctx)
        nodes = [rclpy.create_node(n, context=ctx) for n in ('a', 'b', 'c')]
        a, b, c = nodes
        got, raw = [], []
        create_gid_subscription(c, Float64, topic, lambda m, g: got.append((m.data, g)),
                                SAMPLE_QOS)
        create_gid_subscription(c, Float64, topic, lambda m, g: raw.append(m), SAMPLE_QOS,
                                raw=True)
        pa, pb = (n.create_publisher(Float64, topic, PUBLISH_QOS) for n in (a, b))
        for n in (a, b, c):
            ex.add_node(n)

        def spin_until(done, seconds: float = 10.0) -> None:   # a wait, not a timing check
            deadline = time.monotonic() + seconds
            while time.monotonic() < deadline and not done():
                ex.spin_once(timeout_sec=0.05)

        spin_until(lambda: pa.get_subscription_count() >= 2 and pb.get_subscription_count() >= 2)
        for k in range(5):
            pa.publish(Float64(data=float(k)))
            pb.publish(Float64(data=100.0 + k))
        spin_until(lambda: len(got) >= 10 and len(raw) >= 10)
        gids = {name: g for g, name in graph_gids(c, topic).items()}
        assert sorted(v for v, _ in got) == [0, 1, 2, 3, 4, 100, 101, 102, 103, 104]
        assert all(g == gids['a'] for v, g in got if v < 100)
        assert all(g == gids['b'] for v, g in got if v >= 100)
        assert gids['a'] != gids['b']
        assert serialize_message(Float64(data=3.0)) in raw
        ex.shutdown()
    finally:
        for n in nodes:
            n.destroy_node()
        rclpy.try_shutdown(context=ctx)


def test_a_foreign_writer_is_refused_and_named_while_the_pinned_one_is_used(ros):
    c = Consumer(ros)
    ps, pr = genuine_and_rogue(ros, c)
    for k in range(5):
        pr.publish(Float64(data=-1.0))      # first, every time
        ps.publish(Float64(data=float(k)))
    ros.spin_until(lambda: len(c.got) == 5, 5.0, 'the genuine messages')
    ros.spin_for(0.2)
    assert c.got == [0.0, 1.0, 2.0, 3.0, 4.0]
    gids = {name: g for g, name in graph_gids(c.node).items()}
    assert c.guard.pinned(TOPIC) == {'/sim': gid_hex(gids['sim'])}
    (refused,) = c.guard.refusals(TOPIC).items()
    assert refused == (gid_hex(gids['rogue']), ('/rogue', 'not a writer of this topic', 5))
    assert c.guard.foreign == {TOPIC: (f'/rogue (gid {gid_hex(gids["rogue"])})',)}
    assert c.guard.status_values()['refused_messages'] == 5


def test_an_impostor_under_the_pinned_name_is_refused(ros, other):
    """A second node named sim, after /sim was pinned and while it sends: refused as an
    impersonation, logged at ERROR with its GID; the pinned writer's messages still used."""
    log = RosoutLog(ros)
    c = Consumer(ros)
    sim = ros.node('sim')
    ps = sim.create_publisher(Float64, TOPIC, PUBLISH_QOS)
    wait_listed(ros, c.node, [ps])
    assert c.guard.settled()
    genuine = c.guard.pinned(TOPIC)['/sim']
    impostor = other.node('sim')
    pi = impostor.create_publisher(Float64, TOPIC, PUBLISH_QOS)
    wait_listed(ros, c.node, [ps, pi])
    for k in range(4):
        pi.publish(Float64(data=-7.0))
        ps.publish(Float64(data=float(k)))
    ros.spin_until(lambda: len(c.got) == 4, 5.0, 'the genuine messages')
    ros.spin_for(0.2)
    assert c.got == [0.0, 1.0, 2.0, 3.0]
    assert c.guard.pinned(TOPIC) == {'/sim': genuine}
    ((gid, (name, reason, count)),) = c.guard.refusals(TOPIC).items()
    assert gid != genuine and name == '/sim' and count == 4 and 'impersonation' in reason
    line = log.wait_for(c.name, 'foreign publisher on /pinning/value', gid,
                        level=40)    # ERROR
    assert 'impersonation' in line


def test_two_endpoints_under_a_writer_name_before_pinning_are_a_duplicate(ros, other):
    """Both /sim nodes there before the consumer pins: not settled (no activation), both
    refused; once one is gone the other is pinned."""
    c = Consumer(ros)
    first, second = ros.node('sim'), other.node('sim')
    p1 = first.create_publisher(Float64, TOPIC, PUBLISH_QOS)
    p2 = second.create_publisher(Float64, TOPIC, PUBLISH_QOS)
    wait_listed(ros, c.node, [p1, p2])
    assert not c.guard.settled()
    assert c.guard.duplicates == {TOPIC: ('/sim',)}
    p1.publish(Float64(data=1.0))
    p2.publish(Float64(data=2.0))
    ros.spin_until(lambda: c.guard.refused_on(TOPIC) == 2, 5.0, 'both refused')
    assert c.got == [] and c.guard.pinned(TOPIC) == {}
    other.remove(second)
    ros.spin_until(c.guard.settled, 5.0, 'settled with one /sim left')
    gids = {name: g for g, name in graph_gids(c.node).items()}
    assert c.guard.pinned(TOPIC) == {'/sim': gid_hex(gids['sim'])}
    p1.publish(Float64(data=3.0))
    ros.spin_until(lambda: c.got == [3.0], 5.0, 'the survivor accepted')


def test_a_restarted_writer_is_re_pinned_once_the_old_endpoint_is_gone(ros):
    log = RosoutLog(ros)
    c = Consumer(ros)
    old, po = first_writer(ros, c)
    old_gid = c.guard.pinned(TOPIC)['/sim']
    ros.remove(old)
    ros.spin_until(lambda: not graph_gids(c.node), 5.0, 'the old endpoint gone')
    new = ros.node('sim')
    pn = new.create_publisher(Float64, TOPIC, PUBLISH_QOS)
    wait_listed(ros, c.node, [pn])
    pn.publish(Float64(data=2.0))
    ros.spin_until(lambda: c.got == [1.0, 2.0], 5.0, 'the restarted writer')
    new_gid = c.guard.pinned(TOPIC)['/sim']
    assert new_gid != old_gid and new_gid == gid_hex(next(iter(graph_gids(c.node))))
    line = log.wait_for(c.name, 're-pinned', old_gid, new_gid)
    assert 'gone from the graph' in line


def test_a_silent_pinned_writer_may_be_replaced_under_its_name(ros, other, monkeypatch):
    """The restart whose old endpoint the graph still lists: accepted once the pinned one
    has been silent for REPIN_SILENCE_S, refused before."""
    monkeypatch.setattr(sources, 'REPIN_SILENCE_S', 0.5)
    monkeypatch.setattr(sources, 'RECHECK_S', 0.0)
    c = Consumer(ros)
    old, po = first_writer(ros, c)
    new = other.node('sim')
    pn = new.create_publisher(Float64, TOPIC, PUBLISH_QOS)
    wait_listed(ros, c.node, [po, pn])
    pn.publish(Float64(data=2.0))                 # the pinned one sent 0 s ago: refused
    ros.spin_until(lambda: c.guard.refused_on(TOPIC) == 1, 5.0, 'refused')
    ros.spin_for(0.7)
    pn.publish(Float64(data=3.0))                 # silent for 0.7 s > 0.5 s: re-pinned
    ros.spin_until(lambda: c.got == [1.0, 3.0], 5.0, 're-pinned')
    po.publish(Float64(data=4.0))                 # the old one now is the stranger
    ros.spin_until(lambda: c.guard.refused_on(TOPIC) == 2, 5.0, 'the old one refused')
    assert c.got == [1.0, 3.0]


def test_a_flood_from_a_foreign_writer_loses_no_genuine_message(ros):
    """A burst of 200 foreign messages between each genuine one, taken only afterwards: the
    readers keep all (a shared keep-last depth would have kept only the flood's tail)."""
    c = Consumer(ros)
    ps, pr = genuine_and_rogue(ros, c)
    for k in range(20):
        ps.publish(Float64(data=float(k)))
        for _ in range(200):
            pr.publish(Float64(data=-1.0))
    ros.spin_until(lambda: len(c.got) == 20, 10.0, 'every genuine message')
    assert c.got == [float(k) for k in range(20)]
    ros.spin_until(lambda: c.guard.refused_on(TOPIC) == 4000, 10.0, 'every foreign one')


def test_writers_must_be_given_and_agree_per_topic(ros):
    c = Consumer(ros)
    with pytest.raises(ValueError, match='no legitimate publisher'):
        c.guard.subscribe(Float64, '/pinning/other', print, SAMPLE_QOS, [])
    with pytest.raises(ValueError, match='two different sets'):
        c.guard.subscribe(Float64, TOPIC, print, SAMPLE_QOS, ['other_sim'])


def test_steady_holds_only_after_an_unbroken_settle() -> None:
    """The settle every node waits before it pins: true only once the condition has held for
    the whole hold time; a break in between starts the wait again (a consumer that pinned on
    a graph that was complete only for a moment could pin the endpoint discovered first)."""
    steady = sources.Steady(hold_s=0.3)
    assert not steady.update(True, 10.0)
    assert not steady.update(True, 10.29)
    assert not steady.update(False, 10.31)       # the break: the 0.3 s start again
    assert steady.since is None
    assert not steady.update(True, 10.4)
    assert not steady.update(True, 10.69)
    assert steady.update(True, 10.71)
    assert steady.update(True, 11.5)
    assert sources.Steady().hold_s == sources.SETTLE_S == 0.3
