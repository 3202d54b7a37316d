"""The open-set cascade on arrays (`runtime.gdas.open_cascade`) on a problem worked by hand; its equality
with the frame-by-frame cascade on a trained model is in test/reliability/test_novelty.py."""
from __future__ import annotations

import numpy as np

from place_recognition.reliability.novelty import ReliableCalibration, calibrate_novelty
from place_recognition.runtime.gdas import open_cascade
from place_recognition.svm.multiclass import METHODS


def _hand_problem():
    # OaA scores of 2 cues for 4 frames; tau = 0.5.
    v1 = np.array([[2.0, 0.0], [0.3, 0.0], [2.0, 0.0], [0.1, 0.0]])      # confidences 2, 0.3, 2, 0.1
    v2 = np.array([[0.0, 5.0], [0.0, 5.0], [0.0, 5.0], [0.0, 5.0]])
    return [v1, v2]


def test_open_cascade_rules_by_hand():
    per_cue = _hand_problem()
    cal = calibrate_novelty(['crfh', 'sift'], np.stack([np.arange(100.0)] * 2, axis=1), 0.02)
    far, near = 1000.0, 10.0
    d = np.array([[near, near], [near, near], [far, far], [far, near]])
    bad = np.array([False, False, False, True])
    r = open_cascade('oaa', per_cue, [1.0, 1.0], 0.5, d, cal, bad)
    # frame 0 confident and typical: one cue; frame 1 unsure: two cues; frame 2 confident but novel:
    # sent on by novelty, still novel with both cues -> unknown; frame 3 uninformative: stops, unknown.
    assert r.used.tolist() == [1, 2, 2, 1]
    assert r.novelty_triggered.tolist() == [False, False, True, False]
    assert r.unknown.tolist() == [False, False, True, True]
    assert r.uninformative.tolist() == [False, False, False, True]
    assert r.best.tolist() == [0, 1, 1, 0]
    assert r.novelty_cues == ['crfh', 'crfh+sift', 'crfh+sift', 'crfh']
    # without calibration: the paper's cascade (frame 3 still stops: uninformative)
    plain = open_cascade('oaa', per_cue, [1.0, 1.0], 0.5, None, None, bad)
    assert plain.used.tolist() == [1, 2, 1, 1] and plain.unknown.tolist() == [False, False, False, True]
    assert np.isnan(plain.novelty).all() and not plain.reliable.any()
    rel = ReliableCalibration(0.99, {m: [1.0, 1.0] for m in METHODS}, {})
    r = open_cascade('oaa', per_cue, [1.0, 1.0], 0.5, d, cal, bad, rel)
    # confidences: 2 (1 cue), |5 - 0.3| = 4.7 (2 cues); unknown frames are never reliable
    assert r.reliable.tolist() == [True, True, False, False]
