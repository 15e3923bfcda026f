"""The lifecycle controller node's shared machinery: what a wheel controller and the
centralized controller node both do.

:class:`ControllerNodeBase` waits for the latched linear model, configures (plausibility
checks, the design from the cache or built), activates, pairs the state topics into samples,
applies the timing (lock-step or real-time deadline), guards the sources of its topics and
publishes ``/diagnostics``; the subclasses say what a sample computes and publishes. See
:mod:`dnc_mpc_ros.nodes.wheel_controller` for the behaviour a user sees.
"""
from __future__ import annotations

import time

import numpy as np
from rclpy.duration import Duration
from rclpy.lifecycle import LifecycleNode, LifecycleState, TransitionCallbackReturn
from rosgraph_msgs.msg import Clock as ClockMsg
from std_msgs.msg import Float64MultiArray

from dnc_mpc_ros import interface as ifc
from dnc_mpc_ros.recording.delivery import published_values
from dnc_mpc_ros.nodes.sample_logic import (
    DRIVER_TOPICS,
    LINEAR_MODEL_SHAPES,
    CommandResult,
    InputRejected,
    Plausibility,
    Sample,
    SampleGate,
    linear_model_of,
    model_arrays,
    same_model,
)
from dnc_mpc_ros.ros_common.clocks import steady_clock
from dnc_mpc_ros.nodes.command_safety import ENTERED, LEFT, CommandSafety
from dnc_mpc_ros.nodes.controller_parameters import TIMING_PARAMETERS
from dnc_mpc_ros.nodes.deadline import deadline_after_tick
from dnc_mpc_ros.ros_common import cpu_priority
from dnc_mpc_ros.ros_common.diagnostics import (
    ERROR,
    OK,
    WARN,
    WARN_THROTTLE_S,
    IterationStats,
    StatusPublisher,
    TimingStats,
)
from dnc_mpc_ros.ros_common.graph import missing_subscribers, node_names, publishers_matched
from dnc_mpc_ros.ros_common.messages import (
    CLOCK_SUB_QOS,
    LATCHED_QOS,
    SAMPLE_QOS,
    SENSOR_QOS,
    DRIVER_PARSERS,
    DRIVER_TYPES,
    STATE_PARSERS,
    STATE_TYPES,
    msg_to_array,
    stamp_to_ns,
)
from dnc_mpc_ros.ros_common.params import (
    declare_parameters,
    descriptor,
    log_refused_parameter_changes,
    one_of,
    parameter_type,
)
from dnc_mpc_ros.ros_common.sources import SourceGuard, Steady
from dnc_mpc_ros.ros_common.safe_state import SafeStatePolicy
from dnc_mpc_ros.vehicle_control.controller import (ControllerConfig, LinearModelData,
                                                    VehicleController)
from dnc_mpc_ros.vehicle_control.model_file import load_linear_model, model_differences

NODE_PREFIX = ifc.WHEEL_NODE_PREFIX
#: topic -> parser and message type of every input a sample may pair
INPUT_PARSERS = {**STATE_PARSERS, **DRIVER_PARSERS}
INPUT_TYPES = {**STATE_TYPES, **DRIVER_TYPES}
TIMINGS = ('lockstep', 'realtime')
WAIT_LOG_PERIOD_S = 5.0      # wall s between "waiting for the linear model" lines
EXIT_NO_MODEL = 3            # exit code when the linear model never came or was unusable
PLANT_CHECK_S = 0.1          # wall s between checks for a lost plant



class ControllerNodeBase(LifecycleNode):
    """What the wheel and centralized nodes share: parameters, the latched linear model and
    the lifecycle, the stamp-paired state inputs, plant-loss detection and the diagnostics.

    Args:
        node_name: the ROS node name.
        controller: an already designed controller (tests). It is used once the linear model
            arrives if that model equals ``controller.lm``; otherwise the node designs (or
            loads the stored design) itself. The attribution is this node's ``attribution``
            parameter (scheduled over an envelope: the envelope's); it does not change the
            design.
        **kwargs: passed to ``LifecycleNode`` (``context``, ``parameter_overrides``, ...).
    """

    diag_name: str = 'controller'
    #: the wheels of a result's commands, in order (a wheel node: its own)
    commanded_wheels: tuple[str, ...] = ifc.WHEELS
    #: the device the diagnostics status describes (the ROS convention: a hardware id)
    hardware_id: str = 'controller'

    def __init__(self, node_name: str, controller: VehicleController | None = None,
                 **kwargs) -> None:
        super().__init__(node_name, **kwargs)
        log_refused_parameter_changes(self)
        try:
            p = self._declare_parameters()
        except BaseException:
            self.destroy_node()   # a refused node must not linger in the graph
            raise
        self._take_parameters(p)
        self._init_state(controller)
        self._status = StatusPublisher(self, float(p['diagnostics_period']))
        self._subscribe_linear_model()
        self._follow_clock()
        self._start_timers()
        self._log_waiting()

    def _declare_parameters(self) -> dict:
        """Declare the configuration and the timing parameters and refuse bad ones now
        (ValueError naming the parameter); the timing parameters' values."""
        self._declare_config_parameters()
        p = declare_parameters(self, TIMING_PARAMETERS)
        one_of('timing', p['timing'], TIMINGS)
        if p['state_reliability'] not in ('reliable', 'best_effort'):
            raise ValueError("parameter 'state_reliability' must be reliable or "
                             f"best_effort; got {p['state_reliability']!r}")
        self.config = self.controller_config()  # refuse bad parameters now
        self.safe_policy = SafeStatePolicy(max_hold_samples=p['max_hold_samples'],
                                           ramp_samples=p['safe_ramp_samples'])
        return p

    def _take_parameters(self, p: dict) -> None:
        self.timing = p['timing']
        self.deadline_fraction = float(p['deadline_fraction'])
        self.deadline_reserve = float(p['deadline_reserve'])
        self.realtime_priority = int(p[cpu_priority.PARAMETER])
        self.linear_model_timeout = float(p['linear_model_timeout'])
        self.plant_timeout = float(p['plant_timeout'])
        self.activate_timeout = float(p['activate_timeout'])
        self.wait_for_subscribers = node_names(p['wait_for_subscribers'])
        self.autostart = bool(p['autostart'])
        self.plant_node = str(p['plant_node'])
        self.envelope_file = str(p['envelope'])
        path = str(p['expected_model']).strip()
        #: the model this node must be given (None: any plausible one)
        self.expected_model = load_linear_model(path) if path else None
        self.state_qos = SAMPLE_QOS if p['state_reliability'] == 'reliable' else SENSOR_QOS

    def _init_state(self, controller: VehicleController | None) -> None:
        # one legitimate writer per input topic (see dnc_mpc_ros/ros_common/sources.py)
        self.guard = SourceGuard(self, on_change=lambda topic, foreign: self._on_foreign())
        self.ctrl: VehicleController | None = None
        self.exit_code = 0
        self.commanding = False          # lifecycle state 'active'
        self.gate: SampleGate | None = None
        self.solve_stats = TimingStats()
        self.latency_stats = TimingStats()   # sample arrival -> command out, s
        #: iterations completed per sample (an iterating wheel node sets it at start)
        self.iteration_stats: IterationStats | None = None
        self.commands_sent = 0
        self.published: dict[str, int] = {}   # topic -> messages published (diagnostics too)
        self.internal_errors = 0         # unexpected exceptions in a per-sample callback
        self.rejected_models = 0
        self.model_mismatch: set[str] = set()   # linear-model topics that differ from the design
        self.last_result: CommandResult | None = None
        self.safety: CommandSafety | None = None     # the bounded hold, once configured
        self.plant_lost = False
        self.plant_losses = 0
        self._last_state_at: float | None = None
        self._given_controller = controller
        #: the stored envelope and its rule (None: the one-point design)
        self.envelope = None
        self.schedule = None
        #: the published linear model accepted at configure (a later one is compared to it)
        self.designed_lm: LinearModelData | None = None
        self._undesignable: LinearModelData | None = None   # its design failed
        self._design_error = ''
        self._lm: dict[str, np.ndarray] = {}
        self._problem = ''               # the current fault, for diagnostics

    def _subscribe_linear_model(self) -> None:
        # latched, sent once: a model that comes before the graph names its writer is kept
        self._lm_subs = {topic: self.guard.subscribe(
            Float64MultiArray, topic, lambda msg, t=topic: self._on_linear_model(t, msg),
            LATCHED_QOS, [self.plant_node], keep_unverified=True)
            for topic in LINEAR_MODEL_SHAPES}

    def _follow_clock(self) -> None:
        """The simulation clock (the reference of the gate's "from the future" check and of
        a new run): a /clock subscription of the node's own, pinned to ``plant_node``. With
        use_sim_time (as the runner and the launch file set it) rclpy's time source follows
        /clock too, from any writer, for the node's ROS time (log stamps); the control path
        never reads that one."""
        #: the guarded /clock subscription
        self.clock_subscription = self.guard.subscribe(
            ClockMsg, ifc.TOPIC_CLOCK, lambda msg: self._observe_clock(stamp_to_ns(msg.clock)),
            CLOCK_SUB_QOS, [self.plant_node])

    def _start_timers(self) -> None:
        self._t_start = time.monotonic()
        self._last_wait_log = -WAIT_LOG_PERIOD_S
        self._wall = steady_clock()
        self._wait_timer = self.create_timer(0.5, self._check_linear_model, clock=self._wall)
        self._diag_timer = self.create_timer(self._status.period_s, self._diagnostics_tick,
                                             clock=self._wall)
        self._plant_timer = self.create_timer(PLANT_CHECK_S, self._check_plant, clock=self._wall)

    # ------------------------------------------------------------------ parameters
    def _declare_config_parameters(self) -> None:
        for name, f in ControllerConfig.__dataclass_fields__.items():
            default = list(f.default) if isinstance(f.default, tuple) else f.default
            self.declare_parameter(name, default, descriptor(
                f'config/controller.yaml: {name} (read at configure)', parameter_type(default)))

    def controller_config(self) -> ControllerConfig:
        """The ControllerConfig from this node's parameters (``--params-file`` works)."""
        params = {name: self.get_parameter(name).value
                  for name in ControllerConfig.__dataclass_fields__}
        return ControllerConfig.from_mapping(params, label=f'{self.get_name()} parameters')

    # ------------------------------------------------------------------ linear model
    @property
    def ready(self) -> bool:
        """Configured and active: the node commands."""
        return self.commanding

    def _log_waiting(self) -> None:
        missing = [t for t in LINEAR_MODEL_SHAPES if t not in self._lm]
        self.get_logger().info(
            f'waiting for vehicle/linear_model/* from vehicle_sim (missing: '
            f'{", ".join(t.rsplit("/", 1)[-1] for t in missing)})')
        self._last_wait_log = time.monotonic()

    def _check_linear_model(self) -> None:
        if self.ctrl is not None:
            self._wait_timer.cancel()
            return
        self.guard.refresh()   # delivers a kept model whose writer the graph now names
        now = time.monotonic()
        if now - self._t_start > self.linear_model_timeout:
            missing = [t for t in LINEAR_MODEL_SHAPES if t not in self._lm]
            self._fail(f'no usable linear model after {self.linear_model_timeout:g} s: '
                       + (f'the last one: {self._design_error}' if self._design_error else
                          f'missing {", ".join(missing)}; is vehicle_sim running (same '
                          'ROS_DOMAIN_ID)?'))
        elif now - self._last_wait_log >= WAIT_LOG_PERIOD_S:
            self._log_waiting()

    def _on_linear_model(self, topic: str, msg: Float64MultiArray) -> None:
        """A model from the pinned simulator endpoint (the guard refused any other)."""
        if self.exit_code:
            return  # failed for good
        if self.ctrl is not None:
            self._compare_model(topic, msg)   # configured once; a republished model is checked
            return
        try:
            self._lm[topic] = msg_to_array(msg, topic, LINEAR_MODEL_SHAPES[topic])
        except ValueError as exc:
            self.rejected_models += 1
            self.get_logger().error(f'rejected linear model: {exc}')
            return
        if len(self._lm) == len(LINEAR_MODEL_SHAPES) and self.autostart:
            self.trigger_configure()
            if self.ctrl is not None:   # activate once connected (see _try_activate)
                self._configured_at = time.monotonic()
                self._connected = Steady()     # connected() for SETTLE_S: activate
                self._activate_timer = self.create_timer(0.02, self._try_activate,
                                                         clock=self._wall)

    def _compare_model(self, topic: str, msg: Float64MultiArray) -> None:
        """A model published after configure must be the one designed on: a restarted
        simulator with another model is reported (ERROR), never silently ignored."""
        try:
            value = msg_to_array(msg, topic, LINEAR_MODEL_SHAPES[topic])
        except ValueError:
            value = None
        current = model_arrays(self.designed_lm)[topic]
        same = value is not None and np.array_equal(value, current)
        if same and topic in self.model_mismatch:
            self.model_mismatch.discard(topic)
            self.get_logger().info(f'{topic}: the published model is the designed one again')
            self.publish_diagnostics(force=True)
        elif not same and topic not in self.model_mismatch:
            self.model_mismatch.add(topic)
            self.get_logger().error(f'{topic}: the simulator now publishes another linear model '
                                    'than the one this node was designed on; it keeps the old '
                                    'design: restart the node to use the new model')
            self.publish_diagnostics(force=True)

    def connected(self) -> bool:
        """Every node of ``wait_for_subscribers`` subscribes to this node's per-sample
        topics, every per-sample publisher of this node has matched every subscription the
        graph lists for its topic, and every per-sample subscription every publisher, which
        the graph knows by node name: a sample or a command sent now reaches everyone that
        asked for it (the recorder included), and the legitimate inputs are not refused."""
        if self.missing_subscribers() or not publishers_matched(self,
                                                                self._sample_publishers()):
            return False
        for sub in self._sample_subscriptions():
            if sub.get_publisher_count() < len(self.get_publishers_info_by_topic(
                    sub.topic_name)):
                return False
        # every input's publisher known by name, and (iterating) every peer's plan publisher
        # matched: sample 0's round-0 plans must not be lost or refused
        return self.peers_connected() and self.guard.settled(pin=False)

    def missing_subscribers(self) -> list[str]:
        """The nodes of ``wait_for_subscribers`` that the graph does not list yet as
        subscribers of every per-sample topic this node publishes."""
        topics = [pub.topic_name for pub in self._sample_publishers()]
        return missing_subscribers(self, {name: topics for name in self.wait_for_subscribers})

    def peers_connected(self) -> bool:
        """The peers' topics this node needs have a matched publisher (subclasses)."""
        return True

    def _try_activate(self) -> None:
        now = time.monotonic()
        waited = now - self._configured_at
        connected = self.connected()
        settled = self._connected.update(connected, now)
        if not settled and waited < self.activate_timeout:
            return
        self.guard.settled()     # pin every legitimate writer the graph lists alone
        duplicates = self.guard.duplicates
        if duplicates:
            # two endpoints under a legitimate writer's name: never activate on a timeout
            # (the guard logged it at ERROR); wait until one of them is gone
            self._problem = ('not activating: more than one endpoint under the name of '
                             + '; '.join(f'{", ".join(n)} on {t}'
                                         for t, n in sorted(duplicates.items())))
            self.publish_diagnostics(force=waited >= self.activate_timeout, level=ERROR)
            return
        self._problem = ''
        self._activate_timer.cancel()
        if not connected:
            missing = self.missing_subscribers()
            self.get_logger().warning(f'activating although not every topic (or peer) '
                                      f'matched within {self.activate_timeout:g} s'
                                      + (f" (not subscribed yet: {', '.join(missing)})"
                                         if missing else ''))
        self.trigger_activate()

    def _sample_publishers(self) -> list:
        return []

    def _sample_subscriptions(self) -> list:
        return list(self._input_subs)

    def linear_model(self) -> LinearModelData:
        """The linear model received on the topics (all five in)."""
        return linear_model_of(self._lm)

    # ------------------------------------------------------------------ lifecycle
    def on_configure(self, state: LifecycleState) -> TransitionCallbackReturn:
        """Check the model, load (or make) the design, build the core and the topics."""
        if len(self._lm) < len(LINEAR_MODEL_SHAPES):
            self.get_logger().error('configure: the linear model is not complete yet')
            return TransitionCallbackReturn.FAILURE
        lm = self.linear_model()
        try:
            lm.check_plausible(self.config)
            self._check_expected(lm)
        except ValueError as exc:
            return self._refuse_model(f'rejected linear model: {exc}')
        if self._undesignable is not None and same_model(lm, self._undesignable):
            return self._refuse_model('', log=False)   # the same model again: no new attempt
        t0 = time.monotonic()
        try:
            given = self._given_controller
            if self.envelope_file:
                ctrl = self._load_envelope(lm)
            elif given is not None and same_model(given.lm, lm):
                ctrl = given
            else:
                if given is not None:
                    self.get_logger().warning('the linear model on the topics differs from the '
                                              'given controller: designing anew')
                ctrl = self.build_controller(lm)
            self.Ts_ns = round(lm.Ts * 1e9)
            self.gate = SampleGate(topics=self.input_topics, sample_time_ns=self.Ts_ns,
                                   plausibility=Plausibility(self.config))
            self._start(ctrl)
            self.safety = CommandSafety(self.commanded_wheels, self.safe_policy, ctrl.lm.u_ss)
        except Exception as exc:  # noqa: BLE001 - a bad model or design must not crash spin
            self._undesignable = lm
            self._design_error = (f'cannot build the controller from vehicle/linear_model/*: '
                                  f'{exc}')
            return self._refuse_model(f'{self._design_error}; unconfigured, waiting for '
                                      'another model')
        self.ctrl = ctrl
        self.designed_lm = lm
        self._wait_timer.cancel()
        self.get_logger().info(f'configured in {time.monotonic() - t0:.1f} s '
                               f'({self.design_summary(ctrl)})')
        return TransitionCallbackReturn.SUCCESS

    def _check_expected(self, lm: LinearModelData) -> None:
        """ValueError naming what differs when ``lm`` is not the ``expected_model``."""
        if self.expected_model is None:
            return
        diff = model_differences(self.expected_model, lm)
        if diff:
            raise ValueError('it differs from expected_model (the model the run was designed '
                             f'on): {"; ".join(diff)}')

    def _refuse_model(self, why: str, log: bool = True) -> TransitionCallbackReturn:
        """Stay unconfigured: the model is dropped and the node waits for another (until
        ``linear_model_timeout``); ERROR."""
        self._lm.clear()
        if log:
            self.rejected_models += 1
            self._problem = why
            self.get_logger().error(why)
            self.publish_diagnostics(force=True, level=ERROR)
        return TransitionCallbackReturn.FAILURE

    def build_controller(self, lm: LinearModelData):
        """The controller of the linear model ``lm``: the MPC design, stored or made
        (a node without an MPC overrides this; the result needs ``.lm``)."""
        self.get_logger().info('linear model received; loading the stored design '
                               '(or designing it, about 15 s, once per model)')
        return VehicleController(lm, self.config)

    def _load_envelope(self, lm: LinearModelData) -> VehicleController:
        """Load the stored envelope (re-certified: EnvelopeError names what is wrong) and its
        rule; the controller of the point in command before the first sample."""
        from dnc_mpc_ros.nodes.scheduling import initial_point
        from dnc_mpc_ros.vehicle_control.envelope import load_envelope
        from dnc_mpc_ros.vehicle_control.schedule import Schedule
        self.get_logger().info(f'loading the envelope {self.envelope_file}')
        env = load_envelope(self.envelope_file, self.config, lm.Ts)
        self.envelope, self.schedule = env, Schedule.of(env)
        self.initial_point = initial_point(self.schedule, float(lm.x_ss[0]))
        return env.controllers[self.initial_point]

    def design_summary(self, ctrl) -> str:
        """What the configure log line says of the controller."""
        if self.envelope is not None:
            c = self.envelope.counts()
            return (f'envelope {self.envelope.path.name}: {c["certified"]} certified points '
                    f'of {len(self.envelope.points)}, attribution '
                    f'{self.envelope.spec.attribution}')
        return f'design: {ctrl.design.terminal.method}'

    def on_activate(self, state: LifecycleState) -> TransitionCallbackReturn:
        cpu_priority.take_realtime_priority(self.get_logger(), self.realtime_priority)
        self.commanding = True
        self._active_since = time.monotonic()
        self.get_logger().info(f'active: {self.describe()}')
        self.publish_diagnostics(force=True)
        return super().on_activate(state)

    def on_deactivate(self, state: LifecycleState) -> TransitionCallbackReturn:
        self.commanding = False
        if self.realtime_priority > 0:
            cpu_priority.set_normal_scheduling()
        self.stop_sample()
        self.get_logger().info('inactive: not commanding')
        return super().on_deactivate(state)

    def on_cleanup(self, state: LifecycleState) -> TransitionCallbackReturn:
        """Refused: the design, the core and the topics are made once per process; to use
        another linear model or configuration, restart the node."""
        self.get_logger().error('cleanup is not supported: restart the node to configure it '
                                'anew')
        return TransitionCallbackReturn.FAILURE

    def stop_sample(self) -> None:
        """Drop a sample in work without answering it (deactivation; subclasses)."""

    def _fail(self, why: str) -> None:
        """A fatal start-up error: log it, publish it, and end this node's process (shuts its
        context down; ``main`` then exits with :data:`EXIT_NO_MODEL`)."""
        self.get_logger().error(why)
        self.exit_code = EXIT_NO_MODEL
        self._wait_timer.cancel()
        self._problem = why
        self.publish_diagnostics(force=True, level=ERROR)
        # not now: inside a lifecycle transition rclpy still publishes the transition event
        # on this context; shut it down from the executor once the callback has returned
        self._shutdown_timer = self.create_timer(0.001, self._shutdown_now, clock=self._wall)

    def _shutdown_now(self) -> None:
        self._shutdown_timer.cancel()
        self.context.try_shutdown()

    # ------------------------------------------------------------------ subclass hooks
    def _start(self, ctrl: VehicleController) -> None:
        """Build the core and the per-sample topics (raise to refuse the controller)."""
        raise NotImplementedError

    def describe(self) -> str:
        return self.get_name()

    def on_sample(self, sample: Sample, arrived: float) -> None:
        """A complete set came out of the gate (``arrived``: monotonic s of its last
        message)."""
        raise NotImplementedError

    def status_values(self) -> dict:
        """The node-specific values of the diagnostics status."""
        return {}

    # ------------------------------------------------------------------ inputs
    @property
    def input_topics(self) -> tuple[str, ...]:
        """The topics of a sample: the states, and the driver's inputs when scheduled."""
        return ifc.STATE_TOPICS + (DRIVER_TOPICS if self.envelope is not None else ())

    def _subscribe_inputs(self) -> None:
        topics = self.input_topics
        self._input_subs = [self.guard.subscribe(
            INPUT_TYPES[t], t, lambda msg, t=t: self._on_state(t, msg), self.state_qos,
            [self.plant_node]) for t in topics]
        self._input_sub_of = dict(zip(topics, self._input_subs))

    def _on_foreign(self) -> None:
        """An input topic got or lost a foreign writer: say so at once."""
        self.publish_diagnostics(force=True)

    def _observe_clock(self, ns: int) -> None:
        if self.gate is None:
            return
        went_back, samples = self.gate.observe_clock(ns)
        if went_back:
            self.get_logger().warning('simulation time went backwards: a new run; forgetting '
                                      'the plans of the previous one')
            self.new_run()
            if self.safety is not None:
                self.safety.reset()
            for sample in samples:       # the new run's first sets, come before its /clock
                self._dispatch(sample, time.monotonic())

    def new_run(self) -> None:
        """The simulator restarted: forget per-run state (subclasses add theirs)."""

    def _on_state(self, topic: str, msg) -> None:
        now = time.monotonic()
        self._last_state_at = now
        if self.plant_lost:
            self.plant_lost = False
            self._problem = ''
            self.get_logger().info('plant is back: state messages arrive again')
            self.publish_diagnostics(force=True)
        if not self.commanding:
            return
        try:
            stamp, value = INPUT_PARSERS[topic](msg)
            reason = None
        except InputRejected as exc:
            stamp, value, reason = stamp_to_ns(msg.header.stamp), None, str(exc)
        gate = self.gate
        ignored, rejected, conflicts = gate.ignored, gate.rejected_inputs, gate.conflicts
        sample = gate.offer(topic, stamp, value, reason)
        if gate.conflicts > conflicts:
            self.get_logger().error(f'integrity conflict: {gate.last_conflict} from '
                                    f'{self.guard.pinned_text(topic)}; the sample counts as '
                                    'missing',
                                    throttle_duration_sec=WARN_THROTTLE_S)
            self.publish_diagnostics(force=True, level=ERROR)
        elif gate.rejected_inputs > rejected:
            self.get_logger().warning(f'rejected input: {gate.last_reject}',
                                      throttle_duration_sec=WARN_THROTTLE_S)
        elif gate.ignored > ignored:
            self.get_logger().warning(f'ignored: {gate.last_ignored}',
                                      throttle_duration_sec=WARN_THROTTLE_S)
        if sample is not None:
            self._dispatch(sample, now)

    def _dispatch(self, sample: Sample, arrived: float) -> None:
        if self.safety is not None:
            self.safety.observe(sample)
        self.guarded(self.on_sample, sample, arrived)

    def guarded(self, fn, *args) -> None:
        """Run a per-sample callback; an unexpected exception (a bug, a solver raising)
        must not kill the node: it is logged and counted, and the sample in work is answered
        with a safe command (:meth:`answer_safely`)."""
        try:
            fn(*args)
        except Exception as exc:  # noqa: BLE001 - the loop must go on, safely
            self.internal_errors += 1
            self.get_logger().error(f'{type(exc).__name__} in {fn.__name__}: {exc}; answering '
                                    'with a safe command', throttle_duration_sec=WARN_THROTTLE_S)
            self.answer_safely(f'{type(exc).__name__}: {exc}')

    def answer_safely(self, why: str) -> None:
        """Answer the sample in work (if any) with a safe command (subclasses)."""

    def _check_plant(self) -> None:
        if (not self.commanding or self.plant_lost or self._last_state_at is None
                or time.monotonic() - self._last_state_at <= self.plant_timeout):
            return
        self.plant_lost = True
        self.plant_losses += 1
        self._problem = f'plant lost: no state message for {self.plant_timeout:g} s'
        self.get_logger().error(f'{self._problem}; is vehicle_sim running? Waiting for it')
        self.publish_diagnostics(force=True)

    def publish_commands(self, publishers, messages, result: CommandResult,
                         arrived: float) -> None:
        """Each torque of ``result.commands`` on its publisher (its message of ``messages``
        refilled with the sample's stamp), counted for the delivery check, then the sample
        recorded (``arrived``: monotonic s of its input). Past the bounded hold the commands
        are the safe state's (:mod:`dnc_mpc_ros.nodes.command_safety`)."""
        self._safe_state(result)
        for pub, msg, torque in zip(publishers, messages, result.commands, strict=True):
            pub.publish(msg.fill(result.stamp_ns, float(torque)))
            self._count(pub.topic_name)
        self._record(result, arrived)

    def _safe_state(self, result: CommandResult) -> None:
        if self.safety is None:      # not configured: nothing is commanded yet
            return
        why = result.status
        event = self.safety.apply(result)
        if event == ENTERED:
            self.get_logger().error(
                f'sample {result.stamp_ns * 1e-9:.3f} s: held for more than '
                f'{self.safe_policy.max_hold_samples} samples in a row ({why}): safe '
                f'state, commands ramp over {self.safe_policy.ramp_samples} samples to the equal '
                f'split {self.safety.machine.target:.1f} N m per wheel')
            self.publish_diagnostics(force=True, level=ERROR)
        elif event == LEFT:
            self.get_logger().warning(f'sample {result.stamp_ns * 1e-9:.3f} s: a valid plan '
                                      'again: back to control, out of the safe state')

    def _record(self, result: CommandResult, arrived: float) -> None:
        if self.envelope is not None:
            self._report_schedule(result)
        self.last_result = result
        self.commands_sent += 1
        self.latency_stats.add(time.monotonic() - arrived)
        if not result.held:
            self.solve_stats.add(result.solve_time)
            if self.iteration_stats is not None:
                self.iteration_stats.add(result.iterations)
        if result.held:
            self._problem = result.status
        elif not self.plant_lost:
            self._problem = ''
        if self._status.due(self.level()):
            self.publish_diagnostics()

    def _report_schedule(self, result: CommandResult) -> None:
        """Say when a sample's point is a substitute for a refused one (WARN, throttled) and
        when the point changes (INFO)."""
        pts = self.envelope.points
        wanted = result.info.get('wanted_point')
        if wanted is not None:
            self.get_logger().warning(
                f'sample {result.stamp_ns * 1e-9:.3f} s: the nearest grid point '
                f'({pts[wanted].label()}) has no certified design ({pts[wanted].status}: '
                f'{pts[wanted].reason[:120]}); using the nearest certified one '
                f'({pts[result.info["point"]].label()})', throttle_duration_sec=WARN_THROTTLE_S)
        if result.info.get('switched'):
            target = result.info.get('target', result.info['point'])
            about = ('' if target == result.info['point'] else
                     f' about the steady state of {pts[target].label()}')
            self.get_logger().info(f'sample {result.stamp_ns * 1e-9:.3f} s: operating point '
                                   f'{pts[result.info["point"]].label()}{about}',
                                   throttle_duration_sec=WARN_THROTTLE_S)

    def schedule_values(self) -> dict:
        """The scheduling part of the diagnostics status (scheduled nodes)."""
        core = getattr(self, 'core', None)
        if self.envelope is None or core is None:
            return {}
        pick = core.last_pick
        pts = self.envelope.points
        return {'envelope': self.envelope.path.name,
                'operating_point': pts[core.point].label(),
                'target_point': pts[core.target].label(),
                'point_switches': core.switches,
                'substituted_samples': core.substituted_samples,
                'substituted_now': bool(pick is not None and pick.substituted)}

    # ------------------------------------------------------------------ diagnostics
    def level(self) -> bytes:
        if (self.exit_code or self.plant_lost or self.guard.foreign or self.model_mismatch
                or (self.safety is not None and self.safety.active)):
            return ERROR
        if not self.commanding:
            return WARN
        r = self.last_result
        return WARN if (r is not None and (r.held or r.fallback or r.degraded)) else OK

    def _diagnostics_tick(self) -> None:
        self.guard.refresh()   # a foreign publisher that replaced one, the count unchanged
        self.publish_diagnostics()

    def publish_diagnostics(self, force: bool = False, level: bytes | None = None) -> None:
        """The status of this device (rate-limited unless ``force``)."""
        level = self.level() if level is None else level
        if not self._status.claim(level, force):
            return
        self._count(self._status.publisher.topic_name)
        r = self.last_result
        foreign = self.guard.foreign
        if foreign:
            message = 'foreign publisher on ' + '; '.join(
                f'{t} ({", ".join(n)})' for t, n in sorted(foreign.items()))
        elif self.model_mismatch:
            message = ('the published linear model differs from the designed one: restart the '
                       'node to use it')
        elif self._problem:
            message = self._problem
        elif not self.commanding:
            message = 'waiting for the linear model' if self.ctrl is None else 'inactive'
        else:
            message = r.status if r is not None else 'active, no sample yet'
        values = {'state': 'active' if self.commanding else
                  ('inactive' if self.ctrl is not None else 'unconfigured'),
                  'timing': self.timing, 'commands_sent': self.commands_sent,
                  'plant_lost': self.plant_lost, 'plant_losses': self.plant_losses,
                  'rejected_models': self.rejected_models,
                  'model_mismatch': ','.join(sorted(self.model_mismatch)) or 'none',
                  'internal_errors': self.internal_errors, **self.guard.status_values(),
                  **published_values(self.published)}
        if self.gate is not None:
            values.update(self.gate.counters())
        if self.ctrl is not None:
            Ts = self.Ts_ns * 1e-9
            period = (deadline_after_tick(Ts, self.deadline_fraction, self.deadline_reserve)
                      if self.timing == 'realtime' else Ts)
            values.update(self.solve_stats.summary_ms('solve_time'))
            values.update(self.latency_stats.summary_ms('latency'))
            values.update(self.latency_stats.margin_ms(period))
            if self.iteration_stats is not None:
                values.update(self.iteration_stats.summary())
            values.update(self.status_values())
            values.update(self.schedule_values())
            values.update(self.safety.status_values() if self.safety else {})
        if r is not None:
            values['last_sample_stamp'] = r.stamp_ns * 1e-9
        self._status.publish(self.diag_name, self.hardware_id, level, message, values,
                             r.stamp_ns if r is not None else None)

    def destroy_node(self) -> None:
        """Destroy the node and its lifecycle state machine: rclpy's LifecycleNode (Jazzy)
        does not destroy the latter, which holds the node handle, so the node would stay in
        the ROS graph (and its endpoints on the wire) until the process ends. The guarded
        subscriptions (waitables, which rclpy does not destroy with the node) go first."""
        guard = getattr(self, 'guard', None)
        if guard is not None:
            guard.destroy()
        super().destroy_node()
        machine = getattr(self, '_state_machine', None)
        if machine is not None:
            machine.destroy_when_not_in_use()

    def _count(self, topic: str, n: int = 1) -> None:
        """``n`` messages published on ``topic`` (reported in the status: a recorder checks
        that it holds them all)."""
        self.published[topic] = self.published.get(topic, 0) + n

    def on_process_exit(self) -> None:
        """Last status before the process ends (spin_node's hook), while the context lives."""
        if not self.context.ok():
            return   # a fatal start-up error shut it down; _fail published the status
        self.publish_diagnostics(force=True)
        self._status.publisher.wait_for_all_acked(Duration(nanoseconds=500_000_000))

