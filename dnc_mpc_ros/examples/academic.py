"""The academic example of Section 6.1: three subsystems, ``n_ij = 2``, ``|u_i| <= 4``, ``N = 8``.

:func:`load_academic` builds the problem from ``config/academic.yaml``; the experiment
functions reproduce (i) Fig. 1, (ii) Table 2, (iii) the 1000 random initial states,
(iv) Fig. 2 and (v) Table 3 of the paper.
"""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Callable

import numpy as np
import yaml

from dnc_mpc_ros.core.costs import cost_breakdown, relative_loss
from dnc_mpc_ros.core.design import DnCDesign
from dnc_mpc_ros.core.model import DistributedProblem
from dnc_mpc_ros.core.solvers import (CentralizedMPC, CooperativeMPC, DnCMPC, SolverSettings,
                                      StepResult)
from dnc_mpc_ros.errors import ConfigError
from dnc_mpc_ros.paths import config_file


@dataclass(frozen=True)
class AcademicExample:
    """The problem, the LQR weights of eq. (19) ``identity``, the design choice and the
    experiments."""

    problem: DistributedProblem
    QL: tuple
    RL: tuple
    method: str
    objective: str
    experiments: dict

    def initial_state(self, key: str) -> np.ndarray:
        """The plant-wide ``x = [x_1, x_2, x_3]`` of ``experiments[key]``."""
        d = self.experiments[key]
        return np.concatenate([np.asarray(d[f'x{i + 1}'], dtype=float)
                               for i in range(self.problem.M)])

    def design(self) -> DnCDesign:
        return DnCDesign.build(self.problem, self.QL, self.RL, method=self.method,
                               objective=self.objective)


def iterations_label(p: int) -> str:
    """The paper's row names of Tables 2 and 3: ``no iters``, ``1 iter``, ``5 iters``."""
    return 'no iters' if p == 0 else f'{p} iter' if p == 1 else f'{p} iters'


def load_academic(path: str | Path | None = None) -> AcademicExample:
    """Read ``config/academic.yaml`` (or ``path``) into an :class:`AcademicExample`.

    ConfigError naming the key when one is missing, or when ``Q_L`` or ``R_L`` is not a list
    of one weight per subsystem (as many as ``A`` has rows)."""
    path = Path(path) if path is not None else config_file('academic.yaml')
    with open(path, encoding='utf-8') as fh:
        cfg = yaml.safe_load(fh)
    for key in ('A', 'B', 'Q1_blocks', 'Q_scale', 'R', 'rho', 'u_lower', 'u_upper', 'horizon',
                'Q_L', 'R_L'):
        if key not in cfg:
            raise ConfigError(key, f'missing from {path}')
    M = len(cfg['A'])
    for key in ('Q_L', 'R_L'):
        if not isinstance(cfg[key], list) or len(cfg[key]) != M:
            got = len(cfg[key]) if isinstance(cfg[key], list) else repr(cfg[key])
            raise ConfigError(key, f'needs one weight per virtual subsystem ({M}) in {path}, '
                                   f'got {got}')
    I2, E2 = np.eye(2), np.ones((2, 2))
    ident = np.asarray(cfg['Q1_blocks']['identity'], dtype=float)
    ones = np.asarray(cfg['Q1_blocks']['ones'], dtype=float)
    Q1 = np.kron(ident, I2) + np.kron(ones, E2)
    Q = [s * Q1 for s in cfg['Q_scale']]
    B = [[np.asarray(b, dtype=float).reshape(-1, 1) for b in row] for row in cfg['B']]
    problem = DistributedProblem.create(
        A=cfg['A'], B=B, Q=Q, R=[[[r]] for r in cfg['R']], rho=cfg['rho'],
        u_lower=[[v] for v in cfg['u_lower']], u_upper=[[v] for v in cfg['u_upper']],
        N=int(cfg['horizon']))
    td = cfg.get('terminal_design', {})
    return AcademicExample(problem=problem, QL=tuple(cfg['Q_L']), RL=tuple(cfg['R_L']),
                           method=td.get('method', 'lmi'),
                           objective=td.get('objective', 'closest'),
                           experiments=cfg.get('experiments', {}))


def _advance(design: DnCDesign, xbar: np.ndarray, step: StepResult) -> np.ndarray:
    """The nominal next state ``xbar+ = Abar xbar + sum_j Bbar_j u_j(0)`` eq. (11) ``reformu``."""
    r = design.reform
    out = np.empty_like(xbar)
    for j, part in enumerate(r.split(xbar)):
        out[r.slices[j]] = r.Abar[j] @ part + r.Btilde[j] @ step.U[j][0]
    return out


def _all_ok(step: StepResult) -> bool:
    return not any(step.fallback)


def fig1_costs(ex: AcademicExample, design: DnCDesign, samples: int,
               settings: SolverSettings | None = None,
               progress: Callable[[int], None] | None = None) -> dict:
    """(i): GC and CC per sample, centralized vs D&C, both from the state driven by D&C."""
    cen, dnc = CentralizedMPC(design, settings), DnCMPC(design, settings)
    xbar = design.reform.to_xbar(ex.initial_state('initial_state_1'))
    rows = []
    for k in range(samples):
        sc, sd = cen.step(xbar), dnc.step(xbar)
        bc, bd = cost_breakdown(design, xbar, sc.U), cost_breakdown(design, xbar, sd.U)
        rows.append({'k': k, 'gc_centralized': bc.gc, 'gc_dnc': bd.gc,
                     'cc_centralized': bc.cc, 'cc_dnc': bd.cc,
                     'gc_ratio': bd.gc / bc.gc if bc.gc else 1.0,
                     'ok': _all_ok(sc) and _all_ok(sd)})
        xbar = _advance(design, xbar, sd)
        if progress:
            progress(1)
    gcl = [relative_loss(r['gc_dnc'], r['gc_centralized']) for r in rows
           if r['gc_centralized'] > 1e-9]
    return {'samples': rows, 'max_gc_loss': max(gcl), 'mean_gc_loss': float(np.mean(gcl)),
            'all_solves_ok': all(r['ok'] for r in rows)}


def table2(ex: AcademicExample, design: DnCDesign, settings: SolverSettings | None = None,
           progress: Callable[[int], None] | None = None) -> dict:
    """(ii): the paper's Table 2 at the fourth sample from the second initial state.

    Three D&C samples first; then, from that common state, centralized, standard cooperative
    with 1..5 iterations (warm-started from the shifted D&C plan of the third sample, as the
    paper says) and D&C without iterations. GC loss and CC loss are relative to centralized.
    """
    dnc = DnCMPC(design, settings)
    xbar = design.reform.to_xbar(ex.initial_state('initial_state_2'))
    warmup = int(ex.experiments.get('table2_warmup_samples', 3))
    last = None
    for _ in range(warmup):
        last = dnc.step(xbar)
        xbar_prev = xbar
        xbar = _advance(design, xbar, last)
    rows = []
    sc = CentralizedMPC(design, settings).step(xbar)
    ref = cost_breakdown(design, xbar, sc.U)
    rows.append(('centralized', ref))
    for p in sorted(ex.experiments.get('table2_iterations', [1, 2, 3, 4, 5]), reverse=True):
        coop = CooperativeMPC(design, p, init='shifted', settings=settings)
        coop.warm_start(xbar_prev, last.U)
        rows.append((iterations_label(p), cost_breakdown(design, xbar, coop.step(xbar).U)))
        if progress:
            progress(1)
    sd = DnCMPC(design, settings).step(xbar)
    rows.append((iterations_label(0), cost_breakdown(design, xbar, sd.U)))
    return {'rows': [{'method': name, 'gc': b.gc, 'gc_loss': relative_loss(b.gc, ref.gc),
                      'cc': b.cc, 'cc_loss': relative_loss(b.cc, ref.cc)} for name, b in rows]}


def random_losses(ex: AcademicExample, design: DnCDesign, count: int, seed: int,
                  settings: SolverSettings | None = None,
                  progress: Callable[[int], None] | None = None) -> dict:
    """(iii): GC loss of D&C vs centralized at ``count`` random initial states.

    Definition: for each ``x(0)`` uniform in ``[-r, r]^18``, loss ``= (GC_dnc - GC_cen) /
    GC_cen`` with both plans computed at that state (one sample, the Fig. 1 measure).
    States where either QP is infeasible (terminal set unreachable in ``N`` steps) are
    counted and excluded.
    """
    rng = np.random.default_rng(seed)
    r = float(ex.experiments.get('random_range', 8.0))
    cen, dnc = CentralizedMPC(design, settings), DnCMPC(design, settings)
    losses, infeasible = [], 0
    for _ in range(count):
        x = rng.uniform(-r, r, size=design.problem.n_total)
        xbar = design.reform.to_xbar(x)
        cen.reset()
        dnc.reset()
        sc, sd = cen.step(xbar), dnc.step(xbar)
        if progress:
            progress(1)
        if not (_all_ok(sc) and _all_ok(sd)):
            infeasible += 1
            continue
        losses.append(relative_loss(cost_breakdown(design, xbar, sd.U).gc,
                                    cost_breakdown(design, xbar, sc.U).gc))
    losses_arr = np.asarray(losses)
    return {'count': count, 'feasible': int(losses_arr.size), 'infeasible': infeasible,
            'mean_gc_loss': float(losses_arr.mean()) if losses_arr.size else float('nan'),
            'worst_gc_loss': float(losses_arr.max()) if losses_arr.size else float('nan'),
            'median_gc_loss': float(np.median(losses_arr)) if losses_arr.size else float('nan'),
            'state_share_per_node': list(design.info_share()), 'seed': seed,
            'range': r}


def closed_loops(ex: AcademicExample, design: DnCDesign, samples: int,
                 settings: SolverSettings | None = None,
                 progress: Callable[[int], None] | None = None) -> dict:
    """(iv) and (v): closed loops per strategy from the second initial state.

    The first sample uses the D&C solution for every strategy (as the paper does); from the
    second on each strategy drives its own state. Records ``x_23`` (second subsystem, block
    for input 3: plant-wide state entries 10 and 11), the closed-loop cost, and per-sample the
    worst-node solve time (Table 3's measure: for iterative strategies, the sum over
    iterations of each node's times, then the max over nodes).
    """
    strategies = {
        'centralized': CentralizedMPC(design, settings),
        iterations_label(0): DnCMPC(design, settings),
        iterations_label(1): CooperativeMPC(design, 1, init='shifted', settings=settings),
        iterations_label(5): CooperativeMPC(design, 5, init='shifted', settings=settings),
        f'dnc + {iterations_label(5)}': CooperativeMPC(design, 5, init='dnc',
                                                       settings=settings),
    }
    x0 = ex.initial_state('initial_state_2')
    off_x23 = 2 * 3 + 2 * 2  # x_2 starts at 6; x_23 is its third block (2 states)
    out = {}
    first = DnCMPC(design, settings)
    xbar0 = design.reform.to_xbar(x0)
    s0 = first.step(xbar0)
    for name, strat in strategies.items():
        if isinstance(strat, CooperativeMPC):
            strat.warm_start(xbar0, s0.U)
        xbar = _advance(design, xbar0, s0)
        traj = [design.reform.to_x(xbar0)[off_x23:off_x23 + 2].tolist()]
        times, cost, fallbacks = [], 0.0, 0
        Qbar, R = design.reform.Qbar, design.reform.R
        cost += float(xbar0 @ Qbar @ xbar0 + sum(s0.U[j][0] @ R[j] @ s0.U[j][0]
                                                  for j in range(design.M)))
        for _ in range(samples - 1):
            x = design.reform.to_x(xbar)
            traj.append(x[off_x23:off_x23 + 2].tolist())
            st = strat.step(xbar)
            times.append(st.worst_node_time)
            fallbacks += sum(st.fallback)
            cost += float(xbar @ Qbar @ xbar + sum(st.U[j][0] @ R[j] @ st.U[j][0]
                                                    for j in range(design.M)))
            xbar = _advance(design, xbar, st)
            if progress:
                progress(1)
        t = np.asarray(times)
        out[name] = {'x23': traj, 'closed_loop_cost': cost, 'fallbacks': fallbacks,
                     'time_worst_s': float(t.max()), 'time_mean_s': float(t.mean()),
                     'time_median_s': float(np.median(t)),
                     'final_state_norm': float(np.linalg.norm(xbar))}
    return out
