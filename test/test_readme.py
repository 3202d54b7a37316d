"""The documentation is true where a test can check it: the README's length and installed folders,
the synopsis defaults of docs/cli.md, the files the experiment command of docs/results.md writes to
docs/, and the wording of measured figures in docs/performance.md and docs/cli.md."""
import re
from pathlib import Path

from place_recognition.cli import build_parser
from place_recognition.evaluation.figures import FIGURES

ROOT = Path(__file__).resolve().parents[1]
README = (ROOT / 'README.md').read_text(encoding='utf-8')
CLI = (ROOT / 'docs' / 'cli.md').read_text(encoding='utf-8')
RESULTS = (ROOT / 'docs' / 'results.md').read_text(encoding='utf-8')
PERFORMANCE = (ROOT / 'docs' / 'performance.md').read_text(encoding='utf-8')


def _subparser(name: str):
    parser = build_parser()
    action = next(a for a in parser._actions if a.dest == 'command')
    return action.choices[name]


def test_readme_is_a_front_page():
    """The README stays a front page of at most 300 lines; the reference lives in docs/."""
    assert len(README.splitlines()) <= 300
    assert '## Dependencies (why each is there)' in README


def test_synopsis_method_is_the_default():
    """`[--method X]` in the train synopsis of docs/cli.md is what train uses without the option."""
    synopsis = CLI[CLI.index('place-recognition train DATASET'):CLI.index('place-recognition classify')]
    shown = re.search(r'\[--method ([\w-]+)\]', synopsis).group(1)
    default = next(a.default for a in _subparser('train')._actions if a.dest == 'method')
    assert shown == default == 'moaa'


def test_readme_claims_only_folders_that_are_installed():
    """The README may say `models/` is installed only when there is a models/ folder."""
    claims_models = re.search(r'`models/`[^.]*share/place_recognition', README.replace('\n', ' '))
    assert not claims_models or (ROOT / 'models').is_dir()


def test_docs_hold_what_the_results_experiment_writes():
    """The experiment command of docs/results.md writes report.md and the plots to docs/multifloor."""
    assert '--report docs/multifloor' in RESULTS
    for name in ('report.md',) + FIGURES:
        assert (ROOT / 'docs' / 'multifloor' / name).is_file(), name
    report = (ROOT / 'docs' / 'multifloor' / 'report.md').read_text()
    # the report is the run whose numbers docs/results.md quotes
    assert '| modified OaA | 67.8 | 85.4 | 88.6 |' in report and '| modified OaA | 67.8 | 85.4 | 88.6 |' in RESULTS


def test_measured_figures_say_they_are_one_run():
    """Timing figures say they are one run on this machine; the crfh newline is documented."""
    assert PERFORMANCE.count('one run') >= 2 and '2-core machine' in PERFORMANCE
    assert 'ends with a newline' in CLI and 'the reference `.crfh` files have none' in CLI


def test_readme_says_why_each_dependency_is_there():
    """Every pinned package of requirements.txt has a row in the README's Dependencies table."""
    table = README[README.index('## Dependencies (why each is there)'):]
    pinned = [line.split('==')[0].strip() for line in (ROOT / 'requirements.txt').read_text().splitlines()
              if line.strip() and not line.startswith('#')]
    assert pinned and not [name for name in pinned if name not in table]
