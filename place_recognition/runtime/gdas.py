"""G-DAS cue accumulation and the confidence cascade on score arrays (paper sections V and VI), with and
without the open-set rules: what training calibrates on and the evaluation scores with (`Cascade` decides
the same frame by frame)."""
from __future__ import annotations

from typing import Sequence

import numpy as np

from place_recognition.reliability.novelty import (
    NoveltyCalibration,
    OpenDecisions,
    ReliableCalibration,
    subset_key,
)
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
    open-set cascade (`open_cascade`) without its rules: a frame moves on while its accumulated
    confidence is below tau.
    """
    r = open_cascade(method, per_cue_scores, weights, tau)
    return Decisions(r.best, r.gaps, r.confidence, r.order), r.used


def open_cascade(method: str, per_cue_scores: Sequence[np.ndarray], weights: Sequence[float], tau: float,
                 dissim: np.ndarray | None = None, novelty: NoveltyCalibration | None = None,
                 uninformative: np.ndarray | None = None, reliable: ReliableCalibration | None = None
                 ) -> OpenDecisions:
    """The cascade with the open-set rules, on precomputed per-cue scores (equal to `Cascade` frame by frame).

    A frame moves on to cue k+1 when it is informative and either its accumulated confidence is
    below tau or its novelty over the cues so far exceeds 1. It is decided unknown when it is
    uninformative or its final novelty exceeds 1; reliable when it is not unknown and its
    confidence reaches the threshold of its method and number of cues.
    """
    p = len(per_cue_scores)
    n = np.asarray(per_cue_scores[0]).shape[0]
    bad = np.zeros(n, bool) if uninformative is None else np.asarray(uninformative, bool)
    d = None if dissim is None else np.asarray(dissim, np.float64)
    total = weights[0] * np.asarray(per_cue_scores[0], np.float64)
    used = np.ones(n, np.int64)
    result = decide(method, total)
    nov = np.full(n, np.nan)
    exceed = np.zeros(n, bool)
    triggered = np.zeros(n, bool)
    if novelty is not None and d is not None:
        nov, exceed = novelty.score(d[:, :1])
    for k in range(1, p):
        active = used == k
        unsure = result.confidence < tau
        need = active & ~bad & (unsure | exceed)
        triggered |= need & ~unsure
        if not need.any():
            break
        total = total.copy()
        total[need] += weights[k] * np.asarray(per_cue_scores[k], np.float64)[need]
        used[need] += 1
        result = decide(method, total)
        if novelty is not None and d is not None:
            computed = np.arange(p)[None, :] < used[:, None]
            nov_k, exceed_k = novelty.score(np.where(computed, d, np.nan)[need])
            nov[need], exceed[need] = nov_k, exceed_k
    unknown = bad | exceed
    subsets: list[str | None] = [None] * n
    if d is not None:
        informative = np.isfinite(d) & (np.arange(p)[None, :] < used[:, None])
        codes = informative @ (1 << np.arange(p))
        cue_names = novelty.cues if novelty is not None else [str(c) for c in range(p)]
        lookup = {int(c): subset_key([cue_names[j] for j in range(p) if int(c) >> j & 1]) or None
                  for c in np.unique(codes)}
        subsets = [lookup[int(c)] for c in codes]
    if reliable is not None:
        rel = reliable.reliable(method, result.confidence, used) & ~unknown
    else:
        rel = np.zeros(n, bool)
    return OpenDecisions(result.best, result.confidence, result.gaps, used, nov, unknown, bad, rel, triggered,
                         subsets, result.order)
