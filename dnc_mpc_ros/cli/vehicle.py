"""``dnc-mpc vehicle``: the vehicle closed loop in one process, without ROS, for fast studies.

Compares strategies (centralized, D&C no iterations, D&C with 1 and 5 iterations,
cooperative with 5) and attributions (value-optimal, equal, Kalman) on a scenario, on the
nonlinear plant, and reports the closed-loop cost of each against centralized. The set-up
(model, plant, scenario, controller) is :func:`dnc_mpc_ros.runner.inprocess.build`.
"""
from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from dnc_mpc_ros.modes import DEFAULT_STRATEGIES, MPC_MODES, Mode, StrategySpec
from dnc_mpc_ros.runner.inprocess import build

#: (mode, iterations) of the default comparison
STRATEGIES = DEFAULT_STRATEGIES


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument('--scenario', default='cornering', help='config/scenarios/<name>.yaml')
    parser.add_argument('--config', default=None, help='controller params file')
    parser.add_argument('--attribution', nargs='+', default=None,
                        choices=['value_optimal', 'equal', 'kalman'],
                        help='attributions to compare (default: all three)')
    parser.add_argument('--mode', default=None, choices=[m.value for m in MPC_MODES],
                        help='run one strategy only')
    parser.add_argument('--iterations', type=int, default=5,
                        help='iterations of dnc_iter / coop with --mode')
    parser.add_argument('--qp-backend', default=None, choices=['daqp', 'osqp'],
                        help='QP solver (default: qp_backend of the controller params file)')
    parser.add_argument('--schedule', choices=('point', 'envelope', 'both'), default='both',
                        help='a driven scenario: the one-point design, the envelope (stored or '
                             'designed first), or both side by side')
    parser.add_argument('--amplitude-factor', type=float, nargs='+', default=None, metavar='K',
                        help="a sine with dwell: these amplitude factors (default: the "
                             "scenario's family)")
    parser.add_argument('--json', dest='json_path', default=None, help='write all runs here')
    parser.add_argument('--no-progress', action='store_true', help='no progress bar')


def run(args: argparse.Namespace) -> int:
    import numpy as np
    from tqdm import tqdm

    from dnc_mpc_ros.vehicle_control.closed_loop import run_closed_loop

    from vehicle_sim.scenario import load_scenario
    if load_scenario(args.scenario).driven:
        return _driven(args)
    print('designing the distributed controller (minimal realizations, LMI, terminal sets)...',
          flush=True)
    overrides = {} if args.qp_backend is None else {'qp_backend': args.qp_backend}
    ctrl, plant, scenario, p_of_t = build(args.scenario, args.config, **overrides)
    atts = args.attribution or ['value_optimal', 'equal', 'kalman']
    strategies = [StrategySpec.of(args.mode, args.iterations)] if args.mode else list(STRATEGIES)
    runs = []
    with tqdm(total=len(atts) * len(strategies), disable=args.no_progress,
              file=sys.stderr) as bar:
        for att in atts:
            for mode, it in strategies:
                runs.append(run_closed_loop(ctrl, plant, scenario, p_of_t, mode, it, att))
                bar.update(1)
    print(f'\nscenario {scenario.name}, {scenario.duration:g} s; closed-loop cost '
          'sum_k sum_i rho_i (y_i\'Qy_i y_i + R_i du_i^2) on the nonlinear plant')
    print(f'{"attribution":<14} {"strategy":<12} {"cost":>9} {"vs cent.":>9} {"fallbacks":>9} '
          f'{"node ms (median)":>16} {"values decrease":>15}')
    ref = {r.attribution: r.cost for r in runs if r.mode == Mode.CENTRALIZED}
    for r in runs:
        lv = np.asarray(r.local_values)
        dec = float(np.mean(np.diff(lv) <= 1e-9 * max(1.0, lv[0]))) if lv.size > 1 else 1.0
        rel = f'{100 * (r.cost / ref[r.attribution] - 1):+8.2f}%' if r.attribution in ref \
            else '       -'
        med = 1e3 * float(np.median(np.max(r.node_times, axis=1)))
        print(f'{r.attribution:<14} {r.label:<12} {r.cost:>9.3f} {rel:>9} {r.fallbacks:>9} '
              f'{med:>16.3f} {100 * dec:>14.0f}%')
    if args.json_path:
        Path(args.json_path).parent.mkdir(parents=True, exist_ok=True)
        Path(args.json_path).write_text(json.dumps([r.to_dict() for r in runs]))
        print(f'wrote {args.json_path}')
    return 0


def _driven(args: argparse.Namespace) -> int:
    """A driven scenario (a manoeuvre): every strategy and the baseline, with the one-point
    design and scheduled over the envelope, side by side (:mod:`dnc_mpc_ros.runner.driven`)."""
    import tempfile

    from vehicle_sim.model import TwoTrackModel
    from vehicle_sim.scenario import load_scenario
    from vehicle_sim.simulator import SimulatorCore

    from dnc_mpc_ros.runner.driven import driven_criteria, make_cores, run_driven
    from dnc_mpc_ros.vehicle_control.controller import load_controller_config
    from dnc_mpc_ros.runner.envelope_design import stored_or_designed
    from dnc_mpc_ros.vehicle_control.envelope import load_envelope_spec

    cfg = load_controller_config(args.config)
    overrides = {} if args.qp_backend is None else {'qp_backend': args.qp_backend}
    ctrl = build('cornering', args.config, **overrides)[0]
    schedules = ['point', 'envelope'] if args.schedule == 'both' else [args.schedule]
    env = None
    if 'envelope' in schedules:
        env = stored_or_designed(load_envelope_spec(sample_time=ctrl.lm.Ts), cfg,
                                 progress=lambda n, total, p: print(
                                     f'  {n}/{total} {p.label()}: {p.status}', flush=True))
    strategies = ([StrategySpec.of(args.mode, args.iterations)] if args.mode
                  else list(STRATEGIES) + [StrategySpec.of(Mode.EQUAL_TORQUE.value, 0)])
    members = [(None, args.scenario)]
    factors = args.amplitude_factor or load_scenario(args.scenario).family
    tmp = tempfile.TemporaryDirectory()
    if factors:
        from dnc_mpc_ros.runner.family import family_members
        members = [(k, str(p)) for k, p in family_members(args.scenario, factors,
                                                          Path(tmp.name))]
    model = TwoTrackModel()
    rows = []
    for k, scenario_file in members:
        scenario = load_scenario(scenario_file)
        for mode, it in strategies:
            for schedule in schedules:
                if mode is Mode.EQUAL_TORQUE and schedule == 'envelope':
                    continue        # the baseline has no MPC design
                cores = make_cores(mode, it, ctrl=ctrl,
                                   envelope=env if schedule == 'envelope' else None, config=cfg)
                sim = SimulatorCore(scenario=scenario, Ts=ctrl.lm.Ts)
                rec = run_driven(sim, cores, mode, Mode(mode).label(it))
                row = driven_criteria(rec, scenario, model, cfg)
                row.update({'strategy': rec.label, 'schedule': schedule,
                            'amplitude_factor': k, 'attribution': (
                                None if mode is Mode.EQUAL_TORQUE else env.spec.attribution
                                if schedule == 'envelope' else cfg.attribution)})
                rows.append(row)
                _print_driven_row(row)
    tmp.cleanup()
    if args.json_path:
        Path(args.json_path).parent.mkdir(parents=True, exist_ok=True)
        Path(args.json_path).write_text(json.dumps(rows))
        print(f'wrote {args.json_path}')
    return 0


def _print_driven_row(r: dict) -> None:
    f = r.get('fmvss')
    k = '' if r['amplitude_factor'] is None else f'{r["amplitude_factor"]:>4g}A '
    fm = ''
    if f:
        fm = (f' {f["ratio_1_00"]:6.1f}% {f["ratio_1_75"]:6.1f}% {f["lateral_displacement"]:5.2f}m'
              f' {"pass" if f["passed"] else "FAIL"}')
    elif 'fmvss_error' in r:
        fm = ' FMVSS not computed'
    print(f'{k}{r["strategy"]:<12} {r["schedule"]:<8} cost {r["tracking_cost"]:>10.2f} '
          f'yaw err rms {r["yaw_rate_error_rms_deg_s"]:6.2f} peak '
          f'{r["yaw_rate_error_peak_deg_s"]:6.2f} |beta| {r["sideslip_peak_deg"]:5.2f} '
          f'V err {r["speed_error_rms"]:5.2f} |T| {r["peak_torque_Nm"]:5.0f} '
          f'sw {r["switches"]:>3} sub {r["substituted_samples"]:>3}{fm}', flush=True)
