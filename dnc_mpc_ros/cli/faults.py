"""``dnc-mpc faults [--quick] [--case NAME]... [--json FILE]``: run the fault-injection cases
(:mod:`dnc_mpc_ros.faults.cases`) one after another, each in its own ROS domain, and print the
table: case | fault | expected | observed | result. Exit code 1 if any case failed, 2 for bad
arguments."""
from __future__ import annotations

import argparse
import json
import os
import signal
import sys
import time
from pathlib import Path


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument('--quick', action='store_true',
                        help='run the representative subset (the cases pytest runs in CI)')
    parser.add_argument('--case', action='append', default=None, metavar='NAME',
                        help='run only this case (repeatable); --list shows the names')
    parser.add_argument('--list', action='store_true', help='list the cases and exit')
    parser.add_argument('--json', default=None, metavar='FILE',
                        help='also write the results as JSON to FILE')
    parser.add_argument('--out', default=None,
                        help='directory for the logs and bags of every case (default: a new '
                             'runs/faults_<UTC time>)')
    parser.add_argument('--domains', default=None, metavar='LO-HI',
                        help='ROS domain ids for the cases, one per case in turn (default: '
                             '$DNC_MPC_FAULT_DOMAINS, else 51-101)')
    parser.add_argument('--markdown', action='store_true',
                        help='print the table as Markdown (for the README)')


def _select(args) -> list:
    from dnc_mpc_ros.faults.cases import BY_NAME, CASES
    if args.case:
        unknown = [n for n in args.case if n not in BY_NAME]
        if unknown:
            raise ValueError(f'unknown case {unknown[0]!r} (see dnc-mpc faults --list)')
        return [BY_NAME[n] for n in args.case]
    return [c for c in CASES if c.quick] if args.quick else list(CASES)


def run(args: argparse.Namespace) -> int:
    from dnc_mpc_ros.faults.harness import domain_range
    try:
        cases = _select(args)
        domains = domain_range(args.domains)
    except ValueError as exc:
        print(f'dnc-mpc faults: error: {exc}', file=sys.stderr)
        return 2
    if args.list:
        width = max(len(c.name) for c in cases)
        for c in cases:
            flags = ' '.join(f for f, on in (('[quick]', c.quick), (f'[needs {c.needs}]',
                                                                   bool(c.needs))) if on)
            print(f'{c.name:<{width}} {c.fault} {flags}')
        return 0
    from dnc_mpc_ros.runner.output_dir import new_output_dir
    out = Path(args.out) if args.out else new_output_dir('faults_')
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        print(f'dnc-mpc faults: error: --out {out}: not writable ({exc.strerror or exc})',
              file=sys.stderr)
        return 2
    os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
    # SIGTERM (a CI timeout) stops like Ctrl-C: the case in progress stops its processes
    signal.signal(signal.SIGTERM, signal.default_int_handler)
    try:
        outcomes = run_cases(cases, domains, out, progress=True)
    except KeyboardInterrupt:        # the case in progress has stopped its processes
        print('\ndnc-mpc faults: interrupted; every process of the case was stopped',
              file=sys.stderr)
        return 130
    print()
    print(markdown_table(outcomes, out) if args.markdown else text_table(outcomes))
    failed = [o for o in outcomes if not o.passed]
    total = sum(o.seconds for o in outcomes)
    print(f'\n{len(outcomes) - len(failed)} of {len(outcomes)} cases passed in {total:.0f} s; '
          f'logs and bags under {out}')
    if args.json:
        Path(args.json).write_text(json.dumps([o.__dict__ for o in outcomes], indent=1))
    return 1 if failed else 0


def run_cases(cases, domains, out: Path, progress: bool = False) -> list:
    """Warm the design store once, then run every case in turn (domain ids cycled)."""
    from dnc_mpc_ros.faults.harness import pick_domain, run_case, warm_design
    if progress:
        print('storing the controller design for the nodes (once) ...', flush=True)
    warm_design()
    outcomes = []
    next_index = 0
    for i, case in enumerate(cases):
        domain = pick_domain(domains, next_index)
        next_index = domains.index(domain) + 1
        t0 = time.monotonic()
        if progress:
            print(f'[{i + 1}/{len(cases)}] {case.name} (domain {domain}) ...', end=' ',
                  flush=True)
        o = run_case(case, domain, out / case.name)
        outcomes.append(o)
        if progress:
            print(f'{"pass" if o.passed else "FAIL"} ({time.monotonic() - t0:.1f} s)',
                  flush=True)
    return outcomes


def _result(o) -> str:
    return 'pass' if o.passed else 'FAIL'


def markdown_table(outcomes, out: Path | None = None) -> str:
    """The table as markdown, for docs/faults.md: the run's ``out`` directory written as
    ``<out>`` and the repository's root left out of the paths in the observations, so that
    no path of this machine gets into the docs."""
    root = str(Path(__file__).resolve().parents[2]) + '/'
    outs = sorted({str(out.resolve()), str(out.absolute())} if out is not None else (),
                  key=len, reverse=True)

    def cell(text: str) -> str:
        for o in outs:
            text = text.replace(o, '<out>')
        text = text.replace(root, '')
        return text.replace('|', '\\|').replace('\n', ' ')
    rows = ['| case | fault | expected | observed | result |', '|---|---|---|---|---|']
    rows += [f'| `{o.name}` | {cell(o.fault)} | {cell(o.expected)} | {cell(o.observed)} | '
             f'{_result(o)} |' for o in outcomes]
    return '\n'.join(rows)


def text_table(outcomes, widths=(30, 34, 34, 64, 6)) -> str:
    """The table as text: columns case | fault | expected | observed | result, every cell
    wrapped to its column."""
    import textwrap
    head = ('case', 'fault', 'expected', 'observed', 'result')
    sep = '-+-'.join('-' * w for w in widths)

    def row(cells) -> list[str]:
        wrapped = [textwrap.wrap(c, w) or [''] for c, w in zip(cells, widths)]
        return [' | '.join((col[i] if i < len(col) else '').ljust(w)
                           for col, w in zip(wrapped, widths)).rstrip()
                for i in range(max(len(col) for col in wrapped))]
    lines = row(head) + [sep]
    for o in outcomes:
        lines += row((o.name, o.fault, o.expected, f'{o.observed} ({o.seconds:.0f} s)',
                      _result(o))) + [sep]
    return '\n'.join(lines)
