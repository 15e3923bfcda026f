"""The bench's do-mpc row: skipped with its reason when do-mpc is absent; when it is there,
its plan equals our centralized QP's on the same states (before any timing)."""
from __future__ import annotations

import sys

import numpy as np
import pytest

from dnc_mpc_ros.bench_dompc import PLAN_TOL, available, bench_dompc


@pytest.fixture(scope='module')
def academic_states():
    from dnc_mpc_ros.examples.academic import load_academic
    d = load_academic().design()
    rng = np.random.default_rng(0)
    return d, [d.reform.to_xbar(rng.uniform(-3, 3, size=d.problem.n_total)) for _ in range(8)]


def test_row_is_skipped_with_a_one_line_reason_without_do_mpc(monkeypatch, academic_states):
    monkeypatch.setitem(sys.modules, 'do_mpc', None)       # import do_mpc -> ImportError
    reason = available()
    assert reason and 'requirements/bench.txt' in reason and '\n' not in reason
    d, states = academic_states
    assert bench_dompc(d, states, {'centralized': 1.0, 'local': 1.0}) == {'skipped': reason}


def test_do_mpc_plan_equals_ours(academic_states):
    pytest.importorskip('do_mpc')
    d, states = academic_states
    res = bench_dompc(d, states, {'centralized': 1.0, 'local': 1.0})
    assert 'skipped' not in res, res
    assert res['plan_error_max'] <= PLAN_TOL and res['count'] >= 1
