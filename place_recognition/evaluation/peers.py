"""Peer baselines the confidence-based cue integration is compared with.

* `PlattPeer`: probabilistic confidence for the CRFH chi-square SVM by Platt scaling. The work is done
  by scikit-learn's `CalibratedClassifierCV(method='sigmoid')` (`SVC(probability=True)` is deprecated)
  with `cv = StratifiedKFold(shuffle=True, random_state=seed)` and its default `ensemble`: one
  one-against-all SVM set per fold, a sigmoid per place fitted on the fold's held-out decision values,
  probabilities normalised and averaged over the folds. Confidence = the largest probability; the
  margin between the two largest probabilities is kept as an alternative confidence.

  The SVM runs on a precomputed kernel, which `CalibratedClassifierCV` cannot slice (it takes rows of
  X for its folds, and a training kernel must stay square). So the estimator it calibrates,
  `KernelRowSVM`, takes as X one row per sample: [its index among the training samples, its kernel
  values against every training sample]. Fitting on a row subset reads the square block
  K[idx][:, idx] through the index column; decision values read only the columns of the fitted
  support vectors. Test rows carry the kernel against the training samples (index column unused),
  so the calibrated ensemble scores them with nothing held outside X.

* `BagOfWordsPeer`: the loop-closure bag of visual words (FAB-MAP / DBoW / RTAB-Map family): a
  `MiniBatchKMeans` vocabulary of the training SIFT descriptors (`n_words`, capped at the number of
  training descriptors), word counts per frame (one `kmeans.predict` per frame, counted with
  bincount), tf-idf (`TfidfTransformer`, L2-normalised rows), a one-vs-rest `LinearSVC` whose C is
  chosen by stratified shuffled cross-validation (place-averaged rate; the vocabulary is fitted once
  on all training descriptors, tf-idf and SVM per fold). Confidence = the margin between the two
  largest decision values. A frame without descriptors is an all-zero row (the SVM answers with its
  intercepts).

Both classify one frame at a time in `predict` (as `scoring.score_dataset` does for the model's cues),
so the per-frame times are the latency a robot would see; `per_frame=False` scores the whole set in
one batch and reports the mean time per frame instead.
"""
from __future__ import annotations

import time
import warnings
from dataclasses import dataclass, field
from typing import Sequence

import numpy as np
import scipy.sparse as sp
from sklearn.base import BaseEstimator, ClassifierMixin
from sklearn.calibration import CalibratedClassifierCV
from sklearn.cluster import MiniBatchKMeans
from sklearn.exceptions import ConvergenceWarning
from sklearn.feature_extraction.text import TfidfTransformer
from sklearn.model_selection import StratifiedKFold
from sklearn.svm import SVC, LinearSVC

from place_recognition.cues.chi2 import Chi2Distances, HistogramBank
from place_recognition.cues.match import DescriptorBank
from place_recognition.evaluation.metrics import confusion_matrix, overall_accuracy, per_place_rate, selective
from place_recognition.svm.rates import avg_class_rate
from place_recognition.training.folds import folds_for
from place_recognition.util.jsonio import jsonable

BOW_C_GRID = (0.01, 0.1, 1.0, 10.0, 100.0)

__all__ = ['PeerResult', 'KernelRowSVM', 'PlattPeer', 'BagOfWordsPeer', 'BOW_C_GRID', 'top_two_margin']


def top_two_margin(values: np.ndarray) -> np.ndarray:
    """(n,) largest minus second largest value of each row of an (n, M) array (M >= 2)."""
    v = np.asarray(values, np.float64)
    top2 = np.partition(v, v.shape[1] - 2, axis=1)[:, -2:]
    return top2[:, 1] - top2[:, 0]


def _n_folds(y: np.ndarray, folds: int) -> int:
    smallest = int(np.bincount(y).min())
    if smallest < 2:
        raise ValueError('every place needs at least two training frames for cross-validation')
    return max(2, min(int(folds), smallest))


def _check_labels(y, n_classes: int) -> np.ndarray:
    y = np.asarray(y, np.int64)
    if n_classes < 2:
        raise ValueError('place recognition needs at least two places')
    if y.size and (y.min() < 0 or y.max() >= n_classes):
        raise ValueError(f'labels must be place indices 0..{n_classes - 1}')
    missing = sorted(set(range(n_classes)) - set(np.unique(y).tolist()))
    if missing:
        raise ValueError(f'no training samples for place index {missing[0]}')
    return y


# --------------------------------------------------------------------------- results
@dataclass
class PeerResult:
    """A peer's decisions on a test set."""

    name: str
    predictions: np.ndarray     # (n_test,) place index
    confidence: np.ndarray      # (n_test,) higher = surer
    extract_ms: float           # mean per-frame feature time beyond the features given (0 if they are given)
    classify_ms: np.ndarray     # (n_test,) per-frame classification time
    info: dict = field(default_factory=dict)                       # hyperparameters chosen etc. (JSON-able)
    alternatives: dict = field(default_factory=dict)               # other confidences: name -> (n_test,)

    def summary(self, y: np.ndarray, n_classes: int) -> dict:
        """{avg_class_rate, accuracy, per_place_rate, confusion, aurc, auroc, auroc_note, <alt>_aurc,
        <alt>_auroc, extract_ms, classify_ms_median, classify_ms_mean, n_test, n_known, name, info},
        JSON-able (nan -> None). Frames of unknown places (y < 0) are left out."""
        y = np.asarray(y, np.int64)
        known = y >= 0
        yk = y[known]
        pred = np.asarray(self.predictions, np.int64)[known]
        correct = pred == yk
        sel = selective(np.asarray(self.confidence, np.float64)[known], correct)
        ms = np.asarray(self.classify_ms, np.float64)
        out = {
            'name': self.name, 'n_test': int(len(y)), 'n_known': int(known.sum()),
            'avg_class_rate': avg_class_rate(yk, pred, n_classes), 'accuracy': overall_accuracy(yk, pred),
            'per_place_rate': per_place_rate(yk, pred, n_classes), 'confusion': confusion_matrix(yk, pred, n_classes),
            'aurc': sel['aurc'], 'auroc': sel['auroc'], 'auroc_note': sel['auroc_note'],
            'extract_ms': float(self.extract_ms),
            'classify_ms_median': float(np.median(ms)) if ms.size else float('nan'),
            'classify_ms_mean': float(np.mean(ms)) if ms.size else float('nan'),
        }
        for alt, values in self.alternatives.items():
            s = selective(np.asarray(values, np.float64)[known], correct)
            out[f'{alt}_aurc'], out[f'{alt}_auroc'] = s['aurc'], s['auroc']
        out['info'] = dict(self.info)
        return jsonable(out)


# --------------------------------------------------------------------------- Platt scaling
class KernelRowSVM(ClassifierMixin, BaseEstimator):
    """One-against-all SVMs on a precomputed kernel, fed as rows scikit-learn can slice.

    X[:, 0] is the sample's index among the n training samples (read only by `fit`), X[:, 1:] its
    kernel values against all n training samples. `fit(X[rows], y[rows])` trains on the square block
    K[idx][:, idx]; `decision_function` reads the columns of the support vectors only, so test rows
    need their kernel against those training samples alone (other columns may hold anything).
    Decision values: (n, M) f_j (1-D f for the positive class when M = 2), as for
    `multiclass.CueSVM`'s OaA machines.
    """

    def __init__(self, C: float = 1.0):
        self.C = C

    def fit(self, X, y):
        X = np.asarray(X, np.float64)
        idx = np.rint(X[:, 0]).astype(np.int64)
        kernel = X[:, 1:][:, idx]
        self.classes_ = np.unique(y)
        if len(self.classes_) < 2:
            raise ValueError('KernelRowSVM needs samples of at least two classes')
        y_enc = np.searchsorted(self.classes_, y)
        targets = [y_enc == 1] if len(self.classes_) == 2 else [y_enc == j for j in range(len(self.classes_))]
        machines = []
        for positive in targets:
            svc = SVC(kernel='precomputed', C=self.C).fit(kernel, np.where(positive, 1, -1))
            machines.append((svc.support_, svc.dual_coef_[0], float(svc.intercept_[0])))
        support = np.unique(np.concatenate([s for s, _, _ in machines]))
        coef = np.zeros((len(support), len(machines)))
        for m, (s, c, _) in enumerate(machines):
            coef[np.searchsorted(support, s), m] = c
        self.support_columns_ = idx[support]          # training-sample indices of the support vectors
        self.coef_ = coef
        self.intercept_ = np.array([b for _, _, b in machines])
        self.n_features_in_ = X.shape[1]
        return self

    def decision_function(self, X):
        X = np.asarray(X, np.float64)
        f = X[:, 1 + self.support_columns_] @ self.coef_ + self.intercept_
        return f[:, 0] if len(self.classes_) == 2 else f

    def predict(self, X):
        f = self.decision_function(X)
        best = (f > 0).astype(np.int64) if f.ndim == 1 else np.argmax(f, axis=1)
        return self.classes_[best]


class PlattPeer:
    """Platt-scaled probabilities of the CRFH chi-square SVM (C and gamma given, e.g. the model's)."""

    name = 'platt'

    def __init__(self, C: float, gamma: float, folds: int = 5, seed: int = 0):
        self.C = float(C)
        self.gamma = float(gamma)
        self.folds = int(folds)
        self.seed = int(seed)

    def fit(self, train_bank: HistogramBank, y: np.ndarray, n_classes: int) -> 'PlattPeer':
        y = _check_labels(y, n_classes)
        if len(y) != len(train_bank):
            raise ValueError(f'{len(train_bank)} histograms but {len(y)} labels')
        n = len(y)
        kernel = Chi2Distances.compute(train_bank).kernel(self.gamma)
        X = np.hstack([np.arange(n, dtype=np.float64)[:, None], kernel])
        k = _n_folds(y, self.folds)
        cv = StratifiedKFold(n_splits=k, shuffle=True, random_state=self.seed)
        self.calibrated_ = CalibratedClassifierCV(KernelRowSVM(C=self.C), method='sigmoid', cv=cv).fit(X, y)
        self.n_classes_ = int(n_classes)
        self.n_train_ = n
        # Test frames need kernel values against the support vectors of the fold models only.
        self.columns_ = np.unique(np.concatenate(
            [c.estimator.support_columns_ for c in self.calibrated_.calibrated_classifiers_]))
        self.support_bank_ = train_bank.subset(self.columns_)
        self.info_ = {'C': self.C, 'gamma': self.gamma, 'folds': k, 'seed': self.seed,
                      'method': 'sigmoid', 'ensemble': len(self.calibrated_.calibrated_classifiers_),
                      'n_train': n, 'n_support_columns': int(len(self.columns_))}
        return self

    def _rows(self, bank: HistogramBank) -> np.ndarray:
        X = np.zeros((len(bank), self.n_train_ + 1))
        X[:, 0] = -1.0
        X[:, 1 + self.columns_] = Chi2Distances.compute(bank, self.support_bank_).kernel(self.gamma)
        return X

    def _proba(self, bank: HistogramBank) -> np.ndarray:
        p = self.calibrated_.predict_proba(self._rows(bank))
        out = np.zeros((len(bank), self.n_classes_))
        out[:, self.calibrated_.classes_] = p
        return out

    def predict_proba(self, test_bank: HistogramBank, per_frame: bool = True) -> tuple[np.ndarray, np.ndarray]:
        """((n, M) calibrated probabilities, (n,) per-frame ms: kernel row + ensemble + sigmoids)."""
        n = len(test_bank)
        if not per_frame:
            t0 = time.perf_counter()
            proba = self._proba(test_bank) if n else np.zeros((0, self.n_classes_))
            return proba, np.full(n, 1000 * (time.perf_counter() - t0) / max(n, 1))
        proba, ms = np.zeros((n, self.n_classes_)), np.zeros(n)
        for i in range(n):
            frame = test_bank.subset([i])
            t0 = time.perf_counter()
            proba[i] = self._proba(frame)[0]
            ms[i] = 1000 * (time.perf_counter() - t0)
        return proba, ms

    def predict(self, test_bank: HistogramBank, per_frame: bool = True) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(predicted place, confidence = largest probability, per-frame ms)."""
        proba, ms = self.predict_proba(test_bank, per_frame)
        return np.argmax(proba, axis=1).astype(np.int64), proba.max(axis=1), ms

    def result(self, test_bank: HistogramBank, extract_ms: float = 0.0, per_frame: bool = True) -> PeerResult:
        proba, ms = self.predict_proba(test_bank, per_frame)
        return PeerResult(self.name, np.argmax(proba, axis=1).astype(np.int64), proba.max(axis=1), float(extract_ms),
                          ms, dict(self.info_), {'margin': top_two_margin(proba)})


# --------------------------------------------------------------------------- bag of visual words
class BagOfWordsPeer:
    """k-means vocabulary + tf-idf + one-vs-rest linear SVM on SIFT descriptors (loop-closure style)."""

    name = 'bow'

    def __init__(self, n_words: int = 1000, folds: int = 5, seed: int = 0, sublinear_tf: bool = False,
                 C_grid: Sequence[float] = BOW_C_GRID, max_iter: int = 10000):
        self.n_words = int(n_words)
        self.folds = int(folds)
        self.seed = int(seed)
        self.sublinear_tf = bool(sublinear_tf)
        self.C_grid = tuple(float(c) for c in C_grid)
        self.max_iter = int(max_iter)

    # -- words
    def _counts(self, bank: DescriptorBank) -> sp.csr_matrix:
        """(n_frames, k) word counts, all descriptors assigned in one kmeans.predict."""
        k = self.kmeans_.n_clusters
        if len(bank.descriptors) == 0:
            return sp.csr_matrix((len(bank), k))
        words = self.kmeans_.predict(bank.descriptors).astype(np.int64)
        owners = np.repeat(np.arange(len(bank), dtype=np.int64), bank.lengths)
        return sp.csr_matrix((np.ones(len(words)), (owners, words)), shape=(len(bank), k))

    def _frame_counts(self, descriptors: np.ndarray) -> sp.csr_matrix:
        k = self.kmeans_.n_clusters
        d = np.asarray(descriptors, np.float32).reshape(-1, self.kmeans_.cluster_centers_.shape[1])
        if len(d) == 0:
            return sp.csr_matrix((1, k))
        counts = np.bincount(self.kmeans_.predict(d), minlength=k).astype(np.float64)
        return sp.csr_matrix(counts[None, :])

    def _new_svm(self, C: float) -> LinearSVC:
        return LinearSVC(C=C, max_iter=self.max_iter, random_state=self.seed)

    def _decision(self, counts: sp.csr_matrix) -> np.ndarray:
        f = self.svm_.decision_function(self.tfidf_.transform(counts))
        return np.column_stack([-f, f]) if f.ndim == 1 else f

    # -- training
    def fit(self, train_descriptors: DescriptorBank, y: np.ndarray, n_classes: int) -> 'BagOfWordsPeer':
        y = _check_labels(y, n_classes)
        if len(y) != len(train_descriptors):
            raise ValueError(f'{len(train_descriptors)} descriptor sets but {len(y)} labels')
        desc = np.ascontiguousarray(train_descriptors.descriptors, np.float32)
        if len(desc) == 0:
            raise ValueError('no training descriptors to build a vocabulary from')
        self._converged = True
        k = min(self.n_words, len(desc))
        batch = 1024
        with warnings.catch_warnings():
            # duplicate descriptors may leave fewer distinct centres than k: harmless for a vocabulary
            warnings.simplefilter('ignore', ConvergenceWarning)
            self.kmeans_ = MiniBatchKMeans(n_clusters=k, batch_size=batch,
                                           init_size=min(len(desc), max(3 * k, 3 * batch)),
                                           n_init='auto', random_state=self.seed).fit(desc)
        counts = self._counts(train_descriptors)
        splits = folds_for(y, self.folds, self.seed)
        table, best = [], None
        for C in self.C_grid:
            pred = np.zeros(len(y), np.int64)
            for tr, te in splits:
                tfidf = TfidfTransformer(sublinear_tf=self.sublinear_tf).fit(counts[tr])
                svm = self._fit_svm(C, tfidf.transform(counts[tr]), y[tr])
                pred[te] = svm.predict(tfidf.transform(counts[te]))
            rate = avg_class_rate(y, pred, n_classes)
            table.append({'C': C, 'oof_avg_class_rate': rate})
            if best is None or rate > best[0]:       # ties: the smaller C (grid ascending)
                best = (rate, C)
        self.C_ = best[1]
        self.tfidf_ = TfidfTransformer(sublinear_tf=self.sublinear_tf).fit(counts)
        self.svm_ = self._fit_svm(self.C_, self.tfidf_.transform(counts), y)
        self.n_classes_ = int(n_classes)
        if not np.array_equal(self.svm_.classes_, np.arange(n_classes)):
            raise AssertionError('LinearSVC classes do not match the place indices')
        self.info_ = {'n_words': int(k), 'n_words_requested': self.n_words, 'C': self.C_, 'cv': table,
                      'folds': len(splits), 'seed': self.seed, 'sublinear_tf': self.sublinear_tf,
                      'n_train': int(len(y)), 'n_train_descriptors': int(len(desc)),
                      'empty_train_frames': int(np.sum(train_descriptors.lengths == 0))}
        return self

    def _fit_svm(self, C: float, X, y) -> LinearSVC:
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter('always', ConvergenceWarning)
            svm = self._new_svm(C).fit(X, y)
        self._converged = getattr(self, '_converged', True) and not any(
            issubclass(w.category, ConvergenceWarning) for w in caught)
        return svm

    # -- classification
    def predict_one(self, descriptors: np.ndarray) -> tuple[int, float]:
        """(place, margin between the two largest decision values) of one frame's (n, 128) descriptors."""
        f = self._decision(self._frame_counts(descriptors))[0]
        top2 = np.partition(f, len(f) - 2)[-2:]
        return int(np.argmax(f)), float(top2[1] - top2[0])

    def decision_values(self, test_descriptors: DescriptorBank,
                        per_frame: bool = True) -> tuple[np.ndarray, np.ndarray]:
        """((n, M) one-vs-rest decision values, (n,) per-frame ms: words + tf-idf + SVM)."""
        n = len(test_descriptors)
        if not per_frame:
            t0 = time.perf_counter()
            f = self._decision(self._counts(test_descriptors)) if n else np.zeros((0, self.n_classes_))
            return f, np.full(n, 1000 * (time.perf_counter() - t0) / max(n, 1))
        f, ms = np.zeros((n, self.n_classes_)), np.zeros(n)
        for i in range(n):
            d = test_descriptors[i]
            t0 = time.perf_counter()
            f[i] = self._decision(self._frame_counts(d))[0]
            ms[i] = 1000 * (time.perf_counter() - t0)
        return f, ms

    def predict(self, test_descriptors: DescriptorBank,
                per_frame: bool = True) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(predicted place, confidence = top-two decision margin, per-frame ms)."""
        f, ms = self.decision_values(test_descriptors, per_frame)
        return np.argmax(f, axis=1).astype(np.int64), top_two_margin(f), ms

    def result(self, test_descriptors: DescriptorBank, extract_ms: float = 0.0, per_frame: bool = True) -> PeerResult:
        pred, conf, ms = self.predict(test_descriptors, per_frame)
        info = dict(self.info_, svm_converged=bool(getattr(self, '_converged', True)))
        return PeerResult(self.name, pred, conf, float(extract_ms), ms, info)
