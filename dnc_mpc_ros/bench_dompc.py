"""do-mpc beside us: our centralized vehicle MPC solved by do-mpc (optional).

do-mpc (``requirements/bench.txt``, never a default dependency) gets exactly the problem our
:class:`~dnc_mpc_ros.core.solvers.CentralizedQP` solves: the model in the D&C coordinates
(``xbar+ = Abar xbar + sum_j Bbar_j u_j``, the non-minimal realization of the vehicle's 7
states and 4 inputs), stage weight ``Qbar``, input weights ``rho_j R_j``, terminal weight
``Pbar``, the torque bounds, ``N = 8``, as a discrete-time do-mpc model (IPOPT through
CasADi, do-mpc's default). do-mpc has no terminal polytope (its nonlinear constraints act on
every stage), so the two are compared and timed on states where our terminal constraints are
inactive: there the two problems have the same optimum (a convex problem whose optimum
leaves a constraint inactive is also optimal without it). Before timing, every state's
do-mpc plan is checked against ours.
"""
from __future__ import annotations

import contextlib
import io
import statistics
import time
import warnings
from typing import Sequence

import numpy as np
from scipy.linalg import block_diag

#: do-mpc's plan must equal ours to this (relative to the torque bound), else no timing
PLAN_TOL = 1e-4


def available() -> str | None:
    """None when do-mpc can be imported, else the one-line reason."""
    try:
        with warnings.catch_warnings(), contextlib.redirect_stdout(io.StringIO()):
            warnings.simplefilter('ignore')
            import do_mpc  # noqa: F401
    except ImportError as exc:
        return (f'do-mpc not installed ({exc.name or exc}); pip install -r '
                'requirements/bench.txt')
    return None


def make_dompc(design, tol: float = 1e-10):
    """A do-mpc MPC of ``design``'s centralized problem (without the terminal polytope)."""
    with warnings.catch_warnings(), contextlib.redirect_stdout(io.StringIO()):
        warnings.simplefilter('ignore')
        import casadi as ca
        import do_mpc
    r, p = design.reform, design.problem
    A = r.Abar_full()
    B = np.hstack([r.Bbar(j) for j in range(design.M)])
    Q, R, P = r.Qbar, block_diag(*r.R), np.asarray(design.terminal.Pbar)
    n, m = B.shape
    model = do_mpc.model.Model('discrete')
    x = model.set_variable('_x', 'x', shape=(n, 1))
    u = model.set_variable('_u', 'u', shape=(m, 1))
    model.set_rhs('x', ca.mtimes(ca.DM(A), x) + ca.mtimes(ca.DM(B), u))
    model.set_expression('lterm', ca.bilin(ca.DM(Q), x, x) + ca.bilin(ca.DM(R), u, u))
    model.set_expression('mterm', ca.bilin(ca.DM(P), x, x))
    model.setup()
    mpc = do_mpc.controller.MPC(model)
    mpc.settings.n_horizon = design.N
    mpc.settings.t_step = 1.0
    mpc.settings.store_full_solution = False
    mpc.settings.nlpsol_opts = {'ipopt.print_level': 0, 'print_time': 0, 'ipopt.sb': 'yes',
                                'ipopt.tol': tol}
    mpc.set_objective(lterm=model.aux['lterm'], mterm=model.aux['mterm'])
    mpc.set_rterm(u=0.0)
    lo, hi = p.input_bounds()
    mpc.bounds['lower', '_u', 'u'] = lo
    mpc.bounds['upper', '_u', 'u'] = hi
    with warnings.catch_warnings(), contextlib.redirect_stdout(io.StringIO()):
        warnings.simplefilter('ignore')
        mpc.setup()
        mpc.x0 = np.zeros((n, 1))
        mpc.set_initial_guess()
    return mpc


def dompc_plan(mpc, xbar0: np.ndarray, N: int) -> tuple[np.ndarray, float]:
    """``(U as (N, m), wall time of make_step in s)``."""
    x0 = np.asarray(xbar0, float).reshape(-1, 1)
    with warnings.catch_warnings(), contextlib.redirect_stdout(io.StringIO()):
        warnings.simplefilter('ignore')
        t0 = time.perf_counter()
        mpc.make_step(x0)
        dt = time.perf_counter() - t0
    U = np.array([np.asarray(mpc.opt_x_num['_u', k, 0]).ravel() for k in range(N)])
    return U, dt


def bench_dompc(design, states: Sequence[np.ndarray], ours_median_us: dict) -> dict:
    """Check do-mpc's plan against ours on every usable state, then time it per step."""
    reason = available()
    if reason:
        return {'skipped': reason}
    from .core.solvers import CentralizedQP
    cen = CentralizedQP(design)
    mpc = make_dompc(design)
    N, M = design.N, design.M
    lo, hi = design.problem.input_bounds()
    span = float(np.max(hi - lo))
    usable, errs, times = [], [], []
    for xbar in states:
        parts = design.reform.split(xbar)
        sol = cen.solve(parts)
        if not sol.ok:
            continue
        slack = cen.hf - (cen._Ht @ sol.U + np.concatenate(
            [cen.Hf_Phi[j] @ parts[j] for j in range(M)]))
        if slack.size and slack.min() <= 1e-6:
            continue                    # our terminal set binds: not do-mpc's problem
        ours = np.column_stack([U[:, 0] for U in cen.split(sol.U)])   # (N, m)
        theirs, dt = dompc_plan(mpc, xbar, N)
        errs.append(float(np.abs(theirs - ours).max()) / span)
        usable.append(xbar)
        times.append(dt)
    if not usable:
        return {'skipped': 'no state with inactive terminal constraints'}
    worst = max(errs)
    if worst > PLAN_TOL:
        return {'skipped': f'do-mpc plan differs from ours: max |dU| / span = {worst:.2e} > '
                           f'{PLAN_TOL:g}', 'plan_error_max': worst}
    # timing: a second pass, warm as in use (the plans are already checked)
    times = [dompc_plan(mpc, xbar, N)[1] for xbar in usable]
    med = 1e6 * statistics.median(times)
    return {'median_us': med, 'p99_us': 1e6 * float(np.percentile(times, 99)),
            'count': len(times), 'plan_error_max': worst, 'plan_tol': PLAN_TOL,
            'states_skipped_terminal_active': len(states) - len(usable),
            'ratio_dompc_over_centralized': med / ours_median_us['centralized'],
            'ratio_dompc_over_local': med / ours_median_us['local'],
            'do_mpc_version': _version()}


def _version() -> str:
    import do_mpc
    return str(do_mpc.__version__)
