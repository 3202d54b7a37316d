"""Evaluation of the open set, the reliable flag and the temporal filter."""
from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest

from place_recognition.evaluation.openset import (
    change_delays,
    open_set_metrics,
    reliable_metrics,
    switches,
    temporal_metrics,
)
from place_recognition.evaluation.scoring import score_dataset
from place_recognition.reliability.calibration import Calibration
from place_recognition.reliability.gate import GATE_GRID


def test_switches_and_change_delays_by_hand():
    true = np.array([0, 0, 0, 1, 1, 1, 1, 2, 2, 0])
    decided = np.array([0, 0, 0, 0, 0, 1, 1, 1, 2, 1])
    assert switches(true) == 3 and switches(decided) == 3 and switches(np.array([4])) == 0
    # change to 1 at frame 3: decided 1 from frame 5 (2 frames); to 2 at 7: from 8 (1); to 0 at 9: never (run of 1)
    assert change_delays(true, decided) == [2, 1, 1]
    assert change_delays(np.zeros(5), np.ones(5)) == []


def test_uncalibrated_model_reports_not_calibrated(synth_model):
    model = SimpleNamespace(places=synth_model.places, cue_names=synth_model.cue_names, default_method='moaa',
                            weights=synth_model.weights, tau=synth_model.tau, calibration=Calibration())
    scored = SimpleNamespace(known=np.ones(3, bool), y=np.zeros(3, np.int64), similarity={}, uninformative=None,
                             per_cue=lambda method: [np.zeros((3, 3)), np.zeros((3, 3))])
    o = open_set_metrics(model, scored)
    assert o['calibrated'] is False and o['auroc'] is None and o['unknown_rate'] is None
    r = reliable_metrics(model, scored)
    assert r['calibrated'] is False and r['precision'] is None and r['coverage'] is None


@pytest.fixture(scope='module')
def scored_synth(synth_model, synth_dataset):
    return score_dataset(synth_model, synth_dataset)


def test_metrics_on_the_training_frames(synth_model, scored_synth):
    r = reliable_metrics(synth_model, scored_synth)
    assert r['calibrated'] and r['target_precision'] == 0.99
    assert r['precision'] is None or 0 <= r['precision'] <= 1
    for m, v in r['by_method'].items():
        assert sum(s['frames'] for s in v['by_cues_used'].values()) == 30
    o = open_set_metrics(synth_model, scored_synth, scored_synth)   # the same frames as 'unknown': AUROC 0.5
    assert o['auroc'] == pytest.approx(0.5) and o['unknown_recall'] == o['known_false_unknown']
    t = temporal_metrics(synth_model, scored_synth)
    assert t['true_switches'] == 2 and t['frames'] == 30
    assert len(t['timeline']['filtered']) == 30 and t['timeline']['states'][-1] == 'unknown'
    assert 0 <= t['avg_class_rate'] <= 1 and t['update_us_median'] > 0
    assert len(t['delays_frames']) == 2
    g = t['gate']
    assert g['gate'] == synth_model.calibration.gate['moaa'] and len(g['sweep']) == len(GATE_GRID)
    w = g['without']
    assert w['gated_fraction'] == 0 and w['harm'] == 0 and w['avg_class_rate'] == pytest.approx(t['raw_avg_class_rate'])
    assert w['filtered_avg_class_rate'] == pytest.approx(t['avg_class_rate'])
    for row in g['sweep']:
        assert row['second_cue_fraction'] + row['gated_fraction'] == pytest.approx(w['second_cue_fraction'])


def _subset(scored, mask):
    """The frames of `mask` of a ScoredSet, as score_dataset would have given them."""
    import dataclasses
    mask = np.asarray(mask, bool)
    pick = (lambda d: {k: np.asarray(v)[mask] for k, v in d.items()})
    return dataclasses.replace(
        scored, y=scored.y[mask], labels=[lab for lab, k in zip(scored.labels, mask) if k],
        f_oaa=pick(scored.f_oaa), f_oao=pick(scored.f_oao), extract_ms=pick(scored.extract_ms),
        classify_ms=pick(scored.classify_ms), empty=pick(scored.empty), similarity=pick(scored.similarity),
        uninformative=scored.uninformative[mask], digests=[d for d, k in zip(scored.digests, mask) if k])


def test_test_frames_of_places_the_model_does_not_know_count_as_unknown(synth_model, scored_synth):
    import dataclasses
    # the last place's frames, relabelled as a room the model never saw (as the extended drive labels them)
    last = scored_synth.y == len(synth_model.places) - 1
    mixed = dataclasses.replace(scored_synth, y=np.where(last, -1, scored_synth.y),
                                labels=['meeting' if k else lab for lab, k in zip(scored_synth.labels, last)])
    known_only, unknown_only = _subset(mixed, ~last), _subset(mixed, last)
    unknown_only.y[:] = -1
    a = open_set_metrics(synth_model, mixed)
    b = open_set_metrics(synth_model, known_only, unknown_only)
    assert a['n_unknown'] == b['n_unknown'] == int(last.sum()) and a['n_unknown_in_test'] == int(last.sum())
    assert a['auroc'] == b['auroc'] and a['unknown_recall'] == b['unknown_recall']
    assert a['known_false_unknown'] == b['known_false_unknown'] and a['n_known'] == int((~last).sum())
    # with --unknown frames as well, both count
    c = open_set_metrics(synth_model, mixed, unknown_only)
    assert c['n_unknown'] == 2 * int(last.sum())
    # the filter runs over the whole sequence, rated on its known frames
    t = temporal_metrics(synth_model, mixed)
    assert t['frames'] == int((~last).sum()) and t['unknown_in_test']['frames'] == int(last.sum())
    assert 0 <= t['unknown_in_test']['filtered_unknown_fraction'] <= 1
    assert 'unknown_in_test' not in temporal_metrics(synth_model, scored_synth)
    assert 'n_unknown_in_test' not in open_set_metrics(synth_model, scored_synth)


def test_unknown_frames_flagged_reliable_and_the_imageclef_scores(synth_model, scored_synth):
    import dataclasses
    unknown = dataclasses.replace(scored_synth, y=np.full(len(scored_synth.y), -1))
    r = reliable_metrics(synth_model, scored_synth, unknown_scored=unknown)
    # the same frames as 'unknown': every one of them flagged reliable on the known side is an error here
    flagged = r['coverage'] * r['n_unknown']
    assert r['n_unknown'] == 30 and r['unknown_flagged'] == pytest.approx(r['coverage'])
    if flagged:
        assert r['precision_with_unknown'] == pytest.approx(r['precision'] / 2)
    o = open_set_metrics(synth_model, scored_synth, unknown)
    clef = o['imageclef']
    assert clef['with_open_set']['frames'] == clef['without_open_set']['frames'] == 60
    assert clef['without_open_set']['right'] <= 30              # without the rules no unknown frame is right
    s = clef['with_open_set']
    assert s['score'] == s['right'] - 0.5 * s['wrong'] and s['right'] + s['wrong'] == 60
    refrain = clef['with_open_set_refrain_unless_reliable']
    assert refrain['refrained'] == 60 - round(r['coverage'] * 30 + r['unknown_flagged'] * 30)
    t = temporal_metrics(synth_model, scored_synth, unknown)
    assert t['reliable']['threshold'] == synth_model.calibration.evidence.reliable['moaa']
    assert t['reliable']['n_unknown'] == 30 and 0 <= t['reliable']['unknown_flagged'] <= 1
    assert t['imageclef']['filtered']['frames'] == 60 and t['imageclef']['per_frame']['frames'] == 60
    assert t['imageclef']['filtered_refrain_unless_reliable']['refrained'] >= 0
    # without the open-set rules the filter answers a place on every frame: no unknown frame is ever right
    closed = t['imageclef']['filtered_without_open_set']
    assert closed['frames'] == 60 and closed['refrained'] == 0 and closed['right'] <= 30
    assert closed['score'] == closed['right'] - 0.5 * closed['wrong']


def test_the_filtered_reliable_is_also_rated_with_the_temporal_gate_as_the_node_runs_it(synth_model, scored_synth):
    import dataclasses

    from place_recognition.evaluation.openset import _times, open_decisions, run_gated_filter
    unknown = dataclasses.replace(scored_synth, y=np.full(len(scored_synth.y), -1))
    t = temporal_metrics(synth_model, scored_synth, unknown)
    gate = synth_model.calibration.gate.get('moaa')
    assert ('with_gate' in t['reliable']) == (gate is not None)
    if gate is None:                     # the synthetic model chose no gate: rate it with one all the same
        gate = 0.8
        synth_model.calibration.gate['moaa'] = gate
        try:
            t = temporal_metrics(synth_model, scored_synth, unknown)
        finally:
            synth_model.calibration.gate['moaa'] = None
    g = t['reliable']['with_gate']
    assert g['gate'] == gate and g['n_unknown'] == 30
    # the known frames' part is the gated filter over them, as the node would run it
    mask = np.ones(len(scored_synth.y), bool)
    times = _times(synth_model, scored_synth)
    plain = open_decisions(synth_model, scored_synth, 'moaa', mask)
    first = open_decisions(synth_model, scored_synth, 'moaa', mask, n_cues=1)
    states, rel = run_gated_filter(synth_model, plain, first, times, 'moaa', gate)
    assert g['coverage'] == pytest.approx(float(np.mean(rel)))
    known = scored_synth.y
    assert g['precision'] == (pytest.approx(float(np.mean(states[rel] == known[rel]))) if rel.any() else None)


def test_the_closed_set_filter_names_places_only_and_follows_the_frames(synth_model, scored_synth):
    from place_recognition.evaluation.openset import _plain_decisions, _times, run_closed_filter
    mask = np.ones(len(scored_synth.y), bool)
    plain = _plain_decisions(synth_model, scored_synth, 'moaa', mask)
    closed = run_closed_filter(synth_model, plain, _times(synth_model, scored_synth), 'moaa')
    m = len(synth_model.places)
    assert closed.shape == scored_synth.y.shape and ((0 <= closed) & (closed < m)).all()
    # it smooths the per-frame answers: it agrees with them on most frames and changes its answer less often
    assert np.mean(closed == plain.best) > 0.5
    assert np.count_nonzero(np.diff(closed)) <= np.count_nonzero(np.diff(plain.best))
