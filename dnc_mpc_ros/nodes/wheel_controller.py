"""``wheel_controller``: one wheel's node of the distributed vehicle MPC (DESIGN.md section 5).

Start-up: waits for the latched ``vehicle/linear_model/{a_d,b_d,x_ss,u_ss,sample_time}``
(published by vehicle_sim), designs the controller once, then creates its per-sample topics
(so a lock-step simulator waiting for ``torque_cmd`` publishers starts only when it is ready).

Per sample (:class:`~dnc_mpc_ros.nodes.controller_core.SampleGate`: one fresh message on each
of ``vehicle/velocity``, ``vehicle/sideslip``, ``vehicle/yaw_rate``, ``vehicle/wheel_states``)
it publishes exactly one ``wheel/<name>/torque_cmd`` (std_msgs/Float64, N m). Modes:

- ``dnc``: the no-iteration D&C plan ``(local)``, from this node's ``xbar_j`` alone;
- ``dnc_iter`` / ``coop``: ``iterations`` lock-step cooperative rounds, initialized by the D&C
  plan / the shifted previous plan. The node publishes its plan after every round on
  ``wheel/<name>/plan`` (layout: :mod:`~dnc_mpc_ros.nodes.controller_core`, labels
  ``sample:<t_ns>``, ``round:<r>``) and runs round ``r + 1`` once all three peers' plans of
  round ``r`` arrived. A peer silent for ``peer_timeout`` s (wall time) degrades the sample
  to the no-iteration D&C plan (counted, warning throttled).

A rejected input (non-finite, malformed JointState) makes the node repeat its last safe
command for that sample. ``/diagnostics`` carries status ``wheel_controller/<wheel>``.

Parameters: ``wheel`` (required), ``mode`` (dnc), ``iterations`` (5), ``peer_timeout`` (0.5 s),
``linear_model_timeout`` (30 s), and every field of ``config/controller.yaml``.

Run: ``python -m dnc_mpc_ros.nodes.wheel_controller --ros-args -p wheel:=front_left
--params-file config/controller.yaml``.
"""
from __future__ import annotations

import time
from collections import deque
from collections.abc import Callable

import numpy as np
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from rclpy.clock import Clock, ClockType
from rclpy.node import Node
from rclpy.time import Time
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64, Float64MultiArray

from dnc_mpc_ros import interface as ifc
from dnc_mpc_ros.nodes.controller_core import (
    MODES,
    CommandResult,
    PlanBuffer,
    SampleGate,
    WheelControllerCore,
    WheelStates,
    parse_plan_labels,
    plan_labels,
)
from dnc_mpc_ros.nodes.messages import LATCHED_QOS, SAMPLE_QOS, array_to_msg, msg_to_array
from dnc_mpc_ros.nodes.ros_main import spin_node
from dnc_mpc_ros.vehicle.controller import ControllerConfig, LinearModelData, VehicleController

NODE_PREFIX = 'wheel_controller'
#: Shapes of the latched linear-model topics (7 states, 4 inputs, Ts as a 1-vector).
LINEAR_MODEL_SHAPES: dict[str, tuple[int, ...]] = {
    ifc.TOPIC_LM_A: (7, 7), ifc.TOPIC_LM_B: (7, 4), ifc.TOPIC_LM_X_SS: (7,),
    ifc.TOPIC_LM_U_SS: (4,), ifc.TOPIC_LM_TS: (1,)}
WAIT_LOG_PERIOD_S = 5.0      # wall s between "waiting for the linear model" lines
WARN_THROTTLE_S = 2.0        # wall s between repeated warnings of one kind
EXIT_NO_MODEL = 3            # exit code when the linear model never came or was unusable
SOLVE_TIME_HISTORY = 10000   # samples of solve time kept for statistics


def _steady_clock() -> Clock:
    """Wall time for timeouts: in lock-step the sim clock stands still while we wait."""
    return Clock(clock_type=ClockType.STEADY_TIME)


def stamp_to_ns(stamp) -> int:
    """builtin_interfaces/Time -> integer ns."""
    return int(stamp.sec) * 1_000_000_000 + int(stamp.nanosec)


def wheel_states_from_msg(msg: JointState) -> WheelStates:
    return WheelStates(names=tuple(msg.name), velocity=tuple(msg.velocity),
                       effort=tuple(msg.effort), stamp_ns=stamp_to_ns(msg.header.stamp))


class ControllerNodeBase(Node):
    """What the wheel and centralized nodes share: the controller parameters, the latched
    linear model, the sample gate and the diagnostics.

    Args:
        node_name: the ROS node name.
        controller: an already designed controller (tests: the design takes ~10 s). It is used
            once the linear model arrives, if that model equals ``controller.lm``; otherwise
            the node designs anew (with a warning). The attribution (``xbar_j`` estimator) is
            always this node's ``attribution`` parameter: it does not change the design.
        **kwargs: passed to ``Node`` (``context``, ``parameter_overrides``, ...).
    """

    diag_name: str = 'controller'

    def __init__(self, node_name: str, controller: VehicleController | None = None,
                 **kwargs) -> None:
        super().__init__(node_name, **kwargs)
        try:
            self._declare_config_parameters()
            self.linear_model_timeout = float(
                self.declare_parameter('linear_model_timeout', 30.0).value)
            # wall time one sample's four messages may spread over; an older partial set is
            # dropped (a message was lost), so it never pairs with the next sample's
            sample_spread = float(self.declare_parameter('sample_spread', 0.05).value)
            if not sample_spread > 0:
                raise ValueError(f"parameter 'sample_spread' must be > 0 s; got {sample_spread}")
        except BaseException:
            self.destroy_node()   # a refused node must not linger in the graph
            raise
        self.ctrl: VehicleController | None = None
        self.exit_code = 0
        self.gate = SampleGate(max_spread_s=sample_spread)
        self.solve_times: deque[float] = deque(maxlen=SOLVE_TIME_HISTORY)
        self.commands_sent = 0
        self.last_result: CommandResult | None = None
        self._given_controller = controller
        self._lm: dict[str, np.ndarray] = {}
        self._pub_diag = self.create_publisher(DiagnosticArray, ifc.TOPIC_DIAGNOSTICS, 10)
        self._lm_subs = [self.create_subscription(
            Float64MultiArray, topic, lambda msg, t=topic: self._on_linear_model(t, msg),
            LATCHED_QOS) for topic in LINEAR_MODEL_SHAPES]
        self._t_start = time.monotonic()
        self._last_wait_log = -WAIT_LOG_PERIOD_S
        self._wait_timer = self.create_timer(0.5, self._check_linear_model,
                                             clock=_steady_clock())
        self._log_waiting()

    # ------------------------------------------------------------------ parameters
    def _declare_config_parameters(self) -> None:
        for name, f in ControllerConfig.__dataclass_fields__.items():
            default = list(f.default) if isinstance(f.default, tuple) else f.default
            self.declare_parameter(name, default)

    def controller_config(self) -> ControllerConfig:
        """The ControllerConfig from this node's parameters (``--params-file`` works)."""
        params = {name: self.get_parameter(name).value
                  for name in ControllerConfig.__dataclass_fields__}
        return ControllerConfig.from_mapping(params, label=f'{self.get_name()} parameters')

    # ------------------------------------------------------------------ linear model
    @property
    def ready(self) -> bool:
        """The controller is designed and the per-sample topics exist."""
        return self.ctrl is not None

    def _log_waiting(self) -> None:
        missing = [t for t in LINEAR_MODEL_SHAPES if t not in self._lm]
        self.get_logger().info(
            f'waiting for vehicle/linear_model/* from vehicle_sim (missing: '
            f'{", ".join(t.rsplit("/", 1)[-1] for t in missing)})')
        self._last_wait_log = time.monotonic()

    def _check_linear_model(self) -> None:
        if self.ready:
            self._wait_timer.cancel()
            return
        now = time.monotonic()
        if now - self._t_start > self.linear_model_timeout:
            missing = [t for t in LINEAR_MODEL_SHAPES if t not in self._lm]
            self._fail(f'no linear model after {self.linear_model_timeout:g} s: missing '
                       f'{", ".join(missing)}; is vehicle_sim running (same ROS_DOMAIN_ID)?')
        elif now - self._last_wait_log >= WAIT_LOG_PERIOD_S:
            self._log_waiting()
            self.publish_diagnostics(DiagnosticStatus.WARN, 'waiting for the linear model',
                                     {'missing': ' '.join(t for t in LINEAR_MODEL_SHAPES
                                                          if t not in self._lm)})

    def _on_linear_model(self, topic: str, msg: Float64MultiArray) -> None:
        if self.ready:
            return  # designed once; a republished model is ignored
        try:
            self._lm[topic] = msg_to_array(msg, topic, LINEAR_MODEL_SHAPES[topic])
        except ValueError as exc:
            self.get_logger().error(f'rejected linear model: {exc}')
            return
        if len(self._lm) == len(LINEAR_MODEL_SHAPES):
            self._build_controller()

    def _build_controller(self) -> None:
        lm = LinearModelData(A_d=self._lm[ifc.TOPIC_LM_A], B_d=self._lm[ifc.TOPIC_LM_B],
                             x_ss=self._lm[ifc.TOPIC_LM_X_SS], u_ss=self._lm[ifc.TOPIC_LM_U_SS],
                             Ts=float(self._lm[ifc.TOPIC_LM_TS][0]))
        try:
            lm.validate()
            given = self._given_controller
            if given is not None and _same_model(given.lm, lm):
                ctrl = given
            else:
                if given is not None:
                    self.get_logger().warning('the linear model on the topics differs from the '
                                              'given controller: designing anew')
                self.get_logger().info('linear model received; designing the controller '
                                       '(about 10 s)')
                ctrl = VehicleController(lm, self.controller_config())
            self._start(ctrl)
        except Exception as exc:  # noqa: BLE001 - a bad model or design must not crash spin
            self._fail(f'cannot build the controller from vehicle/linear_model/*: {exc}')
            return
        self.ctrl = ctrl
        self._wait_timer.cancel()
        self.get_logger().info(f'ready: {self.describe()}')

    def _fail(self, why: str) -> None:
        """A fatal start-up error: log it, publish it, and end this node's process (shuts its
        context down; ``main`` then exits with :data:`EXIT_NO_MODEL`)."""
        self.get_logger().error(why)
        self.exit_code = EXIT_NO_MODEL
        self._wait_timer.cancel()
        self.publish_diagnostics(DiagnosticStatus.ERROR, why, {})
        self.context.try_shutdown()

    # ------------------------------------------------------------------ subclass hooks
    def _start(self, ctrl: VehicleController) -> None:
        """Build the core and the per-sample topics (raise to refuse the controller)."""
        raise NotImplementedError

    def describe(self) -> str:
        return self.get_name()

    def on_sample(self) -> None:
        """A complete set is in the gate."""
        raise NotImplementedError

    # ------------------------------------------------------------------ inputs
    def _subscribe_inputs(self) -> None:
        scalar = ((ifc.TOPIC_VELOCITY,), (ifc.TOPIC_SIDESLIP,), (ifc.TOPIC_YAW_RATE,))
        self._input_subs = [self.create_subscription(
            Float64, t, lambda msg, t=t: self._offer(t, msg.data), SAMPLE_QOS)
            for (t,) in scalar]
        self._input_subs.append(self.create_subscription(
            JointState, ifc.TOPIC_WHEEL_STATES,
            lambda msg: self._offer(ifc.TOPIC_WHEEL_STATES, wheel_states_from_msg(msg)),
            SAMPLE_QOS))

    def _offer(self, topic: str, value) -> None:
        dropped, rejected = self.gate.dropped_partial, self.gate.rejected_inputs
        complete = self.gate.offer(topic, value)
        if self.gate.rejected_inputs > rejected:
            self.get_logger().warning(f'rejected input: {self.gate.last_reject}',
                                      throttle_duration_sec=WARN_THROTTLE_S)
        if self.gate.dropped_partial > dropped:
            self.get_logger().warning(
                f'dropped a partial sample: second message on {topic} before the set was '
                f'complete', throttle_duration_sec=WARN_THROTTLE_S)
        if complete:
            self.on_sample()

    def _record(self, result: CommandResult) -> None:
        self.last_result = result
        self.commands_sent += 1
        if not result.held:
            self.solve_times.append(result.solve_time)

    # ------------------------------------------------------------------ diagnostics
    def publish_diagnostics(self, level: bytes, message: str, values: dict,
                            stamp_ns: int | None = None) -> None:
        status = DiagnosticStatus(level=level, name=self.diag_name, message=message[:500],
                                  hardware_id=self.get_name())
        status.values = [KeyValue(key=str(k), value=str(v)) for k, v in values.items()]
        msg = DiagnosticArray(status=[status])
        if stamp_ns is not None:
            msg.header.stamp = Time(nanoseconds=stamp_ns).to_msg()
        self._pub_diag.publish(msg)

    def result_level(self, result: CommandResult) -> bytes:
        if result.held or result.fallback:
            return DiagnosticStatus.WARN
        return DiagnosticStatus.WARN if result.degraded else DiagnosticStatus.OK

    def common_values(self, result: CommandResult) -> dict:
        return {'status': result.status, 'solve_time': f'{result.solve_time:.6g}',
                'sample': result.index, 'sample_stamp_ns': result.stamp_ns,
                'held': result.held, 'rejected_inputs': self.gate.rejected_inputs,
                'dropped_partial': self.gate.dropped_partial}


def _same_model(a: LinearModelData, b: LinearModelData) -> bool:
    return (np.array_equal(a.A_d, b.A_d) and np.array_equal(a.B_d, b.B_d)
            and np.array_equal(a.x_ss, b.x_ss) and np.array_equal(a.u_ss, b.u_ss)
            and float(a.Ts) == float(b.Ts))


def _probe_wheel(context) -> str | None:
    """The ``wheel`` parameter as given on the command line (``-p wheel:=...`` or a params
    file section for ``wheel_controller`` or ``/**``), read before the node is named."""
    probe = Node(NODE_PREFIX, context=context, start_parameter_services=False,
                 enable_rosout=False)
    try:
        return probe.declare_parameter('wheel', '').value or None
    finally:
        probe.destroy_node()


class WheelControllerNode(ControllerNodeBase):
    """One wheel's controller.

    Args:
        wheel: default of the ``wheel`` parameter (the parameter, if given, wins).
        node_name: default ``wheel_controller_<wheel>``.
        controller: an already designed controller (see :class:`ControllerNodeBase`).
        **kwargs: passed to ``Node`` (``context``, ``parameter_overrides``, ...).
    """

    def __init__(self, wheel: str | None = None, node_name: str | None = None,
                 controller: VehicleController | None = None, **kwargs) -> None:
        if node_name is None:
            overrides = {p.name: p.value for p in kwargs.get('parameter_overrides') or []}
            hint = overrides.get('wheel') or wheel or _probe_wheel(kwargs.get('context'))
            if not hint:
                raise ValueError(f"parameter 'wheel' is required: one of {', '.join(ifc.WHEELS)}")
            node_name = f'{NODE_PREFIX}_{ifc.check_wheel(hint)}'
        super().__init__(node_name, controller=controller, **kwargs)
        try:
            self._declare_wheel_parameters(wheel)
        except BaseException:
            self.destroy_node()   # a refused node must not linger in the graph
            raise
        self.core: WheelControllerCore | None = None
        self.superseded_samples = 0
        self.rejected_plans = 0
        self._round_started = 0.0

    def _declare_wheel_parameters(self, wheel: str | None) -> None:
        self.wheel = ifc.check_wheel(self.declare_parameter('wheel', wheel or '').value)
        self.diag_name = f'{NODE_PREFIX}/{self.wheel}'
        self.mode = self.declare_parameter('mode', 'dnc').value
        if self.mode not in MODES:
            raise ValueError(f"parameter 'mode' must be one of {', '.join(MODES)}; "
                             f'got {self.mode!r}')
        self.iterations = int(self.declare_parameter('iterations', 5).value)
        if self.iterations < 0:
            raise ValueError(f"parameter 'iterations' must be >= 0; got {self.iterations}")
        self.peer_timeout = float(self.declare_parameter('peer_timeout', 0.5).value)
        if not self.peer_timeout > 0:
            raise ValueError(f"parameter 'peer_timeout' must be > 0 s; got {self.peer_timeout}")
        self.controller_config()  # refuse bad controller parameters now, not at the model

    @property
    def iterative(self) -> bool:
        return self.mode in ('dnc_iter', 'coop')

    def describe(self) -> str:
        it = f', {self.iterations} iterations, peer_timeout {self.peer_timeout:g} s' \
            if self.iterative else ''
        return f'{self.get_name()}: wheel {self.wheel}, mode {self.mode}{it}'

    def _start(self, ctrl: VehicleController) -> None:
        self.core = WheelControllerCore(ctrl, self.wheel, self.mode, self.iterations,
                                        attribution=self.controller_config().attribution)
        self.peers = [ifc.WHEELS[l] for l in self.core.peers]
        self._plan_shapes = {l: (ctrl.design.N, ctrl.design.predictions[l].m)
                             for l in self.core.peers}
        self._pub_cmd = self.create_publisher(Float64, ifc.torque_cmd_topic(self.wheel),
                                              SAMPLE_QOS)
        if self.iterative:
            self.buffer = PlanBuffer(self.core.peers)
            self._prev_stamp: int | None = None
            self._pub_plan = self.create_publisher(Float64MultiArray,
                                                   ifc.plan_topic(self.wheel), SAMPLE_QOS)
            self._plan_subs = [self.create_subscription(
                Float64MultiArray, ifc.plan_topic(ifc.WHEELS[l]),
                lambda msg, l=l: self._on_peer_plan(l, msg), SAMPLE_QOS)
                for l in self.core.peers]
            self._peer_timer = self.create_timer(min(0.05, self.peer_timeout / 5),
                                                 self._check_peers, clock=_steady_clock())
        self._subscribe_inputs()

    # ------------------------------------------------------------------ per sample
    def on_sample(self) -> None:
        core = self.core
        sample = self.gate.take()
        if core.active:   # the previous sample never finished its rounds: superseded
            self.superseded_samples += 1
            core.abandon('superseded by a newer sample')
            self.get_logger().warning('a new sample arrived before the cooperative rounds '
                                      'finished: previous sample degraded, not published',
                                      throttle_duration_sec=WARN_THROTTLE_S)
        if not sample.ok:
            self._publish(core.hold(sample))
            return
        if not self.iterative:
            self._publish(core.step(sample))
            return
        U = core.begin_sample(sample)
        self.buffer.begin(sample.stamp_ns, self._prev_stamp)
        self._prev_stamp = sample.stamp_ns
        self._publish_plan(U)
        self._advance()

    def _advance(self) -> None:
        """Run every round whose peers' plans are all in; finish after the last."""
        core = self.core
        while core.active and core.rounds_left > 0:
            peers = self.buffer.complete(core.stamp_ns, core.rounds_done)
            if peers is None:
                return   # wait for the peers (or peer_timeout)
            U = core.round([peers.get(l) for l in range(core.M)])
            if core.rounds_left > 0:   # the last iterate is applied, nobody waits for it
                self._publish_plan(U)
        if core.active:
            self._publish(core.finish())

    def _publish_plan(self, U: np.ndarray) -> None:
        self._pub_plan.publish(array_to_msg(U, plan_labels(self.core.stamp_ns,
                                                           self.core.rounds_done)))
        self._round_started = time.monotonic()

    def _on_peer_plan(self, l: int, msg: Float64MultiArray) -> None:
        topic = ifc.plan_topic(ifc.WHEELS[l])
        try:
            stamp_ns, r = parse_plan_labels([d.label for d in msg.layout.dim], topic)
            U = msg_to_array(msg, topic, self._plan_shapes[l])
        except ValueError as exc:
            self.rejected_plans += 1
            self.get_logger().warning(f'rejected plan: {exc}',
                                      throttle_duration_sec=WARN_THROTTLE_S)
            return
        self.buffer.add(l, stamp_ns, r, U)
        if self.core.active and stamp_ns == self.core.stamp_ns:
            self._advance()

    def _check_peers(self) -> None:
        core = self.core
        if not core.active or time.monotonic() - self._round_started <= self.peer_timeout:
            return
        missing = [ifc.WHEELS[l] for l in self.buffer.missing(core.stamp_ns, core.rounds_done)]
        why = (f'no plan from {", ".join(missing)} for round {core.rounds_done} within '
               f'{self.peer_timeout:g} s')
        self.get_logger().warning(f'sample {core.stamp_ns * 1e-9:.3f} s: {why}: degraded to the '
                                  f'no-iteration D&C plan', throttle_duration_sec=WARN_THROTTLE_S)
        core.degrade(why)
        self._publish(core.finish())

    def _publish(self, result: CommandResult) -> None:
        self._pub_cmd.publish(Float64(data=float(result.commands[0])))
        self._record(result)
        core = self.core
        values = {'mode': self.mode, **self.common_values(result),
                  'command': f'{result.commands[0]:.9g}', 'iterations': result.iterations,
                  'fallbacks': core.fallbacks, 'degraded_samples': core.degraded_samples,
                  'held_samples': core.held_samples}
        if self.iterative:
            values['superseded_samples'] = self.superseded_samples
            values['rejected_plans'] = self.rejected_plans
        self.publish_diagnostics(self.result_level(result), result.status, values,
                                 result.stamp_ns)


def _main_with(factory: Callable[[], ControllerNodeBase], name: str,
               args: list[str] | None) -> int:
    """spin_node, then the node's own exit code (a start-up failure ends with non-zero)."""
    built: list[ControllerNodeBase] = []

    def build() -> ControllerNodeBase:
        built.append(factory())
        return built[-1]
    build.__name__ = name
    rc = spin_node(build, args)
    return rc or (built[0].exit_code if built else 0)


def main(args: list[str] | None = None) -> int:
    return _main_with(WheelControllerNode, NODE_PREFIX, args)


if __name__ == '__main__':
    raise SystemExit(main())
