"""Training: the place-averaged rate, folds, G-DAS weights, default tau and train_model end to end."""
from __future__ import annotations

import math

import numpy as np
import pytest

from place_recognition.cues.cue import make_cue
from place_recognition.data.dataset import every_nth
from place_recognition.model.place_model import PlaceModel
from place_recognition.runtime.gdas import accumulate, cascade
from place_recognition.svm.multiclass import METHODS, CueSVM, decide, oao_matrix, scores
from place_recognition.svm.rates import avg_class_rate, place_rate_se
from place_recognition.training.choices import TAU_TOLERANCE, WEIGHT_GRID, choose_tau, choose_weights
from place_recognition.training.folds import C_GRID, folds_for, out_of_fold, select_kernel_parameters
from place_recognition.training.train import TrainingOptions, train_model


# --------------------------------------------------------------------------- avg_class_rate
def test_avg_class_rate_by_hand():
    y = np.array([0, 0, 0, 1, 1, 2])
    p = np.array([0, 0, 1, 1, 0, 2])
    # per place: 2/3, 1/2, 1 -> mean 13/18 (the plain accuracy would be 4/6)
    assert avg_class_rate(y, p, 3) == pytest.approx(13 / 18)
    # places absent from y_true do not count
    assert avg_class_rate(y, p, 5) == pytest.approx(13 / 18)
    assert avg_class_rate(np.array([1, 1]), np.array([1, 0]), 3) == pytest.approx(0.5)
    assert avg_class_rate(y, y, 3) == 1.0
    assert math.isnan(avg_class_rate(np.zeros(0, int), np.zeros(0, int), 3))


# --------------------------------------------------------------------------- folds
def test_folds_shuffled_stratified():
    y = np.repeat([0, 1, 2], [9, 7, 12])
    folds = folds_for(y, 3, seed=0)
    assert len(folds) == 3
    seen = np.concatenate([test for _, test in folds])
    assert sorted(seen.tolist()) == list(range(len(y)))            # every frame held out exactly once
    for train, test in folds:
        assert set(train.tolist()).isdisjoint(test.tolist())
        assert len(train) + len(test) == len(y)
        for j, n in enumerate([9, 7, 12]):
            assert abs(np.sum(y[test] == j) - n / 3) < 1           # stratified: each place split evenly
    # shuffled, reproducible, seed-dependent
    assert not all(np.array_equal(np.sort(t), t) and np.all(np.diff(t) == 1) for _, t in folds)
    again = folds_for(y, 3, seed=0)
    assert all(np.array_equal(a[1], b[1]) for a, b in zip(folds, again))
    other = folds_for(y, 3, seed=1)
    assert not all(np.array_equal(a[1], b[1]) for a, b in zip(folds, other))


def test_folds_contiguous_by_hand():
    # place 0 at 0..5, place 1 at 6..9, 2 folds: place 0 -> (0,1,2 | 3,4,5), place 1 -> (6,7 | 8,9)
    y = np.array([0] * 6 + [1] * 4)
    folds = folds_for(y, 2, seed=0, contiguous=True)
    assert [t.tolist() for _, t in folds] == [[0, 1, 2, 6, 7], [3, 4, 5, 8, 9]]
    assert [tr.tolist() for tr, _ in folds] == [[3, 4, 5, 8, 9], [0, 1, 2, 6, 7]]
    # interleaved labels: the stretches follow each place's own frame order
    y = np.array([0, 1, 0, 1, 0, 1])
    folds = folds_for(y, 3, seed=0, contiguous=True)
    assert [t.tolist() for _, t in folds] == [[0, 1], [2, 3], [4, 5]]


def test_folds_count_limited_by_smallest_place():
    y = np.repeat([0, 1], [10, 3])
    assert len(folds_for(y, 5, 0)) == 3
    assert len(folds_for(y, 5, 0, contiguous=True)) == 3
    assert len(folds_for(y, 1, 0)) == 2
    with pytest.raises(ValueError, match='at least two'):
        folds_for(np.array([0, 0, 0, 1]), 3, 0)
    with pytest.raises(ValueError):
        folds_for(np.array([0, 0, 2, 2]), 2, 0)          # place 1 has no frames at all


# --------------------------------------------------------------------------- out-of-fold values, kernel parameters
def toy_kernel(gamma, seed=0):
    rng = np.random.default_rng(seed)
    y = np.repeat([0, 1, 2], 8)
    x = np.array([[0, 0], [3, 0], [0, 3]], float)[y] + rng.normal(0, 1.0, (24, 2))
    d2 = ((x[:, None] - x[None]) ** 2).sum(axis=2)
    return np.exp(-gamma * d2), y


def test_out_of_fold_scores_each_frame_with_the_fold_model():
    k, y = toy_kernel(0.5)
    splits = folds_for(y, 4, seed=3)
    oof = out_of_fold(k, y, 3, 1.0, 0.5, splits)
    assert oof.f_oaa.shape == (24, 3) and oof.f_oao.shape == (24, 3) and oof.dhat_fold.shape == (24, 3)
    for train, test in splits:
        svm = CueSVM(C=1.0, gamma=0.5).fit(k[np.ix_(train, train)], y[train], 3)
        # decision values from the kernel of the held-out frames against *all* training frames of the fold
        f_oaa, f_oao = svm.decision_function(k[np.ix_(test, train)][:, svm.support_])
        np.testing.assert_allclose(oof.f_oaa[test], f_oaa, atol=1e-10)
        np.testing.assert_allclose(oof.f_oao[test], f_oao, atol=1e-10)
        np.testing.assert_allclose(oof.dhat_fold[test], np.tile(svm.dhat_, (len(test), 1)), atol=1e-12)
    # moaa uses the fold's Dhat, moaa-oof the Dhat passed in
    other = np.array([5.0, 6.0, 7.0])
    np.testing.assert_allclose(oof.scores('moaa', other), np.abs(oof.dhat_fold - oof.f_oaa))
    np.testing.assert_allclose(oof.scores('moaa-oof', other), np.abs(other - oof.f_oaa))
    np.testing.assert_allclose(oof.scores('oaa', other), oof.f_oaa)
    assert oof.scores('oao', other).shape == (24, 3, 3)


class _FakeStats:
    """gamma 'noise' gives an uninformative kernel, gamma 'good' a clean RBF kernel."""

    def gamma_grid(self):
        return [0.001, 0.5]

    def kernel(self, gamma):
        if gamma == 0.001:
            rng = np.random.default_rng(9)
            a = rng.normal(size=(24, 24))
            return a @ a.T / 24 + np.eye(24)
        return toy_kernel(0.5)[0]


def test_select_kernel_parameters_picks_best_rate_smallest_C():
    _, y = toy_kernel(0.5)
    splits = folds_for(y, 3, seed=0)
    grid = (0.1, 1.0, 10.0)
    C, gamma, table = select_kernel_parameters(_FakeStats(), y, 3, splits, grid)
    assert [(row['C'], row['gamma']) for row in table] == [(c, g) for g in (0.001, 0.5) for c in grid]
    for row in table:    # every row is the out-of-fold OaA rate of its grid point
        oof = out_of_fold(_FakeStats().kernel(row['gamma']), y, 3, row['C'], row['gamma'], splits)
        assert row['oof_avg_class_rate'] == pytest.approx(avg_class_rate(y, np.argmax(oof.f_oaa, axis=1), 3))
    best = max(row['oof_avg_class_rate'] for row in table)
    assert gamma == 0.5
    assert C == min(row['C'] for row in table if row['oof_avg_class_rate'] == best)


# --------------------------------------------------------------------------- choose_weights
def margin_table(margins, labels):
    """OaA scores of 2 places with V[true] - V[other] = margin."""
    v = np.zeros((len(margins), 2))
    for i, (m, c) in enumerate(zip(margins, labels)):
        v[i, c], v[i, 1 - c] = m / 2, -m / 2
    return v


def test_choose_weights_by_hand():
    # Accumulated margin of frame i: d1 + a * d2 (> 0 is correct).
    #   A (place 0): d1 = -2.5, d2 = +1  -> correct iff a > 2.5
    #   B (place 1): d1 = +5,   d2 = -1  -> correct iff a < 5
    #   C (place 0), D (place 1): d1 = d2 = 1 -> always correct
    # All four right only for a in (2.5, 5): grid values 2^1.5 = 2.83 and 4; nearest 1 (in log) is 2^1.5.
    y = np.array([0, 1, 0, 1])
    v1 = margin_table([-2.5, 5, 1, 1], y)
    v2 = margin_table([1, -1, 1, 1], y)
    assert choose_weights('oaa', [v1, v2], y, 2) == pytest.approx([1.0, 2.0 ** 1.5])
    # Window (0.3, 2) contains 1: ties are broken toward 1.
    v1 = margin_table([-0.3, 2, 1, 1], y)
    assert choose_weights('oaa', [v1, v2], y, 2) == [1.0, 1.0]
    # The second cue only hurts frame B (d1 = 1, d2 = -8: right iff a < 1/8; a = 1/8 is a tie, which
    # argmax resolves to place 0, wrong): best rate for a in {2^-4, 2^-3.5}; nearest 1 is 2^-3.5.
    v1 = margin_table([1, 1, 1, 1], y)
    v2 = margin_table([1, -8, 1, 1], y)
    assert choose_weights('oaa', [v1, v2], y, 2) == pytest.approx([1.0, 2.0 ** -3.5])
    # If every weight gives the same rate, a = 1.
    v2 = margin_table([1, -64, 1, 1], y)
    assert choose_weights('oaa', [v1, v2], y, 2) == [1.0, 1.0]


def test_choose_weights_single_cue_and_grid_membership():
    rng = np.random.default_rng(0)
    y = np.repeat([0, 1, 2], 8)
    per_cue = [rng.normal(size=(24, 3)) + np.eye(3)[y] * s for s in (0.5, 1.0, 2.0)]
    assert choose_weights('oaa', per_cue[:1], y, 3) == [1.0]
    w = choose_weights('oaa', per_cue, y, 3)
    assert len(w) == 3 and w[0] == 1.0 and all(a in WEIGHT_GRID for a in w[1:])
    # one-standard-error rule for the last cue: within one SE of the best grid value, and no weight
    # nearer 1 (in log) is
    def pred(ws):
        return np.argmax(sum(a * v for a, v in zip(ws, per_cue)), axis=1)
    rates = {a: avg_class_rate(y, pred(w[:2] + [a]), 3) for a in WEIGHT_GRID}
    top = max(rates, key=lambda a: (rates[a], -abs(np.log(a))))
    se = place_rate_se(y, pred(w[:2] + [top]), 3)
    assert rates[w[2]] >= rates[top] - se - 1e-12
    assert all(rates[a] < rates[top] - se for a in WEIGHT_GRID if abs(np.log(a)) < abs(np.log(w[2])) - 1e-12)


def test_choose_weights_one_standard_error_rule_prefers_equal_weights():
    # 2 places x 10 frames. Cue 2 alone is right on every frame, cue 1 on 9 of 10 per place (margin 1 when
    # right, -1 when wrong). With a = 1 the two wrong frames tie and argmax gives place 0, so frame 10 stays
    # wrong; from a = 2^0.5 on every frame is right. The best rate 1.0 has standard error 0: only weights
    # reaching it qualify, and 2^0.5 is the nearest 1 of them.
    y = np.repeat([0, 1], 10)
    d1 = np.where(np.arange(20) % 10 == 0, -1.0, 1.0)
    v1, v2 = margin_table(d1, y), margin_table(np.ones(20), y)
    assert choose_weights('oaa', [v1, v2], y, 2) == pytest.approx([1.0, 2.0 ** 0.5])
    # Now cue 2 is right on 17 of 20 frames, and big weights trade one more right frame for nothing:
    # rates within one SE of the best (about 5 points here) are all eligible, and the nearest 1 wins.
    d2 = np.where(np.isin(np.arange(20), [3, 12, 15]), -1.0, 1.0)
    v2 = margin_table(d2, y)
    rates = [avg_class_rate(y, decide('oaa', accumulate([v1, v2], [1.0, a])).best, 2) for a in WEIGHT_GRID]
    best = WEIGHT_GRID[int(np.argmax(rates))]
    chosen = choose_weights('oaa', [v1, v2], y, 2)[1]
    assert abs(np.log(chosen)) <= abs(np.log(best))
    se = place_rate_se(y, decide('oaa', accumulate([v1, v2], [1.0, best])).best, 2)
    assert 0 < se < 0.1 and rates[WEIGHT_GRID.index(chosen)] >= max(rates) - se


def test_choose_weights_oao_uses_pairwise_accumulation():
    # 2 places: one OaO machine; V01 > 0 means place 0. Same margins as the first hand case.
    y = np.array([0, 1, 0, 1])
    sign = np.where(y == 0, 1.0, -1.0)
    p1 = oao_matrix((sign * np.array([-2.5, 5, 1, 1]))[:, None], 2)
    p2 = oao_matrix((sign * np.array([1, -1, 1, 1]))[:, None], 2)
    assert choose_weights('oao', [p1, p2], y, 2) == pytest.approx([1.0, 2.0 ** 1.5])


# --------------------------------------------------------------------------- choose_tau
def oaa_conf_table(confidences, picks):
    """2-place OaA scores: V[pick] = c, V[other] = 0, so j* = pick and C = c (binary-exact c)."""
    v = np.zeros((len(confidences), 2))
    v[np.arange(len(confidences)), picks] = confidences
    return v


def test_choose_tau_by_hand():
    # 6 frames, places y = (0, 1, 0, 1, 0, 1). Cue 1 confidences 0.125 .. 0.75; cue 1 is wrong on frames
    # 0 and 2 (confidences 0.125 and 0.375), cue 2 puts every frame right with a big margin.
    # Cascade at tau: frames with C < tau use both cues. Rate 1 (= G-DAS) needs frames 0 and 2 both on,
    # i.e. tau > 0.375; the smallest candidate is just above 0.375, which sends frames 0, 1, 2 on (3/6).
    y = np.array([0, 1, 0, 1, 0, 1])
    conf = np.array([0.125, 0.25, 0.375, 0.5, 0.625, 0.75])
    picks = np.array([1, 1, 1, 1, 0, 1])
    v1 = oaa_conf_table(conf, picks)
    v2 = oaa_conf_table(np.full(6, 8.0), y)
    tau, facts = choose_tau('oaa', [v1, v2], [1.0, 1.0], y, 2)
    assert 0.375 < tau <= 0.5 - 1e-9
    assert tau == pytest.approx(0.375)
    assert facts['holdout_gdas_avg_class_rate'] == 1.0
    assert facts['holdout_cascade_avg_class_rate'] == 1.0
    assert facts['holdout_second_cue_fraction'] == pytest.approx(0.5)
    d, used = cascade('oaa', [v1, v2], [1.0, 1.0], tau)
    np.testing.assert_array_equal(used, [2, 2, 2, 1, 1, 1])
    np.testing.assert_array_equal(d.best, y)
    # at tau = 0.375 itself frame 2 (C = 0.375) stays with cue 1 and is wrong
    d, _ = cascade('oaa', [v1, v2], [1.0, 1.0], 0.375)
    assert avg_class_rate(y, d.best, 2) < 1.0


def test_choose_tau_within_tolerance_not_exact():
    # 400 frames per place; cue 1 wrong on one frame only (with the highest confidence). G-DAS fixes it,
    # but the cascade may leave it: 1 error in 400 costs 0.125 points < TAU_TOLERANCE, so tau sends no frame on.
    n = 800
    y = np.tile([0, 1], n // 2)
    conf = (np.arange(n) + 1) / 1024.0
    picks = y.copy()
    picks[-1] = 1 - y[-1]
    v1 = oaa_conf_table(conf, picks)
    v2 = oaa_conf_table(np.full(n, 8.0), y)
    assert 1 / (n // 2) / 2 < TAU_TOLERANCE
    tau, facts = choose_tau('oaa', [v1, v2], [1.0, 1.0], y, 2)
    _, used = cascade('oaa', [v1, v2], [1.0, 1.0], tau)
    assert np.all(used == 1)
    assert facts['holdout_second_cue_fraction'] == 0.0


def test_choose_tau_all_frames_needed():
    # cue 1 is wrong exactly on its most confident frame: only tau above every confidence reproduces G-DAS.
    y = np.array([0, 1, 0, 1])
    conf = np.array([0.25, 0.5, 0.75, 1.0])
    picks = np.array([0, 1, 0, 0])
    v1, v2 = oaa_conf_table(conf, picks), oaa_conf_table(np.full(4, 8.0), y)
    tau, facts = choose_tau('oaa', [v1, v2], [1.0, 1.0], y, 2)
    assert tau > 1.0 and np.isfinite(tau)
    _, used = cascade('oaa', [v1, v2], [1.0, 1.0], tau)
    assert np.all(used == 2)
    assert facts['holdout_second_cue_fraction'] == 1.0


def test_choose_tau_single_cue_90th_percentile_of_errors():
    # 10 wrong frames with confidences 0.1 .. 1.0: 90th percentile (linear) = 0.9 + 0.1 * 0.1 = 0.91
    y = np.zeros(14, int)
    conf = np.concatenate([np.arange(1, 11) / 10, [2.0, 3.0, 4.0, 5.0]])
    picks = np.array([1] * 10 + [0] * 4)
    tau, facts = choose_tau('oaa', [oaa_conf_table(conf, picks)], [1.0], y, 2)
    assert tau == pytest.approx(0.91)
    assert facts['holdout_errors'] == 10
    tau, facts = choose_tau('oaa', [oaa_conf_table(conf, np.zeros(14, int))], [1.0], y, 2)
    assert tau == 0.0 and facts['holdout_errors'] == 0


def test_choose_tau_oao_negative_confidence_none_needed():
    # 3 places, pairs (0,1) (0,2) (1,2), a = (1, 1).
    # X (place 0): cue 1 f = (1, -0.5, 1): cyclic votes, sums pick 0 (right), C = min(V01, V02) = -0.5.
    #              cue 1 + cue 2 (-3, 0, 0) = (-2, -0.5, 1): j* = 1 (wrong).
    # Y (place 0): cue 1 f = (-1, 0.5, 1.5): j* = 1 (wrong), C = min(V10, V12) = 1.0; + (3, 0, 0) -> j* = 0.
    # Z1 (place 1), Z2 (place 2): right in both, C = 0.5; cue 2 adds 0.
    # Cue 1 alone: X right, Y wrong -> rate (1/2 + 1 + 1) / 3; G-DAS: X wrong, Y right -> the same rate.
    # So any tau <= -0.5 (no frame on) meets the rule; sending X alone on costs 1/6 and is rejected, and
    # only tau > 1.0 (Y on as well) qualifies among the candidates tried.
    f1 = np.array([[1.0, -0.5, 1.0], [-1.0, 0.5, 1.5], [-0.5, 0.25, 0.5], [0.25, -0.5, -0.5]])
    f2 = np.array([[-3.0, 0.0, 0.0], [3.0, 0.0, 0.0], [0.0, 0.0, 0.0], [0.0, 0.0, 0.0]])
    y = np.array([0, 0, 1, 2])
    p1, p2 = oao_matrix(f1, 3), oao_matrix(f2, 3)
    d1 = decide('oao', p1)
    np.testing.assert_array_equal(d1.best, [0, 1, 1, 2])
    np.testing.assert_allclose(d1.confidence, [-0.5, 1.0, 0.5, 0.5])
    tau, facts = choose_tau('oao', [p1, p2], [1.0, 1.0], y, 3)
    assert facts['holdout_second_cue_fraction'] == 0.0


# --------------------------------------------------------------------------- train_model
def test_train_model_end_to_end(synth_model, synth_dataset, synth_test_frames):
    model = synth_model
    assert isinstance(model, PlaceModel)
    assert model.places == ['alpha', 'beta', 'gamma']
    assert model.cue_names == ['crfh', 'sift']
    assert model.default_method == TrainingOptions().default_method == 'moaa'
    assert set(model.weights) == set(METHODS) == set(model.tau)
    for m in METHODS:
        assert len(model.weights[m]) == 2 and model.weights[m][0] == 1.0 and model.weights[m][1] in WEIGHT_GRID
        assert np.isfinite(model.tau[m])
    t = model.training
    assert t['n_train'] == 30 and t['n_frames'] == 30 and t['every'] == 1
    assert t['folds'] == 3 and t['holdout_folds'] == 3
    assert t['frames_per_place'] == {'alpha': 10, 'beta': 10, 'gamma': 10}
    for c in model.cues:
        cv = t['cross_validation'][c.name]
        assert cv['C'] in C_GRID and c.svm.C == cv['C'] and c.svm.gamma == cv['gamma']
        assert len(cv['grid']) == len(C_GRID) * (6 if c.name == 'crfh' else 5)
        assert cv['n_support'] == len(c.svm.support_) == len(c.support_bank)
        assert c.svm.coef_.shape == (len(c.svm.support_), 3 + 3)
        assert c.dhat_oof.shape == (3,) and c.svm.dhat_.shape == (3,)
        assert cv['empty_features'] == 0
        # best grid point is the chosen one
        best = max(g['oof_avg_class_rate'] for g in cv['grid'])
        assert any(g['C'] == cv['C'] and g['gamma'] == cv['gamma'] and g['oof_avg_class_rate'] == best
                   for g in cv['grid'])
    # the support bank holds the support vectors' features: the kernel of the training frames against
    # it reproduces the training decision values' Dhat
    for c in model.cues:
        feats = [c.cue.extract(img) for img in synth_dataset.iter_images()]
        f_oaa, _ = c.decision(feats)
        y = np.repeat([0, 1, 2], 10)
        np.testing.assert_allclose(c.svm.dhat_, [f_oaa[y == j, j].mean() for j in range(3)], rtol=1e-6, atol=1e-9)
    # the synthetic places are easy: held-out frames are recognised
    truth = np.array([p for p, _ in synth_test_frames])
    for c in model.cues:
        feats = [c.cue.extract(img) for _, img in synth_test_frames]
        f_oaa, f_oao = c.decision(feats)
        assert avg_class_rate(truth, decide('oaa', f_oaa).best, 3) >= 0.75
        assert avg_class_rate(truth, decide('moaa', scores('moaa', f_oaa, f_oao, c.svm.dhat_)).best, 3) >= 0.75


def test_train_model_with_features_and_every(synth_dataset):
    sub = every_nth(synth_dataset, 2)
    assert len(sub) == 15
    cues = [make_cue('crfh'), make_cue('sift')]
    feats = {c.name: [c.extract(img) for img in sub.iter_images()] for c in cues}
    opt = TrainingOptions(cues=('crfh', 'sift'), every=2, folds=3, C_grid=(1.0, 10.0))
    a = train_model(sub, opt, features=feats)
    b = train_model(synth_dataset, opt)                 # subsamples to the same frames and extracts them
    assert a.training['n_train'] == b.training['n_train'] == 15
    assert a.training['frames_per_place'] == {'alpha': 5, 'beta': 5, 'gamma': 5}
    assert a.weights == b.weights and a.tau == b.tau
    for ca, cb in zip(a.cues, b.cues):
        np.testing.assert_array_equal(ca.svm.support_, cb.svm.support_)
        np.testing.assert_allclose(ca.svm.coef_, cb.svm.coef_)
        assert ca.svm.C in (1.0, 10.0)


def test_train_model_single_cue(synth_dataset):
    model = train_model(synth_dataset, TrainingOptions(cues=('crfh',), every=3, folds=2, C_grid=(1.0,)))
    assert model.cue_names == ['crfh']
    assert all(w == [1.0] for w in model.weights.values())
    assert all(np.isfinite(t) for t in model.tau.values())
    assert 'gdas' not in model.training['holdout_avg_class_rate']['oaa']


def test_train_model_needs_two_places(synth_dataset):
    one = synth_dataset.subset([i for i, label in enumerate(synth_dataset.labels) if label == 'alpha'])
    with pytest.raises(ValueError, match='two places'):
        train_model(one, TrainingOptions(cues=('crfh',), every=1))


# --------------------------------------------------------------------------- moaa-oof soundness (issue 10, item 1)
def test_moaa_oof_margins_by_hand():
    from place_recognition.training.folds import moaa_oof_margins, moaa_oof_problem
    y = np.array([0, 0, 1, 1])
    # out-of-fold f_0 on place 0 frames: 0.4, 0.6 (Dhat_oof 0.5); on place 1 frames: -1, -0.8 (mean -0.9)
    # out-of-fold f_1 on place 1 frames: -0.6, -0.4 (Dhat_oof -0.5); on place 0 frames: -0.7, -0.5 (mean -0.6)
    f = np.array([[0.4, -0.7], [0.6, -0.5], [-1.0, -0.6], [-0.8, -0.4]])
    dhat_oof = np.array([0.5, -0.5])
    dhat = np.array([1.0, 1.0])            # in-sample: every training frame on the margin
    margins = moaa_oof_margins(dhat, dhat_oof, f, y)
    np.testing.assert_allclose(margins, [(0.5 + 0.9) - 0.5, (-0.5 + 0.6) - 1.5])
    assert moaa_oof_problem(margins[:1], ['hall'], 2) is None
    problem = moaa_oof_problem(margins, ['hall', 'lab'], 2)
    assert "place 'lab'" in problem and 'margin -1.4' in problem


MULTIFLOOR = __import__('pathlib').Path(__file__).resolve().parents[2].parent / 'shared' / 'data' / 'multifloor'


def test_moaa_oof_refused_where_it_falls_below_chance():
    """The issue's case: CRFH on 20 multifloor frames. moaa-oof would be below chance on the other frames
    (its out-of-fold Dhat describes fold machines that do not separate the places), so training records
    it as not usable, and a cascade refuses it; oaa and moaa stay above chance."""
    from place_recognition.data.load import load_dataset
    from place_recognition.model.format import ModelError
    from place_recognition.runtime.cascade import Cascade
    if not (MULTIFLOOR / 'places.lst').is_file():
        pytest.skip(f'{MULTIFLOOR} not found: the multifloor frames live in ../shared')
    data = load_dataset(str(MULTIFLOOR / 'places.lst'))
    model = train_model(data, TrainingOptions(cues=('crfh',), every=50))
    assert model.training['n_train'] == 20
    assert set(model.methods_unusable) == {'moaa-oof'}
    assert 'crfh:' in model.methods_unusable['moaa-oof']
    assert min(model.training['cross_validation']['crfh']['moaa_oof_margins'].values()) <= 0
    with pytest.raises(ModelError, match='moaa-oof is not usable with this model'):
        Cascade(model, method='moaa-oof')
    # the refusal is warranted: on 100 frames the model was not trained on, moaa-oof is below chance
    test = data.subset(range(5, 1000, 10))
    assert not set(test.names) & {data.names[i] for i in range(0, 1000, 50)}
    c = model.cues[0]
    f_oaa, f_oao = c.decision([c.cue.extract(im) for im in test.iter_images()])
    y = np.array([model.places.index(label) for label in test.labels])
    rate = {m: avg_class_rate(y, decide(m, scores(m, f_oaa, f_oao, c.dhat_for(m))).best, 4)
            for m in ('oaa', 'moaa', 'moaa-oof')}
    assert rate['moaa-oof'] < 0.25 < 0.5 < min(rate['oaa'], rate['moaa']), rate
    with pytest.raises(ValueError, match='default method moaa-oof is not usable on this training set'):
        train_model(data, TrainingOptions(cues=('crfh',), every=50, default_method='moaa-oof', C_grid=(0.1,)))


def test_place_with_one_frame_is_named(synth_dataset):
    keep = [i for i, label in enumerate(synth_dataset.labels) if label != 'beta'] + [synth_dataset.labels.index('beta')]
    with pytest.raises(ValueError, match=r"place 'beta' has 1 training frame; every place needs at least two"):
        train_model(synth_dataset.subset(keep), TrainingOptions(cues=('crfh',), every=1))
    with pytest.raises(ValueError, match=r"place 'alpha' has 1 training frame \(every 10-th of its 10 frames\)"):
        train_model(synth_dataset, TrainingOptions(cues=('crfh',), every=10))


def test_model_records_training_frame_digests(synth_model, synth_dataset):
    from place_recognition.data.dataset import image_digest
    assert synth_model.training['frame_digests'] == [image_digest(im) for im in synth_dataset.iter_images()]


# --------------------------------------------------------------------------- speed: same results on more cores
def test_threads_and_grid_reuse_do_not_change_what_is_chosen(synth_dataset):
    """workers=2 (threaded SVM fits and kernel blocks) chooses exactly what workers=1 chooses."""
    opt = dict(cues=('crfh', 'sift'), every=1, folds=3, C_grid=(1.0, 10.0))
    one = train_model(synth_dataset, TrainingOptions(workers=1, **opt))
    two = train_model(synth_dataset, TrainingOptions(workers=2, **opt))
    assert one.weights == two.weights and one.tau == two.tau
    for a, b in zip(one.cues, two.cues):
        assert (a.svm.C, a.svm.gamma) == (b.svm.C, b.svm.gamma)
        np.testing.assert_array_equal(a.svm.support_, b.svm.support_)
        np.testing.assert_allclose(a.svm.coef_, b.svm.coef_, rtol=1e-9, atol=1e-12)
        np.testing.assert_array_equal(a.dhat_oof, b.dhat_oof)
    assert one.training['cross_validation'] == two.training['cross_validation']


def test_cross_validate_keeps_the_best_points_kernel_and_out_of_fold_values():
    """The grid's out-of-fold pass at the chosen point is what a separate out_of_fold call gives (Dhat_oof reuse)."""
    from place_recognition.training.folds import cross_validate
    _, y = toy_kernel(0.5)
    splits = folds_for(y, 3, seed=0)
    cv = cross_validate(_FakeStats(), y, 3, splits, (0.1, 1.0, 10.0), workers=2)
    assert (cv.C, cv.gamma, cv.table) == select_kernel_parameters(_FakeStats(), y, 3, splits, (0.1, 1.0, 10.0))
    np.testing.assert_array_equal(cv.kernel, _FakeStats().kernel(cv.gamma))
    again = out_of_fold(cv.kernel, y, 3, cv.C, cv.gamma, splits)
    np.testing.assert_array_equal(cv.oof.f_oaa, again.f_oaa)
    np.testing.assert_array_equal(cv.oof.f_oao, again.f_oao)


def test_process_pool_extraction_equals_serial(synth_dataset, monkeypatch):
    from place_recognition.cues.cue import make_cue
    from place_recognition.training import extraction as training
    cues = [make_cue('crfh'), make_cue('sift')]
    serial = training.extract_features(synth_dataset, cues, workers=1)
    monkeypatch.setattr(training, '_MIN_FRAMES_PER_WORKER', 4)
    contexts = []
    real = training.multiprocessing.get_context
    monkeypatch.setattr(training.multiprocessing, 'get_context', lambda m: contexts.append(m) or real(m))
    pooled = training.extract_features(synth_dataset, cues, workers=2)
    assert contexts == ['spawn']                       # the pool really ran
    assert len(pooled['crfh']) == len(serial['crfh']) == len(synth_dataset)
    for a, b in zip(serial['crfh'], pooled['crfh']):
        assert a == b
    for a, b in zip(serial['sift'], pooled['sift']):
        np.testing.assert_array_equal(a, b)


def test_choose_tau_sends_most_first_cue_errors_on_even_when_gdas_gains_little():
    # 20 frames, 2 places. Cue 1 is wrong on the 10 frames with confidences 0.1 .. 1.0 (and right on 10
    # frames at 2.0 .. 2.9); cue 2 is as unsure as cue 1 is wrong, so G-DAS fixes only the first error:
    # the G-DAS rule is met by sending the least confident frame alone, the error rule needs 80 % of
    # the errors below tau: the 80th percentile of 0.1 .. 1.0 (0.82), just above.
    y = np.tile([0, 1], 10)
    conf = np.concatenate([np.arange(1, 11) / 10, 2 + np.arange(10) / 10])
    picks = np.concatenate([1 - y[:10], y[10:]])
    v1 = oaa_conf_table(conf, picks)
    fix = np.zeros(20)
    fix[0] = 1.0                                      # cue 2 rescues frame 0 only
    v2 = oaa_conf_table(fix, y)
    tau, facts = choose_tau('oaa', [v1, v2], [1.0, 1.0], y, 2)
    assert facts['holdout_first_cue_errors'] == 10
    assert facts['tau_gdas_rule'] == pytest.approx(0.1)
    assert facts['tau_error_rule'] == pytest.approx(0.82) and tau == facts['tau_error_rule']
    _, used = cascade('oaa', [v1, v2], [1.0, 1.0], tau)
    assert used[:10].tolist() == [2] * 8 + [1] * 2 and np.all(used[10:] == 1)
    assert facts['holdout_second_cue_fraction'] == pytest.approx(0.4)


# --------------------------------------------------------------------------- errors name the frame
@pytest.fixture
def list_with_a_bad_frame(tmp_path, synth_image):
    """A list of 2 places x 4 synthetic frames whose 6th line is a 4-pixel-high strip of their width (CRFH's
    border leaves no pixel of it): (list path, bad line)."""
    import cv2
    rng = np.random.default_rng(4)
    lines = []
    for p in range(2):
        for k in range(4):
            name = f'p{p}_{k}.png'
            assert cv2.imwrite(str(tmp_path / name), synth_image(p, rng))
            lines.append(f'{name} place{p}')
    width = synth_image(0, rng).shape[1]
    assert cv2.imwrite(str(tmp_path / 'tiny.png'), np.zeros((4, width, 3), np.uint8))
    lines.insert(5, 'tiny.png place1')
    path = tmp_path / 'places.lst'
    path.write_text('\n'.join(lines) + '\n')
    return path, 6


def _assert_names_the_bad_frame(error, path, line):
    message = str(error.value)
    assert message.startswith(f'{path}:{line}: {path.parent / "tiny.png"}: image of size ')
    assert 'x4 leaves no pixel' in message            # width x height, as every other message
    assert '\n' not in message


def test_an_error_extracting_one_frame_names_its_file_and_line(list_with_a_bad_frame):
    from place_recognition.data.dataset import DatasetError
    from place_recognition.data.load import load_dataset
    path, line = list_with_a_bad_frame
    with pytest.raises(DatasetError) as err:
        train_model(load_dataset(str(path)), TrainingOptions(cues=('crfh',), every=1, folds=2))
    _assert_names_the_bad_frame(err, path, line)


def test_an_error_in_a_worker_process_names_its_frame(list_with_a_bad_frame, monkeypatch):
    """The pool returns a frame's error instead of raising it: raised, it would come back for its whole
    chunk of frames and name the chunk's first frame."""
    from place_recognition.data.dataset import DatasetError
    from place_recognition.data.load import load_dataset
    from place_recognition.training import extraction as training
    path, line = list_with_a_bad_frame
    monkeypatch.setattr(training, '_MIN_FRAMES_PER_WORKER', 4)
    with pytest.raises(DatasetError) as err:
        training.extract_features(load_dataset(str(path)), [make_cue('crfh')], workers=2)
    _assert_names_the_bad_frame(err, path, line)


def test_evaluate_and_bench_name_the_frame_too(list_with_a_bad_frame, synth_model):
    from place_recognition.data.dataset import DatasetError
    from place_recognition.data.load import load_dataset
    from place_recognition.evaluation.bench import run_bench
    from place_recognition.evaluation.scoring import score_dataset
    path, line = list_with_a_bad_frame
    data = load_dataset(str(path))
    for run in (lambda: score_dataset(synth_model, data), lambda: run_bench(synth_model, data, peers=False)):
        with pytest.raises(DatasetError) as err:
            run()
        _assert_names_the_bad_frame(err, path, line)


def test_the_same_image_under_two_labels_is_refused_naming_both(tmp_path, synth_image):
    """Two files with the same pixels (a copy), labelled differently: one of them is mislabelled."""
    import cv2

    from place_recognition.data.dataset import DatasetError
    from place_recognition.data.load import load_dataset
    rng = np.random.default_rng(9)
    lines = []
    for p in range(2):
        for k in range(3):
            assert cv2.imwrite(str(tmp_path / f'p{p}_{k}.png'), synth_image(p, rng))
            lines.append(f'p{p}_{k}.png place{p}')
    (tmp_path / 'copy.png').write_bytes((tmp_path / 'p0_1.png').read_bytes())
    lines.append('copy.png place1')
    path = tmp_path / 'places.lst'
    path.write_text('\n'.join(lines) + '\n')
    with pytest.raises(DatasetError) as err:
        train_model(load_dataset(str(path)), TrainingOptions(cues=('crfh',), every=1, folds=2))
    assert str(err.value) == (f'{path}:7: {tmp_path / "copy.png"}: the same image as {path}:2: '
                              f'{tmp_path / "p0_1.png"}, but labelled place1 here and place0 there')


def test_features_of_a_run_are_extracted_from_the_conformed_frames(synth_dataset):
    """extract_features(frame_size=...) gives the features of the frames as `conform` makes them."""
    import cv2

    from place_recognition.cues.cue import make_cue
    from place_recognition.data.dataset import Dataset
    from place_recognition.data.framesize import conform
    from place_recognition.training.extraction import extract_features
    images = [cv2.resize(img, None, fx=2, fy=2, interpolation=cv2.INTER_LINEAR)
              for img in synth_dataset.iter_images()][:4]
    big = Dataset(names=[f'f{i}' for i in range(4)], labels=synth_dataset.labels[:4], root='big', _frames=images)
    h, w = synth_dataset.image(0).shape[:2]
    cue = make_cue('crfh')
    got = extract_features(big, [cue], frame_size=(w, h))['crfh']
    want = [cue.extract(conform(img, (w, h))[0]) for img in images]
    assert got == want and got != extract_features(big, [cue])['crfh']
