"""The per-sample statistics a node reports in /diagnostics (ros_common/diagnostics.py), from
their definitions: numpy's percentiles of the same values, the lower median of a list."""
from __future__ import annotations

import math

import numpy as np
import pytest

from dnc_mpc_ros.ros_common.diagnostics import IterationStats, TimingStats


@pytest.mark.parametrize('completed', [[5], [5, 4], [0, 5, 5, 3], [2, 2, 1, 5, 5, 5, 0],
                                       [3] * 10 + [1]])
def test_iterations_summary_is_the_lower_median_and_the_minimum(completed):
    stats = IterationStats(5)
    for c in completed:
        stats.add(c)
    ordered = sorted(completed)
    assert stats.count == len(completed)
    assert stats.summary() == {'iterations_median': float(ordered[(len(ordered) - 1) // 2]),
                               'iterations_min': float(ordered[0])}


def test_iterations_out_of_range_are_counted_at_the_ends_and_empty_is_nan():
    stats = IterationStats(3)
    assert all(math.isnan(v) for v in stats.summary().values())
    stats.add(7)
    stats.add(-1)
    assert list(stats.counts) == [1, 0, 0, 1]


def test_timing_summary_is_numpys_median_p99_and_max_in_ms():
    rng = np.random.default_rng(3)
    v = rng.uniform(0.001, 0.02, 257)
    stats = TimingStats(capacity=1000)
    for x in v:
        stats.add(float(x))
    s = stats.summary_ms('solve_time')
    assert s['solve_time_median_ms'] == pytest.approx(1e3 * np.median(v))
    assert s['solve_time_p99_ms'] == pytest.approx(1e3 * np.percentile(v, 99))
    assert s['solve_time_max_ms'] == pytest.approx(1e3 * v.max())
    m = stats.margin_ms(0.05)
    assert m['deadline_margin_median_ms'] == pytest.approx(1e3 * (0.05 - np.median(v)))
    assert m['deadline_margin_min_ms'] == pytest.approx(1e3 * (0.05 - v.max()))
