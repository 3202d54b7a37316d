"""Novelty (unknown places), the reliable flag, and the open-set cascade on arrays and frame by frame."""
from __future__ import annotations

import json

import numpy as np
import pytest

from place_recognition.cues.output import CueOutput
from place_recognition.reliability.novelty import (
    DEFAULT_UNKNOWN_RATE,
    UNKNOWN,
    NoveltyCalibration,
    ReliableCalibration,
    calibrate_novelty,
    choose_reliable_threshold,
    dissimilarity,
    precision_lower_bound,
)
from place_recognition.runtime.cascade import Cascade
from place_recognition.runtime.gdas import open_cascade
from place_recognition.svm.multiclass import METHODS, decide
from place_recognition.training.folds import folds_for, out_of_fold
from place_recognition.training.train import TrainingOptions, train_model


# --------------------------------------------------------------------------- novelty by hand
def test_dissimilarity_is_minus_log_similarity():
    np.testing.assert_allclose(dissimilarity([1.0, np.exp(-2.0), 0.5]), [0.0, 2.0, np.log(2.0)])
    assert dissimilarity([0.0])[0] == np.inf          # an empty feature matches nothing


def test_calibrate_novelty_by_hand():
    # cue a: held-out d = 0..99 (median 49.5, IQR 49.5); cue b: d = 2 * (0..99) (median 99, IQR 99).
    d = np.stack([np.arange(100.0), 2 * np.arange(100.0)], axis=1)
    assert calibrate_novelty(['a', 'b'], d, rate=0.05, send_rate=0.5).threshold['a'] == pytest.approx(1 / 99)
    cal = calibrate_novelty(['a', 'b'], d, rate=0.05, self_margin=0.0)   # the quantile itself
    assert cal.median == [49.5, 99.0] and cal.scale == pytest.approx([49.5, 99.0])
    # z is the same for both cues, so min(z_a, z_b) = z; (1 - 0.05) quantile, 'higher': the 95th of 100 values.
    z = (np.arange(100.0) - 49.5) / 49.5
    for key in ('a', 'b', 'a+b'):
        assert cal.threshold[key] == pytest.approx(z[95])
        assert cal.center[key] == pytest.approx(0.0)
        assert cal.holdout_exceed[key] == pytest.approx(0.04)      # strictly above the threshold
    # normalised: 0 at the held-out median, 1 at the threshold, > 1 above it
    nov, exceeded = cal.score(np.array([[49.5, 99.0], [95.0, 190.0], [96.0, 192.0]]))
    np.testing.assert_allclose(nov, [0.0, 1.0, z[96] / z[95]])
    assert exceeded.tolist() == [False, False, True]


def test_min_rule_novel_only_when_every_computed_cue_is_far():
    d = np.stack([np.arange(100.0), np.arange(100.0)], axis=1)
    cal = calibrate_novelty(['crfh', 'sift'], d, rate=0.02, combine='min')
    far, near = 500.0, 10.0
    _, exceeded = cal.score(np.array([[far, far], [far, near], [near, far], [far, np.nan], [far, np.inf]]))
    # both far: novel; one near: known; a cue not computed (nan) or empty (inf) is left out of the set
    assert exceeded.tolist() == [True, False, False, True, True]
    nov, exceeded = cal.score(np.array([[np.inf, np.inf]]))
    assert np.isnan(nov[0]) and not exceeded[0]             # nothing informative: no novelty evidence


def test_last_rule_far_in_the_last_cue_is_novel_and_the_first_cue_only_sends_on():
    # with 'last', a frame with both cues is judged by the last (SIFT) alone: far in SIFT, or far in
    # both, is novel; far in CRFH only is not. CRFH's own threshold is its send level (send_rate).
    d = np.stack([np.arange(100.0), np.arange(100.0)], axis=1)
    cal = calibrate_novelty(['crfh', 'sift'], d, rate=0.02, combine='last', send_rate=0.25, self_margin=0.0)
    far, near = 500.0, 10.0
    _, exceeded = cal.score(np.array([[far, far], [far, near], [near, far], [near, np.nan]]))
    assert exceeded.tolist() == [True, False, True, False]
    z = (np.arange(100.0) - 49.5) / 49.5
    assert cal.threshold['crfh'] == pytest.approx(z[75])            # 25 % of held-out frames go on to SIFT
    assert cal.threshold['sift'] == cal.threshold['crfh+sift'] == pytest.approx(z[98])
    assert cal.holdout_exceed['crfh'] == pytest.approx(0.24)
    # a frame CRFH finds mildly novel (between its 75th and 98th held-out percentile) is sent on
    _, exceeded = cal.score(np.array([[80.0, np.nan]]))
    assert exceeded[0]
    again = NoveltyCalibration.from_dict(json.loads(json.dumps(cal.to_dict())), ['crfh', 'sift'])
    assert again == cal
    with pytest.raises(ValueError, match='send rate'):
        calibrate_novelty(['crfh', 'sift'], d, rate=0.02, send_rate=0.01)
    with pytest.raises(ValueError, match='combination'):
        calibrate_novelty(['crfh', 'sift'], d, rate=0.02, combine='median')


def test_first_far_decides_a_frame_with_every_cue_by_one_cue_it_can_trust():
    # held-out d = 0..99 in both cues (z the same); min rule at rate 0.02, no margins: each cue's own threshold
    # is z[98], the first (send) threshold too (send rate = rate), and the combined threshold of min(z) z[98].
    d = np.stack([np.arange(100.0), np.arange(100.0)], axis=1)
    cal = calibrate_novelty(['crfh', 'sift'], d, rate=0.02, combine='min', self_margin=0.0)
    z = (np.arange(100.0) - 49.5) / 49.5
    at = lambda k: 49.5 + 49.5 * k * z[98]          # noqa: E731  (a dissimilarity at k times a cue's own threshold)
    frames = np.array([[at(1.2), at(1.2)],           # both beyond: novel under either rule
                       [at(1.2), at(0.5)],           # CRFH a little beyond, SIFT inside: known under either
                       [at(0.5), at(1.2)],           # SIFT beyond, CRFH inside: known for min, novel for SIFT alone
                       [at(2.0), at(0.2)],           # CRFH twice its threshold, SIFT well inside
                       [at(3.5), at(0.2)],           # CRFH far beyond (over first_far = 3)
                       [at(3.5), np.nan]])           # SIFT not computed: the first cue's own (send) test
    nov_min, ex_min = cal.score(frames)
    assert ex_min.tolist() == [True, False, False, False, False, True]
    far = NoveltyCalibration(**{**cal.__dict__, 'first_far': 3.0})
    nov, ex = far.score(frames)
    assert ex.tolist() == [True, False, True, False, True, True]
    np.testing.assert_array_equal(nov, nov_min)      # the reported novelty (the filter's evidence) is min's
    again = NoveltyCalibration.from_dict(json.loads(json.dumps(far.to_dict())), ['crfh', 'sift'])
    assert again == far and again.to_dict()['first_far'] == 3.0
    assert 'first_far' not in cal.to_dict()          # a calibration without it reads as before
    with pytest.raises(ValueError, match='first_far'):
        NoveltyCalibration.from_dict({**far.to_dict(), 'first_far': 0.5}, ['crfh', 'sift'])
    # open_cascade decides with it: the frames sent on (unsure or CRFH beyond its send threshold) are judged
    scores = [np.tile([[1.0, -1.0]], (len(frames), 1)), np.tile([[1.0, -1.0]], (len(frames), 1))]
    r = open_cascade('oaa', scores, [1.0, 1.0], np.inf, np.nan_to_num(frames, nan=np.inf), far)
    assert r.unknown.tolist() == [True, False, True, False, True, True]


def test_choose_novelty_sets_first_far_only_without_another_building():
    from place_recognition.reliability.novelty import DEFAULT_FIRST_FAR
    from place_recognition.training.calibrate import choose_novelty
    d = np.random.default_rng(3).random((60, 2))
    cal, facts = choose_novelty(['crfh', 'sift'], d, {}, {}, {}, 'moaa', [], 0.02, 'min', None, 0.75)
    assert cal.first_far == DEFAULT_FIRST_FAR and facts['first_far'] == DEFAULT_FIRST_FAR
    cal, facts = choose_novelty(['crfh', 'sift'], d, {}, {}, {}, 'moaa', [], 0.02, 'min', None, 0.75, first_far=None)
    assert cal.first_far is None
    # a send rate above the rate puts CRFH's own threshold at the send level: no far rule on it
    cal, _ = choose_novelty(['crfh', 'sift'], d, {}, {}, {}, 'moaa', [], 0.02, 'min', 0.5, 0.75)
    assert cal.first_far is None
    cal, _ = choose_novelty(['crfh'], d[:, :1], {}, {}, {}, 'moaa', [], 0.02, 'min', None, 0.75)
    assert cal.first_far is None


def test_a_document_without_combine_is_the_min_rule():
    cal = calibrate_novelty(['crfh', 'sift'], np.random.default_rng(1).random((40, 2)), 0.02, combine='min')
    old = cal.to_dict()
    del old['combine'], old['send_rate']
    again = NoveltyCalibration.from_dict(old, ['crfh', 'sift'])
    assert again.combine == 'min' and again.send_rate == cal.rate


def test_calibrate_novelty_rejects_bad_rates_and_data():
    d = np.random.default_rng(0).random((20, 1))
    for rate in (0.0, 0.5, -0.1):
        with pytest.raises(ValueError, match='rate'):
            calibrate_novelty(['crfh'], d, rate)
    with pytest.raises(ValueError, match='fewer than two'):
        calibrate_novelty(['crfh'], np.array([[np.inf], [0.5]]), 0.01)


def test_novelty_calibration_round_trip_and_checks():
    cal = calibrate_novelty(['crfh', 'sift'], np.random.default_rng(1).random((40, 2)), 0.02)
    again = NoveltyCalibration.from_dict(json.loads(json.dumps(cal.to_dict())), ['crfh', 'sift'])
    assert again == cal
    with pytest.raises(ValueError, match='cues'):
        NoveltyCalibration.from_dict(cal.to_dict(), ['crfh'])
    broken = cal.to_dict()
    del broken['threshold']['crfh+sift']
    with pytest.raises(ValueError, match="'crfh\\+sift'"):
        NoveltyCalibration.from_dict(broken, ['crfh', 'sift'])
    with pytest.raises(ValueError, match='scale'):
        NoveltyCalibration.from_dict({**cal.to_dict(), 'scale': [1.0, 0.0]}, ['crfh', 'sift'])


# --------------------------------------------------------------------------- reliable by hand
def test_choose_reliable_threshold_by_hand():
    conf = np.array([0.9, 0.8, 0.7, 0.6, 0.5, 0.4])
    right = np.array([True, True, True, False, True, True])
    # sets by decreasing threshold: precision 1, 1, 1, 3/4, 4/5, 5/6
    t, facts = choose_reliable_threshold(conf, right, 0.99)
    assert t == 0.7 and facts == {'n': 6, 'precision': 1.0, 'coverage': 0.5}
    t, facts = choose_reliable_threshold(conf, right, 0.8)
    assert t == 0.4 and facts['precision'] == pytest.approx(5 / 6) and facts['coverage'] == 1.0
    # the most confident decision wrong, target unreachable: never reliable
    assert choose_reliable_threshold(conf, ~right, 0.99)[0] == np.inf
    assert choose_reliable_threshold(np.zeros(0), np.zeros(0, bool), 0.99)[0] == np.inf


def test_reliable_threshold_with_a_clopper_pearson_bound():
    # 100 decisions by decreasing confidence, the 11th wrong: the point precision of the top 10 is 1
    conf = np.linspace(1.0, 0.01, 100)
    right = np.ones(100, bool)
    right[10] = False
    t, facts = choose_reliable_threshold(conf, right, 0.9)
    assert facts['coverage'] == 1.0                       # 99 / 100 >= 0.9 point precision
    # lower limit at 80 %: all 100 (99 right) give 0.9 only if beta.ppf(0.2, 99, 2) >= 0.9
    from scipy.stats import beta
    _, facts = choose_reliable_threshold(conf, right, 0.97, bound_confidence=0.8)
    k = round(facts['coverage'] * 100)
    assert beta.ppf(0.2, k - 1 if k > 10 else k, 2 if k > 10 else 1) >= 0.97
    # 10 right out of 10 cannot promise 99 % at 80 % confidence (0.2 ** (1 / 10) = 0.85)
    assert choose_reliable_threshold(conf[:10], right[:10], 0.99, bound_confidence=0.8)[0] == np.inf
    assert choose_reliable_threshold(conf[:10], right[:10], 0.99)[0] == conf[9]
    np.testing.assert_allclose(precision_lower_bound(np.array([10]), np.array([10]), 0.8), 0.2 ** 0.1)


def test_the_default_calibration_takes_no_threshold_a_few_lucky_held_out_frames_set():
    # one stage of 300 held-out decisions: the 4 most confident right, the 5th wrong, then 99 % right. The point
    # precision would flag the top 4 (100 %); the default lower limit at 50 % needs 69 error-free decisions.
    from place_recognition.reliability.novelty import DEFAULT_BOUND_CONFIDENCE, OpenDecisions, calibrate_reliable
    n, m = 300, 3
    conf = np.linspace(3.0, 0.1, n)
    y = np.zeros(n, np.int64)
    best = np.zeros(n, np.int64)
    best[4] = 1
    best[np.arange(40, n, 100)] = 2
    d = OpenDecisions(best, conf, np.zeros((n, m)), np.ones(n, np.int64), np.zeros(n), np.zeros(n, bool),
                      np.zeros(n, bool), np.zeros(n, bool), np.zeros(n, bool), ['crfh'] * n,
                      np.tile(np.arange(m), (n, 1)))
    decisions = {me: d for me in METHODS}
    assert DEFAULT_BOUND_CONFIDENCE == 0.5
    assert calibrate_reliable(decisions, y, 1, 0.99, bound_confidence=0.0).thresholds['oaa'][0] == conf[3]
    assert calibrate_reliable(decisions, y, 1, 0.99).thresholds['oaa'][0] == np.inf
    # 80 error-free decisions at the top do carry a 99 % lower limit at 50 % (0.5 ** (1 / 80) = 0.9914)
    best2 = np.where(np.arange(n) < 80, 0, best)
    best2[80] = 1
    d2 = OpenDecisions(**{**vars(d), 'best': best2})
    t = calibrate_reliable({me: d2 for me in METHODS}, y, 1, 0.99).thresholds['oaa'][0]
    assert conf[79] >= t > conf[80]


def test_choose_reliable_threshold_ties_are_one_set():
    # two frames tie at 0.8, one right and one wrong: a threshold cannot split them
    conf = np.array([0.9, 0.8, 0.8, 0.1])
    right = np.array([True, True, False, True])
    assert choose_reliable_threshold(conf, right, 0.99)[0] == 0.9


def test_reliable_calibration_per_stage_and_round_trip():
    rel = ReliableCalibration(0.99, {m: [0.5, np.inf] if m == 'oaa' else [0.1, 0.2] for m in METHODS}, {})
    np.testing.assert_array_equal(rel.reliable('oaa', np.array([0.6, 0.4, 9.0]), np.array([1, 1, 2])),
                                  [True, False, False])
    doc = json.loads(json.dumps(rel.to_dict(), allow_nan=False))     # inf is written as null
    assert doc['thresholds']['oaa'] == [0.5, None]
    assert ReliableCalibration.from_dict(doc, 2).thresholds == rel.thresholds
    with pytest.raises(ValueError, match='3 thresholds'):
        ReliableCalibration.from_dict(doc, 3)


# --------------------------------------------------------------------------- on a trained model
@pytest.fixture(scope='module')
def two_place_model(synth_dataset):
    """Trained on the synthetic places beta and gamma only: alpha is a place it must not know."""
    known = [i for i, label in enumerate(synth_dataset.labels) if label != 'alpha']
    return train_model(synth_dataset.subset(known), TrainingOptions(cues=('crfh', 'sift'), every=1, folds=3))


def test_a_place_left_out_of_training_is_unknown(two_place_model, synth_image):
    rng = np.random.default_rng(42)
    runner = Cascade(two_place_model)
    known = [runner.run(synth_image(p, rng)) for p in (1, 2) for _ in range(6)]
    unknown = [runner.run(synth_image(0, rng)) for _ in range(12)]
    assert sum(r.unknown for r in unknown) >= 11
    assert sum(r.unknown for r in known) <= 1
    for r in unknown:
        if r.unknown:
            assert r.label == UNKNOWN and not r.confident and r.reliable is False and r.novelty > 1
            assert r.best_guess in ('beta', 'gamma') and r.cues == ['crfh', 'sift']   # both cues confirmed it
    assert min(r.novelty for r in unknown) > np.median([r.novelty for r in known])
    assert all(r.label in ('beta', 'gamma') for r in known if not r.unknown)


def test_calibration_comes_from_the_contiguous_hold_out_folds_of_training(synth_model, synth_dataset):
    """Re-derive the novelty thresholds from the training frames' contiguous out-of-fold values alone."""
    model = synth_model
    y = np.array([model.places.index(label) for label in synth_dataset.labels])
    holdout = folds_for(y, 3, 0, contiguous=True)
    sims = []
    for c in model.cues:
        bank = c.cue.bank([c.cue.extract(im) for im in synth_dataset.iter_images()])
        kernel = c.cue.pairwise(bank).kernel(c.svm.gamma)
        sims.append(out_of_fold(kernel, y, len(model.places), c.svm.C, c.svm.gamma, holdout).similarity)
    expected = calibrate_novelty(model.cue_names, dissimilarity(np.stack(sims, axis=1)), DEFAULT_UNKNOWN_RATE)
    got = model.calibration.novelty
    assert got.threshold == pytest.approx(expected.threshold) and got.median == pytest.approx(expected.median)
    assert got.rate == DEFAULT_UNKNOWN_RATE and got.n_holdout == len(y)
    assert model.training['calibration']['on'].startswith('contiguous hold-out')


@pytest.mark.parametrize('method', METHODS)
def test_open_cascade_equals_the_step_wise_cascade(two_place_model, synth_image, method):
    model = two_place_model
    rng = np.random.default_rng(7)
    images = [synth_image(p, rng) for p in (0, 1, 2) for _ in range(4)] + [np.zeros((96, 96, 3), np.uint8)]
    feats = {c.name: [c.cue.extract(im) for im in images] for c in model.cues}
    per_cue, sims = [], []
    from place_recognition.svm.multiclass import scores
    for c in model.cues:
        a, b, s = c.decision_and_similarity(feats[c.name])
        per_cue.append(scores(method, a, b, c.dhat_for(method)))
        sims.append(s)
    conf = decide(method, model.weights[method][0] * per_cue[0]).confidence
    c_sorted = np.unique(conf)
    tau = float((c_sorted[len(c_sorted) // 2 - 1] + c_sorted[len(c_sorted) // 2]) / 2)   # no frame sits on it
    from place_recognition.data.quality import assess
    bad = np.array([assess(im).uninformative for im in images])
    cal = model.calibration
    r = open_cascade(method, per_cue, model.weights[method], tau, dissimilarity(np.stack(sims, axis=1)),
                     cal.novelty, bad, cal.reliable)
    runner = Cascade(model, method, tau)
    m = len(model.places)
    for i, image in enumerate(images):
        state = runner.begin()
        while runner.wants_more(state, tau):
            out = runner.evaluate(runner.next_cue(state), image)
            state = runner.advance(state, CueOutput.from_dict(json.loads(json.dumps(out.to_dict())), m))
        c = runner.result(state, tau)
        assert len(c.cues) == r.used[i]
        assert c.unknown == r.unknown[i] and c.uninformative == r.uninformative[i]
        assert c.reliable == r.reliable[i]
        assert c.best_guess == model.places[r.best[i]]
        assert c.novelty == pytest.approx(r.novelty[i], rel=1e-9, abs=1e-12)
        assert c.novelty_cues == r.novelty_cues[i]
        run = runner.run(image).to_dict()
        assert {k: v for k, v in run.items() if k != 'timing_ms'} == \
            {k: v for k, v in c.to_dict().items() if k != 'timing_ms'}
    assert r.unknown.any() and (~r.unknown).any()


def test_cascade_without_open_set_is_the_papers(two_place_model, synth_image):
    image = synth_image(0, np.random.default_rng(3))
    assert Cascade(two_place_model, tau=-np.inf).run(image).unknown
    r = Cascade(two_place_model, open_set=False, tau=-np.inf).run(image)
    assert r.cues == ['crfh'] and not r.unknown and r.novelty is None and r.label in ('beta', 'gamma')


def test_a_send_threshold_at_the_median_is_no_unit_the_reported_novelty_keeps_the_rate_scale():
    # held-out d = 0..100 in both cues; send rate 0.5 puts CRFH's own threshold at its median: the novelty of a
    # frame decided by CRFH alone would be (s - median) / 1e-9 (about 1e9) without a unit of its own
    d = np.stack([np.arange(101.0), np.arange(101.0)], axis=1)
    cal = calibrate_novelty(['crfh', 'sift'], d, rate=0.02, combine='last', send_rate=0.5)
    assert cal.threshold['crfh'] == cal.center['crfh'] and cal.unit['crfh'] > cal.center['crfh']
    frames = np.array([[98.0, np.nan],                    # CRFH alone at its (1 - rate) quantile
                       [20.0, np.nan],                    # below the median: typical, not sent on
                       [60.0, np.nan]])                   # above the median: sent on (exceeds the send threshold)
    nov, ex = cal.score(frames)
    assert nov[0] == pytest.approx(1.0) and -1.0 < nov[1] < 0.0 < nov[2] < 1.0
    assert ex[0] and ex[2] and not ex[1]                  # the decision is the send threshold's, as before
    again = NoveltyCalibration.from_dict(json.loads(json.dumps(cal.to_dict())), ['crfh', 'sift'])
    assert again == cal
    old = {k: v for k, v in cal.to_dict().items() if k != 'unit'}      # a file written before: its decisions hold
    np.testing.assert_array_equal(NoveltyCalibration.from_dict(old, ['crfh', 'sift']).score(frames)[1], ex)
    assert abs(NoveltyCalibration.from_dict(old, ['crfh', 'sift']).score(frames)[0][1]) > 1e6   # the old scale
    assert 'unit' not in calibrate_novelty(['crfh', 'sift'], d, rate=0.02).to_dict()
    with pytest.raises(ValueError, match='unit'):
        NoveltyCalibration.from_dict({**cal.to_dict(), 'unit': {'crfh': -5.0}}, ['crfh', 'sift'])
