"""The vehicle simulator: :class:`SimulatorCore` unit tests, the node in process, the executable.

The in-process tests share one simulator node (building the CasADi model, the steady state
and the plant takes a while) on one executor with a probe node that records every contract
topic and publishes the four torque commands. The tests run in file order on that node and
each works on the samples it produces itself (counter checks are differences). The node is a
class fixture, torn down before the child-process tests, so that its probe's command
publishers cannot stand in for their controller.
"""
from __future__ import annotations

import math
import signal
import statistics
import time

import numpy as np
import pytest
import yaml
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from rclpy.parameter import Parameter
from geometry_msgs.msg import TwistStamped, Vector3Stamped, WrenchStamped
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray

from dnc_mpc_ros import interface as ifc
from dnc_mpc_ros.recording.bags import message_class
from dnc_mpc_ros.ros_common.messages import (
    LATCHED_QOS,
    SAMPLE_QOS,
    command_msg,
    labels_of,
    msg_to_array,
)
from ros_helpers import REPO_ROOT, NodeProcess, RosHarness, RosoutLog
from vehicle_sim.scenario import load_scenario, scenario_from_mapping
from vehicle_sim.simulator import (
    CMD_CLAMPED,
    CMD_CONFLICT,
    CMD_OK,
    CMD_REJECTED,
    CMD_STALE,
    SimulatorCore,
    SimulatorError,
)

TS = 0.1                      # s
TS_NS = 100_000_000           # ns
FL, FR, RL, RR = ifc.WHEELS
LONG_TIMEOUT = 30.0           # s: command_timeout of the shared node outside the timeout test
PARAMS_FILE = REPO_ROOT / 'config' / 'vehicle_sim.yaml'


def _short_scenario(duration: float = 0.3, **offset: float):
    return scenario_from_mapping({'name': 'short', 'duration': duration,
                                  'initial_offset': offset})


# ============================================================================ SimulatorCore
@pytest.fixture(scope='module')
def core_at_ss() -> SimulatorCore:
    """A 3-sample run started at the steady state (read-only use: build fresh ones to step)."""
    return SimulatorCore(scenario=_short_scenario())


def test_core_starts_at_the_scenario_state_with_u_ss_held(core_at_ss):
    core = SimulatorCore(scenario='cornering')
    lm = core.linear_model()
    assert core.linear_model() is lm                      # computed once
    assert lm.A_d.shape == (7, 7) and lm.B_d.shape == (7, 4) and lm.Ts == TS
    out = core.outputs()
    assert out.k == 0 and out.sim_time == 0.0 and out.sim_time_ns == 0
    x0 = load_scenario('cornering').initial_state(lm.x_ss)
    assert out.V == pytest.approx(lm.x_ss[0] - 1.0) == pytest.approx(x0[0])
    assert out.beta == pytest.approx(lm.x_ss[1] + math.radians(2.0))
    assert out.yaw_rate == pytest.approx(lm.x_ss[2] + math.radians(-5.0))
    np.testing.assert_allclose(out.wheel_speeds, x0[3:])
    np.testing.assert_allclose(out.applied_torques, lm.u_ss)   # the default command
    assert core.n_samples == 60 and not core.done


def test_core_without_commands_holds_u_ss_and_counts_timeouts():
    core = SimulatorCore(scenario=_short_scenario())
    u_ss = core.linear_model().u_ss
    out = core.advance()                     # nobody sent anything: u_ss held, 4 timeouts
    np.testing.assert_allclose(out.applied_torques, u_ss)
    np.testing.assert_allclose(core.x, core.linear_model().x_ss, atol=1e-7)  # equilibrium
    assert core.timeouts == dict.fromkeys(ifc.WHEELS, 1)
    assert core.last_events.timed_out == ifc.WHEELS


def test_core_missing_command_holds_that_wheels_previous_one():
    core = SimulatorCore(scenario=_short_scenario())
    for w, u in zip(ifc.WHEELS, (-200.0, -230.0, 340.0, 350.0)):
        assert core.accept_command(w, u, 0) == CMD_OK
    assert core.all_commands_in()
    core.advance()
    for w, u in zip((FL, FR, RL), (-100.0, -110.0, 300.0)):
        core.accept_command(w, u, 1)
    assert core.missing_commands() == (RR,) and not core.all_commands_in()
    out = core.advance()
    np.testing.assert_allclose(out.applied_torques, [-100.0, -110.0, 300.0, 350.0])
    assert core.timeouts == {FL: 0, FR: 0, RL: 0, RR: 1}
    assert core.last_events.timed_out == (RR,)


def test_two_different_commands_for_one_sample_are_a_conflict_and_the_wheel_held():
    core = SimulatorCore(scenario=_short_scenario())
    u_ss = np.array(core.linear_model().u_ss)
    assert core.accept_command(FL, 100.0, 0) == CMD_OK
    assert core.accept_command(FL, 100.0, 0) == CMD_OK            # the same again: no change
    assert core.accept_command(FR, 50.0, 0) == CMD_OK
    assert core.accept_command(FR, 60.0, 0) == CMD_CONFLICT       # different: held
    assert core.accept_command(FR, 50.0, 0) == CMD_CONFLICT       # nothing after it counts
    assert core.conflicted_now() == (FR,) and core.first_command(FR) == 50.0
    for w in (RL, RR):
        core.accept_command(w, 10.0, 0)
    out = core.advance()
    np.testing.assert_allclose(out.applied_torques, [100.0, u_ss[1], 10.0, 10.0])
    assert core.conflicts == {FL: 0, FR: 1, RL: 0, RR: 0}
    assert core.last_events.conflicted == (FR,) and core.last_events.timed_out == ()
    assert core.counters()['conflicts'][FR] == 1 and core.conflicted_now() == ()
    assert core.accept_command(FR, 70.0, 1) == CMD_OK             # the next sample: normal
    assert core.accept_command(FR, 1e4, 1) == CMD_CONFLICT        # clamped or not: differs


def test_core_clamps_to_the_torque_limit():
    core = SimulatorCore(scenario=_short_scenario(), torque_limit=400.0)
    assert core.accept_command(FL, 1e4, 0) == CMD_CLAMPED
    assert core.accept_command(FR, -1e4, 0) == CMD_CLAMPED
    assert core.accept_command(RL, 400.0, 0) == CMD_OK      # on the limit: not clamped
    assert core.accept_command(RR, 0.0, 0) == CMD_OK
    out = core.advance()
    np.testing.assert_allclose(out.applied_torques, [400.0, -400.0, 400.0, 0.0])
    assert core.clamped == {FL: 1, FR: 1, RL: 0, RR: 0}
    assert core.last_events.clamped == (FL, FR) and core.last_events.timed_out == ()


@pytest.mark.parametrize('bad', [math.nan, math.inf, -math.inf])
def test_core_rejects_non_finite_and_holds(bad):
    core = SimulatorCore(scenario=_short_scenario())
    u_ss = np.array(core.linear_model().u_ss)
    assert core.accept_command(FL, bad, 0) == CMD_REJECTED
    assert FL not in core.missing_commands()     # it answered: lock-step need not wait for it
    for w in (FR, RL, RR):
        core.accept_command(w, 10.0, 0)
    out = core.advance()
    assert out.applied_torques[0] == u_ss[0] and core.rejected[FL] == 1
    assert core.timeouts[FL] == 0 and core.last_events.rejected == (FL,)
    # a finite command earlier in the same sample is kept
    core.accept_command(FL, 50.0, 1)
    core.accept_command(FL, bad, 1)
    for w in (FR, RL, RR):
        core.accept_command(w, 10.0, 1)
    assert core.advance().applied_torques[0] == 50.0 and core.rejected[FL] == 2


def test_core_stale_future_and_unknown_commands():
    core = SimulatorCore(scenario=_short_scenario())
    core.advance()
    assert core.accept_command(FL, 1.0, 0) == CMD_STALE
    assert core.missing_commands() == ifc.WHEELS
    with pytest.raises(SimulatorError, match='sample 2'):
        core.accept_command(FL, 1.0, 2)
    with pytest.raises(ValueError, match='left_front'):
        core.accept_command('left_front', 1.0, 1)


def test_core_done_after_the_scenario_duration():
    core = SimulatorCore(scenario=_short_scenario(duration=0.3, V=-0.5))
    stamps = [core.outputs().sim_time_ns]
    while not core.done:
        stamps.append(core.advance().sim_time_ns)
    assert core.k == 3 and stamps == [0, TS_NS, 2 * TS_NS, 3 * TS_NS]
    assert core.sim_time == pytest.approx(0.3)
    with pytest.raises(SimulatorError, match='ended at sample 3'):
        core.advance()


def test_core_plant_failure_leaves_the_sample_untouched(monkeypatch):
    from vehicle_sim.plant import PlantError
    core = SimulatorCore(scenario=_short_scenario())
    x0 = core.x.copy()
    core.accept_command(FL, 5.0, 0)

    def fail(*args):
        raise PlantError('integrator failed')
    monkeypatch.setattr(core.plant, 'step', fail)
    with pytest.raises(PlantError):
        core.advance()
    assert core.k == 0 and np.array_equal(core.x, x0) and core.timeouts[FR] == 0
    assert core.missing_commands() == (FR, RL, RR)      # the commands for sample 0 are kept


def test_core_rejects_bad_settings():
    with pytest.raises(ValueError, match='Ts'):
        SimulatorCore(scenario=_short_scenario(), Ts=0.0)
    with pytest.raises(ValueError, match='torque_limit'):
        SimulatorCore(scenario=_short_scenario(), torque_limit=math.nan)
    with pytest.raises(ValueError, match='cvodes'):
        SimulatorCore(scenario=_short_scenario(), method='rk4')


def test_params_file_matches_the_node_defaults():
    from vehicle_sim.node import PARAMETERS
    doc = yaml.safe_load(PARAMS_FILE.read_text(encoding='utf-8'))
    values = doc['/**']['ros__parameters']   # applies under any namespace
    assert values == {name: default for name, (default, _) in PARAMETERS.items()}


# ============================================================================ node in process
class Probe:
    """Records every contract topic of the simulator and publishes the four torque commands."""

    def __init__(self, ros: RosHarness, command_publishers: bool = True) -> None:
        self.ros = ros
        self.node = ros.node('sim_probe')
        self.msgs: dict[str, list] = {}
        self.arrivals: list[float] = []        # monotonic s of each wheel_states message
        self.auto_command: list[float] | None = None   # answer every sample at once with this
        for topic, mtype in ((ifc.TOPIC_CLOCK, Clock), (ifc.TOPIC_VELOCITY, TwistStamped),
                             (ifc.TOPIC_SIDESLIP, Vector3Stamped),
                             (ifc.TOPIC_YAW_RATE, TwistStamped),
                             (ifc.TOPIC_WHEEL_STATES, JointState)):
            self.msgs[topic] = []
            self.node.create_subscription(mtype, topic, self._recorder(topic), SAMPLE_QOS)
        self.subs = list(self.node.subscriptions)
        self.diags: list[DiagnosticArray] = []
        self.node.create_subscription(DiagnosticArray, ifc.TOPIC_DIAGNOSTICS, self.diags.append,
                                      SAMPLE_QOS)
        self.cmd_pubs: dict = {}
        if command_publishers:
            self.create_command_publishers()

    def create_command_publishers(self) -> None:
        """The four torque-command publishers (a lock-step simulator waits for them)."""
        self.cmd_pubs = {w: self.node.create_publisher(WrenchStamped, ifc.torque_cmd_topic(w),
                                                       SAMPLE_QOS) for w in ifc.WHEELS}

    def subscriptions_matched(self) -> bool:
        """Every recording subscription has found its publisher (DDS discovery, our side)."""
        return all(sub.get_publisher_count() > 0 for sub in self.subs)

    def _recorder(self, topic: str):
        def record(msg) -> None:
            self.msgs[topic].append(msg)
            if topic == ifc.TOPIC_WHEEL_STATES:
                self.arrivals.append(time.monotonic())
                if self.auto_command is not None:
                    self.command(dict(zip(ifc.WHEELS, self.auto_command)))
        return record

    @property
    def wheel_states(self) -> list[JointState]:
        return self.msgs[ifc.TOPIC_WHEEL_STATES]

    @property
    def n_samples(self) -> int:
        """Samples received on every per-sample topic."""
        return min(len(v) for v in self.msgs.values())

    def wait_samples(self, n: int, timeout: float = 5.0) -> float:
        return self.ros.spin_until(lambda: self.n_samples >= n, timeout,
                                   what=f'{n} samples on every topic')

    def command(self, torques: dict[str, float], stamp_ns: int | None = None) -> None:
        """Publish commands stamped for ``stamp_ns`` (default: the latest sample)."""
        if stamp_ns is None:
            stamp_ns = _stamp_ns(self.wheel_states[-1].header.stamp)
        for wheel, value in torques.items():
            self.cmd_pubs[wheel].publish(command_msg(wheel, stamp_ns, float(value)))

    def step(self, torques: list[float], timeout: float = 5.0) -> JointState:
        """Answer the current sample with ``torques`` (WHEELS order); return the next state."""
        n = self.n_samples
        self.command(dict(zip(ifc.WHEELS, torques)))
        self.wait_samples(n + 1, timeout)
        return self.wheel_states[n]

    def diag(self, node) -> tuple[DiagnosticStatus, dict[str, str]]:
        """Ask ``node`` for a status now and return it."""
        n = len(self.diags)
        node.publish_diagnostics(force=True)
        self.ros.spin_until(lambda: len(self.diags) > n, 5.0, what='a diagnostics status')
        (status,) = self.diags[-1].status
        return status, {kv.key: kv.value for kv in status.values}


class Rig:
    def __init__(self, ros: RosHarness, probe: Probe, node) -> None:
        self.ros, self.probe, self.node = ros, probe, node


def _stamp_ns(stamp) -> int:
    return stamp.sec * 1_000_000_000 + stamp.nanosec


@pytest.fixture(scope='class')
def rig():
    from vehicle_sim.node import VehicleSimNode
    with RosHarness() as ros:
        probe = Probe(ros)
        overrides = [Parameter('start_delay', value=0.2),
                     Parameter('wait_for_controllers', value=False),
                     Parameter('controllers', value=['sim_probe']),
                     Parameter('command_timeout', value=LONG_TIMEOUT),
                     Parameter('exit_on_done', value=False)]
        node = ros.add(VehicleSimNode(context=ros.context, parameter_overrides=overrides))
        probe.wait_samples(1, timeout=10.0)
        yield Rig(ros, probe, node)


@pytest.mark.ros
class TestNodeInProcess:
    """One simulator node and a probe on one executor; the tests run in order on it."""

    def test_publishes_the_contract_topics_in_si_units(self, rig):
        probe, core = rig.probe, rig.node.core
        lm = core.linear_model()
        x0 = load_scenario('cornering').initial_state(lm.x_ss)
        v0 = probe.msgs[ifc.TOPIC_VELOCITY][0]
        assert v0.twist.linear.x == pytest.approx(10.0, abs=1e-9)  # m/s, 11 - 1
        assert v0.header.frame_id == 'velocity_frame' and _stamp_ns(v0.header.stamp) == 0
        beta0 = probe.msgs[ifc.TOPIC_SIDESLIP][0].vector.z
        assert beta0 == pytest.approx(x0[1]) and beta0 < 0.1   # rad (0.717 + 2 deg = 0.047 rad)
        r0 = probe.msgs[ifc.TOPIC_YAW_RATE][0]
        assert r0.twist.angular.z == pytest.approx(x0[2]) and r0.header.frame_id == 'base_link'
        js = probe.wheel_states[0]
        assert list(js.name) == ['front_left', 'front_right', 'rear_left', 'rear_right']
        np.testing.assert_allclose(js.velocity, x0[3:])
        np.testing.assert_allclose(js.effort, lm.u_ss)        # sample 0: the held default
        assert _stamp_ns(js.header.stamp) == 0

        u = [-150.0, -160.0, 300.0, 310.0]                     # N m
        first = probe.n_samples - 1
        for _ in range(3):
            js = probe.step(u)
            np.testing.assert_allclose(js.effort, u)           # what was applied to reach it
        ks = range(first, probe.n_samples)
        stamps = [_stamp_ns(probe.wheel_states[k].header.stamp) for k in ks]
        clocks = [_stamp_ns(probe.msgs[ifc.TOPIC_CLOCK][k].clock) for k in ks]
        assert stamps == clocks == [k * TS_NS for k in ks]     # sim time, exactly k Ts
        assert np.all(np.diff(stamps) == TS_NS)


    def test_latched_linear_model_reaches_a_late_subscriber(self, rig):
        got: dict[str, Float64MultiArray] = {}
        late = rig.ros.node('late_joiner')
        topics = (ifc.TOPIC_LM_A, ifc.TOPIC_LM_B, ifc.TOPIC_LM_X_SS, ifc.TOPIC_LM_U_SS,
                  ifc.TOPIC_LM_TS)
        for topic in topics:          # created long after the node published them
            late.create_subscription(Float64MultiArray, topic,
                                     lambda m, t=topic: got.__setitem__(t, m), LATCHED_QOS)
        rig.ros.spin_until(lambda: len(got) == len(topics), 5.0, what='the latched linear model')
        lm = rig.node.core.linear_model()
        expected = {ifc.TOPIC_LM_A: (lm.A_d, ['state', 'state']),
                    ifc.TOPIC_LM_B: (lm.B_d, ['state', 'input']),
                    ifc.TOPIC_LM_X_SS: (lm.x_ss, ['state']),
                    ifc.TOPIC_LM_U_SS: (lm.u_ss, ['input']),
                    ifc.TOPIC_LM_TS: (np.array([TS]), ['seconds'])}
        for topic, (value, labels) in expected.items():
            assert labels_of(got[topic]) == labels, topic
            np.testing.assert_array_equal(msg_to_array(got[topic], topic, value.shape), value)
        assert msg_to_array(got[ifc.TOPIC_LM_A]).shape == (7, 7)
        assert msg_to_array(got[ifc.TOPIC_LM_B]).shape == (7, 4)
        rig.ros.remove(late)


    def test_lockstep_advances_only_with_all_four_commands(self, rig):
        probe = rig.probe
        n = probe.n_samples
        probe.command({FL: 1.0, FR: 2.0, RL: 3.0})
        rig.ros.spin_for(0.5)
        assert probe.n_samples == n, 'advanced without the rear_right command'
        probe.command({RR: 4.0})
        probe.wait_samples(n + 1, timeout=2.0)
        np.testing.assert_allclose(probe.wheel_states[n].effort, [1.0, 2.0, 3.0, 4.0])
        assert rig.node.core.last_events.timed_out == ()

    def test_a_command_for_another_sample_is_never_applied(self, rig):
        probe, node = rig.probe, rig.node
        n = probe.n_samples
        stamp = _stamp_ns(probe.wheel_states[-1].header.stamp)
        before = dict(node.wrong_stamp)
        probe.command(dict.fromkeys(ifc.WHEELS, 123.0), stamp_ns=stamp - TS_NS)   # late
        probe.command(dict.fromkeys(ifc.WHEELS, 124.0), stamp_ns=stamp + TS_NS)   # future
        rig.ros.spin_for(0.3)
        assert probe.n_samples == n
        assert all(node.wrong_stamp[w] == before[w] + 2 for w in ifc.WHEELS)
        js = probe.step([5.0, 6.0, 7.0, 8.0])
        np.testing.assert_allclose(js.effort, [5.0, 6.0, 7.0, 8.0])

    def test_safety_parameters_are_read_only(self, rig):
        """Refused, and logged at WARN with the value asked (log_refused_parameter_changes)."""
        log = RosoutLog(rig.ros)
        (result,) = rig.node.set_parameters([Parameter('command_timeout', value=0.001)])
        assert not result.successful and 'read-only' in result.reason
        assert rig.node.command_timeout == LONG_TIMEOUT
        log.wait_for(rig.node.get_logger().name, "'command_timeout' = 0.001 (double)",
                     'read-only parameter')


    def test_a_foreign_command_writer_is_refused_and_the_genuine_commands_applied(self, rig):
        """A second node on front_left's command topic sends +400 N m for every sample just
        before the controller: its commands are refused by endpoint, the genuine ones applied
        (no hold, no wait), the fault an ERROR naming the rogue with its GID."""
        probe, node, ros = rig.probe, rig.node, rig.ros
        probe.step([-101.0, -102.0, 253.0, 254.0])
        rogue = ros.node('rogue')
        pub = rogue.create_publisher(WrenchStamped, ifc.torque_cmd_topic(FL), SAMPLE_QOS)
        ros.spin_until(lambda: pub.get_subscription_count() >= 1, 5.0, what='rogue matched')
        _, before = probe.diag(node)
        for k in range(3):
            stamp = _stamp_ns(probe.wheel_states[-1].header.stamp)
            pub.publish(command_msg(FL, stamp, 400.0))
            js = probe.step([77.0 + k, -103.0, 255.0, 256.0])
            np.testing.assert_allclose(js.effort, [77.0 + k, -103.0, 255.0, 256.0])
        assert FL in node.tainted_wheels()
        status, values = probe.diag(node)
        assert status.level == DiagnosticStatus.ERROR and 'front_left' in status.message
        assert '/rogue (gid ' in values['foreign_publishers']
        assert node.guard.refused_on(ifc.torque_cmd_topic(FL)) == 3
        assert values['timeouts.front_left'] == before['timeouts.front_left']  # never waited
        ros.remove(rogue)
        ros.spin_until(lambda: not node.tainted_wheels(), 6.0, what='the rogue gone')
        js = probe.step([78.0, -104.0, 257.0, 258.0])
        np.testing.assert_allclose(js.effort, [78.0, -104.0, 257.0, 258.0])
        status, values = probe.diag(node)
        assert values['foreign_publishers'] == 'none'

    def test_timeout_holds_and_counts(self, rig):
        probe, node = rig.probe, rig.node
        probe.step([10.0, 20.0, 30.0, 40.0])
        _, before = probe.diag(node)
        n = probe.n_samples
        node.command_timeout = 0.3      # read-only for ROS users; the test sets it directly
        try:
            t0 = time.monotonic()
            probe.command({FL: 11.0, FR: 21.0, RL: 31.0})      # rear_right stays silent
            probe.wait_samples(n + 1, timeout=3.0)
            waited = time.monotonic() - t0
        finally:
            node.command_timeout = LONG_TIMEOUT
        assert 0.25 <= waited < 2.0
        np.testing.assert_allclose(probe.wheel_states[n].effort, [11.0, 21.0, 31.0, 40.0])
        status, values = probe.diag(node)
        assert status.level == DiagnosticStatus.WARN and 'rear_right' in status.message
        assert int(values['timeouts.rear_right']) == int(before['timeouts.rear_right']) + 1
        assert values['timeouts.front_left'] == before['timeouts.front_left']
        assert node.core.timeouts[RR] == int(values['timeouts.rear_right'])


    def test_rejects_nan_and_clamps(self, rig):
        probe = rig.probe
        probe.step([-100.0, -120.0, 250.0, 260.0])
        _, before = probe.diag(rig.node)
        js = probe.step([math.nan, -121.0, 251.0, 261.0])     # NaN answers: no timeout wait
        np.testing.assert_allclose(js.effort, [-100.0, -121.0, 251.0, 261.0])  # fl held
        status, values = probe.diag(rig.node)
        assert status.level == DiagnosticStatus.WARN and 'front_left' in status.message
        assert int(values['rejected.front_left']) == int(before['rejected.front_left']) + 1
        assert values['timeouts.front_left'] == before['timeouts.front_left']

        js = probe.step([1e4, -1e4, 252.0, 262.0])
        np.testing.assert_allclose(js.effort, [400.0, -400.0, 252.0, 262.0])
        status, values = probe.diag(rig.node)
        assert status.level == DiagnosticStatus.OK and 'clamped' in status.message
        for w in (FL, FR):
            assert int(values[f'clamped.{w}']) == int(before[f'clamped.{w}']) + 1


    def test_diagnostics_are_a_rate_limited_summary(self, rig):
        probe = rig.probe
        n, d, w = probe.n_samples, len(probe.diags), len(probe.wheel_states)
        probe.auto_command = list(rig.node.core.linear_model().u_ss)
        try:
            probe.command(dict(zip(ifc.WHEELS, probe.auto_command)))
            probe.wait_samples(n + 20, timeout=10.0)
        finally:
            probe.auto_command = None
        rig.ros.spin_for(0.1)
        # 20 samples in well under the 1 s period: at most a couple of statuses, not 20
        assert len(probe.diags) - d <= 3 < len(probe.wheel_states) - w
        status, values = probe.diag(rig.node)
        assert status.name == 'vehicle_sim' and status.hardware_id == 'vehicle_sim'
        assert values['mode'] == 'lockstep' and values['state'] == 'running'
        assert int(values['sample']) == rig.node.core.k
        assert float(values['sim_time']) == pytest.approx(rig.node.core.sim_time)
        assert values['done'] == 'false'
        for kind in ('timeouts', 'rejected', 'clamped', 'wrong_stamp', 'latency_median_ms'):
            assert all(f'{kind}.{w}' in values for w in ifc.WHEELS)

    def test_lockstep_sample_wall_time(self, rig):
        """With instant answers a sample costs milliseconds: far faster than real time."""
        probe = rig.probe
        n = probe.n_samples
        probe.auto_command = list(rig.node.core.linear_model().u_ss)
        try:
            probe.command(dict(zip(ifc.WHEELS, probe.auto_command)))   # answer the current one
            probe.wait_samples(n + 20, timeout=10.0)
        finally:
            probe.auto_command = None
        rig.ros.spin_for(0.1)      # let the last auto-answered sample come in
        per_sample = np.diff(probe.arrivals[n:n + 20])
        median = statistics.median(per_sample)
        print(f'\nlock-step wall time per sample (instant commands): median {1e3 * median:.2f} ms, '
              f'max {1e3 * max(per_sample):.2f} ms over {len(per_sample)} samples')
        assert median < TS


    def test_ends_after_the_scenario_duration(self, rig):
        probe, node = rig.probe, rig.node
        probe.auto_command = [0.0, 0.0, 300.0, 300.0]
        try:
            probe.command(dict(zip(ifc.WHEELS, probe.auto_command)))
            rig.ros.spin_until(lambda: node.state == 'done', 15.0, what='the end of the scenario')
            rig.ros.spin_for(0.3)
        finally:
            probe.auto_command = None
        assert node.core.k == 60 and probe.n_samples == 61     # x(0) .. x(N), N = 6 s / 0.1 s
        assert _stamp_ns(probe.wheel_states[-1].header.stamp) == 60 * TS_NS
        _, values = probe.diag(node)
        assert values['done'] == 'true' and values['sample'] == '60'
        probe.command(dict.fromkeys(ifc.WHEELS, 0.0))          # nothing happens after the end
        rig.ros.spin_for(0.3)
        assert probe.n_samples == 61 and not node.failed


@pytest.mark.ros
def test_node_plant_failure_ends_the_run_with_an_error_status(tmp_path, monkeypatch):
    from vehicle_sim.node import VehicleSimNode
    from vehicle_sim.plant import PlantError
    scenario = tmp_path / 'short.yaml'
    scenario.write_text('name: short\nduration: 0.5\n')
    overrides = [Parameter('scenario', value=str(scenario)),
                 Parameter('wait_for_controllers', value=False),
                 Parameter('start_delay', value=0.0), Parameter('command_timeout', value=0.05),
                 Parameter('exit_on_done', value=False)]
    with RosHarness() as ros:
        diags: list[DiagnosticArray] = []
        ros.node('diag_probe').create_subscription(DiagnosticArray, ifc.TOPIC_DIAGNOSTICS,
                                                   diags.append, SAMPLE_QOS)
        node = ros.add(VehicleSimNode(context=ros.context, parameter_overrides=overrides))

        def fail(*args):
            raise PlantError('integrator failed (test)')
        monkeypatch.setattr(node.core.plant, 'step', fail)
        ros.spin_until(lambda: node.state == 'done', 5.0, what='the failed run to end')
        ros.spin_until(lambda: any(d.status[0].level == DiagnosticStatus.ERROR for d in diags),
                       2.0, what='an ERROR diagnostic')
    assert node.failed and node.core.k == 0
    assert 'integrator failed (test)' in diags[-1].status[0].message


# ============================================================================ the executable
def _listen(ros: RosHarness) -> dict[str, list]:
    got: dict[str, list] = {ifc.TOPIC_VELOCITY: [], ifc.TOPIC_CLOCK: []}
    probe = ros.node('child_probe')
    probe.create_subscription(TwistStamped, ifc.TOPIC_VELOCITY,
                              lambda m: got[ifc.TOPIC_VELOCITY].append((time.monotonic(), m)),
                              SAMPLE_QOS)
    probe.create_subscription(Clock, ifc.TOPIC_CLOCK,
                              lambda m: got[ifc.TOPIC_CLOCK].append((time.monotonic(), m)),
                              SAMPLE_QOS)
    return got


@pytest.mark.ros
def test_executable_realtime_with_params_file_stops_cleanly_on_sigint(tmp_path):
    ros_args = ['--params-file', str(PARAMS_FILE), '-p', 'scenario:=cornering',
                '-p', 'mode:=realtime', '-p', 'start_delay:=0.3',
                '-p', 'wait_for_controllers:=false']
    with RosHarness() as ros, NodeProcess.module('vehicle_sim.node', tmp_path,
                                                 ros_args=ros_args) as proc:
        got = _listen(ros)
        ros.spin_until(lambda: min(len(v) for v in got.values()) >= 8, 20.0,
                       what='8 samples from the child')
        assert proc.poll() is None
        code = proc.stop(signal.SIGINT)
    assert code == 0 and not proc.killed
    assert 'Traceback' not in proc.stderr, proc.stderr
    assert 'mode realtime' in proc.stderr + proc.stdout
    V = [m.twist.linear.x for _, m in got[ifc.TOPIC_VELOCITY]]
    assert all(9.0 < v < 11.5 for v in V)                   # m/s, near 11 - 1 (the offset)
    clocks = [_stamp_ns(m.clock) for _, m in got[ifc.TOPIC_CLOCK]]
    assert np.all(np.diff(clocks) == TS_NS)                 # no sample lost or repeated
    # real time: sim time advances like wall time (loosely: the machine may be busy)
    wall = got[ifc.TOPIC_CLOCK][-1][0] - got[ifc.TOPIC_CLOCK][0][0]
    sim = (clocks[-1] - clocks[0]) / 1e9
    assert 0.5 < sim / wall < 2.0, (sim, wall)


@pytest.mark.ros
def test_executable_lockstep_with_a_controller_exits_by_itself_when_done(tmp_path):
    """A lock-step run across processes: we answer every sample at once, and it exits (code
    0) after its 0.5 s scenario. The simulator waits for the probe to subscribe to every
    per-sample topic and for its publishers to match (``wait_for_subscribers``), so sample 0
    reaches the probe however long DDS discovery takes (a fixed start delay alone lost it
    now and then in a long test session: one timeout, exit code 5)."""
    scenario = tmp_path / 'short.yaml'
    scenario.write_text('name: short\nduration: 0.5\ninitial_offset: {V: -1.0}\n')
    ros_args = ['--params-file', str(PARAMS_FILE), '-p', f'scenario:={scenario}',
                '-p', 'start_delay:=1.0', '-p', 'wait_for_controllers:=false',
                '-p', 'controllers:=[sim_probe]', '-p', 'wait_for_subscribers:=sim_probe']
    with RosHarness() as ros:
        probe = Probe(ros)
        for topic in set(ifc.PER_SAMPLE_TOPICS) - set(probe.msgs):   # plans, commands
            probe.node.create_subscription(message_class(ifc.TOPIC_TYPES[topic]), topic,
                                           lambda msg: None, SAMPLE_QOS)
        probe.auto_command = [-210.0, -237.0, 346.0, 351.0]   # about u_ss, N m
        with NodeProcess.module('vehicle_sim.node', tmp_path, ros_args=ros_args) as proc:
            ros.spin_until(lambda: proc.poll() is not None, 20.0,
                           what='the simulator exiting after its scenario')
            ros.spin_for(0.2)
    log = proc.stderr + proc.stdout
    assert proc.returncode == 0 and not proc.killed, log[-3000:]
    assert 'Traceback' not in proc.stderr, proc.stderr
    assert 'run done at sample 5' in log
    assert 'commands timed out or late 0 (front_left 0, front_right 0, rear_left 0, ' \
           'rear_right 0)' in log and 'exit code 0' in log
    assert [_stamp_ns(js.header.stamp) for js in probe.wheel_states] == [
        k * TS_NS for k in range(6)]                       # x(0) .. x(5), the last one too
    np.testing.assert_allclose(probe.wheel_states[-1].effort, probe.auto_command)
    per_sample = np.diff(probe.arrivals)
    print(f'\ncross-process lock-step wall time per sample: median '
          f'{1e3 * statistics.median(per_sample):.2f} ms')


@pytest.mark.ros
def test_executable_without_its_controllers_exits_non_zero_naming_them(tmp_path):
    """Never open loop: no controller comes, so the simulator does not start at all."""
    ros_args = ['--params-file', str(PARAMS_FILE), '-p', 'start_timeout:=2.0']
    with RosHarness() as ros, NodeProcess.module('vehicle_sim.node', tmp_path,
                                                 ros_args=ros_args) as proc:
        got = _listen(ros)
        proc.wait_exit(30.0)
    assert proc.returncode == 4, proc.stderr
    assert got[ifc.TOPIC_VELOCITY] == []                  # not one sample went out
    lines = [ln for ln in proc.stderr.splitlines() if 'not starting' in ln]
    assert len(lines) == 1 and 'wheel_controller_front_left (unknown)' in lines[0]
    assert 'wheel_controller_rear_right (unknown)' in lines[0]
    assert 'Traceback' not in proc.stderr


@pytest.mark.ros
def test_clock_qos_parameter_gives_ros_clock_qos():
    from rclpy.qos import ReliabilityPolicy

    from vehicle_sim.node import VehicleSimNode
    for value, reliability in (('reliable', ReliabilityPolicy.RELIABLE),
                               ('clock', ReliabilityPolicy.BEST_EFFORT)):
        with RosHarness() as ros:
            node = ros.add(VehicleSimNode(context=ros.context, parameter_overrides=[
                Parameter('wait_for_controllers', value=False),
                Parameter('clock_qos', value=value)]))
            assert node.clock_publisher.qos_profile.reliability == reliability
    with RosHarness() as ros, pytest.raises(ValueError, match="'clock_qos' must be one of"):
        VehicleSimNode(context=ros.context, parameter_overrides=[
            Parameter('clock_qos', value='sometimes')])
