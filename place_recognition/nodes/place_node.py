"""`place_node`: the camera subscriber. CRFH on every frame, SIFT from `sift_node` only when unsure, G-DAS.

Per frame: decode, CRFH, classify, publish the hypothesis on `~/hypothesis` at once. If its confidence
is at least tau the hypothesis is the decision; otherwise the frame's bytes go to the SIFT node and
the G-DAS decision is published when the reply arrives, or the CRFH decision flagged
`sift: timeout` after `sift_timeout`. With the temporal gate (`temporal_gate`, see
`place_recognition.gate`) an unsure frame whose CRFH place the temporal filter already backs is
decided by CRFH without asking. Decisions leave `~/decision` in frame order. The image callback
only queues the frame (bounded; the oldest frame is dropped and counted under overload); one worker
thread does the science, which lives in `place_recognition.integration.Cascade`.

The image subscription is reliable by default (large frames from a reliable camera arrive; a
best-effort one is not matched, and the node says so); `qos_overrides.<image topic>.subscription.
reliability|history|depth` change it, as for any ROS 2 node that declares its QoS overrides.
"""
from __future__ import annotations

import itertools
import math
import threading
import time
import warnings
from collections import deque
from dataclasses import dataclass, field
from typing import Any

from rcl_interfaces.msg import SetParametersResult
from rclpy.event_handler import SubscriptionEventCallbacks
from rclpy.exceptions import ParameterException
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from rclpy.qos_overriding_options import InvalidQosOverridesError, QoSOverridingOptions
from sensor_msgs.msg import CompressedImage, Image
from std_msgs.msg import String

from place_recognition.cues.output import CueOutput
from place_recognition.data.frames import decode_frame
from place_recognition.data.images import FrameError
from place_recognition.nodes.common import (
    ERROR,
    OK,
    WARN,
    ParameterSpec,
    Rolling,
    StartupError,
    Worker,
    context_ok,
    declare,
    diagnostic_array,
    diagnostics_publisher,
    guarded,
    integers_as_doubles,
    internal_errors,
    load_model,
    max_image_pixels_spec,
    run,
)
from place_recognition.reliability.gate import TemporalGate
from place_recognition.runtime.cascade import Cascade, CascadeState
from place_recognition.svm.multiclass import METHODS
from place_recognition.util.errors import one_line
from place_recognition.wire.decisions import PlaceDecision, PlaceSet, Stamp
from place_recognition.wire.sift import OVERLOADED, ProtocolError, SiftReply, SiftRequest

REMOTE_CUE = 'sift'
WARN_WINDOW = 5      # diagnostics ticks (s): a problem seen within this window keeps the status at WARN
SIFT_WATCH_PERIOD = 0.2   # s between checks whether a SIFT node is reachable (logged when that changes)
IMAGE_DEPTH = 5

RELIABLE_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=50, reliability=ReliabilityPolicy.RELIABLE,
                          durability=DurabilityPolicy.VOLATILE)
LATCHED_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1, reliability=ReliabilityPolicy.RELIABLE,
                         durability=DurabilityPolicy.TRANSIENT_LOCAL)


def image_qos() -> QoSProfile:
    """The image subscription's QoS before its overrides (a new profile each time: rclpy writes the
    `qos_overrides.*` parameters into the one it is given)."""
    return QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=IMAGE_DEPTH, reliability=ReliabilityPolicy.RELIABLE,
                      durability=DurabilityPolicy.VOLATILE)


def qos_text(qos: QoSProfile) -> str:
    """e.g. 'reliable, keep_last 5'."""
    depth = f' {qos.depth}' if qos.history == HistoryPolicy.KEEP_LAST else ''
    return f'{qos.reliability.name.lower()}, {qos.history.name.lower()}{depth}'


def _check_image_qos(qos: QoSProfile) -> SetParametersResult:
    if qos.history == HistoryPolicy.KEEP_LAST and qos.depth < 1:
        return SetParametersResult(successful=False, reason=f'depth must be at least 1 with keep_last, got {qos.depth}')
    return SetParametersResult(successful=True)


class StampClock:
    """The time of each frame for the temporal filter and the gate, in arrival order: its header stamp; for
    a frame stamped 0, the last stamped frame's stamp plus the receive time elapsed since that frame
    (before any stamped frame: the receive time), so a camera that leaves some stamps 0 keeps one time
    line instead of jumping between two clocks (which restarted the filter on every frame)."""

    def __init__(self):
        self._anchor: tuple[float, float] | None = None      # (stamp, receive time) of the last stamped frame

    def __call__(self, stamp, received: float) -> float:
        sec = int(stamp.sec) + int(stamp.nanosec) * 1e-9
        if sec > 0:
            self._anchor = (sec, received)
            return sec
        if self._anchor is None:
            return received
        return self._anchor[0] + (received - self._anchor[1])


@dataclass
class Frame:
    seq: int
    msg: Any
    received: float                   # time.monotonic() when the callback queued it
    stamp: float = 0.0                # seconds for the temporal filter (StampClock)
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
    sift_errors: int = 0          # error replies (model mismatch, bad frame), replies of another model, bad scores
    sift_unreadable: int = 0      # replies on sift_reply that are not a readable SiftReply
    sift_late_replies: int = 0
    sift_unavailable: int = 0
    sift_overloaded: int = 0      # unsure frames not sent (max_pending_sift) or refused by the SIFT node's full queue
    sift_gated: int = 0           # unsure frames the temporal gate decided by CRFH (their place backed by the filter)
    internal_errors: int = 0      # caught in callbacks and the worker (common.internal_errors), logged
    frames_lost: int = 0          # frames DDS reports lost before they reached the node (message_lost event)
    qos_incompatible: int = 0     # image publishers found with a QoS this subscription cannot match
    filter_restarts: int = 0      # frames stamped before the previous one: the temporal filter starts over


class PlaceNode(Node):
    """Camera subscriber: publishes hypotheses, decisions, the current place and diagnostics."""

    def __init__(self, **kwargs):
        super().__init__('place_node', **kwargs)
        self.callback_errors: dict[str, int] = {}     # counted by `guarded`
        model = declare(self, ParameterSpec(
            'model', '', 'model folder (model.json + npz); empty: the bundled share/place_recognition/models/default'))
        method = declare(self, ParameterSpec(
            'method', '', f"multi-class method, one of {', '.join(METHODS)}; empty: the model's default"))
        compressed = declare(self, ParameterSpec(
            'compressed', False, 'subscribe to sensor_msgs/CompressedImage on image/compressed instead of Image on '
                                 'image'))
        self._queue_size = declare(self, ParameterSpec(
            'queue_size', 2, 'frames waiting for CRFH; when full the oldest is dropped and counted', low=1, high=100))
        self._max_pending = declare(self, ParameterSpec(
            'max_pending_sift', 8, 'SIFT requests in flight; beyond it an unsure frame is decided by CRFH, flagged '
                                   'sift: overloaded', low=1, high=1000))
        debug_image = declare(self, ParameterSpec(
            'debug_image', False, 'publish ~/debug_image (the frame with the decision and ranking bars)'))
        self._max_pixels = declare(self, max_image_pixels_spec())

        self.model = load_model(model)
        method = method or self.model.default_method
        if method not in METHODS:
            raise StartupError(f"parameter 'method' = {method!r}: expected one of {', '.join(METHODS)} or empty")
        try:
            self.cascade = Cascade(self.model, method)
        except ValueError as e:                  # ModelError: a method the model marks not usable
            raise StartupError(f"parameter 'method' = {method!r}: {e}") from None
        cal = getattr(self.model, 'calibration', None)
        model_gate = cal.gate.get(method) if cal is not None and cal.temporal else None
        self._runtime = {spec.name: spec for spec in (
            ParameterSpec('tau', float(self.cascade.tau),
                          "confidence threshold: SIFT is asked for frames with CRFH confidence below it and for frames "
                          "CRFH finds novel (novelty > 1: CRFH alone cannot call a frame unknown), never for "
                          "uninformative ones (default: the model's tau for the method; .inf: every frame; -.inf: "
                          "only the novel ones); changeable at run time", read_only=False, finite=False),
            ParameterSpec('sift_timeout', 0.5, 'seconds to wait for the SIFT node before deciding by CRFH alone '
                                               '(flagged sift: timeout); changeable at run time',
                          read_only=False, low=0.01, high=60.0),
            ParameterSpec('temporal_gate', float(model_gate or 0.0),
                          "an unsure frame whose CRFH place has at least this probability under the temporal filter's "
                          "prior is decided by CRFH, without SIFT (flagged 'temporal gate'); 0: off (default: the "
                          "model's gate for the method, 0 when it has none); changeable at run time",
                          read_only=False, low=0.0, high=1.0))}
        self.cascade.tau = declare(self, self._runtime['tau'])
        self.sift_timeout = declare(self, self._runtime['sift_timeout'])
        self._gate = TemporalGate(declare(self, self._runtime['temporal_gate']) or None)
        self.add_pre_set_parameters_callback(integers_as_doubles(self._runtime.values()))
        self.add_on_set_parameters_callback(self._on_set_parameters)

        self._needs_remote = REMOTE_CUE in self.model.cue_names
        self._lock = threading.Condition()
        self._queue: deque[Frame] = deque()
        self._pending: dict[int, Pending] = {}
        self._ready: dict[int, tuple] = {}
        self._skipped: set[int] = set()
        self._next_release = 0
        self._seq = itertools.count()
        self._request_ids = itertools.count(1)
        self._stamps = StampClock()
        self.counters = Counters()
        self._history: deque[Counters] = deque(maxlen=WARN_WINDOW)   # counters at the last diagnostics ticks
        self._latency_hypothesis, self._latency_decision = Rolling(), Rolling()
        self._latency_sift_decision = Rolling()
        self._hardware_id = 'camera'
        self._current_place: str | None = None
        self._last_frame: float | None = None          # time.monotonic() of the last frame received
        self._image_problem: str | None = None         # the "no frames" reason last logged
        self._filter = self._temporal_filter(method)

        self._hypothesis_pub = self.create_publisher(String, '~/hypothesis', RELIABLE_QOS)
        self._decision_pub = self.create_publisher(String, '~/decision', RELIABLE_QOS)
        self._place_pub = self.create_publisher(String, '~/place', LATCHED_QOS)
        self._places_pub = self.create_publisher(String, '~/places', LATCHED_QOS)
        self._diag_pub = diagnostics_publisher(self)
        self._debug_pub = self.create_publisher(Image, '~/debug_image', QoSProfile(depth=2)) if debug_image else None
        if self._needs_remote:
            self._request_pub = self.create_publisher(String, 'sift_request', RELIABLE_QOS)
            self._reply_sub = self.create_subscription(String, 'sift_reply', self._on_reply, RELIABLE_QOS)
        self._image_sub, self._image_qos = self._subscribe_images(compressed)
        self._sift_connected = False
        self._publish_places()
        self._diag_timer = self.create_timer(1.0, self._publish_diagnostics)
        if self._needs_remote:
            self._sift_watch = self.create_timer(SIFT_WATCH_PERIOD, self._watch_sift_node)
        self._worker = Worker('place_node.crfh', self._work, self.get_logger(), alive=lambda: context_ok(self)).start()
        gate = self._gate.threshold if self._filter is not None else None
        self.get_logger().info(
            f'model {self.model.identity} ({len(self.model.places)} places: {", ".join(self.model.places)}; cues '
            f'{"+".join(self.model.cue_names)}), method {method}, tau {self.cascade.tau:.4g}, temporal gate '
            f'{"off" if gate is None else f"{gate:g}"}, listening on {self._image_sub.topic_name} '
            f'({qos_text(self._image_qos)})')

    def _subscribe_images(self, compressed: bool):
        """The camera subscription, its QoS settable by `qos_overrides.<topic>.subscription.*` (read-only
        parameters rclpy declares), with the events that tell why frames do not arrive."""
        topic = 'image/compressed' if compressed else 'image'
        qos = image_qos()
        events = SubscriptionEventCallbacks(incompatible_qos=self._on_incompatible_qos,
                                            message_lost=self._on_frames_lost)
        try:
            with warnings.catch_warnings():          # rclpy warns of depth 0 itself; _check_image_qos says it
                warnings.simplefilter('ignore', UserWarning)
                sub = self.create_subscription(
                    CompressedImage if compressed else Image, topic, self._on_image, qos,
                    qos_overriding_options=QoSOverridingOptions.with_default_policies(callback=_check_image_qos),
                    event_callbacks=events)
        except (ParameterException, InvalidQosOverridesError, RuntimeError, ValueError) as e:
            raise StartupError(f'parameters qos_overrides.{self.resolve_topic_name(topic)}.subscription.'
                               f'{{reliability,history,depth}}: {one_line(e, whole=True)}') from None
        return sub, qos

    def _qos_parameter(self, policy: str = 'reliability') -> str:
        return f'qos_overrides.{self._image_sub.topic_name}.subscription.{policy}'

    # ------------------------------------------------------------------ parameters
    def _on_set_parameters(self, params) -> SetParametersResult:
        updates = {}
        for p in params:
            spec = self._runtime.get(p.name)
            if spec is None:
                continue
            try:
                updates[p.name] = spec.check(p.value)
            except ValueError as e:
                return SetParametersResult(successful=False, reason=f'{p.name} {e}')
        with self._lock:
            if 'tau' in updates:
                self.cascade.tau = updates['tau']
            if 'sift_timeout' in updates:
                self.sift_timeout = updates['sift_timeout']
            if 'temporal_gate' in updates:
                self._gate.threshold = updates['temporal_gate'] or None
        if 'tau' in updates:
            self.get_logger().info(f'tau set to {updates["tau"]:.4g}')
        if 'temporal_gate' in updates:
            gate = updates['temporal_gate'] or None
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
        received = time.monotonic()
        dropped = None
        with self._lock:
            frame = Frame(next(self._seq), msg, received, self._stamps(msg.header.stamp, received))
            self._last_frame = received
            self.counters.frames_in += 1
            self._queue.append(frame)
            while len(self._queue) > self._queue_size:
                dropped = self._queue.popleft()
                self.counters.frames_dropped += 1
                self._skip(dropped.seq)
            total = self.counters.frames_dropped
            self._lock.notify()
        if dropped is not None:
            self.get_logger().warn(f'queue full (queue_size {self._queue_size}): frame {dropped.seq} dropped, {total} '
                                   'so far (frames come faster than CRFH runs)', throttle_duration_sec=5.0)

    @guarded
    def _on_incompatible_qos(self, info) -> None:
        """A publisher on the image topic this subscription cannot match (e.g. a best-effort camera)."""
        policy = getattr(info.last_policy_kind, 'name', str(info.last_policy_kind)).replace('RMW_QOS_POLICY_', '')
        with self._lock:
            self.counters.qos_incompatible = int(info.total_count)
        hint = (f'; for a best-effort camera set {self._qos_parameter()}:=best_effort'
                if self._image_qos.reliability == ReliabilityPolicy.RELIABLE and policy == 'RELIABILITY' else '')
        self.get_logger().warn(f'a publisher on {self._image_sub.topic_name} offers a QoS this subscription '
                               f'({qos_text(self._image_qos)}) cannot match ({policy.lower()}): its frames are not '
                               f'received{hint}', throttle_duration_sec=5.0)

    @guarded
    def _on_frames_lost(self, info) -> None:
        """DDS lost frames before they reached the node (best effort: large frames are lost in pieces)."""
        with self._lock:
            self.counters.frames_lost = int(info.total_count)
        self.get_logger().warn(f'{info.total_count} frames on {self._image_sub.topic_name} lost in transport so far '
                               f'({qos_text(self._image_qos)}); a reliable subscription receives them from a '
                               f'reliable camera ({self._qos_parameter()})', throttle_duration_sec=5.0)

    @guarded
    def _on_reply(self, msg) -> None:
        try:
            reply = SiftReply.from_json(msg.data)
        except ProtocolError as e:
            with self._lock:
                self.counters.sift_unreadable += 1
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
            if reply.error is not None and reply.error.split(':', 1)[0].strip() == OVERLOADED:
                self.counters.sift_overloaded += 1           # the SIFT node's queue was full: shed at once
                flags.append(f'sift: {OVERLOADED}')
                self.get_logger().warn(f'SIFT node {reply.node} is overloaded: frame {pending.frame.seq} decided by '
                                       f'CRFH, flagged sift: {OVERLOADED}', throttle_duration_sec=5.0)
            elif reply.error is not None:
                self.counters.sift_errors += 1
                flags.append(f'sift: {reply.error}')
                self.get_logger().warn(f'SIFT node {reply.node}: {reply.error}', throttle_duration_sec=5.0)
            elif reply.model != self.model.identity:
                self.counters.sift_errors += 1
                flags.append(f'sift: model mismatch: the reply names model {reply.model}, this node holds '
                             f'{self.model.identity}')
                self.get_logger().warn(f'SIFT node {reply.node} replies with model {reply.model}; this node holds '
                                       f'{self.model.identity}: its scores are not used', throttle_duration_sec=5.0)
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
        overdue = [r for r, p in self._pending.items() if p.deadline <= now]
        for request_id in overdue:
            pending = self._pending.pop(request_id)
            self.counters.sift_timeouts += 1
            self._finish(pending.frame, pending.state, pending.tau, ['sift: timeout'])
        if overdue:
            self.get_logger().warn(f'no SIFT reply within {self.sift_timeout:g} s (request {overdue[-1]}): decided by '
                                   f'CRFH, flagged sift: timeout ({self.counters.sift_timeouts} timeouts so far)',
                                   throttle_duration_sec=5.0)

    def _process(self, frame: Frame) -> None:
        msg = frame.msg
        try:
            image = decode_frame(msg, isinstance(msg, CompressedImage), self._max_pixels)
            frame.image = image if self._debug_pub is not None else None
            image, state = self.cascade.prepare(image)       # to the training frames' width (framesize.py)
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
            gated = self._gate.flag(self._filter, state, frame.stamp) if unsure else None
            if not unsure:
                self._finish(frame, state, tau, [])
            elif gated:
                self.counters.sift_gated += 1
                self._finish(frame, state, tau, [gated])
            elif not self._sift_reachable():
                self.counters.sift_unavailable += 1
                self._finish(frame, state, tau, ['sift: no SIFT node'])
            elif len(self._pending) >= self._max_pending:
                self.counters.sift_overloaded += 1
                self._finish(frame, state, tau, [f'sift: {OVERLOADED}'])
                self.get_logger().warn(f'{len(self._pending)} SIFT requests in flight (max_pending_sift): frame '
                                       f'{frame.seq} decided by CRFH, flagged sift: {OVERLOADED}',
                                       throttle_duration_sec=5.0)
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
                    last = self._filter.last_stamp
                    if last is not None and frame.stamp < last:
                        self.counters.filter_restarts += 1
                        self.get_logger().warn(
                            f'frame {frame.seq} is stamped {frame.stamp:.3f} s, before the previous frame '
                            f'({last:.3f} s): the temporal filter starts over ({self.counters.filter_restarts} '
                            'restarts so far)', throttle_duration_sec=5.0)
                    place = self._filter.update(result, frame.stamp).label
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
        from place_recognition.reliability.temporal import TemporalFilter
        return TemporalFilter.from_model(self.model, method)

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
        from place_recognition.nodes.debug_image import render
        picture = render(frame.image, result.label, result.confidence, result.confident, result.ranking,
                         result.tau, result.cues, result.flags)
        msg = Image(header=frame.msg.header, height=picture.shape[0], width=picture.shape[1], encoding='bgr8',
                    is_bigendian=0, step=picture.shape[1] * 3, data=picture.tobytes())
        self._debug_pub.publish(msg)

    # ------------------------------------------------------------------ diagnostics (executor thread, 1 Hz)
    def _sift_reachable(self) -> bool:
        """A SIFT node is there: its request subscription and its reply publisher are both matched (a
        passive subscriber on sift_request, such as a bag recorder, is not a SIFT node)."""
        return self._request_pub.get_subscription_count() > 0 and self._reply_sub.get_publisher_count() > 0

    @guarded
    def _watch_sift_node(self) -> None:
        """Log (and say on ~/places) when a SIFT node becomes reachable (`_sift_reachable`, the test every
        unsure frame uses too) and when it goes away: until then unsure frames are decided on CRFH alone,
        flagged."""
        connected = self._sift_reachable()
        if connected == self._sift_connected:
            return
        self._sift_connected = connected
        self._publish_places()                 # ~/places says it too (latched: replay waits on it)
        if connected:
            self.get_logger().info(f'SIFT node connected on {self._request_pub.topic_name}')
        else:
            self.get_logger().warn(f'SIFT node gone from {self._request_pub.topic_name}: unsure frames are '
                                   'decided on CRFH alone (flagged) until it is back')

    def _no_frames(self) -> str:
        """Why no frame arrived within the window: no publisher, only publishers this subscription cannot
        match, or matched publishers whose frames do not come."""
        topic = self._image_sub.topic_name
        matched = self._image_sub.get_publisher_count()
        if matched:
            text = f'no frames for {WARN_WINDOW} s from {matched} matched publisher(s) on {topic}'
            if self._image_qos.reliability != ReliabilityPolicy.RELIABLE:
                text += f' ({qos_text(self._image_qos)}: large frames can be lost in transport)'
            return text
        others = self.get_publishers_info_by_topic(topic)
        if not others:
            return f'no frames: no publisher on {topic}'
        best_effort = sum(o.qos_profile.reliability == ReliabilityPolicy.BEST_EFFORT for o in others)
        if best_effort and self._image_qos.reliability == ReliabilityPolicy.RELIABLE:
            return (f'no frames: {best_effort} publisher(s) on {topic} offer best effort, this subscription is '
                    f'reliable (set {self._qos_parameter()}:=best_effort)')
        return f'no frames: {len(others)} publisher(s) on {topic} with a QoS this subscription cannot match'

    def _watch_frames(self, window_full: bool, frames_in_window: int) -> str | None:
        """The "no frames" problem of this tick (None while frames come), logged when it starts or changes."""
        problem = self._no_frames() if window_full and frames_in_window == 0 else None
        if problem != self._image_problem:
            if problem is not None:
                self.get_logger().warn(problem, throttle_duration_sec=30.0)
            elif self._image_problem is not None:
                self.get_logger().info(f'frames arrive on {self._image_sub.topic_name}')
            self._image_problem = problem
        return problem

    @guarded
    def _publish_diagnostics(self) -> None:
        with self._lock:
            c = self.counters
            c.internal_errors = internal_errors(self.callback_errors, self._worker)
            snapshot = Counters(**{k: (dict(v) if isinstance(v, dict) else v) for k, v in vars(c).items()})
            window_full = len(self._history) == WARN_WINDOW
            last = self._history[0] if self._history else Counters()
            self._history.append(snapshot)
            queued, pending = len(self._queue), len(self._pending)
            tau, timeout = self.cascade.tau, self.sift_timeout
            gate = self._gate.threshold if self._filter is not None else None     # no filter: nothing to gate on
            age = time.monotonic() - self._last_frame if self._last_frame is not None else math.nan

        def grown(name: str) -> int:
            return getattr(snapshot, name) - getattr(last, name)
        problems = []                     # within the last WARN_WINDOW seconds
        no_frames = self._watch_frames(window_full, grown('frames_in'))
        if no_frames:
            problems.append(no_frames)
        if grown('sift_timeouts') or grown('sift_unavailable'):
            problems.append('SIFT node does not answer')
        for counter, what in (('frames_lost', 'frames lost in transport'), ('frames_dropped', 'frames dropped'),
                              ('sift_errors', 'SIFT errors'), ('sift_unreadable', 'unreadable SIFT replies'),
                              ('sift_overloaded', 'frames decided without SIFT (overloaded)'),
                              ('frames_bad', 'bad frames'),
                              ('filter_restarts', 'temporal filter restarts (stamps went back)'),
                              ('internal_errors', 'internal errors (see the log)')):
            if grown(counter):
                problems.append(f'{grown(counter)} {what}')
        level = WARN if problems else OK
        if grown('frames_bad') and not grown('hypotheses'):       # every frame of the window was bad
            level = ERROR
        sift_fraction = snapshot.sift_requests / snapshot.hypotheses if snapshot.hypotheses else math.nan
        values = [
            ('frames in', snapshot.frames_in), ('frames dropped', snapshot.frames_dropped),
            ('frames bad', snapshot.frames_bad),
            *[(f'frames bad: {k}', v) for k, v in sorted(snapshot.bad_by_kind.items())],
            ('frames lost in transport', snapshot.frames_lost),
            ('hypotheses', snapshot.hypotheses), ('decisions', snapshot.decisions),
            ('frames uninformative', snapshot.uninformative),
            ('fraction of frames that needed SIFT', sift_fraction),
            ('SIFT requests', snapshot.sift_requests), ('SIFT replies', snapshot.sift_replies),
            ('SIFT timeouts', snapshot.sift_timeouts), ('SIFT errors', snapshot.sift_errors),
            ('SIFT unreadable replies', snapshot.sift_unreadable),
            ('SIFT late replies', snapshot.sift_late_replies), ('SIFT node absent', snapshot.sift_unavailable),
            ('SIFT overloaded', snapshot.sift_overloaded), ('SIFT skipped by temporal gate', snapshot.sift_gated),
            ('temporal filter restarts', snapshot.filter_restarts),
            ('internal errors', snapshot.internal_errors),
            ('hypothesis latency p50 ms', self._latency_hypothesis.percentile(50)),
            ('hypothesis latency p95 ms', self._latency_hypothesis.percentile(95)),
            ('decision latency p50 ms', self._latency_decision.percentile(50)),
            ('decision latency p95 ms', self._latency_decision.percentile(95)),
            ('SIFT decision latency p95 ms', self._latency_sift_decision.percentile(95)),
            ('queued frames', queued), ('pending SIFT requests', pending),
            ('seconds since the last frame', age), ('image topic', self._image_sub.topic_name),
            ('image QoS', qos_text(self._image_qos)),
            ('image publishers matched', self._image_sub.get_publisher_count()),
            ('image publishers incompatible', snapshot.qos_incompatible),
            ('SIFT node connected', ('yes' if self._sift_connected else 'no') if self._needs_remote else 'not needed'),
            ('tau', tau), ('sift_timeout s', timeout), ('temporal_gate', gate if gate is not None else 'off'),
            ('max_image_pixels', self._max_pixels), ('method', self.cascade.method), ('model', self.model.identity),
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
