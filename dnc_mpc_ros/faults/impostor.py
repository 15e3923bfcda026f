"""A writer in a process of its own (its own DDS participant), as a second process started
with a legitimate node's name would be: ``python -m dnc_mpc_ros.faults.impostor NAME
TOPIC=TYPE ...`` makes the node ``NAME`` with a publisher (the per-sample QoS) of each
``TYPE`` (``<package>/msg/<Name>``) on its ``TOPIC``, prints ``impostor ready`` and spins,
publishing nothing, until SIGINT or SIGTERM.

With ``--forge KIND`` it forges in closed loop against a lock-step run. Its node and the
subscriptions it reacts to are there from the start; its publishers are made only once the
file ``--go`` exists (the harness writes it once the node under attack has pinned the genuine
writer: the number of subscriptions each publisher must match), and ``impostor ready`` is
printed once each has matched them. Then, in each sample k from 1 to ``--last`` (the genuine
writer has sent by then, so the impostor is one beside it, not a restart), ahead of the
genuine message:

- ``states``: once the four genuine states of sample k are heard (the controllers are
  computing k, the simulator has k + 1 to integrate), the states of k + 1 (up to ``--last``):
  those of k + ``--offset`` (V, beta, yaw rate, the four wheel speeds), the same efforts;
- ``command``: at the simulator's ``/clock`` of k (before its states), a command of wheel
  ``--wheel`` for k: the torque last applied to it + ``--offset``, within ``--limit``;
- ``plans``: at the simulator's ``/clock`` of k, a plan of wheel ``--wheel`` for each round
  0 .. ``--iterations`` - 1 of k: the torque last applied to it + ``--offset`` at every one of
  the ``--horizon`` points, within ``--limit``.

At exit it writes every message it sent to ``--record``, one line each: the topic, a space
and the CDR bytes in hex.
"""
from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path

READY = 'impostor ready'
FORGE_KINDS = ('states', 'command', 'plans')
#: how often the impostor looks for the ``--go`` file and for its matches, s
POLL_S = 0.02


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog='python -m dnc_mpc_ros.faults.impostor')
    p.add_argument('name')
    p.add_argument('topics', nargs='+', metavar='TOPIC=TYPE')
    p.add_argument('--forge', choices=FORGE_KINDS)
    p.add_argument('--go', help='make the publishers once this file exists (it holds the '
                   'number of subscriptions each must match)')
    p.add_argument('--last', type=int, default=0, help='the last sample index of the run')
    p.add_argument('--wheel', default='front_left')
    p.add_argument('--offset', default='0', help='comma-separated')
    p.add_argument('--limit', type=float, default=400.0)
    p.add_argument('--iterations', type=int, default=1)
    p.add_argument('--horizon', type=int, default=8)
    p.add_argument('--ts-ns', type=int, default=100_000_000)
    p.add_argument('--record')
    return p


class Forging:
    """The reactions of ``--forge`` (module docstring) and the record of what was sent."""

    def __init__(self, node, args, publish) -> None:
        from rosgraph_msgs.msg import Clock
        from sensor_msgs.msg import JointState

        from dnc_mpc_ros import interface as ifc
        from dnc_mpc_ros.ros_common.messages import SAMPLE_QOS
        self.args, self.publish = args, publish
        self.offset = [float(v) for v in args.offset.split(',')]
        self.sent: list[tuple[str, object]] = []
        self.mine: dict[tuple, object] = {}
        self.states: dict[str, dict[int, object]] = {t: {} for t in ifc.STATE_TOPICS}
        self.done: set[int] = set()      # states: the samples forged after
        self.applied: list[float] | None = None
        sub = node.create_subscription
        if args.forge == 'states':
            for t, typ in zip(ifc.STATE_TOPICS, self._state_types()):
                sub(typ, t, lambda m, t=t: self._on_state(t, m), SAMPLE_QOS)
        else:
            sub(JointState, ifc.TOPIC_WHEEL_STATES, self._on_wheel_states, SAMPLE_QOS)
            sub(Clock, ifc.TOPIC_CLOCK, self._on_clock, SAMPLE_QOS)

    @staticmethod
    def _state_types():
        from geometry_msgs.msg import TwistStamped, Vector3Stamped
        from sensor_msgs.msg import JointState
        return TwistStamped, Vector3Stamped, TwistStamped, JointState

    def _send(self, topic: str, msg) -> None:
        if self.publish(topic, msg):
            self.sent.append((topic, msg))
            self.mine[(topic, msg.header.stamp.sec, msg.header.stamp.nanosec)] = msg

    def _k(self, stamp) -> int:
        return (int(stamp.sec) * 1_000_000_000 + int(stamp.nanosec)) // self.args.ts_ns

    def _clip(self, value: float) -> float:
        return min(max(float(value), -self.args.limit), self.args.limit)

    # ---------------------------------------------------------------- states
    def _on_state(self, topic: str, msg) -> None:
        from dnc_mpc_ros import interface as ifc
        st = msg.header.stamp
        if self.mine.get((topic, st.sec, st.nanosec)) == msg:
            return                          # its own forgery, heard back
        k = self._k(st)
        self.states[topic][k] = msg
        for old in [j for j in self.states[topic] if j < k - 5]:
            del self.states[topic][old]
        genuine = [self.states[t].get(k) for t in ifc.STATE_TOPICS]
        if any(m is None for m in genuine) or k in self.done or not 1 <= k + 1 <= self.args.last:
            return
        self.done = {j for j in self.done if j >= k - 5} | {k}
        self._forge_states(k, genuine)

    def _forge_states(self, k: int, genuine: list) -> None:
        """The states of k + 1 from the genuine ones of k."""
        from dnc_mpc_ros import interface as ifc
        from dnc_mpc_ros.ros_common.messages import StateMessages
        vel, side, yaw, ws = genuine
        x = [vel.twist.linear.x, side.vector.z, yaw.twist.angular.z, *ws.velocity]
        x = [v + d for v, d in zip(x, self.offset)]
        m = StateMessages()
        m.fill((k + 1) * self.args.ts_ns, x[0], x[1], x[2], x[3:], ws.effort)
        for t, out in zip(ifc.STATE_TOPICS, (m.velocity, m.sideslip, m.yaw_rate,
                                             m.wheel_states)):
            self._send(t, out)

    # ---------------------------------------------------------------- a command, plans
    def _on_wheel_states(self, msg) -> None:
        self.applied = list(msg.effort)

    def _on_clock(self, msg) -> None:
        from dnc_mpc_ros import interface as ifc
        from dnc_mpc_ros.ros_common.messages import command_msg, plan_msg
        k = self._k(msg.clock)
        if not 1 <= k < self.args.last or self.applied is None:
            return
        w, s = self.args.wheel, k * self.args.ts_ns
        u = self._clip(self.applied[ifc.WHEELS.index(w)] + self.offset[0])
        if self.args.forge == 'command':
            self._send(ifc.torque_cmd_topic(w), command_msg(w, s, u))
            return
        for r in range(self.args.iterations):     # the last iterate is never published
            self._send(ifc.plan_topic(w), plan_msg(w, s, r, [u] * self.args.horizon,
                                                    self.args.ts_ns))

    def write(self, path: str) -> None:
        from rclpy.serialization import serialize_message
        with open(path, 'w', encoding='ascii') as f:
            for topic, msg in self.sent:
                f.write(f'{topic} {serialize_message(msg).hex()}\n')


def read_record(path) -> list[tuple[str, bytes]]:
    """What an impostor wrote to its ``--record``: (topic, CDR bytes) per message sent."""
    out = []
    with open(path, encoding='ascii') as f:
        for line in f:
            topic, _, data = line.strip().partition(' ')
            if topic:
                out.append((topic, bytes.fromhex(data)))
    return out


def main(argv: list[str] | None = None) -> int:
    parsed = _parser().parse_args(sys.argv[1:] if argv is None else argv)
    if not all('=' in t for t in parsed.topics):
        print('usage: python -m dnc_mpc_ros.faults.impostor NAME TOPIC=TYPE ... '
              '[--forge KIND ...]', file=sys.stderr)
        return 2
    import rclpy
    from rclpy.executors import ExternalShutdownException
    from rclpy.node import Node

    from dnc_mpc_ros.recording.bags import message_class
    from dnc_mpc_ros.ros_common.messages import SAMPLE_QOS
    rclpy.init()
    node = Node(parsed.name, start_parameter_services=False)
    pubs: dict = {}
    types = dict(t.split('=', 1) for t in parsed.topics)
    ready = [parsed.forge is None]     # with --forge: matched, may send
    want = [1]                         # subscriptions each publisher must match

    def make_publishers() -> None:
        for topic, msgtype in types.items():
            pubs[topic] = node.create_publisher(message_class(msgtype), topic, SAMPLE_QOS)

    def publish(topic: str, msg) -> bool:
        pub = pubs.get(topic)
        if pub is None or not ready[0]:
            return False
        pub.publish(msg)
        return True
    forging = Forging(node, parsed, publish) if parsed.forge else None
    if parsed.forge is None:
        make_publishers()
        print(READY, flush=True)
    else:
        def poll() -> None:
            if not pubs and (parsed.go is None or os.path.exists(parsed.go)):
                try:
                    want[0] = int(Path(parsed.go).read_text()) if parsed.go else 1
                except ValueError:      # caught while it was being written
                    return
                make_publishers()
            if pubs and all(p.get_subscription_count() >= want[0] for p in pubs.values()):
                ready[0] = True
                timer.cancel()
                print(READY, flush=True)
        timer = node.create_timer(POLL_S, poll)
    try:
        rclpy.spin(node)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        if forging is not None and parsed.record:
            forging.write(parsed.record)
        node.destroy_node()
        rclpy.try_shutdown()
    return 0


if __name__ == '__main__':
    raise SystemExit(main())
