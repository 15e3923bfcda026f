"""The repository stands alone: no tracked file points at anything outside it.

Checked over every tracked text file (``git ls-files``; binary files skipped):

- no reference to files or places that are not in the repository (private design notes,
  style guides, the task tracker, machine paths);
- every ``docs/<name>.md`` that a file cites exists, and every "docs/design.md section N"
  names a section that docs/design.md has;
- the paper's equations are cited in the one format that docs/equations.md documents,
  ``eq. (N) `label```, with the number that its table gives for the label, and never by a
  bare LaTeX label in parentheses (except in strings the program prints, whose wording is
  kept so the output does not change).
"""
from __future__ import annotations

import ast
import re
import subprocess
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
SELF = 'test/test_standalone.py'
EQUATIONS = 'docs/equations.md'
DESIGN = 'docs/design.md'

#: (text, case-insensitive) that must not occur in any tracked file
#: (the names are assembled here so that this file does not itself contain them)
FORBIDDEN = (('DESIGN' + '.md', False), ('STYLE' + '.md', False), ('the ' + 'issue', True),
             ('/' + 'work/', False), ('..' + '/shared', False))
#: a parenthesized label here is not a citation: the paper's own abbreviation, quoted
NOT_CITATIONS = (re.compile(r'steady state \(SS\)'),)
#: labels that are also ordinary words or code names: a backticked one need not be a citation
AMBIGUOUS_LABELS = frozenset({'local', 'system', 'identity', 'weights', 'nominal',
                              'centralized', 'sub', 'Phat', 'SS', 'TM', 'prop'})

CITATION = re.compile(r'eq\.\s+\((\d+)\)\s+(`{1,2})([A-Za-z][A-Za-z0-9]*)\2')
EQ_NUMBER = re.compile(r'\beqs?\.\s+\((\d+)\)')
DESIGN_SECTION = re.compile(r'(?i)\bdesign(\.md)?,?\s+(?:section|sec\.|§)\s*(\d+)')


def tracked_texts() -> dict[str, str]:
    """path -> text of every tracked file that is UTF-8 text (from the working tree)."""
    try:
        top = subprocess.run(['git', 'rev-parse', '--show-toplevel'], cwd=ROOT,
                             capture_output=True, text=True, check=True).stdout.strip()
        out = subprocess.run(['git', 'ls-files', '-z'], cwd=ROOT, capture_output=True,
                             check=True).stdout
    except (OSError, subprocess.CalledProcessError) as exc:
        pytest.skip(f'not a git checkout ({exc})')
    if Path(top).resolve() != ROOT:
        pytest.skip(f'{ROOT} is not the top of its git checkout (a copied package)')
    texts = {}
    for name in out.decode().split('\0'):
        path = ROOT / name
        if not name or not path.is_file():
            continue
        data = path.read_bytes()
        if b'\0' in data:
            continue
        try:
            texts[name] = data.decode('utf-8')
        except UnicodeDecodeError:
            continue
    return texts


def equation_table(text: str) -> dict[str, str]:
    """label -> printed number (``'24'``, ``'Corollary 1'``) from docs/equations.md's table."""
    table = {}
    for line in text.splitlines():
        m = re.match(r'\|\s*([^|`]+?)\s*\|\s*`([A-Za-z][A-Za-z0-9]*)`\s*\|', line)
        if m:
            table[m.group(2)] = m.group(1)
    return table


def program_string_spans(text: str) -> list[tuple[tuple[int, int], tuple[int, int]]]:
    """Spans ``((line, col), (end_line, end_col))`` (1-based lines, character columns) of the
    string literals of a Python file that are program data (printed, logged, compared), i.e.
    every string except docstrings and other bare string statements."""
    tree = ast.parse(text)
    docs = {id(node.value) for node in ast.walk(tree)
            if isinstance(node, ast.Expr) and isinstance(node.value, ast.Constant)
            and isinstance(node.value.value, str)}
    lines = text.splitlines()

    def col(line: int, byte_col: int) -> int:
        return len(lines[line - 1].encode('utf-8')[:byte_col].decode('utf-8'))

    spans = []
    for node in ast.walk(tree):
        if id(node) in docs:
            continue
        if isinstance(node, ast.JoinedStr) or (isinstance(node, ast.Constant)
                                               and isinstance(node.value, str)):
            spans.append(((node.lineno, col(node.lineno, node.col_offset)),
                          (node.end_lineno, col(node.end_lineno, node.end_col_offset))))
    return spans


def bare_label_hits(name: str, text: str, labels) -> list[tuple[int, int, re.Match]]:
    """``(line, col, match)`` of every label in parentheses that is meant as a citation."""
    pattern = re.compile(r'\((' + '|'.join(sorted(map(re.escape, labels), key=len,
                                                   reverse=True)) + r')\)')
    spans = program_string_spans(text) if name.endswith('.py') else []
    hits = []
    for lineno, line in enumerate(text.splitlines(), 1):
        for m in pattern.finditer(line):
            start = m.start()
            if start and re.match(r'[\w.]', line[start - 1]):
                continue                    # a call or an index, e.g. trace(Phat)
            if any(p.search(line) for p in NOT_CITATIONS):
                continue
            pos = (lineno, start)
            if any(a <= pos < b for a, b in spans):
                continue                    # printed by the program: wording kept
            hits.append((lineno, start, m))
    return hits


@pytest.fixture(scope='module')
def texts() -> dict[str, str]:
    return tracked_texts()


@pytest.fixture(scope='module')
def table(texts) -> dict[str, str]:
    assert EQUATIONS in texts, f'{EQUATIONS} is missing'
    t = equation_table(texts[EQUATIONS])
    assert len([n for n in t.values() if n.isdigit()]) == 33, 'the paper numbers 33 equations'
    return t


def test_no_reference_to_things_outside_the_repository(texts):
    bad = []
    for name, text in texts.items():
        if name == SELF:
            continue
        for lineno, line in enumerate(text.splitlines(), 1):
            for word, fold in FORBIDDEN:
                if (word.lower() in line.lower()) if fold else (word in line):
                    bad.append(f'{name}:{lineno}: {word!r}: {line.strip()[:100]}')
    assert not bad, 'references outside the repository:\n' + '\n'.join(bad)


def test_cited_docs_exist(texts):
    missing = []
    for name, text in texts.items():
        for m in re.finditer(r'\bdocs/([A-Za-z0-9_.-]+?\.md)\b', text):
            if not (ROOT / 'docs' / m.group(1)).is_file():
                missing.append(f'{name}: docs/{m.group(1)}')
    assert not missing, 'cited but missing:\n' + '\n'.join(sorted(set(missing)))


def test_design_sections_are_cited_by_file_and_exist(texts):
    assert DESIGN in texts, f'{DESIGN} is missing'
    sections = set(re.findall(r'^## (\d+)\.', texts[DESIGN], flags=re.M))
    bad = []
    for name, text in texts.items():
        if name == SELF:
            continue
        for m in DESIGN_SECTION.finditer(text):
            lineno = text.count('\n', 0, m.start()) + 1
            if not (m.group(1) and text[max(0, m.start() - 5):m.start()] == 'docs/'):
                bad.append(f'{name}:{lineno}: {m.group(0)!r} (write docs/design.md section N)')
            elif m.group(2) not in sections:
                bad.append(f'{name}:{lineno}: {DESIGN} has no section {m.group(2)}')
    assert not bad, '\n'.join(bad)


def test_equations_are_cited_by_number_and_label(texts, table):
    numbers = {n for n in table.values() if n.isdigit()}
    bad = []
    for name, text in texts.items():
        if name == SELF:
            continue
        for m in CITATION.finditer(text):
            lineno = text.count('\n', 0, m.start()) + 1
            number, label = m.group(1), m.group(3)
            if label not in table:
                bad.append(f'{name}:{lineno}: {m.group(0)}: no label {label!r} in {EQUATIONS}')
            elif table[label] != number:
                bad.append(f'{name}:{lineno}: {m.group(0)}: {label} is eq. ({table[label]})')
        for m in EQ_NUMBER.finditer(text):
            if m.group(1) not in numbers:
                lineno = text.count('\n', 0, m.start()) + 1
                bad.append(f'{name}:{lineno}: {m.group(0)}: the paper has no such equation')
    assert not bad, '\n'.join(bad)


def test_no_bare_label_citations(texts, table):
    bad = []
    for name, text in texts.items():
        if name == SELF:
            continue
        for lineno, _, m in bare_label_hits(name, text, table):
            label = m.group(1)
            want = f'eq. ({table[label]}) `{label}`' if table[label].isdigit() else table[label]
            bad.append(f'{name}:{lineno}: {m.group(0)}: write {want}')
    assert not bad, 'labels cited without their number:\n' + '\n'.join(bad)


def test_backticked_labels_carry_their_number(texts, table):
    """A backticked label that is not also a word or a code name is a citation, so it needs
    its ``eq. (N)`` in front (or, for a proposition or the corollary, its name)."""
    strict = [label for label in table if label not in AMBIGUOUS_LABELS]
    pattern = re.compile(r'(`{1,2})(' + '|'.join(strict) + r')\1(?!\w)')
    bad = []
    for name, text in texts.items():
        if name in (SELF, EQUATIONS):
            continue
        for m in pattern.finditer(text):
            before = text[max(0, m.start() - 24):m.start()]
            if not re.search(r'eq\.\s+\(\d+\)\s+$', before):
                lineno = text.count('\n', 0, m.start()) + 1
                bad.append(f'{name}:{lineno}: {m.group(0)} without eq. (N)')
    assert not bad, '\n'.join(bad)
