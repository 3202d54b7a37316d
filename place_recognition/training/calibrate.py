"""A model's reliability chosen on the training set's held-out frames only: novelty, `reliable`, the temporal filter
and the gate."""
from __future__ import annotations

from typing import Sequence

import numpy as np

from place_recognition.data.quality import DEFAULT_THRESHOLDS
from place_recognition.reliability.calibration import Calibration
from place_recognition.reliability.gate import choose_gate
from place_recognition.reliability.novelty import (
    DEFAULT_BOUND_CONFIDENCE,
    DEFAULT_COMBINE,
    DEFAULT_SEND_RATE,
    DEFAULT_TARGET_PRECISION,
    DEFAULT_UNKNOWN_RATE,
    calibrate_novelty,
    calibrate_reliable,
    dissimilarity,
    finite_or_none,
)
from place_recognition.reliability.temporal import (
    DEFAULT_FPS,
    DEFAULT_SMOOTHING,
    TemporalFilter,
    calibrate_evidence,
    fit_transitions,
)
from place_recognition.runtime.gdas import open_cascade
from place_recognition.svm.multiclass import METHODS


def calibrate_model(places: Sequence[str], cue_names: Sequence[str], y: np.ndarray,
                    holdout_scores: dict[str, list[np.ndarray]], holdout_similarity: np.ndarray,
                    weights: dict, taus: dict, sequence_labels: Sequence[str], sequence_times: np.ndarray,
                    holdout_times: np.ndarray, unknown_rate: float = DEFAULT_UNKNOWN_RATE,
                    target_precision: float = DEFAULT_TARGET_PRECISION, fps: float = DEFAULT_FPS,
                    smoothing: float = DEFAULT_SMOOTHING, combine: str = DEFAULT_COMBINE,
                    bound_confidence: float = DEFAULT_BOUND_CONFIDENCE,
                    send_rate: float | None = DEFAULT_SEND_RATE) -> tuple[Calibration, dict]:
    """The calibration of a model and the facts about it (stored under `training.calibration`).

    holdout_scores: method -> per-cue held-out scores (n, M) or (n, M, M); holdout_similarity: (n, P)
    largest kernel value of each held-out frame against the support vectors of the model that scored it;
    sequence_labels / sequence_times: the training sequence in drive order (for the transitions);
    holdout_times: seconds of the held-out (training) frames, in the same order as `y` (for the gate).
    """
    y = np.asarray(y, np.int64)
    dissim = dissimilarity(holdout_similarity)
    novelty = calibrate_novelty(list(cue_names), dissim, unknown_rate, combine, send_rate)
    holdout_gaps, plain = {}, {}
    for method in METHODS:
        plain[method] = r = open_cascade(method, holdout_scores[method], weights[method], taus[method], dissim,
                                         novelty)
        holdout_gaps[method] = (r.gaps, r.used)
    reliable = calibrate_reliable(plain, y, len(cue_names), target_precision, bound_confidence)
    evidence = calibrate_evidence(holdout_gaps, y, len(cue_names), novelty.holdout_exceed, len(y))
    transitions = fit_transitions(sequence_labels, sequence_times, places, smoothing)
    gates, gate_facts = {}, {}
    for method in METHODS:
        if len(cue_names) < 2:
            gates[method], gate_facts[method] = None, {'chosen': None, 'rule': 'one cue: nothing to gate'}
            continue
        first = open_cascade(method, holdout_scores[method][:1], weights[method][:1], taus[method], dissim[:, :1],
                             novelty)
        gates[method], gate_facts[method] = choose_gate(
            lambda: TemporalFilter(transitions, evidence, method), plain[method], first,
            np.asarray(holdout_times, np.float64), y, len(places))
    cal = Calibration(dict(DEFAULT_THRESHOLDS), novelty, reliable, transitions, evidence, fps, gates)
    facts = {
        'on': 'contiguous hold-out stretches of the training frames',
        'unknown_rate': float(unknown_rate), 'novelty_holdout_exceed': dict(novelty.holdout_exceed),
        'novelty_combine': novelty.combine, 'novelty_send_rate': novelty.send_rate,
        'target_precision': float(target_precision), 'reliable_bound_confidence': float(bound_confidence),
        'reliable_holdout': {m: {k: v for k, v in f.items()} for m, f in reliable.holdout.items()},
        'temporal': {'beta': evidence.beta, **transitions.facts},
        'gate': gate_facts,
    }
    return cal, finite_or_none(facts)
