"""The QP backends (DAQP, OSQP) against each other and an independent Clarabel reference.

Random instances of the sizes of the condensed QPs (academic-like and vehicle-like: 8
variables, 20-34 terminal rows; centralized: 24 and 32 variables), with constraints active
and inactive, and infeasible ones; the real designs' local, cooperative and centralized QPs
at random states; failures reported as failures; the closed loops equal with either backend.
Timing is measured by ``dnc-mpc bench``, never asserted here.
"""
from __future__ import annotations

import re
import warnings

import cvxpy as cp
import numpy as np
import pytest

from dnc_mpc_ros.errors import ConfigError, SolverError
from dnc_mpc_ros.core.qp_backends import BACKENDS, DAQP_INF, make_backend
from dnc_mpc_ros.core.solvers import (FEASIBILITY_TOL, UNCONSTRAINED, CentralizedQP,
                                      CooperativeNode, DnCMPC, LocalQP, SolverSettings,
                                      solve_sample)
from dnc_mpc_ros.examples.academic import load_academic

TOL = 1e-8


def _agree(x, ref) -> float:
    """Largest deviation, relative to the scale of the solution (at least 1)."""
    return float(np.max(np.abs(np.asarray(x) - ref)) / max(1.0, np.max(np.abs(ref))))


def _clarabel(P, q, Ht, ht, lb, ub):
    """``min 0.5 x'Px + q'x``, ``lb <= x <= ub``, ``Ht x <= ht``: Clarabel (via cvxpy) finds
    the optimum and so its active set, on which the KKT equations are then solved exactly
    (an interior-point answer alone is good to about 1e-8 at best, the accuracy asked of
    the backends); the KKT conditions are checked, so the answer is certified whatever
    Clarabel's accuracy. None when infeasible."""
    def problem():
        x = cp.Variable(P.shape[0])
        obj = 0.5 * cp.quad_form(x, cp.psd_wrap(0.5 * (P + P.T))) + q @ x
        return x, cp.Problem(cp.Minimize(obj), [x >= lb, x <= ub, Ht @ x <= ht])
    x, prob = problem()
    with warnings.catch_warnings():   # 'may be inaccurate': the KKT check below decides
        warnings.simplefilter('ignore', UserWarning)
        try:
            prob.solve(solver=cp.CLARABEL, tol_gap_abs=1e-12, tol_gap_rel=1e-12,
                       tol_feas=1e-12, max_iter=500)
        except cp.error.SolverError:      # too tight for this instance: Clarabel's defaults
            x, prob = problem()
            prob.solve(solver=cp.CLARABEL)
    if prob.status in ('infeasible', 'infeasible_inaccurate'):
        return None
    assert prob.status in ('optimal', 'optimal_inaccurate'), prob.status
    n = P.shape[0]
    G = np.vstack([np.eye(n), -np.eye(n), Ht])
    g = np.concatenate([ub, -lb, ht])
    act = np.flatnonzero(g - G @ x.value <= 1e-6 * (1.0 + np.abs(g)))
    K = np.block([[P, G[act].T], [G[act], np.zeros((act.size, act.size))]])
    rhs = np.concatenate([-q, g[act]])
    sol = np.linalg.lstsq(K, rhs, rcond=None)[0]
    xs, lam = sol[:n], sol[n:]
    # KKT, which certify the unique optimum: stationarity and the active rows held with
    # equality (the system solved), multipliers >= 0, every row satisfied
    assert np.max(np.abs(K @ sol - rhs)) <= 1e-9 * max(1.0, float(np.max(np.abs(rhs))))
    assert np.all(lam >= -1e-9 * max(1.0, float(np.max(np.abs(lam), initial=0.0))))
    assert np.max(G @ xs - g) <= 1e-9 * max(1.0, float(np.max(np.abs(g))))
    return xs


def _random_qp(rng, n, mt, kind, scale=1.0, cond=1e3):
    """A random strictly convex QP of ``n`` variables, box and ``mt`` terminal-like rows.

    ``kind``: ``'active'`` (the unconstrained optimum violates a constraint), ``'inactive'``
    (it is strictly feasible) or ``'infeasible'`` (two rows contradict the box)."""
    Qr, _ = np.linalg.qr(rng.standard_normal((n, n)))
    P = Qr @ np.diag(np.logspace(0, np.log10(cond), n)) @ Qr.T
    P = 0.5 * (P + P.T)
    lb, ub = -scale * np.ones(n), scale * np.ones(n)
    Ht = rng.standard_normal((mt, n))
    ht = np.abs(Ht).sum(axis=1) * scale * rng.uniform(0.2, 0.8, mt)  # 0 strictly inside
    if kind == 'inactive':
        xu = rng.uniform(-0.05, 0.05, n) * scale
    else:
        xu = rng.uniform(-3, 3, n) * scale
    q = -P @ xu
    if kind == 'infeasible':
        Ht[0], ht[0] = np.eye(n)[0], -2.0 * scale       # x_0 <= -2 scale < lb
    return P, q, Ht, ht, lb, ub


SIZES = {'academic-local': (8, 20, 1.0, 1e3), 'vehicle-local': (8, 34, 300.0, 1e5),
         'academic-cen': (24, 66, 1.0, 1e3), 'vehicle-cen': (32, 130, 300.0, 1e5)}
KINDS = ('active', 'inactive', 'infeasible')


@pytest.mark.parametrize('size', list(SIZES))
@pytest.mark.parametrize('kind', KINDS)
def test_random_qps_daqp_osqp_and_clarabel_agree(size, kind):
    """Each backend on the product's path (:func:`solve_sample`, with the shortcut where it
    is on by default: OSQP, whose answers without an active constraint cannot be polished)."""
    n, mt, scale, cond = SIZES[size]
    rng = np.random.default_rng(100 * list(SIZES).index(size) + KINDS.index(kind))
    worst = {b: 0.0 for b in BACKENDS}
    for _ in range(10):
        P, q, Ht, ht, lb, ub = _random_qp(rng, n, mt, kind, scale, cond)
        ref = _clarabel(P, q, Ht, ht, lb, ub)
        Hinv = np.linalg.inv(0.5 * P)
        for b in BACKENDS:
            st = SolverSettings(qp_backend=b)
            be = make_backend(P, Ht, lb, ub, ht, st, FEASIBILITY_TOL)
            sol = solve_sample(be, Hinv, q, lb, ub, Ht, ht, lambda x: 0.0, 0.0, st.shortcut)
            x, status = sol.x, sol.status
            if kind == 'infeasible':
                assert ref is None
                assert x is None, (b, status)           # never reported as solved
                assert 'infeasible' in status, (b, status)
                continue
            assert x is not None, (b, status)
            assert status in ('solved', UNCONSTRAINED), (b, status)
            worst[b] = max(worst[b], _agree(x, ref))
        if kind == 'active':      # some constraint binds at the reference
            assert max(np.max(Ht @ ref - ht), np.max(np.abs(ref)) - scale) > -1e-7
    assert max(worst.values()) < TOL, worst


@pytest.fixture(scope='module')
def academic():
    ex = load_academic()
    return ex, ex.design()


def _states(d, rng, count, spread):
    return [d.reform.to_xbar(rng.uniform(-spread, spread, size=d.problem.n_total))
            for _ in range(count)]


def _local_data(qp: LocalQP, x0, coupling=None):
    q = 2.0 * (qp.F @ x0) + (0.0 if coupling is None else 2.0 * coupling)
    return 2.0 * qp.H, q, qp.Hf_Gamma, qp.hf - qp.Hf_Phi @ x0, qp.lb, qp.ub


def _vehicle_states(count):
    """Vehicle states as ``dnc-mpc bench`` draws them, at 3 times its spread (constraints
    bind in about a fifth of the local QPs)."""
    from dnc_mpc_ros.cli.vehicle import build

    ctrl = build('cornering')[0]
    est = ctrl.make_estimator('value_optimal')
    rng = np.random.default_rng(5)
    scale = 3.0 * np.array([1.0, np.radians(2), np.radians(5), 3.0, 3.0, 3.0, 3.0])
    return ctrl.design, [np.concatenate(est.update(rng.uniform(-1, 1, 7) * scale))
                         for _ in range(count)]


@pytest.mark.parametrize('which', ['academic', 'vehicle'])
def test_design_qps_agree_across_backends_and_reference(academic, which):
    """The designs' local, cooperative and centralized QPs at random states (both regimes),
    with each backend, against Clarabel."""
    if which == 'academic':
        d = academic[1]
        states = _states(d, np.random.default_rng(3), 25, 8.0)
    else:
        d, states = _vehicle_states(25)
    # DAQP with and without the shortcut, OSQP with it (its default: without it, an answer
    # with no active constraint cannot be polished and is good to about 1e-7 only)
    variants = [SolverSettings(qp_backend='daqp'),
                SolverSettings(qp_backend='daqp', unconstrained_shortcut=True),
                SolverSettings(qp_backend='osqp')]
    qps = [[LocalQP(d, j, st) for j in range(d.M)] for st in variants]
    cens = [CentralizedQP(d, st) for st in variants]
    coops = [CooperativeNode(d, 1, 1.0 / d.M, st) for st in variants]
    seen = set()
    worst = np.zeros(len(variants))
    for xbar in states:
        parts = d.reform.split(xbar)
        refs = []
        for j in range(d.M):
            ref = _clarabel(*_local_data(qps[0][j], parts[j]))
            refs.append(ref)
            for v in range(len(variants)):
                sol = qps[v][j].solve(parts[j])
                if ref is None:
                    assert not sol.ok
                    continue
                assert sol.ok, sol.status
                seen.add(sol.status)
                worst[v] = max(worst[v], _agree(sol.U.ravel(), ref))
        if any(r is None for r in refs):
            continue
        U = [r.reshape(d.N, -1) for r in refs]
        c = coops[0].qp.coupling_vector(parts, U)
        ref = _clarabel(*_local_data(coops[0].qp, parts[1], c))
        for v in range(len(variants)):
            sol = coops[v].qp.solve(parts[1], coupling=c)
            assert sol.ok, sol.status
            worst[v] = max(worst[v], _agree(sol.U.ravel(), ref))
        cq = cens[0]
        q = np.concatenate([2.0 * sum(cq.F[j][l] @ parts[l] for l in range(d.M))
                            for j in range(d.M)])
        ht = cq.hf - np.concatenate([cq.Hf_Phi[j] @ parts[j] for j in range(d.M)])
        ref = _clarabel(2.0 * cq.H, q, cq.Ht.toarray(), ht, cq.lb, cq.ub)
        for v in range(len(variants)):
            sol = cens[v].solve(parts)
            assert sol.ok, sol.status
            worst[v] = max(worst[v], _agree(sol.U, ref))
    assert {'solved', UNCONSTRAINED} <= seen          # both regimes were exercised
    assert np.all(worst < TOL), dict(zip([(v.qp_backend, v.shortcut) for v in variants], worst))


def test_infeasible_and_failed_solves_fall_back_and_say_so(academic):
    _, d = academic
    huge = d.reform.to_xbar(np.full(d.problem.n_total, 1e4))
    parts = d.reform.split(huge)
    for b in BACKENDS:
        sol = LocalQP(d, 0, SolverSettings(qp_backend=b)).solve(parts[0])
        assert not sol.ok and 'infeasible' in sol.status, (b, sol.status)
        assert np.all(np.isnan(sol.U))
        step = DnCMPC(d, SolverSettings(qp_backend=b)).step(huge)
        assert all(step.fallback)
        assert all(s.startswith('fallback: terminal controller (') and 'infeasible' in s
                   for s in step.status), step.status
    # a failed solve leaves nothing behind: the next one (hot-started) is the fresh answer
    rng = np.random.default_rng(1)
    for b in BACKENDS:
        qp = LocalQP(d, 0, SolverSettings(qp_backend=b))
        for x in _states(d, rng, 10, 8.0):
            x0 = d.reform.split(x)[0]
            assert not qp.solve(parts[0]).ok
            sol, fresh = qp.solve(x0), LocalQP(d, 0, SolverSettings(qp_backend=b)).solve(x0)
            assert sol.ok and np.max(np.abs(sol.U - fresh.U)) < 1e-9
    # an iteration limit is a failure, not a solution
    rng = np.random.default_rng(0)
    qp = LocalQP(d, 0, SolverSettings(qp_backend='daqp', max_iter=1))
    statuses = {qp.solve(d.reform.split(x)[0]).status for x in _states(d, rng, 20, 8.0)}
    assert 'iteration limit' in statuses
    with pytest.raises(ValueError, match='qp_backend'):
        SolverSettings(qp_backend='quadprog')


def test_shortcut_default_where_it_wins():
    assert SolverSettings(qp_backend='osqp').shortcut
    assert not SolverSettings(qp_backend='daqp').shortcut
    assert SolverSettings(qp_backend='daqp', unconstrained_shortcut=True).shortcut


def test_academic_closed_loops_equal_with_either_backend(academic):
    from dnc_mpc_ros.examples.academic import closed_loops

    ex, d = academic
    loops = {b: closed_loops(ex, d, 40, SolverSettings(qp_backend=b)) for b in BACKENDS}
    for name in loops['daqp']:
        a, o = loops['daqp'][name]['closed_loop_cost'], loops['osqp'][name]['closed_loop_cost']
        assert a == pytest.approx(o, rel=1e-8, abs=1e-8), name


def test_controller_config_carries_the_backend_to_the_nodes():
    from dnc_mpc_ros.vehicle_control.controller import ControllerConfig, load_controller_config

    assert load_controller_config().qp_backend == ControllerConfig().qp_backend == \
        SolverSettings().qp_backend
    cfg = load_controller_config(qp_backend='osqp')
    assert cfg.solver_settings == SolverSettings(qp_backend='osqp')
    with pytest.raises(ConfigError, match='qp_backend'):
        load_controller_config(qp_backend='bogus')


def test_vehicle_closed_loops_equal_with_either_backend():
    from dnc_mpc_ros.nodes.sample_logic import (CentralizedControllerCore,
                                                   WheelControllerCore)
    from dnc_mpc_ros.vehicle_control.closed_loop import run_closed_loop
    from dnc_mpc_ros.cli.vehicle import build

    costs = {}
    for b in BACKENDS:
        ctrl, plant, scenario, p_of_t = build('cornering', qp_backend=b)
        assert WheelControllerCore(ctrl, 'front_left').node.qp.backend.name == b
        assert CentralizedControllerCore(ctrl).mpc.qp.backend.name == b
        for mode, it in (('centralized', 0), ('dnc', 0), ('dnc_iter', 2)):
            rec = run_closed_loop(ctrl, plant, scenario, p_of_t, mode, it)
            costs[b, mode] = rec.cost
            assert rec.fallbacks == 0
    for mode in ('centralized', 'dnc', 'dnc_iter'):
        assert costs['daqp', mode] == pytest.approx(costs['osqp', mode], rel=1e-8), mode


# --- each backend's contract on small problems: what solve() returns and when -------------
def _violation(x, lb, ub, Ht, ht) -> float:
    """The largest constraint violation of ``x`` (0 if feasible): what ``residual`` means."""
    x = np.asarray(x)
    return float(max(0.0, np.max(lb - x), np.max(x - ub), np.max(Ht @ x - ht)))


def test_osqp_accepts_an_inaccurate_answer_only_within_the_residual_tolerance():
    """qp_backends and solve_sample: an answer OSQP reports as 'solved inaccurate' (at its
    iteration limit, passing only OSQP's looser termination test) is returned only if
    ``residual(x)``, the largest constraint violation of that very answer, is at most
    ``residual_tol``, the tolerance itself included; just below it, x is None. The status is
    OSQP's either way."""
    P, q, Ht, ht, lb, ub = _random_qp(np.random.default_rng(7), 8, 20, 'active')
    loose = dict(qp_backend='osqp', eps_abs=1e-4, eps_rel=1e-4, polish=False,
                 adaptive_rho=False)
    for k in range(1, 1000):     # the first iteration limit that OSQP stops at inaccurately
        st = SolverSettings(max_iter=k, **loose)
        x, status, _ = make_backend(P, Ht, lb, ub, ht, st, np.inf).solve(q, ht, lambda x: 0.0)
        if status != 'maximum iterations reached':
            break
    assert status == 'solved inaccurate' and x is not None, (k, status)
    r = _violation(x, lb, ub, Ht, ht)
    for tol, accepted in ((r, True), (np.nextafter(r, -np.inf), False)):
        seen = []

        def residual(y, seen=seen):
            seen.append(y)
            return _violation(y, lb, ub, Ht, ht)

        be = make_backend(P, Ht, lb, ub, ht, st, tol)
        y, status, iters = be.solve(q, ht, residual)
        assert status == 'solved inaccurate' and iters == k
        assert len(seen) == 1 and np.array_equal(seen[0], x)   # the answer's own residual
        assert (y is not None) == accepted, (tol, r)
        if accepted:
            np.testing.assert_array_equal(y, x)


def test_a_solved_status_with_a_non_finite_answer_is_no_solution(monkeypatch):
    """qp_backends: x is None when the backend reports an optimum with non-finite entries.
    DAQP does so by itself for a NaN in ``q`` (exit flag 1, x NaN): the status then says
    so, 'daqp: non-finite solution', in the package's lower-case wording. OSQP is made to by
    a subclass of ``osqp.OSQP`` that returns its answer with a NaN entry and the status
    'solved'."""
    import osqp

    P, q, Ht, ht, lb, ub = _random_qp(np.random.default_rng(8), 8, 20, 'active')
    be = make_backend(P, Ht, lb, ub, ht, SolverSettings(qp_backend='daqp'), FEASIBILITY_TOL)
    bad = q.copy()
    bad[0] = np.nan
    x, status, iters = be.solve(bad, ht)
    assert x is None and status == 'daqp: non-finite solution' and isinstance(iters, int)

    class NaNAnswer(osqp.OSQP):
        def solve(self, *args, **kwargs):
            res = super().solve(*args, **kwargs)
            res.x = np.where(np.arange(res.x.size) == 0, np.nan, res.x)
            return res

    monkeypatch.setattr(osqp, 'OSQP', NaNAnswer)
    be = make_backend(P, Ht, lb, ub, ht, SolverSettings(qp_backend='osqp'), FEASIBILITY_TOL)
    x, status, _ = be.solve(q, ht, lambda y: _violation(y, lb, ub, Ht, ht))
    assert status == 'solved' and x is None


def test_a_failed_osqp_solve_is_returned_not_raised_and_warns_nothing():
    """A failure comes back as ``(None, status, iterations)``: OSQP raises on a failed solve
    when told to, and warns (PendingDeprecationWarning) that this will become its default
    when not told; the backend tells it not to raise, so an infeasible QP, with every
    warning an error, gives OSQP's 'primal infeasible' and no warning."""
    P, q, Ht, ht, lb, ub = _random_qp(np.random.default_rng(9), 8, 20, 'infeasible')
    be = make_backend(P, Ht, lb, ub, ht, SolverSettings(qp_backend='osqp'), FEASIBILITY_TOL)
    with warnings.catch_warnings():
        warnings.simplefilter('error')
        x, status, iters = be.solve(q, ht, lambda y: _violation(y, lb, ub, Ht, ht))
    assert x is None and status == 'primal infeasible' and iters > 0


@pytest.mark.parametrize('backend', BACKENDS)
@pytest.mark.parametrize('sparse_Ht', [False, True], ids=['dense Ht', 'sparse Ht'])
def test_integer_problem_data_states_the_same_qp(backend, sparse_Ht):
    """Integer arrays ``P``, ``Ht`` (dense or scipy.sparse), ``lb``, ``ub``, ``ht`` are the
    QP of their float values (DAQP itself takes only float64 buffers): the backend solves
    it, also after a fractional ``ht`` (the sample's update), to the Clarabel/KKT optimum."""
    import scipy.sparse as sp

    P = np.array([[4, 1, 0], [1, 3, 1], [0, 1, 2]])
    Ht = np.array([[1, 1, 1], [1, -1, 0]])
    lb, ub, ht = np.array([-2, -2, -2]), np.array([2, 2, 2]), np.array([1, 0])
    q = np.array([-8.0, -6.0, -4.0])
    be = make_backend(P, sp.csc_matrix(Ht) if sparse_Ht else Ht, lb, ub, ht,
                      SolverSettings(qp_backend=backend), FEASIBILITY_TOL)
    f = [np.asarray(a, dtype=float) for a in (P, Ht, lb, ub)]
    for h in (ht, np.array([0.5, -0.25])):
        ref = _clarabel(f[0], q, f[1], h.astype(float), f[2], f[3])
        assert np.max(Ht @ ref - h) > -1e-9       # a terminal row binds: ht matters
        x, status, _ = be.solve(q, h, lambda y, h=h: _violation(y, lb, ub, Ht, h))
        assert status == 'solved', status
        assert _agree(x, ref) < TOL


@pytest.mark.parametrize('backend', BACKENDS)
def test_an_empty_box_is_refused_at_setup(backend):
    """make_backend: SolverError if the setup fails. A box with ``lb > ub`` for one variable
    holds no point; each backend's setup checks the bounds it is given and refuses it, rather
    than solving per sample with bounds it did not check."""
    P, q, Ht, ht, lb, ub = _random_qp(np.random.default_rng(10), 8, 20, 'active')
    lb[3], ub[3] = 0.5, -0.5
    with pytest.raises(SolverError, match=f'(?i){backend} setup failed'):
        make_backend(P, Ht, lb, ub, ht, SolverSettings(qp_backend=backend), FEASIBILITY_TOL)


def test_daqp_refuses_a_terminal_bound_below_its_infinity():
    """The terminal rows are one-sided: their lower bound is ``-DAQP_INF``, DAQP's minus
    infinity. A right-hand side below it (-2e30, still finite: solve_sample passes it on)
    crosses that lower bound, and DAQP's update refuses the bounds: no solution, a status that
    says the update failed and gives DAQP's flag, and 0 iterations (nothing was solved). The
    next sample with a sound ``ht`` is solved as if nothing had happened."""
    P, q, Ht, ht, lb, ub = _random_qp(np.random.default_rng(11), 8, 20, 'active')
    be = make_backend(P, Ht, lb, ub, ht, SolverSettings(qp_backend='daqp'), FEASIBILITY_TOL)
    low = ht.copy()
    low[2] = -2.0 * DAQP_INF
    x, status, iters = be.solve(q, low)
    assert x is None and re.fullmatch(r'daqp update failed \(exit flag -\d+\)', status), status
    assert iters == 0
    x, status, _ = be.solve(q, ht)
    assert status == 'solved' and _agree(x, _clarabel(P, q, Ht, ht, lb, ub)) < TOL


def test_an_exit_flag_daqp_does_not_document_is_a_failure_named_by_its_number(monkeypatch):
    """qp_backends.DaqpExit: anything but SOLVED is a failure. A flag outside DAQP's table
    (here -99, from a subclass of ``daqp.Model``) gives no solution and a status (a string,
    as /diagnostics publishes it) that names the flag."""
    import daqp

    class OtherFlag(daqp.Model):
        def solve(self):
            x, fval, _, info = super().solve()
            return x, fval, -99, info

    monkeypatch.setattr(daqp, 'Model', OtherFlag)
    P, q, Ht, ht, lb, ub = _random_qp(np.random.default_rng(12), 8, 20, 'active')
    be = make_backend(P, Ht, lb, ub, ht, SolverSettings(qp_backend='daqp'), FEASIBILITY_TOL)
    x, status, _ = be.solve(q, ht)
    assert x is None and isinstance(status, str) and re.search(r'(?<!\d)-99(?!\d)', status)
