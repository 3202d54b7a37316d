"""Every relative link of the README, CONTRIBUTING.md and docs/*.md resolves: to an existing file or
folder, and, for a `#anchor` into a Markdown page, to a heading of that page (GitHub's slugs) or an
`<a id="...">` anchor in its prose."""
import re
from pathlib import Path
from urllib.parse import unquote

import pytest

ROOT = Path(__file__).resolve().parents[1]
PAGES = [ROOT / 'README.md', ROOT / 'CONTRIBUTING.md'] + sorted((ROOT / 'docs').glob('*.md'))

FENCE = re.compile(r'^(```|~~~).*?^\1[^\n]*$', re.M | re.S)
INLINE_CODE = re.compile(r'(`+)(?:(?!\1).)+?\1', re.S)
LINK = re.compile(r'!?\[(?:[^\[\]]|\[[^\[\]]*\])*\]\(\s*<?([^)\s>]+)>?(?:\s+"[^"]*")?\s*\)')
HEADING = re.compile(r'^ {0,3}(#{1,6})\s+(.*?)\s*#*\s*$', re.M)
HTML_ANCHOR = re.compile(r'<a\s+(?:id|name)="([^"]+)"\s*>')


def _prose(text: str) -> str:
    """The page without fenced code blocks and inline code (no links live there)."""
    return INLINE_CODE.sub('', FENCE.sub('', text))


def slug(heading: str) -> str:
    """GitHub's anchor of a heading: markup and punctuation dropped, lower case, spaces to hyphens."""
    text = re.sub(r'!?\[([^\]]*)\]\([^)]*\)', r'\1', heading)       # a link keeps its text
    text = text.replace('`', '').replace('*', '').strip().lower()
    text = re.sub(r'[^\w\- ]', '', text)
    return text.replace(' ', '-')


def anchors(page: Path) -> set:
    seen: dict = {}
    out = set()
    for _, title in HEADING.findall(FENCE.sub('', page.read_text(encoding='utf-8'))):
        base = slug(title)
        n = seen.get(base, 0)
        out.add(base if n == 0 else f'{base}-{n}')
        seen[base] = n + 1
    return out | set(HTML_ANCHOR.findall(_prose(page.read_text(encoding='utf-8'))))


def links(page: Path):
    for target in LINK.findall(_prose(page.read_text(encoding='utf-8'))):
        if re.match(r'[a-z][a-z0-9+.-]*:', target, re.I):          # http:, https:, mailto:
            continue
        yield target


def test_the_pages_exist():
    names = {p.relative_to(ROOT).as_posix() for p in PAGES}
    for name in ('README.md', 'CONTRIBUTING.md', 'docs/ros2.md', 'docs/cli.md', 'docs/method.md',
                 'docs/simulation.md', 'docs/results.md', 'docs/open-set.md', 'docs/performance.md'):
        assert name in names, name


def test_an_html_anchor_counts_but_one_in_code_does_not(tmp_path):
    page = tmp_path / 'p.md'
    page.write_text('# Title\n\n<a id="here"></a>**Here.** text\n\n`<a id="quoted">`\n', encoding='utf-8')
    assert anchors(page) == {'title', 'here'}


def test_slugs_follow_github():
    assert slug('Bag replay (`place-recognition replay`)') == 'bag-replay-place-recognition-replay'
    assert slug("The paper's experiments on the multifloor frames") == 'the-papers-experiments-on-the-multifloor-frames'
    assert slug('Evaluation (`evaluation/`)') == 'evaluation-evaluation'


@pytest.mark.parametrize('page', PAGES, ids=lambda p: p.relative_to(ROOT).as_posix())
def test_every_relative_link_resolves(page):
    assert page.is_file()
    broken = []
    for target in links(page):
        path, _, anchor = target.partition('#')
        dest = (page.parent / unquote(path)).resolve() if path else page
        if not dest.exists():
            broken.append(f'{target}: no file {dest.relative_to(ROOT) if dest.is_relative_to(ROOT) else dest}')
        elif anchor and dest.suffix == '.md' and anchor not in anchors(dest):
            broken.append(f'{target}: no heading #{anchor} in {dest.relative_to(ROOT)}')
    assert not broken, '\n'.join(broken)


def test_the_link_check_sees_links():
    """The checker finds the README's links (a regex that matched nothing would pass every page)."""
    found = list(links(ROOT / 'README.md'))
    assert 'docs/ros2.md' in found and 'docs/simulation_strip.png' in found
