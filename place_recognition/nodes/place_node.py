"""`place_node`: the camera subscriber. CRFH on every frame, SIFT from `sift_node` only when unsure, G-DAS.

Per frame: decode, CRFH, classify, publish the hypothesis on `~/hypothesis` at once. If its confidence
is at least tau the hypothesis is the decision; otherwise the frame's bytes go to the SIFT node and
the G-DAS decision is published when the reply arrives, or the CRFH decision flagged
`sift: timeout` after `sift_timeout`. With the temporal gate (`temporal_gate`, see
`place_recognition.gate`) an unsure frame whose CRFH place the temporal filter already backs is
decided by CRFH without asking. Decisions leave `~/decision` in frame order. The image callback
only queues the frame (bounded; the oldest frame is dropped and counted under overload); one worker
thread does the science, which lives in `place_recognition.integration.Cascade`.
"""
from __future__ import annotations

import itertools
import math
import threading
import time
from collections import deque
from dataclasses import dataclass, field
from typing import Any

from rcl_interfaces.msg import FloatingPointRange, IntegerRange, ParameterDescriptor, SetParametersResult
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import CompressedImage, Image
from std_msgs.msg import String

from ..gate import TemporalGate
from ..images import FrameError, decode_compressed, decode_image
from ..integration import Cascade, CascadeState, CueOutput
from ..messages import PlaceDecision, PlaceSet, Stamp
from ..multiclass import METHODS
from .common import (ERROR, OK, WARN, Rolling, StartupError, Worker, diagnostic_array, diagnostics_publisher, guarded,
                     internal_errors, load_model, run)
from .protocol import ProtocolError, SiftReply, SiftRequest

REMOTE_CUE = 'sift'
WARN_WINDOW = 5      # diagnostics ticks (s): a problem seen within this window keeps the status at WARN
SIFT_WATCH_PERIOD = 0.2   # s between checks whether a SIFT node is reachable (logged when that changes)

SENSOR_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=5, reliability=ReliabilityPolicy.BEST_EFFORT,
                        durability=DurabilityPolicy.VOLATILE)
RELIABLE_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=50, reliability=ReliabilityPolicy.RELIABLE,
                          durability=DurabilityPolicy.VOLATILE)
LATCHED_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1, reliability=ReliabilityPolicy.RELIABLE,
                         durability=DurabilityPolicy.TRANSIENT_LOCAL)


@dataclass
class Frame:
    seq: int
    msg: Any
    received: float                   # time.monotonic() when the callback queued it
    image: Any = None                 # decoded BGR frame (kept for the debug image)


@dataclass
class Pending:
    frame: Frame
    state: CascadeState
    tau: float
    deadline: float
    sent: float


@dataclass
class Counters:
    frames_in: int = 0
    frames_dropped: int = 0
    frames_bad: int = 0
    bad_by_kind: dict = field(default_factory=dict)
    hypotheses: int = 0
    uninformative: int = 0
    decisions: int = 0
    sift_requests: int = 0
    sift_replies: int = 0
    sift_timeouts: int = 0
    sift_errors: int = 0
    sift_late_replies: int = 0
    sift_unavailable: int = 0
    sift_overloaded: int = 0
    sift_gated: int = 0           # unsure frames the temporal gate decided by CRFH (their place backed by the filter)
    internal_errors: int = 0      # caught in callbacks and the worker (common.internal_errors), logged


def _descriptor(text: str, read_only: bool = False, **ranges) -> ParameterDescriptor:
    return ParameterDescriptor(description=text, read_only=read_only, **ranges)


class PlaceNode(Node):
    """Camera subscriber: publishes hypotheses, decisions, the current place and diagnostics."""

    def __init__(self, **kwargs):
        super().__init__('place_node', **kwargs)
        self.callback_errors: dict[str, int] = {}     # counted by `guarded`
        self.declare_parameter('model', '', _descriptor(
            'model folder (model.json + npz); empty: the bundled share/place_recognition/models/default',
            read_only=True))
        self.declare_parameter('method', '', _descriptor(
            f"multi-class method, one of {', '.join(METHODS)}; empty: the model's default", read_only=True))
        self.declare_parameter('compressed', False, _descriptor(
            'subscribe to sensor_msgs/CompressedImage on image/compressed instead of Image on image',
            read_only=True))
        self.declare_parameter('queue_size', 2, _descriptor(
            'frames waiting for CRFH; when full the oldest is dropped and counted', read_only=True,
            integer_range=[IntegerRange(from_value=1, to_value=100, step=1)]))
        self.declare_parameter('max_pending_sift', 8, _descriptor(
            'SIFT requests in flight; beyond it an unsure frame is decided by CRFH, flagged sift: overloaded',
            read_only=True, integer_range=[IntegerRange(from_value=1, to_value=1000, step=1)]))
        self.declare_parameter('debug_image', False, _descriptor(
            'publish ~/debug_image (the frame with the decision and ranking bars)', read_only=True))

        self.model = load_model(self.get_parameter('model').value)
        method = self.get_parameter('method').value or self.model.default_method
        if method not in METHODS:
            raise StartupError(f"parameter 'method' = {method!r}: expected one of {', '.join(METHODS)} or empty")
        try:
            self.cascade = Cascade(self.model, method)
        except ValueError as e:                  # ModelError: a method the model marks not usable
            raise StartupError(f"parameter 'method' = {method!r}: {e}") from None
        self.declare_parameter('tau', float(self.cascade.tau), _descriptor(
            "confidence threshold: SIFT is asked for frames with CRFH confidence below it (default: the "
            "model's tau for the method; .inf: every frame, -.inf: never); changeable at run time"))
        self.declare_parameter('sift_timeout', 0.5, _descriptor(
            'seconds to wait for the SIFT node before deciding by CRFH alone (flagged sift: timeout); '
            'changeable at run time', floating_point_range=[FloatingPointRange(from_value=0.01, to_value=60.0,
                                                                               step=0.0)]))
        tau = float(self.get_parameter('tau').value)
        if math.isnan(tau):
            raise StartupError("parameter 'tau' must be a number, got nan")
        self.cascade.tau = tau
        self.sift_timeout = float(self.get_parameter('sift_timeout').value)
        cal = getattr(self.model, 'calibration', None)
        model_gate = cal.gate.get(method) if cal is not None and cal.temporal else None
        self.declare_parameter('temporal_gate', float(model_gate or 0.0), _descriptor(
            "an unsure frame whose CRFH place has at least this probability under the temporal filter's prior is "
            "decided by CRFH, without SIFT (flagged 'temporal gate'); 0: off (default: the model's gate for the "
            "method, 0 when it has none); changeable at run time",
            floating_point_range=[FloatingPointRange(from_value=0.0, to_value=1.0, step=0.0)]))
        self._gate = TemporalGate(float(self.get_parameter('temporal_gate').value) or None)
        self.add_on_set_parameters_callback(self._on_set_parameters)

        self._queue_size = int(self.get_parameter('queue_size').value)
        self._max_pending = int(self.get_parameter('max_pending_sift').value)
        self._needs_remote = REMOTE_CUE in self.model.cue_names
        self._lock = threading.Condition()
        self._queue: deque[Frame] = deque()
        self._pending: dict[int, Pending] = {}
        self._ready: dict[int, tuple] = {}
        self._skipped: set[int] = set()
        self._next_release = 0
        self._seq = itertools.count()
        self._request_ids = itertools.count(1)
        self.counters = Counters()
        self._history: deque[Counters] = deque(maxlen=WARN_WINDOW)   # counters at the last diagnostics ticks
        self._latency_hypothesis, self._latency_decision = Rolling(), Rolling()
        self._latency_sift_decision = Rolling()
        self._hardware_id = 'camera'
        self._current_place: str | None = None
        self._filter = self._temporal_filter(method)

        self._hypothesis_pub = self.create_publisher(String, '~/hypothesis', RELIABLE_QOS)
        self._decision_pub = self.create_publisher(String, '~/decision', RELIABLE_QOS)
        self._place_pub = self.create_publisher(String, '~/place', LATCHED_QOS)
        self._places_pub = self.create_publisher(String, '~/places', LATCHED_QOS)
        self._diag_pub = diagnostics_publisher(self)
        self._debug_pub = (self.create_publisher(Image, '~/debug_image', QoSProfile(depth=2))
                           if self.get_parameter('debug_image').value else None)
        if self._needs_remote:
            self._request_pub = self.create_publisher(String, 'sift_request', RELIABLE_QOS)
            self._reply_sub = self.create_subscription(String, 'sift_reply', self._on_reply, RELIABLE_QOS)
        compressed = bool(self.get_parameter('compressed').value)
        self._image_sub = self.create_subscription(
            CompressedImage if compressed else Image, 'image/compressed' if compressed else 'image',
            self._on_image, SENSOR_QOS)
        self._sift_connected = False
        self._publish_places()
        self._diag_timer = self.create_timer(1.0, self._publish_diagnostics)
        if self._needs_remote:
            self._sift_watch = self.create_timer(SIFT_WATCH_PERIOD, self._watch_sift_node)
        self._worker = Worker('place_node.crfh', self._work, self.get_logger()).start()
        gate = self._gate.threshold if self._filter is not None else None
        self.get_logger().info(
            f'model {self.model.identity} ({len(self.model.places)} places: {", ".join(self.model.places)}; cues '
            f'{"+".join(self.model.cue_names)}), method {method}, tau {self.cascade.tau:.4g}, temporal gate '
            f'{"off" if gate is None else f"{gate:g}"}, listening on {self._image_sub.topic_name}')

    # ------------------------------------------------------------------ parameters
    def _on_set_parameters(self, params) -> SetParametersResult:
        updates = {}
        for p in params:
            if p.name == 'tau':
                value = p.value
                if not isinstance(value, float) or math.isnan(value):
                    return SetParametersResult(successful=False, reason=f'tau must be a number, got {value!r}')
                updates['tau'] = float(value)
            elif p.name == 'temporal_gate':
                if not isinstance(p.value, float) or not 0.0 <= p.value <= 1.0:
                    return SetParametersResult(successful=False,
                                               reason=f'temporal_gate must be in [0, 1], got {p.value!r}')
                updates['temporal_gate'] = float(p.value) or None
            elif p.name == 'sift_timeout':
                if not isinstance(p.value, float) or not 0.01 <= p.value <= 60.0:
                    return SetParametersResult(successful=False,
                                               reason=f'sift_timeout must be in [0.01, 60] seconds, got {p.value!r}')
                updates['sift_timeout'] = float(p.value)
        with self._lock:
            if 'tau' in updates:
                self.cascade.tau = updates['tau']
            if 'sift_timeout' in updates:
                self.sift_timeout = updates['sift_timeout']
            if 'temporal_gate' in updates:
                self._gate.threshold = updates['temporal_gate']
        if 'tau' in updates:
            self.get_logger().info(f'tau set to {updates["tau"]:.4g}')
        if 'temporal_gate' in updates:
            gate = updates['temporal_gate']
            self.get_logger().info(f'temporal gate set to {"off" if gate is None else f"{gate:g}"}')
        if 'tau' in updates or 'temporal_gate' in updates:
            self._publish_places()
        return SetParametersResult(successful=True)

    def _publish_places(self) -> None:
        doc = PlaceSet(list(self.model.places), self.model.identity, self.cascade.method, self.cascade.tau,
                       self.model.cue_names, self._sift_connected if self._needs_remote else None,
                       self._gate.threshold if self._filter is not None else None)
        self._places_pub.publish(doc.to_msg())

    # ------------------------------------------------------------------ callbacks (executor thread)
    @guarded
    def _on_image(self, msg) -> None:
        """Queue the frame and return: classification never runs here."""
        frame = Frame(next(self._seq), msg, time.monotonic())
        with self._lock:
            self.counters.frames_in += 1
            self._queue.append(frame)
            while len(self._queue) > self._queue_size:
                dropped = self._queue.popleft()
                self.counters.frames_dropped += 1
                self._skip(dropped.seq)
            self._lock.notify()

    @guarded
    def _on_reply(self, msg) -> None:
        try:
            reply = SiftReply.from_json(msg.data)
        except ProtocolError as e:
            self.get_logger().warn(f'unreadable SIFT reply: {e}', throttle_duration_sec=5.0)
            return
        if reply.client != self.get_fully_qualified_name():
            return                                   # another place node's request
        with self._lock:
            pending = self._pending.pop(reply.request_id, None)
            if pending is None:
                self.counters.sift_late_replies += 1
                return
            self.counters.sift_replies += 1
            flags: list[str] = []
            state = pending.state
            if reply.error is not None:
                self.counters.sift_errors += 1
                flags.append(f'sift: {reply.error}')
                self.get_logger().warn(f'SIFT node {reply.node}: {reply.error}', throttle_duration_sec=5.0)
            else:
                try:
                    state = self.cascade.advance(state, CueOutput.from_dict(reply.output, len(self.model.places)))
                except ValueError as e:
                    self.counters.sift_errors += 1
                    flags.append(f'sift: bad reply ({e})')
            self._finish(pending.frame, state, pending.tau, flags)

    # ------------------------------------------------------------------ worker thread
    def _work(self, stop: threading.Event) -> None:
        with self._lock:
            while not self._queue and not stop.is_set():
                deadline = min((p.deadline for p in self._pending.values()), default=None)
                now = time.monotonic()
                if deadline is not None and deadline <= now:
                    break
                self._lock.wait(timeout=None if deadline is None else deadline - now)
            self._expire(time.monotonic())
            frame = self._queue.popleft() if self._queue else None
        if frame is not None and not stop.is_set():
            self._process(frame)

    def _expire(self, now: float) -> None:
        """Decide by the cues so far every frame whose SIFT reply is overdue (lock held)."""
        for request_id in [r for r, p in self._pending.items() if p.deadline <= now]:
            pending = self._pending.pop(request_id)
            self.counters.sift_timeouts += 1
            self._finish(pending.frame, pending.state, pending.tau, ['sift: timeout'])

    def _process(self, frame: Frame) -> None:
        msg = frame.msg
        try:
            if isinstance(msg, CompressedImage):
                image = decode_compressed(msg, strict=True)
            else:
                image = decode_image(msg, strict=True)
            frame.image = image if self._debug_pub is not None else None
            state = self.cascade.begin()
            with self._lock:
                tau = self.cascade.tau
            # Every cue up to the first remote one runs here (the first cue always does).
            while (self.cascade.wants_more(state, tau)
                   and (not state.outputs or self.cascade.next_cue(state) != REMOTE_CUE)):
                state = self.cascade.advance(state, self.cascade.evaluate(self.cascade.next_cue(state), image))
        except FrameError as e:
            self._bad_frame(frame, e.kind, str(e))
            return
        except ValueError as e:                        # e.g. smaller than the CRFH skip border allows
            self._bad_frame(frame, 'unusable image', str(e))
            return
        self._hardware_id = msg.header.frame_id or self._hardware_id
        hypothesis = self.cascade.result(state, tau=tau)
        self._publish(self._hypothesis_pub, hypothesis, 'hypothesis', frame)
        if hypothesis.uninformative:
            self.get_logger().warn(f'frame {frame.seq} is uninformative ({", ".join(hypothesis.quality["reasons"])}):'
                                   ' decided unknown', throttle_duration_sec=5.0)
        with self._lock:
            self.counters.hypotheses += 1
            self.counters.uninformative += int(hypothesis.uninformative)
            # SIFT is wanted when the CRFH confidence is below tau or the frame looks novel (never when uninformative)
            unsure = (self._needs_remote and self.cascade.wants_more(state, tau)
                      and self.cascade.next_cue(state) == REMOTE_CUE)
            # the filter holds the decisions released so far (those of earlier frames still waiting for
            # SIFT are not in it yet)
            gated = self._gate.flag(self._filter, state, self._stamp_sec(frame)) if unsure else None
            if not unsure:
                self._finish(frame, state, tau, [])
            elif gated:
                self.counters.sift_gated += 1
                self._finish(frame, state, tau, [gated])
            elif self._request_pub.get_subscription_count() == 0:
                self.counters.sift_unavailable += 1
                self._finish(frame, state, tau, ['sift: no SIFT node'])
            elif len(self._pending) >= self._max_pending:
                self.counters.sift_overloaded += 1
                self._finish(frame, state, tau, ['sift: overloaded'])
            else:
                request_id = next(self._request_ids)
                now = time.monotonic()
                self._pending[request_id] = Pending(frame, state, tau, now + self.sift_timeout, now)
                self.counters.sift_requests += 1
                request = SiftRequest.from_image_msg(msg, request_id=request_id,
                                                     client=self.get_fully_qualified_name(),
                                                     model=self.model.identity)
                self._request_pub.publish(String(data=request.to_json()))
                self._lock.notify()                      # the worker's wait must see the new deadline

    def _bad_frame(self, frame: Frame, kind: str, text: str) -> None:
        self.get_logger().warn(f'frame {frame.seq} not classified: {text}', throttle_duration_sec=5.0)
        with self._lock:
            self.counters.frames_bad += 1
            self.counters.bad_by_kind[kind] = self.counters.bad_by_kind.get(kind, 0) + 1
            self._skip(frame.seq)

    # ------------------------------------------------------------------ decisions, in frame order (lock held)
    def _finish(self, frame: Frame, state: CascadeState, tau: float, flags: list[str]) -> None:
        self._ready[frame.seq] = (frame, self.cascade.result(state, flags=flags, tau=tau))
        self._release()

    def _skip(self, seq: int) -> None:
        self._skipped.add(seq)
        self._release()

    def _release(self) -> None:
        while True:
            if self._next_release in self._skipped:
                self._skipped.discard(self._next_release)
            elif self._next_release in self._ready:
                frame, result = self._ready.pop(self._next_release)
                place = result.label
                if self._filter is not None:               # decisions arrive here in frame order: causal
                    place = self._filter.update(result, self._stamp_sec(frame)).label
                    self._gate.record(result)
                latency = self._publish(self._decision_pub, result, 'decision', frame)
                self.counters.decisions += 1
                self._latency_decision.add(latency)
                if len(result.cues) > 1:
                    self._latency_sift_decision.add(latency)
                if place != self._current_place:
                    self._current_place = place
                    self._place_pub.publish(String(data=place))
                if self._debug_pub is not None and frame.image is not None:
                    self._publish_debug(frame, result)
                frame.image = None
            else:
                return
            self._next_release += 1

    def _temporal_filter(self, method: str):
        """The model's temporal filter (None for a model without temporal calibration)."""
        if not getattr(self.model.calibration, 'temporal', None):
            self.get_logger().info('model has no temporal calibration: ~/place follows the per-frame decisions')
            return None
        from ..temporal import TemporalFilter
        return TemporalFilter.from_model(self.model, method)

    @staticmethod
    def _stamp_sec(frame: Frame) -> float:
        """The image's header stamp in seconds (the receive time when a camera leaves it 0)."""
        stamp = frame.msg.header.stamp
        sec = int(stamp.sec) + int(stamp.nanosec) * 1e-9
        return sec if sec > 0 else frame.received

    def _publish(self, publisher, result, kind: str, frame: Frame) -> float:
        header = frame.msg.header
        latency = 1000.0 * (time.monotonic() - frame.received)
        doc = PlaceDecision.from_classification(
            result, kind=kind, stamp=Stamp(int(header.stamp.sec), int(header.stamp.nanosec)),
            frame_id=header.frame_id, frame=frame.seq, latency_ms=latency, model=self.model.identity)
        publisher.publish(doc.to_msg())
        if kind == 'hypothesis':
            self._latency_hypothesis.add(latency)
        return latency

    def _publish_debug(self, frame: Frame, result) -> None:
        from .debug_image import render
        picture = render(frame.image, result.label, result.confidence, result.confident, result.ranking,
                         result.tau, result.cues, result.flags)
        msg = Image(header=frame.msg.header, height=picture.shape[0], width=picture.shape[1], encoding='bgr8',
                    is_bigendian=0, step=picture.shape[1] * 3, data=picture.tobytes())
        self._debug_pub.publish(msg)

    # ------------------------------------------------------------------ diagnostics (executor thread, 1 Hz)
    @guarded
    def _watch_sift_node(self) -> None:
        """Log (and say on ~/places) when a SIFT node becomes reachable (its request subscription and reply
        publisher are matched) and when it goes away: until then unsure frames are decided on CRFH alone,
        flagged."""
        connected = self._request_pub.get_subscription_count() > 0 and self._reply_sub.get_publisher_count() > 0
        if connected == self._sift_connected:
            return
        self._sift_connected = connected
        self._publish_places()                 # ~/places says it too (latched: replay waits on it)
        if connected:
            self.get_logger().info(f'SIFT node connected on {self._request_pub.topic_name}')
        else:
            self.get_logger().warn(f'SIFT node gone from {self._request_pub.topic_name}: unsure frames are '
                                   'decided on CRFH alone (flagged) until it is back')

    @guarded
    def _publish_diagnostics(self) -> None:
        with self._lock:
            c = self.counters
            c.internal_errors = internal_errors(self.callback_errors, self._worker)
            snapshot = Counters(**{k: (dict(v) if isinstance(v, dict) else v) for k, v in vars(c).items()})
            last = self._history[0] if self._history else Counters()
            self._history.append(snapshot)
            dropped = c.frames_dropped - last.frames_dropped
            bad = c.frames_bad - last.frames_bad
            silent = (c.sift_timeouts - last.sift_timeouts) + (c.sift_unavailable - last.sift_unavailable)
            errors = c.sift_errors - last.sift_errors
            internal = c.internal_errors - last.internal_errors
            queued, pending = len(self._queue), len(self._pending)
            tau, timeout = self.cascade.tau, self.sift_timeout
            gate = self._gate.threshold if self._filter is not None else None     # no filter: nothing to gate on
        problems = []                     # within the last WARN_WINDOW seconds
        if dropped:
            problems.append(f'{dropped} frames dropped')
        if silent:
            problems.append('SIFT node does not answer')
        if errors:
            problems.append(f'{errors} SIFT errors')
        if bad:
            problems.append(f'{bad} bad frames')
        if internal:
            problems.append(f'{internal} internal errors (see the log)')
        level = WARN if problems else OK
        if snapshot.frames_in and snapshot.frames_bad == snapshot.frames_in and bad:
            level = ERROR
        sift_fraction = snapshot.sift_requests / snapshot.hypotheses if snapshot.hypotheses else math.nan
        values = [
            ('frames in', snapshot.frames_in), ('frames dropped', snapshot.frames_dropped),
            ('frames bad', snapshot.frames_bad),
            *[(f'frames bad: {k}', v) for k, v in sorted(snapshot.bad_by_kind.items())],
            ('hypotheses', snapshot.hypotheses), ('decisions', snapshot.decisions),
            ('frames uninformative', snapshot.uninformative),
            ('fraction of frames that needed SIFT', sift_fraction),
            ('SIFT requests', snapshot.sift_requests), ('SIFT replies', snapshot.sift_replies),
            ('SIFT timeouts', snapshot.sift_timeouts), ('SIFT errors', snapshot.sift_errors),
            ('SIFT late replies', snapshot.sift_late_replies), ('SIFT node absent', snapshot.sift_unavailable),
            ('SIFT overloaded', snapshot.sift_overloaded), ('SIFT skipped by temporal gate', snapshot.sift_gated),
            ('internal errors', snapshot.internal_errors),
            ('hypothesis latency p50 ms', self._latency_hypothesis.percentile(50)),
            ('hypothesis latency p95 ms', self._latency_hypothesis.percentile(95)),
            ('decision latency p50 ms', self._latency_decision.percentile(50)),
            ('decision latency p95 ms', self._latency_decision.percentile(95)),
            ('SIFT decision latency p95 ms', self._latency_sift_decision.percentile(95)),
            ('queued frames', queued), ('pending SIFT requests', pending),
            ('SIFT node connected', ('yes' if self._sift_connected else 'no') if self._needs_remote else 'not needed'),
            ('tau', tau), ('sift_timeout s', timeout), ('temporal_gate', gate if gate is not None else 'off'),
            ('method', self.cascade.method), ('model', self.model.identity),
        ]
        message = '; '.join(problems) if problems else 'ok'
        self._diag_pub.publish(diagnostic_array(self, 'place recognition', self._hardware_id, level, message, values))

    def close(self) -> None:
        """Stop the worker thread (called once before the node is destroyed)."""
        self._worker.stop(self._lock)


def main(args: list[str] | None = None) -> int:
    """`ros2 run place_recognition place_node [--ros-args ...]`."""
    return run(PlaceNode, args)


if __name__ == '__main__':
    raise SystemExit(main())
