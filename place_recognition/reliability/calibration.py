"""Everything a model knows about its own reliability: the record stored in the model (chosen at training time by
`training.calibrate`)."""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Sequence

from place_recognition.data.quality import DEFAULT_THRESHOLDS, check_thresholds
from place_recognition.reliability.gate import check_gate
from place_recognition.reliability.novelty import NoveltyCalibration, ReliableCalibration, finite_or_none
from place_recognition.reliability.temporal import DEFAULT_FPS, EvidenceModel, TransitionModel
from place_recognition.svm.multiclass import METHODS
from place_recognition.util.checks import check_fps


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
