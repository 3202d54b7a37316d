"""Every calibrated threshold comes from the training frames: the test set's labels cannot move it."""
from __future__ import annotations

import dataclasses

import numpy as np

from place_recognition.evaluation.experiment import run_experiment
from place_recognition.training.train import TrainingOptions


def _permuted(dataset, seed: int):
    labels = list(np.random.default_rng(seed).permutation(dataset.labels))
    assert labels != list(dataset.labels)
    return dataclasses.replace(dataset, labels=[str(v) for v in labels])


def _calibration(model) -> tuple[dict, dict]:
    facts = dict(model.training['calibration'])
    return model.calibration.to_dict(), facts


def test_the_test_labels_do_not_move_any_calibrated_threshold(synth_dataset):
    options = TrainingOptions(cues=('crfh', 'sift'), every=1, folds=3, seed=0)
    true_model, true_result = run_experiment(synth_dataset, synth_dataset, options, peers=False, temporal=True)
    for seed in (1, 2):
        model, result = run_experiment(synth_dataset, _permuted(synth_dataset, seed), options, peers=False,
                                       temporal=True)
        assert _calibration(model) == _calibration(true_model)
        assert model.tau == true_model.tau and model.weights == true_model.weights
        # ... while the evaluation did read the (permuted) test labels
        assert result['methods']['gdas']['moaa']['avg_class_rate'] != \
            true_result['methods']['gdas']['moaa']['avg_class_rate']


def test_the_other_buildings_labels_and_the_test_labels_move_nothing(synth_dataset, synth_image):
    """The calibration's unknown frames are the training frames' places left out and the other building's frames,
    whose labels are ignored: neither theirs nor the test set's labels reach a calibrated value."""
    import cv2

    from place_recognition.data.dataset import Dataset
    rng = np.random.default_rng(5)
    other = [synth_image(p, rng)[:, ::-1] for p in (0, 1, 2) for _ in range(4)]   # mirrored frames: 'elsewhere'
    folder = synth_dataset.root + '-other'
    import os
    os.makedirs(folder, exist_ok=True)
    names = []
    for k, im in enumerate(other):
        name = f'{k:03d}.png'
        cv2.imwrite(os.path.join(folder, name), im)
        names.append(name)
    a = Dataset(names=names, labels=['x'] * len(names), root=folder)
    b = dataclasses.replace(a, labels=[str(v) for v in rng.integers(0, 3, len(names))])
    options = TrainingOptions(cues=('crfh', 'sift'), every=1, folds=3, seed=0)
    m1, r1 = run_experiment(synth_dataset, synth_dataset, options, peers=False, temporal=True, other_building=a)
    m2, r2 = run_experiment(synth_dataset, _permuted(synth_dataset, 3), options, peers=False, temporal=True,
                            other_building=b)
    assert _calibration(m1) == _calibration(m2)
    assert m1.training['calibration']['unknown_frames'] == {'other building': len(names), 'place left out': 30}
    assert r1['methods']['gdas']['moaa']['avg_class_rate'] != r2['methods']['gdas']['moaa']['avg_class_rate']
