"""``dnc-mpc run``: the main job. Every strategy over ROS 2, one OS process per node, each
run recorded as a rosbag2 bag under ``runs/``; a comparison table, a Fig. 3-like PNG and a
JSON summary at the end."""
from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from dnc_mpc_ros.errors import BadInput
from dnc_mpc_ros.modes import MPC_MODES, Mode, StrategySpec


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument('--mode', default=None,
                        choices=[m.value for m in Mode],
                        help='run one configuration only (default: the five MPC strategies and the '
                             'baseline equal_torque)')
    parser.add_argument('--iterations', type=int, default=5,
                        help='iterations for dnc_iter / coop with --mode')
    parser.add_argument('--scenario', default='cornering',
                        help='config/scenarios/<name>.yaml, or a scenario file')
    parser.add_argument('--amplitude-factor', type=float, nargs='+', default=None,
                        metavar='K',
                        help='sine with dwell: run these amplitude factors k of A (default: '
                             "the scenario's family, e.g. 1.5 ... 6.5 for sine_dwell)")
    parser.add_argument('--realtime', action='store_true',
                        help='simulator on a wall timer instead of lock-step; late commands '
                             'are counted and reported (not an error of the run)')
    parser.add_argument('--rt-priority', type=int, default=10, metavar='P',
                        help='with --realtime: the SCHED_FIFO priority of the simulator and the '
                             'controllers (1 to 99), ahead of the recorder and any other '
                             'process; 0 = normal scheduling. Without the right to it (root, '
                             'CAP_SYS_NICE or an rtprio limit) the nodes warn and run normally')
    parser.add_argument('--cold', action='store_true',
                        help='do not design before starting the nodes: the first controller '
                             'designs (or loads the stored design), the others wait for it')
    parser.add_argument('--sample-time', type=float, default=None,
                        help='Ts of the simulator (and so of the linear model the controllers '
                             'design for), s (default: sample_time of config/vehicle_sim.yaml, '
                             '0.1)')
    parser.add_argument('--config', default=None,
                        help='controller params file: the design, the nodes and the score '
                             'all use it (default: config/controller.yaml)')
    parser.add_argument('--schedule', choices=('auto', 'point', 'envelope'), default='auto',
                        help="the MPC controllers' design: 'point' (one design, at the "
                             "simulator's linearization point), 'envelope' (scheduled over the "
                             "envelope's certified designs, stored or designed first: dnc-mpc "
                             "design --envelope), 'auto' (envelope for a driven scenario, point "
                             'otherwise)')
    parser.add_argument('--envelope-grid', default=None,
                        help='the envelope grid file (default: config/envelope.yaml)')
    parser.add_argument('--hog', action='store_true',
                        help='run a busy-loop process (a CPU hog) beside every run')
    parser.add_argument('--netns', action='store_true',
                        help='one ECU per node: every node in its own Linux network namespace, '
                             'on one bridge, DDS over UDP (needs root and iproute2)')
    parser.add_argument('--out', default=None,
                        help='directory for bags, logs, PNG, JSON (default: a new '
                             'runs/<UTC time>); an existing non-empty one only with --force')
    parser.add_argument('--force', action='store_true',
                        help='write into an existing --out directory (its results are replaced)')
    parser.add_argument('--timeout', type=float, default=600.0, help='per run, s')
    parser.add_argument('--no-progress', action='store_true', help='no progress bar')


def _check_scenario(name: str) -> None:
    from vehicle_sim.scenario import load_scenario
    try:
        load_scenario(name)
    except (OSError, ValueError) as exc:   # missing file, bad YAML, bad fields
        raise BadInput(f'--scenario {name}: {exc}') from None
    except Exception as exc:  # noqa: BLE001 - the YAML parser's own errors
        raise BadInput(f'--scenario {name}: {type(exc).__name__}: {exc}') from None


def run(args: argparse.Namespace) -> int:
    try:
        return _run(args)
    except BadInput as exc:
        one_line = ' '.join(str(exc).split())   # a YAML parser's message spans lines
        print(f'dnc-mpc run: error: {one_line}', file=sys.stderr)
        return 2


def _run(args: argparse.Namespace) -> int:
    from tqdm import tqdm

    from dnc_mpc_ros.runner.run import DEFAULT_STRATEGIES, RunFailed, RunSpec, run_one

    if args.mode:
        iterative = Mode(args.mode).iterative
        if iterative and args.iterations < 1:
            raise BadInput(f'--iterations must be >= 1 for --mode {args.mode}, got '
                           f'{args.iterations}')
        spec = StrategySpec.of(args.mode, args.iterations)
        plan = {spec.label: spec}
    else:
        plan = dict(DEFAULT_STRATEGIES)
    if args.sample_time is None:
        from dnc_mpc_ros.settings import shipped_sample_time
        args.sample_time = shipped_sample_time()
    if args.config is not None and not Path(args.config).is_file():
        raise BadInput(f'--config: no such file: {args.config}')
    if not args.sample_time > 0:
        raise BadInput(f'--sample-time must be > 0 s, got {args.sample_time}')
    if not 0 <= args.rt_priority <= 99:
        raise BadInput(f'--rt-priority must be 0 (none) or 1 to 99, got {args.rt_priority}')
    _check_scenario(args.scenario)
    if args.netns:
        from dnc_mpc_ros.runner.netns import NetnsLab, NetnsUnavailable
        try:
            with NetnsLab(['probe']):    # can namespaces be made here at all?
                pass
        except NetnsUnavailable as exc:
            raise BadInput(f'--netns: {exc}') from exc
    from dnc_mpc_ros.runner.output_dir import checked_output_dir
    out = checked_output_dir(args.out, args.force)
    # Design once here: the nodes find the verified design in the cache instead of each
    # solving the same SDP (they re-certify it on load).
    if not args.cold:
        from dnc_mpc_ros.runner.inprocess import build
        print('designing the distributed controller once (stored for the nodes) ...',
              flush=True)
        build(args.scenario, args.config, sample_time=args.sample_time)
    envelope = _envelope(args)
    members = _members(args, out)
    results = []
    with tqdm(total=len(plan) * len(members), desc='closed-loop runs',
              disable=args.no_progress, file=sys.stderr) as bar:
        for k, scenario, where in members:
            for name, (mode, it) in plan.items():
                bar.set_postfix_str(name if k is None else f'{name}, k {k:g}')
                spec = RunSpec(name=name, mode=mode, iterations=it, scenario=scenario,
                               realtime=args.realtime, rt_priority=args.rt_priority,
                               out_dir=where, hog=args.hog,
                               netns=args.netns, sample_time=args.sample_time,
                               controller_config=(None if args.config is None
                                                  else Path(args.config)),
                               envelope=envelope if mode.value in MPC_MODE_VALUES else None,
                               tolerate_timeouts=args.realtime)
                try:
                    r = run_one(spec, timeout=args.timeout)
                except (RuntimeError, TimeoutError, OSError) as exc:
                    # one strategy failed (a node died, a timeout): the others still run
                    r = {'name': name, 'mode': mode, 'iterations': it,
                         'failed': str(exc), 'logs': str(where / name)}
                    if isinstance(exc, RunFailed) and exc.details:
                        r['failure'] = exc.details     # e.g. the samples the bag misses
                if k is not None:
                    r['amplitude_factor'] = k
                results.append(r)
                bar.update(1)
    if len(members) > 1 or members[0][0] is not None:
        return _report_family(results, members, out, args)
    done = [r for r in results if 'failed' not in r]
    if done and 'yaw_rate_error_rms_deg_s' in done[0]:
        print_manoeuvre_table(done)
    else:
        print_table(done)
    if args.realtime:
        _print_timing(done)
    for r in results:
        if 'failed' in r:
            print(f'{r["name"]:<12} failed: {r["failed"]} (logs: {r["logs"]})')
    png = out / 'fig3_vehicle.png'
    timing_png = plot_results(done, png, args.scenario) if done else None
    summary = out / 'summary.json'
    summary.write_text(json.dumps(results, indent=1))
    print(f'wrote {f"{png}, {timing_png}" if done else "no figure"}, {summary}; bags under '
          f'{out}/<strategy>/bag')
    return 1 if len(done) < len(results) else 0


def print_table(results: list[dict]) -> None:
    """The comparison table of the runs: cost (and against centralized), settling times, peak
    torque, the worst node's solve time, the inter-node traffic."""
    ref = next((r.get('closed_loop_cost') for r in results if r['mode'] == Mode.CENTRALIZED), None)
    print('\nsettling: initial transient into a 2 % band of the steady state, before the first '
          'disturbance ("-": not settled by then)')
    print(f'{"strategy":<12} {"cost":>9} {"vs cent.":>9} {"settle V":>9} {"beta":>6} '
          f'{"yaw":>6} {"peak |T|":>9} {"solve ms med/p99 (worst node)":>30} '
          f'{"msgs/smp":>9} {"bytes/smp":>10}')
    for r in results:
        cost = r.get('closed_loop_cost', float('nan'))
        rel = f'{100 * (cost / ref - 1):+7.2f}%' if ref else '      -'
        st = r['solve_time_ms']
        worst = max(st.values(), key=lambda v: v['median']) if st else None
        solve = f'{worst["median"]:.3f} / {worst["p99"]:.3f}' if worst else 'n/a'
        st_v, st_b, st_r = (_fmt_s(r.get(f'settling_{k}_s')) for k in ('V', 'beta', 'yaw_rate'))
        print(f'{r["name"]:<12} {cost:>9.3f} {rel:>9} {st_v:>9} {st_b:>6} {st_r:>6} '
              f'{r["peak_torque_Nm"]:>8.1f}  {solve:>30} '
              f'{r["inter_node_msgs_per_sample"]:>9.1f} {r["inter_node_bytes_per_sample"]:>10.0f}')


def _print_timing(results: list[dict]) -> None:
    """Real time: late commands per wheel, the margin of the commands to the next tick
    (measured by the simulator when each command arrived), median and worst, and the
    iterations the samples completed before their deadline."""
    from dnc_mpc_ros.interface import WHEELS
    print('\nreal time: late commands per wheel (not in by the next tick) and the margin to '
          'the tick, ms (median / worst)')
    print(f'{"strategy":<12} {"samples":>7} ' + ' '.join(f'{w:>24}' for w in WHEELS)
          + f' {"iterations med/min":>19}')
    for r in results:
        cells = []
        for w in WHEELS:
            m = r.get('margin_ms', {}).get(w)
            late = r.get('late_commands', {}).get(w, '?')
            cells.append(f'{late} late, {m["median"]:.1f} / {m["min"]:.1f}' if m else '-')
        print(f'{r["name"]:<12} {r["samples"]:>7} ' + ' '.join(f'{c:>24}' for c in cells)
              + f' {_iterations_cell(r):>19}')


def _iterations_cell(result: dict) -> str:
    """The iterations completed per sample of the node that completed fewest (median /
    min), '-' for a mode that does not iterate."""
    its = [n for n in result.get('node_margin_ms', {}).values() if 'iterations_median' in n]
    if not its:
        return '-'
    worst = min(its, key=lambda n: (n['iterations_min'], n['iterations_median']))
    return f'{worst["iterations_median"]:g} / {worst["iterations_min"]:g}'


def _fmt_s(v) -> str:
    return '-' if v is None else f'{v:.1f}s'


MPC_MODE_VALUES = frozenset(m.value for m in MPC_MODES)


def _envelope(args) -> Path | None:
    """The stored envelope the MPC controllers are scheduled over (designed first when
    there is none), or None for the one-point design (``--schedule``)."""
    from vehicle_sim.scenario import load_scenario
    schedule = args.schedule
    if schedule == 'auto':
        schedule = 'envelope' if load_scenario(args.scenario).driven else 'point'
    if schedule == 'point':
        return None
    from dnc_mpc_ros.errors import ConfigError
    from dnc_mpc_ros.vehicle_control.controller import load_controller_config
    from dnc_mpc_ros.runner.envelope_design import stored_or_designed
    from dnc_mpc_ros.vehicle_control.envelope import load_envelope_spec
    if args.envelope_grid is not None and not Path(args.envelope_grid).is_file():
        raise BadInput(f'--envelope-grid: no such file: {args.envelope_grid}')
    try:
        spec = load_envelope_spec(args.envelope_grid, sample_time=args.sample_time)
    except ConfigError as exc:
        raise BadInput(f'--envelope-grid: {exc}') from exc
    cfg = load_controller_config(args.config)
    print(f'the envelope: {len(spec.grid)} grid points (stored, or designed now: a few minutes '
          'once) ...', flush=True)
    env = stored_or_designed(spec, cfg, progress=lambda n, total, p: print(
        f'  {n}/{total} {p.label()}: {p.status}', flush=True))
    c = env.counts()
    print(f'envelope {env.path}: {c["certified"]} certified, {c["refused"]} refused, '
          f'{c["no_steady_state"]} without a steady state', flush=True)
    return env.path


def _members(args, out: Path) -> list[tuple[float | None, str, Path]]:
    """``(amplitude factor, scenario, output directory)`` of each member to run: the
    scenario itself, or each member of its family (``--amplitude-factor``, else the file's
    ``family``)."""
    from vehicle_sim.scenario import load_scenario

    from dnc_mpc_ros.runner.family import family_members
    factors = args.amplitude_factor or load_scenario(args.scenario).family
    if not factors:
        return [(None, args.scenario, out)]
    return [(k, str(path), out / path.stem)
            for k, path in family_members(args.scenario, factors, out)]


def _report_family(results: list[dict], members, out: Path, args) -> int:
    """Each member's manoeuvre table, then the FMVSS 126 verdicts by strategy and amplitude
    (and the plot of the yaw-rate ratios against the amplitude)."""
    from dnc_mpc_ros.cli.figures import plot_fmvss_family
    from dnc_mpc_ros.runner.family import fmvss_rows
    for k, scenario, where in members:
        done = [r for r in results if r.get('amplitude_factor') == k and 'failed' not in r]
        print(f'\n== amplitude {k:g} A ({where.name})')
        if done:
            print_manoeuvre_table(done)
            plot_results(done, where / 'manoeuvre.png', scenario)
        if args.realtime:
            _print_timing(done)
        for r in results:
            if r.get('amplitude_factor') == k and 'failed' in r:
                print(f'{r["name"]:<12} failed: {r["failed"]} (logs: {r["logs"]})')
    rows = fmvss_rows(results)
    ks = [k for k, _, _ in members]
    print('\nFMVSS 126 (yaw-rate ratio at COS + 1.00 s / 1.75 s, %; pass or FAIL) by '
          'amplitude factor k of A')
    print(f'{"strategy":<13}' + ''.join(f'{f"k {k:g}":>16}' for k in ks))
    for name, cells in rows.items():
        line = f'{name:<13}'
        for k in ks:
            c = cells.get(k)
            if c is None or 'error' in c:
                line += f'{"-":>16}'
            else:
                verdict = ('FAIL' if not c['passed'] else
                           'pass' if c.get('ratios_within_in_size', True) else 'pas!')
                line += f'{c["ratio_1_00"]:>6.0f}/{c["ratio_1_75"]:>4.0f} {verdict:>4}'
        print(line)
    print('(the lateral displacement is judged from 5 A on, S5.2.3; *: shown, not judged; '
          "'pas!': the signed ratios pass, the yaw rate runs the other way beyond the limits)")
    png = plot_fmvss_family(rows, out / 'fmvss_ratios.png')
    summary = out / 'summary.json'
    summary.write_text(json.dumps(results, indent=1))
    print(f'wrote {png}, {summary}; per amplitude: <member>/manoeuvre.png and '
          f'<member>/<strategy>/bag under {out}')
    return 1 if any('failed' in r for r in results) else 0


def plot_results(results: list[dict], path: Path, scenario: str = 'cornering') -> Path:
    """The closed-loop figure at ``path`` (for a driven scenario: the manoeuvre figure) and
    the timing figure beside it (timing.png)."""
    from vehicle_sim.scenario import load_scenario

    from dnc_mpc_ros.cli.figures import (plot_closed_loop, plot_manoeuvre, plot_timing,
                                         scenario_disturbances)
    sc = load_scenario(scenario)
    if sc.driven:
        plot_manoeuvre(results, path, title=f"Four-wheel vehicle, manoeuvre '{sc.name}'")
    else:
        plot_closed_loop(results, path, scenario_disturbances(sc),
                         title=f"Four-wheel vehicle, scenario '{sc.name}' (cf. the paper's "
                               'Fig. 3)')
    return plot_timing(results, path.with_name('timing.png'))


def print_manoeuvre_table(results: list[dict]) -> None:
    """A driven run's criteria: the yaw-rate error against the car's own steady state at
    the current V and delta (RMS, peak), the peak sideslip, the RMS speed error, the
    closed-loop cost, the peak torque; for a sine with dwell the FMVSS 126 criteria."""
    print('\nmanoeuvre: cost: the stage cost about the car\'s own steady state at each '
          "sample's (V_ref, delta); yaw-rate error against r(V, delta) of the car without "
          'torque vectoring, deg/s; speed error against V_ref, m/s')
    fmvss = any('fmvss' in r or 'fmvss_error' in r for r in results)
    print(f'{"strategy":<13} {"cost":>11} {"yaw err rms":>11} {"peak":>7} {"|beta| max":>10} '
          f'{"V err rms":>9} {"peak |T|":>8}'
          + (f' {"ratio 1.00s":>11} {"1.75s":>7} {"lat. disp.":>10} {"FMVSS 126":>9}'
             if fmvss else ''))
    for r in results:
        cost = r.get('tracking_cost', r.get('closed_loop_cost', float('nan')))
        line = (f'{r["name"]:<13} {cost:>11.3f} '
                f'{r.get("yaw_rate_error_rms_deg_s", float("nan")):>11.2f} '
                f'{r.get("yaw_rate_error_peak_deg_s", float("nan")):>7.2f} '
                f'{r.get("sideslip_peak_deg", float("nan")):>9.2f}  '
                f'{r.get("speed_error_rms", float("nan")):>9.3f} {r["peak_torque_Nm"]:>8.1f}')
        f = r.get('fmvss')
        if f:
            mark = 'm' if f.get('displacement_judged', True) else 'm*'
            line += (f' {f["ratio_1_00"]:>10.1f}% {f["ratio_1_75"]:>6.1f}% '
                     f'{f["lateral_displacement"]:>8.3f}{mark:<2}'
                     f'{"pass" if f["passed"] else "FAIL":>8}')
        elif 'fmvss_error' in r:
            line += f'  FMVSS 126 not computed: {r["fmvss_error"]}'
        print(line)
