"""The harness's stand-ins for the legitimate nodes (same node names, same topics, same
QoS), through which the input-validation cases inject their faults:

- :class:`FakeSim`, named ``vehicle_sim``: the latched linear model and the per-sample state
  topics, with chosen bad values at chosen samples; it records the commands it gets.
- :class:`FakeWheels`, named ``wheel_controller_<wheel>``: answer the real simulator's
  samples (``<node>/get_state`` says *active*) with chosen commands.
- :class:`FakePeers`, named ``wheel_controller_<peer>``: answer a real iterative wheel
  controller's plans round by round with chosen plans.

Rogue nodes (other names on the same topics) are plain nodes made by the cases.
"""
from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np

from dnc_mpc_ros import interface as ifc

from dnc_mpc_ros.faults.harness import TORQUE_LIMIT, TS_NS, CaseContext, linear_model

#: A small deterministic deviation from the steady state per sample (V m/s, beta rad, yaw
#: rate rad/s, wheel speeds rad/s), cycled.
DEVIATIONS = np.array([[0.3, 0.01, 0.05, 1.0, -1.0, 0.5, -0.5],
                       [-0.8, -0.02, 0.1, -2.0, 2.0, -1.0, 1.5],
                       [0.5, 0.005, -0.1, 2.0, 1.0, -1.0, -2.0],
                       [-0.2, 0.0, 0.02, 0.1, 0.2, -0.1, 0.0]])


#: vehicle_sim republishes its latched model this often until sample 0, s
LM_REPUBLISH_S = 0.25


def stamp(k: int) -> int:
    """The stamp of sample k, integer ns of simulation time."""
    return k * TS_NS


def matched(node, publishers, nodes=None) -> bool:
    """Every publisher has matched every subscription the graph lists for its topic (and at
    least one); with ``nodes``, every subscription of those node names (the graph may still
    list a reader of a process that is gone, which no publisher matches)."""
    for pub in publishers:
        n = sum(nodes is None or i.node_name in nodes
                for i in node.get_subscriptions_info_by_topic(pub.topic_name))
        if n == 0 or pub.get_subscription_count() < n:
            return False
    return True


def subscribed(node, node_name: str, topics) -> bool:
    """``node_name`` has a subscription on every topic (the ROS graph)."""
    for t in topics:
        name = '/' + t.lstrip('/')
        if not any(i.node_name == node_name for i in node.get_subscriptions_info_by_topic(name)):
            return False
    return True


# ====================================================================== vehicle_sim
class FakeSim:
    """Plays ``vehicle_sim`` for real controllers: publishes what the simulator publishes,
    lock-step: sample k, then waits for the commands stamped t_k."""

    def __init__(self, ctx: CaseContext, name: str = ifc.SIMULATOR_NODE) -> None:
        from geometry_msgs.msg import TwistStamped, Vector3Stamped, WrenchStamped
        from rosgraph_msgs.msg import Clock
        from sensor_msgs.msg import JointState
        from std_msgs.msg import Float64MultiArray

        from dnc_mpc_ros.ros_common.messages import LATCHED_QOS, SAMPLE_QOS
        self.ctx = ctx
        self.lm = linear_model()
        n = self.node = ctx.ros.node(name)
        self.lm_pubs = {t: n.create_publisher(Float64MultiArray, t, LATCHED_QOS)
                        for t in ifc.LINEAR_MODEL_TOPICS}
        self.pub_clock = n.create_publisher(Clock, ifc.TOPIC_CLOCK, SAMPLE_QOS)
        self.pubs = {ifc.TOPIC_VELOCITY: n.create_publisher(TwistStamped, ifc.TOPIC_VELOCITY,
                                                            SAMPLE_QOS),
                     ifc.TOPIC_SIDESLIP: n.create_publisher(Vector3Stamped, ifc.TOPIC_SIDESLIP,
                                                            SAMPLE_QOS),
                     ifc.TOPIC_YAW_RATE: n.create_publisher(TwistStamped, ifc.TOPIC_YAW_RATE,
                                                            SAMPLE_QOS),
                     ifc.TOPIC_WHEEL_STATES: n.create_publisher(JointState,
                                                                ifc.TOPIC_WHEEL_STATES,
                                                                SAMPLE_QOS)}
        self.cmds: dict[str, list[tuple[int, float]]] = {w: [] for w in ifc.WHEELS}
        for w in ifc.WHEELS:
            n.create_subscription(WrenchStamped, ifc.torque_cmd_topic(w),
                                  lambda m, w=w: self._on_cmd(w, m), SAMPLE_QOS)
        self.effort = np.array(self.lm.u_ss, dtype=float)
        #: sample -> (state, efforts) of the first set :meth:`publish` built for it (before
        #: any ``mutate``; a replay later does not change it): the genuine inputs
        self.inputs: dict[int, tuple[np.ndarray, np.ndarray]] = {}
        self._republish = None
        self._model_kw: dict = {}

    def _on_cmd(self, wheel: str, msg) -> None:
        from dnc_mpc_ros.ros_common.messages import command_of
        self.cmds[wheel].append(command_of(msg))

    # ---------------------------------------------------------------- the model
    def model_msgs(self, A=None, B=None, x_ss=None, u_ss=None, Ts=None) -> dict:
        """The five linear-model messages by topic: vehicle_sim's model, with the parts
        given replaced."""
        from dnc_mpc_ros.ros_common.messages import linear_model_msgs
        lm = self.lm
        return linear_model_msgs(lm.A_d if A is None else A, lm.B_d if B is None else B,
                                 lm.x_ss if x_ss is None else x_ss,
                                 lm.u_ss if u_ss is None else u_ss, lm.Ts if Ts is None else Ts)

    def publish_model(self, replace: dict | None = None, repeat: bool = True, **kw) -> None:
        """The five latched topics (the real model unless changed by ``kw``), and, like
        vehicle_sim, again every :data:`LM_REPUBLISH_S` until the first sample (a
        transient-local message that reaches a node before its graph names the publisher is
        refused by the node's source check; the republished one is taken)."""
        msgs = self.model_msgs(**kw)
        msgs.update(replace or {})
        for topic, msg in msgs.items():
            self.lm_pubs[topic].publish(msg)
        if repeat and not replace:
            self._model_kw = kw
            if self._republish is None:
                self._republish = self.node.create_timer(
                    LM_REPUBLISH_S, lambda: self.publish_model(repeat=False, **self._model_kw))

    def stop_republishing(self) -> None:
        """No more republishing of the model (the run has started)."""
        if self._republish is not None:
            self._republish.cancel()
            self.node.destroy_timer(self._republish)
            self._republish = None

    # ---------------------------------------------------------------- samples
    def x(self, k: int) -> np.ndarray:
        """The state of sample k: the steady state plus a deviation of :data:`DEVIATIONS`."""
        return np.array([float(v) for v in self.lm.x_ss + DEVIATIONS[k % len(DEVIATIONS)]])

    def messages(self, k: int, x=None, effort=None):
        """The four state messages of sample k (state ``x``, default :meth:`x`; ``effort``,
        default the torques applied so far), by topic."""
        from dnc_mpc_ros.ros_common.messages import StateMessages
        x = self.x(k) if x is None else x
        m = StateMessages()
        m.fill(stamp(k), x[0], x[1], x[2], x[3:], self.effort if effort is None else effort)
        return {ifc.TOPIC_VELOCITY: m.velocity, ifc.TOPIC_SIDESLIP: m.sideslip,
                ifc.TOPIC_YAW_RATE: m.yaw_rate, ifc.TOPIC_WHEEL_STATES: m.wheel_states}

    def publish(self, k: int, mutate: Callable[[dict], None] | None = None, clock: bool = True,
                topics=ifc.STATE_TOPICS, x=None, effort=None, stamp_ns: int | None = None) -> None:
        """Publish sample k (clock first, the simulator's order); ``mutate(msgs)`` may change
        the messages (topic -> message) first."""
        from rosgraph_msgs.msg import Clock

        from dnc_mpc_ros.ros_common.messages import time_msg
        msgs = self.messages(k, x, effort)
        self.inputs.setdefault(k, (np.array(self.x(k) if x is None else x, dtype=float),
                                   np.array(self.effort if effort is None else effort,
                                            dtype=float)))
        if stamp_ns is not None:
            for m in msgs.values():
                m.header.stamp = time_msg(stamp_ns)
        if mutate is not None:
            mutate(msgs)
        self.stop_republishing()          # the run has started
        if clock:
            self.pub_clock.publish(Clock(clock=time_msg(stamp(k))))
        for t in ifc.STATE_TOPICS:
            if t in topics:
                self.pubs[t].publish(msgs[t])

    def n_cmds(self, wheels) -> list[int]:
        """The number of commands received from each of ``wheels``."""
        return [len(self.cmds[w]) for w in wheels]

    def step(self, k: int, wheels, mutate=None, timeout: float = 5.0,
             fail: bool = True) -> dict[str, float] | None:
        """Lock-step: publish sample k, wait for one command stamped t_k from each wheel of
        ``wheels``; those commands are the efforts of the next sample (as applied)."""
        self.publish(k, mutate)

        def answered() -> bool:
            return all(any(s == stamp(k) for s, _ in self.cmds[w]) for w in wheels)
        if not self.ctx.wait(answered, timeout, f'commands for sample {k} from '
                             f'{", ".join(wheels)}', fail=fail):
            return None
        out = {w: [v for s, v in self.cmds[w] if s == stamp(k)][-1] for w in wheels}
        for w, v in out.items():
            if math.isfinite(v):
                self.effort[ifc.WHEELS.index(w)] = min(max(v, -TORQUE_LIMIT), TORQUE_LIMIT)
        return out

    def all_commands(self, wheels=ifc.WHEELS) -> list[float]:
        """Every torque commanded by ``wheels``, N m."""
        return [v for w in wheels for _, v in self.cmds[w]]

    def answers(self, wheel: str) -> dict[int, int]:
        """stamp -> number of commands of ``wheel`` stamped so."""
        out: dict[int, int] = {}
        for s, _ in self.cmds[wheel]:
            out[s] = out.get(s, 0) + 1
        return out

    def connected(self, controllers: list[str], recorder: bool = True) -> bool:
        """The controllers (and the recorder) subscribe our topics and everything matched.

        The graph is read first and the publishers' matches after it, /clock's included when
        the recorder records: a match counted before the graph listed the recorder's /clock
        reader (which it makes only once its graph names every writer) would let the first
        samples go out before that reader matched, and the recorder would miss them."""
        n = self.node
        names = list(controllers) + (['bag_recorder'] if recorder else [])
        if not all(subscribed(n, c, ifc.STATE_TOPICS) for c in names):
            return False
        if recorder and not subscribed(n, 'bag_recorder', [ifc.TOPIC_CLOCK]):
            return False
        return (matched(n, list(self.pubs.values()))
                and (not recorder or matched(n, [self.pub_clock], nodes=names)))


# ====================================================================== wheel controllers
class FakeWheels:
    """Four nodes named ``wheel_controller_<wheel>`` that answer the real simulator: each
    reports *active* on ``~/get_state``, subscribes the state topics and, per sample (on
    ``vehicle/wheel_states``), publishes what ``policy(wheel, k, stamp_ns)`` returns: a list
    of ``(stamp_ns, torque)`` (default: the steady-state torque, stamped for the sample)."""

    def __init__(self, ctx: CaseContext, wheels=ifc.WHEELS) -> None:
        from geometry_msgs.msg import TwistStamped, Vector3Stamped, WrenchStamped
        from lifecycle_msgs.srv import GetState
        from sensor_msgs.msg import JointState

        from dnc_mpc_ros.ros_common.messages import SAMPLE_QOS
        self.ctx = ctx
        self.lm = linear_model()
        self.u_ss = {w: float(u) for w, u in zip(ifc.WHEELS, self.lm.u_ss)}
        self.policy: Callable[[str, int, int], list[tuple[int, float]]] = \
            lambda w, k, s: [(s, self.u_ss[w])]
        self.nodes, self.pubs = {}, {}
        self.seen: list[tuple[int, list[float]]] = []      # (stamp, applied efforts)
        self.sent: dict[str, list[tuple[int, float]]] = {w: [] for w in wheels}
        for w in wheels:
            n = self.nodes[w] = ctx.ros.node(ifc.wheel_node_name(w))
            n.create_service(GetState, '~/get_state', self._active)
            for t, typ in ((ifc.TOPIC_VELOCITY, TwistStamped), (ifc.TOPIC_SIDESLIP,
                                                                  Vector3Stamped),
                           (ifc.TOPIC_YAW_RATE, TwistStamped)):
                n.create_subscription(typ, t, lambda m: None, SAMPLE_QOS)
            n.create_subscription(JointState, ifc.TOPIC_WHEEL_STATES,
                                  lambda m, w=w: self._on_states(w, m), SAMPLE_QOS)
            self.pubs[w] = n.create_publisher(WrenchStamped, ifc.torque_cmd_topic(w),
                                              SAMPLE_QOS)

    @staticmethod
    def _active(request, response):
        response.current_state.id = 3
        response.current_state.label = 'active'
        return response

    def _on_states(self, wheel: str, msg) -> None:
        from dnc_mpc_ros.ros_common.messages import command_msg, stamp_to_ns
        s = stamp_to_ns(msg.header.stamp)
        if wheel == next(iter(self.nodes)):
            self.seen.append((s, list(msg.effort)))
        for st, value in self.policy(wheel, s // TS_NS, s):
            self.pubs[wheel].publish(command_msg(wheel, st, value))
            self.sent[wheel].append((st, value))

    @property
    def last_stamp(self) -> int:
        """The stamp of the latest sample heard from the simulator (-1 before sample 0)."""
        return self.seen[-1][0] if self.seen else -1


# ====================================================================== peers of a wheel
class FakePeers:
    """The three peers of a real iterative wheel controller (``wheel``), named
    ``wheel_controller_<peer>``: whenever the real node publishes its plan of (stamp, round r)
    every peer answers with ``policy(peer, stamp_ns, r)`` (a JointTrajectory, raw bytes, or
    None for silence; default: a valid plan of its steady-state torque)."""

    def __init__(self, ctx: CaseContext, wheel: str = 'front_left', N: int = 8) -> None:
        from trajectory_msgs.msg import JointTrajectory

        from dnc_mpc_ros.ros_common.messages import SAMPLE_QOS
        self.ctx = ctx
        self.wheel, self.N = wheel, N
        self.lm = linear_model()
        self.peers = [w for w in ifc.WHEELS if w != wheel]
        self.policy: Callable[[str, int, int], object] = self.good_plan
        self.nodes, self.pubs = {}, {}
        self.received: list[tuple[int, int]] = []
        for p in self.peers:
            n = self.nodes[p] = ctx.ros.node(ifc.wheel_node_name(p))
            self.pubs[p] = n.create_publisher(JointTrajectory, ifc.plan_topic(p), SAMPLE_QOS)
        first = self.nodes[self.peers[0]]
        first.create_subscription(JointTrajectory, ifc.plan_topic(wheel), self._on_plan,
                                  SAMPLE_QOS)

    def good_plan(self, peer: str, stamp_ns: int, r: int):
        """A valid plan of ``peer`` for (``stamp_ns``, round ``r``): its steady-state torque
        at every point."""
        from dnc_mpc_ros.ros_common.messages import plan_msg
        u = float(self.lm.u_ss[ifc.WHEELS.index(peer)])
        return plan_msg(peer, stamp_ns, r, np.full(self.N, u), TS_NS)

    def _on_plan(self, msg) -> None:
        from dnc_mpc_ros.ros_common.messages import stamp_to_ns
        s = stamp_to_ns(msg.header.stamp)
        r = int(msg.header.frame_id.split(':')[-1])
        self.received.append((s, r))
        for p in self.peers:
            out = self.policy(p, s, r)
            if out is not None:
                self.pubs[p].publish(out)
