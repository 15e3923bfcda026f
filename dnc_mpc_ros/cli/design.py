"""``dnc-mpc design``: compute the vehicle controller's design once and store it.

The design (terminal gains ``K_j``, weights ``P_i`` of eq. (24) ``requirement1`` and the terminal
polytopes) depends only on the linear model the simulator publishes and on
``config/controller.yaml``. Computed here (or by the first controller node that finds none),
it is stored in the design store (``$DNC_MPC_CACHE_DIR``, else ``~/.cache/dnc_mpc_ros``);
every node re-certifies the stored design before it uses it (the ``P_i`` in numpy, the
polytopes from their stored LP certificates), so a stale or tampered entry is never used.

With ``--envelope`` it designs every point of the envelope grid (``config/envelope.yaml``,
:mod:`dnc_mpc_ros.vehicle_control.envelope`) and stores the envelope's manifest beside the
designs; ``dnc-mpc envelope`` prints it and draws it.
"""
from __future__ import annotations

import argparse
import time


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument('--config', default=None,
                        help='controller params file (default: config/controller.yaml)')
    parser.add_argument('--sample-time', type=float, default=0.1,
                        help='Ts of the linear model, s (the simulator default, 0.1)')
    parser.add_argument('--envelope', action='store_true',
                        help='design every point of the envelope grid instead of the one point')
    parser.add_argument('--envelope-grid', default=None,
                        help='the grid file (default: config/envelope.yaml)')
    parser.add_argument('--workers', type=int, default=None,
                        help='--envelope: design processes at once (default: the CPU count)')
    parser.add_argument('--time-limit', type=float, default=None,
                        help='--envelope: wall s after which a point still designing is '
                             'refused (default: 120)')
    parser.add_argument('--force', action='store_true',
                        help='--envelope: design anew even when a stored envelope loads')


def run(args: argparse.Namespace) -> int:
    from dnc_mpc_ros.errors import BadInput, ConfigError
    try:
        if not args.sample_time > 0:
            raise BadInput(f'--sample-time must be > 0 s, got {args.sample_time}')
        if args.envelope:
            return _envelope(args)
        return _point(args)
    except (BadInput, ConfigError) as exc:
        import sys
        print(f'dnc-mpc design: error: {exc}', file=sys.stderr)
        return 2


def _point(args: argparse.Namespace) -> int:
    from dnc_mpc_ros.runner.inprocess import vehicle_linear_model
    from dnc_mpc_ros.vehicle_control.controller import VehicleController, load_controller_config

    t0 = time.monotonic()
    _, _, lm = vehicle_linear_model(args.sample_time)
    cfg = load_controller_config(args.config)
    lm.check_plausible(cfg)
    t1 = time.monotonic()
    ctrl = VehicleController(lm, cfg)
    t2 = time.monotonic()
    d, path = ctrl.design, ctrl.design_path
    cert = d.terminal.certificate
    print(f'linear model (Ts = {lm.Ts:g} s) in {t1 - t0:.1f} s; design in {t2 - t1:.1f} s '
          f'({d.terminal.method})')
    print(f'certificate: {cert}')
    print(f'terminal polytopes: {[s.H.shape[0] for s in d.sets]} facets')
    print(f'stored: {path}' if path.is_file() else f'not stored (cache not writable): {path}')
    return 0


def _envelope(args: argparse.Namespace) -> int:
    from dnc_mpc_ros.errors import BadInput
    from dnc_mpc_ros.vehicle_control.controller import load_controller_config
    from dnc_mpc_ros.runner.envelope_design import (
        POINT_TIME_LIMIT_S,
        design_envelope,
        stored_or_designed,
    )
    from dnc_mpc_ros.vehicle_control.envelope import load_envelope_spec
    if args.workers is not None and args.workers < 1:
        raise BadInput(f'--workers must be >= 1, got {args.workers}')
    limit = POINT_TIME_LIMIT_S if args.time_limit is None else args.time_limit
    if not limit > 0:
        raise BadInput(f'--time-limit must be > 0 s, got {limit}')
    spec = load_envelope_spec(args.envelope_grid, sample_time=args.sample_time)
    cfg = load_controller_config(args.config)
    n = len(spec.grid)
    print(f'envelope: {len(spec.speeds)} speeds x {len(spec.steering_deg)} angles = {n} points '
          f'(Ts = {spec.sample_time:g} s)', flush=True)

    def progress(k, total, p):
        detail = p.method if p.certified else p.reason
        print(f'  {k:>3}/{total} {p.label():<26} {p.status:<16} {p.seconds:6.1f} s  '
              f'{detail[:90]}', flush=True)
    t0 = time.monotonic()
    if args.force:
        env = design_envelope(spec, cfg, workers=args.workers, time_limit=limit,
                              progress=progress)
    else:
        env = stored_or_designed(spec, cfg, workers=args.workers, time_limit=limit,
                                 progress=progress)
    c = env.counts()
    print(f'{c["certified"]} certified, {c["refused"]} refused, {c["no_steady_state"]} without '
          f'a steady state, in {time.monotonic() - t0:.1f} s (the designs: {env.seconds:.1f} s)')
    print(f'stored: {env.path}')
    return 0 if c['certified'] else 1
