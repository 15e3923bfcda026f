"""The controller nodes, launch-free: each node in-process with a harness node on one executor.

The harness node (test/controller_harness.py) plays vehicle_sim: the latched linear model, the
per-sample topics, and recorders of the torque commands, plans and diagnostics. The controller
is designed once per module (about 10 s) and handed to the nodes; every node still waits for
the latched model topics. References are the in-process strategies on the same attributed
``xbar``. The logic without a node is in test_controller_logic.py, the executables in
test_controller_processes.py.
"""
from __future__ import annotations

import math
import statistics
import sys

import numpy as np
import pytest
from controller_harness import (
    DEVIATIONS,
    LIMIT,
    TS_NS,
    Bus,
    linear_model_publishers,
    measured,
    publish_linear_model,
    reference,
    run_lockstep,
    sample_of,
    wheel_node,
)
from geometry_msgs.msg import TwistStamped
from rclpy.lifecycle import TransitionCallbackReturn
from rclpy.parameter import Parameter
from ros_helpers import REPO_ROOT, RosHarness
from rosgraph_msgs.msg import Clock
from trajectory_msgs.msg import JointTrajectory

from dnc_mpc_ros import interface as ifc
from dnc_mpc_ros.core.solvers import CentralizedMPC, CooperativeMPC, DnCMPC
from dnc_mpc_ros.nodes.centralized_controller import CentralizedControllerNode
from dnc_mpc_ros.nodes.sample_logic import Sample, WheelControllerCore
from dnc_mpc_ros.ros_common.messages import (
    SAMPLE_QOS,
    array_to_msg,
    linear_model_msgs,
    plan_msg,
    time_msg,
)
from dnc_mpc_ros.ros_common.diagnostics import ERROR
from dnc_mpc_ros.ros_common.pinned_subscription import gid_hex
from dnc_mpc_ros.nodes.wheel_controller import WheelControllerNode
from dnc_mpc_ros.vehicle_control.controller import load_controller_config

pytestmark = pytest.mark.ros   # ROS nodes or processes: make test, not make check


# ====================================================================== fixtures
#: Solve times (s) per node kind, printed at the end of the module (``pytest -s``).
SOLVE_TIMES: dict[str, list[float]] = {}


@pytest.fixture(scope='module', autouse=True)
def report_solve_times():
    yield
    for kind, ts in sorted(SOLVE_TIMES.items()):
        print(f'\nsolve time per sample, {kind}: median {statistics.median(ts) * 1e3:.3f} ms, '
              f'max {max(ts) * 1e3:.3f} ms over {len(ts)} samples', file=sys.stderr)


def record_times(kind: str, nodes) -> None:
    SOLVE_TIMES.setdefault(kind, []).extend(t for nd in nodes for t in nd.solve_stats.values)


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
    expected_pubs = {'/wheel/front_left/torque_cmd': 'geometry_msgs/msg/WrenchStamped',
                     '/wheel/front_left/plan': 'trajectory_msgs/msg/JointTrajectory',
                     '/diagnostics': 'diagnostic_msgs/msg/DiagnosticArray'}
    expected = {'/vehicle/velocity': 'geometry_msgs/msg/TwistStamped',
                '/vehicle/sideslip': 'geometry_msgs/msg/Vector3Stamped',
                '/vehicle/yaw_rate': 'geometry_msgs/msg/TwistStamped',
                '/vehicle/wheel_states': 'sensor_msgs/msg/JointState',
                '/clock': 'rosgraph_msgs/msg/Clock',
                **{f'/wheel/{w}/plan': 'trajectory_msgs/msg/JointTrajectory'
                   for w in ifc.WHEELS if w != 'front_left'},
                **{'/' + t: 'std_msgs/msg/Float64MultiArray' for t in bus.lm_pubs}}
    graph = {}

    def graph_complete() -> bool:   # the graph cache fills asynchronously (discovery)
        graph['pubs'] = {t: sorted({i.topic_type for i in node.get_publishers_info_by_topic(t)
                                    if i.node_name == name}) for t in expected_pubs}
        graph['subs'] = {t: sorted({i.topic_type for i in node.get_subscriptions_info_by_topic(t)
                                    if i.node_name == name})
                         for t in [*expected, '/wheel/front_left/plan']}
        return all(graph['pubs'][t] for t in expected_pubs) and all(graph['subs'][t]
                                                                      for t in expected)
    try:
        ros.spin_until(graph_complete, 20.0, "node graph complete")
    except TimeoutError:
        raise AssertionError(graph) from None
    pubs, subs = graph['pubs'], graph['subs']
    for topic, typ in expected_pubs.items():
        assert pubs[topic] == [typ], topic
    for topic, typ in expected.items():
        assert subs[topic] == [typ], topic
    assert subs['/wheel/front_left/plan'] == []
    from lifecycle_msgs.srv import GetState
    client = bus.node.create_client(GetState, f'{name}/get_state')
    assert client.wait_for_service(timeout_sec=5.0)
    fut = client.call_async(GetState.Request())
    ros.spin_until(fut.done, 5.0, 'lifecycle state')
    assert fut.result().current_state.label == 'active'


def test_node_waits_unconfigured_for_a_late_linear_model(ros, ctrl):
    node = wheel_node(ros, ctrl, 'rear_right')
    ros.spin_for(0.3)
    assert not node.ready and node._state_machine.current_state[1] == 'unconfigured'
    Bus(ros, ctrl).publish_linear_model()
    ros.spin_until(lambda: node.ready, 5.0, 'active after the model arrived')
    assert node._state_machine.current_state[1] == 'active'


def test_an_implausible_linear_model_is_rejected_and_the_node_waits(ros, ctrl):
    node = wheel_node(ros, ctrl, 'rear_right')
    bus = Bus(ros, ctrl)
    lm = ctrl.lm
    for topic, msg in linear_model_msgs(lm.A_d * 3.0, lm.B_d, lm.x_ss, lm.u_ss, lm.Ts).items():
        bus.lm_pubs[topic].publish(msg)
    ros.spin_until(lambda: node.rejected_models == 1, 5.0, 'model rejected')
    assert not node.ready
    bus.publish_linear_model()               # the real one, later
    ros.spin_until(lambda: node.ready, 5.0, 'active with the plausible model')


def _forged_model_publishers(ros, ctrl, name='forger'):
    """A node not named vehicle_sim publishing a whole model with the sign of B flipped."""
    forger = ros.node(name)
    lm = ctrl.lm
    pubs = linear_model_publishers(forger)
    for topic, msg in linear_model_msgs(lm.A_d, -lm.B_d, lm.x_ss, lm.u_ss, lm.Ts).items():
        pubs[topic].publish(msg)
    return forger


def test_a_forged_linear_model_from_another_node_is_never_designed_on(ros, ctrl):
    """A full forged model (B negated) from a node that is not vehicle_sim, published first:
    refused by its endpoint and reported (ERROR naming it, with its GID), while the genuine
    model from the pinned vehicle_sim endpoint is designed on, the forger still there."""
    node = wheel_node(ros, ctrl, 'rear_right')
    forger = _forged_model_publishers(ros, ctrl)
    ros.spin_until(lambda: node.guard.refused >= 5, 5.0, 'the forged model refused')
    assert node.ctrl is None and node.level() == ERROR
    bus = Bus(ros, ctrl)
    bus.publish_linear_model()
    ros.spin_until(lambda: node.ready, 5.0, 'active with the real model, the forger present')
    np.testing.assert_array_equal(node.ctrl.lm.B_d, ctrl.lm.B_d)
    assert any('/forger (gid ' in n for names in node.guard.foreign.values() for n in names)
    diag = node.guard.status_values()
    assert '/forger (gid ' in diag['foreign_publishers'] and int(diag['refused_messages']) >= 5
    assert node.guard.pinned(ifc.TOPIC_LM_B) == {
        '/vehicle_sim': gid_hex(graph_gid(node, ifc.TOPIC_LM_B, 'vehicle_sim'))}
    ros.remove(forger)
    ros.spin_until(lambda: not node.guard.foreign, 6.0, 'the forger gone (graph refresh)')


def graph_gid(node, topic: str, writer: str) -> bytes:
    """The endpoint GID the graph lists for ``writer``'s publisher on ``topic``."""
    (info,) = [i for i in node.get_publishers_info_by_topic(topic) if i.node_name == writer]
    return bytes(info.endpoint_gid)


def test_a_foreign_state_publisher_is_refused_and_the_genuine_sample_used(ros, bus, ctrl):
    """A rogue on /vehicle/velocity publishing the next sample's stamp with another speed just
    before the simulator: its message is refused by endpoint (ERROR naming it), the genuine
    one is used: the command is the one of the genuine state, and no sample is lost."""
    node = wheel_node(ros, ctrl, 'front_left')
    bus.connect([node])
    effort = np.array(ctrl.lm.u_ss)
    step = reference(ctrl, DnCMPC(ctrl.design))
    got = bus.step(measured(ctrl, 0), effort, TS_NS, ['front_left'])
    assert got[0] == pytest.approx(step(measured(ctrl, 0), effort)[0], abs=1e-9)
    rogue = ros.node('rogue_estimator')
    pub = rogue.create_publisher(TwistStamped, ifc.TOPIC_VELOCITY, SAMPLE_QOS)
    ros.spin_until(lambda: pub.get_subscription_count() >= 1, 5.0, 'rogue matched')
    for k in (1, 2, 3):
        forged = TwistStamped()
        forged.header.stamp = time_msg((k + 1) * TS_NS)
        forged.twist.linear.x = 30.0
        pub.publish(forged)
        x = measured(ctrl, k)
        got = bus.step(x, effort, (k + 1) * TS_NS, ['front_left'])
        assert got[0] == pytest.approx(step(x, effort)[0], abs=1e-9)
    ros.spin_until(lambda: '/rogue_estimator' in bus.diag.get(
        'wheel_controller/front_left', {}).get('foreign_publishers', ''), 5.0,
        'foreign writer reported')
    d = bus.diag['wheel_controller/front_left']
    assert '(gid ' in d['foreign_publishers'] and int(d['refused_messages']) >= 1
    assert node.guard.refused_on(ifc.TOPIC_VELOCITY) == 3
    assert d['message'].startswith('foreign publisher on /vehicle/velocity')
    assert node.gate.counters()['duplicates'] == 0   # the genuine messages never came second
    ros.remove(rogue)
    ros.spin_until(lambda: not node.guard.foreign, 6.0, 'the rogue gone')


def test_a_plan_from_a_node_that_is_not_the_peer_is_refused(ros, bus, ctrl):
    """A rogue on front_right's plan topic: front_left refuses every plan there, so its round
    waits for the peer in vain and degrades to the D&C plan (never uses the forged plan)."""
    node = wheel_node(ros, ctrl, 'front_left', mode='coop', iterations=2, peer_timeout=0.3)
    bus.connect([node])
    rogue = ros.node('rogue_planner')
    pub = rogue.create_publisher(JointTrajectory, ifc.plan_topic('front_right'), SAMPLE_QOS)
    ros.spin_until(lambda: pub.get_subscription_count() >= 1, 5.0, 'rogue matched')
    x, effort = measured(ctrl, 1), np.array(ctrl.lm.u_ss)
    bus.publish(x, effort, TS_NS)
    pub.publish(plan_msg('front_right', TS_NS, 0, [399.0] * 8, TS_NS))
    ros.spin_until(lambda: bus.n_cmds(['front_left']) == [1], 5.0, 'degraded command')
    expected = reference(ctrl, DnCMPC(ctrl.design))(x, effort)[0]
    assert bus.cmds['front_left'][0] == pytest.approx(expected, abs=1e-9)
    assert node.core.degraded_samples == 1
    assert node.guard.refused_on(node.plan_subscriptions[1].topic_name) >= 1
    assert node.level() == ERROR


@pytest.mark.parametrize('attribution', ['value_optimal', 'kalman'])
def test_four_dnc_nodes_equal_dnc_mpc_one_command_per_sample(ros, bus, ctrl, attribution):
    nodes = [wheel_node(ros, ctrl, w, attribution=attribution) for w in ifc.WHEELS]
    bus.connect(nodes)
    worst, cmds = run_lockstep(bus, ctrl, reference(ctrl, DnCMPC(ctrl.design), attribution),
                               len(DEVIATIONS))
    ros.spin_for(0.3)                       # nothing else comes
    assert bus.n_cmds() == [len(DEVIATIONS)] * 4
    assert all(st == [(k + 1) * TS_NS for k in range(len(DEVIATIONS))]
               for st in bus.cmd_stamps.values())        # each command names its sample
    assert worst <= 1e-9
    assert all(abs(c) <= LIMIT for c in bus.all_commands())
    assert {nd.last_result.status for nd in nodes} <= {
        'solved', 'solved (unconstrained optimum feasible)'}
    for nd in nodes:
        nd.publish_diagnostics(force=True)
    ros.spin_until(lambda: bus.diag.get('wheel_controller/front_left', {}).get(
        'commands_sent') == str(len(DEVIATIONS)), 5.0, 'diagnostics')
    diag = bus.diag['wheel_controller/front_left']
    assert diag['mode'] == 'dnc' and diag['fallbacks'] == '0' and diag['state'] == 'active'
    assert diag['hardware_id'] == 'front_left_wheel_motor'
    assert float(diag['solve_time_median_ms']) >= 0 and diag['plant_lost'] == 'false'
    record_times('dnc (per wheel node)', nodes)


def test_diagnostics_are_rate_limited_not_per_sample(ros, bus, ctrl):
    node = wheel_node(ros, ctrl, 'front_left', diagnostics_period=5.0)
    bus.connect([node])
    ros.spin_for(0.2)
    before = len(bus.diag_log)
    effort = np.array(ctrl.lm.u_ss)
    for k in range(8):
        bus.step(measured(ctrl, k), effort, (k + 1) * TS_NS, ['front_left'])
    ros.spin_for(0.2)
    assert len(bus.diag_log) - before <= 1     # 8 samples, at most one status (level change)
    assert node.publish_diagnostics(force=True) is None
    ros.spin_until(lambda: len(bus.diag_log) > before, 5.0, 'forced status')
    name, _ = bus.diag_log[-1]
    assert name == 'wheel_controller/front_left'


def test_samples_are_paired_by_stamp_under_duplicates_replays_and_floods(ros, bus, ctrl):
    node = wheel_node(ros, ctrl, 'front_right')
    bus.connect([node])
    ref = reference(ctrl, DnCMPC(ctrl.design))
    xa, xb = measured(ctrl, 1), measured(ctrl, 2)
    effort = np.array(ctrl.lm.u_ss)
    bus.publish(xa, effort, TS_NS, topics=('v', 'beta', 'r'))     # wheel_states delayed
    bus.publish(xb, effort, 2 * TS_NS, topics=('v', 'beta'))      # the next sample begins
    bus.publish(xa, effort, TS_NS, topics=('v',), clock=False)    # V of a again, the same
    ros.spin_until(lambda: node.gate.duplicates == 1, 5.0, 'duplicate counted')
    assert bus.n_cmds(['front_right']) == [0]
    bus.publish(xa, effort, TS_NS, topics=('ws',), clock=False)    # a completes: xa exactly
    ros.spin_until(lambda: bus.n_cmds(['front_right']) == [1], 5.0, 'command of a')
    assert bus.cmds['front_right'][0] == pytest.approx(ref(xa, effort)[1], abs=1e-9)
    bus.publish(xa, effort, TS_NS, clock=False)                    # a replayed whole
    ros.spin_until(lambda: node.gate.stale == 4, 5.0, 'replay ignored')
    for _ in range(8):                                            # a flood of future stamps
        bus.publish(xb, effort, 60 * TS_NS, topics=('v',), clock=False)
    bus.publish(xb, effort, 2 * TS_NS, topics=('r', 'ws'), clock=False)   # b completes
    ros.spin_until(lambda: bus.n_cmds(['front_right']) == [2], 5.0, 'command of b')
    ros.spin_for(0.3)
    assert bus.n_cmds(['front_right']) == [2]
    assert bus.cmd_stamps['front_right'] == [TS_NS, 2 * TS_NS]
    assert bus.cmds['front_right'][1] == pytest.approx(ref(xb, effort)[1], abs=1e-9)
    assert node.gate.stale == 4 and node.gate.future == 8 and node.gate.duplicates == 1


def test_a_different_second_message_for_a_stamp_is_a_conflict_answered_as_missing(
        ros, bus, ctrl):
    """V of sample a twice with different values from the pinned writer: an integrity
    conflict (ERROR, counted); a is answered as a missing sample (the held command), never
    with the first V; the next sample is normal."""
    node = wheel_node(ros, ctrl, 'front_left')
    bus.connect([node])
    ref = reference(ctrl, DnCMPC(ctrl.design))
    x0, xa, xb = measured(ctrl, 0), measured(ctrl, 1), measured(ctrl, 2)
    effort = np.array(ctrl.lm.u_ss)
    bus.step(x0, effort, TS_NS, ['front_left'])
    core = WheelControllerCore(ctrl, 'front_left', 'dnc')     # the node's rules, offline
    core.step(sample_of(x0, effort, TS_NS))
    held = core.hold(Sample(index=1, stamp_ns=2 * TS_NS, rejected=('x',))).commands[0]
    bus.publish(xa, effort, 2 * TS_NS, topics=('v', 'beta', 'r'))
    bus.publish(xa + 0.5, effort, 2 * TS_NS, topics=('v',), clock=False)   # V differs
    ros.spin_until(lambda: node.gate.conflicts == 1, 5.0, 'conflict counted')
    bus.publish(xa, effort, 2 * TS_NS, topics=('ws',), clock=False)
    ros.spin_until(lambda: bus.n_cmds(['front_left']) == [2], 5.0, 'a answered')
    assert bus.cmds['front_left'][1] == pytest.approx(held, abs=1e-9)
    assert bus.cmds['front_left'][1] != pytest.approx(ref(xa, effort)[0], abs=1e-6)
    assert node.gate.counters()['input_conflicts'] == 1
    got = bus.step(xb, effort, 3 * TS_NS, ['front_left'])
    assert np.isfinite(got[0]) and bus.cmd_stamps['front_left'][-1] == 3 * TS_NS


def test_a_lost_message_never_pairs_with_the_next_sample(ros, bus, ctrl):
    node = wheel_node(ros, ctrl, 'rear_right')
    bus.connect([node])
    xa, xb = measured(ctrl, 1), measured(ctrl, 2)
    effort = np.array(ctrl.lm.u_ss)
    bus.publish(xa, effort, TS_NS, topics=('beta', 'r', 'ws'))  # sample a's V is lost
    bus.publish(xb, effort, 2 * TS_NS)                          # V, beta, r, ws of sample b
    ros.spin_until(lambda: bus.n_cmds(['rear_right']) == [1], 5.0, 'one command')
    expected = reference(ctrl, DnCMPC(ctrl.design))(xb, effort)[3]
    assert bus.cmds['rear_right'][0] == pytest.approx(expected, abs=1e-9)
    assert node.gate.incomplete == 1 and bus.cmd_stamps['rear_right'] == [2 * TS_NS]


def test_a_rejected_member_costs_its_own_sample_only(ros, bus, ctrl):
    node = wheel_node(ros, ctrl, 'rear_left')
    bus.connect([node])
    core = WheelControllerCore(ctrl, 'rear_left', 'dnc')     # the in-process reference
    effort = np.array(ctrl.lm.u_ss)
    x0 = measured(ctrl, 0)
    (c0,) = bus.step(x0, effort, TS_NS, ['rear_left'])
    assert c0 == pytest.approx(core.step(sample_of(x0, effort, TS_NS)).commands[0], abs=1e-9)
    bad = [(np.r_[math.nan, x0[1:]], effort, ifc.WHEELS),             # NaN velocity
           (np.r_[1e300, x0[1:]], effort, ifc.WHEELS),                # absurd velocity
           (np.r_[x0[:2], math.inf, x0[3:]], effort, ifc.WHEELS),     # inf yaw rate
           (np.r_[x0[:1], 3.0, x0[2:]], effort, ifc.WHEELS),          # sideslip 172 deg
           (np.r_[x0[:4], -math.inf, x0[5:]], effort, ifc.WHEELS),    # inf wheel speed
           (x0, np.r_[effort[:3], math.nan], ifc.WHEELS),             # NaN effort
           (x0, effort, tuple(reversed(ifc.WHEELS)))]                 # wrong joint order
    for i, (x, e, names) in enumerate(bad):
        stamp = (i + 2) * TS_NS
        before = bus.n_cmds(['rear_left'])[0]
        bus.publish(x, e, stamp, names=names)
        ros.spin_until(lambda b=before: bus.n_cmds(['rear_left'])[0] == b + 1, 5.0, 'answered')
        expected = core.hold(Sample(index=0, stamp_ns=stamp, rejected=('x',))).commands[0]
        assert bus.cmds['rear_left'][-1] == pytest.approx(expected, abs=1e-9)
        assert bus.cmd_stamps['rear_left'][-1] == stamp           # that sample, answered
        assert node.gate.rejected_inputs == i + 1
        assert node.last_result.held
        assert node.last_result.status.startswith('shifted previous plan: rejected input')
    assert 'vehicle/wheel_states: name must be' in node.last_result.status
    x2 = measured(ctrl, 2)                   # a valid sample solves again
    (c2,) = bus.step(x2, effort, 20 * TS_NS, ['rear_left'])
    assert c2 == pytest.approx(core.step(sample_of(x2, effort, 20 * TS_NS)).commands[0],
                               abs=1e-9)
    assert all(math.isfinite(c) and abs(c) <= LIMIT for c in bus.all_commands())
    node.publish_diagnostics(force=True)
    ros.spin_until(lambda: bus.diag.get('wheel_controller/rear_left', {})
                   .get('rejected_inputs') == str(len(bad)), 5.0, 'rejections reported')


def test_held_past_the_bound_ramps_to_the_equal_split_until_inputs_are_valid(ros, bus, ctrl):
    """Rejected inputs sample after sample: held for max_hold_samples, then the commands ramp
    from the last one sent to the mean of the torques applied at the last valid sample (ERROR,
    diagnostics); the first valid sample is solved again as if nothing had happened."""
    node = wheel_node(ros, ctrl, 'front_right', max_hold_samples=2, safe_ramp_samples=3)
    bus.connect([node])
    core = WheelControllerCore(ctrl, 'front_right', 'dnc')     # the in-process reference
    effort = np.array(ctrl.lm.u_ss) + np.array([30.0, -20.0, 10.0, 40.0])
    split = float(np.mean(effort))
    x0 = measured(ctrl, 0)
    (c0,) = bus.step(x0, effort, TS_NS, ['front_right'])
    assert c0 == pytest.approx(core.step(sample_of(x0, effort, TS_NS)).commands[0], abs=1e-9)
    nan_v = np.r_[math.nan, x0[1:]]
    sent = []
    for k in range(2, 8):
        (c,) = bus.step(nan_v, effort, k * TS_NS, ['front_right'])
        sent.append(c)
    held = [core.hold(Sample(index=0, stamp_ns=k * TS_NS, rejected=('x',))).commands[0]
            for k in range(2, 4)]
    start = held[-1]
    ramp = [start + min(1.0, i / 3) * (split - start) for i in range(1, 5)]
    np.testing.assert_allclose(sent, held + ramp, rtol=0, atol=1e-9)
    assert node.last_result.status.startswith('safe state: ramping to the equal split')
    node.publish_diagnostics(force=True)
    ros.spin_until(lambda: bus.diag.get('wheel_controller/front_right', {})
                   .get('safe_state_samples') == '4', 5.0, 'safe state reported')
    d = bus.diag['wheel_controller/front_right']
    assert d['safe_state'] == 'true' and d['safe_state_entries'] == '1'
    assert node.level() == ERROR
    for k in range(8, 12):       # the reference holds as the node's core did
        core.hold(Sample(index=0, stamp_ns=k * TS_NS, rejected=('x',)))
    x2 = measured(ctrl, 2)
    (c2,) = bus.step(x2, effort, 12 * TS_NS, ['front_right'])
    assert not node.safety.active and node.level() != ERROR
    assert c2 == pytest.approx(core.step(sample_of(x2, effort, 12 * TS_NS)).commands[0],
                               abs=1e-9)


def test_the_centralized_safe_state_commands_the_equal_split(ros, bus, ctrl):
    node = ros.add(CentralizedControllerNode(
        controller=ctrl, context=ros.context,
        parameter_overrides=[Parameter('max_hold_samples', value=1),
                             Parameter('safe_ramp_samples', value=1)]))
    bus.connect([node])
    effort = np.array(ctrl.lm.u_ss) + np.array([-30.0, 10.0, 0.0, -20.0])
    bus.step(measured(ctrl, 0), effort, TS_NS)
    bad = np.r_[measured(ctrl, 0)[:2], math.inf, measured(ctrl, 0)[3:]]
    bus.step(bad, effort, 2 * TS_NS)                     # held
    cmds = bus.step(bad, effort, 3 * TS_NS)              # past the bound: the split at once
    np.testing.assert_allclose(cmds, [np.mean(effort)] * 4, rtol=0, atol=1e-9)


@pytest.mark.parametrize('name, value', [('max_hold_samples', 0), ('safe_ramp_samples', -3)])
def test_a_bound_below_one_is_refused_naming_the_parameter(ros, ctrl, name, value):
    with pytest.raises(ValueError, match=name.replace('safe_', '') + ' must be an integer'):
        wheel_node(ros, ctrl, 'rear_right', **{name: value})


def test_commands_stay_within_the_torque_limit(ros, bus, ctrl):
    nodes = [wheel_node(ros, ctrl, w) for w in ifc.WHEELS]
    bus.connect(nodes)
    effort = np.array(ctrl.lm.u_ss)
    for k, scale in enumerate((5.0, -5.0, 20.0)):   # far outside the design region
        x = ctrl.lm.x_ss + scale * DEVIATIONS[2]
        effort = bus.step(x, effort, (k + 1) * TS_NS)
    cmds = bus.all_commands()
    assert len(cmds) == 12 and all(math.isfinite(c) and abs(c) <= LIMIT for c in cmds)


def test_plant_loss_is_reported_and_the_node_resumes(ros, bus, ctrl):
    node = wheel_node(ros, ctrl, 'front_left', plant_timeout=0.3)
    bus.connect([node])
    effort = np.array(ctrl.lm.u_ss)
    bus.step(measured(ctrl, 0), effort, TS_NS, ['front_left'])
    ros.spin_until(lambda: node.plant_lost, 3.0, 'plant lost')
    ros.spin_until(lambda: bus.diag.get('wheel_controller/front_left', {}).get(
        'plant_lost') == 'true', 3.0, 'loss reported')
    assert bus.diag['wheel_controller/front_left']['message'].startswith('plant lost')
    bus.step(measured(ctrl, 1), effort, 2 * TS_NS, ['front_left'])
    assert not node.plant_lost and node.plant_losses == 1


def test_a_different_model_after_configure_is_reported_not_ignored(ros, bus, ctrl):
    """A restarted simulator with another linear model: the node keeps its design (it cannot
    swap it mid-run) and says so at ERROR until the designed model is published again."""
    node = wheel_node(ros, ctrl, 'rear_left')
    bus.connect([node])
    lm = ctrl.lm
    bus.lm_pubs[ifc.TOPIC_LM_B].publish(array_to_msg(lm.B_d * 1.1, ('state', 'input')))
    ros.spin_until(lambda: node.model_mismatch, 5.0, 'mismatch noticed')
    assert node.level() == ERROR and node.ready
    ros.spin_until(lambda: 'differs' in bus.diag.get('wheel_controller/rear_left', {}).get(
        'message', ''), 3.0, 'mismatch reported')
    assert bus.diag['wheel_controller/rear_left']['model_mismatch'] == ifc.TOPIC_LM_B
    bus.publish_linear_model()
    ros.spin_until(lambda: not node.model_mismatch, 5.0, 'the designed model again')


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
    assert node.core.degraded_samples == 1 and node.last_result.iterations == 0
    assert 'degraded' in node.last_result.status and 'front_right' in node.last_result.status
    assert [key for key, _ in bus.plans['front_left']] == [(TS_NS, 0)]   # initial plan out


def test_realtime_deadline_applies_the_best_plan_so_far(ros, bus, ctrl):
    """No peer answers: at the deadline the D&C plan (round 0) goes out, stamped."""
    node = wheel_node(ros, ctrl, 'front_left', mode='dnc_iter', iterations=5,
                      timing='realtime', deadline_fraction=0.5)
    bus.connect([node])
    x, effort = measured(ctrl, 1), np.array(ctrl.lm.u_ss)
    bus.publish(x, effort, TS_NS)
    t = ros.spin_until(lambda: bus.n_cmds(['front_left']) == [1], 5.0, 'command at deadline')
    assert 0.05 - 0.02 <= t <= 0.5           # Ts = 0.1 s, deadline 0.05 s (generous)
    expected = reference(ctrl, DnCMPC(ctrl.design))(x, effort)[0]
    assert bus.cmds['front_left'][0] == pytest.approx(expected, abs=1e-9)
    assert node.last_result.cut and node.core.cut_samples == 1
    assert 'deadline' in node.last_result.status
    # the sample completed none of its 5 iterations: said in /diagnostics
    node.publish_diagnostics(force=True)
    ros.spin_until(lambda: not math.isnan(float(bus.diag.get(
        'wheel_controller/front_left', {}).get('iterations_min', 'nan'))), 5.0,
        'iterations in diagnostics')
    d = bus.diag['wheel_controller/front_left']
    assert (float(d['iterations_median']), float(d['iterations_min'])) == (0.0, 0.0)


@pytest.mark.parametrize('mode', ['dnc_iter', 'coop'])
def test_realtime_without_time_for_a_round_applies_the_dnc_plan_at_once(ros, bus, ctrl, mode):
    """deadline_reserve beyond Ts (as at 100 Hz with the default 14 ms): no round fits, so
    the D&C plan goes out at once (coop too, not its shifted plan), and no plan for the
    peers."""
    node = wheel_node(ros, ctrl, 'front_left', mode=mode, iterations=5,
                      timing='realtime', deadline_reserve=0.2)
    bus.connect([node])
    # the bus hears this node's plans (so "no plan" below is one that was not sent)
    ros.spin_until(lambda: bus.plan_subs[0].get_publisher_count() >= 1, 10.0, 'plan topic')
    x, effort = measured(ctrl, 1), np.array(ctrl.lm.u_ss)
    bus.publish(x, effort, TS_NS)
    t = ros.spin_until(lambda: bus.n_cmds(['front_left']) == [1], 5.0, 'command at once')
    assert t <= 0.04        # not the 0.05 s of the fraction, nor a peer timeout
    expected = reference(ctrl, DnCMPC(ctrl.design))(x, effort)[0]
    assert bus.cmds['front_left'][0] == pytest.approx(expected, abs=1e-9)
    res = node.last_result
    assert res.degraded and res.iterations == 0 and 'deadline passed at arrival' in res.status
    ros.spin_for(0.1)
    assert bus.plans['front_left'] == []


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
        assert nd.iteration_stats.summary() == {'iterations_median': 2.0,
                                                'iterations_min': 2.0}
        assert nd.iteration_stats.count == len(DEVIATIONS)
    keys = [key for key, _ in bus.plans['rear_right']]
    assert keys == [((k + 1) * TS_NS, r) for k in range(len(DEVIATIONS)) for r in range(2)]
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
    bus.publish(np.r_[math.nan, measured(ctrl, 0)[1:]], np.array(ctrl.lm.u_ss), 99 * TS_NS)
    ros.spin_until(lambda: bus.n_cmds() == [len(DEVIATIONS) + 1] * 4, 5.0, 'safe commands')
    assert node.last_result.held and 'shifted previous plan' in node.last_result.status
    assert all(bus.cmd_stamps[w][-1] == 99 * TS_NS for w in ifc.WHEELS)
    assert all(math.isfinite(bus.cmds[w][-1]) and abs(bus.cmds[w][-1]) <= LIMIT
               for w in ifc.WHEELS)
    record_times('centralized', [node])


# ====================================================================== clock, lifecycle, graph
def test_with_use_sim_time_the_future_reference_is_the_pinned_clock(ros, bus, ctrl):
    """use_sim_time:=true (the runner's and the launch file's setting): rclpy's ROS clock
    follows /clock from any writer, so the gate's reference is the node's own /clock
    subscription, pinned to the simulator like the states."""
    node = wheel_node(ros, ctrl, 'front_left', use_sim_time=True)
    bus.connect([node])
    assert node.clock_subscription is not None
    effort = np.array(ctrl.lm.u_ss)
    bus.step(measured(ctrl, 0), effort, TS_NS, ['front_left'])
    ros.spin_until(lambda: node.gate.clock_ns == TS_NS, 5.0, 'sim time')
    assert node.guard.pinned(ifc.TOPIC_CLOCK) == {
        '/vehicle_sim': gid_hex(graph_gid(node, ifc.TOPIC_CLOCK, 'vehicle_sim'))}
    bus.publish(measured(ctrl, 1), effort, 50 * TS_NS, clock=False)      # from the future
    ros.spin_until(lambda: node.gate.future == 4, 5.0, 'future set ignored')
    bus.step(measured(ctrl, 1), effort, 2 * TS_NS, ['front_left'])
    assert bus.cmd_stamps['front_left'] == [TS_NS, 2 * TS_NS]


def test_deactivate_stops_commanding_and_cleanup_is_refused(ros, bus, ctrl):
    node = wheel_node(ros, ctrl, 'front_right')
    bus.connect([node])
    effort = np.array(ctrl.lm.u_ss)
    bus.step(measured(ctrl, 0), effort, TS_NS, ['front_right'])
    assert node.trigger_deactivate() == TransitionCallbackReturn.SUCCESS
    assert not node.ready
    bus.publish(measured(ctrl, 1), effort, 2 * TS_NS)
    ros.spin_for(0.3)
    assert bus.n_cmds(['front_right']) == [1]          # inactive: no command
    assert node.trigger_cleanup() != TransitionCallbackReturn.SUCCESS
    assert node._state_machine.current_state[1] == 'inactive'
    assert node.trigger_activate() == TransitionCallbackReturn.SUCCESS
    bus.step(measured(ctrl, 2), effort, 3 * TS_NS, ['front_right'])
    assert bus.cmd_stamps['front_right'] == [TS_NS, 3 * TS_NS]


def test_a_node_activates_only_once_the_named_subscriber_listens_to_its_commands(ros, bus,
                                                                               ctrl):
    """``wait_for_subscribers``: a (restarted) node that has not discovered the recorder yet
    sees every listed subscription matched; it must still wait for the recorder by name."""
    from geometry_msgs.msg import WrenchStamped
    node = wheel_node(ros, ctrl, 'front_left', wait_for_subscribers='late_recorder',
                      activate_timeout=60.0)
    ros.spin_until(lambda: node.ctrl is not None, 20.0, 'configured')
    ros.spin_for(1.0)
    assert not node.commanding and node.missing_subscribers() == ['late_recorder']
    late = ros.node('late_recorder')
    late.create_subscription(WrenchStamped, ifc.torque_cmd_topic('front_left'),
                             lambda msg: None, SAMPLE_QOS)
    ros.spin_until(lambda: node.commanding, 10.0, 'active once late_recorder subscribes')
    assert node.missing_subscribers() == []


def test_a_restarted_simulator_is_a_new_run_even_when_its_clock_comes_late(ros, bus, ctrl):
    node = wheel_node(ros, ctrl, 'rear_right', mode='dnc_iter', iterations=2,
                      peer_timeout=0.2)
    bus.connect([node])
    effort = np.array(ctrl.lm.u_ss)
    bus.publish(measured(ctrl, 0), effort, 5 * TS_NS)
    ros.spin_until(lambda: bus.n_cmds(['rear_right']) == [1], 5.0, 'sample of the old run')
    # the restarted simulator's sample 0: its states arrive before its /clock
    bus.publish(measured(ctrl, 1), effort, 0, clock=False)
    ros.spin_until(lambda: node.gate.stale == 4, 5.0, 'taken as stale at first')
    bus.pub_clock.publish(Clock(clock=time_msg(0)))
    ros.spin_until(lambda: bus.n_cmds(['rear_right']) == [2], 5.0, 'sample 0 answered')
    assert bus.cmd_stamps['rear_right'] == [5 * TS_NS, 0]
    expected = reference(ctrl, DnCMPC(ctrl.design))(measured(ctrl, 1), effort)[3]
    assert bus.cmds['rear_right'][1] == pytest.approx(expected, abs=1e-9)   # no old plans


def test_renamed_peers_are_the_legitimate_plan_writers(ros, bus, ctrl):
    """With peer_nodes naming renamed controllers, a plan from 'fr_ecu' on front_right's
    topic is used, and one from the default name is refused."""
    names = ['fl_ecu', 'fr_ecu', 'rl_ecu', 'rr_ecu']
    node = wheel_node(ros, ctrl, 'front_left', mode='coop', iterations=2, peer_timeout=5.0,
                      peer_nodes=names)
    bus.connect([node])
    ecu = ros.node('fr_ecu')
    pub = ecu.create_publisher(JointTrajectory, ifc.plan_topic('front_right'), SAMPLE_QOS)
    ros.spin_until(lambda: pub.get_subscription_count() >= 1 and node.guard.settled(), 5.0,
                   'fr_ecu matched')
    bus.publish(measured(ctrl, 1), np.array(ctrl.lm.u_ss), TS_NS)
    pub.publish(plan_msg('front_right', TS_NS, 0, [-150.0] * 8, TS_NS))
    ros.spin_until(lambda: node.buffer.complete(TS_NS, 0) is not None or
                   1 in node.last_plan_at, 5.0, 'the plan taken')
    assert node.guard.refused == 0
    with pytest.raises(ValueError, match="'peer_nodes' must name 4 nodes"):
        WheelControllerNode('rear_left', controller=ctrl, context=ros.context,
                            parameter_overrides=[Parameter('peer_nodes', value=['a', 'b'])])


def test_best_effort_state_subscriptions_accept_a_best_effort_publisher(ros, ctrl):
    """A state estimator publishing with the sensor-data QoS (best effort) matches only with
    state_reliability:=best_effort (the default, reliable, node never matches it)."""
    from rclpy.qos import qos_profile_sensor_data
    reliable = wheel_node(ros, ctrl, 'front_left')
    node = wheel_node(ros, ctrl, 'front_right', state_reliability='best_effort')
    est = ros.node('vehicle_sim')
    publish_linear_model(linear_model_publishers(est), ctrl.lm)
    ros.spin_until(lambda: node.ready and reliable.ready, 5.0, 'active')
    pub = est.create_publisher(TwistStamped, ifc.TOPIC_VELOCITY, qos_profile_sensor_data)
    ros.spin_until(lambda: pub.get_subscription_count() == 1, 5.0, 'best effort matched')
    ros.spin_for(0.3)
    assert pub.get_subscription_count() == 1        # the reliable node never matches it
    with pytest.raises(ValueError, match="'state_reliability' must be"):
        wheel_node(ros, ctrl, 'rear_left', state_reliability='sometimes')
