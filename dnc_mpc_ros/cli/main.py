"""The ``dnc-mpc`` command-line tool.

Each subcommand lives in its own module, which exposes ``add_arguments(parser)`` and
``run(args) -> int``. Only the chosen subcommand's module is imported (modules keep their
heavy imports inside ``run``), so start-up stays fast.
"""
from __future__ import annotations

import argparse
import importlib
import sys

#: subcommand -> (module, one-line help)
SUBCOMMANDS: dict[str, tuple[str, str]] = {
    'academic': ('dnc_mpc_ros.cli.academic',
                 "reproduce the paper's academic example (Section 6.1)"),
    'vehicle-model': ('vehicle_sim.report',
                      'steady state and linear model of the vehicle (Section 6.2)'),
    'run': ('dnc_mpc_ros.cli.run',
            'the main job: every strategy over ROS 2 (one process per node), bags, table, '
            'plot'),
    'design': ('dnc_mpc_ros.cli.design',
               "compute the vehicle controller's design once and store it for the nodes"),
    'envelope': ('dnc_mpc_ros.cli.envelope',
                 'the stored operating envelope (dnc-mpc design --envelope): a table of its grid '
                 'points and a PNG over the (V, delta) plane'),
    'soak': ('dnc_mpc_ros.cli.soak',
             'a long lock-step run with periodic disturbances: lost messages per topic, RSS '
             'growth per process, wall time per sample'),
    'bench': ('dnc_mpc_ros.cli.bench', 'solve-time benchmarks, side by side in one run'),
    'vehicle': ('dnc_mpc_ros.cli.vehicle',
                'the vehicle closed loop in one process, without ROS (strategies x '
                'attributions)'),
    'bag': ('dnc_mpc_ros.cli.bag',
            'repair a bag a killed recorder left unfinished (repair DIR), look at one (info '
            'DIR), or compute the FMVSS 126 sine-with-dwell criteria of recorded runs (fmvss '
            'BAG ...)'),
    'faults': ('dnc_mpc_ros.cli.faults',
               'the fault-injection suite: every case, then a table (case, fault, expected, '
               'observed, result)'),
}


class _Parser(argparse.ArgumentParser):
    """argparse with one-line errors (``dnc-mpc run: error: ...``, exit code 2) and the
    defaults shown in every option's help."""

    def __init__(self, *args, **kwargs) -> None:
        kwargs.setdefault('formatter_class', argparse.ArgumentDefaultsHelpFormatter)
        super().__init__(*args, **kwargs)

    def error(self, message: str):
        self.exit(2, f'{self.prog}: error: {message} (see {self.prog} --help)\n')


def build_parser(only: str | None = None) -> argparse.ArgumentParser:
    from dnc_mpc_ros import __version__
    parser = _Parser(
        prog='dnc-mpc',
        description='Divide-and-conquer cooperative distributed MPC (Kong et al.).')
    parser.add_argument('--version', action='version', version=f'dnc-mpc {__version__}')
    sub = parser.add_subparsers(dest='command', metavar='COMMAND', parser_class=_Parser)
    sub.required = True
    for name, (module, help_text) in SUBCOMMANDS.items():
        p = sub.add_parser(name, help=help_text, description=help_text)
        p.set_defaults(_module=module)
        if only is None or only == name:
            _load(module).add_arguments(p)
    return parser


def _load(module: str):
    return importlib.import_module(module)


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else list(argv)
    chosen = argv[0] if argv and argv[0] in SUBCOMMANDS else None
    parser = build_parser(only=chosen or '')
    args = parser.parse_args(argv)
    return int(_load(args._module).run(args) or 0)


if __name__ == '__main__':  # pragma: no cover
    sys.exit(main())
