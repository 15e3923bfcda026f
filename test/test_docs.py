"""The documentation says what the code does: the README's Python example prints what the
README quotes, and every relative link of the README and docs/ reaches a file and a heading."""
from __future__ import annotations

import re
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
DOCS = [ROOT / 'README.md', *sorted((ROOT / 'docs').glob('*.md'))]


def _blocks(text: str) -> list[tuple[str, str]]:
    """(language, body) of every fenced code block, in order."""
    return re.findall(r'^```(\w*)\n(.*?)^```', text, flags=re.S | re.M)


def test_readme_python_example_prints_what_the_readme_quotes():
    blocks = _blocks((ROOT / 'README.md').read_text(encoding='utf-8'))
    i = next(k for k, (lang, _) in enumerate(blocks) if lang == 'python')
    code, quoted = blocks[i][1], blocks[i + 1][1]
    proc = subprocess.run([sys.executable, '-c', code], cwd=ROOT, capture_output=True,
                          text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr[-2000:]
    assert proc.stdout.split() == quoted.split()


def _anchor(heading: str) -> str:
    """GitHub's anchor of a Markdown heading: lower case, punctuation dropped, spaces as -."""
    h = re.sub(r'[`*_]', '', heading.strip().lower())
    h = re.sub(r'[^\w\- ]', '', h)
    return h.replace(' ', '-')


def _anchors(path: Path) -> set[str]:
    text = re.sub(r'^```.*?^```', '', path.read_text(encoding='utf-8'), flags=re.S | re.M)
    return {_anchor(m) for m in re.findall(r'^#+ (.+)$', text, flags=re.M)}


def _links(path: Path) -> list[str]:
    text = re.sub(r'^```.*?^```', '', path.read_text(encoding='utf-8'), flags=re.S | re.M)
    return [t for t in re.findall(r'\]\(([^)\s]+)\)', text)
            if not re.match(r'[a-z]+:', t)]


def broken_links(path: Path) -> list[str]:
    """The relative links of ``path`` whose file or heading does not exist."""
    bad = []
    for link in _links(path):
        target, _, anchor = link.partition('#')
        dest = (path.parent / target).resolve() if target else path
        if not dest.exists():
            bad.append(f'{link} (no such file)')
        elif anchor and dest.suffix == '.md' and anchor not in _anchors(dest):
            bad.append(f'{link} (no such heading)')
    return bad


@pytest.mark.parametrize('path', DOCS, ids=lambda p: p.relative_to(ROOT).as_posix())
def test_relative_links_resolve(path):
    bad = broken_links(path)
    assert not bad, f'{path.relative_to(ROOT)}: ' + ', '.join(bad)


def test_the_link_check_finds_a_broken_link(tmp_path):
    """Pages made here, in tmp_path: a link to a page that does not exist, to a heading that
    does not exist, and to one inside a code block must be reported; the rest not."""
    other, page, absent = (tmp_path / f'{stem}.md' for stem in ('other', 'page', 'absent'))
    other.write_text('## 11. The core (no ROS)\n```\n# not a heading\n```\n')
    page.write_text(f'# A title\n\n[ok](#a-title) [bad](#b-title) [gone]({absent.name}) '
                    f'[there]({other.name}#11-the-core-no-ros) '
                    f'[code]({other.name}#not-a-heading) [web](https://example.org/x)\n')
    assert broken_links(page) == ['#b-title (no such heading)', f'{absent.name} (no such file)',
                                  f'{other.name}#not-a-heading (no such heading)']
