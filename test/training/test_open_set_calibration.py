"""The open-set calibration's unknown frames: places left out in turn, another building, and the choices
made on them (training/calibrate.py, folds.left_out_place)."""
from __future__ import annotations

import numpy as np
import pytest

from place_recognition.reliability.novelty import calibrate_novelty, dissimilarity
from place_recognition.runtime.gdas import open_cascade
from place_recognition.svm.multiclass import METHODS
from place_recognition.training.calibrate import (
    CHOICE_RULES,
    OTHER_BUILDING,
    PLACE_LEFT_OUT,
    UnknownFrames,
    choose_novelty,
)
from place_recognition.training.folds import left_out_place
from place_recognition.training.train import TrainingOptions, train_model


def _kernel(n_per_place: int, m: int, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """A valid RBF kernel of points clustered by place."""
    rng = np.random.default_rng(seed)
    y = np.repeat(np.arange(m), n_per_place)
    x = rng.normal(0, 0.4, (len(y), 3)) + np.eye(m, 3)[y] * 3
    d = ((x[:, None, :] - x[None, :, :]) ** 2).sum(-1)
    return np.exp(-0.5 * d), y


def test_a_left_out_place_is_never_seen_by_its_fold_model():
    kernel, y = _kernel(8, 4)
    p = 2
    out = left_out_place(kernel, y, 4, 10.0, 0.5, p)
    assert out.f_oaa.shape == (8, 3) and out.f_oao.shape == (8, 3)      # M - 1 machines: the place is not one
    # the kernel among the left-out place's own frames is never read: changing it changes nothing
    changed = kernel.copy()
    rows = np.flatnonzero(y == p)
    changed[np.ix_(rows, rows)] = np.random.default_rng(1).uniform(0, 1, (8, 8))
    again = left_out_place(changed, y, 4, 10.0, 0.5, p)
    np.testing.assert_array_equal(again.f_oaa, out.f_oaa)
    np.testing.assert_array_equal(again.similarity, out.similarity)
    # ... nor are the place's labels: the other places' frames alone train the model
    relabelled = y.copy()
    relabelled[rows] = 0
    assert np.array_equal(left_out_place(kernel, np.where(y == p, p, relabelled), 4, 10.0, 0.5, p).f_oaa, out.f_oaa)


def test_training_leaves_every_place_out_and_keeps_them_as_unknown_rooms(synth_model, synth_dataset):
    facts = synth_model.training['calibration']
    assert facts['unknown_frames'] == {PLACE_LEFT_OUT: len(synth_dataset)}     # every frame once, as unknown
    rel = facts['reliable_holdout']['moaa']
    assert rel['unknown_frames'] == len(synth_dataset)
    assert facts['novelty_choice']['rule'].startswith('asked for')            # no other building: the asked rule
    assert synth_model.calibration.novelty.combine == 'min'
    filtered = facts['filtered_reliable']['moaa']
    assert filtered['left_out_frames'] == len(synth_dataset) and filtered['posterior'] == 0.999


def test_two_places_leave_no_place_out(synth_dataset):
    two = synth_dataset.subset([i for i, label in enumerate(synth_dataset.labels) if label != 'gamma'])
    model = train_model(two, TrainingOptions(cues=('crfh',), every=1, folds=2))
    assert model.training['calibration']['unknown_frames'] == {}


def _arrays(n: int, m: int, seed: int, far: tuple[float, float] = (0.0, 0.0)):
    """Scores of a 2-cue model on n frames and the (n, 2) similarities, shifted `far` (dissimilarity) per cue."""
    rng = np.random.default_rng(seed)
    scores = {method: [rng.normal(0, 1, (n, m)) for _ in range(2)] for method in ('oaa', 'moaa')}
    d = np.abs(rng.normal(1.0, 0.2, (n, 2))) + np.asarray(far)
    return scores, np.exp(-d)


def test_the_rule_is_chosen_on_the_other_building_where_only_the_last_cue_separates_it():
    known_scores, known_sim = _arrays(200, 3, 0)
    d = dissimilarity(known_sim)
    f_scores, f_sim = _arrays(60, 3, 1, far=(0.0, 3.0))          # another building: far in the second cue only
    l_scores, l_sim = _arrays(60, 2, 2)                          # places left out: like the known frames
    unknown = [UnknownFrames(OTHER_BUILDING, f_scores, f_sim), UnknownFrames(PLACE_LEFT_OUT, l_scores, l_sim,
                                                                            facts={'place': 0})]
    weights, taus = {'moaa': [1.0, 1.0]}, {'moaa': np.inf}     # every frame uses both cues
    cal, facts = choose_novelty(['crfh', 'sift'], d, known_scores, weights, taus, 'moaa', unknown, 0.01, 'min',
                                None, 0.75)
    assert cal.combine == 'last' and facts['combine'] == cal.combine
    assert {r['combine'] for r in facts['candidates']} == set(CHOICE_RULES) == {'min', 'last'}
    chosen = open_cascade('moaa', f_scores['moaa'], [1.0, 1.0], np.inf, dissimilarity(f_sim), cal)
    assert chosen.unknown.mean() > 0.9
    # without the other building the asked-for rule stays
    cal, facts = choose_novelty(['crfh', 'sift'], d, known_scores, weights, taus, 'moaa', unknown[1:], 0.01, 'min',
                                None, 0.75)
    assert cal.combine == 'min' and facts['rule'].startswith('asked for')


def test_the_threshold_moves_towards_the_other_building_by_the_margin():
    z = np.stack([np.arange(100.0), np.arange(100.0)], axis=1)
    plain = calibrate_novelty(['a', 'b'], z, 0.01, 'min', None, None, 0.75, 0.0)
    foreign = z[:20] + 1000.0                                    # combined z about 20 (median 49.5, IQR 49.5)
    moved = calibrate_novelty(['a', 'b'], z, 0.01, 'min', None, foreign, 0.75, 0.0)
    edge = float(np.quantile((foreign[:, 0] - 49.5) / 49.5, 0.05))
    t = plain.threshold['a+b']
    assert moved.threshold['a+b'] == pytest.approx(t + 0.75 * (edge - t))
    assert moved.threshold['a'] == plain.threshold['a']         # the send threshold of the first cue stays
    selfish = calibrate_novelty(['a', 'b'], z, 0.01, 'min', None, None, 0.75, 0.1)
    assert selfish.threshold['a+b'] == pytest.approx(t + 0.1 * (t - plain.center['a+b']))
    near = calibrate_novelty(['a', 'b'], z, 0.01, 'min', None, z[:20], 0.75, 0.1)
    assert near.threshold['a+b'] == t                             # an other building below the threshold: no move


def test_a_frame_of_an_unknown_place_flagged_reliable_is_an_error_of_the_calibration():
    from place_recognition.reliability.novelty import OpenDecisions, calibrate_reliable
    rng = np.random.default_rng(0)
    n, m = 200, 3
    y = rng.integers(0, m, n)
    v = np.eye(m)[y] * 3 + rng.normal(0, 1, (n, m))             # oaa scores: right and confident mostly
    per_cue = {method: [v] for method in METHODS}
    per_cue['oao'] = [v[:, :, None] - v[:, None, :]]         # V_ij = v_i - v_j
    decisions = {me: open_cascade(me, per_cue[me], [1.0], 0.5) for me in METHODS}
    plain = calibrate_reliable(decisions, y, 1, 0.95)
    t = plain.thresholds['oaa'][0]
    assert np.isfinite(t)
    # unknown frames decided with confidence above that threshold: counted as errors, the threshold rises
    conf = np.full(40, t + 0.5)
    unknown = OpenDecisions(np.zeros(40, np.int64), conf, np.zeros((40, m)), np.ones(40, np.int64),
                            np.zeros(40), np.zeros(40, bool), np.zeros(40, bool), np.zeros(40, bool),
                            np.zeros(40, bool), ['crfh'] * 40, np.tile(np.arange(m), (40, 1)))
    strict = calibrate_reliable(decisions, y, 1, 0.95, unknown={'oaa': [unknown]})
    assert strict.thresholds['oaa'][0] > t + 0.5
    assert strict.holdout['oaa']['unknown_flagged'] == 0 and strict.holdout['oaa']['unknown_frames'] == 40
    # frames decided unknown are never reliable, so they cost nothing
    decided = OpenDecisions(**{**vars(unknown), 'unknown': np.ones(40, bool)})
    same = calibrate_reliable(decisions, y, 1, 0.95, unknown={'oaa': [decided]})
    assert same.thresholds['oaa'][0] == t


def test_the_filtered_flag_is_set_only_where_the_left_out_places_say_the_model_may_vouch(synth_model):
    facts = synth_model.training['calibration']['filtered_reliable']
    evidence = synth_model.calibration.evidence
    for method in METHODS:
        assert evidence.reliable[method] == (0.999 if facts[method]['vouches'] else None)
        assert facts[method]['left_out_flagged_share'] is not None and facts[method]['left_out_limit'] == 0.02


def test_a_model_that_may_not_vouch_never_flags_and_stays_so_after_an_update(synth_dataset, synth_run2, monkeypatch,
                                                                            tmp_path):
    from place_recognition.model.place_model import PlaceModel
    from place_recognition.reliability.temporal import TemporalFilter
    from place_recognition.runtime.cascade import Cascade
    from place_recognition.training import calibrate
    from place_recognition.training.incremental import UpdateOptions, update_model
    real = calibrate.filtered_reliable_facts

    def flagged_left_out(*args, **kwargs):          # as if the filter had vouched for the places left out
        facts = real(*args, **kwargs)
        facts.update(vouches=False, vouches_why='5 of 30 frames of places left out flagged')
        return facts

    monkeypatch.setattr(calibrate, 'filtered_reliable_facts', flagged_left_out)
    model = train_model(synth_dataset, TrainingOptions(cues=('crfh', 'sift'), every=1, folds=3))
    assert all(model.calibration.evidence.reliable[m] is None for m in METHODS)
    model.save(tmp_path / 'm')
    model = PlaceModel.load(tmp_path / 'm')
    assert all(model.calibration.evidence.reliable[m] is None for m in METHODS)
    filt, runner = TemporalFilter.from_model(model, model.default_method), Cascade(model)
    answers = [filt.update(runner.run(image), 0.2 * k) for k, image in enumerate(synth_dataset.iter_images())]
    assert all(a.reliable is False for a in answers)             # the flag is there, and never set
    monkeypatch.undo()
    again = update_model(model, synth_run2, UpdateOptions(every=1, folds=3))   # no place left out here
    assert all(again.calibration.evidence.reliable[m] is None for m in METHODS)
    why = again.training['calibration']['filtered_reliable']['moaa']['vouches_why']
    assert why.startswith('5 of 30 frames') and why.endswith('(kept from the model updated)')
