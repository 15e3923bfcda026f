"""``bag_recorder``: record the contract topics (docs/interface.md) into a rosbag2 bag.

Subscriptions are ``raw=True``: the serialized CDR bytes go straight into the bag, never
deserialized and reserialized. Each message is stamped with the latest simulation time seen on
``/clock`` (integer nanoseconds; 0 before the first ``/clock``), kept non-decreasing. The bag is
flushed and closed on SIGINT/SIGTERM through :meth:`BagRecorderNode.on_process_exit`, after a short
drain of what is already queued. Topic names in the bag are fully qualified (``/vehicle/...``).

Every single-writer topic is recorded only from its pinned writer
(:func:`dnc_mpc_ros.interface.topic_writers`): ``/clock``, the states, the driver's inputs and
the linear model from ``plant_writer`` (the simulator), each wheel's torque command and plan
from its writer among ``controllers`` / ``command_sources`` (the simulator's parameters of the
same names and meaning). The subscriptions are
:class:`~dnc_mpc_ros.ros_common.sources.SourceGuard` ones, as the controllers' and the
simulator's are, so the stamps and the acknowledgements on ``recording/progress`` come from the
simulator's endpoint alone and the bag's run topics hold the legitimate writers' messages only.
A message of any other endpoint, whatever its node's name, is dropped before it is
deserialized: it does not move the stamp, is not acknowledged, not written to the bag and not
counted as recorded; the guard logs its writer once at ERROR with its GID, and the close names
every writer refused per topic with the count of its messages dropped (:attr:`refused_counts`;
see docs/reliability.md). ``/diagnostics``, which every node publishes, is recorded from any
writer.

Caveat: DDS keeps order per topic, not across topics. A data message that reaches the recorder
before its sample's ``/clock`` tick is stamped with the previous tick (one Ts early). When both
are waiting, the SingleThreadedExecutor serves a node's waitables in the order the node holds
them, and ``/clock`` is kept first (:meth:`BagRecorderNode._subscribe_clock`); the
EventsExecutor serves them as they arrive, and the simulator publishes a sample's tick first.
With the lock-step simulator this shows only if a tick is delayed in transit (test_system
checks every stamped message of a run against its header).
Messages with a header (``vehicle/wheel_states``, ``/diagnostics``) also carry their own sim-time
stamp.

Parameters:
    output (string): bag directory to create; default ``runs/bag_<UTC timestamp>``.
    topics (string[]): topics to record, each one of :data:`TOPIC_TYPES`; default all.
    clock_best_effort (bool): subscribe to ``/clock`` best effort, to match best-effort clock
        publishers (``rclcpp::ClockQoS``, ``ros2 bag play --clock``); default False: reliable,
        like vehicle_sim's SAMPLE_QOS publisher, so no tick (and no stamp) is lost.
    plant_writer (string): the node whose /clock, states, driver inputs and linear model are
        recorded (its endpoint pinned, every other writer refused); default ``vehicle_sim``.
    controllers (string[]): the command (and plan) writers, as the simulator's parameter:
        ``wheel_controller_<w>`` for wheel w, any other name for every wheel; default the
        four wheel controllers.
    command_sources (string): '' (from ``controllers``) or one node per wheel, comma-separated.

Run: ``python -m dnc_mpc_ros.nodes.bag_recorder --ros-args -p output:=runs/my_bag``.
"""
from __future__ import annotations

import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

from diagnostic_msgs.msg import DiagnosticArray
from rcl_interfaces.msg import ParameterType
from rclpy.event_handler import QoSSubscriptionMatchedInfo, SubscriptionEventCallbacks
from rclpy.node import Node
from rclpy.qos import HistoryPolicy, ReliabilityPolicy
from rclpy.serialization import deserialize_message
from rclpy.subscription import Subscription
from rosgraph_msgs.msg import Clock

from dnc_mpc_ros import interface as ifc
from dnc_mpc_ros.paths import new_output_dir
from dnc_mpc_ros.recording.delivery import DeliveryLedger
from dnc_mpc_ros.recording.bags import BagWriter, message_class
from dnc_mpc_ros.ros_common.clocks import steady_clock
from dnc_mpc_ros.ros_common.messages import LATCHED_QOS, qos_profile
from dnc_mpc_ros.ros_common.params import (
    STRING,
    STRING_ARRAY,
    descriptor,
    log_refused_parameter_changes,
)
from dnc_mpc_ros.ros_common.pinned_subscription import GidSubscription
from dnc_mpc_ros.ros_common.ros_main import run_node
from dnc_mpc_ros.ros_common.sources import SourceGuard, Steady

NODE_NAME = 'bag_recorder'
#: readiness: poll period and the longest wait, s (the matching must hold for
#: :data:`~dnc_mpc_ros.ros_common.sources.SETTLE_S`)
READY_POLL_S = 0.05
#: durable_ack: longest wait (wall s) for a sample's states after its /clock before the
#: sample is acknowledged without them
ACK_WAIT_S = 0.05
READY_WAIT_S = 10.0
#: the guarded /clock: wall s between graph surveys (a foreign writer reported before it
#: sends, a tick that came before the graph named its writer delivered)
GUARD_REFRESH_S = 0.1
NS_PER_S = 1_000_000_000

LATCHED_TOPICS: tuple[str, ...] = ifc.LINEAR_MODEL_TOPICS

#: The fixed topic -> type map of the contract (:mod:`dnc_mpc_ros.interface`), in recording
#: order.
TOPIC_TYPES: dict[str, str] = dict(ifc.TOPIC_TYPES)

#: Per-sample topics: reliable volatile like ``SAMPLE_QOS``, keep-all: a message delivered to
#: the recorder is never overwritten by a newer one before it is written (history does not
#: affect QoS matching). What a publisher's own queue drops is caught by the delivery check.
RECORD_QOS = qos_profile(100, history=HistoryPolicy.KEEP_ALL)
#: ``recording/progress``: the latest /clock recorded, for a simulator paced by the recorder
PROGRESS_QOS = qos_profile(10)
#: exit code of a recording that misses messages its publishers reported (see delivery.py)
EXIT_INCOMPLETE = 6
#: ``/clock`` with ``clock_best_effort``: matches any clock publisher, but a best-effort reader
#: drops what arrives before it has discovered the writer (and under load).
CLOCK_BEST_EFFORT_QOS = qos_profile(100, reliability=ReliabilityPolicy.BEST_EFFORT)


def _contract_name(topic: str) -> str:
    """The key of ``topic`` in :data:`TOPIC_TYPES` (accepts ``vehicle/x`` and ``/vehicle/x``)."""
    for name in TOPIC_TYPES:
        if name.lstrip('/') == topic.lstrip('/'):
            return name
    raise ValueError(f"parameter 'topics': {topic!r} is not a contract topic; choose from "
                     f'{", ".join(TOPIC_TYPES)}')


def default_output() -> str:
    """``runs/bag_<UTC time>`` (:func:`dnc_mpc_ros.paths.new_output_dir`), e.g.
    ``runs/bag_2025-01-01T12-00-00``."""
    return str(new_output_dir('bag_'))


def clock_to_ns(msg: Clock) -> int:
    """Simulation time of a Clock message, integer nanoseconds."""
    return int(msg.clock.sec) * NS_PER_S + int(msg.clock.nanosec)


class BagRecorderNode(Node):
    """Records the configured contract topics, stamped with simulation time, into one bag."""

    #: After SIGINT/SIGTERM, ``spin_node`` keeps spinning this long (s) so messages already
    #: delivered to our subscriptions still reach the bag before it is closed.
    shutdown_drain_s: float = 0.25

    bag: BagWriter
    bag_path: Path
    stamp_ns: int          # latest sim time from /clock, ns (non-decreasing)
    errors: int            # messages that could not be recorded (logged, never raised)

    def __init__(self, **node_kwargs: Any) -> None:
        """Declare parameters, open the bag, subscribe to every configured topic.

        Args:
            node_kwargs: Passed to ``rclpy.node.Node`` (tests give ``context=`` and
                ``parameter_overrides=``).

        Raises:
            ValueError: A bad ``output`` (empty, or exists already) or ``topics`` entry; the
                message names the parameter and value.
        """
        super().__init__(NODE_NAME, **node_kwargs)
        log_refused_parameter_changes(self)
        output, names, clock_best_effort, flush_interval = self._declare_parameters()
        self._init_state()
        #: each single-writer topic only from its pinned writer (see ros_common/sources.py)
        self.guard = SourceGuard(self, on_change=self._on_foreign)
        # Contract name -> fully qualified name (namespace and remapping applied).
        resolved = {name: self.resolve_topic_name(name) for name in names}
        self._clock_topic = self.resolve_topic_name(ifc.TOPIC_CLOCK)
        self._diagnostics_topic = self.resolve_topic_name(ifc.TOPIC_DIAGNOSTICS)
        self._pub_progress = self.create_publisher(Clock, ifc.TOPIC_RECORDER_PROGRESS,
                                                   PROGRESS_QOS)
        self._record_clock = ifc.TOPIC_CLOCK in resolved
        self._open_bag(Path(output), names, resolved, flush_interval)
        self._subscribe_topics(names, resolved, clock_best_effort)
        self.get_logger().info(f'recording {len(names)} topics to {self.bag_path}')
        if self.get_parameter('use_sim_time').value:
            self.get_logger().warning(
                'use_sim_time is true: rclpy subscribes /clock for it now, so a simulator '
                'waiting for this recorder may start before the recorder is ready (the first '
                'ticks then miss the bag); the recorder follows /clock itself: leave it false')
        self._subscribe_clock_when_ready()

    def _declare_parameters(self) -> tuple[str, list[str], bool, float]:
        """Declare the parameters; ``(output, contract topic names, clock_best_effort,
        flush_interval)``, ValueError naming a bad one."""
        output = self.declare_parameter('output', default_output()).value
        topics = self.declare_parameter('topics', list(TOPIC_TYPES)).value
        clock_best_effort = self.declare_parameter('clock_best_effort', False).value
        plant = str(self.declare_parameter(
            'plant_writer', ifc.SIMULATOR_NODE, descriptor(
                'the node whose /clock (the stamps and the acknowledgements), states, driver '
                'inputs and linear model are recorded: its endpoint is pinned, any other writer '
                "(whatever its name) refused; relative names are resolved in this node's "
                'namespace', STRING)).value).strip()
        controllers = [str(n) for n in self.declare_parameter(
            'controllers', [ifc.wheel_node_name(w) for w in ifc.WHEELS], descriptor(
                'the legitimate torque command and plan writers: wheel_controller_<w> for '
                'wheel w, any other name (centralized_controller, speed_controller) for every '
                'wheel; each pinned by endpoint, any other writer refused',
                STRING_ARRAY)).value]
        sources = str(self.declare_parameter('command_sources', '', descriptor(
            'comma-separated: the node allowed to command (and plan) each wheel, in the order '
            + ', '.join(ifc.WHEELS) + " (for renamed controller nodes); '' = from controllers",
            STRING)).value)
        self.wait_for_commands = bool(self.declare_parameter('wait_for_commands', False).value)
        flush_interval = self.declare_parameter('flush_interval', 0.5, descriptor(
            'wall-clock seconds between checkpoints: a recorded message is on disk, in a bag '
            'that opens as it is, at most this long after it arrived (what a crash can lose)',
            ParameterType.PARAMETER_DOUBLE, low=0.05, high=3600.0)).value
        self.durable_ack = bool(self.declare_parameter('durable_ack', True, descriptor(
            'acknowledge a sample on recording/progress only once its /clock, its states '
            '(vehicle/wheel_states, published last) and everything recorded before them are '
            'on disk (a checkpoint per sample, about 2 ms): a simulator paced by this '
            'recorder never runs ahead of what a SIGKILL would leave',
            ParameterType.PARAMETER_BOOL)).value)
        if not output:
            raise ValueError("parameter 'output' must be a non-empty directory path")
        #: contract topic -> its legitimate writers (None: every writer's, /diagnostics)
        self.writers = ifc.topic_writers(plant, controllers, sources)
        self.plant_writer = plant
        if not topics:
            raise ValueError("parameter 'topics' must name at least one topic")
        names = list(dict.fromkeys(_contract_name(t) for t in topics))
        return output, names, clock_best_effort, flush_interval

    def _init_state(self) -> None:
        self.stamp_ns = 0
        self.errors = 0
        self.exit_code = 0
        self.ledger = DeliveryLedger()
        self.gaps: list = []           # filled at close: what the publishers sent, not here
        self._counts: dict[str, int] = {}
        self._clock_backwards_warned = False
        #: topic -> every foreign writer reported, as the guard names it (``node (gid ...)``)
        self.foreign_writers: dict[str, set[str]] = {}

    def _open_bag(self, path: Path, names: list[str], resolved: dict[str, str],
                  flush_interval: float) -> None:
        """Create the bag of the topics ``names`` (ValueError naming ``output`` if it
        exists) and the per-topic counts."""
        self.bag_path = path
        try:
            self.bag = BagWriter(self.bag_path, {resolved[n]: TOPIC_TYPES[n] for n in names},
                                 latched=[resolved[n] for n in names if n in LATCHED_TOPICS],
                                 flush_interval=flush_interval)
        except FileExistsError as exc:
            raise ValueError(f"parameter 'output': {exc}") from exc
        self._counts = {resolved[n]: 0 for n in names}
        #: durable_ack: the sample's last message (its states), and the /clock not acked yet
        self._ack_topic = (resolved[ifc.TOPIC_WHEEL_STATES]
                           if ifc.TOPIC_WHEEL_STATES in names else None)
        self._unacked: bytes | None = None
        self._unacked_at = 0.0
        self._latched_last: dict[str, bytes | None] = {resolved[n]: None for n in names
                                                       if n in LATCHED_TOPICS}

    def _subscribe_topics(self, names: list[str], resolved: dict[str, str],
                          clock_best_effort: bool) -> None:
        """A raw subscription per recorded topic but /clock (see
        :meth:`_subscribe_clock_when_ready`): a guarded one (the pinned writer's messages
        only) per single-writer topic, a plain one for /diagnostics."""
        # /clock is always followed: it gives the stamps, recorded or not. It is a guarded
        # subscription (a waitable), which the SingleThreadedExecutor serves before the
        # subscriptions when both are ready in one wait: the stamp advances before the data
        # of that sample is recorded.
        self._clock_qos = CLOCK_BEST_EFFORT_QOS if clock_best_effort else RECORD_QOS
        #: topic -> its (raw) subscription, /clock (guarded) included once subscribed
        self.subscriptions_by_topic: dict[str, Subscription | GidSubscription] = {}
        for name in names:
            if name == ifc.TOPIC_CLOCK:
                continue
            topic = resolved[name]
            latched = name in LATCHED_TOPICS
            qos = LATCHED_QOS if latched else RECORD_QOS
            msg_type = message_class(TOPIC_TYPES[name])
            writers = self.writers[name]
            if writers is None:
                self.subscriptions_by_topic[topic] = self.create_subscription(
                    msg_type, name, self._make_callback(topic), qos, raw=True,
                    event_callbacks=self._match_logger(topic))
                continue
            # keep_unverified: a latched message sent once (the linear model, republished
            # only until sample 0) may come before the graph names its writer
            self.subscriptions_by_topic[topic] = self.guard.subscribe(
                msg_type, name, self._make_callback(topic), qos, writers, raw=True,
                keep_unverified=latched)
        self._guard_timer = self.create_timer(GUARD_REFRESH_S, self.guard.refresh,
                                              clock=steady_clock())

    def _subscribe_clock_when_ready(self) -> None:
        # /clock last, once connected: a simulator waiting for this recorder starts only when
        # it has subscribed to every per-sample topic, /clock included (see _check_ready)
        self._created_at = time.monotonic()
        self._ready = Steady()       # connected (and settled) for SETTLE_S: /clock
        # wall time: with use_sim_time the node's clock stands at 0 until the first /clock,
        # which comes only after this timer has subscribed it
        if self.durable_ack:
            self._ack_timer = self.create_timer(ACK_WAIT_S, self._ack_late,
                                                clock=steady_clock())
        self._ready_timer = self.create_timer(READY_POLL_S, self._check_ready,
                                              clock=steady_clock())
        self._check_ready()

    def connected(self) -> bool:
        """Every subscription has matched every publisher the graph lists for its topic, and
        (with ``wait_for_commands``) every torque command topic has a matched publisher."""
        for topic, sub in self.subscriptions_by_topic.items():
            if topic == self._clock_topic:
                continue
            if sub.get_publisher_count() < len(self.get_publishers_info_by_topic(topic)):
                return False
            if (self.wait_for_commands and topic.endswith('/torque_cmd')
                    and sub.get_publisher_count() == 0):
                return False
        return True

    def _check_ready(self) -> None:
        if self._clock_topic in self.subscriptions_by_topic:
            self._ready_timer.cancel()
            return
        now = time.monotonic()
        # also every writer there is known by name (run or not): the pins made when /clock
        # is subscribed are then the legitimate writers', and a writer that sends its first
        # samples once /clock is subscribed (a simulator waiting for this recorder) is not
        # refused as not yet named by the graph (a discovery lag under load)
        ready = self.connected() and self.guard.settled(pin=False)
        steady = self._ready.update(ready, now)
        waited = now - self._created_at
        if not (steady or waited >= READY_WAIT_S):
            return
        if not steady:
            self.get_logger().warning(f'subscribing /clock although not every publisher '
                                      f'matched within {READY_WAIT_S:g} s: the bag may miss '
                                      'the first messages of a topic')
        self._subscribe_clock()
        self._ready_timer.cancel()

    def _subscribe_clock(self) -> None:
        """The guarded /clock: raw, only the pinned endpoint of ``plant_writer``. Every
        expected writer the graph lists alone is pinned now (under ``dnc-mpc run`` and the
        launch file, whose simulator and controllers exist once the command publishers
        matched), any other at its first message (a recorder ready before its writers exist).
        A tick that comes before the graph names its writer is kept and delivered by the next
        survey."""
        clock = self.guard.subscribe(Clock, ifc.TOPIC_CLOCK, self.on_clock, self._clock_qos,
                                     self.writers[ifc.TOPIC_CLOCK], raw=True,
                                     keep_unverified=True)
        # the executor serves ready waitables in the node's order: /clock goes before the
        # guarded data subscriptions (made earlier), so a sample's tick moves the stamp before
        # its data, ready in the same wait, are recorded (and its states acknowledge it)
        for sub in self.subscriptions_by_topic.values():
            if isinstance(sub, GidSubscription):
                self.remove_waitable(sub)
                self.add_waitable(sub)
        self.subscriptions_by_topic[self._clock_topic] = clock
        self.guard.settled()

    def _on_foreign(self, topic: str, foreign: tuple[str, ...]) -> None:
        """The guard's set of foreign writers of ``topic`` changed (it logged them): remember
        each for the summary at the close."""
        if foreign:
            self.foreign_writers.setdefault(topic, set()).update(foreign)

    @property
    def refused_counts(self) -> dict[str, int]:
        """Topic (fully qualified) -> messages of foreign writers dropped on arrival, of the
        topics with a foreign writer reported."""
        return {t: self.guard.refused_on(t) for t in sorted(self.foreign_writers)}

    @property
    def counts(self) -> dict[str, int]:
        """Messages received per recorded topic (fully qualified names), a copy."""
        return dict(self._counts)

    def _match_logger(self, topic: str) -> SubscriptionEventCallbacks:
        """Debug log whenever publishers on ``topic`` connect or go (which sources are live)."""
        def matched(info: QoSSubscriptionMatchedInfo) -> None:
            self.get_logger().debug(f'{topic}: {info.current_count} publisher(s) matched')
        return SubscriptionEventCallbacks(matched=matched)

    def _make_callback(self, topic: str) -> Callable[[bytes], None]:
        """A raw-subscription callback that records into ``topic``."""
        def callback(raw: bytes) -> None:
            self.record(topic, raw)
        return callback

    def on_clock(self, raw: bytes) -> None:
        """Advance the stamp from a /clock message of the pinned writer (never backwards),
        record it and acknowledge it (the guard refused any other writer's)."""
        try:
            now_ns = clock_to_ns(deserialize_message(raw, Clock))
        except Exception as exc:  # noqa: BLE001 - a bad message must not stop the recorder
            self.errors += 1
            self.get_logger().error(f'{self._clock_topic}: undecodable Clock message: {exc}',
                                    throttle_duration_sec=5.0)
            return
        if now_ns >= self.stamp_ns:
            self.stamp_ns = now_ns
        elif not self._clock_backwards_warned:
            self._clock_backwards_warned = True
            self.get_logger().warning(
                f'{self._clock_topic}: sim time went back from {self.stamp_ns} ns to {now_ns} '
                'ns; holding stamps at the latest time so the bag stays monotone')
        if self._record_clock:
            self.record(self._clock_topic, raw)
        if not self.durable_ack:
            self._pub_progress.publish(raw)   # a paced simulator goes on (same bytes: a Clock)
            return
        if self._unacked is not None:     # the last sample's states never came: ack it now
            self._acknowledge()
        self._unacked, self._unacked_at = raw, time.monotonic()
        if self._ack_topic is None:
            self._acknowledge()

    def _ack_late(self) -> None:
        """A /clock whose states did not follow within ACK_WAIT_S (a sample without
        them, or the run's last): acknowledged anyway."""
        if self._unacked is not None and time.monotonic() - self._unacked_at >= ACK_WAIT_S:
            self._acknowledge()

    def _acknowledge(self) -> None:
        """Checkpoint, then acknowledge the sample of the last /clock on recording/progress:
        its /clock, its states (the simulator publishes vehicle/wheel_states last) and
        everything before them are on disk."""
        raw, self._unacked = self._unacked, None
        if raw is None or self.bag.closed:
            return
        try:
            # the chunk and the tail: the MCAP holds the sample; metadata.yaml follows within
            # flush_interval (and `dnc-mpc bag repair` rebuilds it from the MCAP)
            self.bag.checkpoint(metadata=False)
        except OSError as exc:
            self.errors += 1
            self.get_logger().error(f'checkpoint failed, not acknowledging the sample: {exc}',
                                    throttle_duration_sec=5.0)
            return
        self._pub_progress.publish(raw)

    def record(self, topic: str, raw: bytes) -> None:
        """Write one raw message at the current sim time; log, never raise, on failure. A
        latched topic's message equal to the last one recorded (the simulator republishes its
        linear model until it starts, for late joiners) is written once."""
        if topic in self._latched_last:
            if self._latched_last[topic] == raw:
                return
            self._latched_last[topic] = raw
        self._counts[topic] += 1
        if topic not in self._latched_last:
            self.ledger.recorded(topic)
        if topic == self._diagnostics_topic:
            self._account_diagnostics(raw)
        if self.bag.closed:
            return
        try:
            self.bag.write(topic, self.stamp_ns, raw)
        except Exception as exc:  # noqa: BLE001 - a bad message must not stop the recorder
            self.errors += 1
            self.get_logger().error(f'{topic}: message not recorded: {exc}',
                                    throttle_duration_sec=5.0)
        if topic == self._ack_topic and self._unacked is not None:
            self._acknowledge()

    def _account_diagnostics(self, raw: bytes) -> None:
        """Note the publishers' own counts (``published.*`` values) of a status."""
        try:
            msg = deserialize_message(raw, DiagnosticArray)
        except Exception as exc:  # noqa: BLE001 - recorded anyway; only not accounted
            self.get_logger().warning(f'{self._diagnostics_topic}: undecodable status: {exc}',
                                      throttle_duration_sec=5.0)
            return
        for status in msg.status:
            self.ledger.status(status.name, {kv.key: kv.value for kv in status.values})

    def check_delivery(self) -> list:
        """Compare what was recorded with what the publishers reported; log one error line
        per gap and set :attr:`exit_code` to :data:`EXIT_INCOMPLETE` if there is one."""
        recorded = [t for t in self._counts if t not in self._latched_last]
        self.gaps = self.ledger.gaps(recorded)
        gapped = {g.topic for g in self.gaps}
        plant_topics = [self.resolve_topic_name(t) for t in (ifc.TOPIC_CLOCK, *ifc.STATE_TOPICS)]
        self.gaps += [g for g in self.ledger.implied_gaps(
            [t for t in plant_topics if t in self._counts], ifc.SIMULATOR_NODE)
            if g.topic not in gapped]
        for gap in self.gaps:
            self.get_logger().error(f'incomplete recording: {gap.line()}')
        if self.gaps:
            self.exit_code = EXIT_INCOMPLETE
        return self.gaps

    def on_process_exit(self) -> None:
        """Flush and close the bag (idempotent), then check it holds everything the
        publishers reported; called by ``spin_node`` on SIGINT/SIGTERM."""
        if getattr(self, 'bag', None) is None or self.bag.closed:
            return
        self.bag.close()
        total = sum(self.bag.counts.values())
        self.get_logger().info(f'wrote {total} messages on {len(self.bag.counts)} topics to '
                               f'{self.bag_path}')
        self._log_refused()
        if not self.check_delivery():
            reported = sorted(self.ledger.reported)
            self.get_logger().info(
                'complete: every topic holds what its publishers reported'
                + (f' ({", ".join(reported)})' if reported else ' (no publisher reported)'))

    def _log_refused(self) -> None:
        """WARN at the close, per topic, naming every writer the guard reported during the
        recording (each was logged at ERROR when it came) and the messages refused on arrival
        (a latched message or tick kept until the graph named the pinned writer is counted,
        and recorded)."""
        for topic, foreign in sorted(self.foreign_writers.items()):
            role = (' gave the stamps and the acknowledgements' if topic == self._clock_topic
                    else ' was recorded')
            self.get_logger().warning(
                f'{topic}: refused {self.guard.refused_on(topic)} messages on arrival, of '
                f'{", ".join(sorted(foreign))}; only {self.guard.pinned_text(topic)}{role}, '
                'and the bag holds no refused message')

    def destroy_node(self) -> None:
        """Close the bag before the node goes, even when ``on_process_exit`` was not called;
        the guarded /clock subscription (a waitable, which rclpy does not destroy with the
        node) goes first."""
        self.on_process_exit()
        guard = getattr(self, 'guard', None)
        if guard is not None:
            guard.destroy()
        super().destroy_node()


def main(args: list[str] | None = None) -> int:
    """Entry point of ``ros2 run dnc_mpc_ros bag_recorder``: exit code 0, or
    :data:`EXIT_INCOMPLETE` when the bag misses messages its publishers reported."""
    return run_node(BagRecorderNode, NODE_NAME, args)


if __name__ == '__main__':
    sys.exit(main())
