"""The simulator's safe state (vehicle_sim/safe_state.py): hold a bounded number of samples,
then ramp every wheel to the mean of the last torques; back to control on valid commands.
The expected torques are computed here from the rule, not taken from the code."""
from __future__ import annotations

import numpy as np
import pytest

from dnc_mpc_ros import interface as ifc
from vehicle_sim.safe_state import ENTERED, LEFT, SafeState, SafeStatePolicy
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
