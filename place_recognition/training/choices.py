"""Choices made on held-out decisions: the G-DAS weights and the default tau."""
from __future__ import annotations

from typing import Sequence

import numpy as np

from place_recognition.runtime.gdas import accumulate, cascade
from place_recognition.svm.multiclass import decide
from place_recognition.svm.rates import avg_class_rate, place_rate_se

WEIGHT_GRID = tuple(float(2.0 ** k) for k in np.arange(-4, 4.5, 0.5))


TAU_TOLERANCE = 0.005


ERROR_COVERAGE = 0.8      # the default tau sends at least this share of the first cue's hold-out errors on ...


MIN_ERRORS = 10           # ... when it makes at least this many (fewer say too little about its confidence)


def choose_weights(method: str, per_cue: Sequence[np.ndarray], y: np.ndarray, n_classes: int,
                   reference: Sequence[float] | None = None) -> list[float]:
    """G-DAS weights: a_1 = 1, then each a_p over WEIGHT_GRID (greedy), by the one-standard-error rule.

    The hold-out rate is an estimate from a few hundred frames, with a standard error of a few points,
    and it is flat over a wide range of weights; its maximum is then mostly noise (on a simulated run it
    picked a_2 = 16 where equal weights generalise to other lighting far better). So among the weights
    whose hold-out rate is within one standard error of the best one (Breiman's rule), the one nearest
    the reference (|log(a / reference)| smallest) is chosen: equal weighting (1) by default, for an update
    the weights that keep each cue's say in the sum (`fit.reference_weights`). With a perfect best rate the
    error is 0 and only the best weights qualify.
    """
    weights = [1.0]
    for p in range(1, len(per_cue)):
        ref = 1.0 if reference is None else float(reference[p])
        preds = [decide(method, accumulate(per_cue[:p + 1], weights + [a])).best for a in WEIGHT_GRID]
        rates = np.array([avg_class_rate(y, pred, n_classes) for pred in preds])
        top = int(np.argmax(rates))
        tolerance = place_rate_se(y, preds[top], n_classes) + 1e-12
        eligible = [a for a, r in zip(WEIGHT_GRID, rates) if r >= rates[top] - tolerance]
        weights.append(min(eligible, key=lambda a: (abs(np.log(a / ref)), -a)))
    return weights


def choose_tau(method: str, per_cue: Sequence[np.ndarray], weights: Sequence[float], y: np.ndarray,
               n_classes: int) -> tuple[float, dict]:
    """Default tau by the rule in the module docstring; returns (tau, facts about the choice).

    With two or more cues tau is the larger of (a) the smallest tau whose hold-out cascade rate is within
    TAU_TOLERANCE of hold-out G-DAS and (b), when the first cue makes at least MIN_ERRORS hold-out errors,
    the tau below which ERROR_COVERAGE of those errors' confidences lie (so that many of the first cue's
    mistakes get the second cue). (a) alone trusts the hold-out gain of G-DAS over the first cue, which on
    a single training drive can be a point or two (it was on the simulated office, where G-DAS gains 4-8
    points on new runs) and then sends almost nothing to the second cue; (b) needs only the first cue.
    """
    first = decide(method, weights[0] * np.asarray(per_cue[0], np.float64))
    wrong = first.confidence[(first.best != y) & np.isfinite(first.confidence)]
    if len(per_cue) == 1:
        tau = float(np.percentile(wrong, 90)) if len(wrong) else 0.0
        return tau, {'rule': '90th percentile of hold-out confidence of errors', 'holdout_errors': int(len(wrong))}
    target = avg_class_rate(y, decide(method, accumulate(per_cue, weights)).best, n_classes)
    # cascade() sends on the frames with confidence < tau: the smallest confidence sends none, and
    # just above each confidence sends that frame and all less confident ones.
    conf = np.unique(first.confidence[np.isfinite(first.confidence)])
    candidates = np.concatenate([conf[:1], np.nextafter(conf, np.inf)]) if len(conf) else np.zeros(1)
    tau_gdas = None
    for tau in candidates:
        result, used = cascade(method, per_cue, weights, float(tau))
        if avg_class_rate(y, result.best, n_classes) >= target - TAU_TOLERANCE:
            tau_gdas = float(tau)
            break
    if tau_gdas is None:
        raise AssertionError('unreachable: tau above every confidence reproduces G-DAS')
    tau_errors = (float(np.nextafter(np.percentile(wrong, 100 * ERROR_COVERAGE), np.inf))
                  if len(wrong) >= MIN_ERRORS else None)
    tau = tau_gdas if tau_errors is None else max(tau_gdas, tau_errors)
    result, used = cascade(method, per_cue, weights, tau)
    return tau, {
        'rule': (f'larger of: smallest tau with hold-out cascade rate within {100 * TAU_TOLERANCE:g} points of '
                 f'hold-out G-DAS; tau sending {100 * ERROR_COVERAGE:g} % of the first cue\'s hold-out errors on '
                 f'(when it makes at least {MIN_ERRORS})'),
        'tau_gdas_rule': tau_gdas, 'tau_error_rule': tau_errors, 'holdout_first_cue_errors': int(len(wrong)),
        'holdout_gdas_avg_class_rate': target,
        'holdout_cascade_avg_class_rate': avg_class_rate(y, result.best, n_classes),
        'holdout_second_cue_fraction': float(np.mean(used > 1))}
