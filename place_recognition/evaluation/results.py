"""The full result of a test set, assembled from the pure metrics and the open-set evaluation."""
from __future__ import annotations

from typing import Sequence

import numpy as np

from place_recognition.evaluation.metrics import (
    MAX_POINTS,
    cascade_at_gdas,
    cascade_curve,
    cascade_oracle,
    cascade_point,
    confidence_curve,
    confusion_matrix,
    overall_accuracy,
    per_place_rate,
    selective,
)
from place_recognition.runtime.gdas import accumulate
from place_recognition.svm.multiclass import METHODS, Decisions, decide
from place_recognition.svm.rates import avg_class_rate
from place_recognition.util.jsonio import jsonable


# --------------------------------------------------------------------------- a whole test set
def _timing(values: dict, cue: str, fn) -> float:
    v = np.asarray(values.get(cue, []), np.float64)
    return float(fn(v)) if v.size else float('nan')


def _hard(y: np.ndarray, best: np.ndarray, m: int) -> dict:
    return {'avg_class_rate': avg_class_rate(y, best, m), 'accuracy': overall_accuracy(y, best),
            'per_place_rate': per_place_rate(y, best, m), 'confusion': confusion_matrix(y, best, m)}


def _confidence_block(d: Decisions, y: np.ndarray, m: int, cue: str) -> dict:
    out = {'cue': cue, 'curve': confidence_curve(d, y, m)}
    out.update(selective(d.confidence, d.best == y))
    return out


def nothing_to_rate(n_test: int, test_labels: Sequence[str], places: Sequence[str]) -> str:
    """The one-line reason a test set gives no rated frame."""
    if n_test == 0:
        return 'the test set has no frames: nothing to rate'
    return (f"none of the {n_test} test frames is of a place the model knows: nothing to rate "
            f"(test labels {', '.join(test_labels)}; model places {', '.join(places)})")


def frames_in_training(model, digests: Sequence[str] | None) -> int | None:
    """How many of these frames (by `dataset.image_digest`) are training frames of the model; None if unknown."""
    trained = (getattr(model, 'training', None) or {}).get('frame_digests')
    if trained is None or not digests:
        return None
    trained = set(trained)
    return int(sum(d in trained for d in digests))


def evaluate_scored(model, scored, peers: dict | None = None, meta: dict | None = None,
                    unknown_scored=None, temporal: bool = False) -> dict:
    """The full JSON-able evaluation of a scored test set (see the module docstring and README).

    Keys: places, cue_names, default_method, weights, tau, n_test, n_known, n_unknown_label,
    unknown_labels, test_frames_per_place, test_places (places with test frames),
    methods_unusable (method -> reason, from training), empty_feature_fraction,
    methods.<cue|gdas>.<method>: {avg_class_rate, accuracy, per_place_rate, confusion},
    cascade.<method>: {curve, at_gdas, at_model_tau, oracle, crfh_avg_class_rate, gdas_avg_class_rate} (2+ cues),
    confidence.<method> (first cue) and confidence_gdas.<method> (2+ cues):
    {cue, curve, aurc, auroc, auroc_note, risk_coverage}, timing_ms / timing_ms_mean:
    {<cue>_extract, <cue>_classify}, peers (passed through), meta (passed through, plus
    test_frames_in_training: rated test frames identical to training frames, None for a model
    without frame digests), open_set, reliable and (with `temporal`) temporal: see
    `evaluation.openset` (`unknown_scored`: the scored frames of places the model must not know).
    """
    places = list(model.places)
    m = len(places)
    cues = list(model.cue_names)
    known = np.asarray(scored.y) >= 0
    if not known.any():
        raise ValueError(nothing_to_rate(len(scored.y), sorted(set(scored.labels)), places))
    y = np.asarray(scored.y, np.int64)[known]
    labels = np.asarray(scored.labels, dtype=object)
    unknown = {}
    for label in labels[~known]:
        unknown[str(label)] = unknown.get(str(label), 0) + 1
    default_method = getattr(model, 'default_method', None)

    timing_ms, timing_mean = {}, {}
    for c in cues:
        for kind, values in (('extract', scored.extract_ms), ('classify', scored.classify_ms)):
            timing_ms[f'{c}_{kind}'] = _timing(values, c, np.median)
            timing_mean[f'{c}_{kind}'] = _timing(values, c, np.mean)
    cue_ms = [timing_mean[f'{c}_extract'] + timing_mean[f'{c}_classify'] for c in cues]

    result = {
        'places': places, 'cue_names': cues, 'default_method': default_method,
        'weights': {k: list(v) for k, v in model.weights.items()},
        'tau': dict(model.tau),
        'n_test': int(len(scored.y)), 'n_known': int(known.sum()), 'n_unknown_label': int((~known).sum()),
        'unknown_labels': unknown,
        'test_frames_per_place': {p: int(np.sum(y == j)) for j, p in enumerate(places)},
        'test_places': [p for j, p in enumerate(places) if np.any(y == j)],
        'methods_unusable': dict(getattr(model, 'methods_unusable', {}) or {}),
        'empty_feature_fraction': {c: (float(np.mean(np.asarray(scored.empty[c])[known])) if c in scored.empty
                                       and known.any() else float('nan')) for c in cues},
        'methods': {c: {} for c in cues + (['gdas'] if len(cues) > 1 else [])},
        'cascade': {}, 'confidence': {}, 'confidence_gdas': {},
        'timing_ms': timing_ms, 'timing_ms_mean': timing_mean,
        'peers': dict(peers or {}),
    }
    result['meta'] = dict(meta or {})
    digests = list(getattr(scored, 'digests', None) or [])
    rated = [d for d, k in zip(digests, known) if k] if len(digests) == len(known) else None
    result['meta']['test_frames_in_training'] = frames_in_training(model, rated)
    for method in METHODS:
        per_cue = [v[known] for v in scored.per_cue(method)]
        weights = list(model.weights[method])
        single = [decide(method, v) for v in per_cue]
        for c, d in zip(cues, single):
            result['methods'][c][method] = _hard(y, d.best, m)
        result['confidence'][method] = _confidence_block(single[0], y, m, cues[0])
        if len(cues) > 1:
            g = decide(method, accumulate(per_cue, weights))
            result['methods']['gdas'][method] = _hard(y, g.best, m)
            result['confidence_gdas'][method] = _confidence_block(g, y, m, 'gdas')
            result['cascade'][method] = {
                'curve': cascade_curve(method, per_cue, weights, y, m, max_points=MAX_POINTS),
                'at_gdas': cascade_at_gdas(method, per_cue, weights, y, m, cue_ms),
                'at_model_tau': cascade_point(method, per_cue, weights, y, m, model.tau[method], cue_ms),
                'oracle': cascade_oracle(method, per_cue, weights, y, m, cue_ms),
                'crfh_avg_class_rate': result['methods'][cues[0]][method]['avg_class_rate'],
                'gdas_avg_class_rate': result['methods']['gdas'][method]['avg_class_rate'],
            }
    from place_recognition.evaluation.openset import open_set_metrics, reliable_metrics, temporal_metrics
    result['open_set'] = open_set_metrics(model, scored, unknown_scored)
    result['reliable'] = reliable_metrics(model, scored, unknown_scored=unknown_scored)
    if temporal:
        result['temporal'] = temporal_metrics(model, scored, unknown_scored, cue_ms=cue_ms)
    return jsonable(result)
