"""Multi-class SVMs, scores and confidences of paper section IV, on hand-computed score tables."""
from __future__ import annotations

import numpy as np
import pytest
from sklearn.svm import SVC

from place_recognition.svm.multiclass import (
    METHODS,
    CueSVM,
    Decisions,
    check_method,
    class_means,
    class_pairs,
    decide,
    oao_matrix,
    scores,
)


# --------------------------------------------------------------------------- class pairs, OaO matrix
def test_class_pairs_lexicographic():
    np.testing.assert_array_equal(class_pairs(2), [[0, 1]])
    np.testing.assert_array_equal(class_pairs(3), [[0, 1], [0, 2], [1, 2]])
    np.testing.assert_array_equal(class_pairs(4), [[0, 1], [0, 2], [0, 3], [1, 2], [1, 3], [2, 3]])
    assert class_pairs(1).shape == (0, 2)
    assert class_pairs(5).shape == (10, 2)


def test_oao_matrix_is_antisymmetric_with_positive_favouring_i():
    f = np.array([[0.5, 1.2, -0.3], [1.0, 2.0, 3.0]])
    v = oao_matrix(f, 3)
    assert v.shape == (2, 3, 3)
    np.testing.assert_array_equal(v[0], [[0, 0.5, 1.2], [-0.5, 0, -0.3], [-1.2, 0.3, 0]])
    np.testing.assert_array_equal(v[1], [[0, 1, 2], [-1, 0, 3], [-2, -3, 0]])
    np.testing.assert_array_equal(v, -np.transpose(v, (0, 2, 1)))


def test_check_method():
    for m in METHODS:
        assert check_method(m) == m
    assert set(METHODS) == {'oao', 'oaa', 'moaa', 'moaa-oof'}
    with pytest.raises(ValueError, match='unknown method'):
        check_method('das')
    with pytest.raises(ValueError):
        decide('OAA', np.zeros((1, 3)))
    with pytest.raises(ValueError):
        scores('votes', np.zeros((1, 3)), np.zeros((1, 3)), None)


# --------------------------------------------------------------------------- OaO by hand
# Pairs (0,1), (0,2), (1,2); f_oao = [f01, f02, f12], V_ij = f_ij, V_ji = -f_ij.
# Row A: f = [0.5, 1.2, -0.3]: V01 > 0 vote 0, V02 > 0 vote 0, V12 < 0 vote 2.
#        votes (2, 0, 1) -> j* = 0; gaps = V[0, :] = (0, 0.5, 1.2); C = min(0.5, 1.2) = 0.5; order 0, 1, 2.
# Row B: f = [-0.4, 0.2, -0.9]: votes 1 (V10 = 0.4), 0 (V02 = 0.2), 2 (V21 = 0.9): one vote each (a tie).
#        summed rows: 0: 0.2 - 0.4 = -0.2, 1: 0.4 - 0.9 = -0.5, 2: -0.2 + 0.9 = 0.7 -> j* = 2 (not argmax-first 0).
#        gaps = V[2, :] = (V20, V21, 0) = (-0.2, 0.9, 0); C = -0.2 (negative: j* lost a duel); order 2, 0, 1.
# Row C: f = [-1.0, -0.5, 2.0]: votes 1 (V10 = 1), 2 (V20 = 0.5), 1 (V12 = 2) -> (0, 2, 1), j* = 1.
#        gaps = V[1, :] = (1.0, 0, 2.0); C = 1.0; order 1, 0, 2.
# Row D: f = [0.3, -0.6, 0.1]: votes 0 (V01), 2 (V20 = 0.6), 1 (V12) -> tie; sums 0: 0.3 - 0.6 = -0.3,
#        1: -0.3 + 0.1 = -0.2, 2: 0.6 - 0.1 = 0.5 -> j* = 2; gaps (V20, V21, 0) = (0.6, -0.1, 0); C = -0.1;
#        order 2, 1, 0.
OAO_F = np.array([[0.5, 1.2, -0.3], [-0.4, 0.2, -0.9], [-1.0, -0.5, 2.0], [0.3, -0.6, 0.1]])


def test_oao_decisions_by_hand():
    d = decide('oao', scores('oao', np.zeros((4, 3)), OAO_F, None))
    np.testing.assert_array_equal(d.best, [0, 2, 1, 2])
    np.testing.assert_allclose(d.confidence, [0.5, -0.2, 1.0, -0.1])
    np.testing.assert_allclose(d.gaps, [[0, 0.5, 1.2], [-0.2, 0.9, 0], [1.0, 0, 2.0], [0.6, -0.1, 0]])
    np.testing.assert_array_equal(d.order, [[0, 1, 2], [2, 0, 1], [1, 0, 2], [2, 1, 0]])


def test_oao_vote_tie_broken_by_summed_scores_not_index():
    # 4 places: pairs (0,1) (0,2) (0,3) (1,2) (1,3) (2,3).
    # f = [1, 1, -1, 1, -1, -3]: V01, V02 > 0 vote 0; V03 < 0 votes 3; V12 > 0 votes 1; V13 < 0 and V23 < 0
    # vote 3: votes (2, 1, 0, 3) -> j* = 3 (no tie), gaps V[3, :] = (V30, V31, V32, 0) = (1, 1, 3, 0), C = 1.
    f = np.array([[1.0, 1.0, -1.0, 1.0, -1.0, -3.0]])
    d = decide('oao', oao_matrix(f, 4))
    assert d.best[0] == 3
    np.testing.assert_allclose(d.gaps[0], [1.0, 1.0, 3.0, 0.0])   # V30, V31, V32
    np.testing.assert_allclose(d.confidence, [1.0])
    # A three-way tie: f = [1, 1, -0.5, 0.2, 1, -3]: votes 0: V01, V02 (2); 1: V12, V13 (2); 2: none;
    # 3: V30 = 0.5, V32 = 3 (2). Summed rows: 0: 1 + 1 - 0.5 = 1.5; 1: -1 + 0.2 + 1 = 0.2;
    # 3: 0.5 - 1 + 3 = 2.5 -> j* = 3 (the largest index here, but chosen by the sums).
    # gaps (V30, V31, V32, 0) = (0.5, -1, 3, 0), C = -1, order 3, 1, 0, 2.
    f = np.array([[1.0, 1.0, -0.5, 0.2, 1.0, -3.0]])
    d = decide('oao', oao_matrix(f, 4))
    assert d.best[0] == 3
    np.testing.assert_allclose(d.confidence, [-1.0])
    np.testing.assert_allclose(d.gaps[0], [0.5, -1.0, 3.0, 0.0])
    np.testing.assert_array_equal(d.order[0], [3, 1, 0, 2])


# --------------------------------------------------------------------------- OaA by hand
# Row A: V = (0.3, -0.2, 0.9): j* = 2, C = 0.9 - 0.3 = 0.6, gaps V_j* - V_j = (0.6, 1.1, 0), order 2, 0, 1.
# Row B: V = (-0.5, -0.1, -0.7): j* = 1, C = -0.1 + 0.5 = 0.4, gaps (0.4, 0, 0.6), order 1, 0, 2.
# Row C: V = (2.0, -1.0, 1.5): j* = 0, C = 0.5, gaps (0, 3.0, 0.5), order 0, 2, 1.
OAA_F = np.array([[0.3, -0.2, 0.9], [-0.5, -0.1, -0.7], [2.0, -1.0, 1.5]])


def test_oaa_decisions_by_hand():
    v = scores('oaa', OAA_F, np.zeros((3, 3)), None)
    np.testing.assert_array_equal(v, OAA_F)
    d = decide('oaa', v)
    np.testing.assert_array_equal(d.best, [2, 1, 0])
    np.testing.assert_allclose(d.confidence, [0.6, 0.4, 0.5])
    np.testing.assert_allclose(d.gaps, [[0.6, 1.1, 0], [0.4, 0, 0.6], [0, 3.0, 0.5]])
    np.testing.assert_array_equal(d.order, [[2, 0, 1], [1, 0, 2], [0, 2, 1]])


def test_oaa_tie_has_zero_confidence():
    d = decide('oaa', np.array([[1.0, 1.0, 0.0]]))
    assert d.best[0] in (0, 1)
    assert d.confidence[0] == 0.0
    assert sorted(d.order[0][:2].tolist()) == [0, 1] and d.order[0][2] == 2


# --------------------------------------------------------------------------- modified OaA by hand
# Dhat = (1.0, 0.8, 1.2).
# Row A: f = (0.2, 0.9, -0.5): V = |Dhat - f| = (0.8, 0.1, 1.7): j* = argmin = 1, C = 0.8 - 0.1 = 0.7,
#        gaps V_j - V_j* = (0.7, 0, 1.6), order 1, 0, 2. (Standard OaA would pick 1 too, with C = 0.7.)
# Row B: f = (1.5, -1.0, 1.0): V = (0.5, 1.8, 0.2): j* = 2, C = 0.3, gaps (0.3, 1.6, 0), order 2, 0, 1.
#        Standard OaA would pick 0 (largest f): the absolute value matters, f_0 = 1.5 overshoots Dhat_0.
# Row C: f = (0.0, 0.0, 0.0): V = Dhat = (1.0, 0.8, 1.2): j* = 1, C = 0.2, gaps (0.2, 0, 0.4), order 1, 0, 2.
MOAA_DHAT = np.array([1.0, 0.8, 1.2])
MOAA_F = np.array([[0.2, 0.9, -0.5], [1.5, -1.0, 1.0], [0.0, 0.0, 0.0]])


@pytest.mark.parametrize('method', ['moaa', 'moaa-oof'])
def test_modified_oaa_decisions_by_hand(method):
    v = scores(method, MOAA_F, np.zeros((3, 3)), MOAA_DHAT)
    np.testing.assert_allclose(v, [[0.8, 0.1, 1.7], [0.5, 1.8, 0.2], [1.0, 0.8, 1.2]])
    d = decide(method, v)
    np.testing.assert_array_equal(d.best, [1, 2, 1])
    np.testing.assert_allclose(d.confidence, [0.7, 0.3, 0.2])
    np.testing.assert_allclose(d.gaps, [[0.7, 0, 1.6], [0.3, 1.6, 0], [0.2, 0, 0.4]])
    np.testing.assert_array_equal(d.order, [[1, 0, 2], [2, 0, 1], [1, 0, 2]])
    assert decide('oaa', MOAA_F).best[1] == 0      # the standard rule differs on row B


# --------------------------------------------------------------------------- unsure sets
def test_unsure_sets_strictly_below_tau_and_always_best():
    d = decide('oaa', OAA_F)          # gaps [[0.6, 1.1, 0], [0.4, 0, 0.6], [0, 3.0, 0.5]]
    np.testing.assert_array_equal(d.unsure_sets(0.0), np.eye(3, dtype=bool)[[2, 1, 0]])
    np.testing.assert_array_equal(d.unsure_sets(0.6), [[False, False, True], [True, True, False],
                                                       [True, False, True]])
    np.testing.assert_array_equal(d.unsure_sets(0.61), [[True, False, True], [True, True, True],
                                                        [True, False, True]])
    # binary-exact values: gaps (0.5, 1.0, 0) exactly, so a gap equal to tau is not unsure (gap < tau)
    e = decide('oaa', np.array([[0.25, -0.25, 0.75]]))
    np.testing.assert_array_equal(e.gaps, [[0.5, 1.0, 0.0]])
    np.testing.assert_array_equal(e.unsure_sets(0.5), [[False, False, True]])
    np.testing.assert_array_equal(e.unsure_sets(np.nextafter(0.5, 1)), [[True, False, True]])
    np.testing.assert_array_equal(e.unsure_sets(1.0), [[True, False, True]])
    np.testing.assert_array_equal(d.unsure_sets(10.0), np.ones((3, 3), bool))
    # OaO: negative gaps are below any tau >= 0; j* included even when tau <= its own gap of 0
    o = decide('oao', oao_matrix(OAO_F, 3))   # row B gaps (-0.2, 0.9, 0)
    np.testing.assert_array_equal(o.unsure_sets(0.0)[1], [True, False, True])
    np.testing.assert_array_equal(o.unsure_sets(-1.0)[1], [False, False, True])


def test_decisions_dataclass_shapes():
    d = decide('moaa', np.abs(np.random.default_rng(0).normal(size=(7, 4))))
    assert isinstance(d, Decisions)
    assert d.best.shape == (7,) and d.confidence.shape == (7,)
    assert d.gaps.shape == (7, 4) and d.order.shape == (7, 4)
    np.testing.assert_array_equal(d.order[:, 0], d.best)
    assert np.all(d.gaps[np.arange(7), d.best] == 0)
    # the ranking is by increasing gap after the best
    ranked_gaps = np.take_along_axis(d.gaps, d.order, axis=1)[:, 1:]
    assert np.all(np.diff(ranked_gaps, axis=1) >= 0)
    np.testing.assert_allclose(d.confidence, ranked_gaps[:, 0])


def test_random_tables_agree_with_paper_formulas():
    rng = np.random.default_rng(3)
    m = 5
    f_oaa = rng.normal(size=(50, m))
    f_oao = rng.normal(size=(50, m * (m - 1) // 2))
    dhat = rng.normal(size=m)
    pairs = class_pairs(m)
    for r in range(50):
        # OaA
        d = decide('oaa', f_oaa[r:r + 1])
        j = int(np.argmax(f_oaa[r]))
        assert d.best[0] == j
        assert d.confidence[0] == pytest.approx(f_oaa[r, j] - np.max(np.delete(f_oaa[r], j)))
        # modified OaA
        v = np.abs(dhat - f_oaa[r])
        d = decide('moaa', scores('moaa', f_oaa[r:r + 1], f_oao[r:r + 1], dhat))
        j = int(np.argmin(v))
        assert d.best[0] == j
        assert d.confidence[0] == pytest.approx(np.min(np.delete(v, j)) - v[j])
        # OaO: plain loops over the pairs
        votes, sums = np.zeros(m), np.zeros(m)
        vij = np.zeros((m, m))
        for (a, b), val in zip(pairs, f_oao[r]):
            vij[a, b], vij[b, a] = val, -val
            votes[a if val > 0 else b] += 1
            sums[a] += val
            sums[b] -= val
        cands = [k for k in range(m) if votes[k] == votes.max()]
        j = max(cands, key=lambda k: sums[k])
        d = decide('oao', scores('oao', f_oaa[r:r + 1], f_oao[r:r + 1], None))
        assert d.best[0] == j
        assert d.confidence[0] == pytest.approx(min(vij[j, k] for k in range(m) if k != j))


# --------------------------------------------------------------------------- CueSVM
def rbf(a, b, gamma=0.5):
    d2 = ((a[:, None, :] - b[None, :, :]) ** 2).sum(axis=2)
    return np.exp(-gamma * d2)


@pytest.fixture(scope='module')
def toy_problem():
    """3 overlapping Gaussian clusters in R^4: training and test kernels (RBF computed here)."""
    rng = np.random.default_rng(42)
    centres = np.array([[0, 0, 0, 0], [2, 0, 1, 0], [0, 2, 0, 1]], float)
    y = np.repeat(np.arange(3), 12)
    x = centres[y] + rng.normal(0, 0.9, (len(y), 4))
    yt = np.repeat(np.arange(3), 5)
    xt = centres[yt] + rng.normal(0, 0.9, (len(yt), 4))
    return rbf(x, x), y, rbf(xt, x), yt


@pytest.mark.parametrize('C', [0.5, 10.0])
def test_cue_svm_machines_agree_with_sklearn(toy_problem, C):
    k, y, kt, _ = toy_problem
    svm = CueSVM(C=C, gamma=0.5).fit(k, y)
    m = 3
    assert svm.n_classes_ == m
    np.testing.assert_array_equal(svm.pairs_, [[0, 1], [0, 2], [1, 2]])
    assert svm.coef_.shape == (len(svm.support_), m + 3)
    assert svm.intercept_.shape == (m + 3,)
    assert np.all(np.diff(svm.support_) > 0)
    f_tr = svm.decision_function(k[:, svm.support_])
    f_te = svm.decision_function(kt[:, svm.support_])
    support_union = set()
    ref_train_oaa = np.zeros((len(y), m))
    for j in range(m):
        ref = SVC(kernel='precomputed', C=C).fit(k, np.where(y == j, 1, -1))
        support_union |= set(ref.support_.tolist())
        ref_train_oaa[:, j] = ref.decision_function(k)
        np.testing.assert_allclose(f_tr[0][:, j], ref_train_oaa[:, j], atol=1e-8)
        np.testing.assert_allclose(f_te[0][:, j], ref.decision_function(kt), atol=1e-8)
    for p, (i, j) in enumerate([(0, 1), (0, 2), (1, 2)]):
        idx = np.flatnonzero((y == i) | (y == j))
        ref = SVC(kernel='precomputed', C=C).fit(k[np.ix_(idx, idx)], np.where(y[idx] == i, 1, -1))
        support_union |= set(idx[ref.support_].tolist())
        np.testing.assert_allclose(f_tr[1][:, p], ref.decision_function(k[:, idx]), atol=1e-8)
        np.testing.assert_allclose(f_te[1][:, p], ref.decision_function(kt[:, idx]), atol=1e-8)
    assert set(svm.support_.tolist()) == support_union
    # Dhat_j = mean f_j over the training samples of class j
    np.testing.assert_allclose(svm.dhat_, [ref_train_oaa[y == j, j].mean() for j in range(m)], atol=1e-8)
    np.testing.assert_allclose(class_means(ref_train_oaa, y, m), svm.dhat_, atol=1e-8)


def test_cue_svm_positive_oao_favours_first_class_and_classifies(toy_problem):
    k, y, kt, yt = toy_problem
    svm = CueSVM(C=10.0).fit(k, y)
    f_oaa, f_oao = svm.decision_function(k[:, svm.support_])
    # on training samples of class 0 the (0,1) and (0,2) machines are mostly positive
    assert np.mean(f_oao[y == 0, 0] > 0) > 0.8 and np.mean(f_oao[y == 1, 0] < 0) > 0.8
    for method in METHODS:
        v = scores(method, *svm.decision_function(kt[:, svm.support_]), svm.dhat_)
        assert np.mean(decide(method, v).best == yt) >= 0.6


def test_cue_svm_two_places():
    rng = np.random.default_rng(1)
    x = np.concatenate([rng.normal(0, 1, (8, 2)), rng.normal(3, 1, (8, 2))])
    y = np.repeat([0, 1], 8)
    k = rbf(x, x)
    svm = CueSVM(C=1.0).fit(k, y)
    f_oaa, f_oao = svm.decision_function(k[:, svm.support_])
    assert f_oaa.shape == (16, 2) and f_oao.shape == (16, 1)
    ref = SVC(kernel='precomputed', C=1.0).fit(k, np.where(y == 0, 1, -1))
    np.testing.assert_allclose(f_oao[:, 0], ref.decision_function(k), atol=1e-8)
    np.testing.assert_allclose(f_oaa[:, 0], ref.decision_function(k), atol=1e-8)


def test_cue_svm_fit_errors(toy_problem):
    k, y, _, _ = toy_problem
    with pytest.raises(ValueError, match='two places'):
        CueSVM().fit(k, np.zeros(len(y), int))
    with pytest.raises(ValueError, match='two places'):
        CueSVM().fit(k, y, n_classes=1)
    # place 1 has no samples (labels 0 and 2 only)
    y02 = np.where(y == 1, 2, y)
    with pytest.raises(ValueError, match='place index 1'):
        CueSVM().fit(k, y02)
    with pytest.raises(ValueError, match='place index 3'):
        CueSVM().fit(k, y, n_classes=4)
