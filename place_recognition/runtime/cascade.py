"""The confidence cascade frame by frame: the first cue on every frame, the costly one only when unsure, G-DAS and the
open-set rules."""
from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from typing import Callable, Sequence

import numpy as np

from place_recognition.cues.output import CueOutput, CueTiming
from place_recognition.data.framesize import RESIZED, conform, is_note
from place_recognition.data.quality import assess
from place_recognition.reliability.novelty import UNKNOWN, dissimilarity, subset_key
from place_recognition.svm.multiclass import Decisions, decide, scores
from place_recognition.util.checks import InvalidOption


def check_tau(tau) -> float:
    """tau as a float: any number, +inf (every informative frame gets every cue) and -inf (only novel frames
    get the next cue) included; an `InvalidOption` for NaN or a value that is no number."""
    try:
        value = float(tau)
    except (TypeError, ValueError):
        raise InvalidOption('tau', f'must be a number, got {tau!r}') from None
    if np.isnan(value):
        raise InvalidOption('tau', 'must be a number, got nan')
    return value


TAU_INFINITIES = {math.inf: 'inf', -math.inf: '-inf'}


def tau_to_json(tau: float) -> float | str:
    """tau as strict JSON: its number, or the string 'inf' / '-inf' for an infinity (every informative frame
    gets the next cue / only novel frames do), which JSON has no number for and `null` would not tell apart."""
    value = float(tau)
    return TAU_INFINITIES.get(value, value)


def resolve_tau(model, method: str, tau: float | None = None) -> float:
    """The tau a cascade of `method` runs at: `tau`, or the model's for the method when it is None (checked)."""
    return check_tau(model.tau[method] if tau is None else tau)


@dataclass
class Classification:
    """What a classification says about one frame.

    `label` is the decided place, or 'unknown' when the frame is uninformative or novel (its best
    known place is then `best_guess`, first in `ranking`). `novelty` and `reliable` are None when
    the model has no calibration (saved before they existed); `filtered` is set by a
    `temporal.TemporalFilter`. `flags` say why a decision is weaker than it looks; `notes` say what was
    done to the frame without weakening its decision (`resized ...` to the training width).
    """

    label: str
    confidence: float
    confident: bool
    ranking: list[tuple[str, float]]          # (place, gap behind the best), best first
    cues: list[str]                           # cues used, in order
    timing_ms: dict[str, CueTiming] = field(default_factory=dict)
    flags: list[str] = field(default_factory=list)   # what weakens the decision, e.g. 'sift: timeout'
    method: str = ''
    tau: float = 0.0
    uninformative: bool = False               # too little image content (see `quality`)
    unknown: bool = False                     # decided unknown: uninformative or novel (`NoveltyCalibration.score`)
    novelty: float | None = None              # 0 typical known-place frame, > 1 beyond the threshold (see `openset`)
    reliable: bool | None = None              # confidence reaches the model's target-precision threshold
    quality: dict | None = None               # image statistics and uninformative reasons
    novelty_cues: str | None = None           # the cues the novelty was computed on, e.g. 'crfh+sift'
    filtered: dict | None = None              # {'label', 'posterior'} of the temporal filter
    notes: list[str] = field(default_factory=list)   # what does not weaken it, e.g. 'resized 640x480 to ...'

    @property
    def best_guess(self) -> str:
        """The best known place (equal to `label` unless the frame was decided unknown)."""
        return self.ranking[0][0] if self.ranking else self.label

    def unsure_between(self) -> list[str]:
        """Hypotheses whose gap behind the best is below tau (the best itself included)."""
        return [self.best_guess] + [p for p, g in self.ranking[1:] if g < self.tau]

    def to_dict(self) -> dict:
        out = {
            'label': self.label, 'confidence': float(self.confidence), 'confident': bool(self.confident),
            'ranking': [[p, float(g)] for p, g in self.ranking], 'cues': list(self.cues),
            'unsure_between': self.unsure_between() if not self.confident else [self.label],
            'method': self.method, 'tau': tau_to_json(self.tau), 'flags': list(self.flags),
            'notes': list(self.notes),
            'timing_ms': {c: {'extract': t.extract_ms, 'classify': t.classify_ms} for c, t in self.timing_ms.items()},
            'best_guess': self.best_guess, 'uninformative': bool(self.uninformative), 'unknown': bool(self.unknown),
            'novelty': None if self.novelty is None or not np.isfinite(self.novelty) else float(self.novelty),
            'reliable': None if self.reliable is None else bool(self.reliable),
            'quality': None if self.quality is None else dict(self.quality),
        }
        if self.filtered is not None:
            out['filtered'] = dict(self.filtered)
        return out


@dataclass
class CascadeState:
    """A frame part-way through the cascade: the cue outputs so far and their accumulated scores."""

    outputs: list[CueOutput] = field(default_factory=list)
    total: np.ndarray | None = None       # accumulated scores of the method, shape (1, M) or (1, M, M)
    decisions: Decisions | None = None    # decision on `total`
    flags: list[str] = field(default_factory=list)
    uninformative: bool = False           # the first cue's image was uninformative: stop, decide unknown
    quality: dict | None = None
    novelty: float | None = None          # normalised novelty over the informative cues so far
    novelty_cues: str | None = None
    exceeded: bool = False                # novelty > 1
    notes: list[str] = field(default_factory=list)   # e.g. the frame was resized (`Classification.notes`)

    @property
    def cues(self) -> list[str]:
        return [o.cue for o in self.outputs]

    @property
    def confidence(self) -> float:
        return float(self.decisions.confidence[0]) if self.decisions is not None else float('-inf')


class Cascade:
    """Frame-by-frame confidence cascade of one method over a trained `PlaceModel`.

    `run(image)` extracts the first cue, decides, and only while the confidence is below `tau` (or the
    frame looks novel) extracts and adds the next cue. The same steps are available one by one for
    callers that get a cue's output from elsewhere (the streaming cascade, `runtime.streaming`):
    `evaluate` one cue, `advance` the state with its output, ask `wants_more` / `next_cue`, and read the
    `result`; the steps take the tau the frame runs at (a stream changes `tau` between frames, and a frame
    keeps the one it was submitted with). `tau` is the model's for the method by default (`resolve_tau`).
    `open_set=False` turns the novelty rules off (the paper's cascade, plus the image-quality check unless
    `check_quality=False`).
    """

    def __init__(self, model, method: str | None = None, tau: float | None = None, *,
                 open_set: bool = True, check_quality: bool = True):
        self.model = model
        self.method = model.check_usable(method or model.default_method)   # e.g. moaa-oof on too few frames
        self._tau = resolve_tau(model, self.method, tau)
        self.weights = model.weights[self.method]
        self.calibration = model.calibration
        self.novelty = self.calibration.novelty if open_set else None
        self.reliable = self.calibration.reliable
        self.check_quality = check_quality

    @property
    def tau(self) -> float:
        """The threshold `run` decides a whole frame with, and the one a stream over this cascade submits its
        frames at (`StreamingCascade.tau` sets it); checked when set (`check_tau`)."""
        return self._tau

    @tau.setter
    def tau(self, value: float) -> None:
        self._tau = check_tau(value)

    # ------------------------------------------------------------------ steps
    def _quality(self, image) -> dict | None:
        if not self.check_quality or image is None:
            return None
        return assess(image, self.calibration.quality).to_dict()

    def conform(self, image: np.ndarray | None) -> tuple[np.ndarray | None, str | None]:
        """(frame, remark): the frame at the training frames' width (`framesize.conform`); None if unchanged."""
        return conform(image, self.model.frame_size)

    def prepare(self, image: np.ndarray | None) -> tuple[np.ndarray | None, CascadeState]:
        """(frame, state): the frame conformed to the training width and a new state that carries what
        `conform` said, as a note (`resized ...`) or a flag (`not resized: ...`)."""
        image, remark = self.conform(image)
        state = self.begin()
        if remark:
            (state.notes if is_note(remark) else state.flags).append(remark)
        return image, state

    @staticmethod
    def explained(error: ValueError, state: CascadeState) -> ValueError:
        """The error of an unusable frame, saying how the frame was resized where it was (the size a cue names
        is the resized one, not the one the camera sent)."""
        resized = next((n for n in state.notes if n.startswith(RESIZED)), None)
        return error if resized is None else ValueError(f'{error}; the frame was {resized}')

    def evaluate(self, cue: str, image: np.ndarray | None = None, feature=None) -> CueOutput:
        """Extract (unless `feature` is given) and classify one cue on one BGR frame.

        For the first cue with an image, the image statistics (`quality`) are computed too and timed
        with the extraction: they decide whether the frame is uninformative.
        """
        cue_model = self.model.cue(cue)
        t0 = time.perf_counter()
        quality = self._quality(image) if cue == self.model.cues[0].name else None
        if feature is None:
            feature = cue_model.cue.extract(image)
        extract_ms = 1000 * (time.perf_counter() - t0)
        out = cue_model.evaluate(feature, extract_ms=extract_ms)
        out.quality = quality
        return out

    def begin(self) -> CascadeState:
        return CascadeState()

    def next_cue(self, state: CascadeState) -> str | None:
        """The cue the cascade would evaluate next, or None when it has none left."""
        k = len(state.outputs)
        return self.model.cues[k].name if k < len(self.model.cues) else None

    def wants_more(self, state: CascadeState, tau: float) -> bool:
        """True when no cue was evaluated yet, or a cue is left for an informative frame whose
        confidence is below `tau` or whose novelty exceeds the threshold."""
        if not state.outputs:
            return True
        if state.uninformative or self.next_cue(state) is None:
            return False
        return state.confidence < tau or state.exceeded

    def _novelty(self, outputs: Sequence[CueOutput]) -> tuple[float | None, str | None, bool]:
        if self.novelty is None:
            return None, None, False
        d = np.array([[dissimilarity(o.similarity) if o.similarity is not None and not o.empty else np.nan
                       for o in outputs]])
        novelty, exceeded = self.novelty.score(d)
        used = [o.cue for o, v in zip(outputs, d[0]) if np.isfinite(v)]
        return float(novelty[0]), (subset_key(used) if used else None), bool(exceeded[0])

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
        quality, uninformative = state.quality, state.uninformative
        if k == 0 and output.quality is not None:
            quality = dict(output.quality)
            uninformative = bool(quality.get('reasons'))
            if uninformative:
                flags.append('uninformative: ' + ', '.join(quality['reasons']))
        outputs = state.outputs + [output]
        novelty, novelty_cues, exceeded = self._novelty(outputs)
        return CascadeState(outputs, total, decide(self.method, total), flags, uninformative, quality,
                            novelty, novelty_cues, exceeded, list(state.notes))

    def result(self, state: CascadeState, tau: float, flags: Sequence[str] = ()) -> Classification:
        """The classification of the cues evaluated so far at the threshold `tau` the frame was run with
        (plus extra `flags`, e.g. a timed-out cue)."""
        if state.decisions is None:
            raise ValueError('no cue was evaluated yet')
        d = state.decisions
        places = self.model.places
        conf = float(d.confidence[0])
        timing = {o.cue: CueTiming(o.extract_ms, o.classify_ms) for o in state.outputs}
        unknown = state.uninformative or state.exceeded
        best = places[int(d.best[0])]
        reliable = None
        if self.reliable is not None:
            reliable = bool(not unknown and conf >= self.reliable.thresholds[self.method][len(state.outputs) - 1])
        return Classification(
            label=UNKNOWN if unknown else best, confidence=conf, confident=bool(conf >= tau and not unknown),
            ranking=[(places[int(j)], float(d.gaps[0, j])) for j in d.order[0]], cues=state.cues,
            timing_ms=timing, flags=list(state.flags) + list(flags), method=self.method, tau=tau,
            uninformative=state.uninformative, unknown=unknown, novelty=state.novelty, reliable=reliable,
            quality=state.quality, novelty_cues=state.novelty_cues, notes=list(state.notes))

    # ------------------------------------------------------------------ whole frame
    def run(self, image: np.ndarray | None, *, features: dict | None = None,
            stop_after: int | None = None,
            feature_source: Callable[[str], object] | None = None,
            gate: Callable[[CascadeState], str | None] | None = None) -> Classification:
        """Classify one BGR frame at `tau` with the steps above: each cue is `evaluate`d on the frame, or on
        its feature when `features` holds it or `feature_source(cue)` gives it.

        `gate(state)`, asked before each further cue, may return a flag to stop there instead (the
        temporal gate, `gate.TemporalGate.flag`)."""
        features = dict(features or {})
        image, state = self.prepare(image)
        while self.wants_more(state, self.tau):
            if gate is not None and state.outputs:
                flag = gate(state)
                if flag:
                    state.flags.append(flag)
                    break
            name = self.next_cue(state)
            if name in features:
                feature = features[name]
            elif feature_source is not None:
                feature = feature_source(name)
            else:
                feature = None
            try:
                output = self.evaluate(name, image, feature)
            except ValueError as e:
                raise self.explained(e, state) from None
            state = self.advance(state, output)
            if stop_after is not None and len(state.outputs) >= stop_after:
                break
        return self.result(state, self.tau)
