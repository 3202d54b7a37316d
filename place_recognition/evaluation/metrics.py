"""Evaluation metrics (paper sections IV-B, V-B and VI-B) on decision values, and the full result of a test set.

Everything here is a pure function of arrays; the curves are computed from sorted values (one
`searchsorted` per place over the whole tau sweep), not by re-deciding every frame at every tau.

* Fig. 4 (`confidence_curve`): over a sweep of tau, with decisions of confidence < tau "unsure",
  (a) the place-averaged rate of the confident decisions only and (b) the place-averaged rate over
  all frames where an unsure decision is correct when the true place is in its unsure set
  (`Decisions.unsure_sets(tau)`), both against the fraction of unsure decisions.
* Fig. 5: place-averaged rate of each cue alone and of G-DAS (`training.avg_class_rate`).
* Fig. 7 (`cascade_curve`, `cascade_at_gdas`): the confidence cascade's rate against the fraction
  of frames that needed more than the first cue, and the cheapest tau within 0.5 points of G-DAS.
  `cascade_oracle` is the bound no confidence can beat: the fewest frames that must go on to reach
  that rate, when exactly the first cue's mistakes that G-DAS mends are sent.
* Selective classification (`risk_coverage`, `aurc`, `auroc`): risk-coverage curve, its area
  (Geifman & El-Yaniv) and the AUROC of the confidence for right vs wrong decisions.

Place indices in `y` must be 0..M-1 here; `evaluate_scored` drops frames of unknown places (-1) first."""
from __future__ import annotations

from typing import Sequence

import numpy as np
from sklearn.metrics import roc_auc_score

from place_recognition.runtime.gdas import accumulate, cascade
from place_recognition.svm.multiclass import Decisions, decide
from place_recognition.svm.rates import avg_class_rate
from place_recognition.training.choices import TAU_TOLERANCE
from place_recognition.util.jsonio import jsonable

MAX_POINTS = 200


__all__ = [
    'MAX_POINTS', 'avg_class_rate', 'confusion_matrix', 'overall_accuracy', 'per_place_rate',
    'downsample', 'tau_sweep', 'confidence_curve', 'risk_coverage', 'aurc', 'auroc', 'selective',
    'cascade_curve', 'cascade_at_gdas', 'cascade_point', 'cascade_oracle', 'cascade_cost', 'compute_saving',
    'jsonable',
]


# --------------------------------------------------------------------------- hard decisions
def confusion_matrix(y_true: np.ndarray, y_pred: np.ndarray, n_classes: int) -> np.ndarray:
    """(M, M) counts, rows = true place, columns = decided place."""
    y_true = np.asarray(y_true, np.int64)
    y_pred = np.asarray(y_pred, np.int64)
    if y_true.shape != y_pred.shape:
        raise ValueError('y_true and y_pred must have the same shape')
    bad = (y_true < 0) | (y_true >= n_classes) | (y_pred < 0) | (y_pred >= n_classes)
    if bad.any():
        raise ValueError(f'place indices must be in 0..{n_classes - 1}')
    flat = np.bincount(y_true * n_classes + y_pred, minlength=n_classes * n_classes)
    return flat.reshape(n_classes, n_classes).astype(np.int64)


def overall_accuracy(y_true: np.ndarray, y_pred: np.ndarray) -> float:
    """Fraction of frames decided right (every frame weighs the same; nan for no frames)."""
    y_true, y_pred = np.asarray(y_true), np.asarray(y_pred)
    return float(np.mean(y_true == y_pred)) if y_true.size else float('nan')


def per_place_rate(y_true: np.ndarray, y_pred: np.ndarray, n_classes: int) -> np.ndarray:
    """(M,) rate of each place (nan for a place with no frames)."""
    cm = confusion_matrix(y_true, y_pred, n_classes)
    n = cm.sum(axis=1)
    with np.errstate(invalid='ignore', divide='ignore'):
        return np.where(n > 0, np.diag(cm) / np.maximum(n, 1), np.nan)


# --------------------------------------------------------------------------- helpers
def downsample(points: list, max_points: int = MAX_POINTS) -> list:
    """At most `max_points` items, evenly spaced by index, first and last always kept."""
    n = len(points)
    if max_points is None or n <= max_points:
        return list(points)
    if max_points < 2:
        raise ValueError('max_points must be at least 2')
    idx = np.unique(np.round(np.linspace(0, n - 1, max_points)).astype(np.int64))
    return [points[int(i)] for i in idx]


def tau_sweep(values: np.ndarray) -> np.ndarray:
    """Sorted distinct finite values, plus 0 and +inf."""
    v = np.asarray(values, np.float64).ravel()
    return np.append(np.unique(np.concatenate([[0.0], v[np.isfinite(v)]])), np.inf)


def _placewise(count_num: np.ndarray, count_den: np.ndarray) -> np.ndarray:
    """(T,) mean over places of num/den among places with den > 0 (nan where none); inputs (M, T)."""
    present = count_den > 0
    with np.errstate(invalid='ignore', divide='ignore'):
        ratio = np.where(present, count_num / np.maximum(count_den, 1), 0.0)
        return ratio.sum(axis=0) / present.sum(axis=0)


def _count_below(values: np.ndarray, taus: np.ndarray) -> np.ndarray:
    """For each tau, how many values are < tau."""
    return np.searchsorted(np.sort(values), taus, side='left')


# --------------------------------------------------------------------------- Fig. 4
def confidence_curve(decisions: Decisions, y: np.ndarray, n_classes: int, taus: np.ndarray | None = None,
                     max_points: int | None = MAX_POINTS) -> list[dict]:
    """Fig. 4 points, tau ascending: {tau, unsure_fraction, confident_avg_class_rate, soft_avg_class_rate}.

    A decision is unsure when its confidence < tau. (a) `confident_avg_class_rate`: place-averaged
    rate over the confident decisions only (places without a confident decision left out; nan when
    every decision is unsure). (b) `soft_avg_class_rate`: over all frames, an unsure decision counts
    as right when the true place is in its unsure set (gap behind the best < tau, best included).
    A wrong decision whose true place has gap g is unsure whenever g < tau (its confidence is <= g),
    so frame i is soft-right iff best_i == y_i or gap_i(y_i) < tau.
    The sweep (default) is the distinct confidences plus 0 and +inf; its smallest point has no unsure
    decision (the hard-decision rate).
    """
    y = np.asarray(y, np.int64)
    conf = np.asarray(decisions.confidence, np.float64)
    best = np.asarray(decisions.best, np.int64)
    true_gap = np.asarray(decisions.gaps, np.float64)[np.arange(len(y)), y] if len(y) else np.zeros(0)
    right = best == y
    taus = tau_sweep(conf) if taus is None else np.sort(np.asarray(taus, np.float64))
    t = len(taus)
    n_place = np.zeros((n_classes, 1))
    conf_n = np.zeros((n_classes, t))        # confident decisions of place j at each tau
    conf_right = np.zeros((n_classes, t))
    soft_right = np.zeros((n_classes, t))
    for j in range(n_classes):               # a loop over places, each vectorised over frames and taus
        sel = y == j
        n_place[j] = sel.sum()
        conf_n[j] = sel.sum() - _count_below(conf[sel], taus)
        conf_right[j] = (sel & right).sum() - _count_below(conf[sel & right], taus)
        soft_right[j] = (sel & right).sum() + _count_below(true_gap[sel & ~right], taus)
    unsure = _count_below(conf, taus) / max(len(y), 1)
    confident_rate = _placewise(conf_right, conf_n)
    soft_rate = _placewise(soft_right, np.broadcast_to(n_place, soft_right.shape))
    points = [{'tau': float(a), 'unsure_fraction': float(b), 'confident_avg_class_rate': float(c),
               'soft_avg_class_rate': float(d)} for a, b, c, d in zip(taus, unsure, confident_rate, soft_rate)]
    return downsample(points, max_points)


# --------------------------------------------------------------------------- selective classification
def risk_coverage(confidence: np.ndarray, correct: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(coverage k/n, risk = error rate of the k most confident), k = 1..n.

    Decisions are sorted by confidence, highest first. Tied confidences have no order, so within a
    run of ties the error count is interpolated linearly (the expectation over the orders of the
    ties); with distinct confidences this is exactly the plain sort.
    """
    c = np.asarray(confidence, np.float64)
    wrong = ~np.asarray(correct, bool)
    n = len(c)
    if n == 0:
        return np.zeros(0), np.zeros(0)
    order = np.argsort(-c, kind='stable')
    c, wrong = c[order], wrong[order]
    # tied groups: start index of each group of equal confidence
    new_group = np.r_[True, c[1:] != c[:-1]]
    starts = np.flatnonzero(new_group)
    ends = np.r_[starts[1:], n]
    errors_before = np.r_[0, np.cumsum(wrong)][starts]            # errors of the groups before
    group_errors = np.add.reduceat(wrong.astype(np.float64), starts)
    group = np.cumsum(new_group) - 1
    k = np.arange(1, n + 1)
    within = k - starts[group]                                    # frames taken from the own group
    errs = errors_before[group] + within * group_errors[group] / (ends - starts)[group]
    return k / n, errs / k


def aurc(confidence: np.ndarray, correct: np.ndarray) -> float:
    """Area under the risk-coverage curve: the mean risk over k = 1..n (nan for no decisions)."""
    _, risk = risk_coverage(confidence, correct)
    return float(risk.mean()) if risk.size else float('nan')


def auroc(confidence: np.ndarray, correct: np.ndarray) -> tuple[float, str | None]:
    """(AUROC of the confidence separating right from wrong decisions, None) or (nan, reason)."""
    correct = np.asarray(correct, bool)
    if correct.size == 0:
        return float('nan'), 'no decisions'
    if correct.all():
        return float('nan'), 'undefined: every decision is right'
    if not correct.any():
        return float('nan'), 'undefined: every decision is wrong'
    # AUROC depends on the order only; ranks keep +-inf confidences usable.
    _, ranks = np.unique(np.asarray(confidence, np.float64), return_inverse=True)
    return float(roc_auc_score(correct.astype(int), ranks.ravel())), None


def selective(confidence: np.ndarray, correct: np.ndarray, max_points: int | None = MAX_POINTS) -> dict:
    """{aurc, auroc, auroc_note, risk_coverage: [{coverage, risk}] (downsampled)}."""
    cov, risk = risk_coverage(confidence, correct)
    value, note = auroc(confidence, correct)
    points = [{'coverage': float(a), 'risk': float(b)} for a, b in zip(cov, risk)]
    return {'aurc': float(risk.mean()) if risk.size else float('nan'), 'auroc': value, 'auroc_note': note,
            'risk_coverage': downsample(points, max_points)}


# --------------------------------------------------------------------------- Fig. 7
def _prefix_decisions(method: str, per_cue_scores: Sequence[np.ndarray], weights: Sequence[float]) -> list[Decisions]:
    """Decisions on the accumulated scores of cues 1..k, k = 1..P."""
    if len(per_cue_scores) != len(weights) or not per_cue_scores:
        raise ValueError('one weight per cue is needed')
    out, total = [], None
    for a, v in zip(weights, per_cue_scores):
        total = a * np.asarray(v, np.float64) if total is None else total + a * np.asarray(v, np.float64)
        out.append(decide(method, total))
    return out


def _cascade_sweep(method, per_cue_scores, weights, y, n_classes, taus=None):
    """(taus, fractions (P-1, T) of frames that used more than k cues, place-averaged rates (T,)).

    A frame goes past cue k iff every accumulated confidence C_1..C_k is < tau, i.e. iff the running
    maximum R_k = max(C_1..C_k) < tau. Its decision at tau is that of the prefix it stopped at, so
    right(tau) = right_1 + sum_k [R_k < tau] (right_{k+1} - right_k): counted per place by sorting.
    """
    y = np.asarray(y, np.int64)
    prefix = _prefix_decisions(method, per_cue_scores, weights)
    right = np.array([d.best == y for d in prefix], np.float64)            # (P, n)
    running = np.maximum.accumulate(np.array([d.confidence for d in prefix[:-1]], np.float64).reshape(-1, len(y)),
                                    axis=0)                                 # (P-1, n)
    if taus is None:
        taus = tau_sweep(running)
    taus = np.sort(np.asarray(taus, np.float64))
    p = len(prefix)
    fractions = np.array([_count_below(running[k], taus) / max(len(y), 1)
                          for k in range(p - 1)]).reshape(p - 1, len(taus))
    n_right = np.zeros((n_classes, len(taus)))
    n_place = np.zeros((n_classes, len(taus)))
    for j in range(n_classes):
        sel = y == j
        n_place[j] = sel.sum()
        n_right[j] = right[0, sel].sum()
        for k in range(p - 1):
            r, delta = running[k, sel], right[k + 1, sel] - right[k, sel]
            order = np.argsort(r, kind='stable')
            cum = np.r_[0.0, np.cumsum(delta[order])]
            n_right[j] += cum[np.searchsorted(r[order], taus, side='left')]
    return taus, fractions, _placewise(n_right, n_place)


def cascade_cost(cue_ms: Sequence[float], fractions: Sequence[float]) -> float:
    """Mean per-frame cost of the cascade: t_1 + sum_k fraction(used > k cues) * t_{k+1}."""
    cue_ms = [float(t) for t in cue_ms]
    return cue_ms[0] + sum(f * t for f, t in zip(fractions, cue_ms[1:]))


def compute_saving(cue_ms: Sequence[float] | None, fractions: Sequence[float]) -> float:
    """1 - cost(cascade) / cost(G-DAS on every frame); nan without timings (cue_ms: mean extract+classify ms per
    cue)."""
    if cue_ms is None or len(cue_ms) == 0 or not all(np.isfinite(t) for t in cue_ms):
        return float('nan')
    full = float(sum(cue_ms))
    return float(1.0 - cascade_cost(cue_ms, fractions) / full) if full > 0 else float('nan')


def cascade_curve(method: str, per_cue_scores: Sequence[np.ndarray], weights: Sequence[float], y: np.ndarray,
                  n_classes: int, taus: np.ndarray | None = None, max_points: int | None = None) -> list[dict]:
    """Fig. 7 points, tau ascending: {tau, sift_fraction, avg_class_rate}.

    `sift_fraction` is the fraction of frames that used more than the first cue (the cue is SIFT in
    the paper's setting). The sweep (default) is the distinct first-cue confidences (for more than
    two cues, every running confidence at which a frame moves on) plus 0 and +inf: tau = +inf is
    G-DAS on every frame, tau below every confidence is the first cue alone.
    """
    taus, fractions, rates = _cascade_sweep(method, per_cue_scores, weights, y, n_classes, taus)
    first = fractions[0] if len(fractions) else np.zeros(len(taus))
    points = [{'tau': float(a), 'sift_fraction': float(b), 'avg_class_rate': float(c)}
              for a, b, c in zip(taus, first, rates)]
    return downsample(points, max_points)


def _finite_tau(taus: np.ndarray, i: int) -> float:
    """taus[i], or for +inf a finite tau above every swept value (the same cascade on these frames)."""
    if np.isfinite(taus[i]):
        return float(taus[i])
    finite = taus[np.isfinite(taus)]
    top = max(float(finite.max()), 0.0) if finite.size else 0.0
    return float(max(top + 1.0, np.nextafter(top, np.inf)))


def cascade_at_gdas(method: str, per_cue_scores: Sequence[np.ndarray], weights: Sequence[float], y: np.ndarray,
                    n_classes: int, cue_ms: Sequence[float] | None = None,
                    tolerance: float = TAU_TOLERANCE) -> dict:
    """The smallest second-cue fraction whose cascade rate is within `tolerance` of G-DAS on every frame.

    Returns {tau, sift_fraction, avg_class_rate, compute_saving, gdas_avg_class_rate}; the tau is the
    smallest swept tau reaching it (a finite tau replaces +inf). compute_saving = 1 - cost(cascade) /
    cost(G-DAS), from cue_ms = mean per-frame extract + classify ms of each cue (nan without it).
    """
    taus, fractions, rates = _cascade_sweep(method, per_cue_scores, weights, y, n_classes)
    target = avg_class_rate(np.asarray(y), decide(method, accumulate(per_cue_scores, weights)).best, n_classes)
    ok = np.flatnonzero(rates >= target - tolerance - 1e-12)
    i = int(ok[0]) if ok.size else len(taus) - 1
    return {'tau': _finite_tau(taus, i), 'sift_fraction': float(fractions[0, i]),
            'avg_class_rate': float(rates[i]), 'compute_saving': compute_saving(cue_ms, fractions[:, i]),
            'gdas_avg_class_rate': float(target)}


def cascade_point(method: str, per_cue_scores: Sequence[np.ndarray], weights: Sequence[float], y: np.ndarray,
                  n_classes: int, tau: float, cue_ms: Sequence[float] | None = None) -> dict:
    """The cascade at one tau (run by `runtime.gdas.cascade`): {tau, sift_fraction, avg_class_rate, compute_saving}."""
    result, used = cascade(method, per_cue_scores, weights, float(tau))
    fractions = [float(np.mean(used > k)) for k in range(1, len(per_cue_scores))]
    return {'tau': float(tau), 'sift_fraction': fractions[0] if fractions else 0.0,
            'avg_class_rate': avg_class_rate(np.asarray(y), result.best, n_classes),
            'compute_saving': compute_saving(cue_ms, fractions)}


def cascade_oracle(method: str, per_cue_scores: Sequence[np.ndarray], weights: Sequence[float], y: np.ndarray,
                   n_classes: int, cue_ms: Sequence[float] | None = None,
                   tolerance: float = TAU_TOLERANCE) -> dict:
    """The cheapest cascade any confidence could give at the G-DAS level (`cascade_at_gdas`'s rate target).

    An ideal confidence keeps the first cue's decision where it is right and sends on only frames it
    gets wrong and G-DAS on every cue gets right, as few as reach G-DAS's rate minus `tolerance` (the
    largest place-averaged gains first). With two cues `sift_fraction` is a lower bound on the
    fraction of frames any tau, confidence or way of choosing must send on for that rate, and
    `compute_saving` the most a cascade can save (with more cues these frames are taken through every
    cue, and a cascade that stops some at a middle cue is not bounded).
    Returns {sift_fraction, avg_class_rate, compute_saving, gdas_avg_class_rate, mendable_fraction}
    (the last: the frames the first cue gets wrong and G-DAS right).
    """
    y = np.asarray(y, np.int64)
    first = decide(method, per_cue_scores[0]).best
    full = decide(method, accumulate(per_cue_scores, weights)).best
    target = avg_class_rate(y, full, n_classes)
    n_place = np.bincount(y, minlength=n_classes).astype(np.float64)
    present = int(np.count_nonzero(n_place))
    mendable = (first != y) & (full == y)
    gains = np.sort(1.0 / (present * n_place[y[mendable]]))[::-1]
    start = avg_class_rate(y, first, n_classes)
    reached = start + np.r_[0.0, np.cumsum(gains)]
    need = int(np.argmax(reached >= target - tolerance - 1e-12))
    fraction = need / max(len(y), 1)
    return {'sift_fraction': float(fraction), 'avg_class_rate': float(reached[need]),
            'compute_saving': compute_saving(cue_ms, [fraction] * (len(per_cue_scores) - 1)),
            'gdas_avg_class_rate': float(target), 'mendable_fraction': float(np.mean(mendable))}


def imageclef_score(truth: np.ndarray, answer: np.ndarray, refrain: np.ndarray | None = None) -> dict:
    """The ImageCLEF 2009 RobotVision score (the open-set protocol on IDOL2) of a sequence of answers.

    truth and answer hold place indices, -1 for a place the model does not know (an answer of -1 is
    `unknown`). Each answered frame scores +1 when right (a known place named, or `unknown` on a frame of an
    unknown place) and -0.5 otherwise (`unknown` on a known place included); a frame where `refrain` is set
    scores 0. Returns the score, the frames, the score per frame and the counts."""
    truth = np.asarray(truth, np.int64)
    answer = np.asarray(answer, np.int64)
    held = np.zeros(len(truth), bool) if refrain is None else np.asarray(refrain, bool)
    right = ~held & (answer == truth)
    wrong = ~held & (answer != truth)
    score = float(right.sum() - 0.5 * wrong.sum())
    n = int(len(truth))
    return {'score': score, 'frames': n, 'per_frame': score / n if n else None, 'right': int(right.sum()),
            'wrong': int(wrong.sum()), 'refrained': int(held.sum())}
