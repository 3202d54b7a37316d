"""The calibration a model carries: saved and loaded with it, optional for older models, checked on load."""
from __future__ import annotations

import json
import shutil

import numpy as np
import pytest

from place_recognition.model.format import MANIFEST, ModelError
from place_recognition.model.place_model import PlaceModel
from place_recognition.reliability.calibration import Calibration
from place_recognition.reliability.novelty import DEFAULT_UNKNOWN_RATE
from place_recognition.runtime.cascade import Cascade
from place_recognition.svm.multiclass import METHODS
from place_recognition.training.train import TrainingOptions, train_model


@pytest.fixture(scope='module')
def saved(synth_model, tmp_path_factory):
    folder = tmp_path_factory.mktemp('calibrated') / 'model'
    synth_model.save(folder)
    return folder


@pytest.fixture
def legacy(saved, tmp_path):
    """The same model as saved before calibration existed (version 1, no `calibration`)."""
    dst = tmp_path / 'legacy'
    shutil.copytree(saved, dst)
    manifest = json.loads((dst / MANIFEST).read_text())
    del manifest['calibration']
    (dst / MANIFEST).write_text(json.dumps(manifest))
    return dst


def test_calibration_is_saved_as_strict_json_and_loaded_back(synth_model, saved):
    text = (saved / MANIFEST).read_text()
    manifest = json.loads(text, parse_constant=lambda c: pytest.fail(f'non-strict JSON constant {c}'))
    assert manifest['version'] == 1
    assert {'quality', 'fps', 'novelty', 'reliable', 'temporal'} <= set(manifest['calibration'])
    loaded = PlaceModel.load(saved)
    a, b = synth_model.calibration, loaded.calibration
    assert b.novelty == a.novelty and b.quality == a.quality and b.fps == a.fps
    assert b.reliable.thresholds == a.reliable.thresholds and b.reliable.target == a.reliable.target
    np.testing.assert_allclose(b.transitions.jump, a.transitions.jump)
    assert b.evidence == a.evidence


def test_loaded_model_decides_as_the_trained_one(synth_model, saved, synth_test_frames):
    loaded = PlaceModel.load(saved)
    for _, image in synth_test_frames[:4]:
        a, b = Cascade(synth_model).run(image).to_dict(), Cascade(loaded).run(image).to_dict()
        a.pop('timing_ms'), b.pop('timing_ms')
        assert a == b


def test_a_model_saved_before_calibration_loads_and_says_not_calibrated(legacy, synth_test_frames):
    model = PlaceModel.load(legacy)
    assert model.calibration.novelty is None and model.calibration.reliable is None
    assert not model.calibration.temporal
    r = Cascade(model).run(synth_test_frames[0][1])
    j = r.to_dict()
    assert j['novelty'] is None and j['reliable'] is None and j['unknown'] is False
    # the image-quality check needs no calibration
    black = Cascade(model).run(np.zeros((96, 96, 3), np.uint8))
    assert black.uninformative and black.unknown and not black.confident


@pytest.mark.parametrize('breaker, needle', [
    (lambda c: c.update(novelty='x'), 'novelty'),
    (lambda c: c['novelty'].update(cues=['sift', 'crfh']), 'novelty calibration is for cues'),
    (lambda c: c['reliable']['thresholds'].pop('oao'), 'reliable calibration needs'),
    (lambda c: c['temporal']['transitions'].update(states=['a', 'b']), 'transition model'),
    (lambda c: c['temporal'].pop('evidence'), 'temporal calibration needs'),
    (lambda c: c['quality'].update(lens='dirty'), 'image quality threshold'),
    (lambda c: c.update(fps=-5), 'fps'),
])
def test_broken_calibration_is_one_clear_model_error(saved, tmp_path, breaker, needle):
    dst = tmp_path / 'broken'
    shutil.copytree(saved, dst)
    manifest = json.loads((dst / MANIFEST).read_text())
    breaker(manifest['calibration'])
    (dst / MANIFEST).write_text(json.dumps(manifest))
    with pytest.raises(ModelError) as info:
        PlaceModel.load(dst)
    message = str(info.value)
    assert needle in message and str(dst / MANIFEST) in message and '\n' not in message


def test_calibration_from_none_is_empty():
    c = Calibration.from_dict(None, ['a', 'b'], ['crfh'])
    assert c.novelty is None and c.reliable is None and not c.temporal


def test_training_facts_and_options(synth_model, synth_dataset):
    facts = synth_model.training['calibration']
    assert facts['unknown_rate'] == DEFAULT_UNKNOWN_RATE and facts['target_precision'] == 0.99
    assert set(facts['reliable_holdout']) == set(METHODS)
    assert facts['sequence'] == {'frames': 30, 'times': 'frame order at 5 fps'}
    model = train_model(synth_dataset, TrainingOptions(cues=('crfh',), every=2, folds=2, unknown_rate=0.2,
                                                       target_precision=0.9, fps=10.0))
    assert model.calibration.novelty.rate == 0.2 and model.calibration.reliable.target == 0.9
    assert model.calibration.fps == 10.0
    assert list(model.calibration.novelty.threshold) == ['crfh']
    assert model.training['calibration']['sequence']['times'] == 'frame order at 10 fps'


@pytest.mark.parametrize('name', ['unknown', 'Unknown', 'UNKNOWN'])
def test_a_place_called_unknown_is_refused(synth_dataset, name):
    renamed = synth_dataset.subset(range(len(synth_dataset)))
    renamed.labels = [name if label == 'beta' else label for label in renamed.labels]
    with pytest.raises(ValueError, match=f"called '{name}', and 'unknown' \\(in any case\\) is reserved"):
        train_model(renamed, TrainingOptions(cues=('crfh',), every=1, folds=2))
