"""``wheel_controller``: one wheel's node of the distributed vehicle MPC, a managed
(lifecycle) node.

Start-up is explicit: the node waits, *unconfigured*, for the latched
``vehicle/linear_model/{a_d,b_d,x_ss,u_ss,sample_time}`` from ``vehicle_sim``; *configure*
checks the model's plausibility and loads the design (stored once per linear model by
``dnc-mpc design`` or by the first node, re-certified here; designed and stored when there is
none), *activate* starts commanding. With ``autostart`` (default) the node takes both
transitions itself as soon as the model is in; without it a lifecycle manager (or ``ros2
lifecycle set``) does. The simulator starts only when every expected controller is *active*.

Per sample (:class:`~dnc_mpc_ros.nodes.sample_logic.SampleGate`: the four state topics
paired by stamp) it publishes exactly one ``wheel/<name>/torque_cmd``
(geometry_msgs/WrenchStamped, stamped with the sample's stamp). Modes:

- ``dnc``: the no-iteration D&C plan eq. (25) ``local``, from this node's ``xbar_j`` alone;
- ``dnc_iter`` / ``coop``: up to ``iterations`` cooperative rounds, initialized by the D&C
  plan / the shifted previous plan. The node publishes its plan after every round on
  ``wheel/<name>/plan`` (trajectory_msgs/JointTrajectory, ``header.frame_id`` =
  ``iterate:<r>``) and runs round ``r + 1`` once all three peers' plans of round ``r`` are in.

Timing (``timing``): in ``lockstep`` the simulator waits, so a sample may take its time; a
peer silent for ``peer_timeout`` s degrades that sample to the no-iteration D&C plan. In
``realtime`` the command must be out by ``min(deadline_fraction * Ts, Ts -
deadline_reserve)`` after the sample's tick
(:class:`~dnc_mpc_ros.nodes.deadline.TickAnchor`: a sample that arrives late gets what is
left of its budget, so late samples do not run into each other): at that deadline the node
applies the best plan it has (the latest iterate; the D&C plan if no iteration improved a
shifted warm start) and never sends nothing (anytime D&C: each iterate
is feasible, and the paper's switching argument keeps stability).

A rejected input (non-finite, implausible, malformed) makes the node answer that sample with
its shifted previous plan (else its last command). No state for ``plant_timeout`` s (wall)
means the plant is lost: reported in ``/diagnostics`` (ERROR) and the log, until it returns.
``/diagnostics`` carries one status ``wheel_controller/<wheel>`` about once a second (and at
once when the level changes), with the counters and the solve-time and deadline-margin
summaries.
"""
from __future__ import annotations

import time

import numpy as np
from geometry_msgs.msg import WrenchStamped
from rclpy.node import Node
from trajectory_msgs.msg import JointTrajectory

from dnc_mpc_ros import interface as ifc
from dnc_mpc_ros.modes import NODE_MODES, Mode
from dnc_mpc_ros.nodes.controller_base import NODE_PREFIX, ControllerNodeBase
from dnc_mpc_ros.nodes.deadline import TickAnchor
from dnc_mpc_ros.nodes.scheduling import ScheduledWheelCore, envelope_targets
from dnc_mpc_ros.nodes.sample_logic import (
    CommandResult,
    InputRejected,
    PlanBuffer,
    Sample,
    WheelControllerCore,
    check_peer_plan,
)
from dnc_mpc_ros.ros_common.diagnostics import OK, WARN, WARN_THROTTLE_S, IterationStats
from dnc_mpc_ros.ros_common.messages import (
    PUBLISH_QOS,
    SAMPLE_QOS,
    CommandMessage,
    PlanMessage,
    plan_of_raw,
)
from dnc_mpc_ros.ros_common.params import (
    DOUBLE,
    INTEGER,
    STRING,
    STRING_ARRAY,
    descriptor,
)
from dnc_mpc_ros.ros_common.ros_main import run_node
from dnc_mpc_ros.ros_common.sources import qualified
from dnc_mpc_ros.vehicle_control.controller import VehicleController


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
        **kwargs: passed to ``LifecycleNode`` (``context``, ``parameter_overrides``, ...).
    """

    def __init__(self, wheel: str | None = None, node_name: str | None = None,
                 controller: VehicleController | None = None, **kwargs) -> None:
        if node_name is None:
            overrides = {p.name: p.value for p in kwargs.get('parameter_overrides') or []}
            hint = overrides.get('wheel') or wheel or _probe_wheel(kwargs.get('context'))
            if not hint:
                raise ValueError(f"parameter 'wheel' is required: one of {', '.join(ifc.WHEELS)}")
            node_name = ifc.wheel_node_name(hint)
        self._wheel_hint = wheel
        super().__init__(node_name, controller=controller, **kwargs)
        self.core: WheelControllerCore | None = None
        self.superseded_samples = 0
        self.rejected_plans = 0
        self.peers_lost: tuple[str, ...] = ()
        self.peer_losses = 0
        #: peer -> when (time.monotonic) its last plan was taken
        self.last_plan_at: dict[int, float] = {}
        self._pending_sample: Sample | None = None
        #: scheduled: a peer's plan of another envelope point than this node's for its stamp
        self.point_disagreements = 0
        self._peer_points: dict[tuple[int, int, int], int | None] = {}

    def _declare_config_parameters(self) -> None:
        super()._declare_config_parameters()
        self.wheel = ifc.check_wheel(self.declare_parameter(
            'wheel', self._wheel_hint or '', descriptor('the wheel: ' + ', '.join(ifc.WHEELS),
                                                        STRING)).value)
        self.diag_name = f'{NODE_PREFIX}/{self.wheel}'
        self.hardware_id = f'{self.wheel}_wheel_motor'
        self.commanded_wheels = (self.wheel,)
        self.mode = Mode.parse(self.declare_parameter('mode', Mode.DNC.value, descriptor(
            "'dnc' (no iterations), 'dnc_iter' (iterations from the D&C plan) or 'coop' "
            '(iterations from the shifted plan)', STRING)).value, "parameter 'mode'", NODE_MODES)
        self.iterations = int(self.declare_parameter('iterations', 5, descriptor(
            'cooperative iterations per sample (dnc_iter, coop)', INTEGER)).value)
        if self.iterations < 0 or (self.mode.iterative and self.iterations < 1):
            raise ValueError(f"parameter 'iterations' must be >= 1 for mode {self.mode}; "
                             f'got {self.iterations}')
        self.peer_timeout = float(self.declare_parameter('peer_timeout', 0.5, descriptor(
            'lockstep: wall s to wait for the peers plans of a round before degrading the '
            'sample to the D&C plan', DOUBLE, low=1e-3, high=3600.0)).value)
        peers = list(self.declare_parameter(
            'peer_nodes', [ifc.wheel_node_name(w) for w in ifc.WHEELS], descriptor(
                'the node names of the four wheel controllers, in the order '
                f'{", ".join(ifc.WHEELS)} (set them when the nodes are renamed, -r __node:=...):'
                " a peer's plan is accepted only from its node", STRING_ARRAY)).value)
        if len(peers) != len(ifc.WHEELS) or not all(isinstance(n, str) and n for n in peers):
            raise ValueError(f"parameter 'peer_nodes' must name {len(ifc.WHEELS)} nodes, one "
                             f'per wheel ({", ".join(ifc.WHEELS)}); got {peers!r}')
        self.peer_nodes = dict(zip(ifc.WHEELS, peers))
        self.peer_lost_timeout = float(self.declare_parameter('peer_lost_timeout', 2.0,
            descriptor('wall s after which a peer counts as lost: gone from the ROS graph, or '
                       '(dnc_iter, coop) no plan from it while samples come', DOUBLE, low=0.05,
                       high=3600.0)).value)

    @property
    def iterative(self) -> bool:
        return self.mode.iterative

    def describe(self) -> str:
        it = f', {self.iterations} iterations' if self.iterative else ''
        return f'{self.get_name()}: wheel {self.wheel}, mode {self.mode}{it}, {self.timing}'

    def _start(self, ctrl: VehicleController) -> None:
        if self.envelope is not None:
            self.core = ScheduledWheelCore(self.envelope.controllers, self.schedule,
                                           self.initial_point, self.wheel, self.mode,
                                           self.iterations,
                                           attribution=self.envelope.spec.attribution,
                                           targets=envelope_targets(self.envelope),
                                           config=self.config)
        else:
            self.core = WheelControllerCore(ctrl, self.wheel, self.mode, self.iterations,
                                            attribution=self.config.attribution)
        self.N = ctrl.design.N
        self.limit = float(self.config.torque_limit)
        self._pub_cmd = self.create_lifecycle_publisher(
            WrenchStamped, ifc.torque_cmd_topic(self.wheel), PUBLISH_QOS)
        self._cmd_msg = CommandMessage(self.wheel)
        if self.iterative:
            self.iteration_stats = IterationStats(self.iterations)
            self.buffer = PlanBuffer(self.core.peers)
            #: this wheel's plan topic (its lifecycle publisher)
            self.plan_publisher = self.create_lifecycle_publisher(
                JointTrajectory, ifc.plan_topic(self.wheel), PUBLISH_QOS)
            self._plan_out = PlanMessage(self.wheel, self.N, self.Ts_ns)
            # raw: the plans are read from their bytes (messages.plan_of_raw), not rebuilt as
            # Python objects point by point
            self._plan_subs = [self.guard.subscribe(
                JointTrajectory, ifc.plan_topic(ifc.WHEELS[l]),
                lambda raw, l=l: self.guarded(self._on_peer_plan, l, raw), SAMPLE_QOS,
                [self.peer_nodes[ifc.WHEELS[l]]], raw=True) for l in self.core.peers]
            #: peer -> the subscription of its plan topic
            self.plan_subscriptions = dict(zip(self.core.peers, self._plan_subs))
            self._plan_topics = {l: ifc.plan_topic(ifc.WHEELS[l]) for l in self.core.peers}
            # one one-shot timer: the lock-step peer timeout, or the real-time deadline (its
            # period set per sample from the anchor below)
            self._round_timer = self.create_timer(
                self.peer_timeout, lambda: self.guarded(self._on_round_timer), clock=self._wall)
            self._round_timer.cancel()
            #: real time: each sample's deadline, counted from its tick
            self.anchor = TickAnchor(ctrl.lm.Ts, self.deadline_fraction, self.deadline_reserve)
        self._subscribe_inputs()

    def _sample_publishers(self) -> list:
        return [self._pub_cmd] + ([self.plan_publisher] if self.iterative else [])

    def peers_connected(self) -> bool:
        return not self.iterative or all(s.get_publisher_count() >= 1 for s in self._plan_subs)

    def _sample_subscriptions(self) -> list:
        return list(self._input_subs) + (list(self._plan_subs) if self.iterative else [])

    def new_run(self) -> None:
        self.stop_sample()
        self.core.new_run()
        if self.iterative:   # the old run's plans (later stamps); the new run's may be in
            self.anchor.reset()
            horizon = self.gate.future_horizon()
            self.buffer.discard(lambda tag: tag > horizon)

    # ------------------------------------------------------------------ per sample
    def on_sample(self, sample: Sample, arrived: float) -> None:
        core = self.core
        if core.active:   # the previous sample never finished its rounds: superseded
            self.superseded_samples += 1
            self._publish(core.abandon('superseded by a newer sample'))
            self.get_logger().warning('a new sample arrived before the cooperative rounds '
                                      'finished: the previous one got its latest iterate',
                                      throttle_duration_sec=WARN_THROTTLE_S)
        self._arrived = arrived
        self._pending_sample = sample        # answered safely should anything below raise
        if not sample.ok:
            self._publish(core.hold(sample))
            return
        if not self.iterative:
            self._publish(core.step(sample))
            return
        left = (self.anchor.time_left(sample.stamp_ns, arrived)
                if self.timing == 'realtime' else None)   # from the sample's tick
        U = core.begin_sample(sample)
        self.buffer.begin(sample.stamp_ns)
        if left is not None and left <= 0:
            # no time for a round (the deadline passed, or Ts <= deadline_reserve): the D&C
            # plan at once (in coop too: a shifted plan applied sample after sample would
            # never solve a QP), and no plan for the peers, who have no time to use it either
            core.degrade('deadline passed at arrival')
            self._publish(core.finish())
            return
        if left is not None:
            self._round_timer.timer_period_ns = max(int(left * 1e9), 1)
            self._round_timer.reset()
        self._publish_plan(U)
        self._advance()

    def stop_sample(self) -> None:
        if self.core is not None and self.core.active:
            self.core.abandon('deactivated')
        if self.iterative and self.core is not None:
            self._round_timer.cancel()
        self._pending_sample = None

    def answer_safely(self, why: str) -> None:
        sample, self._pending_sample = self._pending_sample, None
        if sample is None:
            return
        core = self.core
        if core.active:
            core.abandon(why)            # drop the half-done iterations
        self._publish(core.hold(Sample(index=sample.index, stamp_ns=sample.stamp_ns,
                                       rejected=(f'internal error: {why}',))))

    def _advance(self) -> None:
        """Run every round whose peers' plans are all in; finish after the last."""
        core = self.core
        while core.active and core.rounds_left > 0:
            peers = self.buffer.complete(core.stamp_ns, core.rounds_done)
            if peers is None:
                return   # wait for the peers (or the deadline / peer_timeout)
            if self._points_disagree(core.stamp_ns, core.rounds_done, peers):
                break
            u_ss = core.u_ref   # the buffer holds absolute torques
            U = core.round([None if l not in peers else peers[l] - float(u_ss[l])
                            for l in range(core.M)])
            if core.rounds_left > 0:   # the last iterate is applied, nobody waits for it
                self._publish_plan(U)
        if core.active:
            self._publish(core.finish())

    def _points_disagree(self, stamp_ns: int, r: int, peers: dict) -> bool:
        """Scheduled: every peer's plan of this round must name this node's point. A
        disagreement (another envelope, or another reading of the stamp's inputs) is an
        ERROR and the sample degrades to this node's D&C plan (feasible on its own)."""
        if self.envelope is None:
            return False
        mine = self.core.choice_id
        other = {l: self._peer_points.get((stamp_ns, r, l)) for l in peers}
        bad = {ifc.WHEELS[l]: p for l, p in other.items() if p != mine}
        if not bad:
            return False
        self.point_disagreements += 1
        why = ('operating point disagreement: ' + ', '.join(
            f'{w} at {p}' for w, p in sorted(bad.items())) + f', this node at {mine}')
        self.get_logger().error(f'sample {stamp_ns * 1e-9:.3f} s: {why}: degraded to the D&C '
                                'plan', throttle_duration_sec=WARN_THROTTLE_S)
        self.core.degrade(why)
        return True

    def _publish_plan(self, U: np.ndarray) -> None:
        core = self.core
        point = core.choice_id if self.envelope is not None else None
        self.plan_publisher.publish(self._plan_out.fill(core.stamp_ns, core.rounds_done,
                                                   core.u_ss_j + U[:, 0], point))
        self._count(self.plan_publisher.topic_name)
        if self.timing == 'lockstep':
            self._round_timer.reset()

    def _on_peer_plan(self, l: int, raw: bytes) -> None:
        if not self.commanding:
            return
        peer = ifc.WHEELS[l]
        topic = self._plan_topics[l]
        try:
            stamp_ns, r, torques, point = plan_of_raw(raw, peer, self.N, topic,
                                                      with_point=True)
            check_peer_plan(topic, stamp_ns, r, torques, self.iterations,
                            self.gate.future_horizon(), self.limit)
        except InputRejected as exc:
            self.rejected_plans += 1
            self.get_logger().warning(f'rejected plan: {exc}',
                                      throttle_duration_sec=WARN_THROTTLE_S)
            return
        self.last_plan_at[l] = time.monotonic()
        if self.envelope is not None:
            if len(self._peer_points) > 64 * len(ifc.WHEELS):
                self._peer_points = {k: v for k, v in self._peer_points.items()
                                     if k[0] >= stamp_ns - 4 * self.Ts_ns}
            self._peer_points[(stamp_ns, r, l)] = point
        # absolute torques: converted to the deviation coordinates of the point in command
        # when the round runs (a scheduled node may not have chosen its point yet)
        self.buffer.add(l, stamp_ns, r, torques[:, None])
        if self.core.active and stamp_ns == self.core.stamp_ns:
            self._advance()

    def _on_round_timer(self) -> None:
        self._round_timer.cancel()
        core = self.core
        if not core.active:
            return
        missing = [ifc.WHEELS[l] for l in self.buffer.missing(core.stamp_ns, core.rounds_done)]
        if self.timing == 'realtime':
            core.cut(f'deadline ({self.deadline_fraction:g} Ts)')
        else:
            why = (f'no plan from {", ".join(missing)} for round {core.rounds_done} within '
                   f'{self.peer_timeout:g} s')
            self.get_logger().warning(f'sample {core.stamp_ns * 1e-9:.3f} s: {why}: degraded '
                                      'to the no-iteration D&C plan',
                                      throttle_duration_sec=WARN_THROTTLE_S)
            core.degrade(why)
        self._publish(core.finish())

    def _publish(self, result: CommandResult) -> None:
        self._pending_sample = None
        if self.iterative and not self.core.active:
            self._round_timer.cancel()
        self.publish_commands([self._pub_cmd], [self._cmd_msg], result, self._arrived)

    def _diagnostics_tick(self) -> None:
        self._check_peers()
        super()._diagnostics_tick()

    def _check_peers(self) -> None:
        """Which peers are lost: not in the ROS graph (a killed process leaves it only when
        its DDS lease runs out), or, iterating, silent for ``peer_lost_timeout`` while the
        plant is not. Reported on a change (WARN: this node still commands; its rounds
        degrade to the D&C plan)."""
        if self.core is None or not self.commanding:
            return
        ns = self.get_namespace()
        present = {qualified(n, s) for n, s in self.get_node_names_and_namespaces()}
        now = time.monotonic()
        plant_live = (self._last_state_at is not None
                      and now - self._last_state_at <= self.peer_lost_timeout)
        lost = []
        for l in self.core.peers:
            peer = ifc.WHEELS[l]
            silent = (self.iterative and plant_live and self.commands_sent > 0
                      and now - self.last_plan_at.get(l, self._active_since)
                      > self.peer_lost_timeout)
            if qualified(self.peer_nodes[peer], ns) not in present or silent:
                lost.append(peer)
        lost = tuple(lost)
        if lost == self.peers_lost:
            return
        gone, back = set(lost) - set(self.peers_lost), set(self.peers_lost) - set(lost)
        self.peers_lost = lost
        if gone:
            self.peer_losses += len(gone)
            self.get_logger().warning(f'peer lost: {", ".join(sorted(gone))} (gone from the '
                                      f'graph or silent for {self.peer_lost_timeout:g} s)')
        if back:
            self.get_logger().info(f'peer back: {", ".join(sorted(back))}')
        self.publish_diagnostics(force=True)

    def level(self) -> bytes:
        level = super().level()
        return WARN if level == OK and self.peers_lost else level

    def status_values(self) -> dict:
        core = self.core
        r = self.last_result
        values = {'mode': self.mode, 'iterations': self.iterations if self.iterative else 0,
                  'peers_lost': ','.join(self.peers_lost) or 'none',
                  'peer_losses': self.peer_losses,
                  'fallbacks': core.fallbacks, 'degraded_samples': core.degraded_samples,
                  'held_samples': core.held_samples, 'cut_samples': core.cut_samples}
        if r is not None:
            values['last_command'] = float(r.commands[0])
            values['last_iterations'] = r.iterations
        if self.envelope is not None:
            values['point_disagreements'] = self.point_disagreements
        if self.iterative:
            values['superseded_samples'] = self.superseded_samples
            values['rejected_plans'] = self.rejected_plans
            values['duplicate_plans'] = self.buffer.duplicates
        return values


def main(args: list[str] | None = None) -> int:
    return run_node(WheelControllerNode, NODE_PREFIX, args)


if __name__ == '__main__':
    raise SystemExit(main())
