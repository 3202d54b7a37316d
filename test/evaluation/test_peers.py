"""Peer baselines on synthetic data: Platt-scaled CRFH SVM and bag of visual words."""
import json

import numpy as np
import pytest
from sklearn.calibration import CalibratedClassifierCV
from sklearn.svm import SVC

from place_recognition.cues.chi2 import Chi2Distances, HistogramBank
from place_recognition.cues.match import DescriptorBank
from place_recognition.evaluation.peers import BagOfWordsPeer, KernelRowSVM, PeerResult, PlattPeer, top_two_margin
from place_recognition.svm.rates import avg_class_rate

N_CLASSES = 3


# --------------------------------------------------------------------------- synthetic data
def _histograms(y: np.ndarray, rng: np.random.Generator, n_bins: int = 300, per_class: int = 40,
                entries: int = 25, purity: float = 0.8) -> HistogramBank:
    """Sparse normalised histograms whose bins come mostly from a class-specific key set."""
    class_keys = np.arange(N_CLASSES * per_class).reshape(N_CLASSES, per_class)
    pairs = []
    for label in y:
        own = rng.choice(class_keys[label], int(entries * purity), replace=False)
        other = rng.choice(n_bins, entries - len(own), replace=False)
        keys = np.unique(np.concatenate([own, other]))
        values = rng.uniform(0.2, 1.0, len(keys))
        pairs.append((keys, values / values.sum()))
    return HistogramBank.from_histograms(pairs)


CENTRES = np.random.default_rng(123).normal(size=(N_CLASSES, 128))


def _descriptor_sets(y: np.ndarray, rng: np.random.Generator, per_frame: int = 20, noise: float = 0.6,
                     background: int = 8) -> list[np.ndarray]:
    """Unit descriptors around a class centre, plus some shared background descriptors."""
    centres = CENTRES / np.linalg.norm(CENTRES, axis=1, keepdims=True)
    sets = []
    for label in y:
        own = centres[label] + noise * rng.normal(size=(per_frame, 128)) / np.sqrt(128)
        bg = rng.normal(size=(background, 128))
        d = np.vstack([own, bg])
        sets.append((d / np.linalg.norm(d, axis=1, keepdims=True)).astype(np.float32))
    return sets


def _labels(per_class: int, rng: np.random.Generator) -> np.ndarray:
    return rng.permutation(np.repeat(np.arange(N_CLASSES), per_class))


def _shuffled(y: np.ndarray, seed: int = 9) -> np.ndarray:
    """Labels independent of the data: within each true place the labels are dealt evenly at random.

    (A plain permutation keeps a chance correlation with the true places, which a classifier of
    separable data then reproduces.)"""
    rng = np.random.default_rng(seed)
    out = np.empty_like(y)
    for j in range(N_CLASSES):
        idx = np.flatnonzero(y == j)
        out[idx] = rng.permutation(np.arange(len(idx)) % N_CLASSES)
    return out


@pytest.fixture(scope='module')
def platt_data():
    rng = np.random.default_rng(0)
    y_train, y_test = _labels(20, rng), _labels(15, rng)
    return _histograms(y_train, rng), y_train, _histograms(y_test, rng), y_test


@pytest.fixture(scope='module')
def platt_peer(platt_data):
    train, y, _, _ = platt_data
    gamma = 1.0 / float(np.mean(Chi2Distances.compute(train).distances))
    return PlattPeer(C=10.0, gamma=gamma, folds=5, seed=0).fit(train, y, N_CLASSES)


@pytest.fixture(scope='module')
def bow_data():
    rng = np.random.default_rng(1)
    y_train, y_test = _labels(20, rng), _labels(15, rng)
    return (DescriptorBank.from_sets(_descriptor_sets(y_train, rng)), y_train,
            DescriptorBank.from_sets(_descriptor_sets(y_test, rng)), y_test)


@pytest.fixture(scope='module')
def bow_peer(bow_data):
    train, y, _, _ = bow_data
    return BagOfWordsPeer(n_words=20, folds=5, seed=0).fit(train, y, N_CLASSES)


# --------------------------------------------------------------------------- Platt
def test_kernel_row_svm_is_the_precomputed_svm_on_the_square_block(platt_data):
    """Rows [index, kernel row] fitted on a row subset = SVC(precomputed) on K[idx][:, idx]."""
    train, y, test, _ = platt_data
    kernel = Chi2Distances.compute(train).kernel(2.0)
    X = np.hstack([np.arange(len(y))[:, None], kernel])
    idx = np.sort(np.random.default_rng(5).choice(len(y), 40, replace=False))
    est = KernelRowSVM(C=3.0).fit(X[idx], y[idx])
    cross = Chi2Distances.compute(test, train).kernel(2.0)
    Xt = np.hstack([np.full((len(test), 1), -1.0), cross])
    f = est.decision_function(Xt)
    assert f.shape == (len(test), N_CLASSES)
    for j in range(N_CLASSES):
        ref = SVC(kernel='precomputed', C=3.0).fit(kernel[np.ix_(idx, idx)], np.where(y[idx] == j, 1, -1))
        np.testing.assert_allclose(f[:, j], ref.decision_function(cross[:, idx]), atol=1e-8)
    # only support-vector columns are read
    Xz = Xt.copy()
    rest = np.setdiff1d(np.arange(len(y)), est.support_columns_)
    Xz[:, 1 + rest] = 123.0
    np.testing.assert_allclose(est.decision_function(Xz), f)


def test_kernel_row_svm_binary_gives_one_column(platt_data):
    train, y, _, _ = platt_data
    keep = y < 2
    kernel = Chi2Distances.compute(train.subset(np.flatnonzero(keep))).kernel(1.0)
    X = np.hstack([np.arange(keep.sum())[:, None], kernel])
    est = KernelRowSVM(C=1.0).fit(X, y[keep])
    assert est.decision_function(X).shape == (keep.sum(),)
    assert np.mean(est.predict(X) == y[keep]) > 0.9


def test_platt_is_sklearn_sigmoid_calibration(platt_peer):
    cal = platt_peer.calibrated_
    assert isinstance(cal, CalibratedClassifierCV) and cal.method == 'sigmoid'
    assert len(cal.calibrated_classifiers_) == 5 == platt_peer.info_['ensemble']      # ensemble: one per fold
    assert all(isinstance(c.estimator, KernelRowSVM) for c in cal.calibrated_classifiers_)


def test_platt_accuracy_shapes_and_probabilities(platt_peer, platt_data):
    _, _, test, y_test = platt_data
    pred, conf, ms = platt_peer.predict(test)
    assert pred.shape == conf.shape == ms.shape == (len(test),)
    assert np.all(ms > 0)
    assert avg_class_rate(y_test, pred, N_CLASSES) > 0.9
    proba, _ = platt_peer.predict_proba(test)
    assert proba.shape == (len(test), N_CLASSES)
    np.testing.assert_allclose(proba.sum(axis=1), 1.0, atol=1e-9)
    np.testing.assert_allclose(conf, proba.max(axis=1))
    np.testing.assert_array_equal(pred, proba.argmax(axis=1))
    # one frame at a time or the whole batch: the same probabilities
    batch, batch_ms = platt_peer.predict_proba(test, per_frame=False)
    np.testing.assert_allclose(batch, proba, atol=1e-10)
    assert batch_ms.shape == (len(test),)
    # the calibrated ensemble itself gives the same (test rows hold the kernel against the training set)
    direct = platt_peer.calibrated_.predict_proba(platt_peer._rows(test))
    np.testing.assert_allclose(direct, proba, atol=1e-12)


def test_platt_near_chance_on_shuffled_labels(platt_data):
    train, y, test, y_test = platt_data
    shuffled = _shuffled(y)
    gamma = 1.0 / float(np.mean(Chi2Distances.compute(train).distances))
    peer = PlattPeer(C=10.0, gamma=gamma, seed=0).fit(train, shuffled, N_CLASSES)
    pred, _, _ = peer.predict(test, per_frame=False)
    assert avg_class_rate(y_test, pred, N_CLASSES) < 1 / N_CLASSES + 0.25


def test_platt_result_summary_is_json(platt_peer, platt_data):
    _, _, test, y_test = platt_data
    res = platt_peer.result(test)
    assert isinstance(res, PeerResult) and res.extract_ms == 0.0
    s = res.summary(y_test, N_CLASSES)
    for key in ('avg_class_rate', 'accuracy', 'aurc', 'auroc', 'classify_ms_median', 'classify_ms_mean',
                'extract_ms', 'margin_aurc', 'margin_auroc', 'per_place_rate', 'info'):
        assert key in s
    assert s['info']['C'] == 10.0
    json.dumps(s)


# --------------------------------------------------------------------------- bag of words
def test_bow_accuracy_and_shapes(bow_peer, bow_data):
    _, _, test, y_test = bow_data
    pred, conf, ms = bow_peer.predict(test)
    assert pred.shape == conf.shape == ms.shape == (len(test),)
    assert np.all(conf >= 0) and np.all(ms > 0)
    assert avg_class_rate(y_test, pred, N_CLASSES) > 0.9
    assert bow_peer.info_['n_words'] == 20 and bow_peer.C_ in bow_peer.C_grid
    f, _ = bow_peer.decision_values(test)
    np.testing.assert_allclose(conf, top_two_margin(f))
    # batch and per-frame agree, and predict_one is the same classifier
    pb, cb, _ = bow_peer.predict(test, per_frame=False)
    np.testing.assert_array_equal(pb, pred)
    np.testing.assert_allclose(cb, conf, atol=1e-10)
    p1, c1 = bow_peer.predict_one(test[0])
    assert (p1, c1) == (pred[0], pytest.approx(conf[0]))


def test_bow_assigns_a_frame_in_one_kmeans_call(bow_peer, bow_data, monkeypatch):
    _, _, test, _ = bow_data
    calls = []
    original = bow_peer.kmeans_.predict
    monkeypatch.setattr(bow_peer.kmeans_, 'predict', lambda X: calls.append(len(X)) or original(X))
    sub = test.subset(range(5))
    bow_peer.predict(sub)
    assert calls == list(sub.lengths)
    calls.clear()
    bow_peer.predict(sub, per_frame=False)
    assert calls == [sub.lengths.sum()]


def test_bow_near_chance_on_shuffled_labels(bow_data):
    train, y, test, y_test = bow_data
    shuffled = _shuffled(y)
    peer = BagOfWordsPeer(n_words=20, seed=0).fit(train, shuffled, N_CLASSES)
    pred, _, _ = peer.predict(test, per_frame=False)
    assert avg_class_rate(y_test, pred, N_CLASSES) < 1 / N_CLASSES + 0.25


def test_bow_empty_descriptor_sets(bow_peer, bow_data):
    _, _, test, _ = bow_data
    sets = [test[0], np.zeros((0, 128), np.float32), test[1]]
    bank = DescriptorBank.from_sets(sets)
    pred, conf, ms = bow_peer.predict(bank)
    assert pred.shape == (3,) and np.all(np.isfinite(conf)) and 0 <= pred[1] < N_CLASSES
    place, margin = bow_peer.predict_one(np.zeros((0, 128), np.float32))
    assert place == pred[1] and margin == pytest.approx(conf[1])
    # the empty frame scores the SVM intercepts
    np.testing.assert_allclose(bow_peer.decision_values(bank)[0][1], bow_peer.svm_.intercept_)
    # a whole test set without descriptors, and training with an empty frame
    none = DescriptorBank.from_sets([np.zeros((0, 128), np.float32)] * 2)
    assert bow_peer.predict(none, per_frame=False)[0].shape == (2,)
    train, y, _, _ = bow_data
    with_empty = DescriptorBank.from_sets([train[i] if i else np.zeros((0, 128), np.float32) for i in range(len(y))])
    peer = BagOfWordsPeer(n_words=20).fit(with_empty, y, N_CLASSES)
    assert peer.info_['empty_train_frames'] == 1


def test_bow_caps_words_at_descriptor_count():
    rng = np.random.default_rng(3)
    y = np.repeat(np.arange(N_CLASSES), 4)
    sets = _descriptor_sets(y, rng, per_frame=2, background=1)             # 12 frames x 3 = 36 descriptors
    peer = BagOfWordsPeer(n_words=1000, folds=3).fit(DescriptorBank.from_sets(sets), y, N_CLASSES)
    assert peer.info_['n_words'] == 36 == peer.kmeans_.n_clusters
    assert peer.info_['n_words_requested'] == 1000
    assert peer.predict_one(sets[0])[0] in range(N_CLASSES)


def test_bow_two_places_and_summary_json(bow_data):
    train, y, test, y_test = bow_data
    keep, keep_t = np.flatnonzero(y < 2), np.flatnonzero(y_test < 2)
    peer = BagOfWordsPeer(n_words=20).fit(train.subset(keep), y[keep], 2)
    res = peer.result(test.subset(keep_t))
    assert res.predictions.shape == (len(keep_t),)
    s = res.summary(y_test[keep_t], 2)
    for key in ('avg_class_rate', 'accuracy', 'aurc', 'auroc', 'auroc_note', 'classify_ms_median', 'extract_ms'):
        assert key in s
    assert s['avg_class_rate'] > 0.9
    json.dumps(s)


def test_bad_labels_are_rejected(bow_data):
    train, y, _, _ = bow_data
    with pytest.raises(ValueError):
        BagOfWordsPeer(n_words=20).fit(train, np.where(y == 2, 1, y), N_CLASSES)    # place 2 missing
    with pytest.raises(ValueError):
        BagOfWordsPeer(n_words=20).fit(DescriptorBank.from_sets([np.zeros((0, 128))] * len(y)), y, N_CLASSES)
