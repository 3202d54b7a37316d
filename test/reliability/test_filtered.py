"""The filtered answer's `reliable` on held-out sequences with places left out (reliability/filtered.py)."""
from __future__ import annotations

import numpy as np
import pytest

from place_recognition.reliability.filtered import (
    DEFAULT_POSTERIOR,
    LEFT_OUT_FLAG_LIMIT,
    filtered_reliable_facts,
    with_place_left_out,
)
from place_recognition.reliability.novelty import OpenDecisions
from place_recognition.reliability.temporal import EvidenceModel, TemporalFilter, fit_transitions
from place_recognition.svm.multiclass import METHODS

PLACES = ['hall', 'kitchen', 'office']
N = 100          # frames of each place at 5 fps: 20 s, longer than the dwell the filtered flag needs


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
    y = np.repeat([0, 1, 2], N)
    times = np.arange(3 * N) / 5.0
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
    assert facts['left_out_frames'] == N and facts['posterior'] == DEFAULT_POSTERIOR


def test_a_model_that_vouches_for_its_left_out_places_may_not_vouch():
    y = np.repeat([0, 1, 2], N)
    times = np.arange(3 * N) / 5.0
    known = _decisions(y, 3)
    rows = np.flatnonzero(y == 1)
    # kitchen left out and confidently called office: the filter follows it and vouches
    confident = filtered_reliable_facts(_make_filter(), known, times, y,
                                        [(1, rows, _decisions(np.ones(len(rows), np.int64), 2))], 0.99)
    assert confident['left_out_flagged_share'] > LEFT_OUT_FLAG_LIMIT and confident['vouches'] is False
    assert f'{N} frames of places left out' in confident['vouches_why']
    # kitchen left out and decided unknown on every frame (its best guess hall and office by turns): never vouched for
    mixed = _decisions(np.arange(len(rows)) % 2, 2)
    mixed.unknown[:] = True
    facts = filtered_reliable_facts(_make_filter(), known, times, y, [(1, rows, mixed)], 0.99)
    assert facts['left_out_flagged_share'] == 0.0 and facts['vouches'] is True
    # no place left out: no evidence against vouching
    facts = filtered_reliable_facts(_make_filter(), known, times, y, [], 0.99)
    assert facts['left_out_flagged_share'] is None and facts['vouches'] is True


def test_the_posterior_asked_for_is_rated_even_off_the_grid():
    y = np.repeat([0, 1, 2], N)
    facts = filtered_reliable_facts(_make_filter(), _decisions(y, 3), np.arange(3 * N) / 5.0, y, [], 0.99,
                                    posterior=0.9995)
    assert facts['posterior'] == 0.9995 and 0.9995 in [r['posterior'] for r in facts['holdout_grid']]
    with pytest.raises(ValueError, match='posterior must be in'):
        filtered_reliable_facts(_make_filter(), _decisions(y, 3), np.arange(3 * N) / 5.0, y, [], 0.99, posterior=0.0)
