"""The safe state (dnc_mpc_ros/ros_common/safe_state.py) of the simulator and of a controller
node (dnc_mpc_ros/nodes/command_safety.py): hold a bounded number of samples, then ramp to
the equal split of the last torques; back to control on valid commands.
The expected torques are computed here from the rule, not taken from the code."""
from __future__ import annotations

import math

import numpy as np
import pytest

from dnc_mpc_ros import interface as ifc
from dnc_mpc_ros.nodes.command_safety import CommandSafety
from dnc_mpc_ros.nodes.sample_logic import CommandResult, Sample
from dnc_mpc_ros.ros_common.safe_state import ENTERED, LEFT, SafeState, SafeStatePolicy
from vehicle_sim.simulator import SimulatorCore

W = ifc.WHEELS
FL = W[0]


def test_hold_then_ramp_to_the_equal_split_then_back_on_valid_commands():
    s = SafeState(W, SafeStatePolicy(max_hold_samples=2, ramp_samples=4))
    last = np.array([-200.0, -240.0, 340.0, 360.0])
    cmd = np.array([last[0], 10.0, 20.0, 30.0])          # FL held, the others commanded
    others = W[1:]
    for _ in range(2):                                   # two samples held: still control
        u, ev = s.step(others, cmd, last)
        assert ev is None and np.array_equal(u, cmd) and not s.active
    u, ev = s.step(others, cmd, cmd)                     # the third: safe state
    assert ev == ENTERED and s.active and s.entries == 1 and s.silent_wheels() == (FL,)
    mean = float(np.mean(cmd))
    assert s.target == pytest.approx(mean)
    for k in range(1, 7):
        a = min(1.0, k / 4)
        expected = cmd + a * (mean - cmd)
        if k > 1:
            u, ev = s.step(others, cmd, u)
            assert ev is None
        np.testing.assert_allclose(u, expected, rtol=0, atol=1e-12)
    assert np.allclose(u, mean) and s.samples == 6
    back = np.array([1.0, 2.0, 3.0, 4.0])
    u, ev = s.step(W, back, u)                           # every wheel valid: control
    assert ev == LEFT and not s.active and np.array_equal(u, back)
    assert s.missing_run == dict.fromkeys(W, 0)


def test_one_valid_sample_resets_a_wheels_count():
    s = SafeState(W, SafeStatePolicy(max_hold_samples=2, ramp_samples=1))
    u = np.zeros(4)
    for valid in (W[1:], W[1:], W, W[1:], W[1:]):       # never 3 misses in a row
        _, ev = s.step(valid, u, u)
        assert ev is None
    assert s.missing_run[FL] == 2 and not s.active


@pytest.mark.parametrize('bad', [0, -1, 1.5, True, '3'])
def test_the_policy_refuses_a_bound_below_one(bad):
    with pytest.raises(ValueError, match='max_hold_samples must be an integer >= 1'):
        SafeStatePolicy(max_hold_samples=bad)
    with pytest.raises(ValueError, match='ramp_samples must be an integer >= 1'):
        SafeStatePolicy(ramp_samples=bad)


def test_the_simulator_applies_the_safe_state_to_a_silent_wheel():
    """front_left never commands: held for max_hold_samples, then all four ramp to the mean
    of the torques applied last; its commands coming back end it."""
    core = SimulatorCore(scenario='cornering', safe_state=SafeStatePolicy(3, 2))
    u_ss = np.array(core.linear_model().u_ss)
    applied = []
    for _ in range(3):
        for w in W[1:]:
            core.accept_command(w, 50.0, core.k)
        applied.append(core.advance().applied_torques)
        assert core.last_events.safe_state is None
    held = np.array([u_ss[0], 50.0, 50.0, 50.0])
    np.testing.assert_allclose(applied[-1], held)
    for w in W[1:]:
        core.accept_command(w, 50.0, core.k)
    out = core.advance()
    assert core.last_events.safe_state == ENTERED and core.last_events.timed_out == (FL,)
    mean = float(np.mean(held))
    np.testing.assert_allclose(out.applied_torques, held + 0.5 * (mean - held))
    for w in W[1:]:
        core.accept_command(w, 50.0, core.k)
    np.testing.assert_allclose(core.advance().applied_torques, np.full(4, mean))
    for w, u in zip(W, (1.0, 2.0, 3.0, 4.0)):
        core.accept_command(w, u, core.k)
    out = core.advance()
    assert core.last_events.safe_state == LEFT
    np.testing.assert_allclose(out.applied_torques, [1.0, 2.0, 3.0, 4.0])
    assert core.safe_state.entries == 1 and core.safe_state.samples == 2


# ---------------------------------------------------------------------------------------------
# A controller node's bounded hold (dnc_mpc_ros/nodes/command_safety.py)

def _result(cmds, held: bool) -> CommandResult:
    return CommandResult(commands=np.array(cmds, dtype=float), status='x', held=held)


def test_a_controller_ramps_to_the_split_of_its_last_valid_sample_after_the_bound():
    u_ss = [-100.0, -120.0, 170.0, 180.0]
    safety = CommandSafety(('rear_left',), SafeStatePolicy(max_hold_samples=2, ramp_samples=4),
                           u_ss)
    assert safety.split == pytest.approx(np.mean(u_ss))      # before any valid sample
    efforts = (-150.0, -90.0, 210.0, 230.0)
    safety.observe(Sample(index=0, stamp_ns=1, efforts=efforts))
    split = float(np.mean(efforts))                          # 50 N m: the same total torque
    bad = Sample(index=1, stamp_ns=2, efforts=(1e3,) * 4, rejected=('velocity: NaN',))
    safety.observe(bad)                                      # a rejected sample: no new split
    safety.observe(Sample(index=2, stamp_ns=3, efforts=(math.nan,) * 4))
    assert safety.split == pytest.approx(split)
    r = _result([212.0], held=False)
    assert safety.apply(r) is None and r.commands[0] == 212.0 and r.status == 'x'
    for held in (205.0, 201.0):                              # two holds: still the held torque
        r = _result([held], held=True)
        assert safety.apply(r) is None and r.commands[0] == held and not safety.active
    start = 201.0                                            # the command sent last
    got = []
    for k in range(1, 7):
        r = _result([199.0], held=True)
        event = safety.apply(r)
        assert event == (ENTERED if k == 1 else None)
        got.append(r.commands[0])
        assert r.held and r.status.startswith('safe state: ramping to the equal split 50.0 N m')
    want = [start + min(1.0, k / 4) * (split - start) for k in range(1, 7)]
    np.testing.assert_allclose(got, want, rtol=0, atol=1e-12)
    assert safety.status_values() == {'safe_state': True, 'safe_state_entries': 1,
                                      'safe_state_samples': 6}
    r = _result([180.0], held=False)                        # a valid plan: back to control
    assert safety.apply(r) == LEFT and r.commands[0] == 180.0 and not safety.active
    safety.reset()                                           # a new run: the counts go on
    assert safety.split == pytest.approx(np.mean(u_ss)) and not safety.active
    assert safety.status_values()['safe_state_entries'] == 1


def test_the_centralized_safe_state_gives_every_wheel_the_same_torque():
    safety = CommandSafety(W, SafeStatePolicy(max_hold_samples=1, ramp_samples=1), [0.0] * 4)
    safety.observe(Sample(index=0, stamp_ns=1, efforts=(-40.0, 0.0, 60.0, 100.0)))
    safety.apply(_result([10.0, 20.0, 30.0, 40.0], held=False))
    safety.apply(_result([10.0, 20.0, 30.0, 40.0], held=True))
    r = _result([10.0, 20.0, 30.0, 40.0], held=True)
    assert safety.apply(r) == ENTERED
    np.testing.assert_allclose(r.commands, [30.0] * 4, rtol=0, atol=1e-12)


def test_command_safety_refuses_a_wrong_number_of_commands_and_a_non_finite_split():
    safety = CommandSafety(('front_left',), SafeStatePolicy(), [0.0] * 4)
    with pytest.raises(ValueError, match=r'commands: 1 torques expected \(for front_left\)'):
        safety.apply(_result([1.0, 2.0], held=False))
    with pytest.raises(ValueError, match='u_ss: the torques of the equal split must be finite'):
        CommandSafety(W, SafeStatePolicy(), [0.0, math.nan, 0.0, 0.0])
    with pytest.raises(ValueError, match='safe state: no wheel to watch'):
        SafeState((), SafeStatePolicy())
