"""Fewer support vectors for a trained `CueSVM`: exact reduction (no decision changes) and a budget.

Every machine of a cue is f_m(x) = sum_i c_im k(x_i, x) + b_m over the cue's support vectors x_i.

Exact reduction (Downs, Gates and Masters 2001) removes the support vectors whose kernel function
k(x_i, .) is a linear combination of the others' and folds their coefficients into those others, so no
decision value changes beyond round-off. The chi-square kernel exp(-gamma chi2(x, y)) is strictly positive
definite on distinct histograms (the match kernel is not positive definite at all), so a numerical rank
test on its Gram matrix cannot certify a dependence: with round-off eps in a residual, the decision
values could change by up to sqrt(eps) ~ 1e-8. The dependences that hold exactly, for any kernel and
any test frame, are repeated features: k(x_i, .) = k(x_j, .) when x_i = x_j. `exact_reduce` merges those
(c_j += c_i, and j stands for i's frames too).

Approximate reduction (`budget_reduce`, after Pronobis, Luo and Caputo 2010): at most `budget` support
vectors per cue. For these kernels k(x, x) = 1, so removing x_i changes a decision value by at most
max_m |c_im| (Cauchy-Schwarz in feature space). Dropping the smallest of those bounds keeps the support
vectors at the bound C, which in a soft-margin machine are mostly the training set's errors, and the
machines retrained on them fall apart (40 % agreement on a toy problem); so the kept ones are chosen to
represent the others (`_choose_kept`: per place, a greedy cover of its support vectors in feature space
weighted by those bounds), and each dropped one's frames are handed to the nearest kept one of its place.
The kept ones then get their coefficients (`rule`):
* 'project' (the default): the coefficients and intercepts that reproduce every machine's decision
  values on the training samples best (weighted least squares over the samples, each weighted by the
  frames it stands for; an OaO machine over its two places' samples, as it was trained): the reduced-set
  idea of Burges (1996) fitted on the training samples, which needs no positive definite kernel (the
  match kernel is not). The machines stay those that were cross-validated, with fewer terms.
* 'retrain': the machines retrained on the kept ones, each weighted by the frames it now stands for.
Either way at most `budget` support vectors remain and Dhat is taken over all the training samples.
"""
from __future__ import annotations

import hashlib
from dataclasses import dataclass

import numpy as np

from place_recognition.svm.multiclass import CueSVM, class_means


@dataclass
class Reduction:
    """A reduced machine set and which training samples its support vectors are."""

    svm: CueSVM
    stands_for: np.ndarray      # (n_sv,) training frames each support vector now stands for
    before: int                 # support vectors before
    after: int                  # support vectors after


def feature_keys(bank) -> list[bytes]:
    """A digest of each feature of a bank (equal digests: equal features, so equal kernel functions)."""
    out = []
    for i in range(len(bank)):
        item = bank[i]
        h = hashlib.blake2b(digest_size=16)
        for part in (item if isinstance(item, tuple) else (item,)):
            part = np.ascontiguousarray(part)
            h.update(repr((part.shape, part.dtype.str)).encode())
            h.update(part.tobytes())          # (an empty SIFT set has shape (0, 128))
        out.append(h.digest())
    return out


def _subset_svm(svm: CueSVM, keep: np.ndarray, coef: np.ndarray) -> CueSVM:
    out = CueSVM(C=svm.C, gamma=svm.gamma)
    out.n_classes_, out.pairs_ = svm.n_classes_, svm.pairs_
    out.support_ = svm.support_[keep]
    out.support_labels_ = svm.support_labels_[keep]
    out.coef_ = coef
    out.intercept_ = svm.intercept_.copy()
    out.dhat_ = svm.dhat_.copy()
    return out


def exact_reduce(svm: CueSVM, keys: list[bytes], stands_for: np.ndarray) -> Reduction:
    """Merge support vectors of one place with equal features (equal `keys`, one per support vector).

    Decision values change only by the round-off of adding coefficients."""
    n = len(svm.support_)
    if len(keys) != n or len(stands_for) != n:
        raise ValueError(f'exact_reduce: {len(keys)} keys and {len(stands_for)} weights for {n} support vectors')
    first: dict[tuple, int] = {}
    target = np.arange(n)
    for i, k in enumerate(keys):
        # merged within a place: equal features of two places (e.g. two frames without SIFT points) have
        # equal kernel functions too, but a support vector stands for frames of one place
        target[i] = first.setdefault((k, int(svm.support_labels_[i])), i)
    coef = np.zeros_like(svm.coef_)
    np.add.at(coef, target, svm.coef_)
    weight = np.zeros(n)
    np.add.at(weight, target, np.asarray(stands_for, np.float64))
    keep = np.flatnonzero(target == np.arange(n))
    return Reduction(_subset_svm(svm, keep, coef[keep]), weight[keep], n, len(keep))


def _nearest_kept(kernel_rows: np.ndarray, labels: np.ndarray, kept_labels: np.ndarray) -> np.ndarray:
    """For each row: index (into the kept columns) of the most similar kept sample of the same place."""
    same = labels[:, None] == kept_labels[None, :]
    score = np.where(same, kernel_rows, -np.inf)
    return np.argmax(score, axis=1)


def _choose_kept(svm: CueSVM, kernel: np.ndarray, y: np.ndarray, budget: int) -> np.ndarray:
    """Which support vectors to keep (boolean over `CueSVM.support_`), at most `budget`.

    Each place gets a share of the budget in proportion to its support vectors (at least one). Within a
    place, the kept ones are chosen greedily to cover the place's support vectors in feature space
    (facility location: maximise sum_i |c_i| max_kept k(x_i, x_kept), with |c_i| = max_m |c_im| the most
    x_i can move a decision value), among the support vectors its own one-against-all machine puts on
    the right side (a support vector at the bound on the wrong side is an error of the training set, and
    worth least as a representative)."""
    sv = svm.support_
    labels = svm.support_labels_
    bound = np.abs(svm.coef_).max(axis=1)
    k_sv = kernel[np.ix_(sv, sv)]
    f_own = (k_sv @ svm.coef_[:, :svm.n_classes_] + svm.intercept_[:svm.n_classes_])[np.arange(len(sv)), labels]
    counts = np.bincount(labels, minlength=svm.n_classes_)
    present = np.flatnonzero(counts)
    share = np.maximum(1, np.floor(budget * counts[present] / counts.sum()).astype(int))
    while share.sum() > budget:       # the floors of at least one can overshoot: take from the largest
        share[np.argmax(share)] -= 1
    spare = budget - share.sum()
    for j in np.argsort(-(budget * counts[present] / counts.sum() - share))[:spare]:
        share[j] += 1
    keep = np.zeros(len(sv), bool)
    for j, q in zip(present, share):
        members = np.flatnonzero(labels == j)
        q = min(int(q), len(members))
        right = members[f_own[members] > 0]
        candidates = right if len(right) >= q else members
        sim = k_sv[np.ix_(members, candidates)]            # (members, candidates)
        covered = np.full(len(members), -np.inf)
        chosen = np.zeros(len(candidates), bool)
        for _ in range(q):
            gain = (bound[members, None] * np.maximum(sim, covered[:, None])).sum(axis=0)
            gain[chosen] = -np.inf
            c = int(np.argmax(gain))
            chosen[c] = True
            covered = np.maximum(covered, sim[:, c])
        keep[candidates[chosen]] = True
    return keep


BUDGET_RULES = ('project', 'retrain')


def _projected(svm: CueSVM, kernel: np.ndarray, y: np.ndarray, stands_for: np.ndarray, kept: np.ndarray) -> CueSVM:
    """The machines of `svm` with support vectors `kept` (sorted sample indices) and the coefficients and
    intercepts whose decision values on the n training samples are nearest the full machines' (each
    sample weighted by the frames it stands for, an OaO machine over the samples of its two places; a
    ridge of 1e-6 of the mean diagonal keeps near-repeated columns solvable, and columns without any kernel value
    on the machine's samples get coefficient 0)."""
    m = svm.n_classes_
    target = kernel[:, svm.support_] @ svm.coef_ + svm.intercept_             # (n, M + P)
    design = np.concatenate([kernel[:, kept], np.ones((len(y), 1))], axis=1)  # (n, q + 1): the intercept last
    solution = np.zeros((design.shape[1], target.shape[1]))
    ridge = np.zeros(design.shape[1])
    for k in range(target.shape[1]):
        weight = stands_for if k < m else stands_for * np.isin(y, svm.pairs_[k - m])
        weighted = design * weight[:, None]
        gram = design.T @ weighted
        trace = np.trace(gram[:-1, :-1])
        # no kernel value at all between the machine's samples and the kept vectors (frames with an empty
        # feature, e.g. no SIFT point): those columns carry nothing, and a unit ridge sets their coefficients to 0
        ridge[:-1] = 1e-6 * trace / max(len(kept), 1) if trace > 0 else 1.0
        lhs, rhs = gram + np.diag(ridge), weighted.T @ target[:, k]
        try:
            solution[:, k] = np.linalg.solve(lhs, rhs)
        except np.linalg.LinAlgError:      # e.g. no weighted sample at all: the least-squares solution
            solution[:, k] = np.linalg.lstsq(lhs, rhs, rcond=None)[0]
    out = CueSVM(C=svm.C, gamma=svm.gamma)
    out.n_classes_, out.pairs_ = m, svm.pairs_
    out.support_, out.support_labels_ = kept, y[kept]
    out.coef_, out.intercept_ = solution[:-1], solution[-1]
    return out


def budget_reduce(svm: CueSVM, kernel: np.ndarray, y: np.ndarray, svm_weight: np.ndarray,
                  stands_for: np.ndarray, budget: int, rule: str = 'project') -> Reduction:
    """At most `budget` support vectors (see the module docstring; `rule`: 'project' or 'retrain').

    kernel: (n, n) over the training samples the machines were fitted on (their `support_` indexes it);
    y, svm_weight: their places and the weights the machines were fitted with; stands_for: (n,) frames
    each training sample stands for. The result's `support_` indexes the same n samples.
    """
    if rule not in BUDGET_RULES:
        raise ValueError(f"budget rule must be one of {', '.join(BUDGET_RULES)}, got {rule!r}")
    budget = int(budget)
    m = svm.n_classes_
    if budget < m:
        raise ValueError(f'a budget of {budget} support vectors cannot hold one per place ({m} places)')
    n_sv = len(svm.support_)
    y = np.asarray(y, np.int64)
    stands_for = np.asarray(stands_for, np.float64)
    if n_sv <= budget:
        rows = kernel[:, svm.support_]
        owner = _nearest_kept(rows, y, svm.support_labels_)
        owner[svm.support_] = np.arange(n_sv)
        weight = np.bincount(owner, weights=stands_for, minlength=n_sv)
        return Reduction(svm, weight, n_sv, n_sv)
    keep_mask = _choose_kept(svm, kernel, y, budget)
    kept = svm.support_[keep_mask]
    if rule == 'project':
        out = _projected(svm, kernel, y, stands_for, kept)
        f_oaa, _ = out.decision_function(kernel[:, kept])
        out.dhat_ = class_means(f_oaa, y, m, stands_for)
        owner = _nearest_kept(kernel[:, kept], y, out.support_labels_)
        owner[kept] = np.arange(len(kept))
        return Reduction(out, np.bincount(owner, weights=stands_for, minlength=len(kept)), n_sv, len(kept))
    # every training sample's frames go to the nearest kept sample of its place
    owner = _nearest_kept(kernel[:, kept], y, y[kept])
    owner[kept] = np.arange(len(kept))
    fit_weight = np.bincount(owner, weights=svm_weight, minlength=len(kept))
    sub = CueSVM(C=svm.C, gamma=svm.gamma).fit(kernel[np.ix_(kept, kept)], y[kept], m, fit_weight)
    out = CueSVM(C=svm.C, gamma=svm.gamma)
    out.n_classes_, out.pairs_ = m, sub.pairs_
    out.support_ = kept[sub.support_]
    out.support_labels_ = y[out.support_]
    out.coef_, out.intercept_ = sub.coef_, sub.intercept_
    f_oaa, _ = out.decision_function(kernel[:, out.support_])
    out.dhat_ = class_means(f_oaa, y, m, stands_for)
    # frames of the kept samples that the retrained machines did not make support vectors: to the nearest SV
    final_owner = _nearest_kept(kernel[:, out.support_], y, out.support_labels_)
    final_owner[out.support_] = np.arange(len(out.support_))
    weight = np.bincount(final_owner, weights=stands_for, minlength=len(out.support_))
    return Reduction(out, weight, n_sv, len(out.support_))
