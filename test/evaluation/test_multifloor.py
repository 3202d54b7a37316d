"""Done-when check of the core on real robot frames: train blocks 0,2,4,6,8, test blocks 1,3,5,7,9.

Prints the per-place-averaged accuracy of CRFH only, SIFT only and G-DAS for every method, and the
fraction of frames the cascade sent to SIFT at the model's tau (run with -s to see the table).
"""
from pathlib import Path

import numpy as np
import pytest

from place_recognition.cli.demo import format_quick_report
from place_recognition.data.load import load_dataset
from place_recognition.evaluation.scoring import quick_report, score_dataset
from place_recognition.svm.multiclass import METHODS
from place_recognition.training.train import TrainingOptions, train_model

PLACES_LST = Path(__file__).resolve().parents[2].parent / 'shared' / 'data' / 'multifloor' / 'places.lst'


@pytest.fixture(scope='module')
def multifloor_report():
    if not PLACES_LST.is_file():
        pytest.skip(f'{PLACES_LST} not found: the multifloor frames live in ../shared (CI has them)')
    data = load_dataset(str(PLACES_LST))
    train, test = data.select_blocks([0, 2, 4, 6, 8]), data.select_blocks([1, 3, 5, 7, 9])
    model = train_model(train, TrainingOptions(cues=('crfh', 'sift'), every=5))
    scored = score_dataset(model, test)
    return model, scored, quick_report(model, scored)


def test_multifloor_accuracies(multifloor_report, capsys):
    model, scored, report = multifloor_report
    with capsys.disabled():
        print('\nmultifloor (train blocks 0,2,4,6,8 every 5th frame; test blocks 1,3,5,7,9, 500 frames)')
        print(format_quick_report(report))
    assert len(scored.y) == 500 and np.all(scored.y >= 0)
    chance = 1 / len(model.places)
    for method in METHODS:
        r = report[method]
        for key in ('crfh', 'sift', 'gdas'):
            assert chance + 0.1 < r[key] <= 1.0, (method, key, r[key])
        c = r['cascade']
        assert 0.0 <= c['second_cue_fraction'] <= 1.0
        # The cascade can only use SIFT on fewer frames than G-DAS-on-every-frame does.
        assert c['second_cue_fraction'] < 1.0
    # Accumulating both cues beats the weaker cue alone (the paper's main G-DAS claim, on real frames).
    for method in ('oaa', 'moaa'):
        assert report[method]['gdas'] > min(report[method]['crfh'], report[method]['sift'])


def test_multifloor_cascade_limits(multifloor_report):
    """tau = -inf reproduces CRFH alone, tau = inf reproduces G-DAS on every frame.

    (tau = 0 is not "never": an OaO decision can have a negative confidence, when the voting winner
    lost its own pairwise comparison with the runner-up.)"""
    from place_recognition.evaluation.scoring import method_summary
    model, scored, report = multifloor_report
    for method in METHODS:
        low = method_summary(model, scored, method, tau=-np.inf)
        high = method_summary(model, scored, method, tau=float('inf'))
        assert low['cascade']['second_cue_fraction'] == 0.0
        assert low['cascade']['avg_class_rate'] == pytest.approx(low['crfh'])
        assert high['cascade']['second_cue_fraction'] == 1.0
        assert high['cascade']['avg_class_rate'] == pytest.approx(high['gdas'])


def test_multifloor_every_method_usable(multifloor_report):
    """With 25 training frames per place the moaa-oof soundness check passes (README figures use it)."""
    model, _, _ = multifloor_report
    assert model.methods_unusable == {}
    for c in model.cues:
        assert min(model.training['cross_validation'][c.name]['moaa_oof_margins'].values()) > 0
