"""The report of a mutation run (``make mutate``, docs/testing.md): mutmut's verdicts per module
and every surviving mutant with its diff.

Reads mutmut's working directory (``mutants/``: one ``<module>.py.meta`` of exit codes per
mutated module) with mutmut's own classes, so a status means what it means to ``mutmut
results``. Writes ``<out>/report.txt`` (the table, then the survivors with a one-line summary of
each diff) and ``<out>/report.json`` (the same plus the full diffs and the mutants without a
covering test), and prints the table. Works on a run that is still going or was stopped: the
mutants not yet tested are counted as ``not checked``.

    .venv/bin/python tools/mutation_report.py [--root DIR] [--out runs/mutation]
"""
from __future__ import annotations

import argparse
import datetime
import json
import os
import re
import subprocess
import sys
from collections import Counter, defaultdict
from importlib.metadata import version
from pathlib import Path

#: where the equivalent mutants are listed, each with its change and the reason (a table in
#: the section of that title): a survivor listed there, whose change is still the one listed,
#: counts as 'equivalent' and leaves the score's denominator
EQUIVALENTS_DOC = Path('docs') / 'testing.md'
EQUIVALENTS_SECTION = '## Equivalent mutants'
_ROW = re.compile(r'^\| `([^`]+__mutmut_\d+)` \| (.+?) \| (.+) \|$')

#: the columns of the table, in this order; any other status mutmut reports is appended
STATUSES = ('killed', 'survived', 'equivalent', 'timeout', 'no tests', 'suspicious', 'segfault',
            'caught by type check', 'skipped', 'check was interrupted by user', 'not checked')
#: verdicts that mean the tests noticed the mutant
DETECTED = ('killed', 'timeout', 'caught by type check')


def _one_line(diff: str, start_line: int | None) -> str:
    """``L<n>: <removed> -> <added>`` from a unified diff (its first changed lines)."""
    minus = [ln[1:].strip() for ln in diff.splitlines()
             if ln.startswith('-') and not ln.startswith('---')]
    plus = [ln[1:].strip() for ln in diff.splitlines()
            if ln.startswith('+') and not ln.startswith('+++')]

    def cut(s: str) -> str:
        return s if len(s) <= 110 else s[:107] + '...'
    old = cut(minus[0]) if minus else ''
    new = cut(plus[0]) if plus else '(removed)'
    more = max(len(minus), len(plus)) - 1
    where = f'L{start_line}: ' if start_line else ''
    return f'{where}`{old}` -> `{new}`' + (f' (+{more} lines)' if more > 0 else '')


def equivalents(path: Path) -> dict[str, dict]:
    """``{mutant id: {'change', 'reason'}}`` from the table of :data:`EQUIVALENTS_DOC`."""
    if not path.is_file():
        return {}
    out, inside = {}, False
    for line in path.read_text().splitlines():
        if line.startswith('## '):
            inside = line.strip() == EQUIVALENTS_SECTION
        elif inside and (m := _ROW.match(line.strip())):
            out[m.group(1)] = {'change': m.group(2).strip(), 'reason': m.group(3).strip()}
    return out


def _change(summary: str) -> str:
    """The summary of a diff without its line number (numbers move with any edit above)."""
    return re.sub(r'^L\d+: ', '', summary)


def collect(root: Path, equivalents_doc: Path | None = None) -> dict:
    listed = equivalents(equivalents_doc or root / EQUIVALENTS_DOC)
    os.chdir(root)   # mutmut reads setup.cfg and walks source_paths from the working directory
    from mutmut.configuration import config, get_mutants_dir
    from mutmut.mutation.data import SourceFileMutationData
    from mutmut.mutation.diff_apply import get_diff_for_mutant
    from mutmut.stats import status_by_exit_code
    from mutmut.utils.file_utils import walk_mutatable_files
    from mutmut.utils.format_utils import mangled_name_from_mutant_name

    config()
    modules, survivors, no_tests, attention, equivalent, stale = {}, [], [], [], [], []
    for path in sorted(walk_mutatable_files()):
        if not (get_mutants_dir() / (str(path) + '.meta')).exists():
            continue
        m = SourceFileMutationData(path=path)
        m.load()
        if not m.exit_code_by_key:
            continue
        counts: Counter = Counter()
        shadowed = m.shadowed_by_key()
        for key, code in m.exit_code_by_key.items():
            status = status_by_exit_code[code]
            span = m.source_span_by_key.get(key)
            line = span.start_line if span else None
            if status in ('survived', 'timeout', 'suspicious', 'segfault'):
                diff = get_diff_for_mutant(key, path=path)
                row = {'id': key, 'module': str(path), 'line': line, 'status': status,
                       'summary': _one_line(diff, line), 'diff': diff}
                entry = listed.get(key)
                if status == 'survived' and entry is not None:
                    if entry['change'] == _change(row['summary']):
                        status = row['status'] = 'equivalent'
                        row['reason'] = entry['reason']
                        equivalent.append(row)
                    else:   # the code changed since it was listed: look at it again
                        stale.append(dict(row, listed_change=entry['change']))
                if status == 'equivalent':
                    pass
                elif status == 'survived':
                    row['shadowed_by'] = shadowed.get(key)
                    survivors.append(row)
                else:
                    attention.append(row)
            counts[status] += 1
            if status == 'no tests':
                no_tests.append({'id': key, 'module': str(path), 'line': line,
                                 'function': mangled_name_from_mutant_name(key)})
        modules[str(path)] = {'total': sum(counts.values()), **{s: counts[s] for s in counts}}
        modules[str(path)].update(_scores(counts))
    return {'modules': modules, 'survivors': survivors, 'attention': attention,
            'no_tests': no_tests, 'equivalent': equivalent, 'stale_equivalents': stale}


def _scores(counts) -> dict:
    """``score``: detected among the non-equivalent mutants checked; ``score_reached``: the
    same among those that a test reached (without "no tests")."""
    checked = (sum(counts.values()) - counts['not checked'] - counts['skipped']
               - counts['equivalent'])
    reached = checked - counts['no tests']
    detected = sum(counts[s] for s in DETECTED)
    return {'score': round(detected / checked, 4) if checked else None,
            'score_reached': round(detected / reached, 4) if reached else None}


def _pct(x: float | None) -> str:
    return '-' if x is None else f'{100 * x:.1f}%'


def _statuses(modules: dict) -> list[str]:
    seen = {s for row in modules.values() for s in row
            if s not in ('total', 'score', 'score_reached')}
    return [s for s in STATUSES if s in seen] + sorted(seen - set(STATUSES))


def table(data: dict) -> str:
    modules = data['modules']
    cols = _statuses(modules)
    head = ['module', 'total', *cols, 'score', 'score reached']
    rows = []
    totals: Counter = Counter()
    for name, row in modules.items():
        totals.update({k: row.get(k, 0) for k in ['total', *cols]})
        rows.append([name, row['total'], *(row.get(c, 0) for c in cols), _pct(row['score']),
                     _pct(row['score_reached'])])
    scores = _scores(Counter({c: totals[c] for c in cols}))
    rows.append(['**all**', totals['total'], *(totals[c] for c in cols), _pct(scores['score']),
                 _pct(scores['score_reached'])])
    lines = ['| ' + ' | '.join(head) + ' |', '|' + '---|' * len(head)]
    lines += ['| ' + ' | '.join(str(c) for c in r) + ' |' for r in rows]
    unchecked = totals['not checked']
    if unchecked:
        lines.append(f"\n{totals['total'] - unchecked} of {totals['total']} mutants checked; "
                     'the others are "not checked" (a run still going or stopped at its budget; '
                     'mutmut takes the mutants with the fastest tests first).')
    return '\n'.join(lines)


def markdown(data: dict, meta: dict) -> str:
    out = ['# Mutation report', '',
           f"mutmut {meta['mutmut']} on `{meta['commit']}`, report of {meta['written']}. "
           'score = (killed + timeout) / (total - not checked - skipped - equivalent); a '
           'mutant is "equivalent" when listed in docs/testing.md with its change and the '
           'reason; one with "no tests" is one that no test of the fast tier reaches: it '
           'counts as not detected in "score" and is left out of "score reached".',
           '', table(data), '']
    survivors = data['survivors']
    out += [f'## Surviving mutants ({len(survivors)})', '',
            'The tests pass with this change. `mutmut show <id>` prints the whole diff; '
            '"shadowed by" names a surviving mutant that removes the code around this one.', '']
    by_module = defaultdict(list)
    for s in survivors:
        by_module[s['module']].append(s)
    for module, rows in by_module.items():
        out += [f'### {module} ({len(rows)})', '']
        for s in rows:
            note = f" (shadowed by `{s['shadowed_by'].rpartition('.')[2]}`)" \
                if s.get('shadowed_by') else ''
            out.append(f"- `{s['id'].rpartition('.')[2]}` {s['summary']}{note}")
        out.append('')
    if data['stale_equivalents']:
        out += [f"## Listed as equivalent, but the change is not the one listed "
                f"({len(data['stale_equivalents'])})", '',
                f'The code changed since the entry in {EQUIVALENTS_DOC} was written: look at '
                'the mutant again and update or remove the entry.', '']
        out += [f"- `{r['id']}` now {r['summary']}, listed {r['listed_change']}"
                for r in data['stale_equivalents']]
        out.append('')
    if data['equivalent']:
        out += [f"## Equivalent ({len(data['equivalent'])}, listed in {EQUIVALENTS_DOC})", '']
        out += [f"- `{r['id'].rpartition('.')[2]}` {r['summary']}: {r['reason']}"
                for r in data['equivalent']]
        out.append('')
    if data['attention']:
        out += [f"## Timed out, suspicious or crashed ({len(data['attention'])})", '']
        out += [f"- {a['status']}: `{a['id']}` {a['summary']}" for a in data['attention']]
        out.append('')
    if data['no_tests']:
        out += [f"## No covering test in the fast tier ({len(data['no_tests'])} mutants)", '']
        per_fn = Counter(n['function'] for n in data['no_tests'])
        out += [f'- `{fn}`: {n}' for fn, n in sorted(per_fn.items())]
        out.append('')
    return '\n'.join(out)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    ap.add_argument('--root', type=Path, default=Path(__file__).resolve().parents[1],
                    help='the repository whose mutants/ to read (default: this one)')
    ap.add_argument('--out', type=Path, default=Path('runs/mutation'),
                    help='where report.txt and report.json go (relative to --root)')
    ap.add_argument('--equivalents', type=Path, default=None,
                    help=f'the file listing the equivalent mutants (default: {EQUIVALENTS_DOC} '
                         'of --root)')
    args = ap.parse_args(argv)
    root = args.root.resolve()
    data = collect(root, args.equivalents.resolve() if args.equivalents else None)
    if not data['modules']:
        print(f'no mutation results in {root}/mutants: run `make mutate` first', file=sys.stderr)
        return 1
    commit = subprocess.run(['git', 'rev-parse', '--short', 'HEAD'], cwd=root,
                            capture_output=True, text=True).stdout.strip() or 'unknown'
    dirty = subprocess.run(['git', 'status', '--porcelain', '--', 'dnc_mpc_ros', 'vehicle_sim',
                            'test'], cwd=root, capture_output=True, text=True).stdout.strip()
    meta = {'mutmut': version('mutmut'),
            'commit': commit + (' + uncommitted changes' if dirty else ''),
            'written': datetime.datetime.now().isoformat(timespec='seconds')}
    out = args.out if args.out.is_absolute() else root / args.out
    out.mkdir(parents=True, exist_ok=True)
    (out / 'report.json').write_text(json.dumps({'meta': meta, **data}, indent=1))
    (out / 'report.txt').write_text(markdown(data, meta))
    print(table(data))
    print(f"\n{len(data['survivors'])} surviving mutants; list and diffs in "
          f"{out / 'report.txt'} and {out / 'report.json'}")
    return 0


if __name__ == '__main__':
    sys.exit(main())
