"""``vehicle_sim``: the simulator node, the plant side of the ROS interface (DESIGN.md section 5).

A thin shell around :class:`vehicle_sim.sim_core.SimulatorCore`: callbacks convert messages
and call the core; the core integrates the CasADi two-track model and keeps the counters.

Per sample k it publishes (SAMPLE_QOS) ``/clock`` (t_k = k Ts), ``vehicle/velocity`` (m/s),
``vehicle/sideslip`` (rad), ``vehicle/yaw_rate`` (rad/s), ``vehicle/wheel_states``
(JointState: names front_left, front_right, rear_left, rear_right; velocity = wheel speeds,
rad/s; effort = the torques applied over sample k-1 -> k, N m; stamp = t_k) and
``/diagnostics`` (one DiagnosticStatus ``vehicle_sim``). It subscribes
``wheel/<name>/torque_cmd`` (std_msgs/Float64, N m). At start-up it publishes the latched
(transient local) linear model ``vehicle/linear_model/{a_d, b_d, x_ss, u_ss, sample_time}``.
The operating point is fixed for a run (the paper's cornering point), so that is the only
time; :meth:`VehicleSimNode.publish_linear_model` is the one place to call again should it
ever change.

Modes (parameter ``mode``):

* ``lockstep`` (default): publish sample k, wait until every wheel has sent its command
  for k (a command received after publishing sample k counts for k), integrate, publish
  k+1. The step runs in the callback of the last command, so nothing waits on a timer. A
  wheel still silent ``command_timeout`` s (wall time) after the sample went out keeps its
  previous torque (counted, warned) and the sample advances anyway.
* ``realtime``: a wall timer at 1/Ts integrates with the latest commands; a wheel that sent
  nothing during a tick keeps its previous torque (counted as a timeout).

Start: sample 0 goes out ``start_delay`` s after the node is ready to start. In lock-step
with ``wait_for_controllers`` that is when every ``wheel/<name>/torque_cmd`` topic has a
publisher (or ``start_timeout`` s after start-up, with a warning naming the missing ones);
otherwise at once. Commands received before sample 0 are ignored.

End: after the scenario's duration (sample N = duration / Ts is published, N integrations)
the node waits (at most :data:`FINAL_ACK_TIMEOUT_S`) until the last sample is acknowledged,
then, with ``exit_on_done``, shuts its context down, which ends
:func:`~dnc_mpc_ros.nodes.ros_main.spin_node` cleanly (exit code 0). A plant failure is
logged and ends the run the same way, with exit code 1. Ctrl-C / SIGTERM: spin_node.

All timers run on the steady (wall) clock, never on ``/clock``: the simulator is the
source of simulation time, so ``use_sim_time`` must not slow its own timers.

Run: ``python -m vehicle_sim.node --ros-args --params-file config/vehicle_sim.yaml``.
"""
from __future__ import annotations

import sys
import time
from collections.abc import Sequence

from builtin_interfaces.msg import Time
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from rcl_interfaces.msg import (
    FloatingPointRange,
    ParameterDescriptor,
    ParameterType,
    SetParametersResult,
)
from rclpy.clock import Clock, ClockType
from rclpy.duration import Duration
from rclpy.node import Node
from rclpy.parameter import Parameter
from rosgraph_msgs.msg import Clock as ClockMsg
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64, Float64MultiArray

from dnc_mpc_ros import interface as ifc
from dnc_mpc_ros.nodes.messages import LATCHED_QOS, SAMPLE_QOS, array_to_msg
from dnc_mpc_ros.nodes.ros_main import EXIT_OK, spin_node

from .parameters import load_vehicle_parameters
from .plant import STIFF_METHODS, PlantError
from .sim_core import (
    CMD_CLAMPED,
    CMD_REJECTED,
    DEFAULT_ABSTOL,
    DEFAULT_RELTOL,
    SampleOutputs,
    SimulatorCore,
    StepEvents,
)
from .steady_state import SteadyStateError

NODE_NAME = 'vehicle_sim'
MODES = ('lockstep', 'realtime')
NS_PER_S = 1_000_000_000

#: exit code of :func:`main` after a plant failure
EXIT_SIM_FAILED = 1
#: period of the start-up check (controllers present, start delay over), s (wall time)
START_POLL_S = 0.02
#: period of the lock-step command-timeout check, s (wall time): the timeout's resolution
TIMEOUT_POLL_S = 0.01
#: longest wait (all topics together) for subscribers to acknowledge the last sample before
#: shutting down, s: a subscriber whose side of discovery is not complete never acknowledges
FINAL_ACK_TIMEOUT_S = 1.0
#: throttle of repeated warnings, s
WARN_THROTTLE_S = 2.0


def _descriptor(description: str, ptype: int, *, read_only: bool = True,
                low: float | None = None, high: float | None = None) -> ParameterDescriptor:
    d = ParameterDescriptor(description=description, type=ptype, read_only=read_only)
    if low is not None and high is not None:
        d.floating_point_range = [FloatingPointRange(from_value=low, to_value=high, step=0.0)]
    return d


_S = ParameterType.PARAMETER_STRING
_D = ParameterType.PARAMETER_DOUBLE
_B = ParameterType.PARAMETER_BOOL

#: name -> (default, descriptor); the defaults are also in config/vehicle_sim.yaml
PARAMETERS: dict[str, tuple[object, ParameterDescriptor]] = {
    'scenario': ('cornering', _descriptor(
        'scenario name (config/scenarios/<name>.yaml) or path to a scenario file', _S)),
    'vehicle_config': ('', _descriptor(
        "vehicle parameter file; '' = config/vehicle.yaml", _S)),
    'mode': ('lockstep', _descriptor(
        'lockstep: wait for all four commands each sample; realtime: wall timer at 1/Ts', _S)),
    'sample_time': (0.1, _descriptor('sample time Ts, s', _D, low=1e-4, high=10.0)),
    'command_timeout': (1.0, _descriptor(
        'lock-step: wall time to wait for a command before holding the previous one, s',
        _D, read_only=False, low=1e-3, high=3600.0)),
    'torque_limit': (400.0, _descriptor(
        'commands are clamped to +-torque_limit, N m', _D, low=1.0, high=1e5)),
    'integrator': ('cvodes', _descriptor(
        f"stiff plant integrator: {' or '.join(STIFF_METHODS)}", _S)),
    'abstol': (DEFAULT_ABSTOL, _descriptor(
        'integrator absolute tolerance (units of x)', _D, low=1e-16, high=1e-2)),
    'reltol': (DEFAULT_RELTOL, _descriptor(
        'integrator relative tolerance', _D, low=1e-16, high=1e-2)),
    'start_delay': (1.0, _descriptor(
        'wall time between ready-to-start and sample 0 (subscribers connect), s',
        _D, low=0.0, high=3600.0)),
    'start_timeout': (10.0, _descriptor(
        'lock-step: longest wait for the controllers before starting anyway, s',
        _D, low=0.0, high=3600.0)),
    'wait_for_controllers': (True, _descriptor(
        'lock-step: hold sample 0 until every wheel/<name>/torque_cmd has a publisher', _B)),
    'wait_for_subscribers': ('', _descriptor(
        'comma-separated node names (e.g. bag_recorder) that must subscribe to every '
        'per-sample topic before sample 0 (within start_timeout)', _S)),
    'exit_on_done': (True, _descriptor(
        'shut down when the scenario is over (else keep spinning, publishing nothing)', _B)),
}


def time_msg(ns: int) -> Time:
    """builtin_interfaces/Time of ``ns`` integer nanoseconds."""
    return Time(sec=ns // NS_PER_S, nanosec=ns % NS_PER_S)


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

    def __init__(self, **kwargs) -> None:
        super().__init__(NODE_NAME, **kwargs)
        for name, (default, descriptor) in PARAMETERS.items():
            self.declare_parameter(name, default, descriptor)
        p = {name: self.get_parameter(name).value for name in PARAMETERS}
        self.mode = _one_of('mode', p['mode'], MODES)
        _one_of('integrator', p['integrator'], STIFF_METHODS)
        self.command_timeout = float(p['command_timeout'])
        self.start_delay = float(p['start_delay'])
        self.start_timeout = float(p['start_timeout'])
        self.wait_for_controllers = bool(p['wait_for_controllers']) and self.mode == 'lockstep'
        self.exit_on_done = bool(p['exit_on_done'])
        self.wait_for_subscribers = [n.strip() for n in str(p['wait_for_subscribers']).split(',')
                                     if n.strip()]
        self.core = _build_core(p)
        self.state = 'waiting'
        self.failed = False
        self.add_on_set_parameters_callback(self._on_set_parameters)

        pub = self.create_publisher
        self._pub_clock = pub(ClockMsg, ifc.TOPIC_CLOCK, SAMPLE_QOS)
        self._pub_v = pub(Float64, ifc.TOPIC_VELOCITY, SAMPLE_QOS)
        self._pub_beta = pub(Float64, ifc.TOPIC_SIDESLIP, SAMPLE_QOS)
        self._pub_r = pub(Float64, ifc.TOPIC_YAW_RATE, SAMPLE_QOS)
        self._pub_wheels = pub(JointState, ifc.TOPIC_WHEEL_STATES, SAMPLE_QOS)
        self._pub_diag = pub(DiagnosticArray, ifc.TOPIC_DIAGNOSTICS, SAMPLE_QOS)
        self._sample_pubs = (self._pub_clock, self._pub_v, self._pub_beta, self._pub_r,
                             self._pub_wheels, self._pub_diag)
        self._lm_pubs = {topic: pub(Float64MultiArray, topic, LATCHED_QOS)
                         for topic in (ifc.TOPIC_LM_A, ifc.TOPIC_LM_B, ifc.TOPIC_LM_X_SS,
                                       ifc.TOPIC_LM_U_SS, ifc.TOPIC_LM_TS)}
        self._cmd_subs = {
            wheel: self.create_subscription(
                Float64, ifc.torque_cmd_topic(wheel),
                lambda msg, wheel=wheel: self._on_command(wheel, msg), SAMPLE_QOS)
            for wheel in ifc.WHEELS}

        self._wall = Clock(clock_type=ClockType.STEADY_TIME)
        self._created_at = time.monotonic()
        self._ready_at: float | None = None      # monotonic s: controllers seen (or not needed)
        self._published_at = 0.0                 # monotonic s: when the current sample went out
        self._integration_s = 0.0                # wall time of the last plant step, s
        self._start_timer = self.create_timer(START_POLL_S, self._on_start_poll,
                                              clock=self._wall)
        self._run_timer = None
        self.publish_linear_model()
        self.get_logger().info(
            f"scenario '{self.core.scenario.name}' ({self.core.scenario.duration:g} s, "
            f'{self.core.n_samples} samples of {self.core.Ts:g} s), mode {self.mode}; '
            + ('waiting for the wheel controllers' if self.wait_for_controllers
               else f'first sample in {self.start_delay:g} s'))

    # ------------------------------------------------------------------ publishing
    def publish_linear_model(self) -> None:
        """Publish the core's linear model on the latched ``vehicle/linear_model/*`` topics."""
        lm = self.core.linear_model()
        self._lm_pubs[ifc.TOPIC_LM_A].publish(array_to_msg(lm.A_d, ('state', 'state')))
        self._lm_pubs[ifc.TOPIC_LM_B].publish(array_to_msg(lm.B_d, ('state', 'input')))
        self._lm_pubs[ifc.TOPIC_LM_X_SS].publish(array_to_msg(lm.x_ss, ('state',)))
        self._lm_pubs[ifc.TOPIC_LM_U_SS].publish(array_to_msg(lm.u_ss, ('input',)))
        self._lm_pubs[ifc.TOPIC_LM_TS].publish(array_to_msg([lm.Ts], ('seconds',)))

    def _publish_sample(self, out: SampleOutputs, events: StepEvents) -> None:
        stamp = time_msg(out.sim_time_ns)
        self._pub_clock.publish(ClockMsg(clock=stamp))
        self._pub_v.publish(Float64(data=out.V))
        self._pub_beta.publish(Float64(data=out.beta))
        self._pub_r.publish(Float64(data=out.yaw_rate))
        js = JointState(name=list(ifc.WHEELS), velocity=out.wheel_speeds.tolist(),
                        effort=out.applied_torques.tolist())
        js.header.stamp = stamp
        self._pub_wheels.publish(js)
        self._pub_diag.publish(self._diagnostics(out, events, stamp))
        self._published_at = time.monotonic()

    def _diagnostics(self, out: SampleOutputs, events: StepEvents, stamp: Time
                     ) -> DiagnosticArray:
        problems = [f'{what}: {", ".join(wheels)}' for what, wheels in
                    (('timed out', events.timed_out), ('rejected non-finite', events.rejected))
                    if wheels]
        clamped = f'clamped: {", ".join(events.clamped)}' if events.clamped else ''
        status = DiagnosticStatus(
            level=DiagnosticStatus.WARN if problems else DiagnosticStatus.OK,
            name=NODE_NAME, hardware_id=NODE_NAME,
            message='; '.join(problems + ([clamped] if clamped else [])) or 'ok')
        values = {'sample': str(out.k), 'sim_time': f'{out.sim_time:.6f}', 'mode': self.mode,
                  'done': str(self.core.done).lower(),
                  'integration_time_ms': f'{1e3 * self._integration_s:.3f}'}
        for kind, per_wheel in self.core.counters().items():
            for wheel, n in per_wheel.items():
                values[f'{kind}.{wheel}'] = str(n)
        status.values = [KeyValue(key=k, value=v) for k, v in values.items()]
        msg = DiagnosticArray(status=[status])
        msg.header.stamp = stamp
        return msg

    def _failure_diagnostics(self, reason: str) -> DiagnosticArray:
        status = DiagnosticStatus(level=DiagnosticStatus.ERROR, name=NODE_NAME,
                                  hardware_id=NODE_NAME, message=f'plant failed: {reason}',
                                  values=[KeyValue(key='sample', value=str(self.core.k)),
                                          KeyValue(key='mode', value=self.mode)])
        msg = DiagnosticArray(status=[status])
        msg.header.stamp = time_msg(self.core.outputs().sim_time_ns)
        return msg

    # ------------------------------------------------------------------ callbacks
    def _on_command(self, wheel: str, msg: Float64) -> None:
        if self.state != 'running':
            return
        result = self.core.accept_command(wheel, msg.data, self.core.k)
        if result == CMD_REJECTED:
            self.get_logger().warn(f'{wheel}: non-finite torque command {msg.data!r} rejected; '
                                   'holding the previous one',
                                   throttle_duration_sec=WARN_THROTTLE_S)
        elif result == CMD_CLAMPED:
            self.get_logger().warn(f'{wheel}: torque command {msg.data:g} N m clamped to '
                                   f'+-{self.core.torque_limit:g} N m',
                                   throttle_duration_sec=WARN_THROTTLE_S)
        if self.mode == 'lockstep' and self.core.all_commands_in():
            self._step()

    def _missing_subscribers(self) -> list[str]:
        """Nodes of ``wait_for_subscribers`` not yet subscribed to every per-sample topic."""
        if not self.wait_for_subscribers:
            return []
        missing = set()
        for topic in (ifc.TOPIC_VELOCITY, ifc.TOPIC_SIDESLIP, ifc.TOPIC_YAW_RATE,
                      ifc.TOPIC_WHEEL_STATES, ifc.TOPIC_CLOCK):
            names = {i.node_name for i in self.get_subscriptions_info_by_topic(topic)}
            missing.update(n for n in self.wait_for_subscribers if n not in names)
        return sorted(missing)

    def _on_start_poll(self) -> None:
        now = time.monotonic()
        if self._ready_at is None:
            missing = [w for w, s in self._cmd_subs.items() if s.get_publisher_count() == 0] \
                if self.wait_for_controllers else []
            missing += self._missing_subscribers()
            if not missing:
                self._ready_at = now
            elif now - self._created_at >= self.start_timeout:
                self.get_logger().warn(f'still missing {", ".join(missing)} (torque command '
                                       'publishers or subscribers) after '
                                       f'{self.start_timeout:g} s; starting anyway')
                self._ready_at = now
        if self._ready_at is None or now - self._ready_at < self.start_delay:
            return
        self._start_timer.cancel()
        self.state = 'running'
        if self.mode == 'lockstep':
            self._run_timer = self.create_timer(TIMEOUT_POLL_S, self._on_timeout_poll,
                                                clock=self._wall)
        else:
            self._run_timer = self.create_timer(self.core.Ts, self._step, clock=self._wall)
        self._publish_sample(self.core.outputs(), StepEvents())

    def _on_timeout_poll(self) -> None:
        if self.state != 'running' or time.monotonic() - self._published_at < self.command_timeout:
            return
        self.get_logger().warn(
            f'sample {self.core.k}: no command from {", ".join(self.core.missing_commands())} '
            f'within {self.command_timeout:g} s; holding the previous torque',
            throttle_duration_sec=WARN_THROTTLE_S)
        self._step()

    def _on_set_parameters(self, params: Sequence[Parameter]) -> SetParametersResult:
        for param in params:
            if param.name == 'command_timeout':
                self.command_timeout = float(param.value)
        return SetParametersResult(successful=True)

    # ------------------------------------------------------------------ the run
    def _step(self) -> None:
        """Integrate one sample and publish the next, or end the run."""
        if self.state != 'running':
            return
        t0 = time.perf_counter()
        try:
            out = self.core.advance()
        except PlantError as exc:
            self.get_logger().error(f'sample {self.core.k}: plant failed, ending the run: {exc}')
            self.failed = True
            self._pub_diag.publish(self._failure_diagnostics(str(exc)))
            self._finish()
            return
        self._integration_s = time.perf_counter() - t0
        events = self.core.last_events
        if self.mode == 'realtime' and events.timed_out:
            self.get_logger().warn(f'sample {out.k - 1}: no command from '
                                   f'{", ".join(events.timed_out)} during the tick; holding the '
                                   'previous torque', throttle_duration_sec=WARN_THROTTLE_S)
        self._publish_sample(out, events)
        if self.core.done:
            self._finish()

    def _finish(self) -> None:
        self.state = 'done'
        if self._run_timer is not None:
            self._run_timer.cancel()
        c = self.core.counters()
        self.get_logger().info(
            f'run {"failed" if self.failed else "done"} at sample {self.core.k} '
            f'(t = {self.core.sim_time:g} s); timeouts {c["timeouts"]}, '
            f'rejected {c["rejected"]}, clamped {c["clamped"]}')
        if self.exit_on_done:
            deadline = time.monotonic() + FINAL_ACK_TIMEOUT_S   # one budget for all topics
            for p in self._sample_pubs:
                left = deadline - time.monotonic()
                if left <= 0.0 or not p.wait_for_all_acked(Duration(nanoseconds=int(left * 1e9))):
                    break
            self.context.try_shutdown()


def _one_of(name: str, value: str, choices: Sequence[str]) -> str:
    if value not in choices:
        raise ValueError(f"parameter '{name}' must be one of {', '.join(choices)}; "
                         f'got {value!r}')
    return value


def _build_core(p: dict) -> SimulatorCore:
    """The core from the node's parameters; configuration errors as ValueError naming one."""
    try:
        params = load_vehicle_parameters(p['vehicle_config'] or None)
    except FileNotFoundError as exc:
        raise ValueError(f"parameter 'vehicle_config': {exc}") from exc
    try:
        return SimulatorCore(params, p['scenario'], Ts=float(p['sample_time']),
                             torque_limit=float(p['torque_limit']), method=p['integrator'],
                             abstol=float(p['abstol']), reltol=float(p['reltol']))
    except FileNotFoundError as exc:
        raise ValueError(f"parameter 'scenario': {exc}") from exc
    except SteadyStateError as exc:
        raise ValueError(f"parameters 'torque_limit'/'vehicle_config': {exc}") from exc


def main(args: list[str] | None = None) -> int:
    """Run the simulator until the scenario ends or SIGINT/SIGTERM; return the exit code."""
    built: list[VehicleSimNode] = []

    def build() -> VehicleSimNode:
        built.append(VehicleSimNode())
        return built[-1]

    build.__name__ = NODE_NAME  # for spin_node's one-line configuration errors
    code = spin_node(build, args)
    if code == EXIT_OK and built and built[-1].failed:
        return EXIT_SIM_FAILED
    return code


if __name__ == '__main__':
    sys.exit(main())
