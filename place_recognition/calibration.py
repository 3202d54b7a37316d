"""Everything a model knows about its own reliability, chosen on the training set's held-out frames only.

`Calibration` bundles the image-quality thresholds (`quality`), the novelty calibration (`openset`),
the reliable thresholds (`openset`), the temporal filter's transition and likelihood models
(`temporal`) and the temporal gate of each method (`gate`). It is stored in `model.json` under
`calibration` (plain JSON). A model saved before these existed has none: its frames are still
checked for image quality (fixed thresholds), but `novelty` and `reliable` report as not calibrated
(null) and temporal filtering is refused; one saved before the gate has it off.

`calibrate_model` is what training calls: it works on the out-of-fold values of the contiguous
hold-out stretches (the frames of one stretch scored by a model trained on the others), which
behave like a new pass through the building (see `training.py`), never on any test set.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Sequence

import numpy as np

from .gate import check_gate, choose_gate
from .multiclass import METHODS
from .openset import (DEFAULT_TARGET_PRECISION, DEFAULT_UNKNOWN_RATE, NoveltyCalibration, ReliableCalibration,
                      calibrate_novelty, calibrate_reliable, dissimilarity, finite_or_none, open_cascade)
from .quality import DEFAULT_THRESHOLDS, check_thresholds
from .temporal import (DEFAULT_FPS, DEFAULT_SMOOTHING, EvidenceModel, TemporalFilter, TransitionModel,
                       calibrate_evidence, check_fps, fit_transitions)


@dataclass
class Calibration:
    quality: dict = field(default_factory=lambda: dict(DEFAULT_THRESHOLDS))
    novelty: NoveltyCalibration | None = None
    reliable: ReliableCalibration | None = None
    transitions: TransitionModel | None = None
    evidence: EvidenceModel | None = None
    fps: float = DEFAULT_FPS
    gate: dict[str, float | None] = field(default_factory=dict)   # method -> temporal gate (None: off)

    def to_dict(self) -> dict:
        out = {'quality': dict(self.quality), 'fps': float(self.fps)}
        if self.novelty is not None:
            out['novelty'] = self.novelty.to_dict()
        if self.reliable is not None:
            out['reliable'] = self.reliable.to_dict()
        if self.transitions is not None and self.evidence is not None:
            out['temporal'] = {'transitions': self.transitions.to_dict(), 'evidence': self.evidence.to_dict(),
                               'gate': {m: self.gate.get(m) for m in METHODS}}
        return finite_or_none(out)

    @classmethod
    def from_dict(cls, d: dict | None, places: Sequence[str], cues: Sequence[str]) -> 'Calibration':
        """Rebuild and check a `to_dict()` document (ValueError naming the problem); None: not calibrated."""
        if d is None:
            return cls()
        if not isinstance(d, dict):
            raise ValueError('calibration must be an object')
        try:
            fps = float(d.get('fps', DEFAULT_FPS))
        except (TypeError, ValueError):
            raise ValueError(f"calibration fps must be a number, got {d.get('fps')!r}") from None
        fps = check_fps(fps, 'calibration fps')
        out = cls(check_thresholds(d.get('quality')), fps=fps)
        if 'novelty' in d:
            out.novelty = NoveltyCalibration.from_dict(d['novelty'], cues)
        if 'reliable' in d:
            out.reliable = ReliableCalibration.from_dict(d['reliable'], len(cues))
        if 'temporal' in d:
            t = d['temporal']
            if not isinstance(t, dict) or 'transitions' not in t or 'evidence' not in t:
                raise ValueError('temporal calibration needs transitions and evidence')
            out.transitions = TransitionModel.from_dict(t['transitions'], places)
            out.evidence = EvidenceModel.from_dict(t['evidence'], len(cues))
            gates = t.get('gate', {})           # a model saved before the gate existed: off
            if not isinstance(gates, dict):
                raise ValueError('temporal gate must be an object of method -> threshold')
            out.gate = {m: check_gate(gates.get(m)) for m in METHODS}
        return out

    @property
    def temporal(self) -> bool:
        return self.transitions is not None and self.evidence is not None


def calibrate_model(places: Sequence[str], cue_names: Sequence[str], y: np.ndarray,
                    holdout_scores: dict[str, list[np.ndarray]], holdout_similarity: np.ndarray,
                    weights: dict, taus: dict, sequence_labels: Sequence[str], sequence_times: np.ndarray,
                    holdout_times: np.ndarray, unknown_rate: float = DEFAULT_UNKNOWN_RATE,
                    target_precision: float = DEFAULT_TARGET_PRECISION, fps: float = DEFAULT_FPS,
                    smoothing: float = DEFAULT_SMOOTHING) -> tuple[Calibration, dict]:
    """The calibration of a model and the facts about it (stored under `training.calibration`).

    holdout_scores: method -> per-cue held-out scores (n, M) or (n, M, M); holdout_similarity: (n, P)
    largest kernel value of each held-out frame against the support vectors of the model that scored it;
    sequence_labels / sequence_times: the training sequence in drive order (for the transitions);
    holdout_times: seconds of the held-out (training) frames, in the same order as `y` (for the gate).
    """
    y = np.asarray(y, np.int64)
    dissim = dissimilarity(holdout_similarity)
    novelty = calibrate_novelty(list(cue_names), dissim, unknown_rate)
    reliable = calibrate_reliable(holdout_scores, weights, taus, y, dissim, novelty, target_precision)
    holdout_gaps, plain = {}, {}
    for method in METHODS:
        plain[method] = r = open_cascade(method, holdout_scores[method], weights[method], taus[method], dissim,
                                         novelty)
        holdout_gaps[method] = (r.gaps, r.used)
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
        'target_precision': float(target_precision),
        'reliable_holdout': {m: {k: v for k, v in f.items()} for m, f in reliable.holdout.items()},
        'temporal': {'beta': evidence.beta, **transitions.facts},
        'gate': gate_facts,
    }
    return cal, finite_or_none(facts)
