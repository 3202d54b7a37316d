"""The filtered answer's `reliable` on held-out sequences with places left out (reliability/filtered.py)."""
from __future__ import annotations

import numpy as np

from place_recognition.reliability.filtered import DEFAULT_POSTERIOR, filtered_reliable_facts, with_place_left_out
from place_recognition.reliability.novelty import OpenDecisions
from place_recognition.reliability.temporal import EvidenceModel, TemporalFilter, fit_transitions
from place_recognition.svm.multiclass import METHODS

PLACES = ['hall', 'kitchen', 'office']


def _decisions(best: np.ndarray, m: int, gap: float = 3.0) -> OpenDecisions:
    n = len(best)
    gaps = np.full((n, m), gap)
    gaps[np.arange(n), best] = 0.0
    return OpenDecisions(best.astype(np.int64), np.full(n, gap), gaps, np.ones(n, np.int64), np.zeros(n),
                         np.zeros(n, bool), np.zeros(n, bool), np.zeros(n, bool), np.zeros(n, bool), ['crfh'] * n,
                         np.argsort(gaps, axis=1, kind='stable'))


def _make_filter():
    labels = ['hall'] * 40 + ['kitchen'] * 40 + ['office'] * 40
    t = fit_transitions(labels, np.arange(120) / 5.0, PLACES)
    e = EvidenceModel({m: [1.5] for m in METHODS}, {'crfh': 0.01}, 0.5, {}, {m: DEFAULT_POSTERIOR for m in METHODS})
    return lambda: TemporalFilter(t, e, 'oaa')


def test_a_left_out_place_is_put_behind_every_other_place():
    d = _decisions(np.array([0, 1, 1]), 2)                      # a model of hall and office (kitchen left out)
    full = with_place_left_out(d, 1)
    assert full.gaps.shape == (3, 3) and full.best.tolist() == [0, 2, 2]
    assert (full.gaps[:, 1] > full.gaps.max(axis=1) - 1e-9).all()


def test_frames_of_a_left_out_place_flagged_reliable_are_errors():
    y = np.repeat([0, 1, 2], 40)
    times = np.arange(120) / 5.0
    known = _decisions(y, 3)                                    # every held-out decision right
    facts = filtered_reliable_facts(_make_filter(), known, times, y, [], 0.99)
    top = {r['posterior']: r for r in facts['holdout_grid']}[0.9]
    assert top['precision'] == 1.0 and top['left_out_flagged'] == 0
    # kitchen left out: a model of hall and office calls its frames office, confidently
    rows = np.flatnonzero(y == 1)
    lopo = _decisions(np.ones(len(rows), np.int64), 2)           # index 1 of (hall, office): office
    facts = filtered_reliable_facts(_make_filter(), known, times, y, [(1, rows, lopo)], 0.99)
    top = {r['posterior']: r for r in facts['holdout_grid']}[0.9]
    assert top['left_out_flagged'] > 0 and top['precision'] < 1.0
    assert facts['left_out_frames'] == 40 and facts['posterior'] == DEFAULT_POSTERIOR
