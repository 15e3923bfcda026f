"""``dnc-mpc envelope``: the stored envelope as a table (one row per grid point: status,
the design's route or the reason it has none) and a PNG over the (V, delta) plane.

It loads the envelope of the grid file and the controller configuration given (the one
``dnc-mpc design --envelope`` stored for them), re-certifying every certified point as a node
does, and says how long that took.
"""
from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument('--config', default=None,
                        help='controller params file (default: config/controller.yaml)')
    parser.add_argument('--envelope-grid', default=None,
                        help='the grid file (default: config/envelope.yaml)')
    parser.add_argument('--sample-time', type=float, default=0.1, help='Ts, s')
    parser.add_argument('--png', default='envelope.png', help='where to draw the grid')


def run(args: argparse.Namespace) -> int:
    from vehicle_sim.parameters import load_vehicle_parameters

    from dnc_mpc_ros.cli.figures import plot_envelope
    from dnc_mpc_ros.errors import ConfigError
    from dnc_mpc_ros.vehicle_control.controller import load_controller_config
    from dnc_mpc_ros.vehicle_control.envelope import (
        EnvelopeError,
        envelope_path,
        load_envelope,
        load_envelope_spec,
        points_table,
        vehicle_record,
    )
    try:
        spec = load_envelope_spec(args.envelope_grid, sample_time=args.sample_time)
        cfg = load_controller_config(args.config)
        vehicle = vehicle_record(load_vehicle_parameters())
        path = envelope_path(spec, cfg, vehicle)
        t0 = time.monotonic()
        env = load_envelope(path, cfg, spec.sample_time, vehicle=vehicle, spec=spec)
        loaded = time.monotonic() - t0
    except (ConfigError, EnvelopeError) as exc:
        print(f'dnc-mpc envelope: error: {exc}', file=sys.stderr)
        return 2
    rows = points_table(env)
    print(f'{"V m/s":>6} {"delta deg":>9}  {"status":<16} {"s":>6}  route, or why not')
    for r in rows:
        print(f'{r["V"]:>6g} {r["delta_deg"]:>9g}  {r["status"]:<16} {r["seconds"]:>6.1f}  '
              f'{r["detail"][:110]}')
    c = env.counts()
    print(f'\n{c["certified"]} certified, {c["refused"]} refused, {c["no_steady_state"]} '
          f'without a steady state; designed in {env.seconds:.1f} s; loaded and re-certified '
          f'in {loaded:.2f} s')
    png = plot_envelope(rows, Path(args.png))
    print(f'envelope: {env.path}\nwrote {png}')
    return 0
