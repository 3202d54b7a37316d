"""What the place node publishes, as versioned JSON documents in `std_msgs/String`, and their decoders.

This single ament_python package cannot generate ROS interfaces, so the node publishes
`std_msgs/msg/String` messages holding one JSON document each. Subscribers decode them with
`PlaceDecision.from_msg(msg)` / `PlaceSet.from_msg(msg)` (importing this module needs no ROS; only
`to_msg` imports `std_msgs`). The layout keeps vision_msgs' meaning where it has one, so moving to
`vision_msgs/Classification` on a full ROS install is a mapping, not a redesign:

* `header` is the source image's header (`stamp` as sec/nanosec, `frame_id`), as in
  vision_msgs/Classification;
* `results` is the hypothesis list, best first, each with `class_id` (the place) and `score`
  (ObjectHypothesis: higher is better). Here `score = -gap`: 0 for the best place, minus how far each
  other place is behind it in the method's scores. It is a margin, not a probability.

Everything else (confidence, the confident flag, cues used, flags, notes, latency, ...) is documented in
docs/ros2.md ("Message schema"). Strict JSON: non-finite numbers are written as null, but for `tau`, whose
infinities mean opposite things: the strings "inf" and "-inf" (`runtime.cascade.tau_to_json`).

Fields added to a version are optional, so a decoder reads documents written before them and one
written before them reads the new documents (the new field lands in its `extra`): `notes` (what was
done to the frame without weakening the decision) is read from a document without it as its flags
that are notes (`resized ...`, which such documents carried as a flag). `tau` took the strings "inf" and
"-inf" where it was null: a document with a null tau still decodes (tau None, an infinity of unknown sign),
and this package's decoders of before read the strings as the floats they name.
"""
from __future__ import annotations

import json
import math
from dataclasses import dataclass, field
from typing import Any

from place_recognition.data.framesize import is_note
from place_recognition.runtime.cascade import TAU_INFINITIES, tau_to_json
from place_recognition.wire.versioned import load_versioned

DECISION_SCHEMA = 'place_recognition/PlaceDecision'
PLACES_SCHEMA = 'place_recognition/PlaceSet'
VERSION = 1
KINDS = ('hypothesis', 'decision')


class MessageError(ValueError):
    """A document that is not a place_recognition message of a version this decoder reads."""


def _finite_or_none(x: float | None) -> float | None:
    return None if x is None or not math.isfinite(float(x)) else float(x)


def _tau_or_none(value: Any) -> float | None:
    """A tau read from a document: a number, "inf" or "-inf"; None for null (written before the strings)."""
    if value is None:
        return None
    if isinstance(value, str):
        for number, text in TAU_INFINITIES.items():
            if value == text:
                return number
        raise ValueError(f'tau must be a number, "inf", "-inf" or null, got {value!r}')
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise ValueError(f'tau must be a number, "inf", "-inf" or null, got {value!r}')
    return float(value)


def _tau_out(tau: float | None) -> float | str | None:
    return None if tau is None else tau_to_json(tau)


def _dump(doc: dict) -> str:
    return json.dumps(doc, allow_nan=False, separators=(',', ':'))


def _load(text: str, schema: str) -> dict:
    return load_versioned(text, schema, (1, VERSION), MessageError)


@dataclass
class Stamp:
    """builtin_interfaces/Time of the source image."""

    sec: int = 0
    nanosec: int = 0

    @property
    def seconds(self) -> float:
        return self.sec + self.nanosec * 1e-9

    @property
    def nanoseconds(self) -> int:
        return self.sec * 1_000_000_000 + self.nanosec


# Keys of Classification.to_dict() that PlaceDecision maps to its own fields; any other key (added by
# later features of the core) is carried in `extra` and written back unchanged.
_MAPPED = {'label', 'confidence', 'confident', 'ranking', 'cues', 'unsure_between', 'method', 'tau', 'flags',
           'notes', 'timing_ms'}


@dataclass
class PlaceDecision:
    """One hypothesis (`kind='hypothesis'`, CRFH only, at once) or decision (`kind='decision'`, final)."""

    kind: str
    stamp: Stamp
    frame_id: str
    label: str
    confidence: float | None              # the smallest gap of the other places (null if undefined)
    confident: bool                       # confidence >= tau
    ranking: list[tuple[str, float]]      # (place, gap behind the best), best first; the best has gap 0
    cues: list[str]                       # cues used, in order
    unsure_between: list[str] = field(default_factory=list)
    flags: list[str] = field(default_factory=list)   # what weakens the decision (`sift: timeout`, ...)
    method: str = ''
    tau: float | None = None              # +-inf as "inf" / "-inf"; None only from a document that had null
    latency_ms: float = 0.0               # from receiving the image to publishing this message
    timing_ms: dict = field(default_factory=dict)   # cue -> {extract, classify}
    model: str = ''                       # identity (content hash) of the model that decided
    frame: int = 0                        # the node's count of received frames (gaps = dropped frames)
    extra: dict = field(default_factory=dict)
    notes: list[str] = field(default_factory=list)   # what does not weaken it (`resized 640x480 to ...`)

    # The fields of "knowing what it does not know" (carried in `extra`; None from a core without them).
    @property
    def reliable(self) -> bool | None:
        """Right at the model's target precision (held-out calibration); None without calibration."""
        return self.extra.get('reliable')

    @property
    def unknown(self) -> bool:
        """Decided unknown: an uninformative frame or a place the model does not know."""
        return bool(self.extra.get('unknown', False))

    @property
    def uninformative(self) -> bool:
        return bool(self.extra.get('uninformative', False))

    @property
    def novelty(self) -> float | None:
        return self.extra.get('novelty')

    @property
    def best_guess(self) -> str:
        """The best known place (the label unless decided unknown)."""
        return str(self.extra.get('best_guess', self.label))

    @property
    def filtered(self) -> dict | None:
        """The temporal filter's {'label', 'posterior', 'unknown', 'reliable'} after this frame (decisions only)."""
        return self.extra.get('filtered')

    @property
    def filtered_reliable(self) -> bool | None:
        """The filtered answer is reliable (the flag to act on where a filter runs); None without a filter or a
        model without the threshold."""
        f = self.filtered or {}
        return None if f.get('reliable') is None else bool(f['reliable'])

    @property
    def filtered_unknown(self) -> bool:
        """The filter names no known place (a run of novel frames, or a stretch it cannot place)."""
        return (self.filtered or {}).get('label') == 'unknown'

    @property
    def results(self) -> list[dict]:
        """vision_msgs-style hypotheses, best first: [{'class_id': place, 'score': -gap, 'gap': gap}]."""
        return [{'class_id': p, 'score': _finite_or_none(-g), 'gap': _finite_or_none(g)} for p, g in self.ranking]

    @classmethod
    def from_classification(cls, result: Any, *, kind: str, stamp: Stamp, frame_id: str, frame: int = 0,
                            latency_ms: float = 0.0, model: str = '') -> 'PlaceDecision':
        """From a `runtime.cascade.Classification` and the source image's header."""
        if kind not in KINDS:
            raise ValueError(f'kind must be one of {KINDS}, got {kind!r}')
        d = result.to_dict()
        return cls(kind=kind, stamp=stamp, frame_id=frame_id, label=d['label'],
                   confidence=_finite_or_none(d['confidence']), confident=bool(d['confident']),
                   ranking=[(p, float(g)) for p, g in d['ranking']], cues=list(d['cues']),
                   unsure_between=list(d.get('unsure_between', [d['label']])), flags=list(d.get('flags', [])),
                   method=d.get('method', ''), tau=_tau_or_none(d.get('tau')), latency_ms=float(latency_ms),
                   timing_ms=dict(d.get('timing_ms', {})), model=model, frame=int(frame),
                   extra={k: v for k, v in d.items() if k not in _MAPPED}, notes=list(d.get('notes', [])))

    # ------------------------------------------------------------------ JSON
    def to_dict(self) -> dict:
        doc = {
            'schema': DECISION_SCHEMA, 'version': VERSION, 'kind': self.kind,
            'header': {'stamp': {'sec': int(self.stamp.sec), 'nanosec': int(self.stamp.nanosec)},
                       'frame_id': self.frame_id},
            'label': self.label, 'confidence': _finite_or_none(self.confidence), 'confident': bool(self.confident),
            'results': self.results,
            'unsure_between': list(self.unsure_between), 'cues': list(self.cues), 'flags': list(self.flags),
            'notes': list(self.notes), 'method': self.method, 'tau': _tau_out(self.tau),
            'latency_ms': float(self.latency_ms), 'timing_ms': self.timing_ms, 'model': self.model,
            'frame': int(self.frame),
        }
        for k, v in self.extra.items():
            doc.setdefault(k, v)
        return doc

    def to_json(self) -> str:
        return _dump(self.to_dict())

    @classmethod
    def from_dict(cls, doc: dict) -> 'PlaceDecision':
        try:
            header = doc['header']
            stamp = Stamp(int(header['stamp']['sec']), int(header['stamp']['nanosec']))
            ranking = [(str(r['class_id']), float(r['gap']) if r.get('gap') is not None else float('inf'))
                       for r in doc['results']]
            known = {'schema', 'version', 'kind', 'header', 'label', 'confidence', 'confident', 'results',
                     'unsure_between', 'cues', 'flags', 'notes', 'method', 'tau', 'latency_ms', 'timing_ms', 'model',
                     'frame'}
            flags = [str(f) for f in doc.get('flags', [])]
            if 'notes' in doc:
                notes = [str(n) for n in doc['notes']]
            else:                                   # written before notes: its notes are among the flags
                notes = [f for f in flags if is_note(f)]
                flags = [f for f in flags if not is_note(f)]
            return cls(kind=str(doc['kind']), stamp=stamp, frame_id=str(header.get('frame_id', '')),
                       label=str(doc['label']),
                       confidence=None if doc.get('confidence') is None else float(doc['confidence']),
                       confident=bool(doc['confident']), ranking=ranking, cues=[str(c) for c in doc['cues']],
                       unsure_between=[str(p) for p in doc.get('unsure_between', [])],
                       flags=flags, notes=notes, method=str(doc.get('method', '')),
                       tau=_tau_or_none(doc.get('tau')),
                       latency_ms=float(doc.get('latency_ms', 0.0)), timing_ms=dict(doc.get('timing_ms', {})),
                       model=str(doc.get('model', '')), frame=int(doc.get('frame', 0)),
                       extra={k: v for k, v in doc.items() if k not in known})
        except (KeyError, TypeError, ValueError, AttributeError) as e:
            raise MessageError(f'malformed {DECISION_SCHEMA} document ({type(e).__name__}: {e})') from None

    @classmethod
    def from_json(cls, text: str) -> 'PlaceDecision':
        return cls.from_dict(_load(text, DECISION_SCHEMA))

    # ------------------------------------------------------------------ ROS
    def to_msg(self):
        """A `std_msgs/msg/String` holding `to_json()`."""
        from std_msgs.msg import String
        return String(data=self.to_json())

    @classmethod
    def from_msg(cls, msg: Any) -> 'PlaceDecision':
        """From a `std_msgs/msg/String` (anything with a `.data` string) published by the place node."""
        return cls.from_json(msg.data)


def _gate_or_none(value) -> float | None:
    if value is None:
        return None
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not 0 < value <= 1:
        raise ValueError(f'temporal_gate must be a number in (0, 1] or null, got {value!r}')
    return float(value)


@dataclass
class PlaceSet:
    """What the node's model knows (`~/places`, transient-local: late subscribers get it too)."""

    places: list[str]
    model: str = ''           # model identity (content hash)
    method: str = ''
    tau: float | None = None  # +-inf as "inf" / "-inf"; None only from a document that had null
    cues: list[str] = field(default_factory=list)
    sift_connected: bool | None = None   # whether the node reaches a SIFT node (None: no SIFT cue, or not said)
    temporal_gate: float | None = None   # the node's temporal gate (None: off, see `place_recognition.gate`)

    def to_dict(self) -> dict:
        return {'schema': PLACES_SCHEMA, 'version': VERSION, 'places': list(self.places), 'model': self.model,
                'method': self.method, 'tau': _tau_out(self.tau), 'cues': list(self.cues),
                'sift_connected': self.sift_connected, 'temporal_gate': self.temporal_gate}

    def to_json(self) -> str:
        return _dump(self.to_dict())

    @classmethod
    def from_json(cls, text: str) -> 'PlaceSet':
        doc = _load(text, PLACES_SCHEMA)
        try:
            connected = doc.get('sift_connected')
            if connected is not None and not isinstance(connected, bool):
                raise ValueError(f'sift_connected must be true, false or null, got {connected!r}')
            return cls([str(p) for p in doc['places']], str(doc.get('model', '')), str(doc.get('method', '')),
                       _tau_or_none(doc.get('tau')), [str(c) for c in doc.get('cues', [])],
                       connected, _gate_or_none(doc.get('temporal_gate')))
        except (KeyError, TypeError, ValueError) as e:
            raise MessageError(f'malformed {PLACES_SCHEMA} document ({type(e).__name__}: {e})') from None

    def to_msg(self):
        from std_msgs.msg import String
        return String(data=self.to_json())

    @classmethod
    def from_msg(cls, msg: Any) -> 'PlaceSet':
        return cls.from_json(msg.data)
