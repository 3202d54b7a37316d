"""The confidence cascade over a stream of frames, its costly cue asked asynchronously: one engine for
`place_node` (the costly cue from `sift_node`) and for every offline path (`run`: the cue answered inline).

ROS-free and not thread-safe (the node calls it under its lock). Per frame, in arrival order:

* `prepare(image)` runs the first cue (no engine state: the node runs it outside its lock) and
  `submit(prepared, stamp)` enters the frame. The `Update` it returns holds the hypothesis (the first
  cue's result, published at once) and, when the cascade wants a remote cue, the `Request` to send.
* `answer(request_id, output)` (or `failure=`) goes on with a reply; `expire(now)` decides every frame
  whose reply is overdue by the cues so far, flagged `<cue>: timeout`.
* Decisions are released in frame order (`Update.decisions`). Releasing a decision folds it into the
  temporal filter and notes it with the temporal gate. A frame stamped before the decision released
  last restarts the filter and the gate (its last check and place too), counted in `stats`.

Deterministic: a frame's decision depends only on the frames before it and their decisions, never on
when a reply arrived (timeouts, a full `max_pending`, an unreachable or absent peer aside, which are
flagged). The only thing the earlier decisions change is the temporal gate (the filter's prior and the
gate's last check), so a frame the gate could stop is **held** until every earlier frame is released
and only then gated or sent: its request leaves one reply later than it could (while frames come
faster than replies, about one costly-cue round trip per held frame), and a costly cue is never
computed for a frame the gate then stops. Frames the gate cannot stop (gate off, no filter, tau
+inf, novel or uninformative first cue) are never held; their gate check is recorded in frame order
at release.

A peer that stops answering (a killed SIFT node whose DDS endpoints linger until their lease ends)
is **absent** after `absent_after` timeouts in a row: frames that want it are then decided at once
by the cues so far, flagged `<cue>: absent`, so later confident frames are not held behind requests
that will time out. While absent one frame's request every `probe_period` seconds is sent as a
probe (its frame is decided at once all the same); any reply, a late one too (a peer slower than the
timeout is there all the same), or `peer_back()` (the node saw a new peer), ends the absence.
"""
from __future__ import annotations

import itertools
import math
import time
from collections.abc import Callable, Collection, Iterator
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from place_recognition.cues.output import CueOutput
from place_recognition.reliability.gate import TemporalGate, check_gate
from place_recognition.reliability.temporal import TemporalFilter
from place_recognition.runtime.cascade import Cascade, CascadeState, Classification, check_tau
from place_recognition.util.checks import InvalidOption

DEFAULT_TIMEOUT = 0.5          # s to wait for a reply
DEFAULT_MAX_PENDING = 8
DEFAULT_ABSENT_AFTER = 3       # timeouts in a row after which the peer is absent
DEFAULT_PROBE_PERIOD = 2.0     # s between probes of an absent peer
MODEL_GATE = 'model'           # `StreamOptions.gate`: the model's temporal gate for the method


@dataclass(frozen=True)
class StreamOptions:
    """How `StreamingCascade.from_model` configures the stream of a model, each field checked when the options
    are made (an `InvalidOption` naming it, before any work).

    `method` None is the model's default method (the cascade checks that the model can use it,
    `PlaceModel.check_usable`); `tau` None the model's tau for the method; `gate` the
    temporal gate's threshold in (0, 1], None for off, or `MODEL_GATE` for the model's gate of the method;
    `temporal` None takes the model's temporal filter when it is calibrated for one, True requires it
    (ValueError for a model without temporal calibration) and False runs without one (the gate is then off).
    """

    method: str | None = None
    tau: float | None = None
    gate: float | str | None = MODEL_GATE
    temporal: bool | None = None

    def __post_init__(self) -> None:
        if self.tau is not None:
            object.__setattr__(self, 'tau', check_tau(self.tau))
        if self.gate != MODEL_GATE:
            try:
                object.__setattr__(self, 'gate', check_gate(self.gate))
            except ValueError:
                raise InvalidOption('gate', f'must be in (0, 1], or None for off, got {self.gate!r}') from None
        if self.temporal not in (None, True, False):
            raise InvalidOption('temporal', f'must be None, True or False, got {self.temporal!r}')


@dataclass
class Prepared:
    """A frame after its first cue (`StreamingCascade.prepare`): nothing of the stream in it yet."""

    state: CascadeState
    image: np.ndarray | None           # the frame at the training width, for the cues still to come


@dataclass
class Request:
    """A remote cue wanted for one frame: send it, then `answer(request_id, ...)`."""

    request_id: int
    seq: int                           # the frame's position in the stream
    cue: str
    payload: Any                       # what the frame was submitted with (the node's message)
    image: np.ndarray | None           # the frame as the cascade sees it (for an inline answer)
    deadline: float
    probe: bool = False                # a probe of an absent peer: its answer decides nothing


@dataclass
class Decision:
    """A final decision, released in frame order."""

    seq: int
    stamp: float
    result: Classification
    payload: Any
    place: str | None                  # the filtered place after this frame (None without a filter)
    restarted_after: float | None = None   # the previous stamp when this one went back (filter restarted)
    refused: str | None = None         # the flag of a remote cue not asked (no peer, overloaded, absent)


@dataclass
class Update:
    """What one call changed: what to publish and send, in this order."""

    hypothesis: Classification | None = None
    requests: list[Request] = field(default_factory=list)
    decisions: list[Decision] = field(default_factory=list)
    timed_out: list[Request] = field(default_factory=list)
    late: bool = False                 # an answer to no pending request (timed out, or never sent)
    bad_reply: str | None = None       # why an answer's output could not be used
    absent: bool = False               # the peer became absent in this call
    back: bool = False                 # the peer answered again after being absent

    def extend(self, other: Update) -> Update:
        self.requests += other.requests
        self.decisions += other.decisions
        self.timed_out += other.timed_out
        self.late |= other.late
        self.absent |= other.absent
        self.back |= other.back
        self.bad_reply = self.bad_reply or other.bad_reply
        return self


@dataclass
class StreamStats:
    """Counts of the stream (the node's diagnostics show them)."""

    frames: int = 0
    decisions: int = 0
    held: int = 0                      # frames held for the gate behind an undecided earlier frame
    sift_requests: int = 0             # requests sent (probes included)
    sift_replies: int = 0              # answers to a pending request
    sift_timeouts: int = 0
    sift_late_replies: int = 0
    sift_unavailable: int = 0          # not asked: no peer reachable
    sift_overloaded: int = 0           # not asked (max_pending), or answered overloaded
    sift_gated: int = 0                # stopped by the temporal gate
    sift_absent: int = 0               # not asked: the peer is absent after timeouts in a row
    sift_probes: int = 0               # requests sent to probe an absent peer
    filter_restarts: int = 0           # stamps that went back


@dataclass
class _Slot:
    seq: int
    stamp: float
    tau: float
    state: CascadeState
    image: np.ndarray | None
    payload: Any
    flags: list[str] = field(default_factory=list)
    gate_asked: bool = False           # the gate step is behind this frame (stopped it, or recorded a check)
    check_at_release: bool = False     # its gate check is recorded when it is released
    held: bool = False
    restarted_after: float | None = None   # the stamp released before, when this one went back
    refused: str | None = None
    result: Classification | None = None


class StreamingCascade:
    """See the module docstring; `from_model` builds the configured stream of a model.

    `cascade` is a `runtime.cascade.Cascade`: `tau` is its tau, the one frames are submitted at, changeable
    between frames (a frame keeps the tau it was submitted with). `filt` None (a model
    without temporal calibration) or `threshold` None turn the gate off; cues in `remote` are asked by
    `Request`, the others evaluated inline (`evaluate`)."""

    def __init__(self, cascade: Cascade, filt: TemporalFilter | None = None, threshold: float | None = None, *,
                 remote: Collection[str] = ('sift',), timeout: float = DEFAULT_TIMEOUT,
                 max_pending: int = DEFAULT_MAX_PENDING, absent_after: int = DEFAULT_ABSENT_AFTER,
                 probe_period: float = DEFAULT_PROBE_PERIOD, reachable: Callable[[], bool] = lambda: True,
                 clock: Callable[[], float] = time.monotonic, first_id: int = 1, ids: Iterator[int] | None = None):
        self.cascade, self.filter, self.gate = cascade, filt, TemporalGate(threshold)
        self.remote = frozenset(remote)
        self.timeout, self.max_pending = float(timeout), int(max_pending)
        self.absent_after, self.probe_period = int(absent_after), float(probe_period)
        self.reachable, self.clock = reachable, clock
        self.stats = StreamStats()
        self._slots: dict[int, _Slot] = {}
        self._pending: dict[int, tuple[Request, _Slot | None]] = {}
        self._seq = itertools.count()
        # request ids, from `first_id` on or from `ids` (a counter the streams of one node share: apart)
        self._ids = itertools.count(int(first_id)) if ids is None else ids
        self._next_release = 0
        self._timeouts_in_row = 0
        self.absent = False
        self._last_probe = -math.inf

    @classmethod
    def from_model(cls, model, options: StreamOptions | None = None, **engine) -> StreamingCascade:
        """The configured stream of `model`: its cascade of `options.method` at `options.tau`, with the
        model's temporal filter and the gate `options` ask for (`StreamOptions`). `engine` are the
        keyword arguments of the constructor (remote cues, timeout, ...): what every path that runs a
        stream of frames (the place node, `classify --temporal`, `bench`, replay's comparison, the demo)
        builds it with."""
        options = options or StreamOptions()
        cascade = Cascade(model, options.method, options.tau)
        use_filter = model.calibration.temporal if options.temporal is None else options.temporal
        filt = TemporalFilter.from_model(model, cascade.method) if use_filter else None
        gate = options.gate
        if gate == MODEL_GATE:
            gate = model.calibration.gate.get(cascade.method) if filt is not None else None
        return cls(cascade, filt, gate, **engine)

    # ------------------------------------------------------------------ configuration
    @property
    def tau(self) -> float:
        """The confidence threshold of the frames submitted from now on (`Cascade.tau`, checked when set)."""
        return self.cascade.tau

    @tau.setter
    def tau(self, value: float) -> None:
        self.cascade.tau = value

    @property
    def model(self):
        return self.cascade.model

    @property
    def method(self) -> str:
        return self.cascade.method

    @property
    def gate_threshold(self) -> float | None:
        """The gate's threshold in effect: None (off) also when there is no temporal filter to gate on."""
        return self.gate.threshold if self.filter is not None else None

    def evaluate(self, cue: str, image: np.ndarray | None) -> CueOutput:
        """One cue of a frame computed in this process (`Cascade.evaluate`): the first cue, the cues not in
        `remote`, and every request `run` answers inline."""
        return self.cascade.evaluate(cue, image)

    # ------------------------------------------------------------------ the frame's first cue
    def prepare(self, image: np.ndarray | None) -> Prepared:
        """The first cue of one BGR frame (at the training width, noted when resized). Raises what the
        cue raises (ValueError for an unusable image); touches no stream state."""
        image, state = self.cascade.prepare(image)       # a resize is a note, `not resized` a flag
        try:
            output = self.evaluate(self.cascade.next_cue(state), image)
        except ValueError as e:
            raise self.cascade.explained(e, state) from None
        state = self.cascade.advance(state, output)
        return Prepared(state, image)

    # ------------------------------------------------------------------ entering frames and answers
    def submit(self, frame: Prepared | np.ndarray | None, stamp: float, *, payload: Any = None,
               now: float | None = None) -> Update:
        """Enter the next frame of the stream, taken at `stamp` seconds (`frame`: a `prepare`d frame or the
        image itself), at the stream's `tau`; the update holds its hypothesis."""
        prepared = frame if isinstance(frame, Prepared) else self.prepare(frame)
        stamp = float(stamp)
        if not math.isfinite(stamp):
            raise ValueError(f'a frame stamp must be a finite number of seconds, got {stamp!r}')
        slot = _Slot(next(self._seq), stamp, self.tau, prepared.state, prepared.image, payload)
        self._slots[slot.seq] = slot
        self.stats.frames += 1
        update = Update(hypothesis=self.cascade.result(slot.state, slot.tau))
        update.requests += self._drive(slot, self._now(now))
        return update.extend(self._release(self._now(now)))

    def answer(self, request_id: int, output: CueOutput | None = None, *, failure: str | None = None,
               overloaded: bool = False, now: float | None = None) -> Update:
        """Go on with the reply to a request: its cue's `output`, or a `failure` flag (e.g. 'sift: bad frame:
        ...'; `overloaded` counts it so). An id that is not pending (timed out) is a late reply."""
        entry = self._pending.pop(int(request_id), None)
        update = Update()
        if entry is None:
            self.stats.sift_late_replies += 1
            update.late = True
            if self.absent:                   # a slow peer is there all the same: ask it again
                self.absent, self._timeouts_in_row, update.back = False, 0, True
            return update
        request, slot = entry
        self.stats.sift_replies += 1
        self._timeouts_in_row = 0
        if self.absent:
            self.absent, update.back = False, True
        if slot is None:                      # a probe: its frame was decided already
            return update
        if overloaded:
            self.stats.sift_overloaded += 1
        if failure is not None:
            slot.flags.append(failure)
            self._decide(slot)
        elif output is None:
            raise ValueError('an answer needs an output or a failure')
        else:
            try:
                slot.state = self.cascade.advance(slot.state, output)
            except ValueError as e:
                update.bad_reply = str(e)
                slot.flags.append(f'{request.cue}: bad reply ({e})')
                self._decide(slot)
            else:
                update.requests += self._drive(slot, self._now(now))
        return update.extend(self._release(self._now(now)))

    def expire(self, now: float | None = None) -> Update:
        """Decide by the cues so far every frame whose reply is overdue (flagged '<cue>: timeout')."""
        now = self._now(now)
        update = Update()
        for request_id in [r for r, (req, _) in self._pending.items() if req.deadline <= now]:
            request, slot = self._pending.pop(request_id)
            self.stats.sift_timeouts += 1
            update.timed_out.append(request)
            if not request.probe:
                self._timeouts_in_row += 1
                if not self.absent and self._timeouts_in_row >= self.absent_after:
                    self.absent, update.absent, self._last_probe = True, True, now
            if slot is not None:
                slot.flags.append(f'{request.cue}: timeout')
                self._decide(slot)
        return update.extend(self._release(now)) if update.timed_out else update

    def peer_back(self) -> None:
        """A peer (re)appeared: ask it again from the next frame on."""
        self.absent, self._timeouts_in_row = False, 0

    def next_deadline(self) -> float | None:
        """When the earliest pending request is overdue (None when none is pending)."""
        return min((req.deadline for req, _ in self._pending.values()), default=None)

    def holds(self, request_id: int) -> bool:
        """Whether `request_id` is a request of this stream still waiting for its answer."""
        return int(request_id) in self._pending

    @property
    def pending(self) -> int:
        """Requests in flight (probes included)."""
        return len(self._pending)

    @property
    def undecided(self) -> int:
        """Frames entered and not released yet."""
        return len(self._slots)

    # ------------------------------------------------------------------ offline: the cue answered inline
    def run(self, image: np.ndarray | None, stamp_sec: float, tau: float | None = None) -> Classification:
        """The decision of one frame taken at `stamp_sec`, every request answered at once by evaluating
        its cue here: what `classify --temporal`, `bench`, `replay`'s offline comparison and the demo run.
        `tau` given sets the stream's tau first (the comparison replays a live node's tau changes)."""
        if tau is not None:
            self.tau = tau
        update = self.submit(image, stamp_sec)
        decisions = list(update.decisions)
        requests = list(update.requests)
        while requests:
            request = requests.pop(0)
            step = self.answer(request.request_id, self.evaluate(request.cue, request.image))
            requests += step.requests
            decisions += step.decisions
        if len(decisions) != 1:
            raise RuntimeError(f'an inline run released {len(decisions)} decisions for one frame')
        return decisions[0].result

    # ------------------------------------------------------------------ inside
    def _now(self, now: float | None) -> float:
        return self.clock() if now is None else float(now)

    def _gate_can_stop(self, slot: _Slot) -> bool:
        """Whether the gate could stop this frame (then its answer depends on the earlier decisions)."""
        state = slot.state
        return (self.gate.threshold is not None and self.filter is not None and slot.tau != math.inf
                and len(state.outputs) == 1 and not state.exceeded and not state.uninformative
                and state.decisions is not None)

    def _restart_if_back(self, slot: _Slot) -> float | None:
        """Restart the filter and the gate when the frame is stamped before the last released one."""
        last = self.filter.last_stamp if self.filter is not None else None
        if last is None or slot.stamp >= last:
            return None
        self.filter.reset()
        self.gate.reset()
        self.stats.filter_restarts += 1
        return last

    def _drive(self, slot: _Slot, now: float) -> list[Request]:
        """Take a frame as far as it goes now: decided, held for the gate, or waiting for a request."""
        cascade = self.cascade
        while cascade.wants_more(slot.state, slot.tau):
            if not slot.gate_asked:
                if self._gate_can_stop(slot):
                    if slot.seq != self._next_release:       # an earlier decision is not in the filter yet
                        if not slot.held:
                            slot.held = True
                            self.stats.held += 1
                        return []
                    slot.held = False
                    slot.restarted_after = self._restart_if_back(slot)
                    flag = self.gate.flag(self.filter, slot.state, slot.stamp)
                    slot.gate_asked = True
                    if flag:
                        self.stats.sift_gated += 1
                        slot.flags.append(flag)
                        break
                else:
                    slot.gate_asked = slot.check_at_release = True
            cue = cascade.next_cue(slot.state)
            if cue not in self.remote:
                slot.state = cascade.advance(slot.state, self.evaluate(cue, slot.image))
                continue
            refused = self._refusal(cue)
            if refused is None:
                return [self._request(slot, cue, now)]
            slot.flags.append(refused)
            slot.refused = refused
            self._decide(slot)
            if self.absent and now - self._last_probe >= self.probe_period:
                self._last_probe = now
                self.stats.sift_probes += 1
                return [self._request(slot, cue, now, probe=True)]
            return []
        self._decide(slot)
        return []

    def _refusal(self, cue: str) -> str | None:
        """The flag why a remote cue is not asked for a frame now (None: ask it)."""
        if not self.reachable():
            self.stats.sift_unavailable += 1
            return f'{cue}: no SIFT node' if cue == 'sift' else f'{cue}: no node'
        if len(self._pending) >= self.max_pending:
            self.stats.sift_overloaded += 1
            return f'{cue}: overloaded'
        if self.absent:
            self.stats.sift_absent += 1
            return f'{cue}: absent'
        return None

    def _request(self, slot: _Slot, cue: str, now: float, probe: bool = False) -> Request:
        request = Request(next(self._ids), slot.seq, cue, slot.payload, slot.image, now + self.timeout, probe)
        self._pending[request.request_id] = (request, None if probe else slot)
        self.stats.sift_requests += 1
        return request

    def _decide(self, slot: _Slot) -> None:
        slot.result = self.cascade.result(slot.state, slot.tau, slot.flags)

    def _release(self, now: float) -> Update:
        """Release every decided frame at the head of the stream, in frame order; a held frame that reaches
        the head is gated or sent."""
        update = Update()
        while self._next_release in self._slots:
            slot = self._slots[self._next_release]
            if slot.held:
                update.requests += self._drive(slot, now)
            if slot.result is None:
                break
            del self._slots[slot.seq]
            self._next_release += 1
            restarted = slot.restarted_after if slot.restarted_after is not None else self._restart_if_back(slot)
            place = None
            if self.filter is not None:
                if slot.check_at_release:
                    self.gate.checked(slot.stamp)
                place = self.filter.update(slot.result, slot.stamp).label
                self.gate.record(slot.result)
            slot.image = None
            self.stats.decisions += 1
            update.decisions.append(Decision(slot.seq, slot.stamp, slot.result, slot.payload, place, restarted,
                                             slot.refused))
        return update
