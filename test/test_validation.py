"""Every public entry point of the core validates its input and raises the package's own
error naming the argument; a solver failure is an error or a fallback that says so."""
import numpy as np
import pytest
import yaml

from dnc_mpc_ros.core.design import DnCDesign
from dnc_mpc_ros.core.terminal import design_terminal, terminal_gains
from dnc_mpc_ros.errors import ConfigError, ModelError
from dnc_mpc_ros.core.invariant import (Polytope, check_ball_invariance,
                                        check_polytope_invariance, maximal_invariant_set)
from dnc_mpc_ros.core.model import DistributedProblem
from dnc_mpc_ros.core.prediction import Prediction
from dnc_mpc_ros.core.solvers import (NONFINITE, CentralizedMPC, CentralizedQP,
                                      CooperativeMPC, CooperativeNode, DnCMPC, LocalQP,
                                      make_strategy, solve_sample)
from dnc_mpc_ros.core.transform import Reformulation, block_offsets
from dnc_mpc_ros.examples.academic import load_academic
from dnc_mpc_ros.paths import config_file


@pytest.fixture(scope='module')
def design():
    return load_academic().design()


def _raises(field: str, func, *args, **kwargs) -> ModelError:
    """``func`` raises ModelError whose field is ``field`` and whose message names it."""
    with pytest.raises(ModelError) as info:
        func(*args, **kwargs)
    assert info.value.field == field, str(info.value)
    assert str(info.value).startswith(f'{field}:')
    return info.value


def _problem(**over):
    """An M = 2 problem with scalar blocks; keyword arguments replace its fields."""
    kw = dict(A=[[[[0.9]], [[0.8]]], [[[1.1]], [[0.7]]]],
              B=[[[[1.0]], [[0.5]]], [[[0.3]], [[1.0]]]],
              Q=[np.eye(2), np.eye(2)], R=[np.eye(1), np.eye(1)], rho=[1.0, 1.0],
              u_lower=[[-1.0], [-1.0]], u_upper=[[1.0], [1.0]], N=4)
    kw.update(over)
    return DistributedProblem.create(**kw)


# ------------------------------------------------------------------ the state, per sample
STRATEGIES = [DnCMPC, CentralizedMPC, lambda d: CooperativeMPC(d, 2),
              lambda d: CooperativeMPC(d, 1, init='dnc')]


@pytest.mark.parametrize('make', STRATEGIES)
def test_state_with_inf_is_rejected_not_solved(design, make):
    """Old: an inf state reached OSQP (a failed update, a stale solution called 'solved')."""
    x = np.ones(design.problem.n_total)
    x[4] = np.inf
    err = _raises('xbar0', make(design).step, x)
    assert 'non-finite' in str(err)


@pytest.mark.parametrize('make', STRATEGIES)
def test_state_with_nan_is_rejected(design, make):
    """Old: NaN plans, marked only as fallbacks."""
    x = np.zeros(design.problem.n_total)
    x[0] = np.nan
    _raises('xbar0', make(design).step, x)


@pytest.mark.parametrize('make', STRATEGIES)
@pytest.mark.parametrize('delta', [+2, -1])
def test_state_of_wrong_length_is_rejected(design, make, delta):
    """Old: a long state was silently truncated, a short one failed inside numpy."""
    err = _raises('xbar0', make(design).step, np.zeros(design.problem.n_total + delta))
    assert f'({design.problem.n_total},)' in str(err)


def test_local_and_centralized_qp_check_their_vectors(design):
    qp = LocalQP(design, 1)
    n = design.predictions[1].n
    _raises('xbar_j0', qp.solve, np.full(n, np.nan))
    _raises('xbar_j0', qp.solve, np.zeros(n + 1))
    _raises('coupling', qp.solve, np.zeros(n), coupling=np.full(design.N, np.inf))
    _raises('coupling', qp.solve, np.zeros(n), coupling=np.zeros(design.N + 1))
    cq = CentralizedQP(design)
    parts = design.reform.split(np.zeros(design.problem.n_total))
    _raises('xbar0_parts', cq.solve, parts[:-1])
    bad = [p.copy() for p in parts]
    bad[2][0] = np.inf
    _raises('xbar0_parts[2]', cq.solve, bad)


@pytest.mark.filterwarnings('ignore:invalid value encountered:RuntimeWarning')
def test_nonfinite_qp_data_is_never_solved(design):
    """The per-sample path itself, with either backend: non-finite data gives no plan and
    says why (it never reaches a backend: OSQP's failed update left the previous 'solved'
    result in place)."""
    qp = LocalQP(design, 0)
    ok = qp.solve(np.full(qp.n, 3.0))
    assert ok.ok
    q = np.full(qp.N * qp.m, np.inf)
    sol = solve_sample(qp.backend, qp.H_inv, q, qp.lb, qp.ub, qp.Hf_Gamma, qp.hf,
                       lambda U: 0.0, 0.0)
    assert sol.x is None and sol.status == NONFINITE and 'solved' not in sol.status.replace(
        'not solved', '')
    assert sol.iterations == 0


def test_cooperative_iterate_checks_plans(design):
    coop = CooperativeMPC(design, 1)
    parts = design.reform.split(np.zeros(design.problem.n_total))
    U = [np.zeros((design.N, 1))] * design.M
    _raises('U0', coop.iterate, np.zeros(design.problem.n_total), U[:-1], 1)
    bad = list(U)
    bad[1] = np.full((design.N, 1), np.nan)
    _raises('U0[1]', coop.iterate, np.zeros(design.problem.n_total), bad, 1)
    _raises('U[1]', coop.nodes[0].iterate, parts, bad)
    _raises('p', coop.iterate, np.zeros(design.problem.n_total), U, -1)
    assert 'must be an integer >= 0, got True' in str(
        _raises('p', coop.iterate, np.zeros(design.problem.n_total), U, True))
    _raises('parts', coop.initial_plan, parts[:-1])
    _raises('p', coop.iterate, np.zeros(design.problem.n_total), U, 1.0)
    _raises('xbar0', coop.iterate, np.zeros(design.problem.n_total + 1), U, 1)
    x0 = np.zeros(design.problem.n_total)
    assert 'expected 3 plans, got 2' in str(_raises('U0', coop.iterate, x0, U[:-1], 1))
    assert 'must be a sequence of 3 plans' in str(_raises('U0', coop.iterate, x0, 5, 1))
    odd = [U[0], [['a']] * design.N, U[2]]
    assert 'not a numeric plan' in str(_raises('U0[1]', coop.iterate, x0, odd, 1))
    zero = coop.iterate(np.zeros(design.problem.n_total), U, 0)     # p = 0: U0 unchanged
    assert all(np.array_equal(a, b) for a, b in zip(zero.U, U))
    for s in (coop, DnCMPC(design), CentralizedMPC(design)):
        _raises('xbar0', s.warm_start, np.full(design.problem.n_total, np.nan), U)
        _raises('U', s.warm_start, np.zeros(design.problem.n_total), U[:-1])
    # the node's own entry point (the ROS wheel nodes call it): every argument named
    node = coop.nodes[0]
    _raises('parts', node.iterate, parts[:-1], U)
    badp = [p.copy() for p in parts]
    badp[2][0] = np.nan
    _raises('parts[2]', node.iterate, badp, U)
    _raises('U', node.iterate, parts, U[:-1])
    _raises('state_term', node.iterate, parts, U, state_term=np.zeros(design.N + 1))
    _raises('state_term', node.iterate, parts, U, state_term=np.full(design.N, np.inf))
    _raises('xbar_j0', node.dnc_plan, np.zeros(parts[0].size + 1))
    _raises('xbar_j0', DnCMPC(design).solve_node, 1, np.full(parts[1].size, np.nan))


# ------------------------------------------------------------------ indices and options
def test_bad_node_index_names_j(design):
    """Old: IndexError (and j = -1 silently meant the last node)."""
    for j in (design.M, -1, 1.0):
        _raises('j', LocalQP, design, j)
        _raises('j', CooperativeNode, design, j, 0.5)
    _raises('j', DnCMPC(design).solve_node, design.M, np.zeros(6))
    _raises('l', design.stacked_Q, 0, design.M)
    _raises('j', design.reform.Bbar, design.M)
    _raises('weight', CooperativeNode, design, 0, 0.0)


def test_strategy_options_name_the_field(design):
    _raises('init', CooperativeMPC, design, 1, init='x')
    _raises('iterations', CooperativeMPC, design, -1)
    _raises('weights', CooperativeMPC, design, 1, weights=[0.5, 0.5])
    _raises('weights', CooperativeMPC, design, 1, weights=[np.nan, 0.5, 0.5])
    _raises('mode', make_strategy, design, 'x')
    _raises('design', LocalQP, object(), 0)


# ------------------------------------------------------------------ the model
@pytest.mark.parametrize('field, B', [
    ('B[0][1]', [[[[1.0]], [[0.5, 1.0], [2.0]]], [[[0.3]], [[1.0]]]]),      # ragged
    ('B[1][0]', [[[[1.0]], [[0.5]]], [[['a']], [[1.0]]]]),                  # non-numeric
])
def test_ragged_or_non_numeric_B_names_the_block(field, B):
    """Old: a bare numpy ValueError with no field named."""
    _raises(field, _problem, B=B)


def test_ragged_C_names_the_block():
    _raises('C[1][1]', _problem, C=[[[[1.0]], [[1.0]]], [[[1.0]], [[1.0, 2.0], [3.0]]]])
    _raises('C[0][0]', _problem, C=[[[['x']], [[1.0]]], [[[1.0]], [[1.0]]]])


def test_infinite_bounds_are_rejected_at_the_model():
    """Old: accepted, then a failure inside scipy's linprog at design time."""
    _raises('u_upper[0]', _problem, u_upper=[[np.inf], [1.0]])
    _raises('u_lower[1]', _problem, u_lower=[[-1.0], [-np.inf]])


def test_not_a_nested_list():
    _raises('A[1]', _problem, A=[[[[0.9]], [[0.8]]], 3.0])
    _raises('Q', _problem, Q=5.0)


def test_short_QL_list_names_Q_L():
    """Old: a bare IndexError inside terminal_gains."""
    p = _problem()
    _raises('Q_L', DnCDesign.build, p, [1.0], [1.0, 1.0])
    _raises('R_L', DnCDesign.build, p, [1.0, 1.0], [1.0, 1.0, 1.0])
    _raises('problem', DnCDesign.build, object(), [1.0], [1.0])


def test_terminal_gains_needs_one_weight_per_virtual_subsystem():
    """terminal_gains (and design_terminal, which has no count check of its own) refuses
    one weight too few or too many, naming the list and both counts; M weights pass."""
    p = _problem()
    r = Reformulation.of(p)
    ok = [1.0, 1.0]
    for field, QL, RL in (('Q_L', [1.0], ok), ('Q_L', [1.0] * 3, ok),
                          ('R_L', ok, [1.0]), ('R_L', ok, [1.0] * 3)):
        err = _raises(field, terminal_gains, r, QL, RL)
        assert isinstance(err, ValueError)
        given = len(QL) if field == 'Q_L' else len(RL)
        assert f'({p.M}), got {given}' in str(err)
        _raises(field, design_terminal, p, r, QL, RL)
    _raises('Q_L', terminal_gains, r, 1.0, ok)
    assert len(terminal_gains(r, ok, ok)) == p.M


@pytest.mark.parametrize('key', ['Q_L', 'R_L'])
def test_academic_config_needs_one_terminal_weight_per_subsystem(tmp_path, key):
    """A list of Q_L or R_L one weight short or one too long is refused at load, naming the
    key, the file and both counts; the shipped count loads."""
    with open(config_file('academic.yaml'), encoding='utf-8') as fh:
        cfg = yaml.safe_load(fh)
    M = len(cfg['A'])
    weights = cfg[key]
    for count in (M - 1, M + 1):
        cfg[key] = (weights * 2)[:count]
        path = tmp_path / f'{count}.yaml'
        path.write_text(yaml.safe_dump(cfg), encoding='utf-8')
        with pytest.raises(ConfigError) as info:
            load_academic(path)
        assert info.value.field == key
        assert f'({M}) in {path}, got {count}' in str(info.value)
    cfg[key] = weights
    path = tmp_path / 'ok.yaml'
    path.write_text(yaml.safe_dump(cfg), encoding='utf-8')
    assert len(getattr(load_academic(path), key.replace('_', ''))) == M


# ------------------------------------------------------------------ transform, prediction, sets
def test_transform_and_prediction_check_arguments(design):
    r = design.reform
    _raises('x', r.to_xbar, np.zeros(r.perm.size - 1))
    _raises('xbar', r.to_x, np.full(r.perm.size, np.nan))
    _raises('xbar', r.split, np.zeros(r.perm.size + 1))
    _raises('i', r.partition, r.Qbar, r.M, 0)
    _raises('Wbar', r.partition, r.Qbar[:-1], 0, 0)
    _raises('problem', Reformulation.of, object())
    _raises('n', block_offsets, np.array([[1, -1], [0, 2]]))
    _raises('n', block_offsets, np.ones((2, 3), dtype=int))
    _raises('A', Prediction.of, np.ones((2, 3)), np.ones((2, 1)), 3)
    _raises('B', Prediction.of, np.eye(2), np.ones((3, 1)), 3)
    _raises('N', Prediction.of, np.eye(2), np.ones((2, 1)), 0)
    pred = design.predictions[0]
    _raises('x0', pred.trajectory, np.zeros(pred.n + 1), np.zeros(pred.N * pred.m))
    _raises('U', pred.trajectory, np.zeros(pred.n), np.zeros(pred.N * pred.m + 1))


def test_invariant_set_functions_check_arguments():
    A, K = np.array([[0.5, 0.1], [0.0, 0.4]]), np.array([[1.0, 1.0]])
    lo, hi = np.array([-1.0]), np.array([1.0])
    f = 'maximal_invariant_set'
    _raises(f'{f}: u_upper', maximal_invariant_set, A, K, lo, [np.inf])
    _raises(f'{f}: u_lower', maximal_invariant_set, A, K, [np.nan], hi)
    _raises(f'{f}: u_lower', maximal_invariant_set, A, K, [0.5], hi)
    _raises(f'{f}: K', maximal_invariant_set, A, np.ones((1, 3)), lo, hi)
    _raises(f'{f}: A_K', maximal_invariant_set, np.ones((2, 3)), K, lo, hi)
    _raises(f'{f}: A_K', maximal_invariant_set, [[0.5, np.inf], [0, 0.1]], K, lo, hi)
    _raises(f'{f}: max_steps', maximal_invariant_set, A, K, lo, hi, max_steps=0)
    poly = maximal_invariant_set(A, K, lo, hi)
    g = 'check_polytope_invariance'
    _raises(f'{g}: poly.H', check_polytope_invariance, Polytope(H=np.ones((2, 3)),
                                                                h=np.ones(2)), A, K, lo, hi)
    long_h = Polytope(H=poly.H, h=np.ones(poly.n_facets + 3))
    _raises(f'{g}: poly.h', check_polytope_invariance, long_h, A, K, lo, hi)
    _raises(f'{g}: u_upper', check_polytope_invariance, poly, A, K, lo, [np.inf])
    _raises('check_ball_invariance: radius', check_ball_invariance, A, K, lo, hi, -1.0)
    _raises('x', poly.contains, np.zeros(3))
