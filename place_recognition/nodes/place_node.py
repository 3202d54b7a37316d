"""`place_node`: the camera subscriber. CRFH on every frame, SIFT from `sift_node` only when unsure, G-DAS.

A thin ROS shell over `runtime.streaming.StreamingCascade` (the engine `classify`, `bench`, `replay`'s
offline comparison and the demo run synchronously): the image callback stamps and queues the frame
(bounded; the oldest is dropped and counted under overload); one worker thread decodes it, runs the
first cue and hands it to the engine, publishes the hypothesis on `~/hypothesis`, sends the SIFT
requests the engine asks for and publishes the decisions it releases, in frame order, on
`~/decision` (with `~/place`, the filtered room); SIFT replies and timeouts go back to the engine.
Diagnostics count what the node and the engine saw.

The `model` parameter (and `~/reload`) swaps the model without a restart: the new one loads in a thread
(`model_swap.ModelLoader`) while the old one goes on deciding; between two frames the worker switches to a
new streaming cascade of the new model. Frames the old one holds (waiting for SIFT) are decided by it, and
its decisions still go first: the new cascade's wait until the old one is done. Every hypothesis,
decision and SIFT request names the model it belongs to. A load that fails leaves the old model running.

The image subscription is reliable by default (large frames from a reliable camera arrive; a
best-effort one is not matched, and the node says so); `qos_overrides.<image topic>.subscription.
reliability|history|depth` change it, as for any ROS 2 node that declares its QoS overrides.
"""
from __future__ import annotations

import itertools
import threading
import time
from collections import deque
from dataclasses import dataclass
from typing import Any

from rcl_interfaces.msg import SetParametersResult
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import CompressedImage, Image
from std_msgs.msg import String

from place_recognition.cues.output import CueOutput
from place_recognition.data.frames import decode_frame
from place_recognition.data.images import FrameError
from place_recognition.nodes.common import (
    Rolling,
    StartupError,
    Worker,
    context_ok,
    declare,
    diagnostics_publisher,
    guarded,
    integers_as_doubles,
    load_model,
    run,
)
from place_recognition.nodes.image_input import (
    qos_parameter,
    qos_text,
    subscribe_images,
)
from place_recognition.nodes.model_swap import (
    ModelLoader,
    resolve_model_path,
)
from place_recognition.nodes.place_diagnostics import PlaceDiagnostics
from place_recognition.nodes.place_parameters import runtime_specs, startup_specs
from place_recognition.nodes.place_status import (
    WARN_WINDOW,
    Counters,
)
from place_recognition.nodes.place_swap import REMOTE_CUE, Active, PlaceModelSwap, Swap
from place_recognition.runtime.cascade import Cascade
from place_recognition.runtime.stamps import StampClock, StampGaps
from place_recognition.runtime.streaming import Update as StreamUpdate
from place_recognition.svm.multiclass import METHODS
from place_recognition.wire.decisions import PlaceDecision, PlaceSet, Stamp
from place_recognition.wire.sift import (
    OVERLOADED,
    ProtocolError,
    SiftReply,
    SiftRequest,
)

SIFT_WATCH_PERIOD = 0.2   # s between checks whether a SIFT node is reachable (logged when that changes)

RELIABLE_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=50, reliability=ReliabilityPolicy.RELIABLE,
                          durability=DurabilityPolicy.VOLATILE)
LATCHED_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1, reliability=ReliabilityPolicy.RELIABLE,
                         durability=DurabilityPolicy.TRANSIENT_LOCAL)


@dataclass
class Frame:
    """One camera frame as the node holds it (the payload the streaming cascade carries)."""

    seq: int
    msg: Any
    received: float                   # time.monotonic() when the callback queued it
    stamp: float = 0.0                # seconds for the temporal filter (runtime.stamps.StampClock)
    image: Any = None                 # decoded BGR frame (kept for the debug image)
    model: str = ''                   # identity of the model that took it (set when it enters a cascade)


class PlaceNode(PlaceModelSwap, PlaceDiagnostics, Node):
    """Camera subscriber: publishes hypotheses, decisions, the current place and diagnostics."""

    def __init__(self, **kwargs):
        super().__init__('place_node', **kwargs)
        self.callback_errors: dict[str, int] = {}     # counted by `guarded`
        given = {spec.name: declare(self, spec) for spec in startup_specs()}
        self._queue_size, self._max_pixels = given['queue_size'], given['max_image_pixels']
        method = given['method']
        self._method = method
        self.model = load_model(given['model'])
        self._model_path = given['model']          # the value of `model` that the running model came from
        method = method or self.model.default_method
        if method not in METHODS:
            raise StartupError(f"parameter 'method' = {method!r}: expected one of {', '.join(METHODS)} or empty")
        try:
            self.cascade = Cascade(self.model, method)
        except ValueError as e:                  # ModelError: a method the model marks not usable
            raise StartupError(f"parameter 'method' = {method!r}: {e}") from None
        cal = getattr(self.model, 'calibration', None)
        model_gate = cal.gate.get(method) if cal is not None and cal.temporal else None
        self._runtime = runtime_specs(self.cascade.tau, model_gate)
        self.cascade.tau = declare(self, self._runtime['tau'])
        self.sift_timeout = declare(self, self._runtime['sift_timeout'])
        gate = declare(self, self._runtime['temporal_gate']) or None
        self.add_pre_set_parameters_callback(integers_as_doubles(self._runtime.values()))
        self.add_on_set_parameters_callback(self._on_set_parameters)

        self._needs_remote = REMOTE_CUE in self.model.cue_names
        self._stream_options = {'max_pending': given['max_pending_sift'], 'absent_after': given['sift_absent_after'],
                                'probe_period': given['sift_probe_period']}
        self._active = Active(self.model, resolve_model_path(self._model_path), self.cascade)
        self._attach(self._active, self._temporal_filter(self.model, method), gate, first_id=1)
        self._retiring: list[Active] = []          # models swapped out, deciding the frames they hold
        self._backlog: list = []                   # the current cascade's decisions waiting for the retiring ones
        self._retired_counts: dict[str, int] = {}  # stream counts of the cascades dropped after a swap
        self._next_request_id = 1
        self._ready: tuple | None = None           # a loaded model for the worker to switch to
        self._loader = ModelLoader('place_node.model')
        self.swap = Swap()
        self._first_of_model = False
        self._lock = threading.Condition()
        self._queue: deque[Frame] = deque()
        self._seq = itertools.count()
        self._stamps, self._gaps = StampClock(), StampGaps()
        self.counters = Counters()
        self._history: deque[dict] = deque(maxlen=WARN_WINDOW)   # counts at the last diagnostics ticks
        self._latency_hypothesis, self._latency_decision = Rolling(), Rolling()
        self._latency_sift_decision = Rolling()
        self._hardware_id = 'camera'
        self._current_place: str | None = None
        self._last_frame: float | None = None          # time.monotonic() of the last frame received
        self._image_problem: str | None = None         # the "no frames" reason last logged
        self._sift_matched = 0                         # SIFT request subscriptions matched at the last watch

        self._hypothesis_pub = self.create_publisher(String, '~/hypothesis', RELIABLE_QOS)
        self._decision_pub = self.create_publisher(String, '~/decision', RELIABLE_QOS)
        self._place_pub = self.create_publisher(String, '~/place', LATCHED_QOS)
        self._places_pub = self.create_publisher(String, '~/places', LATCHED_QOS)
        from std_srvs.srv import Trigger
        self._reload_srv = self.create_service(Trigger, '~/reload', self._on_reload)
        self._diag_pub = diagnostics_publisher(self)
        self._debug_pub = self.create_publisher(Image, '~/debug_image', QoSProfile(depth=2)) if given['debug_image'] else None
        if self._needs_remote:
            self._request_pub = self.create_publisher(String, 'sift_request', RELIABLE_QOS)
            self._reply_sub = self.create_subscription(String, 'sift_reply', self._on_reply, RELIABLE_QOS)
        self._image_sub, self._image_qos = subscribe_images(self, given['compressed'], self._on_image,
                                                            self._on_incompatible_qos, self._on_frames_lost)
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


    # ------------------------------------------------------------------ parameters
    def _on_set_parameters(self, params) -> SetParametersResult:
        updates = {}
        for p in params:
            if p.name == 'model':
                if p.value == self._model_path:
                    continue                            # the running model (~/reload loads it again)
                problem = self._swap_problem(p.value)
                if problem is not None:
                    self._refused(problem)
                    return SetParametersResult(successful=False, reason=problem)
                self.get_logger().info(f'loading model {resolve_model_path(p.value)}; model '
                                       f'{self.model.identity} decides until it is in')
                continue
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
                self.sift_timeout = self.engine.timeout = updates['sift_timeout']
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
        stamp = msg.header.stamp
        with self._lock:
            frame = Frame(next(self._seq), msg, received, self._stamps(stamp.sec, stamp.nanosec, received))
            self._last_frame = received
            self.counters.frames_in += 1
            missed = self._gaps.add(stamp.sec, stamp.nanosec)
            self.counters.frames_missed += missed
            self._queue.append(frame)
            while len(self._queue) > self._queue_size:
                dropped = self._queue.popleft()
                self.counters.frames_dropped += 1
            total = self.counters.frames_dropped
            self._lock.notify()
        if missed:
            self.get_logger().warn(f'{missed} frames missing before frame {frame.seq} (a gap of its stamp to the '
                                   f'previous one; {self.counters.frames_missed} so far)', throttle_duration_sec=5.0)
        if dropped is not None:
            self.get_logger().warn(f'queue full (queue_size {self._queue_size}): frame {dropped.seq} dropped, {total} '
                                   'so far (frames come faster than CRFH runs)', throttle_duration_sec=5.0)

    @guarded
    def _on_incompatible_qos(self, info) -> None:
        """A publisher on the image topic this subscription cannot match (e.g. a best-effort camera)."""
        policy = getattr(info.last_policy_kind, 'name', str(info.last_policy_kind)).replace('RMW_QOS_POLICY_', '')
        with self._lock:
            self.counters.qos_incompatible = int(info.total_count)
        hint = (f'; for a best-effort camera set {qos_parameter(self._image_sub)}:=best_effort'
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
                               f'reliable camera ({qos_parameter(self._image_sub)})', throttle_duration_sec=5.0)

    @guarded
    def _on_reply(self, msg) -> None:
        """A SIFT reply: its scores, or why there are none, go to the streaming cascade."""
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
            owner = next((a for a in self._engines() if a.engine.holds(reply.request_id)), self._active)
        model = owner.model
        output, failure, overloaded, error = None, None, False, None
        if reply.error is not None and reply.error.split(':', 1)[0].strip() == OVERLOADED:
            failure, overloaded = f'sift: {OVERLOADED}', True     # the SIFT node's queue was full: shed at once
            self.get_logger().warn(f'SIFT node {reply.node} is overloaded: request {reply.request_id} decided by '
                                   f'CRFH, flagged sift: {OVERLOADED}', throttle_duration_sec=5.0)
        elif reply.error is not None:
            failure = error = f'sift: {reply.error}'
            self.get_logger().warn(f'SIFT node {reply.node}: {reply.error}', throttle_duration_sec=5.0)
        elif reply.model != model.identity:
            failure = error = (f'sift: model mismatch: the reply names model {reply.model}, this node holds '
                               f'{model.identity}')
            self.get_logger().warn(f'SIFT node {reply.node} replies with model {reply.model}; the frame was taken by '
                                   f'model {model.identity}: its scores are not used', throttle_duration_sec=5.0)
        else:
            try:
                output = CueOutput.from_dict(reply.output, len(model.places))
            except ValueError as e:
                failure = error = f'sift: bad reply ({e})'
        with self._lock:
            update = owner.engine.answer(reply.request_id, output, failure=failure, overloaded=overloaded)
            if not update.late:
                self.counters.sift_errors += int(error is not None or update.bad_reply is not None)
            self._handle(update, owner)

    # ------------------------------------------------------------------ worker thread
    def _work(self, stop: threading.Event) -> None:
        with self._lock:
            while not self._queue and not stop.is_set() and not self._switch_due():
                deadline = min((d for a in self._engines() if (d := a.engine.next_deadline()) is not None),
                               default=None)
                now = time.monotonic()
                if deadline is not None and deadline <= now:
                    break
                self._lock.wait(timeout=None if deadline is None else deadline - now)
            if self._switch_due():
                self._switch()
            for active in self._engines():
                self._handle(active.engine.expire(time.monotonic()), active)
            frame = self._queue.popleft() if self._queue else None
        if frame is not None and not stop.is_set():
            self._process(frame)

    def _process(self, frame: Frame) -> None:
        """Decode and run the first cue (outside the lock), then hand the frame to the streaming cascade."""
        msg = frame.msg
        try:
            image = decode_frame(msg, isinstance(msg, CompressedImage), self._max_pixels)
            frame.image = image if self._debug_pub is not None else None
            prepared = self.engine.prepare(image)
        except FrameError as e:
            self._bad_frame(frame, e.kind, str(e))
            return
        except ValueError as e:                        # e.g. smaller than the CRFH skip border allows
            self._bad_frame(frame, 'unusable image', str(e))
            return
        self._hardware_id = msg.header.frame_id or self._hardware_id
        with self._lock:
            frame.model = self.model.identity      # the worker switches models between frames only
            if self._first_of_model:
                self.swap.first_frame, self._first_of_model = frame.seq, False
            update = self.engine.submit(prepared, frame.stamp, payload=frame, tau=self.cascade.tau)
            hypothesis = update.hypothesis
            self._publish(self._hypothesis_pub, hypothesis, 'hypothesis', frame)
            self.counters.hypotheses += 1
            self.counters.uninformative += int(hypothesis.uninformative)
            self._handle(update, self._active)
        if hypothesis.uninformative:
            self.get_logger().warn(f'frame {frame.seq} is uninformative ({", ".join(hypothesis.quality["reasons"])}):'
                                   ' decided unknown', throttle_duration_sec=5.0)

    def _bad_frame(self, frame: Frame, kind: str, text: str) -> None:
        self.get_logger().warn(f'frame {frame.seq} not classified: {text}', throttle_duration_sec=5.0)
        with self._lock:
            self.counters.frames_bad += 1
            self.counters.bad_by_kind[kind] = self.counters.bad_by_kind.get(kind, 0) + 1

    # ------------------------------------------------------------------ what the cascade says (lock held)
    def _handle(self, update: StreamUpdate, active: Active) -> None:
        """Send the update's requests and publish its decisions (in frame order), with their log lines."""
        for request in update.requests:
            frame = request.payload
            doc = SiftRequest.from_image_msg(frame.msg, request_id=request.request_id,
                                             client=self.get_fully_qualified_name(), model=active.model.identity)
            self._request_pub.publish(String(data=doc.to_json()))
            self._next_request_id = max(self._next_request_id, request.request_id + 1)
        if update.requests:
            self._lock.notify()                      # the worker's wait must see the new deadline
        stats = active.engine.stats
        if update.timed_out:
            self.get_logger().warn(f'no SIFT reply within {self.sift_timeout:g} s (request '
                                   f'{update.timed_out[-1].request_id}): decided by CRFH, flagged sift: timeout '
                                   f'({stats.sift_timeouts} timeouts so far)', throttle_duration_sec=5.0)
        if update.absent:
            self.get_logger().warn(f'{self.engine.absent_after} SIFT timeouts in a row: the SIFT node counts as '
                                   f'absent; unsure frames are decided by CRFH at once (flagged sift: absent), '
                                   f'probed every {self.engine.probe_period:g} s')
        if update.back:
            self.get_logger().info('the SIFT node answers again: unsure frames are sent to it again')
        if active is self._active and self._retiring:
            self._backlog += update.decisions       # after the frames the old model still holds
            return
        for decision in update.decisions:
            self._release(decision)
        if active is not self._active:
            for old in [a for a in self._retiring if not a.engine.undecided]:
                self._retiring.remove(old)
                self._retire(old)
            if not self._retiring:
                backlog, self._backlog = self._backlog, []
                for decision in backlog:
                    self._release(decision)

    def _release(self, decision) -> None:
        frame, result = decision.payload, decision.result
        if decision.restarted_after is not None:
            self.get_logger().warn(
                f'frame {frame.seq} is stamped {frame.stamp:.3f} s, before the previous frame '
                f'({decision.restarted_after:.3f} s): the temporal filter starts over '
                f'({self.engine.stats.filter_restarts} restarts so far)', throttle_duration_sec=5.0)
        if decision.refused == f'sift: {OVERLOADED}':
            self.get_logger().warn(f'{self.engine.max_pending} SIFT requests in flight (max_pending_sift): frame '
                                   f'{frame.seq} decided by CRFH, flagged sift: {OVERLOADED}',
                                   throttle_duration_sec=5.0)
        latency = self._publish(self._decision_pub, result, 'decision', frame)
        self._latency_decision.add(latency)
        if len(result.cues) > 1:
            self._latency_sift_decision.add(latency)
        place = decision.place if decision.place is not None else result.label
        if place != self._current_place:
            self._current_place = place
            self._place_pub.publish(String(data=place))
        if self._debug_pub is not None and frame.image is not None:
            self._publish_debug(frame, result)
        frame.image = None

    def _temporal_filter(self, model, method: str, quiet: bool = False):
        """The model's temporal filter (None for a model without temporal calibration)."""
        if not getattr(model.calibration, 'temporal', None):
            if not quiet:
                self.get_logger().info('model has no temporal calibration: ~/place follows the per-frame decisions')
            return None
        from place_recognition.reliability.temporal import TemporalFilter
        return TemporalFilter.from_model(model, method)

    def _publish(self, publisher, result, kind: str, frame: Frame) -> float:
        header = frame.msg.header
        latency = 1000.0 * (time.monotonic() - frame.received)
        doc = PlaceDecision.from_classification(
            result, kind=kind, stamp=Stamp(int(header.stamp.sec), int(header.stamp.nanosec)),
            frame_id=header.frame_id, frame=frame.seq, latency_ms=latency, model=frame.model)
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


    def close(self) -> None:
        """Stop the worker thread (called once before the node is destroyed)."""
        self._worker.stop(self._lock)


def main(args: list[str] | None = None) -> int:
    """`ros2 run place_recognition place_node [--ros-args ...]`."""
    return run(PlaceNode, args)


if __name__ == '__main__':
    raise SystemExit(main())
