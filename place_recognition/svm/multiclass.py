"""Multi-class SVMs, hypothesis scores and confidence (paper section IV).

One `CueSVM` per cue holds both multi-class extensions over one set of support vectors:
M one-against-all machines (f_j) and M(M-1)/2 one-against-one machines (f_ij, positive = class i).
The kernel row of a test sample against the support vectors is computed once and serves all machines.

Scores V and decisions, exactly as the paper:
* OaO: V_ij = f_ij, j* = most votes (a vote for i when V_ij > 0), C = min_{j != j*} V_{j*,j}.
* OaA: V_j = f_j, j* = argmax V_j, C = V_{j*} - max_{j != j*} V_j.
* modified OaA: V_j = |Dhat_j - f_j|, Dhat_j = mean f_j over the training samples of place j,
  j* = argmin V_j, C = second smallest V - smallest V. `moaa-oof` is the same rule with Dhat_j taken
  from out-of-fold decision values (see `training.py`).
All three are expressed through one quantity, the *gap* of each hypothesis behind the best one
(OaA: V_{j*} - V_j, modified OaA: V_j - V_{j*}, OaO: V_{j*,j}; 0 for j* itself): the confidence is the
smallest gap of the other hypotheses, the ranking orders hypotheses by gap, and the hypotheses a
decision is unsure between at threshold tau are those with gap < tau.
"""
from __future__ import annotations

from dataclasses import dataclass
from itertools import combinations

import numpy as np
import sklearn
from sklearn.svm import SVC

METHODS = ('oao', 'oaa', 'moaa', 'moaa-oof')
METHOD_HELP = {
    'oao': 'one-against-one, voting (paper IV-A)',
    'oaa': 'one-against-all, largest f_j (paper IV-A)',
    'moaa': "modified one-against-all, |Dhat_j - f_j| with in-sample Dhat (the paper's rule)",
    'moaa-oof': 'modified one-against-all with out-of-fold Dhat (see README)',
}


def check_method(method: str) -> str:
    if method not in METHODS:
        raise ValueError(f"unknown method {method!r} (expected one of {', '.join(METHODS)})")
    return method


def class_pairs(n_classes: int) -> np.ndarray:
    """(P, 2) class index pairs (i, j), i < j, in lexicographic order."""
    return np.array(list(combinations(range(n_classes), 2)), np.int64).reshape(-1, 2)


def _fit_binary(kernel: np.ndarray, y: np.ndarray, C: float,
                sample_weight: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray, float]:
    """Binary SVM on a precomputed kernel; returns (support indices, dual coefs alpha_i y_i, intercept).

    sample_weight scales C per sample (libsvm's per-sample C: 0 <= alpha_i <= C w_i)."""
    if len(np.unique(y)) < 2:
        raise ValueError('a binary machine needs samples of both classes')
    svc = SVC(kernel='precomputed', C=C)
    with sklearn.config_context(assume_finite=True):    # kernels are finite by construction; skip the scan
        svc.fit(kernel, y, sample_weight=sample_weight)
    # For labels {-1, +1} sklearn orders classes_ = [-1, 1] and decision_function > 0 means +1.
    return svc.support_.astype(np.int64), svc.dual_coef_[0].astype(np.float64), float(svc.intercept_[0])


class CueSVM:
    """OaA and OaO SVMs of one cue on a precomputed kernel (scikit-learn conventions: fit returns self)."""

    def __init__(self, C: float = 1.0, gamma: float = 1.0):
        self.C = C
        self.gamma = gamma

    def fit(self, kernel: np.ndarray, y: np.ndarray, n_classes: int | None = None,
            sample_weight: np.ndarray | None = None) -> 'CueSVM':
        """Train on the (n, n) training kernel and integer labels 0..M-1.

        `sample_weight` (n,), positive: how many frames each sample stands for (incremental training keeps
        old support vectors for the frames they replaced). It scales C per sample and weights the means
        Dhat; None is weight 1 for every sample (and the same machines as without it)."""
        y = np.asarray(y, np.int64)
        if sample_weight is not None:
            sample_weight = np.asarray(sample_weight, np.float64)
            if sample_weight.shape != y.shape or not np.all(np.isfinite(sample_weight)) or np.any(sample_weight <= 0):
                raise ValueError('sample_weight must hold one finite weight > 0 per training sample')
        n_classes = int(n_classes if n_classes is not None else y.max() + 1)
        if n_classes < 2:
            raise ValueError('place recognition needs at least two places')
        missing = sorted(set(range(n_classes)) - set(np.unique(y).tolist()))
        if missing:
            raise ValueError(f'no training samples for place index {missing[0]}')
        pairs = class_pairs(n_classes)
        machines = []
        for j in range(n_classes):
            machines.append((np.arange(len(y)), np.where(y == j, 1, -1)))
        for i, j in pairs:
            idx = np.flatnonzero((y == i) | (y == j))
            machines.append((idx, np.where(y[idx] == i, 1, -1)))
        fitted = []
        kernel = np.ascontiguousarray(kernel, np.float64)
        for idx, labels in machines:
            sub = kernel if len(idx) == len(y) else kernel[np.ix_(idx, idx)]   # OaA machines: no copy
            sv, coef, b = _fit_binary(sub, labels, self.C, None if sample_weight is None else sample_weight[idx])
            fitted.append((idx[sv], coef, b))
        support = np.unique(np.concatenate([s for s, _, _ in fitted]))
        coef = np.zeros((len(support), len(fitted)))
        for m, (s, c, _) in enumerate(fitted):
            coef[np.searchsorted(support, s), m] = c
        self.n_classes_ = n_classes
        self.pairs_ = pairs
        self.support_ = support
        self.support_labels_ = y[support]
        self.coef_ = coef                                   # (n_sv, M + P): OaA machines then OaO machines
        self.intercept_ = np.array([b for _, _, b in fitted])
        f_oaa, _ = self.decision_function(kernel[:, support])
        self.dhat_ = class_means(f_oaa, y, n_classes, sample_weight)
        return self

    def decision_function(self, kernel_sv: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Discriminant values from kernel rows against the support vectors: (f_oaa (n, M), f_oao (n, P))."""
        f = np.asarray(kernel_sv, np.float64) @ self.coef_ + self.intercept_
        return f[:, :self.n_classes_], f[:, self.n_classes_:]


def class_means(f_oaa: np.ndarray, y: np.ndarray, n_classes: int,
                sample_weight: np.ndarray | None = None) -> np.ndarray:
    """Dhat_j = mean of f_j over the samples of class j (weighted by sample_weight when given)."""
    if sample_weight is None:
        return np.array([f_oaa[y == j, j].mean() for j in range(n_classes)])
    return np.array([np.average(f_oaa[y == j, j], weights=sample_weight[y == j]) for j in range(n_classes)])


# --------------------------------------------------------------------------- scores and decisions
def oao_matrix(f_oao: np.ndarray, n_classes: int) -> np.ndarray:
    """Antisymmetric (n, M, M) pairwise scores V[:, i, j] = f_ij (positive favours i)."""
    pairs = class_pairs(n_classes)
    v = np.zeros((f_oao.shape[0], n_classes, n_classes))
    v[:, pairs[:, 0], pairs[:, 1]] = f_oao
    v[:, pairs[:, 1], pairs[:, 0]] = -f_oao
    return v


def scores(method: str, f_oaa: np.ndarray, f_oao: np.ndarray, dhat: np.ndarray | None) -> np.ndarray:
    """V of the method: (n, M) for the OaA family, (n, M, M) pairwise for OaO."""
    check_method(method)
    if method == 'oao':
        return oao_matrix(f_oao, f_oaa.shape[1])
    if method == 'oaa':
        return np.asarray(f_oaa, np.float64)
    return np.abs(np.asarray(dhat)[None, :] - f_oaa)


@dataclass
class Decisions:
    """Decisions for n samples: best hypothesis, gaps of every hypothesis behind it, confidence, ranking."""

    best: np.ndarray         # (n,) place index j*
    gaps: np.ndarray         # (n, M) gap behind the best (0 for j*)
    confidence: np.ndarray   # (n,) smallest gap of the other hypotheses
    order: np.ndarray        # (n, M) place indices, best first, then by increasing gap

    def unsure_sets(self, tau: float) -> np.ndarray:
        """(n, M) boolean: hypotheses whose gap is below tau (always including j*)."""
        s = self.gaps < tau
        s[np.arange(len(self.best)), self.best] = True
        return s


def decide(method: str, v: np.ndarray) -> Decisions:
    """Best hypothesis, gaps and confidence from the method's scores V (see module docstring)."""
    check_method(method)
    n = v.shape[0]
    rows = np.arange(n)
    if method == 'oao':
        votes = (v > 0).sum(axis=2)
        # Ties in votes are broken by the summed pairwise scores.
        ranked = np.lexsort((v.sum(axis=2), votes), axis=1)
        best = ranked[:, -1]
        gaps = v[rows, best, :].copy()
    elif method == 'oaa':
        best = np.argmax(v, axis=1)
        gaps = v[rows, best][:, None] - v
    else:
        best = np.argmin(v, axis=1)
        gaps = v - v[rows, best][:, None]
    gaps[rows, best] = 0.0
    others = gaps.copy()
    others[rows, best] = np.inf
    confidence = others.min(axis=1) if v.shape[1] > 1 else np.full(n, np.inf)
    order_key = gaps.copy()
    order_key[rows, best] = -np.inf
    order = np.argsort(order_key, axis=1, kind='stable')
    return Decisions(best, gaps, confidence, order)
