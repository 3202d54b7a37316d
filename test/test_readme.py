"""The README is true where a test can check it (issue 10, items 15-17): synopsis defaults, installed
folders, the files its experiment command writes to docs/, and the wording of measured figures."""
import re
from pathlib import Path

from place_recognition.cli import build_parser
from place_recognition.evaluation.figures import FIGURES

ROOT = Path(__file__).resolve().parents[1]
README = (ROOT / 'README.md').read_text(encoding='utf-8')


def _subparser(name: str):
    parser = build_parser()
    action = next(a for a in parser._actions if a.dest == 'command')
    return action.choices[name]


def test_synopsis_method_is_the_default():
    """Item 15: `[--method X]` in the train synopsis is what train uses without the option."""
    synopsis = README[README.index('place-recognition train DATASET'):README.index('place-recognition classify')]
    shown = re.search(r'\[--method ([\w-]+)\]', synopsis).group(1)
    default = next(a.default for a in _subparser('train')._actions if a.dest == 'method')
    assert shown == default == 'moaa'


def test_readme_claims_only_folders_that_are_installed():
    """Item 16: the README may say `models/` is installed only when there is a models/ folder."""
    claims_models = re.search(r'`models/`[^.]*share/place_recognition', README.replace('\n', ' '))
    assert not claims_models or (ROOT / 'models').is_dir()


def test_docs_hold_what_the_readme_experiment_writes():
    """Item 17: the README's experiment command writes report.md and the plots to docs/multifloor."""
    assert '--report docs/multifloor' in README
    for name in ('report.md',) + FIGURES:
        assert (ROOT / 'docs' / 'multifloor' / name).is_file(), name
    report = (ROOT / 'docs' / 'multifloor' / 'report.md').read_text()
    # the report is the run whose numbers the README quotes
    assert '| modified OaA | 67.8 | 85.4 | 88.6 |' in report and '| modified OaA | 67.8 | 85.4 | 88.6 |' in README


def test_measured_figures_say_they_are_one_run():
    """Item 17: timing tables say they are one run on this machine; the crfh newline is documented."""
    performance = README[README.index('## Performance'):README.index('## Dependencies')]
    assert performance.count('one run') >= 2 and '2-core machine' in performance
    assert 'ends with a newline' in README and 'the reference `.crfh` files have none' in README
