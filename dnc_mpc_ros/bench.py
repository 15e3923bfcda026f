"""``dnc-mpc bench``: solve-time benchmarks, measured side by side in one run.

Speed is measured here, never asserted in unit tests. For each design (the academic example
and the vehicle) it times, over the same set of states: one node's ``(local)`` solve, the
centralized solve, and one cooperative iteration of one node; and the plant's one-sample
integration. States are drawn so that both regimes appear: "active" samples where a
constraint binds (OSQP runs) and "free" samples where the unconstrained optimum is feasible.
"""
from __future__ import annotations

import argparse
import json
import statistics
from pathlib import Path

import numpy as np


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument('--samples', type=int, default=300, help='states per measurement')
    parser.add_argument('--seed', type=int, default=0)
    parser.add_argument('--json', dest='json_path', default=None)
    parser.add_argument('--skip-vehicle', action='store_true')


def bench_design(design, states: list[np.ndarray]) -> dict:
    """Median wall times (us) per solve, split by whether a constraint was active."""
    from .core.solvers import UNCONSTRAINED, CentralizedQP, CooperativeNode, LocalQP

    M = design.M
    local = [LocalQP(design, j) for j in range(M)]
    cen = CentralizedQP(design)
    coop = CooperativeNode(design, 0, 1.0 / M, qp=LocalQP(design, 0))
    rows = {'local': {'free': [], 'active': []}, 'centralized': {'free': [], 'active': []},
            'coop_iteration': {'free': [], 'active': []}}
    for xbar in states:
        parts = design.reform.split(xbar)
        for j in range(M):
            sol = local[j].solve(parts[j])
            rows['local']['free' if sol.status == UNCONSTRAINED else 'active'].append(
                sol.solve_time)
        sol = cen.solve(parts)
        rows['centralized']['free' if sol.status == UNCONSTRAINED else 'active'].append(
            sol.solve_time)
        U = [local[j].solve(parts[j]).U for j in range(M)]
        Uj, status, t = coop.iterate(parts, U)
        rows['coop_iteration']['free' if status == UNCONSTRAINED else 'active'].append(t)
    out = {}
    for name, d in rows.items():
        allv = d['free'] + d['active']
        out[name] = {'median_us': 1e6 * statistics.median(allv),
                     'p99_us': 1e6 * float(np.percentile(allv, 99)),
                     'active_share': len(d['active']) / max(1, len(allv)),
                     'median_active_us': 1e6 * statistics.median(d['active'])
                     if d['active'] else float('nan'),
                     'median_free_us': 1e6 * statistics.median(d['free'])
                     if d['free'] else float('nan'), 'count': len(allv)}
    out['ratio_centralized_over_local'] = (out['centralized']['median_us']
                                           / out['local']['median_us'])
    return out


def run(args: argparse.Namespace) -> int:
    from .examples.academic import load_academic

    rng = np.random.default_rng(args.seed)
    results = {}
    ex = load_academic()
    d = ex.design()
    states = [d.reform.to_xbar(rng.uniform(-8, 8, size=d.problem.n_total))
              for _ in range(args.samples)]
    results['academic'] = bench_design(d, states)
    if not args.skip_vehicle:
        from vehicle_sim.plant import benchmark_step

        from .vehicle.vehicle_cli import build
        ctrl, plant, scenario, _ = build('cornering')
        est = ctrl.make_estimator('value_optimal')
        scale = np.array([1.0, np.radians(2), np.radians(5), 3.0, 3.0, 3.0, 3.0])
        vstates = [np.concatenate(est.update(rng.uniform(-1, 1, 7) * scale))
                   for _ in range(args.samples)]
        results['vehicle'] = bench_design(ctrl.design, vstates)
        results['vehicle']['plant_step_median_ms'] = 1e3 * benchmark_step(50, plant)
    _print(results)
    if args.json_path:
        Path(args.json_path).write_text(json.dumps(results, indent=1))
        print(f'wrote {args.json_path}')
    return 0


def _print(results: dict) -> None:
    print(f'{"design":<10} {"solve":<15} {"median us":>10} {"p99 us":>9} {"active":>7} '
          f'{"med active":>11} {"med free":>9}')
    for dname, r in results.items():
        for name in ('local', 'centralized', 'coop_iteration'):
            v = r[name]
            print(f'{dname:<10} {name:<15} {v["median_us"]:>10.1f} {v["p99_us"]:>9.1f} '
                  f'{100 * v["active_share"]:>6.0f}% {v["median_active_us"]:>11.1f} '
                  f'{v["median_free_us"]:>9.1f}')
        print(f'{dname:<10} centralized / local median ratio: '
              f'{r["ratio_centralized_over_local"]:.2f}')
        if 'plant_step_median_ms' in r:
            print(f'{dname:<10} plant one-sample integration (CVODES) median: '
                  f'{r["plant_step_median_ms"]:.3f} ms')
