"""The ``dnc-mpc`` command line: help text and defaults for every option, ``--version``,
one-line errors with exit code 2."""
from __future__ import annotations

import argparse
import subprocess
import sys

import pytest

from dnc_mpc_ros import __version__
from dnc_mpc_ros.cli.main import SUBCOMMANDS, build_parser


def _subparsers(parser: argparse.ArgumentParser) -> dict[str, argparse.ArgumentParser]:
    (sub,) = [a for a in parser._actions if isinstance(a, argparse._SubParsersAction)]
    return dict(sub.choices)


@pytest.mark.parametrize('command', sorted(SUBCOMMANDS))
def test_every_option_has_help_and_shows_its_default(command):
    parser = _subparsers(build_parser(only=command))[command]
    options = [a for a in parser._actions if a.option_strings and a.dest != 'help']
    assert options, command
    for action in options:
        assert action.help and action.help.strip(), f'{command} {action.option_strings}'
    text = parser.format_help()
    assert '(default:' in text      # ArgumentDefaultsHelpFormatter


def test_version():
    out = subprocess.run([sys.executable, '-m', 'dnc_mpc_ros.cli.main', '--version'],
                         capture_output=True, text=True, timeout=60)
    assert out.returncode == 0 and out.stdout.strip() == f'dnc-mpc {__version__}'


@pytest.mark.parametrize('argv', [['run', '--mode', 'fast'], ['bench', '--seed', 'x'],
                                  ['nonsense']])
def test_errors_are_one_line_with_exit_code_2(argv):
    out = subprocess.run([sys.executable, '-m', 'dnc_mpc_ros.cli.main', *argv],
                         capture_output=True, text=True, timeout=60)
    assert out.returncode == 2
    lines = out.stderr.strip().splitlines()
    assert len(lines) == 1 and 'error:' in lines[0] and 'Traceback' not in out.stderr


def test_the_fault_table_in_markdown_names_no_path_of_this_machine(tmp_path):
    """``dnc-mpc faults --markdown`` writes the table docs/faults.md holds: the run's output
    directory becomes ``<out>`` and the repository's root is left out, so no machine path
    reaches the docs (test_standalone refuses one); the cells stay one line, ``|`` escaped."""
    from pathlib import Path

    from dnc_mpc_ros.cli.faults import markdown_table
    from dnc_mpc_ros.faults.harness import Outcome

    root = Path(__file__).resolve().parents[1]
    out = tmp_path / 'faults'
    observed = (f"error: --scenario {out}/cli_malformed_scenario/bad.yaml: no scenario in "
                f"{root}/config/scenarios; a | b\nnext")
    table = markdown_table([Outcome('cli_x', 'f', 'e', True, observed, 0.1, 90,
                                    str(out / 'cli_x'))], out)
    row = table.splitlines()[2]
    assert row == ('| `cli_x` | f | e | error: --scenario <out>/cli_malformed_scenario/bad.yaml:'
                   ' no scenario in config/scenarios; a \\| b next | pass |')
    assert str(tmp_path) not in table and str(root) not in table
