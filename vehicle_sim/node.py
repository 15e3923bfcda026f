"""``vehicle_sim``: the simulator node, the plant side of the ROS interface.

A thin shell around :class:`vehicle_sim.simulator.SimulatorCore`: callbacks convert messages
and call the core; the core integrates the CasADi two-track model and keeps the counters, and
:class:`vehicle_sim.pacing.RecorderPacing` keeps a paced run within reach of its recorder.

Per sample k it publishes ``/clock`` (t_k = k Ts) and, all stamped t_k: ``vehicle/velocity``
(geometry_msgs/TwistStamped, ``twist.linear.x`` = V, m/s), ``vehicle/sideslip``
(geometry_msgs/Vector3Stamped, ``vector.z`` = beta, rad), ``vehicle/yaw_rate``
(geometry_msgs/TwistStamped, ``twist.angular.z``, rad/s) and ``vehicle/wheel_states``
(JointState: names front_left, front_right, rear_left, rear_right; velocity = wheel speeds,
rad/s; effort = the torques applied over sample k-1 -> k, N m). It subscribes
``wheel/<name>/torque_cmd`` (geometry_msgs/WrenchStamped, ``wrench.torque.y``, N m) and applies
a command to sample k only if it is stamped t_k: anything else is counted and ignored. At
start-up it publishes the latched (transient local) linear model
``vehicle/linear_model/{a_d, b_d, x_ss, u_ss, sample_time}``, and again every
:data:`LM_REPUBLISH_S` until sample 0 (a late joiner of a transient-local topic may otherwise
wait for the next DDS heartbeat, 3 s with Fast DDS).

Modes (parameter ``mode``):

* ``lockstep`` (default): publish sample k, wait until every wheel has sent its command
  for k, integrate, publish k+1. The step runs in the callback of the last command. A wheel
  still silent ``command_timeout`` s (wall time) after the sample went out keeps its previous
  torque (a timeout: counted, warned) and the sample advances anyway.
* ``realtime``: a wall timer at 1/Ts integrates with the commands stamped for the sample; a
  wheel whose command is not in by the tick keeps its previous torque (a late command:
  counted). The time from each sample to each command is kept: its margin to the next tick is
  reported (median and worst per wheel).

Start (never open loop): sample 0 goes out only when every node of ``controllers`` is
*active* (their lifecycle state, asked with ``<node>/get_state``) and subscribed to the state
topics, and every node of ``wait_for_subscribers`` (e.g. ``bag_recorder``) is subscribed to
every per-sample topic, then ``start_delay`` s later. When ``start_timeout`` passes first the
node logs one line naming what is missing and exits with :data:`EXIT_START_TIMEOUT`.
``wait_for_controllers:=false`` starts after ``start_delay`` without waiting (for tests that
play the controllers themselves).

End: after the scenario's duration the node waits (at most :data:`FINAL_ACK_TIMEOUT_S`)
until the last sample is acknowledged and, with ``exit_on_done``, ends: exit code 0, or
:data:`EXIT_TIMEOUTS` when any command timed out or was late (the last log line gives the
counts) unless ``tolerate_timeouts``; a plant failure ends the run with exit code 1.

``/diagnostics``: one status ``vehicle_sim`` about once a second (and at once when the level
changes, and at the end), with the counters per wheel and the command latency summaries.
All timers run on the steady (wall) clock, never on ``/clock``: the simulator is the source
of simulation time.

Run: ``python -m vehicle_sim.node --ros-args --params-file config/vehicle_sim.yaml``.
"""
from __future__ import annotations

import sys
import time
from collections.abc import Sequence

from geometry_msgs.msg import TwistStamped, Vector3Stamped, WrenchStamped
from lifecycle_msgs.srv import GetState
from rcl_interfaces.msg import ParameterDescriptor, SetParametersResult
from rclpy.duration import Duration
from rclpy.node import Node
from rclpy.parameter import Parameter
from rosgraph_msgs.msg import Clock as ClockMsg
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray

from dnc_mpc_ros import interface as ifc
from dnc_mpc_ros.recording.delivery import published_values
from dnc_mpc_ros.settings import shipped_sample_time, shipped_torque_limit
from dnc_mpc_ros.ros_common.clocks import steady_clock
from dnc_mpc_ros.ros_common.diagnostics import (
    ERROR,
    OK,
    WARN,
    WARN_THROTTLE_S,
    StatusPublisher,
    TimingStats,
)
from dnc_mpc_ros.ros_common.graph import missing_subscribers, node_names, publishers_matched
from dnc_mpc_ros.ros_common.messages import (
    CLOCK_SUB_QOS,
    LATCHED_QOS,
    PUBLISH_QOS,
    SAMPLE_QOS,
    StateMessages,
    command_of,
    linear_model_msgs,
    stamp_to_ns,
)
from dnc_mpc_ros.ros_common import cpu_priority
from dnc_mpc_ros.ros_common.params import (
    BOOL,
    DOUBLE,
    INTEGER,
    STRING,
    STRING_ARRAY,
    declare_parameters,
    descriptor,
    log_refused_parameter_changes,
    one_of,
)
from dnc_mpc_ros.ros_common.ros_main import EXIT_OK, run_node
from dnc_mpc_ros.ros_common.sources import SourceGuard
from dnc_mpc_ros.interface import command_writers
from dnc_mpc_ros.ros_common.safe_state import ENTERED as SAFE_ENTERED
from dnc_mpc_ros.ros_common.safe_state import LEFT as SAFE_LEFT

from vehicle_sim.pacing import RecorderPacing
from vehicle_sim.plant import STIFF_METHODS, PlantError
from vehicle_sim.simulator import (
    CMD_CLAMPED,
    CMD_CONFLICT,
    CMD_REJECTED,
    DEFAULT_ABSTOL,
    DEFAULT_RELTOL,
    SampleOutputs,
    SimulatorCore,
    core_from_parameters,
)

NODE_NAME = ifc.SIMULATOR_NODE
MODES = ('lockstep', 'realtime')

#: exit code of :func:`main` after a plant failure
EXIT_SIM_FAILED = 1
#: exit code when ``start_timeout`` passed before every expected node was ready
EXIT_START_TIMEOUT = 4
#: exit code of a run in which a command timed out or was late (unless tolerated)
EXIT_TIMEOUTS = 5
#: period of the start-up check (controllers active, subscribers in, start delay over), s
START_POLL_S = 0.02
#: period of the lifecycle-state queries during start-up, s
STATE_QUERY_S = 0.2
#: longest wait for the DDS matching of the simulator's topics once everyone is there, s
MATCH_GRACE_S = 2.0
#: period of republishing the latched linear model until sample 0, s
LM_REPUBLISH_S = 0.25
#: a lifecycle-state query unanswered this long is asked again, s
STATE_QUERY_TIMEOUT_S = 1.0
#: period of the lock-step command-timeout check, s (wall time): the timeout's resolution
TIMEOUT_POLL_S = 0.01
#: longest wait (all topics together) for subscribers to acknowledge the last sample before
#: shutting down, s: a subscriber whose side of discovery is not complete never acknowledges
FINAL_ACK_TIMEOUT_S = 1.0


#: name -> (default, descriptor); the defaults are also in config/vehicle_sim.yaml
PARAMETERS: dict[str, tuple[object, ParameterDescriptor]] = {
    'scenario': ('cornering', descriptor(
        'scenario name (config/scenarios/<name>.yaml) or path to a scenario file', STRING)),
    'vehicle_config': ('', descriptor(
        "vehicle parameter file; '' = config/vehicle.yaml", STRING)),
    'mode': ('lockstep', descriptor(
        'lockstep: wait for all four commands each sample; realtime: wall timer at 1/Ts', STRING)),
    'sample_time': (shipped_sample_time(), descriptor('sample time Ts, s', DOUBLE, low=1e-4,
                                                      high=10.0)),
    cpu_priority.PARAMETER: (0, descriptor(cpu_priority.DESCRIPTION, INTEGER)),
    'command_timeout': (1.0, descriptor(
        'lock-step: wall time to wait for a command before holding the previous one, s',
        DOUBLE, low=1e-3, high=3600.0)),
    'max_hold_samples': (10, descriptor(
        'samples in a row a wheel may go without a valid command (its previous torque held) '
        'before every wheel ramps to the equal torque split, the safe state (>= 1)',
        INTEGER)),
    'safe_ramp_samples': (10, descriptor(
        'samples of the ramp from the last torques to the equal split in the safe state '
        '(>= 1)', INTEGER)),
    'torque_limit': (shipped_torque_limit(), descriptor(
        'commands are clamped to +-torque_limit, N m', DOUBLE, low=1.0, high=1e5)),
    'integrator': ('cvodes', descriptor(
        f"stiff plant integrator: {' or '.join(STIFF_METHODS)}", STRING)),
    'abstol': (DEFAULT_ABSTOL, descriptor(
        'integrator absolute tolerance (units of x)', DOUBLE, low=1e-16, high=1e-2)),
    'reltol': (DEFAULT_RELTOL, descriptor(
        'integrator relative tolerance', DOUBLE, low=1e-16, high=1e-2)),
    'controllers': ([ifc.wheel_node_name(w) for w in ifc.WHEELS], descriptor(
        'node names that must be active (lifecycle) and subscribed before sample 0, and the '
        'only legitimate command publishers: wheel_controller_<w> for wheel w, any other name '
        '(centralized_controller) for every wheel', STRING_ARRAY)),
    'command_sources': ('', descriptor(
        'comma-separated: the node allowed to command each wheel, in the order '
        + ', '.join(ifc.WHEELS) + " (for renamed controller nodes); '' = from controllers",
        STRING)),
    'wait_for_controllers': (True, descriptor(
        'hold sample 0 until every node of controllers is active; false: start after '
        'start_delay (open loop until commands come: for tests that play the controllers)',
        BOOL)),
    'wait_for_subscribers': ('', descriptor(
        'comma-separated node names (e.g. bag_recorder) that must subscribe to every '
        'per-sample topic before sample 0', STRING)),
    'clock_qos': ('reliable', descriptor(
        "QoS of /clock: 'reliable' (default: a lock-step recorder gets every tick, its stamps, "
        "its progress and the delivery check rely on it) or 'clock' (ROS's clock QoS: best "
        'effort, depth 1; then run bag_recorder with clock_best_effort:=true)', STRING)),
    'paced_by': ('', descriptor(
        "lock-step: a recorder node (e.g. bag_recorder) the simulator never runs more than "
        "max_recorder_lag samples ahead of (its recording/progress); '' = not paced", STRING)),
    'max_recorder_lag': (1, descriptor(
        'lock-step with paced_by: samples the recorder may lag behind before the simulator '
        'waits for it (1: sample k+1 goes out once the recorder acknowledged k, which with '
        'its durable_ack means on disk)', INTEGER)),
    'recorder_timeout': (10.0, descriptor(
        'lock-step with paced_by: longest wait for a lagging recorder (then the run goes on '
        'unpaced until it catches up, warned and counted), s', DOUBLE, low=0.01, high=3600.0)),
    'start_timeout': (60.0, descriptor(
        'longest wait for the controllers and subscribers; then exit with code 4, naming '
        'what is missing, s', DOUBLE, low=0.0, high=3600.0)),
    'start_delay': (0.0, descriptor(
        'wall time between everything ready and sample 0, s', DOUBLE, low=0.0, high=3600.0)),
    'tolerate_timeouts': (False, descriptor(
        'end with exit code 0 even when commands timed out or were late (else code 5)', BOOL)),
    'diagnostics_period': (1.0, descriptor('wall s between /diagnostics statuses', DOUBLE,
                                            low=0.01, high=60.0)),
    'exit_on_done': (True, descriptor(
        'shut down when the scenario is over (else keep spinning, publishing nothing)', BOOL)),
}


class VehicleSimNode(Node):
    """The vehicle simulator node (module docstring: topics, modes, start and end).

    Args:
        **kwargs: passed to :class:`rclpy.node.Node` (e.g. ``context``,
            ``parameter_overrides``).

    Raises:
        ValueError: naming the parameter, for a bad mode, integrator, scenario, vehicle file
            or a torque limit the operating point does not fit in.
    """

    core: SimulatorCore
    mode: str
    state: str            # 'waiting' (before sample 0) | 'running' | 'done'
    failed: bool          # the plant failed; the run ended early
    exit_code: int

    def __init__(self, **kwargs) -> None:
        super().__init__(NODE_NAME, **kwargs)
        log_refused_parameter_changes(self)
        p = declare_parameters(self, PARAMETERS)
        self._take_parameters(p)
        self.core = core_from_parameters(p)
        self._ts_ns = round(self.core.Ts * 1e9)
        self.state = 'waiting'
        self.failed = False
        self.exit_code = EXIT_OK
        self.add_on_set_parameters_callback(self._on_set_parameters)
        self._create_publishers(one_of('clock_qos', p['clock_qos'], ('reliable', 'clock')),
                                float(p['diagnostics_period']))
        self._subscribe_commands(p['command_sources'])
        if self.pacing.paced_by:
            self._progress_sub = self.guard.subscribe(
                ClockMsg, ifc.TOPIC_RECORDER_PROGRESS, self._on_recorder_progress, SAMPLE_QOS,
                [self.pacing.paced_by])
        self._ask_controllers()
        self._init_timing()
        self._start_timers()
        self.publish_linear_model()
        self.get_logger().info(
            f"scenario '{self.core.scenario.name}' ({self.core.scenario.duration:g} s, "
            f'{self.core.n_samples} samples of {self.core.Ts:g} s), mode {self.mode}; '
            + (f'waiting for {", ".join(self.controllers)} to be active'
               if self.wait_for_controllers else f'first sample in {self.start_delay:g} s'))

    def _take_parameters(self, p: dict) -> None:
        """The run's parameters (ValueError naming a bad one)."""
        self.mode = one_of('mode', p['mode'], MODES)
        one_of('integrator', p['integrator'], STIFF_METHODS)
        self.command_timeout = float(p['command_timeout'])
        self.realtime_priority = int(p[cpu_priority.PARAMETER])
        self.start_delay = float(p['start_delay'])
        self.start_timeout = float(p['start_timeout'])
        self.wait_for_controllers = bool(p['wait_for_controllers'])
        self.controllers = [str(n) for n in p['controllers']]
        self.tolerate_timeouts = bool(p['tolerate_timeouts'])
        self.exit_on_done = bool(p['exit_on_done'])
        self.wait_for_subscribers = node_names(p['wait_for_subscribers'])
        # pacing by the recorder: the latest sample it has recorded, and a sample held back
        self.pacing = RecorderPacing(str(p['paced_by']).strip(), int(p['max_recorder_lag']),
                                     float(p['recorder_timeout']))

    def _create_publishers(self, clock_qos: str, diagnostics_period: float) -> None:
        pub = self.create_publisher
        #: the /clock publisher (the simulation time of every node)
        self.clock_publisher = pub(ClockMsg, ifc.TOPIC_CLOCK,
                              PUBLISH_QOS if clock_qos == 'reliable' else CLOCK_SUB_QOS)
        self._pub_v = pub(TwistStamped, ifc.TOPIC_VELOCITY, PUBLISH_QOS)
        self._pub_beta = pub(Vector3Stamped, ifc.TOPIC_SIDESLIP, PUBLISH_QOS)
        self._pub_r = pub(TwistStamped, ifc.TOPIC_YAW_RATE, PUBLISH_QOS)
        self._pub_wheels = pub(JointState, ifc.TOPIC_WHEEL_STATES, PUBLISH_QOS)
        self._pub_steering = pub(JointState, ifc.TOPIC_STEERING, PUBLISH_QOS)
        self._pub_speed_request = pub(TwistStamped, ifc.TOPIC_SPEED_REQUEST, PUBLISH_QOS)
        self._status = StatusPublisher(self, diagnostics_period)
        self._sample_pubs = (self.clock_publisher, self._pub_steering, self._pub_speed_request,
                             self._pub_v, self._pub_beta, self._pub_r, self._pub_wheels,
                             self._status.publisher)
        self._msgs = StateMessages()
        self._clock_msg = ClockMsg()
        self.samples_published = 0       # each sample: one message on every state topic
        self.diagnostics_published = 0
        self._lm_pubs = {topic: pub(Float64MultiArray, topic, LATCHED_QOS)
                         for topic in ifc.LINEAR_MODEL_TOPICS}

    def _subscribe_commands(self, sources: str) -> None:
        """The torque command topics, each accepted only from its legitimate writers."""
        # one legitimate writer per command topic, pinned by endpoint (ros_common/sources.py)
        self.guard = SourceGuard(self, on_change=lambda topic, foreign: self._on_foreign())
        writers = command_writers(sources, self.controllers)
        self._cmd_subs = {
            wheel: self.guard.subscribe(
                WrenchStamped, ifc.torque_cmd_topic(wheel),
                lambda msg, wheel=wheel: self._on_command(wheel, msg), SAMPLE_QOS,
                writers[wheel])
            for wheel in ifc.WHEELS}

    def _ask_controllers(self) -> None:
        """Lifecycle-state clients of the controllers that must be active before sample 0."""
        self._state_clients = {name: self.create_client(GetState, f'{name}/get_state')
                               for name in self.controllers} if self.wait_for_controllers else {}
        self._controller_state: dict[str, str] = dict.fromkeys(self._state_clients, 'unknown')
        self._state_futures: dict[str, object] = {}
        self._last_query = -STATE_QUERY_S

    def _init_timing(self) -> None:
        """The start-up and per-sample timing state and statistics."""
        self._wall = steady_clock()
        self._created_at = time.monotonic()
        self._ready_at: float | None = None      # monotonic s: everything ready
        self._published_at = 0.0                 # monotonic s: when the current sample went out
        self._current_stamp_ns = -1
        self._previous_published_at, self._previous_stamp_ns = 0.0, -1
        self._late_timed: set[str] = set()       # see _publish_sample
        self._unmatched_since: float | None = None
        self._integration_s = 0.0                # wall time of the last plant step, s
        self.latency = {w: TimingStats() for w in ifc.WHEELS}   # sample out -> command in, s
        self.wrong_stamp = dict.fromkeys(ifc.WHEELS, 0)        # commands for another sample
        self.period = TimingStats()              # wall time from one sample to the next, s

    def _start_timers(self) -> None:
        self._start_timer = self.create_timer(START_POLL_S, self._on_start_poll,
                                              clock=self._wall)
        self._diag_timer = self.create_timer(self._status.period_s,
                                             self._on_diagnostics_timer, clock=self._wall)
        self._run_timer = None

    # ------------------------------------------------------------------ publishing
    def publish_linear_model(self) -> None:
        """Publish the core's linear model on the latched ``vehicle/linear_model/*`` topics."""
        self._lm_published_at = time.monotonic()
        lm = self.core.linear_model()
        for topic, msg in linear_model_msgs(lm.A_d, lm.B_d, lm.x_ss, lm.u_ss, lm.Ts).items():
            self._lm_pubs[topic].publish(msg)

    def _publish_sample(self, out: SampleOutputs, tick_at: float) -> None:
        """Publish sample ``out``; ``tick_at`` (monotonic s) is when its sample began (the
        real-time tick, or in lock-step the last command of the previous sample), the
        reference of its commands' latency and margin."""
        m = self._msgs
        m.fill(out.sim_time_ns, out.V, out.beta, out.yaw_rate, out.wheel_speeds,
               out.applied_torques, out.delta, out.speed_request)
        self._clock_msg.clock = m.velocity.header.stamp
        self._previous_published_at, self._previous_stamp_ns = (self._published_at,
                                                                self._current_stamp_ns)
        # wheels whose command for the previous sample is in (on time) or was timed late
        self._late_timed = set(ifc.WHEELS) - set(self.core.last_events.timed_out)
        self._current_stamp_ns = out.sim_time_ns
        if self._published_at:
            self.period.add(tick_at - self._published_at)
        self._published_at = tick_at
        self.samples_published += 1
        self.clock_publisher.publish(self._clock_msg)
        # the driver's inputs of t_k first: a consumer pairing them with the states has them
        self._pub_steering.publish(m.steering)
        self._pub_speed_request.publish(m.speed_request)
        self._pub_v.publish(m.velocity)
        self._pub_beta.publish(m.sideslip)
        self._pub_r.publish(m.yaw_rate)
        self._pub_wheels.publish(m.wheel_states)

    # ------------------------------------------------------------------ diagnostics
    def late_commands(self) -> dict[str, int]:
        """Per wheel: samples integrated without that wheel's command (timed out or late)."""
        return dict(self.core.timeouts)

    def level(self) -> bytes:
        ev = self.core.last_events
        if (self.failed or self.exit_code == EXIT_START_TIMEOUT or self.guard.foreign
                or ev.conflicted or self.core.conflicted_now() or self.core.safe_state.active):
            return ERROR
        return WARN if (ev.timed_out or ev.rejected or self.state == 'waiting') else OK

    def _on_diagnostics_timer(self) -> None:
        self.guard.refresh()   # a foreign publisher that replaced one, the count unchanged
        self.publish_diagnostics()

    def publish_diagnostics(self, force: bool = False, message: str | None = None) -> None:
        """The status of the simulator (rate-limited unless ``force``)."""
        level = self.level()
        if not self._status.claim(level, force):
            return
        self.diagnostics_published += 1
        ev = self.core.last_events
        if message is None:
            problems = [f'{what}: {", ".join(wheels)}' for what, wheels in
                        (('timed out', ev.timed_out), ('rejected non-finite', ev.rejected),
                         ('clamped', ev.clamped), ('integrity conflict, held', ev.conflicted),
                         ('safe state: equal torque split, no command from',
                          self.core.safe_state.silent_wheels()),
                         ('foreign command writer refused', self.tainted_wheels()))
                        if wheels]
            message = ('; '.join(problems) or 'ok') if self.state != 'waiting' else \
                'waiting for: ' + ', '.join(self._missing()) if self._missing() else 'starting'
        values = {'state': self.state, 'sample': self.core.k, 'sim_time': self.core.sim_time,
                  'mode': self.mode, 'done': self.core.done,
                  'integration_time_ms': 1e3 * self._integration_s,
                  **self.period.summary_ms('sample_period')}
        for kind, per_wheel in self.core.counters().items():
            for wheel, n in per_wheel.items():
                values[f'{kind}.{wheel}'] = n
        safe = self.core.safe_state
        values.update({'safe_state': safe.active, 'safe_state_entries': safe.entries,
                       'safe_state_samples': safe.samples})
        values.update(self.guard.status_values())
        values.update(self.pacing.status_values())
        values.update(published_values(
            {p.topic_name: (self.diagnostics_published if p is self._status.publisher
                            else self.samples_published) for p in self._sample_pubs}))
        for wheel in ifc.WHEELS:
            values[f'wrong_stamp.{wheel}'] = self.wrong_stamp[wheel]
            values[f'refused_commands.{wheel}'] = self.guard.refused_on(
                self._cmd_subs[wheel].topic_name)
            stats = self.latency[wheel]
            values.update({f'{k}.{wheel}': v for k, v in stats.summary_ms('latency').items()})
            if self.mode == 'realtime':
                values.update({f'{k}.{wheel}': v
                               for k, v in stats.margin_ms(self.core.Ts).items()})
        self._status.publish(NODE_NAME, NODE_NAME, level, message, values,
                             self.core.outputs().sim_time_ns)

    # ------------------------------------------------------------------ callbacks
    def tainted_wheels(self) -> tuple[str, ...]:
        """Wheels whose command topic has a foreign writer now (refused; the pinned
        controller's commands go on being applied)."""
        foreign = self.guard.foreign
        return tuple(w for w, sub in self._cmd_subs.items() if sub.topic_name in foreign)

    def _on_foreign(self) -> None:
        """A command topic got or lost a foreign publisher: say so at once."""
        self.publish_diagnostics(force=True)

    def _on_command(self, wheel: str, msg: WrenchStamped) -> None:
        if self.state != 'running':
            return
        if self.pacing.held is not None:
            # the integrated sample is held back for the recorder: nobody has seen it, so a
            # command now is for an earlier sample
            self.wrong_stamp[wheel] += 1
            return
        stamp_ns, value = command_of(msg)
        k = self.core.k
        if stamp_ns != self._current_stamp_ns:
            # a command for another sample (late, replayed or from the future) is never
            # applied to this one; a late one still counts in the latency (negative margin)
            self.wrong_stamp[wheel] += 1
            if stamp_ns == self._previous_stamp_ns and wheel not in self._late_timed:
                self._late_timed.add(wheel)
                self.latency[wheel].add(time.monotonic() - self._previous_published_at)
            self.get_logger().warn(
                f'{wheel}: command stamped {stamp_ns * 1e-9:.3f} s ignored at sample {k} '
                f'(t = {self.core.sim_time:.3f} s)', throttle_duration_sec=WARN_THROTTLE_S)
            return
        first = wheel in self.core.missing_commands()
        conflicts = self.core.conflicts[wheel]
        earlier = self.core.first_command(wheel)
        result = self.core.accept_command(wheel, value, k)
        if first:
            self.latency[wheel].add(time.monotonic() - self._published_at)
        if result == CMD_REJECTED:
            self.get_logger().warn(f'{wheel}: non-finite torque command {value!r} rejected; '
                                   'holding the previous one',
                                   throttle_duration_sec=WARN_THROTTLE_S)
        elif result == CMD_CONFLICT and self.core.conflicts[wheel] > conflicts:
            self.get_logger().error(
                f'{wheel}: integrity conflict at sample {k}: two different commands '
                f'({earlier:g} and {value:g} N m) from '
                f'{self.guard.pinned_text(self._cmd_subs[wheel].topic_name)}; the sample '
                'counts as missing: holding the previous torque')
            self.publish_diagnostics(force=True)
        elif result == CMD_CLAMPED:
            self.get_logger().warn(f'{wheel}: torque command {value:g} N m clamped to '
                                   f'+-{self.core.torque_limit:g} N m',
                                   throttle_duration_sec=WARN_THROTTLE_S)
        if self.mode == 'lockstep' and self.core.all_commands_in():
            self._step()

    def _missing_subscribers(self) -> list[str]:
        """Nodes that must subscribe but have not yet: the recorder on every per-sample topic
        of the contract (states, clock, commands, plans, diagnostics), the controllers on the
        state topics."""
        need: dict[str, tuple[str, ...]] = {}
        for name in self.wait_for_subscribers:
            need[name] = ifc.PER_SAMPLE_TOPICS
        for name in self._state_clients:
            need.setdefault(name, ifc.STATE_TOPICS)
        return missing_subscribers(self, need)

    def _publishers_matched(self) -> bool:
        """Every per-sample publisher of the simulator has matched every subscription the graph
        lists for its topic: sample 0 reaches everyone."""
        return publishers_matched(self, self._sample_pubs)

    def _query_controllers(self, now: float) -> None:
        """Ask every expected controller for its lifecycle state (one request in flight)."""
        for name, (fut, sent) in list(self._state_futures.items()):
            if fut.done():
                res = fut.result()
                self._controller_state[name] = res.current_state.label if res else 'unknown'
                del self._state_futures[name]
            elif now - sent > STATE_QUERY_TIMEOUT_S:
                # a reply lost while the service was still being discovered: ask again
                self._state_clients[name].remove_pending_request(fut)
                del self._state_futures[name]
        if now - self._last_query < STATE_QUERY_S:
            return
        self._last_query = now
        for name, client in self._state_clients.items():
            if name in self._state_futures or self._controller_state[name] == 'active':
                continue
            if client.service_is_ready():
                self._state_futures[name] = (client.call_async(GetState.Request()), now)

    def _missing(self) -> list[str]:
        missing = [f'{n} ({s})' for n, s in self._controller_state.items() if s != 'active']
        missing += [f'{n} (not subscribed)' for n in self._missing_subscribers()
                    if self._controller_state.get(n, 'active') == 'active']
        if not missing and not self.guard.settled():
            missing = ['the graph to name every command publisher']
        if missing or self._publishers_matched():
            self._unmatched_since = None
            return missing
        # everyone is there; the DDS matching of the simulator's own topics is the last step.
        # A subscriber whose QoS can never match (e.g. one asking for transient local) must
        # not keep the run from starting: after MATCH_GRACE_S, start and say so.
        now = time.monotonic()
        if self._unmatched_since is None:
            self._unmatched_since = now
        if now - self._unmatched_since < MATCH_GRACE_S:
            return ['the matching of the simulator topics with their subscribers']
        self.get_logger().warning(f'starting although not every subscriber of the simulator '
                                  f'topics matched within {MATCH_GRACE_S:g} s (an incompatible '
                                  'QoS?)', once=True)
        return []

    def _on_start_poll(self) -> None:
        now = time.monotonic()
        if now - self._lm_published_at >= LM_REPUBLISH_S:
            # a late joiner of a transient-local topic may otherwise get it only at the next
            # DDS heartbeat (3 s with Fast DDS): publish again until the run starts
            self.publish_linear_model()
        if self._ready_at is None:
            self._query_controllers(now)
            missing = self._missing()
            if not missing:
                self._ready_at = now
            elif now - self._created_at >= self.start_timeout:
                why = (f'not starting: after {self.start_timeout:g} s still missing '
                       f'{", ".join(missing)}')
                self.get_logger().error(why)
                self._start_timer.cancel()
                self.exit_code = EXIT_START_TIMEOUT
                self.state = 'done'
                self.publish_diagnostics(force=True, message=why)
                self.context.try_shutdown()
                return
            else:
                self.publish_diagnostics()
        if self._ready_at is None or now - self._ready_at < self.start_delay:
            return
        self._start_run()

    def _start_run(self) -> None:
        """Everything is ready and the start delay is over: sample 0, and the run's timer."""
        self._start_timer.cancel()
        for client in self._state_clients.values():
            self.destroy_client(client)
        self._state_clients = {}
        self.state = 'running'
        cpu_priority.take_realtime_priority(self.get_logger(), self.realtime_priority)
        if self.mode == 'lockstep':
            self._run_timer = self.create_timer(TIMEOUT_POLL_S, self._on_timeout_poll,
                                                clock=self._wall)
        else:
            self._run_timer = self.create_timer(self.core.Ts, self._step, clock=self._wall)
        self.get_logger().info(f'starting: sample 0 ({time.monotonic() - self._created_at:.1f} '
                               's after start-up)')
        self._publish_sample(self.core.outputs(), time.monotonic())
        self.publish_diagnostics(force=True)

    def _on_timeout_poll(self) -> None:
        if self.state != 'running':
            return
        if self.pacing.held is not None:
            self._release_paced()
            return
        if self.core.all_commands_in():
            self._step()
            return
        if time.monotonic() - self._published_at < self.command_timeout:
            return
        self.get_logger().warn(
            f'sample {self.core.k}: no command from {", ".join(self.core.missing_commands())} '
            f'within {self.command_timeout:g} s; holding the previous torque',
            throttle_duration_sec=WARN_THROTTLE_S)
        self._step()

    def _on_set_parameters(self, params: Sequence[Parameter]) -> SetParametersResult:
        for param in params:
            if param.name in PARAMETERS and PARAMETERS[param.name][1].read_only:
                return SetParametersResult(successful=False,
                                           reason=f'{param.name} is read-only: it is read once '
                                                  'at start-up')
        return SetParametersResult(successful=True)

    def _report_safe_state(self, k: int, event: str | None) -> None:
        """Say when sample ``k`` entered (ERROR) or left (WARN) the safe state."""
        safe = self.core.safe_state
        if event == SAFE_ENTERED:
            self.get_logger().error(
                f'sample {k}: no valid command from {", ".join(safe.silent_wheels())} for '
                f'more than {safe.policy.max_hold_samples} samples: safe state, every wheel '
                f'ramps to the equal torque split ({safe.target:.1f} N m each, no torque '
                f'vectoring) over {safe.policy.ramp_samples} samples')
            self.publish_diagnostics(force=True)
        elif event == SAFE_LEFT:
            self.get_logger().warning(f'sample {k}: valid commands from every wheel again: '
                                      f'back to control after {safe.samples} samples in the '
                                      'safe state so far')
            self.publish_diagnostics(force=True)

    # ------------------------------------------------------------------ the run
    def _step(self) -> None:
        """Integrate one sample and publish the next, or end the run."""
        if self.state != 'running':
            return
        tick_at = time.monotonic()
        t0 = time.perf_counter()
        try:
            out = self.core.advance()
        except PlantError as exc:
            self.get_logger().error(f'sample {self.core.k}: plant failed, ending the run: {exc}')
            self.failed = True
            self.publish_diagnostics(force=True, message=f'plant failed: {exc}')
            self._finish()
            return
        self._integration_s = time.perf_counter() - t0
        events = self.core.last_events
        self._report_safe_state(out.k - 1, events.safe_state)
        if self.mode == 'realtime' and events.timed_out:
            self.get_logger().warn(f'sample {out.k - 1}: no command from '
                                   f'{", ".join(events.timed_out)} by the tick; holding the '
                                   'previous torque', throttle_duration_sec=WARN_THROTTLE_S)
        if self.pacing.hold(out, tick_at, time.monotonic(), self.mode == 'lockstep'):
            return      # published by _release_paced once the recorder has caught up
        self._emit(out, tick_at)

    def _on_recorder_progress(self, msg: ClockMsg) -> None:
        pacing = self.pacing
        pacing.recorded(stamp_to_ns(msg.clock) // self._ts_ns)
        if pacing.held is not None:
            self._release_paced()
        elif pacing.paced_again(self.core.k):
            self.get_logger().info(f'the recorder caught up (sample {pacing.recorder_k}): '
                                   'paced by it again')

    def _release_paced(self) -> None:
        """Publish the sample held back for the recorder once it is within the lag, or once
        ``recorder_timeout`` has passed (then unpaced until it catches up)."""
        pacing = self.pacing
        released = pacing.release(time.monotonic())
        if released is None:
            return
        held, stalled = released
        if stalled:
            self.get_logger().error(
                f'{pacing.paced_by} is {pacing.behind(held.out.k)} samples behind and did not '
                f'catch up within {pacing.timeout:g} s (stalled or gone): going on unpaced '
                '(its bag may miss messages; it reports them)')
        # the wait is the recorder's, not the controllers': the sample starts now
        self._emit(held.out, time.monotonic())

    def _emit(self, out: SampleOutputs, tick_at: float) -> None:
        """Publish an integrated sample, the status when due, and end the run after the
        last."""
        self._publish_sample(out, tick_at)
        if self._status.due(self.level()):
            self.publish_diagnostics()
        if self.core.done:
            self._finish()

    def _finish(self) -> None:
        self.state = 'done'
        if self._run_timer is not None:
            self._run_timer.cancel()
        c = self.core.counters()
        late = sum(c['timeouts'].values())
        if self.failed:
            self.exit_code = EXIT_SIM_FAILED
        elif late and not self.tolerate_timeouts:
            self.exit_code = EXIT_TIMEOUTS
        self.publish_diagnostics(force=True)
        worst = {w: s.margin_ms(self.core.Ts)['deadline_margin_min_ms']
                 for w, s in self.latency.items()}
        margin = (', worst margin to the tick (ms) ' + ', '.join(
            f'{w} {m:.1f}' for w, m in worst.items())) if self.mode == 'realtime' else ''
        self.get_logger().info(
            f'run {"failed" if self.failed else "done"} at sample {self.core.k} '
            f'(t = {self.core.sim_time:g} s); commands timed out or late {late} '
            f'({", ".join(f"{w} {n}" for w, n in c["timeouts"].items())}), wrong stamp '
            f'{sum(self.wrong_stamp.values())}, rejected {sum(c["rejected"].values())}, '
            f'clamped {sum(c["clamped"].values())}{margin}; exit code {self.exit_code}'
            + (' (timeouts tolerated)' if late and self.tolerate_timeouts else ''))
        if not self.exit_on_done:
            return
        if self.pacing.must_drain(self.core.k):
            # the recorder is behind: wait (at most recorder_timeout) until it has recorded
            # the last sample, or its bag would lose the end of the run
            self._drain_since = time.monotonic()
            self._drain_timer = self.create_timer(TIMEOUT_POLL_S, self._on_drain_poll,
                                                  clock=self._wall)
            return
        self._shutdown_when_acked()

    def _on_drain_poll(self) -> None:
        pacing = self.pacing
        caught_up = pacing.recorder_k >= self.core.k
        if not caught_up and time.monotonic() - self._drain_since < pacing.timeout:
            return
        self._drain_timer.cancel()
        if not caught_up:
            pacing.stall()
            self.get_logger().warning(
                f'{pacing.paced_by} had recorded up to sample {pacing.recorder_k} of '
                f'{self.core.k} after {pacing.timeout:g} s: ending anyway (its bag may '
                'miss the last samples; it reports them)')
            self.publish_diagnostics(force=True)
        self._shutdown_when_acked()

    def _shutdown_when_acked(self) -> None:
        """Wait (at most FINAL_ACK_TIMEOUT_S in all) for the subscribers to acknowledge the
        last messages, then end."""
        deadline = time.monotonic() + FINAL_ACK_TIMEOUT_S   # one budget for all topics
        for p in self._sample_pubs:
            left = deadline - time.monotonic()
            if left <= 0.0 or not p.wait_for_all_acked(Duration(nanoseconds=int(left * 1e9))):
                break
        self.context.try_shutdown()

    def destroy_node(self) -> None:
        """The guarded subscriptions (waitables, which rclpy does not destroy with the node)
        go with the node."""
        guard = getattr(self, 'guard', None)
        if guard is not None:
            guard.destroy()
        super().destroy_node()


def main(args: list[str] | None = None) -> int:
    """Run the simulator until the scenario ends or SIGINT/SIGTERM; return the exit code."""
    return run_node(VehicleSimNode, NODE_NAME, args)


if __name__ == '__main__':
    sys.exit(main())
