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
class CueOutput:
    """One cue's evaluation of one frame: the discriminant value of every machine, and its cost.

    This is all the cascade needs from a cue, so a cue can be evaluated elsewhere (the ROS SIFT node)
    and its output sent back as `to_dict()` and rebuilt with `from_dict()`.
    """

    cue: str
    f_oaa: np.ndarray            # (M,) one-against-all machines
    f_oao: np.ndarray            # (M(M-1)/2,) one-against-one machines, pairs in lexicographic order
    empty: bool = False          # the feature was empty (e.g. no interest points)
    extract_ms: float = 0.0
    classify_ms: float = 0.0

    def to_dict(self) -> dict:
        """JSON-able form (floats as Python floats; exact in JSON's double precision)."""
        return {'cue': self.cue, 'f_oaa': [float(v) for v in self.f_oaa], 'f_oao': [float(v) for v in self.f_oao],
                'empty': bool(self.empty), 'extract_ms': float(self.extract_ms),
                'classify_ms': float(self.classify_ms)}

    @classmethod
    def from_dict(cls, d: dict, n_places: int) -> 'CueOutput':
        """Rebuild and check a `to_dict()` document for a model of `n_places` places (ValueError if wrong)."""
        try:
            f_oaa = np.asarray(d['f_oaa'], np.float64).reshape(-1)
            f_oao = np.asarray(d['f_oao'], np.float64).reshape(-1)
            out = cls(str(d['cue']), f_oaa, f_oao, bool(d.get('empty', False)),
                      float(d.get('extract_ms', 0.0)), float(d.get('classify_ms', 0.0)))
        except (KeyError, TypeError, ValueError) as e:
            raise ValueError(f'malformed cue output ({type(e).__name__}: {e})') from None
        pairs = n_places * (n_places - 1) // 2
        if out.f_oaa.shape != (n_places,) or out.f_oao.shape != (pairs,):
            raise ValueError(f'cue output has {out.f_oaa.size} + {out.f_oao.size} machine values, '
                             f'expected {n_places} + {pairs} for {n_places} places')
        if not (np.all(np.isfinite(out.f_oaa)) and np.all(np.isfinite(out.f_oao))):
            raise ValueError('cue output holds non-finite machine values')
        return out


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


@dataclass
class CascadeState:
    """A frame part-way through the cascade: the cue outputs so far and their accumulated scores."""

    outputs: list[CueOutput] = field(default_factory=list)
    total: np.ndarray | None = None       # accumulated scores of the method, shape (1, M) or (1, M, M)
    decisions: Decisions | None = None    # decision on `total`
    flags: list[str] = field(default_factory=list)

    @property
    def cues(self) -> list[str]:
        return [o.cue for o in self.outputs]

    @property
    def confidence(self) -> float:
        return float(self.decisions.confidence[0]) if self.decisions is not None else float('-inf')


class Cascade:
    """Frame-by-frame confidence cascade over a trained `PlaceModel`.

    `run(image)` extracts the first cue, decides, and only while the confidence is below tau
    extracts and adds the next cue. The same steps are available one by one for callers that get a
    cue's output from elsewhere (the ROS nodes): `evaluate` one cue, `advance` the state with its
    output, ask `wants_more` / `next_cue`, and read the `result`. `tau` may be changed between frames.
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

    # ------------------------------------------------------------------ steps
    def evaluate(self, cue: str, image: np.ndarray | None = None, feature=None) -> CueOutput:
        """Extract (unless `feature` is given) and classify one cue on one BGR frame."""
        cue_model = self.model.cue(cue)
        t0 = time.perf_counter()
        if feature is None:
            feature = cue_model.cue.extract(image)
        extract_ms = 1000 * (time.perf_counter() - t0)
        return cue_model.evaluate(feature, extract_ms=extract_ms)

    def begin(self) -> CascadeState:
        return CascadeState()

    def next_cue(self, state: CascadeState) -> str | None:
        """The cue the cascade would evaluate next, or None when it has none left."""
        k = len(state.outputs)
        return self.model.cues[k].name if k < len(self.model.cues) else None

    def wants_more(self, state: CascadeState) -> bool:
        """True when no cue was evaluated yet, or the confidence is below tau and a cue is left."""
        if not state.outputs:
            return True
        return self.next_cue(state) is not None and state.confidence < self.tau

    def advance(self, state: CascadeState, output: CueOutput) -> CascadeState:
        """A new state with `output` (of the cue `next_cue(state)`) accumulated (eq. 4) and decided."""
        expected = self.next_cue(state)
        if output.cue != expected:
            raise ValueError(f'cascade expected the output of cue {expected!r}, got {output.cue!r}')
        k = len(state.outputs)
        cue_model = self.model.cues[k]
        v = scores(self.method, output.f_oaa[None, :], output.f_oao[None, :], cue_model.dhat_for(self.method))
        total = self.weights[k] * v if state.total is None else state.total + self.weights[k] * v
        flags = list(state.flags)
        if output.empty:
            flags.append(f'{output.cue}: empty feature (no interest points)')
        return CascadeState(state.outputs + [output], total, decide(self.method, total), flags)

    def result(self, state: CascadeState, flags: Sequence[str] = (), tau: float | None = None) -> Classification:
        """The classification of the cues evaluated so far (plus extra `flags`, e.g. a timed-out cue).

        `tau` (default: the cascade's current one) is the threshold the frame was run with, for callers
        whose tau may have changed while the frame waited for a cue.
        """
        if state.decisions is None:
            raise ValueError('no cue was evaluated yet')
        tau = self.tau if tau is None else float(tau)
        d = state.decisions
        places = self.model.places
        conf = float(d.confidence[0])
        timing = {o.cue: CueTiming(o.extract_ms, o.classify_ms) for o in state.outputs}
        return Classification(
            label=places[int(d.best[0])], confidence=conf, confident=conf >= tau,
            ranking=[(places[int(j)], float(d.gaps[0, j])) for j in d.order[0]], cues=state.cues,
            timing_ms=timing, flags=list(state.flags) + list(flags), method=self.method, tau=tau)

    # ------------------------------------------------------------------ whole frame
    def run(self, image: np.ndarray | None, *, features: dict | None = None,
            stop_after: int | None = None,
            feature_source: Callable[[str], object] | None = None) -> Classification:
        """Classify one BGR frame (or supplied features) with the cascade."""
        features = dict(features or {})
        state = self.begin()
        while self.wants_more(state):
            name = self.next_cue(state)
            t0 = time.perf_counter()
            if name in features:
                feature = features[name]
            elif feature_source is not None:
                feature = feature_source(name)
            else:
                feature = self.model.cue(name).cue.extract(image)
            extract_ms = 1000 * (time.perf_counter() - t0)
            state = self.advance(state, self.model.cue(name).evaluate(feature, extract_ms=extract_ms))
            if stop_after is not None and len(state.outputs) >= stop_after:
                break
        return self.result(state)
