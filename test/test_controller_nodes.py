"""The controller nodes, launch-free: each node in-process with a harness node on one executor.

The harness node plays vehicle_sim: it publishes the latched linear model (computed in-process
with vehicle_sim's model, steady state and linearization) and the per-sample topics, and
records the torque commands, plans and diagnostics. The controller is designed once per module
(about 10 s) and handed to the nodes; every node still waits for the latched model topics.
References are the in-process strategies (DnCMPC, CooperativeMPC, CentralizedMPC) on the same
attributed ``xbar``, computed from exactly the numbers the messages carry.
"""
from __future__ import annotations

import math
import statistics
import sys

import numpy as np
import pytest
from diagnostic_msgs.msg import DiagnosticArray
from rclpy.parameter import Parameter
from ros_helpers import REPO_ROOT, NodeProcess, RosHarness, wait_for_subscribers
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64, Float64MultiArray

from dnc_mpc_ros import interface as ifc
from dnc_mpc_ros.core.solvers import CentralizedMPC, CooperativeMPC, DnCMPC
from dnc_mpc_ros.nodes.centralized_controller import CentralizedControllerNode
from dnc_mpc_ros.nodes.controller_core import (
    PlanBuffer,
    SampleGate,
    WheelStates,
    parse_plan_labels,
    plan_labels,
)
from dnc_mpc_ros.nodes.messages import LATCHED_QOS, SAMPLE_QOS, array_to_msg, labels_of
from dnc_mpc_ros.nodes.wheel_controller import WheelControllerNode
from dnc_mpc_ros.vehicle.closed_loop import linear_model_from_vehicle
from dnc_mpc_ros.vehicle.controller import VehicleController, load_controller_config

TS_NS = 100_000_000   # sample time 0.1 s, as sim-time stamps in ns
LIMIT = 400.0         # N m, config/controller.yaml torque_limit
#: Deviations from the steady state per sample (V m/s, beta rad, yaw rate rad/s, wheel
#: speeds rad/s): large enough that some samples hit the torque bounds (OSQP path).
DEVIATIONS = np.array([[0.3, 0.01, 0.05, 1.0, -1.0, 0.5, -0.5],
                       [-0.8, -0.02, 0.1, -2.0, 2.0, -1.0, 1.5],
                       [1.5, 0.03, -0.2, 4.0, 3.0, -3.0, -4.0],
                       [-0.2, 0.0, 0.02, 0.1, 0.2, -0.1, 0.0]])
#: Solve times (s) per node kind, printed at the end of the module (``pytest -s``).
SOLVE_TIMES: dict[str, list[float]] = {}


# ====================================================================== fixtures
@pytest.fixture(scope='module')
def ctrl() -> VehicleController:
    """The controller, designed once for the module (about 10 s)."""
    from vehicle_sim.linearize import linearize
    from vehicle_sim.model import TwoTrackModel
    from vehicle_sim.parameters import load_vehicle_parameters
    from vehicle_sim.steady_state import solve_steady_state
    model = TwoTrackModel(load_vehicle_parameters())
    lm = linearize(model, solve_steady_state(model), Ts=TS_NS * 1e-9)
    return VehicleController(linear_model_from_vehicle(lm), load_controller_config())


@pytest.fixture(scope='module', autouse=True)
def report_solve_times():
    yield
    for kind, ts in sorted(SOLVE_TIMES.items()):
        print(f'\nsolve time per sample, {kind}: median {statistics.median(ts) * 1e3:.3f} ms, '
              f'max {max(ts) * 1e3:.3f} ms over {len(ts)} samples', file=sys.stderr)


class Bus:
    """The harness node: vehicle_sim's side of the contract, and recorders."""

    def __init__(self, ros: RosHarness, ctrl: VehicleController):
        self.ros, self.ctrl = ros, ctrl
        n = self.node = ros.node('bus')
        self.lm_pubs = {t: n.create_publisher(Float64MultiArray, t, LATCHED_QOS)
                        for t in (ifc.TOPIC_LM_A, ifc.TOPIC_LM_B, ifc.TOPIC_LM_X_SS,
                                  ifc.TOPIC_LM_U_SS, ifc.TOPIC_LM_TS)}
        self.pub_v = n.create_publisher(Float64, ifc.TOPIC_VELOCITY, SAMPLE_QOS)
        self.pub_beta = n.create_publisher(Float64, ifc.TOPIC_SIDESLIP, SAMPLE_QOS)
        self.pub_r = n.create_publisher(Float64, ifc.TOPIC_YAW_RATE, SAMPLE_QOS)
        self.pub_ws = n.create_publisher(JointState, ifc.TOPIC_WHEEL_STATES, SAMPLE_QOS)
        self.sample_pubs = [self.pub_v, self.pub_beta, self.pub_r, self.pub_ws]
        self.cmds: dict[str, list[float]] = {w: [] for w in ifc.WHEELS}
        self.cmd_subs = [n.create_subscription(
            Float64, ifc.torque_cmd_topic(w), lambda m, w=w: self.cmds[w].append(m.data),
            SAMPLE_QOS) for w in ifc.WHEELS]
        self.plans: dict[str, list[tuple[tuple[int, int], np.ndarray]]] = {
            w: [] for w in ifc.WHEELS}
        self.plan_subs = [n.create_subscription(
            Float64MultiArray, ifc.plan_topic(w), lambda m, w=w: self._on_plan(w, m),
            SAMPLE_QOS) for w in ifc.WHEELS]
        self.diag: dict[str, dict[str, str]] = {}
        self.diag_log: list[tuple[str, str]] = []
        n.create_subscription(DiagnosticArray, ifc.TOPIC_DIAGNOSTICS, self._on_diag, 100)

    def _on_plan(self, wheel: str, msg: Float64MultiArray) -> None:
        key = parse_plan_labels(labels_of(msg))
        self.plans[wheel].append((key, np.asarray(msg.data).reshape(-1, 1)))

    def _on_diag(self, msg: DiagnosticArray) -> None:
        for s in msg.status:
            self.diag_log.append((s.name, s.message))
            self.diag[s.name] = {'message': s.message, **{kv.key: kv.value for kv in s.values}}

    def publish_linear_model(self) -> None:
        lm = self.ctrl.lm
        self.lm_pubs[ifc.TOPIC_LM_A].publish(array_to_msg(lm.A_d, ('state', 'state')))
        self.lm_pubs[ifc.TOPIC_LM_B].publish(array_to_msg(lm.B_d, ('state', 'input')))
        self.lm_pubs[ifc.TOPIC_LM_X_SS].publish(array_to_msg(lm.x_ss, ('state',)))
        self.lm_pubs[ifc.TOPIC_LM_U_SS].publish(array_to_msg(lm.u_ss, ('input',)))
        self.lm_pubs[ifc.TOPIC_LM_TS].publish(array_to_msg([lm.Ts], ('seconds',)))

    def connect(self, nodes, plans: bool = False) -> None:
        """Wait until every node is ready and every topic between bus and nodes matched."""
        self.ros.spin_until(lambda: all(nd.ready for nd in nodes), 10.0, 'nodes ready')
        wait_for_subscribers(self.ros, self.sample_pubs, count=len(nodes))
        wheels = [w for nd in nodes for w in
                  (ifc.WHEELS if isinstance(nd, CentralizedControllerNode) else (nd.wheel,))]
        subs = [self.cmd_subs[ifc.WHEELS.index(w)] for w in wheels]
        if plans:
            subs += [self.plan_subs[ifc.WHEELS.index(w)] for w in wheels]
        self.ros.spin_until(lambda: all(s.get_publisher_count() >= 1 for s in subs), 10.0,
                            'command/plan publishers matched')
        if plans:   # every node's plan reaches its three peers (and the bus)
            self.ros.spin_until(lambda: all(nd._pub_plan.get_subscription_count() >= 4
                                            for nd in nodes), 10.0, 'peer plans matched')

    def publish(self, x: np.ndarray, effort: np.ndarray, stamp_ns: int,
                topics=('v', 'beta', 'r', 'ws'), names=ifc.WHEELS) -> None:
        """Publish (some of) one sample's messages, in the simulator's order."""
        if 'v' in topics:
            self.pub_v.publish(Float64(data=float(x[0])))
        if 'beta' in topics:
            self.pub_beta.publish(Float64(data=float(x[1])))
        if 'r' in topics:
            self.pub_r.publish(Float64(data=float(x[2])))
        if 'ws' in topics:
            js = JointState(name=list(names), velocity=[float(v) for v in x[3:]],
                            effort=[float(e) for e in effort])
            js.header.stamp.sec, js.header.stamp.nanosec = divmod(int(stamp_ns), 10**9)
            self.pub_ws.publish(js)

    def n_cmds(self, wheels=ifc.WHEELS) -> list[int]:
        return [len(self.cmds[w]) for w in wheels]

    def step(self, x, effort, stamp_ns, wheels=ifc.WHEELS, timeout: float = 10.0) -> np.ndarray:
        """Lock-step: publish a sample, wait for one more command from every wheel."""
        before = self.n_cmds(wheels)
        self.publish(x, effort, stamp_ns)
        self.ros.spin_until(lambda: all(n > b for n, b in zip(self.n_cmds(wheels), before)),
                            timeout, 'one command per wheel')
        return np.array([self.cmds[w][-1] for w in wheels])

    def all_commands(self) -> list[float]:
        return [c for w in ifc.WHEELS for c in self.cmds[w]]


@pytest.fixture
def ros():
    with RosHarness() as harness:
        yield harness


@pytest.fixture
def bus(ros, ctrl):
    b = Bus(ros, ctrl)
    b.publish_linear_model()
    return b


def wheel_node(ros, ctrl, wheel, mode='dnc', **params) -> WheelControllerNode:
    overrides = [Parameter('mode', value=mode)] + [Parameter(k, value=v)
                                                   for k, v in params.items()]
    return ros.add(WheelControllerNode(wheel, controller=ctrl, context=ros.context,
                                       parameter_overrides=overrides))


def measured(ctrl, k: int) -> np.ndarray:
    """The state the bus publishes at sample k (plain floats, as on the wire)."""
    return np.array([float(v) for v in ctrl.lm.x_ss + DEVIATIONS[k % len(DEVIATIONS)]])


def reference(ctrl, strategy, attribution: str | None = None):
    """An in-process stepper: (x, effort) -> clipped torques, exactly as the nodes compute."""
    est = ctrl.make_estimator(attribution)

    def step(x, effort):
        parts = est.update(x - ctrl.lm.x_ss, effort - ctrl.lm.u_ss)
        u0 = strategy.step(np.concatenate(parts)).u0
        return np.clip(ctrl.lm.u_ss + u0, -LIMIT, LIMIT)
    return step


def run_lockstep(bus, ctrl, ref, n_samples: int, wheels=ifc.WHEELS) -> tuple[float, list]:
    """Closed-loop-like sequence: the effort of sample k is the command of k-1. Returns the
    largest difference from the reference and the commands."""
    effort = np.array(ctrl.lm.u_ss, dtype=float)
    worst, out = 0.0, []
    for k in range(n_samples):
        x = measured(ctrl, k)
        u = bus.step(x, effort, (k + 1) * TS_NS, wheels)
        u_ref = ref(x, effort)
        worst = max(worst, float(np.max(np.abs(u - u_ref))))
        out.append(u)
        effort = u
    return worst, out


def record_times(kind: str, nodes) -> None:
    SOLVE_TIMES.setdefault(kind, []).extend(t for nd in nodes for t in nd.solve_times)


# ====================================================================== core, no rclpy
def _ws(stamp=0, names=ifc.WHEELS, v=(1.0, 2.0, 3.0, 4.0), e=(0.0, 0.0, 0.0, 0.0)):
    return WheelStates(names=tuple(names), velocity=tuple(v), effort=tuple(e), stamp_ns=stamp)


def test_gate_releases_one_consistent_set_and_drops_stale_partials():
    g = SampleGate()
    assert not g.offer(ifc.TOPIC_VELOCITY, 1.0)
    assert not g.offer(ifc.TOPIC_SIDESLIP, 0.1)
    assert not g.offer(ifc.TOPIC_VELOCITY, 2.0)      # second V: the partial set is stale
    assert g.dropped_partial == 1 and g.missing == (ifc.TOPIC_SIDESLIP, ifc.TOPIC_YAW_RATE,
                                                    ifc.TOPIC_WHEEL_STATES)
    assert not g.offer(ifc.TOPIC_SIDESLIP, 0.2)
    assert not g.offer(ifc.TOPIC_YAW_RATE, 0.3)
    assert g.offer(ifc.TOPIC_WHEEL_STATES, _ws(stamp=7))
    s = g.take()
    assert s.ok and (s.V, s.beta, s.yaw_rate, s.stamp_ns, s.index) == (2.0, 0.2, 0.3, 7, 0)
    assert not g.ready and g.samples == 1
    with pytest.raises(RuntimeError, match='missing'):
        g.take()


@pytest.mark.parametrize('topic, value, why', [
    (ifc.TOPIC_VELOCITY, math.nan, 'vehicle/velocity: non-finite'),
    (ifc.TOPIC_YAW_RATE, math.inf, 'vehicle/yaw_rate: non-finite'),
    (ifc.TOPIC_WHEEL_STATES, _ws(names=reversed(ifc.WHEELS)), 'wheel_states: names'),
    (ifc.TOPIC_WHEEL_STATES, _ws(v=(1.0, 2.0, 3.0)), 'velocity needs 4'),
    (ifc.TOPIC_WHEEL_STATES, _ws(e=(0.0, math.nan, 0.0, 0.0)), 'non-finite effort'),
])
def test_gate_rejects_bad_inputs_naming_the_topic(topic, value, why):
    g = SampleGate()
    good = {ifc.TOPIC_VELOCITY: 11.0, ifc.TOPIC_SIDESLIP: 0.01, ifc.TOPIC_YAW_RATE: 0.7,
            ifc.TOPIC_WHEEL_STATES: _ws()}
    good[topic] = value
    for t, v in good.items():
        g.offer(t, v)
    s = g.take()
    assert not s.ok and g.rejected_inputs == 1
    assert why in s.rejected[0] and why in g.last_reject


def test_plan_labels_and_buffer():
    assert parse_plan_labels(plan_labels(12_300_000_000, 2)) == (12_300_000_000, 2)
    with pytest.raises(ValueError, match='plan'):
        parse_plan_labels(['rows', 'cols'])
    b = PlanBuffer(peers=(1, 2, 3))
    b.add(1, 100, 0, np.zeros((8, 1)))
    b.add(2, 100, 0, np.zeros((8, 1)))
    assert b.complete(100, 0) is None and b.missing(100, 0) == (3,)
    b.add(3, 200, 0, np.ones((8, 1)))      # a faster peer's next sample is kept
    b.add(3, 100, 0, np.ones((8, 1)))
    assert set(b.complete(100, 0)) == {1, 2, 3}
    b.begin(200, previous_ns=100)          # older samples pruned
    assert b.complete(100, 0) is None and b.missing(200, 0) == (1, 2)


# ====================================================================== parameters
def test_bad_wheel_or_mode_is_refused_naming_the_parameter(ros, ctrl):
    with pytest.raises(ValueError, match="parameter 'wheel'"):
        WheelControllerNode('middle', context=ros.context)
    with pytest.raises(ValueError, match="parameter 'wheel' is required"):
        WheelControllerNode(context=ros.context)
    with pytest.raises(ValueError, match="parameter 'mode'"):
        WheelControllerNode('front_left', context=ros.context,
                            parameter_overrides=[Parameter('mode', value='fast')])
    with pytest.raises(ValueError, match='horizon'):
        WheelControllerNode('front_left', context=ros.context,
                            parameter_overrides=[Parameter('horizon', value=0)])


def test_params_file_gives_the_controller_config():
    with RosHarness(['--ros-args', '--params-file',
                     str(REPO_ROOT / 'config' / 'controller.yaml'),
                     '-p', 'attribution:=kalman']) as ros:
        node = ros.add(WheelControllerNode('rear_left', context=ros.context))
        assert node.get_name() == 'wheel_controller_rear_left'
        assert node.controller_config() == load_controller_config(attribution='kalman')
        cnode = ros.add(CentralizedControllerNode(context=ros.context))
        assert cnode.get_name() == 'centralized_controller'
        assert cnode.controller_config() == load_controller_config(attribution='kalman')


# ====================================================================== wheel node, dnc
def test_topics_types_and_latched_model_before_start(ros, bus, ctrl):
    ros.spin_for(0.2)                      # the model is out before the node exists
    node = wheel_node(ros, ctrl, 'front_left', mode='coop')
    bus.connect([node], plans=False)
    assert node.get_name() == 'wheel_controller_front_left' and node.ctrl is ctrl
    name = node.get_name()
    expected_pubs = {'/wheel/front_left/torque_cmd': 'std_msgs/msg/Float64',
                     '/wheel/front_left/plan': 'std_msgs/msg/Float64MultiArray',
                     '/diagnostics': 'diagnostic_msgs/msg/DiagnosticArray'}
    expected = {'/vehicle/velocity': 'std_msgs/msg/Float64',
                '/vehicle/sideslip': 'std_msgs/msg/Float64',
                '/vehicle/yaw_rate': 'std_msgs/msg/Float64',
                '/vehicle/wheel_states': 'sensor_msgs/msg/JointState',
                **{f'/wheel/{w}/plan': 'std_msgs/msg/Float64MultiArray'
                   for w in ifc.WHEELS if w != 'front_left'},
                **{'/' + t: 'std_msgs/msg/Float64MultiArray' for t in bus.lm_pubs}}
    graph = {}

    def graph_complete() -> bool:   # the graph cache fills asynchronously (discovery)
        graph['pubs'] = dict(node.get_publisher_names_and_types_by_node(name, '/'))
        graph['subs'] = dict(node.get_subscriber_names_and_types_by_node(name, '/'))
        return set(expected_pubs) <= set(graph['pubs']) and set(expected) <= set(graph['subs'])
    ros.spin_until(graph_complete, 10.0, 'node graph complete')
    pubs, subs = graph['pubs'], graph['subs']
    for topic, typ in expected_pubs.items():
        assert pubs[topic] == [typ], topic
    for topic, typ in expected.items():
        assert subs[topic] == [typ], topic
    assert '/wheel/front_left/plan' not in subs


def test_node_waits_for_a_late_linear_model(ros, ctrl):
    node = wheel_node(ros, ctrl, 'rear_right')
    ros.spin_for(0.3)
    assert not node.ready
    Bus(ros, ctrl).publish_linear_model()
    ros.spin_until(lambda: node.ready, 5.0, 'ready after the model arrived')


@pytest.mark.parametrize('attribution', ['value_optimal', 'kalman'])
def test_four_dnc_nodes_equal_dnc_mpc_one_command_per_sample(ros, bus, ctrl, attribution):
    nodes = [wheel_node(ros, ctrl, w, attribution=attribution) for w in ifc.WHEELS]
    bus.connect(nodes)
    worst, cmds = run_lockstep(bus, ctrl, reference(ctrl, DnCMPC(ctrl.design), attribution),
                               len(DEVIATIONS))
    ros.spin_for(0.3)                       # nothing else comes
    assert bus.n_cmds() == [len(DEVIATIONS)] * 4
    assert worst <= 1e-9
    assert all(abs(c) <= LIMIT for c in bus.all_commands())
    statuses = {m for name, m in bus.diag_log if name.startswith('wheel_controller/')}
    assert statuses == {'solved', 'solved (unconstrained optimum feasible)'}  # both paths
    diag = bus.diag['wheel_controller/front_left']
    assert diag['mode'] == 'dnc' and diag['sample'] == str(len(DEVIATIONS) - 1)
    assert float(diag['solve_time']) >= 0 and diag['fallbacks'] == '0'
    record_times('dnc (per wheel node)', nodes)


def test_samples_are_never_mixed(ros, bus, ctrl):
    # a wide spread, so the test's deliberate 0.2 s pauses stay inside one sample
    node = wheel_node(ros, ctrl, 'front_right', sample_spread=5.0)
    bus.connect([node])
    xa, xb = measured(ctrl, 1), measured(ctrl, 2)
    effort = np.array(ctrl.lm.u_ss)
    bus.publish(xa, effort, TS_NS, topics=('v', 'beta', 'r'))   # wheel_states delayed
    ros.spin_until(lambda: node.gate.missing == (ifc.TOPIC_WHEEL_STATES,), 5.0, '3 of 4 in')
    ros.spin_for(0.2)
    assert bus.n_cmds(['front_right']) == [0]
    bus.publish(xb, effort, 2 * TS_NS, topics=('v',))           # the next sample's V
    ros.spin_until(lambda: node.gate.dropped_partial == 1, 5.0, 'partial set dropped')
    ros.spin_for(0.2)
    assert bus.n_cmds(['front_right']) == [0]
    bus.publish(xb, effort, 2 * TS_NS, topics=('beta', 'r', 'ws'))
    ros.spin_until(lambda: bus.n_cmds(['front_right']) == [1], 5.0, 'the consistent command')
    expected = reference(ctrl, DnCMPC(ctrl.design))(xb, effort)[1]
    assert bus.cmds['front_right'][0] == pytest.approx(expected, abs=1e-9)
    ros.spin_for(0.2)
    assert bus.n_cmds(['front_right']) == [1]
    assert bus.diag['wheel_controller/front_right']['dropped_partial'] == '1'


def test_a_lost_message_never_pairs_with_the_next_sample(ros, bus, ctrl):
    node = wheel_node(ros, ctrl, 'rear_right')          # default spread, 0.05 s
    bus.connect([node])
    xa, xb = measured(ctrl, 1), measured(ctrl, 2)
    effort = np.array(ctrl.lm.u_ss)
    bus.publish(xa, effort, TS_NS, topics=('beta', 'r', 'ws'))  # sample a's V is lost
    ros.spin_until(lambda: node.gate.missing == (ifc.TOPIC_VELOCITY,), 5.0, '3 of 4 in')
    ros.spin_for(0.3)                                  # the next sample comes later
    bus.publish(xb, effort, 2 * TS_NS)                 # V, beta, r, ws of sample b
    ros.spin_until(lambda: bus.n_cmds(['rear_right']) == [1], 5.0, 'one command')
    expected = reference(ctrl, DnCMPC(ctrl.design))(xb, effort)[3]
    assert bus.cmds['rear_right'][0] == pytest.approx(expected, abs=1e-9)
    assert node.gate.dropped_partial == 1


def test_bad_inputs_hold_the_last_safe_command(ros, bus, ctrl):
    node = wheel_node(ros, ctrl, 'rear_left')
    bus.connect([node])
    ref = reference(ctrl, DnCMPC(ctrl.design))
    effort = np.array(ctrl.lm.u_ss)
    x0 = measured(ctrl, 0)
    (c0,) = bus.step(x0, effort, TS_NS, ['rear_left'])
    assert c0 == pytest.approx(ref(x0, effort)[2], abs=1e-9)
    bad = [(np.r_[math.nan, x0[1:]], effort, ifc.WHEELS),             # NaN velocity
           (np.r_[x0[:2], math.inf, x0[3:]], effort, ifc.WHEELS),     # inf yaw rate
           (np.r_[x0[:4], -math.inf, x0[5:]], effort, ifc.WHEELS),    # inf wheel speed
           (x0, np.r_[effort[:3], math.nan], ifc.WHEELS),             # NaN effort
           (x0, effort, tuple(reversed(ifc.WHEELS)))]                 # wrong joint order
    for i, (x, e, names) in enumerate(bad):
        before = bus.n_cmds(['rear_left'])[0]
        bus.publish(x, e, (i + 2) * TS_NS, names=names)
        ros.spin_until(lambda b=before: bus.n_cmds(['rear_left'])[0] == b + 1, 5.0, 'held')
        assert bus.cmds['rear_left'][-1] == c0
        ros.spin_until(lambda i=i: bus.diag.get('wheel_controller/rear_left', {})
                       .get('rejected_inputs') == str(i + 1), 5.0, 'rejections counted')
        diag = bus.diag['wheel_controller/rear_left']
        assert diag['message'].startswith('holding last safe command') and diag['held'] == 'True'
    assert 'vehicle/wheel_states: names' in node.last_result.status
    x2 = measured(ctrl, 2)                   # a valid sample solves again
    (c2,) = bus.step(x2, effort, 10 * TS_NS, ['rear_left'])
    assert c2 == pytest.approx(ref(x2, effort)[2], abs=1e-9)
    assert all(math.isfinite(c) and abs(c) <= LIMIT for c in bus.all_commands())


def test_commands_stay_within_the_torque_limit(ros, bus, ctrl):
    nodes = [wheel_node(ros, ctrl, w) for w in ifc.WHEELS]
    bus.connect(nodes)
    effort = np.array(ctrl.lm.u_ss)
    for k, scale in enumerate((5.0, -5.0, 20.0)):   # far outside the design region
        x = ctrl.lm.x_ss + scale * DEVIATIONS[2]
        effort = bus.step(x, effort, (k + 1) * TS_NS)
    cmds = bus.all_commands()
    assert len(cmds) == 12 and all(math.isfinite(c) and abs(c) <= LIMIT for c in cmds)


# ====================================================================== iterative modes
def test_missing_peers_degrade_to_the_dnc_command(ros, bus, ctrl):
    node = wheel_node(ros, ctrl, 'front_left', mode='coop', iterations=3, peer_timeout=0.3)
    bus.connect([node])
    x, effort = measured(ctrl, 1), np.array(ctrl.lm.u_ss)
    bus.publish(x, effort, TS_NS)
    t = ros.spin_until(lambda: bus.n_cmds(['front_left']) == [1], 5.0, 'degraded command')
    assert t >= 0.3 - 0.05
    expected = reference(ctrl, DnCMPC(ctrl.design))(x, effort)[0]
    assert bus.cmds['front_left'][0] == pytest.approx(expected, abs=1e-9)
    ros.spin_until(lambda: bus.diag.get('wheel_controller/front_left', {})
                   .get('degraded_samples') == '1', 5.0, 'degraded sample reported')
    diag = bus.diag['wheel_controller/front_left']
    assert diag['iterations'] == '0' and 'degraded' in diag['message']
    assert 'front_right' in diag['message']
    assert [key for key, _ in bus.plans['front_left']] == [(TS_NS, 0)]   # initial plan out


@pytest.mark.parametrize('mode, init', [('dnc_iter', 'dnc'), ('coop', 'shifted')])
def test_four_iterative_nodes_equal_cooperative_mpc(ros, bus, ctrl, mode, init):
    nodes = [wheel_node(ros, ctrl, w, mode=mode, iterations=2, peer_timeout=5.0)
             for w in ifc.WHEELS]
    bus.connect(nodes, plans=True)
    ref = reference(ctrl, CooperativeMPC(ctrl.design, 2, init=init))
    worst, _ = run_lockstep(bus, ctrl, ref, len(DEVIATIONS))
    ros.spin_for(0.2)
    assert worst <= 1e-9
    assert bus.n_cmds() == [len(DEVIATIONS)] * 4
    for nd in nodes:
        assert nd.core.degraded_samples == 0 and nd.superseded_samples == 0
        assert nd.last_result.iterations == 2
    keys = [key for key, _ in bus.plans['rear_right']]
    assert keys == [((k + 1) * TS_NS, r) for k in range(len(DEVIATIONS)) for r in range(2)]
    assert bus.diag['wheel_controller/rear_right']['iterations'] == '2'
    record_times(f'{mode}2 (per wheel node, all rounds)', nodes)


# ====================================================================== centralized
def test_centralized_node_equals_centralized_mpc(ros, bus, ctrl):
    node = ros.add(CentralizedControllerNode(controller=ctrl, context=ros.context))
    bus.connect([node])
    worst, _ = run_lockstep(bus, ctrl, reference(ctrl, CentralizedMPC(ctrl.design)),
                            len(DEVIATIONS))
    ros.spin_for(0.2)
    assert worst <= 1e-9 and bus.n_cmds() == [len(DEVIATIONS)] * 4
    assert all(abs(c) <= LIMIT for c in bus.all_commands())
    diag = bus.diag['centralized_controller']
    assert diag['mode'] == 'centralized' and diag['rejected_inputs'] == '0'
    bus.publish(np.r_[math.nan, measured(ctrl, 0)[1:]], np.array(ctrl.lm.u_ss), 99 * TS_NS)
    ros.spin_until(lambda: bus.n_cmds() == [len(DEVIATIONS) + 1] * 4, 5.0, 'held commands')
    assert [bus.cmds[w][-1] for w in ifc.WHEELS] == [bus.cmds[w][-2] for w in ifc.WHEELS]
    record_times('centralized', [node])


# ====================================================================== executable
def test_executable_waits_for_the_model_and_stops_cleanly(tmp_path):
    with NodeProcess.module('dnc_mpc_ros.nodes.wheel_controller', tmp_path,
                            ros_args=['-p', 'wheel:=front_left']) as proc:
        proc.wait_for_output('waiting for vehicle/linear_model/* from vehicle_sim', 20.0)
    assert proc.returncode == 0, proc.stderr


def test_executable_refuses_a_bad_wheel(tmp_path):
    with NodeProcess.module('dnc_mpc_ros.nodes.wheel_controller', tmp_path,
                            ros_args=['-p', 'wheel:=middle']) as proc:
        proc.wait_exit(20.0)
    assert proc.returncode == 2
    assert "parameter 'wheel' must be one of" in proc.stderr


def test_executable_gives_up_after_linear_model_timeout(tmp_path):
    with NodeProcess.module('dnc_mpc_ros.nodes.centralized_controller', tmp_path,
                            ros_args=['-p', 'linear_model_timeout:=1.0']) as proc:
        proc.wait_exit(20.0)
    assert proc.returncode == 3, proc.stderr
    assert 'no linear model after 1 s: missing vehicle/linear_model/a_d' in proc.stderr


def test_a_held_sample_forgets_the_plan_so_no_fallback_is_mis_shifted(ctrl):
    from dnc_mpc_ros.nodes.controller_core import Sample, WheelControllerCore
    core = WheelControllerCore(ctrl, 'front_left', 'coop', 2)
    x = measured(ctrl, 1)
    good = Sample(index=0, V=x[0], beta=x[1], yaw_rate=x[2], wheel_speeds=tuple(x[3:]),
                  efforts=tuple(ctrl.lm.u_ss), stamp_ns=TS_NS)
    core.begin_sample(good)
    core.round([np.zeros((8, 1))] * 4)
    core.round([np.zeros((8, 1))] * 4)
    core.finish()
    assert core.node.has_previous_plan()
    held = core.hold(Sample(index=1, stamp_ns=2 * TS_NS, rejected=('vehicle/velocity: NaN',)))
    assert held.held and not core.node.has_previous_plan()

    now = [0.0]
    gate = SampleGate(max_spread_s=0.05, clock=lambda: now[0])
    gate.offer(ifc.TOPIC_SIDESLIP, 0.01)       # sample a: V lost
    gate.offer(ifc.TOPIC_YAW_RATE, 0.7)
    now[0] = 1.0                               # the next sample, a command timeout later
    assert not gate.offer(ifc.TOPIC_VELOCITY, 11.0)
    assert gate.dropped_partial == 1 and gate.missing == (ifc.TOPIC_SIDESLIP, ifc.TOPIC_YAW_RATE,
                                                          ifc.TOPIC_WHEEL_STATES)
