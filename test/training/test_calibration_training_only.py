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
