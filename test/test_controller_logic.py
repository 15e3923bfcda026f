"""The controller nodes' logic without a node: the sample gate (pairing by stamp, duplicates,
replays, floods, plausibility), the message parsers, the plan messages and their raw CDR reader,
the plan buffer and the wheel controller core (held samples, cut rounds, the coasting plan).
Node tests on an executor are in test_controller_nodes.py, the executables in
test_controller_processes.py.
"""
from __future__ import annotations

import math

import numpy as np
import pytest
from controller_harness import (
    LIMIT,
    TS_NS,
    measured,
    sample_of,
)
from sensor_msgs.msg import JointState
from trajectory_msgs.msg import JointTrajectory

from dnc_mpc_ros import interface as ifc
from dnc_mpc_ros.nodes.sample_logic import (
    PlanBuffer,
    Plausibility,
    Sample,
    SampleGate,
    WheelControllerCore,
)
from dnc_mpc_ros.ros_common.messages import (
    StateMessages,
    plan_msg,
    plan_of,
)


# ====================================================================== fixtures
# (ctrl: test/conftest.py)
# ====================================================================== the sample gate
WS = ((34.0, 37.0, 35.0, 39.0), (-200.0, -230.0, 340.0, 350.0))   # (speeds, efforts)
GOOD = {ifc.TOPIC_VELOCITY: 11.0, ifc.TOPIC_SIDESLIP: 0.01, ifc.TOPIC_YAW_RATE: 0.7,
        ifc.TOPIC_WHEEL_STATES: WS}


def _offer_all(g, stamp, values=GOOD, order=ifc.STATE_TOPICS):
    out = [g.offer(t, stamp, values[t]) for t in order]
    return [o for o in out if o is not None]


def test_gate_pairs_by_stamp_exactly_in_any_order():
    g = SampleGate(sample_time_ns=TS_NS)
    g.observe_clock(2 * TS_NS)
    # two samples interleaved across topics (out-of-order arrival)
    assert g.offer(ifc.TOPIC_VELOCITY, 2 * TS_NS, 12.0) is None
    assert g.offer(ifc.TOPIC_VELOCITY, TS_NS, 11.0) is None
    assert g.offer(ifc.TOPIC_SIDESLIP, TS_NS, 0.01) is None
    assert g.offer(ifc.TOPIC_WHEEL_STATES, 2 * TS_NS, WS) is None
    assert g.offer(ifc.TOPIC_SIDESLIP, 2 * TS_NS, 0.02) is None
    assert g.offer(ifc.TOPIC_YAW_RATE, TS_NS, 0.7) is None
    s1 = g.offer(ifc.TOPIC_WHEEL_STATES, TS_NS, WS)
    assert s1.ok and (s1.stamp_ns, s1.V, s1.beta, s1.yaw_rate) == (TS_NS, 11.0, 0.01, 0.7)
    s2 = g.offer(ifc.TOPIC_YAW_RATE, 2 * TS_NS, 0.8)
    assert (s2.stamp_ns, s2.V, s2.beta, s2.yaw_rate, s2.index) == (2 * TS_NS, 12.0, 0.02, 0.8, 1)
    assert s2.wheel_speeds == WS[0] and s2.efforts == WS[1]
    assert g.counters() == {'samples': 2, 'stale': 0, 'duplicates': 0, 'future': 0,
                            'incomplete': 0, 'off_grid': 0, 'rejected_inputs': 0,
                            'input_conflicts': 0, 'replaced_rejected': 0}


def test_gate_ignores_duplicates_replays_future_and_floods():
    g = SampleGate(sample_time_ns=TS_NS)
    g.observe_clock(TS_NS)
    assert g.offer(ifc.TOPIC_VELOCITY, TS_NS, 11.0) is None
    assert g.offer(ifc.TOPIC_VELOCITY, TS_NS, 11.0) is None          # the same again
    assert g.duplicates == 1 and g.conflicts == 0
    (s,) = _offer_all(g, TS_NS, order=ifc.STATE_TOPICS[1:])
    assert s.V == 11.0
    assert _offer_all(g, TS_NS) == [] and g.stale == 4               # the whole set replayed
    assert _offer_all(g, 0) == [] and g.stale == 8                   # an older one
    assert _offer_all(g, 50 * TS_NS) == [] and g.future == 4         # from the future
    for k in range(200):                 # a sensor flood: V at 50 Hz with its own stamps
        g.offer(ifc.TOPIC_VELOCITY, TS_NS + (k + 1) * TS_NS // 5, 11.0)
    g.observe_clock(2 * TS_NS)
    (s,) = _offer_all(g, 2 * TS_NS)
    assert s.stamp_ns == 2 * TS_NS and s.V == 11.0
    assert len(g.pending_stamps) <= 8    # bounded, and nothing older survives a release
    assert all(t > 2 * TS_NS for t in g.pending_stamps)
    assert g.samples == 2


def test_two_different_messages_for_one_stamp_are_a_conflict_never_the_first_kept():
    g = SampleGate(sample_time_ns=TS_NS)
    g.observe_clock(2 * TS_NS)
    assert g.offer(ifc.TOPIC_WHEEL_STATES, TS_NS, WS) is None
    other = (WS[0], (-200.0, -230.0, 340.0, 351.0))              # one effort differs
    assert g.offer(ifc.TOPIC_WHEEL_STATES, TS_NS, other) is None
    assert g.offer(ifc.TOPIC_WHEEL_STATES, TS_NS, WS) is None     # a third: nothing undone
    (s,) = _offer_all(g, TS_NS, order=ifc.STATE_TOPICS[:3])
    assert not s.ok and s.stamp_ns == TS_NS
    assert any(r.startswith('integrity conflict') and 'wheel_states' in r for r in s.rejected)
    assert (g.conflicts, g.duplicates, g.rejected_inputs) == (1, 1, 0)
    (s,) = _offer_all(g, 2 * TS_NS)                               # the next sample: normal
    assert s.ok and s.V == 11.0
    assert g.offer(ifc.TOPIC_YAW_RATE, 2 * TS_NS, 0.7) is None     # answered: the same, stale
    assert g.conflicts == 1
    assert g.offer(ifc.TOPIC_YAW_RATE, 2 * TS_NS, 0.9) is None     # answered: different
    assert g.conflicts == 2 and 'already answered' in g.last_conflict and g.stale == 2


def test_a_rejected_message_never_keeps_the_valid_one_out():
    g = SampleGate(sample_time_ns=TS_NS, plausibility=None)
    g.observe_clock(2 * TS_NS)
    assert g.offer(ifc.TOPIC_VELOCITY, TS_NS, None, 'velocity: not finite') is None
    assert g.offer(ifc.TOPIC_VELOCITY, TS_NS, 11.0) is None      # valid: takes the slot
    assert g.offer(ifc.TOPIC_VELOCITY, TS_NS, None, 'velocity: not finite') is None
    (s,) = _offer_all(g, TS_NS, order=ifc.STATE_TOPICS[1:])
    assert s.ok and s.V == 11.0
    assert (g.rejected_inputs, g.replaced_rejected, g.duplicates, g.conflicts) == (1, 1, 1, 0)
    # two rejected ones: the set stays rejected
    assert g.offer(ifc.TOPIC_VELOCITY, 2 * TS_NS, None, 'velocity: not finite') is None
    assert g.offer(ifc.TOPIC_VELOCITY, 2 * TS_NS, None, 'velocity: stamp') is None
    (s,) = _offer_all(g, 2 * TS_NS, order=ifc.STATE_TOPICS[1:])
    assert not s.ok and s.rejected == ('velocity: not finite',)


def test_gate_drops_a_set_whose_member_was_lost_and_resets_on_a_new_run():
    g = SampleGate(sample_time_ns=TS_NS)
    g.observe_clock(2 * TS_NS)
    for t in ifc.STATE_TOPICS[1:]:          # sample 1: V lost
        g.offer(t, TS_NS, GOOD[t])
    (s,) = _offer_all(g, 2 * TS_NS)
    assert s.stamp_ns == 2 * TS_NS and g.incomplete == 1
    assert g.offer(ifc.TOPIC_VELOCITY, TS_NS, 11.0) is None and g.stale == 1   # too late
    assert g.observe_clock(0) == (True, [])  # sim time went back: a new run
    (s,) = _offer_all(g, 0)
    assert s.stamp_ns == 0


def test_gate_keeps_a_new_runs_first_set_that_came_before_its_clock():
    g = SampleGate(sample_time_ns=TS_NS)
    g.observe_clock(5 * TS_NS)
    (s,) = _offer_all(g, 5 * TS_NS)
    assert _offer_all(g, 0) == [] and g.stale == 4     # the restarted simulator's sample 0
    went_back, samples = g.observe_clock(0)            # ... and then its /clock
    assert went_back and [x.stamp_ns for x in samples] == [0]


def test_gate_flood_never_evicts_the_set_in_progress():
    g = SampleGate(sample_time_ns=TS_NS)
    g.observe_clock(TS_NS)
    for t in ifc.STATE_TOPICS[:3]:                      # sample 1: wheel_states still to come
        g.offer(t, TS_NS, GOOD[t])
    for k in range(1, 30):                              # a flood of distinct future stamps
        g.offer(ifc.TOPIC_VELOCITY, TS_NS + k * 1000, 11.0)
    s = g.offer(ifc.TOPIC_WHEEL_STATES, TS_NS, WS)
    assert s is not None and s.stamp_ns == TS_NS
    assert g.off_grid == 29                             # off the k Ts grid: ignored


@pytest.mark.parametrize('flood', ['off_grid', 'on_grid_behind_the_clock'])
def test_gate_flood_between_samples_never_locks_the_node_out(flood):
    """Eight velocity stamps between the last answered sample and the next (off the sample
    grid, or on it but behind the clock) must not fill the pending sets for good: every
    later sample is still answered."""
    g = SampleGate(sample_time_ns=TS_NS)
    g.observe_clock(2 * TS_NS)
    (s,) = _offer_all(g, 2 * TS_NS)
    if flood == 'off_grid':
        stamps = [2 * TS_NS + i * 1000 for i in range(1, 9)]
    else:
        g.last_released = 0          # as if the node were far behind: 1..9 Ts not answered
        g.observe_clock(10 * TS_NS)
        stamps = [k * TS_NS for k in range(1, 9)]
    for stamp in stamps:
        g.offer(ifc.TOPIC_VELOCITY, stamp, 11.0)
    for k in (10, 11, 12):
        g.observe_clock(k * TS_NS)
        assert [x.stamp_ns for x in _offer_all(g, k * TS_NS)] == [k * TS_NS], k


@pytest.mark.parametrize('topic, value, why', [
    (ifc.TOPIC_VELOCITY, 1e300, 'vehicle/velocity: twist.linear.x (V, m/s) = 1e+300 outside'),
    (ifc.TOPIC_VELOCITY, -3.0, 'outside the plausible range [0, 100]'),
    (ifc.TOPIC_SIDESLIP, 2.0, 'vehicle/sideslip: vector.z (beta, rad) = 2 outside'),
    (ifc.TOPIC_YAW_RATE, -50.0, 'vehicle/yaw_rate: twist.angular.z'),
    (ifc.TOPIC_WHEEL_STATES, ((1.0, 2.0, 3e4, 4.0), WS[1]), 'velocity[2] = 30000 rad/s'),
    (ifc.TOPIC_WHEEL_STATES, (WS[0], (0.0, 0.0, 0.0, 900.0)), 'effort[3] = 900 N m beyond'),
])
def test_gate_rejects_implausible_inputs_naming_the_field(ctrl, topic, value, why):
    g = SampleGate(sample_time_ns=TS_NS, plausibility=Plausibility(ctrl.config))
    values = dict(GOOD)
    values[topic] = value
    (s,) = _offer_all(g, 0, values)
    assert not s.ok and g.rejected_inputs == 1
    assert why in s.rejected[0] and why in g.last_reject


def test_parsers_reject_malformed_messages_naming_the_field():
    from dnc_mpc_ros.ros_common.messages import InputRejected, velocity_of, wheel_states_of
    m = StateMessages()
    m.fill(TS_NS, math.nan, 0.0, 0.0, WS[0], WS[1])
    with pytest.raises(InputRejected, match='vehicle/velocity: twist.linear.x is not finite'):
        velocity_of(m.velocity)
    m.fill(TS_NS, 11.0, 0.0, 0.0, WS[0], WS[1])
    assert velocity_of(m.velocity) == (TS_NS, 11.0)
    for names, v, e, why in ((list(reversed(ifc.WHEELS)), WS[0], WS[1], 'name must be'),
                             (list(ifc.WHEELS), WS[0][:3], WS[1], 'velocity needs 4'),
                             (list(ifc.WHEELS), WS[0], (0.0, math.nan, 0.0, 0.0),
                              r'effort\[1\] is not finite')):
        js = JointState(name=names, velocity=list(v), effort=list(e))
        with pytest.raises(InputRejected, match=why):
            wheel_states_of(js)


def test_plan_messages_round_trip_and_buffer():
    msg = plan_msg('front_right', 12_300_000_000, 2, np.arange(8.0), TS_NS)
    stamp, r, torques = plan_of(msg, 'front_right', 8)
    assert (stamp, r) == (12_300_000_000, 2) and torques.tolist() == list(range(8))
    assert msg.points[3].time_from_start.nanosec == 300_000_000
    from dnc_mpc_ros.ros_common.messages import InputRejected
    with pytest.raises(InputRejected, match="joint_names must be \\['front_left'\\]"):
        plan_of(msg, 'front_left', 8)
    with pytest.raises(InputRejected, match='needs 9 points'):
        plan_of(msg, 'front_right', 9)
    msg.header.frame_id = 'map'
    with pytest.raises(InputRejected, match="header.frame_id must be 'iterate:<r>'"):
        plan_of(msg, 'front_right', 8)
    b = PlanBuffer(peers=(1, 2, 3))
    assert b.add(1, 100, 0, np.zeros((8, 1)))
    assert not b.add(1, 100, 0, np.ones((8, 1))) and b.duplicates == 1   # first wins
    b.add(2, 100, 0, np.zeros((8, 1)))
    assert b.complete(100, 0) is None and b.missing(100, 0) == (3,)
    b.add(3, 200, 0, np.ones((8, 1)))      # a faster peer's next sample is kept
    b.add(3, 100, 0, np.ones((8, 1)))
    assert set(b.complete(100, 0)) == {1, 2, 3} and not b.complete(100, 0)[1].any()
    b.begin(200)                           # older samples pruned
    assert b.complete(100, 0) is None and b.missing(200, 0) == (1, 2)


@pytest.mark.parametrize('seed', range(20))
def test_raw_plan_reader_agrees_with_rclpy(seed):
    """The CDR reader of the plan topics against rclpy's own deserialization, on random
    trajectories (fields a plan does not use filled too, odd lengths, empty points)."""
    from rclpy.serialization import deserialize_message, serialize_message
    from trajectory_msgs.msg import JointTrajectoryPoint

    from dnc_mpc_ros.ros_common.cdr import read_plan
    rng = np.random.default_rng(seed)
    msg = JointTrajectory(joint_names=['x' * int(rng.integers(1, 9))
                                       for _ in range(int(rng.integers(0, 3)))])
    msg.header.frame_id = 'iterate:' + str(int(rng.integers(0, 99))) * int(rng.integers(0, 3))
    msg.header.stamp.sec, msg.header.stamp.nanosec = int(rng.integers(0, 9999)), int(
        rng.integers(0, 10**9))
    for _ in range(int(rng.integers(0, 10))):
        msg.points.append(JointTrajectoryPoint(
            positions=list(rng.normal(size=int(rng.integers(0, 3)))),
            velocities=list(rng.normal(size=int(rng.integers(0, 2)))),
            accelerations=list(rng.normal(size=int(rng.integers(0, 2)))),
            effort=list(rng.normal(size=int(rng.integers(0, 3))) * 300)))
    raw = serialize_message(msg)
    back = deserialize_message(raw, JointTrajectory)
    sec, nanosec, frame, names, efforts, lengths = read_plan(raw)
    assert (sec, nanosec, frame, names) == (back.header.stamp.sec, back.header.stamp.nanosec,
                                            back.header.frame_id, list(back.joint_names))
    assert lengths == [len(p.effort) for p in back.points]
    expect = [p.effort[0] if len(p.effort) else math.nan for p in back.points]
    np.testing.assert_array_equal(efforts, expect)


def test_raw_plan_reader_rejects_malformed_bytes():
    from rclpy.serialization import serialize_message

    from dnc_mpc_ros.ros_common.messages import InputRejected, plan_of_raw
    raw = serialize_message(plan_msg('front_left', TS_NS, 1, np.arange(8.0), TS_NS))
    assert plan_of_raw(raw, 'front_left', 8)[:2] == (TS_NS, 1)
    for bad in (raw[:3], raw[:40], raw[:200], raw[:300], b'\x07\x07' + raw[2:]):
        with pytest.raises(InputRejected, match='plan: malformed message'):
            plan_of_raw(bad, 'front_left', 8)


def test_a_held_sample_coasts_on_the_shifted_plan(ctrl):
    core = WheelControllerCore(ctrl, 'front_left', 'coop', 2)
    x = measured(ctrl, 1)
    core.begin_sample(sample_of(x, ctrl.lm.u_ss, TS_NS))
    core.round([np.zeros((8, 1))] * 4)
    core.round([np.zeros((8, 1))] * 4)
    applied = core.finish().info['plan']
    held = core.hold(Sample(index=1, stamp_ns=2 * TS_NS, rejected=('vehicle/velocity: NaN',)))
    # the shifted plan's first input is the previous plan's second
    assert held.held and held.commands[0] == pytest.approx(
        np.clip(core.u_ss_j + applied[1, 0], -LIMIT, LIMIT), abs=1e-12)
    assert core.node.has_previous_plan()      # remembered, with the predicted state
    again = core.hold(Sample(index=2, stamp_ns=3 * TS_NS, rejected=('x',)))
    assert again.commands[0] == pytest.approx(
        np.clip(core.u_ss_j + applied[2, 0], -LIMIT, LIMIT), abs=1e-12)
    fresh = WheelControllerCore(ctrl, 'front_left', 'dnc')   # nothing to shift: last command
    out = fresh.hold(Sample(index=0, stamp_ns=0, rejected=('x',)))
    assert out.commands[0] == fresh.last_command and not fresh.node.has_previous_plan()


def test_cut_applies_the_latest_iterate_and_counts_it(ctrl):
    core = WheelControllerCore(ctrl, 'front_left', 'dnc_iter', 5)
    x = measured(ctrl, 2)
    core.begin_sample(sample_of(x, ctrl.lm.u_ss, TS_NS))
    zeros = [np.zeros((8, 1))] * 4
    core.round(zeros)
    latest = core.round(zeros).copy()            # two of five iterations done
    core.cut('deadline')
    res = core.finish()
    assert res.cut and not res.degraded and res.iterations == 2 and core.cut_samples == 1
    np.testing.assert_array_equal(res.info['plan'], latest)
    assert res.commands[0] == pytest.approx(np.clip(core.u_ss_j + latest[0, 0], -LIMIT, LIMIT))
    assert 'latest iterate after 2 of 5' in res.status
    # coop: cut before any round keeps the shifted warm start (feasible), nothing is solved
    coop = WheelControllerCore(ctrl, 'front_left', 'coop', 5)
    coop.begin_sample(sample_of(x, ctrl.lm.u_ss, TS_NS))
    coop.cut('deadline')
    coop.finish()
    shifted = coop.begin_sample(sample_of(measured(ctrl, 3), ctrl.lm.u_ss, 2 * TS_NS)).copy()
    n_solves = coop.solves_this_sample
    coop.cut('deadline')
    res = coop.finish()
    assert res.cut and not res.degraded and res.iterations == 0 and n_solves == 0
    np.testing.assert_array_equal(res.info['plan'], shifted)


def test_coast_remembers_the_predicted_state_and_the_terminal_tail(ctrl):
    core = WheelControllerCore(ctrl, 'rear_left', 'dnc')
    x = measured(ctrl, 1)
    core.step(sample_of(x, ctrl.lm.u_ss, TS_NS))
    qp, mem = core.node.qp, core.node.memory
    x0, U0 = mem.xbar0[core.j].copy(), mem.U[core.j].copy()
    X = qp.pred.trajectory(x0, U0)
    U = core.node.coast()
    np.testing.assert_allclose(mem.xbar0[core.j], X[1], atol=1e-12)   # xbar_j(1)
    np.testing.assert_array_equal(U[:-1], U0[1:])                      # shifted
    tail = np.clip(ctrl.design.terminal.K[core.j] @ X[-1], qp.design.problem.u_lower[core.j],
                   qp.design.problem.u_upper[core.j])
    np.testing.assert_allclose(U[-1], tail, atol=1e-12)                # K_j xbar_j(N)
