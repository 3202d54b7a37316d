"""G-DAS cue accumulation and the confidence cascade on score arrays (paper sections V and VI)."""
from __future__ import annotations

from typing import Sequence

import numpy as np

from place_recognition.reliability.novelty import open_cascade
from place_recognition.svm.multiclass import Decisions, decide


def accumulate(per_cue_scores: Sequence[np.ndarray], weights: Sequence[float]) -> np.ndarray:
    """V_sum = sum_p a_p V^p (eq. 4)."""
    if len(per_cue_scores) != len(weights) or not per_cue_scores:
        raise ValueError('one weight per cue is needed')
    total = weights[0] * np.asarray(per_cue_scores[0], np.float64)
    for a, v in zip(weights[1:], per_cue_scores[1:]):
        total = total + a * np.asarray(v, np.float64)
    return total


def gdas(method: str, per_cue_scores: Sequence[np.ndarray], weights: Sequence[float]) -> Decisions:
    """Decisions of G-DAS on all cues."""
    return decide(method, accumulate(per_cue_scores, weights))


def cascade(method: str, per_cue_scores: Sequence[np.ndarray], weights: Sequence[float],
            tau: float) -> tuple[Decisions, np.ndarray]:
    """The cascade on precomputed scores of every cue: (decisions, number of cues each sample used).

    Equivalent to running it frame by frame (the scores of a cue a frame did not need are ignored),
    which is what the evaluation needs to sweep tau without re-extracting features. It is the
    open-set cascade (`openset.open_cascade`) without its rules: a frame moves on while its
    accumulated confidence is below tau.
    """
    r = open_cascade(method, per_cue_scores, weights, tau)
    return Decisions(r.best, r.gaps, r.confidence, r.order), r.used
