"""The real-time deadline of an iterating node (nodes/deadline.py): ``deadline_fraction * Ts``
after the sample's earliest possible arrival, its stamp plus the smallest arrival delay of
the recent samples (the tick plus the delay of a sample that waited for nothing)."""
from __future__ import annotations

import pytest

from dnc_mpc_ros.nodes.deadline import TickAnchor, deadline_after_tick

TS = 0.02
T0 = 1000.0          # the wall (monotonic) time of stamp 0


def _ns(k: int) -> int:
    return int(round(k * TS * 1e9))


def test_a_sample_that_arrives_late_gets_what_is_left_of_its_budget():
    anchor = TickAnchor(TS, 0.5)
    # samples 0..9 arrive 1 ms after their tick, the smallest delay: the whole 10 ms
    for k in range(10):
        assert anchor.time_left(_ns(k), T0 + k * TS + 0.001) == pytest.approx(0.010)
    # sample 10 arrives 7 ms after its tick (6 ms later than it could): 4 ms left, not 10
    assert anchor.time_left(_ns(10), T0 + 10 * TS + 0.007) == pytest.approx(0.004)
    # sample 11 arrives 12 ms late: its deadline has passed (the D&C plan goes out at once)
    assert anchor.time_left(_ns(11), T0 + 11 * TS + 0.012) == pytest.approx(-0.001)


def test_the_smallest_delay_is_taken_over_the_window_only():
    anchor = TickAnchor(TS, 0.5, window=3)   # no reserve: 10 ms after the tick
    anchor.time_left(_ns(0), T0 + 0.001)
    for k in range(1, 4):                       # 3 samples 5 ms late push the 1 ms one out
        anchor.time_left(_ns(k), T0 + k * TS + 0.005)
    assert anchor.time_left(_ns(4), T0 + 4 * TS + 0.005) == pytest.approx(0.010)


def test_a_jump_of_more_than_a_sample_restarts_the_anchor():
    """A paused plant resumes with its stamps behind the wall clock: that is a new timeline,
    not a delay, so the node does not cut every sample of the next second."""
    anchor = TickAnchor(TS, 0.5)
    for k in range(5):
        anchor.time_left(_ns(k), T0 + k * TS + 0.001)
    resumed = T0 + 5 * TS + 2.0                 # 2 s of pause
    assert anchor.time_left(_ns(5), resumed) == pytest.approx(0.010)
    assert anchor.time_left(_ns(6), resumed + TS) == pytest.approx(0.010)
    # a new run (the stamps start again) forgets the old offsets
    anchor.reset()
    assert anchor.time_left(_ns(0), T0 + 50.0) == pytest.approx(0.010)


@pytest.mark.parametrize('Ts, fraction, reserve, expected', [
    (0.1, 0.5, 0.014, 0.05),        # 10 Hz: half the sample
    (0.02, 0.5, 0.014, 0.006),      # 50 Hz: 14 ms kept before the next tick
    (0.01, 0.5, 0.014, 0.0),        # 100 Hz: no time to iterate, the D&C plan at once
    (0.02, 0.2, 0.014, 0.004),      # the fraction when it is the earlier
    (0.02, 1.0, 0.0, 0.02)])
def test_the_deadline_is_the_earlier_of_the_fraction_and_the_reserve(Ts, fraction, reserve,
                                                                     expected):
    assert deadline_after_tick(Ts, fraction, reserve) == pytest.approx(expected, abs=1e-15)
    anchor = TickAnchor(Ts, fraction, reserve)
    assert anchor.period_s == pytest.approx(expected, abs=1e-15)
    # the first sample, with the smallest delay so far: the whole of it is left
    assert anchor.time_left(int(round(3 * Ts * 1e9)), T0 + 3 * Ts + 0.0005) == pytest.approx(
        expected, abs=1e-9)


@pytest.mark.parametrize('args, field', [((0.0, 0.5), 'Ts'), ((TS, 0.0), 'deadline_fraction'),
                                         ((TS, 1.5), 'deadline_fraction'),
                                         ((TS, 0.5, -0.001), 'reserve'),
                                         ((TS, 0.5, 0.0, 0), 'window')])
def test_bad_arguments_are_refused_by_name(args, field):
    with pytest.raises(ValueError, match=field):
        TickAnchor(*args)
