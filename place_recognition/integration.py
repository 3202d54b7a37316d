"""G-DAS cue accumulation and the confidence cascade (paper sections V and VI).

G-DAS sums the per-cue scores of one multi-class method with positive weights,
V_sum = sum_p a_p V^p (pairwise scores for OaO, which then vote), and decides on V_sum as on a
single cue; DAS is G-DAS on standard OaA. The cascade evaluates cues in order (cheapest first) and
extracts cue k+1 only when the confidence of the accumulated scores of cues 1..k is below tau.
"""
from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Callable, Sequence

import numpy as np

from .multiclass import Decisions, decide, scores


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
    which is what the evaluation needs to sweep tau without re-extracting features.
    """
    total = weights[0] * np.asarray(per_cue_scores[0], np.float64)
    used = np.ones(total.shape[0], np.int64)
    result = decide(method, total)
    for k in range(1, len(per_cue_scores)):
        need = result.confidence < tau
        if not need.any():
            break
        total = total.copy()
        total[need] += weights[k] * np.asarray(per_cue_scores[k], np.float64)[need]
        used[need] += 1
        result = decide(method, total)
    return result, used


@dataclass
class CueTiming:
    extract_ms: float
    classify_ms: float


@dataclass
class Classification:
    """What a classification says about one frame."""

    label: str
    confidence: float
    confident: bool
    ranking: list[tuple[str, float]]          # (place, gap behind the best), best first
    cues: list[str]                           # cues used, in order
    timing_ms: dict[str, CueTiming] = field(default_factory=dict)
    flags: list[str] = field(default_factory=list)   # e.g. 'sift: no interest points'
    method: str = ''
    tau: float = 0.0

    def unsure_between(self) -> list[str]:
        """Hypotheses whose gap behind the best is below tau (the best itself included)."""
        return [self.label] + [p for p, g in self.ranking[1:] if g < self.tau]

    def to_json(self) -> dict:
        return {
            'label': self.label, 'confidence': float(self.confidence), 'confident': bool(self.confident),
            'ranking': [[p, float(g)] for p, g in self.ranking], 'cues': list(self.cues),
            'unsure_between': self.unsure_between() if not self.confident else [self.label],
            'method': self.method, 'tau': float(self.tau), 'flags': list(self.flags),
            'timing_ms': {c: {'extract': t.extract_ms, 'classify': t.classify_ms} for c, t in self.timing_ms.items()},
        }


class Cascade:
    """Frame-by-frame confidence cascade over a trained `PlaceModel`.

    `run(image)` extracts the first cue, decides, and only while the confidence is below tau
    extracts and adds the next cue. `features` lets a caller supply a cue's feature computed
    elsewhere (the ROS SIFT node), and `stop_after` stops at a given cue (a fast first answer).
    """

    def __init__(self, model, method: str | None = None, tau: float | None = None):
        self.model = model
        self.method = method or model.default_method
        if hasattr(model, 'check_usable'):
            model.check_usable(self.method)     # e.g. moaa-oof on a model trained on too few frames
        self.tau = float(model.tau[self.method] if tau is None else tau)
        if np.isnan(self.tau):
            raise ValueError('tau must be a number, got nan')
        self.weights = model.weights[self.method]

    def run(self, image: np.ndarray | None, *, features: dict | None = None,
            stop_after: int | None = None,
            feature_source: Callable[[str], object] | None = None) -> Classification:
        """Classify one BGR frame (or supplied features) with the cascade."""
        model, method = self.model, self.method
        features = dict(features or {})
        total = None
        used: list[str] = []
        timing: dict[str, CueTiming] = {}
        flags: list[str] = []
        result = None
        for k, cue_model in enumerate(model.cues):
            name = cue_model.name
            t0 = time.perf_counter()
            if name in features:
                feature = features[name]
            elif feature_source is not None:
                feature = feature_source(name)
            else:
                feature = cue_model.cue.extract(image)
            t1 = time.perf_counter()
            f_oaa, f_oao = cue_model.decision([feature])
            v = scores(method, f_oaa, f_oao, cue_model.dhat_for(method))
            t2 = time.perf_counter()
            if cue_model.cue.is_empty(feature):
                flags.append(f'{name}: empty feature (no interest points)')
            timing[name] = CueTiming(1000 * (t1 - t0), 1000 * (t2 - t1))
            total = self.weights[k] * v if total is None else total + self.weights[k] * v
            used.append(name)
            result = decide(method, total)
            if result.confidence[0] >= self.tau:
                break
            if stop_after is not None and k + 1 >= stop_after:
                break
        return self._to_classification(result, used, timing, flags)

    def _to_classification(self, d: Decisions, used, timing, flags) -> Classification:
        places = self.model.places
        order = d.order[0]
        conf = float(d.confidence[0])
        return Classification(
            label=places[int(d.best[0])], confidence=conf, confident=conf >= self.tau,
            ranking=[(places[int(j)], float(d.gaps[0, j])) for j in order], cues=used,
            timing_ms=timing, flags=flags, method=self.method, tau=self.tau)
