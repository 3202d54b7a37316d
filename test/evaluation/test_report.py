"""Markdown report and plots from an evaluation result."""
import json
from types import SimpleNamespace

import numpy as np
import pytest
from matplotlib import image as mpimg

from place_recognition.evaluation.figures import FIGURES
from place_recognition.evaluation.report import write_report
from place_recognition.evaluation.results import evaluate_scored
from place_recognition.evaluation.scoring import ScoredSet
from place_recognition.reliability.calibration import Calibration
from place_recognition.svm.multiclass import METHODS

PNG_MAGIC = b'\x89PNG\r\n\x1a\n'


def _scored(seed=0, n=90, places=('corridor', 'kitchen', 'office'), cues=('crfh', 'sift')):
    rng = np.random.default_rng(seed)
    m = len(places)
    y = rng.integers(0, m, n)
    y[:4] = -1
    pairs = [(i, j) for i in range(m) for j in range(i + 1, m)]
    f_oaa, f_oao, dhat, ext, cls, empty = {}, {}, {}, {}, {}, {}
    for k, c in enumerate(cues):
        f = rng.normal(-1, 0.7, size=(n, m))
        known = np.flatnonzero(y >= 0)
        f[known, y[known]] += rng.uniform(0.3, 2.5, len(known))
        f_oaa[c] = f
        f_oao[c] = np.stack([(f[:, i] - f[:, j]) / 2 + rng.normal(0, 0.3, n) for i, j in pairs], axis=1)
        dhat[c] = {'moaa': np.full(m, 0.6), 'moaa-oof': np.full(m, 0.5)}
        ext[c], cls[c] = rng.uniform(1, 2, n) * (1 + 4 * k), rng.uniform(0.2, 1, n) * (1 + 9 * k)
        empty[c] = rng.random(n) < 0.05 * k
    labels = [places[j] if j >= 0 else 'lab' for j in y]
    scored = ScoredSet(list(places), list(cues), y, labels, f_oaa, f_oao, dhat, ext, cls, empty)
    model = SimpleNamespace(places=list(places), cue_names=list(cues), default_method='moaa-oof',
                            weights={mth: [1.0, 1.2][:len(cues)] for mth in METHODS},
                            tau={mth: 0.25 for mth in METHODS}, calibration=Calibration())
    return evaluate_scored(model, scored, peers={'nearest neighbour': {'avg_class_rate': 0.61, 'accuracy': 0.63,
                                                                       'aurc': 0.2, 'auroc': 0.7}})


@pytest.fixture(scope='module')
def result():
    return _scored()


def _check_pngs(folder):
    for name in FIGURES:
        path = folder / name
        data = path.read_bytes()
        assert data[:8] == PNG_MAGIC, name
        assert len(data) > 2000, name
        img = mpimg.imread(path)
        pixels = img.reshape(-1, img.shape[-1])
        assert np.any(pixels != pixels[0]), f'{name} is blank'          # more than one distinct colour
        assert (np.abs(pixels - pixels[0]).sum(axis=1) > 0).mean() > 0.005, f'{name} is nearly blank'


def test_write_report_files_and_content(result, tmp_path):
    folder = tmp_path / 'report'
    md = write_report(result, folder)
    assert md == folder / 'report.md' and md.exists()
    _check_pngs(folder)
    text = md.read_text()
    assert text.startswith('# ')
    for name in FIGURES:
        assert f']({name})' in text
    for heading in ('## Data', 'Fig. 5', 'Fig. 7', 'AURC', 'AUROC', '## Peers', '## Timing', 'nearest neighbour'):
        assert heading in text
    # the Fig. 5 table: one row per method, the G-DAS rate in percent with one decimal
    gdas = result['methods']['gdas']['moaa']['avg_class_rate']
    assert f"| modified OaA | {100 * result['methods']['crfh']['moaa']['avg_class_rate']:.1f} |" in text
    assert f'{100 * gdas:.1f}' in text
    assert f"{100 * result['cascade']['oaa']['at_gdas']['compute_saving']:.1f}" in text
    assert 'G-DAS level' in text and 'model tau' in text and 'ideal confidence' in text
    assert '4 with a label the model does not know' in text


def test_write_report_refuses_to_overwrite(result, tmp_path):
    folder = tmp_path / 'r'
    write_report(result, folder)
    before = (folder / 'report.md').read_text()
    with pytest.raises(FileExistsError, match='report.md exists; choose another --report folder'):
        write_report(result, folder)
    assert (folder / 'report.md').read_text() == before
    write_report(result, folder, overwrite=True)
    _check_pngs(folder)


def test_write_report_never_writes_over_files_of_the_users_own(result, tmp_path):
    """A folder holding a file of a report's names (a confusion.png, a report.md of the user's own) is refused,
    with --overwrite too, and nothing in it changes; a report of the package's own is replaced, its plot that
    the new result does not draw removed."""
    folder = tmp_path / 'mine'
    folder.mkdir()
    (folder / 'confusion.png').write_bytes(b'my own plot')
    with pytest.raises(FileExistsError, match='holds no report of this package'):
        write_report(result, folder, overwrite=True)
    assert sorted(p.name for p in folder.iterdir()) == ['confusion.png']
    assert (folder / 'confusion.png').read_bytes() == b'my own plot'
    ours = tmp_path / 'ours'
    write_report(result, ours)
    (ours / 'temporal.png').write_bytes(b'a plot of an earlier report')
    write_report({k: v for k, v in result.items() if k != 'temporal'}, ours, overwrite=True)
    assert not (ours / 'temporal.png').exists()
    _check_pngs(ours)


def test_write_report_from_json_and_single_cue(tmp_path):
    loaded = json.loads(json.dumps(_scored(seed=2, n=40, cues=('crfh',))))
    loaded['peers'] = {}
    md = write_report(loaded, str(tmp_path / 'single'))
    _check_pngs(tmp_path / 'single')
    text = md.read_text()
    assert 'no cascade' in text and 'No peer results' in text


def test_peers_table_is_readable(tmp_path):
    """Issue 10, item 13: no raw Python dicts/lists, no 'None', no 15-digit times in the Peers section."""
    import re

    from place_recognition.evaluation.peers import PeerResult
    base = _scored(seed=3)
    rng = np.random.default_rng(4)
    y = np.asarray([base['places'].index(p) for p in base['places']] * 10)
    peer = PeerResult('bow', rng.integers(0, 3, len(y)), rng.random(len(y)), 0.0, rng.uniform(1, 3, len(y)),
                      {'n_words': 1000, 'C': 0.1, 'cv': [{'C': 0.1, 'rate': 0.712345678}], 'trained_on': 'sv',
                       'gamma': 1.23456789012345},
                      alternatives={'margin': rng.random(len(y))})
    platt = PeerResult('platt', y.copy(), np.ones(len(y)), 0.0, rng.uniform(1, 3, len(y)), {'on': 'crfh'})
    result = dict(base, peers={'bow': peer.summary(y, 3), 'platt': platt.summary(y, 3)})
    text = write_report(result, tmp_path / 'r').read_text()
    section = text[text.index('## Peers'):text.index('## Timing')]
    assert 'bag of visual words' in section and 'Platt' in section
    for bad in ('{', '}', '[', ']', 'None', 'auroc_note'):
        assert bad not in section.replace('](', ''), (bad, section)
    assert not re.search(r'\d\.\d{5,}', section), section
    assert 'AUROC undefined: every decision is right' in section          # platt is always right here
    assert 'gamma 1.235' in section and 'cv 1 entries (in the JSON)' in section
    assert '| margin confidence: AURC / AUROC |' in section


def _legends(fig) -> dict:
    return {ax.get_title(): [t.get_text() for t in ax.get_legend().get_texts()] for ax in fig.axes
            if ax.get_visible() and ax.get_legend() is not None}


def test_fig7_marks_the_cascade_with_and_without_the_temporal_gate(result, tmp_path, monkeypatch):
    from place_recognition.evaluation import figures as report
    figures = []
    monkeypatch.setattr(report, '_save', lambda fig, path: figures.append(fig))
    gated = dict(result, temporal={'gate': {
        'method': 'moaa', 'gate': 0.8,
        'without': {'second_cue_fraction': 0.75, 'avg_class_rate': 0.882},
        'at_model_gate': {'second_cue_fraction': 0.414, 'avg_class_rate': 0.878}}})
    for doc in (result, gated):
        report._fig7(doc, tmp_path / 'fig7.png')
    plain, marked = _legends(figures[0]), _legends(figures[1])
    assert not any('temporal gate' in t for texts in plain.values() for t in texts)
    moaa = marked['modified OaA']
    assert '... and temporal gate 0.8 (41 %)' in moaa and 'model tau, open-set rules (75 %)' in moaa
    assert all(not any('gate' in t for t in texts) for title, texts in marked.items() if title != 'modified OaA')
