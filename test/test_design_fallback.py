"""The terminal design's fallback chain: a numerical failure of one route is followed by the
next, every result is certified in numpy, the route is recorded (design, card, cache), and a
refusal carries the evidence (a Farkas certificate checked in numpy)."""
from __future__ import annotations

import json

import cvxpy as cp
import numpy as np
import pytest
from scipy.linalg import block_diag

from dnc_mpc_ros.core.chordal import chordal_cliques, lmi_pattern
from dnc_mpc_ros.core.design import DnCDesign
from dnc_mpc_ros.core.design_cache import build_cached, cache_path
from dnc_mpc_ros.core.errors import DesignError
from dnc_mpc_ros.core.model import DistributedProblem
from dnc_mpc_ros.core.terminal import (InfeasibleDesignError, NumericalDesignError,
                                       _subsystem_Pbar_maps, certify, closed_loops,
                                       design_terminal, lyapunov_weight,
                                       sdp_memory_estimate, solve_phat, terminal_gains)
from dnc_mpc_ros.core.transform import Reformulation
from dnc_mpc_ros.examples.generated import random_problem

ONES = [1.0] * 4


def _fail_first_solves(monkeypatch, count: int | None = 1):
    """Make the first ``count`` SDP solves (all when None) raise cvxpy's solver error, as
    Clarabel's numerical failure does."""
    real = cp.Problem.solve
    calls = {'n': 0}

    def solve(self, *a, **kw):
        calls['n'] += 1
        if count is None or calls['n'] <= count:
            raise cp.error.SolverError("Solver 'CLARABEL' failed (forced)")
        return real(self, *a, **kw)
    monkeypatch.setattr(cp.Problem, 'solve', solve)
    return calls


def test_real_instance_where_closest_fails_numerically_falls_back_to_min_trace():
    p = random_problem(14)
    r = Reformulation.of(p)
    with pytest.raises(NumericalDesignError, match='solver failed'):
        design_terminal(p, r, ONES, ONES, fallback=False)
    d = DnCDesign.build(p, ONES, ONES)
    t = d.terminal
    assert t.method == 'lmi/min_trace' and t.info['route'] == 'lmi/min_trace/clarabel'
    assert t.info['requested'] == 'lmi/closest/clarabel' and t.info['fallback']
    assert [a['route'] for a in t.info['attempts']] == ['lmi/closest/clarabel']
    assert 'solver failed' in t.info['attempts'][0]['message']
    # certified independently of the solver
    cert = certify(p, r, t.K, t.P)
    assert cert.ok and t.certificate.ok
    card = d.to_dict()
    assert card['method'] == 'lmi/min_trace' and card['route'] == 'lmi/min_trace/clarabel'
    assert card['requested'] == 'lmi/closest/clarabel'
    json.dumps(card)


def test_forced_failure_engages_fallback_and_cache_records_the_route(monkeypatch, tmp_path):
    p = random_problem(2)
    calls = _fail_first_solves(monkeypatch, 1)
    d = build_cached(p, ONES, ONES, cache_dir=tmp_path)
    assert calls['n'] >= 2
    t = d.terminal
    assert t.certificate.ok and t.info['route'] == 'lmi/min_trace/clarabel'
    assert t.info['attempts'][0]['outcome'] == 'failed'
    # the key is the request (lmi/closest); the entry says which route produced it
    path = cache_path(p, ONES, ONES, 'lmi', 'closest', tmp_path)
    stored = json.loads(path.read_text())
    assert stored['method'] == 'lmi/min_trace'
    assert stored['info']['route'] == 'lmi/min_trace/clarabel'
    assert stored['info']['requested'] == 'lmi/closest/clarabel'
    again = build_cached(p, ONES, ONES, cache_dir=tmp_path)
    assert again.terminal.method == 'lmi/min_trace (cached, re-certified)'
    assert again.terminal.info['route'] == 'lmi/min_trace/clarabel'
    assert again.terminal.info['cached'] and again.terminal.certificate.ok
    assert again.to_dict()['route'] == 'lmi/min_trace/clarabel'


def test_every_sdp_failing_ends_in_the_lp_or_an_undecided_refusal(monkeypatch):
    """All SDP solves fail: the chain reaches Corollary 1's LP; when that has no solution
    either, the refusal says infeasibility is not certified and lists every attempt."""
    p = random_problem(2)
    r = Reformulation.of(p)
    _fail_first_solves(monkeypatch, None)
    try:
        t = design_terminal(p, r, ONES, ONES)
    except InfeasibleDesignError:           # never: no certificate could be computed
        raise
    except DesignError as exc:
        msg = str(exc)
        assert 'infeasibility could not be certified' in msg
        for route in ('lmi/closest/clarabel', 'lmi/min_trace/clarabel',
                      'lmi/closest/clarabel/normalized', 'lmi/min_trace/scs/normalized',
                      'dd/min_trace/highs'):
            assert route in msg
    else:
        assert t.info['route'] == 'dd/min_trace/highs' and t.certificate.ok
        assert len(t.info['attempts']) == 4


def test_lp_route_is_recorded_when_it_is_the_one_that_works(monkeypatch):
    rng = np.random.default_rng(0)
    M, n = 3, 2
    A = [[0.05 * rng.standard_normal((n, n)) for _ in range(M)] for _ in range(M)]
    B = [[0.1 * rng.standard_normal((n, 1)) for _ in range(M)] for _ in range(M)]
    Q = [np.eye(M * n)] * M
    p = DistributedProblem.create(A, B, Q, [np.eye(1)] * M, rho=[1, 0.5, 2],
                                  u_lower=[[-1]] * M, u_upper=[[1]] * M, N=5)
    _fail_first_solves(monkeypatch, None)
    t = design_terminal(p, Reformulation.of(p), [1.0] * M, [1.0] * M)
    assert t.method == 'dd/min_trace' and t.info['route'] == 'dd/min_trace/highs'
    assert len(t.info['attempts']) == 4 and t.certificate.ok


def test_infeasible_problem_is_refused_with_a_farkas_certificate():
    p = random_problem(3, a_scale=0.9, q_coupling=1.0, q_diag=0.5)
    r = Reformulation.of(p)
    with pytest.raises(InfeasibleDesignError, match='Farkas certificate') as info:
        DnCDesign.build(p, ONES, ONES)
    ev = info.value.evidence
    assert ev['certified']
    # check the certificate in numpy: Z >= 0, G_i = S_i(AK Z AK' - Z)S_i' >= -eps I,
    # <Z, W> > 0, so any solution has trace(Pbar) >= (<Z, W>) / eps, far above trace(Phat)
    K = terminal_gains(r, ONES, ONES)
    Z = np.zeros((p.n_total,) * 2)      # Z on the LMI pattern's cliques (here: one clique)
    for k, v in ev['Z_entries'].items():
        x, y = map(int, k.split(','))
        Z[x, y] = Z[y, x] = v
    for c in chordal_cliques(lmi_pattern(p, r, K)):
        assert np.linalg.eigvalsh(Z[np.ix_(c, c)]).min() >= 0.0
    assert abs(np.trace(Z) - 1) < 1e-9
    AK = block_diag(*closed_loops(r, K))
    D = AK @ Z @ AK.T - Z
    eps = -min(np.linalg.eigvalsh(D[np.ix_(ix, ix)]).min() for ix in _subsystem_Pbar_maps(p, r))
    zw = float(np.sum(lyapunov_weight(r, K) * Z))
    assert zw > 0 and zw / max(eps, 1e-300) >= 1e3 * np.trace(solve_phat(r, K))


def test_chordal_route_falls_back_too(monkeypatch):
    p = random_problem(2)
    _fail_first_solves(monkeypatch, 1)
    t = design_terminal(p, Reformulation.of(p), ONES, ONES, structure='chordal')
    assert t.info['requested'] == 'lmi-chordal/closest/clarabel'
    assert t.info['route'] == 'lmi-chordal/min_trace/clarabel' and t.certificate.ok
    with pytest.raises(ValueError, match='structure'):
        design_terminal(p, Reformulation.of(p), ONES, ONES, structure='banded')


def _estimates(p):
    r = Reformulation.of(p)
    K = terminal_gains(r, [1.0] * p.M, [1.0] * p.M)
    cl = chordal_cliques(lmi_pattern(p, r, K))
    return {s: sdp_memory_estimate(p, r, cl, 'lmi', s)['bytes'] for s in ('clarabel', 'scs')}


def test_sdp_route_over_the_memory_limit_is_skipped_and_logged():
    """A limit between SCS's and Clarabel's estimate: the three Clarabel routes are not
    started (logged with estimate and limit), and the chain goes on to a certified design."""
    p = random_problem(2)
    est = _estimates(p)
    assert est['scs'] < est['clarabel']
    limit = 0.5 * (est['scs'] + est['clarabel'])
    t = design_terminal(p, Reformulation.of(p), ONES, ONES, memory_limit=limit)
    assert t.certificate.ok and t.info['fallback']
    assert t.info['route'] in ('lmi/min_trace/scs/normalized', 'dd/min_trace/highs')
    skipped = [a for a in t.info['attempts'] if a['outcome'] == 'skipped']
    assert [a['route'] for a in skipped] == ['lmi/closest/clarabel', 'lmi/min_trace/clarabel',
                                             'lmi/closest/clarabel/normalized']
    for a in skipped:
        assert a['memory_estimate_bytes'] == est['clarabel'] and a['memory_limit_bytes'] == limit
        assert 'estimated memory' in a['message'] and '> limit' in a['message']
    d = DnCDesign.build(p, ONES, ONES, memory_limit=limit)
    assert d.terminal.info['attempts'][0]['outcome'] == 'skipped'
    json.dumps(d.to_dict())


def test_no_sdp_fits_ends_in_the_lp_or_a_refusal_that_says_why():
    # the LP certifies this weakly coupled plant: every SDP skipped, then the LP
    rng = np.random.default_rng(0)
    M, n = 3, 2
    A = [[0.05 * rng.standard_normal((n, n)) for _ in range(M)] for _ in range(M)]
    B = [[0.1 * rng.standard_normal((n, 1)) for _ in range(M)] for _ in range(M)]
    p = DistributedProblem.create(A, B, [np.eye(M * n)] * M, [np.eye(1)] * M, rho=[1, 0.5, 2],
                                  u_lower=[[-1]] * M, u_upper=[[1]] * M, N=5)
    t = design_terminal(p, Reformulation.of(p), [1.0] * M, [1.0] * M, memory_limit=1.0)
    assert t.info['route'] == 'dd/min_trace/highs' and t.certificate.ok
    assert [a['outcome'] for a in t.info['attempts']] == ['skipped'] * 4
    # an infeasible instance: the LP fails, the Farkas SDP does not fit either: a refusal
    # that names every skipped route and why infeasibility was not certified
    p = random_problem(3, a_scale=0.9, q_coupling=1.0, q_diag=0.5)
    with pytest.raises(DesignError) as info:
        design_terminal(p, Reformulation.of(p), ONES, ONES, memory_limit=1.0)
    assert not isinstance(info.value, InfeasibleDesignError)
    msg = str(info.value)
    assert 'infeasibility could not be certified (the certificate SDP is skipped: estimated ' \
           'memory' in msg
    assert msg.count(': skipped: estimated memory') == 4 and 'dd/min_trace/highs' in msg
    # without the fallback chain the requested route is refused, not started
    with pytest.raises(DesignError, match=r'lmi/closest/clarabel: skipped: estimated memory'):
        design_terminal(p, Reformulation.of(p), ONES, ONES, memory_limit=1.0, fallback=False)


def test_memory_estimate_follows_the_cones():
    """Fully coupled: one dense cone, Clarabel's block grows like nhat^4; the neighbour plant:
    Clarabel's cones are the small cliques, so its dense route stays small."""
    from dnc_mpc_ros.core.terminal import default_memory_limit
    from dnc_mpc_ros.examples.generated import neighbour_plant
    full = [_estimates(random_problem(0, M=M, n_max=1))['clarabel'] for M in (6, 8, 12)]
    assert full[0] < full[1] < full[2] and full[2] > 4 * 2 ** 30     # M = 12: over 4 GiB
    assert _estimates(neighbour_plant(32))['clarabel'] < 0.2 * 2 ** 30
    assert 0 < default_memory_limit() <= 4 * 2 ** 30
