"""The scheduled controller on a small envelope designed in the suite (three points at
20 m/s: straight ahead, refused by assumption A1, and 1 and 2 deg, certified): the designs
certified and re-certified on load, the rule equal on every node, a switch bumpless (the
command at a switch is what the new point's QP asks, the carried plan is its definition), a
refused point never used, and a closed loop through the switches on the simulator's core."""
import math

import numpy as np
import pytest

from dnc_mpc_ros.interface import WHEELS
from dnc_mpc_ros.nodes.sample_logic import Sample, WheelControllerCore
from dnc_mpc_ros.runner.envelope_design import design_envelope
from dnc_mpc_ros.vehicle_control.envelope import (
    CERTIFIED,
    REFUSED,
    EnvelopeSpec,
    load_envelope,
)
from dnc_mpc_ros.vehicle_control.schedule import Schedule

pytestmark = pytest.mark.slow

SPEC = EnvelopeSpec(speeds=(20.0,), steering_deg=(0.0, 1.0, 2.0), sample_time=0.1)


@pytest.fixture(scope='module')
def envelope(tmp_path_factory):
    from dnc_mpc_ros.vehicle_control.controller import load_controller_config
    cfg = load_controller_config()
    return design_envelope(SPEC, cfg, cache_dir=tmp_path_factory.mktemp('store'), workers=2), cfg


def _cores(env, cfg, mode='dnc'):
    from dnc_mpc_ros.nodes.scheduling import ScheduledWheelCore, envelope_targets
    sched = Schedule.of(env)
    return [ScheduledWheelCore(env.controllers, sched, 1, w, mode, 3, targets=envelope_targets(
        env), config=cfg) for w in WHEELS]


def _sample(k, x, u, delta_deg, V_ref=20.0):
    return Sample(index=k, stamp_ns=k * 100_000_000, V=x[0], beta=x[1], yaw_rate=x[2],
                  wheel_speeds=tuple(x[3:]), efforts=tuple(u), delta=math.radians(delta_deg),
                  speed_request=V_ref)


def test_the_small_envelope_is_designed_certified_and_says_why_not(envelope):
    env, cfg = envelope
    status = [p.status for p in env.points]
    assert status == [REFUSED, CERTIFIED, CERTIFIED]
    assert 'stabilizable' in env.points[0].reason
    assert env.points[0].lm is not None          # a steady state: the target of a substitute
    again = load_envelope(env.path, cfg, 0.1)
    assert sorted(again.controllers) == [1, 2]
    for i in (1, 2):    # designed for the limit less the margin
        lim = cfg.torque_limit - SPEC.torque_margin
        assert np.allclose(again.controllers[i].du_upper, lim - env.points[i].lm.u_ss)


def test_a_switch_commands_what_the_new_point_asks_and_carries_the_plan(envelope):
    env, cfg = envelope
    cores = _cores(env, cfg)
    p1 = env.points[1].lm
    x0 = np.asarray(p1.x_ss) + np.r_[0.2, 0.002, 0.01, np.zeros(4)]
    first = [c.step(_sample(0, x0, p1.u_ss, 1.0)) for c in cores]
    assert all(r.info['point'] == 1 and not r.info['switched'] for r in first)
    x1 = np.asarray(p1.x_ss) + np.r_[0.1, 0.001, 0.005, np.zeros(4)]
    u1 = [float(r.commands[0]) for r in first]
    s1 = _sample(1, x1, u1, 2.0)
    second = [c.step(s1) for c in cores]
    assert all(r.info['point'] == 2 and r.info['switched'] for r in second)
    assert all(c.switches == 1 for c in cores)
    # the command at the switch: what point 2's own core (made independently) asks for
    ctrl2 = cores[0].controller_of((2, 2))
    for c, r in zip(cores, second):
        fresh = WheelControllerCore(ctrl2, c.wheel, 'dnc')
        assert float(r.commands[0]) == pytest.approx(float(fresh.step(s1).commands[0]),
                                                     abs=1e-9)
        assert abs(float(r.commands[0])) <= cfg.torque_limit


def test_the_plan_carried_across_a_switch_is_its_definition(envelope):
    env, cfg = envelope
    p1, p2 = env.points[1].lm, env.points[2].lm
    x0 = np.asarray(p1.x_ss) + np.r_[0.2, 0.002, 0.01, np.zeros(4)]
    cores = _cores(env, cfg)
    first = [c.step(_sample(0, x0, p1.u_ss, 1.0)) for c in cores]
    s1 = _sample(1, x0, [float(r.commands[0]) for r in first], 2.0)
    for c in cores:
        j = c.j
        U_old = c.core_of((1, 1)).node.memory.U[j].copy()
        c.select(s1)            # the switch, before the sample is solved
        ctrl2 = c.controller_of((2, 2))
        want = np.clip(p1.u_ss[j] + U_old - p2.u_ss[j], ctrl2.du_lower[j], ctrl2.du_upper[j])
        mem = c.current.node.memory
        assert np.allclose(mem.U[j], want, atol=1e-12)
        # point 2's attribution of the state the old plan was made at, against the steady
        # state it was made about (at 1 deg that is point 1's: the target moves with delta)
        assert np.allclose(mem.xbar0[j], ctrl2.split_maps['value_optimal'][j]
                           @ (x0 - p1.x_ss), atol=1e-12)
        assert c.current.last_command == float(first[j].commands[0])


def test_every_node_picks_the_same_point_for_the_same_stamp(envelope):
    env, cfg = envelope
    rng = np.random.default_rng(11)
    rules = [Schedule.of(load_envelope(env.path, cfg, 0.1)) for _ in WHEELS]
    for _ in range(300):
        V_ref, d = float(rng.uniform(5, 35)), math.radians(float(rng.uniform(-3, 4)))
        picks = {r.pick(V_ref, d).choice for r in rules}
        assert len(picks) == 1


def test_a_refused_point_is_never_used_and_its_steady_state_is_the_target(envelope):
    env, cfg = envelope
    cores = _cores(env, cfg)
    straight = env.points[0].lm               # refused design, but a steady state
    x = np.asarray(straight.x_ss)
    res = [c.step(_sample(0, x, straight.u_ss, 0.0)) for c in cores]
    for c, r in zip(cores, res):
        assert env.points[r.info['point']].status == CERTIFIED
        assert r.info['wanted_point'] == 0 and r.info['target'] == 0
        assert c.substituted_samples == 1
    # at the straight steady state, with its own steady state as the target, nothing to do:
    # the torques stay the straight-ahead ones (not point 1's cornering torques)
    assert np.allclose([float(r.commands[0]) for r in res], straight.u_ss, atol=1.0)


@pytest.mark.parametrize('mode', ['dnc', 'dnc_iter', 'centralized'])
def test_a_closed_loop_through_the_switches_stays_within_the_limits(envelope, mode, tmp_path):
    from vehicle_sim.scenario import load_scenario
    from vehicle_sim.simulator import SimulatorCore

    from dnc_mpc_ros.runner.driven import make_cores, run_driven
    env, cfg = envelope
    path = tmp_path / 'ramp.yaml'
    path.write_text('name: ramp\nduration: 4.0\nstart: driver\nspeed_request:\n'
                    '  constant: 20.0\nsteering:\n  points_deg: [[0.0, 0.8], [1.0, 0.8], '
                    '[3.0, 2.2], [4.0, 2.2]]\n')
    sim = SimulatorCore(scenario=load_scenario(str(path)), Ts=0.1)
    cores = make_cores(mode, 3, envelope=env, config=cfg)
    rec = run_driven(sim, cores, mode)
    U = np.asarray(rec.u)
    assert np.all(np.isfinite(U)) and np.all(np.abs(U) <= cfg.torque_limit)
    assert rec.switches >= 1 and rec.points[0][0] == 1 and rec.points[-1][0] == 2
    # bumpless: no torque step at a switch beyond twice the largest between two samples of one
    # point (the target moves with delta; only the design changes at the switch; with the
    # grid's own steady states as targets the switch steps were 20 to 35 times that)
    steps = np.max(np.abs(np.diff(U, axis=0)), axis=1)
    switched = [k for k in range(1, len(rec.points)) if rec.points[k] != rec.points[k - 1]]
    other = [steps[k - 1] for k in range(1, len(rec.points)) if k not in switched]
    assert max(steps[k - 1] for k in switched) <= 2.0 * max(other)


def test_the_target_moves_with_delta_between_the_grid_angles_and_with_the_speed_request(
        envelope):
    env, cfg = envelope
    core = _cores(env, cfg)[0]
    x1, x2 = (np.asarray(env.points[i].lm.x_ss) for i in (1, 2))
    u1, u2 = (np.asarray(env.points[i].lm.u_ss) for i in (1, 2))
    for d_deg, V_ref in ((1.3, 20.0), (1.75, 22.0), (1.0, 18.0)):
        w = (d_deg - 1.0) / (2.0 - 1.0)
        want = (1 - w) * x1 + w * x2                      # between the grid angles
        want[3:] *= V_ref / want[0]                       # the wheels roll at the new speed
        want[0] = V_ref
        for target in (1, 2):
            got = core.target_state(V_ref, math.radians(d_deg), target)
            assert np.allclose(got, want, atol=1e-12)
            assert np.allclose(core.target_torques(math.radians(d_deg), target),
                               (1 - w) * u1 + w * u2, atol=1e-12)
    # beyond the last grid angle with a steady state: the point's own, speed moved only
    got = core.target_state(20.0, math.radians(3.0), 2)
    assert np.allclose(got, x2, atol=1e-12)
    assert np.array_equal(core.target_state(math.nan, math.radians(2.0), 2), x2)
