"""`place_node`: the camera subscriber. CRFH on every frame, SIFT from `sift_node` only when unsure, G-DAS.

A thin ROS shell over the model's configured stream (`runtime.streaming.StreamingCascade.from_model`, the
engine `classify --temporal`, `bench`, `replay`'s offline comparison and the demo run synchronously): the
image callback stamps and queues the frame (bounded; the oldest is dropped and counted under overload);
one worker thread decodes it, runs the first cue and hands it to the stream, publishes the hypothesis on
`~/hypothesis`, sends the SIFT requests the stream asks for and publishes the decisions it releases, in
frame order, on `~/decision` (with `~/place`, the filtered room); SIFT replies and timeouts go back to the
stream. The stream owns tau, the temporal gate and the SIFT timeout; the node's parameters set them.
Diagnostics (`place_diagnostics.py`) count what the node and the stream saw.

The `model` parameter (and `~/reload`) swaps the model without a restart (`place_swap.ModelSlots`): the new
one loads in a thread (`model_swap.ModelLoader`) while the old one goes on deciding; between two frames the
worker switches to a stream of the new model: at the tau and gate the user set (command line, params file,
at run time), and at the new model's own where the user set none, as a restart with it would. Frames the old one
holds (waiting for SIFT) are decided by it, and its decisions still go first: the new stream's wait until
the old one is done. Every hypothesis, decision and SIFT request names the model it belongs to. A load
that fails leaves the old model running.

The image subscription is reliable by default (large frames from a reliable camera arrive; a
best-effort one is not matched, and the node says so); `qos_overrides.<image topic>.subscription.
reliability|history|depth` change it, as for any ROS 2 node that declares its QoS overrides.
"""
from __future__ import annotations

import itertools
import math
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
from std_srvs.srv import Trigger

from place_recognition.cues.kernel_paths import describe, model_kernel_paths
from place_recognition.cues.output import CueOutput
from place_recognition.data.frames import decode_frame
from place_recognition.data.images import FrameError
from place_recognition.nodes.common import (
    Interrupted,
    StartupError,
    Worker,
    check_given,
    context_ok,
    declare,
    diagnostics_publisher,
    guarded,
    integers_as_doubles,
    internal_errors,
    load_model,
    loaded,
    run,
    starting,
    starting_line,
)
from place_recognition.nodes.image_input import qos_parameter, qos_text, subscribe_images
from place_recognition.nodes.model_swap import model_path_problem, resolve_model_path, set_back
from place_recognition.nodes.place_diagnostics import NodeState, PlaceDiagnostics, SiftWatch
from place_recognition.nodes.place_parameters import runtime_specs, startup_specs
from place_recognition.nodes.place_status import WARN_WINDOW, Counters  # noqa: F401 (the window, for the tests)
from place_recognition.nodes.place_swap import REMOTE_CUE, ModelSlot, ModelSlots, Swap, usable
from place_recognition.runtime.stamps import StampClock, StampGaps
from place_recognition.runtime.streaming import StreamingCascade, StreamOptions
from place_recognition.runtime.streaming import Update as StreamUpdate
from place_recognition.runtime.warm import warm_up
from place_recognition.svm.multiclass import METHODS
from place_recognition.wire.decisions import PlaceDecision, PlaceSet, Stamp
from place_recognition.wire.sift import OVERLOADED, ProtocolError, SiftReply, SiftRequest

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


class PlaceNode(Node):
    """Camera subscriber: publishes hypotheses, decisions, the current place and diagnostics.

    It composes what it runs: `slots` (the models and their streams, `place_swap.ModelSlots`), `diagnostics`
    (`place_diagnostics.PlaceDiagnostics`) and `sift_watch`; its own state is the frame queue and what it
    counts (`counters`). Everything is read and changed under `_lock` (the executor's callbacks and the
    worker thread)."""

    def __init__(self, **kwargs):
        super().__init__('place_node', **kwargs)
        self.callback_errors: dict[str, int] = {}     # counted by `guarded`
        self._closing = False                           # set by close(): a model load ending later changes nothing
        given = {spec.name: declare(self, spec) for spec in startup_specs()}
        self._queue_size, self._max_pixels = given['queue_size'], given['max_image_pixels']
        for spec in runtime_specs(0.0, None).values():      # a bad value stops the node before the model loads
            check_given(self, spec)

        # the model and its stream: tau and the temporal gate default to the model's, then the parameters own them.
        # Everything slow happens here, said at once, before the camera subscription exists (frames that came
        # meanwhile would wait in its queue and arrive in one burst, overflowing queue_size).
        self._model_path = given['model']          # the value of `model` that the running model came from
        started = time.perf_counter()
        if given['method'] and given['method'] not in METHODS:       # said before the model is loaded
            raise StartupError(f"parameter 'method' = {given['method']!r}: expected one of {', '.join(METHODS)} "
                               'or empty')
        with starting(self.get_logger(), self._model_path) as compiles:
            model = load_model(given['model'])
            method = given['method'] or model.default_method
            if method not in METHODS:
                raise StartupError(f"parameter 'method' = {method!r}: expected one of {', '.join(METHODS)} or empty")
            self._needs_remote = REMOTE_CUE in model.cue_names
            self._engine = {'remote': (REMOTE_CUE,) if self._needs_remote else (),
                            'reachable': lambda: self._sift_reachable(), 'max_pending': given['max_pending_sift'],
                            'absent_after': given['sift_absent_after'], 'probe_period': given['sift_probe_period']}
            try:
                self.slots = ModelSlots(model, resolve_model_path(self._model_path), given['method'],
                                        self._open_stream)
            except ValueError as e:                  # ModelError: a method the model marks not usable
                raise StartupError(f"parameter 'method' = {method!r}: {e}") from None
            warm_up(model, self._local_cues(model))
        loaded(self, model, time.perf_counter() - started, compiles)
        stream = self.stream
        self._runtime = runtime_specs(stream.tau, stream.gate_threshold)
        stream.tau = declare(self, self._runtime['tau'])
        stream.timeout = declare(self, self._runtime['sift_timeout'])
        stream.gate.threshold = declare(self, self._runtime['temporal_gate']) or None
        # set by the user (command line, params file, at run time): a swap keeps them; the others follow the model
        self._user_set = {name for name in self._runtime if name in getattr(self, '_parameter_overrides', {})}
        self._setting_model_values: int | None = None     # the thread that sets them to a new model's own
        self.add_pre_set_parameters_callback(integers_as_doubles(self._runtime.values()))
        self.add_on_set_parameters_callback(self._on_set_parameters)
        if stream.filter is None:
            starting_line(self, 'model has no temporal calibration: ~/place follows the per-frame decisions')

        # frames in, what the node counts
        self._lock = threading.Condition()
        self._queue: deque[Frame] = deque()
        self._seq = itertools.count()
        self._stamps, self._gaps = StampClock(), StampGaps()
        self._camera_publishers = 0                    # camera publishers matched (the matched event)
        self.counters = Counters()
        self._last_frame: float | None = None          # time.monotonic() of the last frame received
        self._current_place: str | None = None         # the last place published on ~/place
        self.sift_watch = SiftWatch()

        # topics, service, timers, the worker
        self._hypothesis_pub = self.create_publisher(String, '~/hypothesis', RELIABLE_QOS)
        self._decision_pub = self.create_publisher(String, '~/decision', RELIABLE_QOS)
        self._place_pub = self.create_publisher(String, '~/place', LATCHED_QOS)
        self._places_pub = self.create_publisher(String, '~/places', LATCHED_QOS)
        self._reload_srv = self.create_service(Trigger, '~/reload', self._on_reload)
        self._diag_pub = diagnostics_publisher(self)
        self._debug_pub = (self.create_publisher(Image, '~/debug_image', QoSProfile(depth=2))
                           if given['debug_image'] else None)
        if self._needs_remote:
            self._request_pub = self.create_publisher(String, 'sift_request', RELIABLE_QOS)
            self._reply_sub = self.create_subscription(String, 'sift_reply', self._on_reply, RELIABLE_QOS)
        self._publish_places()
        self._worker = Worker('place_node.crfh', self._work, self.get_logger(), alive=lambda: context_ok(self)).start()
        # the camera subscription last: from here on the node only says it is ready and spins
        self._image_sub, self._image_qos = subscribe_images(self, given['compressed'], self._on_image,
                                                            self._on_incompatible_qos, self._on_frames_lost,
                                                            self._on_publishers_matched)
        self.diagnostics = PlaceDiagnostics(self, self._image_sub, self._image_qos,
                                            self._max_pixels, describe(model_kernel_paths(model.cues)))
        self._diag_timer = self.create_timer(1.0, self._publish_diagnostics)
        if self._needs_remote:
            self._sift_watch_timer = self.create_timer(SIFT_WATCH_PERIOD, self._watch_sift_node)
        gate = stream.gate_threshold
        try:
            starting_line(
                self, f'model {model.identity} ({len(model.places)} places: {", ".join(model.places)}; cues '
                f'{"+".join(model.cue_names)}), method {method}, tau {stream.tau:.4g}, temporal gate '
                f'{"off" if gate is None else f"{gate:g}"}, listening on {self._image_sub.topic_name} '
                f'({qos_text(self._image_qos)})')
        except Interrupted:             # run() never gets this node: its worker and handles end here
            self.close()
            self.destroy_node()
            raise

    def _local_cues(self, model) -> list[str]:
        """The cues this node computes (the SIFT node computes the remote one)."""
        return [c for c in model.cue_names if c not in self._engine['remote']]

    def _open_stream(self, model, options: StreamOptions, **engine) -> StreamingCascade:
        """A model's stream with the node's engine options (`ModelSlots` builds every model's with it)."""
        return StreamingCascade.from_model(model, options, **self._engine, **engine)

    # ------------------------------------------------------------------ the running model (views of `slots`)
    @property
    def model(self):
        return self.slots.current.model

    @property
    def stream(self) -> StreamingCascade:
        """The running model's stream: its cascade, tau, temporal filter and gate, and its counts."""
        return self.slots.current.stream

    engine = stream                         # the name the node's tests read the running stream by

    @property
    def cascade(self):
        return self.stream.cascade

    @property
    def swap(self) -> Swap:
        return self.slots.swap

    @property
    def sift_timeout(self) -> float:
        return self.stream.timeout

    @property
    def _gate(self):
        return self.stream.gate

    @property
    def _filter(self):
        return self.stream.filter

    # ------------------------------------------------------------------ parameters
    def _on_set_parameters(self, params) -> SetParametersResult:
        if self._setting_model_values == threading.get_ident():
            return SetParametersResult(successful=True)     # a swap shows the new model's own tau and gate
        updates = {}
        for p in params:
            if p.name == 'model':
                if p.value == self._model_path:
                    continue                            # the running model (~/reload loads it again)
                problem = self._start_load(p.value)
                if problem is not None:
                    self._refused(problem)
                    return SetParametersResult(successful=False, reason=problem)
                continue
            spec = self._runtime.get(p.name)
            if spec is None:
                continue
            try:
                updates[p.name] = spec.check(p.value)
            except ValueError as e:
                return SetParametersResult(successful=False, reason=f'{p.name} {e}')
        with self._lock:
            self._user_set.update(updates)
            stream = self.stream
            if 'tau' in updates:
                stream.tau = updates['tau']
            if 'sift_timeout' in updates:
                stream.timeout = updates['sift_timeout']
            if 'temporal_gate' in updates:
                stream.gate.threshold = updates['temporal_gate'] or None
        if 'tau' in updates:
            self.get_logger().info(f'tau set to {updates["tau"]:.4g}')
        if 'temporal_gate' in updates:
            gate = updates['temporal_gate'] or None
            self.get_logger().info(f'temporal gate set to {"off" if gate is None else f"{gate:g}"}')
        if 'sift_timeout' in updates:
            self.get_logger().info(f'sift_timeout set to {updates["sift_timeout"]:g} s')
        if 'tau' in updates or 'temporal_gate' in updates:
            self._publish_places()
        return SetParametersResult(successful=True)

    def _publish_places(self) -> None:
        """`~/places`: the running model, tau and gate, and whether unsure frames reach a SIFT node (reachable
        and not counted absent after timeouts)."""
        stream, model = self.stream, self.model
        connected = self.sift_watch.connected and not stream.absent if REMOTE_CUE in model.cue_names else None
        doc = PlaceSet(list(model.places), model.identity, stream.method, stream.tau, model.cue_names, connected,
                       stream.gate_threshold)
        self._places_pub.publish(doc.to_msg())

    # ------------------------------------------------------------------ model swaps
    def _on_reload(self, request, response):
        """`~/reload`: load the folder of the running model again (e.g. retrained in place)."""
        problem = self._start_load(self._model_path)
        if problem is not None:
            self._refused(problem)
        response.success = problem is None
        response.message = problem or f'loading {resolve_model_path(self._model_path)}'
        return response

    def _start_load(self, value) -> str | None:
        """Why a load of the `model` value cannot start now (None: it started in the loader's thread)."""
        problem = model_path_problem(value)
        if problem is not None:
            return f'model {problem}'
        path = resolve_model_path(value)

        def build(model):
            usable(model, self.slots.method, self._needs_remote)
            warm_up(model, self._local_cues(model))     # its first frame compiles or loads nothing
            return model

        def announce() -> None:
            self.get_logger().info(f'loading model {path}; model {self.model.identity} decides until it is in')
        if not self.slots.loader.start(path, build, lambda *a: self._loaded(value, path, *a), announce):
            return (f'model: a model is loading already ({self.slots.loader.loading}); set it again once that '
                    'one is in')
        return None

    def _refused(self, reason: str) -> None:
        with self._lock:
            self.slots.failed(reason)
        self.get_logger().warn(f'model swap refused: {reason}; still deciding with model {self.model.identity}',
                               throttle_duration_sec=5.0)

    def _loaded(self, value: str, path: str, model, reason: str | None, seconds: float) -> None:
        """The loader's result (its thread): hand the model to the worker, or say why the old model stays."""
        if not self._alive():
            return                                   # shut down while it loaded
        if model is None:
            with self._lock:
                self.slots.failed(f'{path}: {reason}')
                running, running_path = self._model_path, self.slots.current.path
            # not throttled: a swap is a user's action, and each failed one says why
            self.get_logger().warn(f'model swap failed after {seconds:.2f} s: {reason}; still deciding with model '
                                   f'{self.model.identity} ({running_path})')
            set_back(self, value, running, alive=self._alive)   # the parameter says which model runs
            return
        with self._lock:
            self.slots.offer(value, path, model, seconds)
            self._lock.notify()

    def _switch(self) -> None:
        """Between two frames (worker, lock held): the loaded model takes the next frame, with the tau and gate
        the user set, and the new model's own for those the user never set (as a restart with it would)."""
        follow = {key for key, name in (('tau', 'tau'), ('gate', 'temporal_gate')) if name not in self._user_set}
        value, old = self.slots.switch(follow)
        self._model_path = value
        self._show_model_values(follow)
        self._publish_places()
        current, seconds = self.slots.current, self.swap.load_s
        model, held, stream = current.model, old.stream.undecided, current.stream
        gate = stream.gate_threshold
        whose = {name: "the model's" if name in follow else 'set' for name in ('tau', 'gate')}
        self.get_logger().info(
            f'model {model.identity} ({current.path}, {len(model.places)} places: {", ".join(model.places)}) '
            f'loaded in {seconds:.2f} s, in place of {old.model.identity}: it decides from the next frame on'
            f'{f"; the old one decides the {held} frames it holds" if held else ""}; method {stream.method}, tau '
            f'{stream.tau:.4g} ({whose["tau"]}), temporal gate {"off" if gate is None else f"{gate:g}"} '
            f'({whose["gate"]})')

    def _show_model_values(self, follow: set[str]) -> None:
        """The `tau` and `temporal_gate` parameters say the new stream's values where they follow the model
        (`ros2 param get` shows what runs); such a set is not the user's."""
        from rclpy.parameter import Parameter
        stream = self.stream
        params = ([Parameter('tau', value=float(stream.tau))] if 'tau' in follow else []) + (
            [Parameter('temporal_gate', value=float(stream.gate_threshold or 0.0))] if 'gate' in follow else [])
        if not params:
            return
        self._setting_model_values = threading.get_ident()
        try:
            self.set_parameters(params)
        finally:
            self._setting_model_values = None

    # ------------------------------------------------------------------ callbacks (executor thread)
    @guarded
    def _on_image(self, msg, info: dict | None = None) -> None:
        """Queue the frame and return: classification never runs here. `info` is rclpy's message info (its
        publisher's sequence number tells lost frames from pauses; None: read the stamps alone)."""
        received = time.monotonic()
        dropped = None
        stamp = msg.header.stamp
        # several publishers on the topic interleave their counts: the stamps alone then
        sequence = (info or {}).get('publication_sequence_number') if self._camera_publishers < 2 else None
        with self._lock:
            frame = Frame(next(self._seq), msg, received, self._stamps(stamp.sec, stamp.nanosec, received))
            self._last_frame = received
            self.counters.frames_in += 1
            gap = self._gaps.add(stamp.sec, stamp.nanosec, sequence)
            self.counters.frames_missed = self._gaps.missed
            self.counters.pauses, self.counters.longest_pause = self._gaps.pauses, self._gaps.longest_pause
            self._queue.append(frame)
            while len(self._queue) > self._queue_size:
                dropped = self._queue.popleft()
                self.counters.frames_dropped += 1
            total = self.counters.frames_dropped
            self._lock.notify()
        if gap.missed:
            how = (f"its publisher's sequence number is {gap.missed + 1} past the previous frame's" if gap.exact
                   else 'a gap of its stamp to the previous one')
            self.get_logger().warn(f'{gap.missed} frames sent but never received before frame {frame.seq} ({how}; '
                                   f'{self._gaps.missed} so far)', throttle_duration_sec=5.0)
        if gap.pause:
            self.get_logger().info(f'frames again on {self._image_sub.topic_name} after a pause of {gap.pause:.3g} s '
                                   f"between the camera's stamps (a pause, not lost frames; {self._gaps.pauses} "
                                   'so far)', throttle_duration_sec=5.0)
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
    def _on_publishers_matched(self, info) -> None:
        """A camera publisher was matched or left: the next frame may start another publisher's count."""
        with self._lock:
            self._camera_publishers = int(info.current_count)
            if info.current_count_change:
                self._gaps.new_source()

    @guarded
    def _on_frames_lost(self, info) -> None:
        """DDS lost frames before they reached the node (best effort: large frames are lost in pieces)."""
        with self._lock:
            self.counters.frames_lost = int(info.total_count)
        if self._image_qos.reliability == ReliabilityPolicy.RELIABLE:    # a history that overflowed: the node lagged
            why = ('the subscription\'s history was full while the node did not take frames (a stalled process, or '
                   'a camera faster than the node)')
        else:
            why = f'a reliable subscription receives them from a reliable camera ({qos_parameter(self._image_sub)})'
        self.get_logger().warn(f'{info.total_count} frames on {self._image_sub.topic_name} lost in transport so far '
                               f'({qos_text(self._image_qos)}); {why}', throttle_duration_sec=5.0)

    @guarded
    def _on_reply(self, msg) -> None:
        """A SIFT reply: its scores, or why there are none, go to the stream that asked for them."""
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
            owner = self.slots.owner(reply.request_id)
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
            update = owner.stream.answer(reply.request_id, output, failure=failure, overloaded=overloaded)
            if not update.late:
                self.counters.sift_errors += int(error is not None or update.bad_reply is not None)
            self._handle(update, owner)

    # ------------------------------------------------------------------ worker thread
    def _work(self, stop: threading.Event) -> None:
        with self._lock:
            while not self._queue and not stop.is_set() and not self.slots.switch_due:
                deadline = min((d for s in self.slots.all() if (d := s.stream.next_deadline()) is not None),
                               default=None)
                now = time.monotonic()
                if deadline is not None and deadline <= now:
                    break
                self._lock.wait(timeout=None if deadline is None else deadline - now)
            if self.slots.switch_due:
                self._switch()
            for slot in self.slots.all():
                self._handle(slot.stream.expire(time.monotonic()), slot)
            frame = self._queue.popleft() if self._queue else None
        if frame is not None and not stop.is_set():
            self._process(frame)

    def _process(self, frame: Frame) -> None:
        """Decode and run the first cue (outside the lock), then hand the frame to the running stream."""
        msg = frame.msg
        stream = self.stream              # the worker switches models between frames only
        try:
            image = decode_frame(msg, isinstance(msg, CompressedImage), self._max_pixels)
            frame.image = image if self._debug_pub is not None else None
            prepared = stream.prepare(image)
        except FrameError as e:
            self._bad_frame(frame, e.kind, str(e))
            return
        except ValueError as e:                        # e.g. smaller than the CRFH skip border allows
            self._bad_frame(frame, 'unusable image', str(e))
            return
        self.diagnostics.hardware_id = msg.header.frame_id or self.diagnostics.hardware_id
        with self._lock:
            frame.model = self.model.identity
            self.slots.took_frame(frame.seq)
            update = stream.submit(prepared, frame.stamp, payload=frame)
            hypothesis = update.hypothesis
            self._publish(self._hypothesis_pub, hypothesis, 'hypothesis', frame)
            self.counters.hypotheses += 1
            self.counters.uninformative += int(hypothesis.uninformative)
            self._handle(update, self.slots.current)
        if hypothesis.uninformative:
            self.get_logger().warn(f'frame {frame.seq} is uninformative ({", ".join(hypothesis.quality["reasons"])}):'
                                   ' decided unknown', throttle_duration_sec=5.0)

    def _bad_frame(self, frame: Frame, kind: str, text: str) -> None:
        self.get_logger().warn(f'frame {frame.seq} not classified: {text}', throttle_duration_sec=5.0)
        with self._lock:
            self.counters.frames_bad += 1
            self.counters.bad_by_kind[kind] = self.counters.bad_by_kind.get(kind, 0) + 1

    # ------------------------------------------------------------------ what a stream says (lock held)
    def _handle(self, update: StreamUpdate, slot: ModelSlot) -> None:
        """Send the update's requests and publish its decisions (in frame order), with their log lines."""
        for request in update.requests:
            doc = SiftRequest.from_image_msg(request.payload.msg, request_id=request.request_id,
                                             client=self.get_fully_qualified_name(), model=slot.model.identity)
            self._request_pub.publish(String(data=doc.to_json()))
        if update.requests:
            self._lock.notify()                      # the worker's wait must see the new deadline
        stream = slot.stream
        if update.timed_out:
            self.get_logger().warn(f'no SIFT reply within {stream.timeout:g} s (request '
                                   f'{update.timed_out[-1].request_id}): decided by CRFH, flagged sift: timeout '
                                   f'({stream.stats.sift_timeouts} timeouts so far)', throttle_duration_sec=5.0)
        if update.absent:
            self.get_logger().warn(f'{stream.absent_after} SIFT timeouts in a row: the SIFT node counts as '
                                   f'absent; unsure frames are decided by CRFH at once (flagged sift: absent), '
                                   f'probed every {stream.probe_period:g} s')
        if update.back:
            self.get_logger().info('the SIFT node answers again: unsure frames are sent to it again')
        if (update.absent or update.back) and slot is self.slots.current:
            self._publish_places()             # ~/places says it too: sift_connected false while it is absent
        for decision in self.slots.in_order(update.decisions, slot):
            self._release(decision)

    def _release(self, decision) -> None:
        frame, result = decision.payload, decision.result
        if decision.restarted_after is not None:
            self.get_logger().warn(
                f'frame {frame.seq} is stamped {frame.stamp:.3f} s, before the previous frame '
                f'({decision.restarted_after:.3f} s): the temporal filter starts over '
                f'({self.stream.stats.filter_restarts} restarts so far)', throttle_duration_sec=5.0)
        if decision.refused == f'sift: {OVERLOADED}':
            self.get_logger().warn(f'{self.stream.max_pending} SIFT requests in flight (max_pending_sift): frame '
                                   f'{frame.seq} decided by CRFH, flagged sift: {OVERLOADED}',
                                   throttle_duration_sec=5.0)
        latency = self._publish(self._decision_pub, result, 'decision', frame)
        self.diagnostics.decided(latency, len(result.cues))
        place = decision.place if decision.place is not None else result.label
        if place != self._current_place:
            self._current_place = place
            self._place_pub.publish(String(data=place))
        if self._debug_pub is not None and frame.image is not None:
            self._publish_debug(frame, result)
        frame.image = None

    def _publish(self, publisher, result, kind: str, frame: Frame) -> float:
        header = frame.msg.header
        latency = 1000.0 * (time.monotonic() - frame.received)
        doc = PlaceDecision.from_classification(
            result, kind=kind, stamp=Stamp(int(header.stamp.sec), int(header.stamp.nanosec)),
            frame_id=header.frame_id, frame=frame.seq, latency_ms=latency, model=frame.model)
        publisher.publish(doc.to_msg())
        if kind == 'hypothesis':
            self.diagnostics.latency_hypothesis.add(latency)
        return latency

    def _publish_debug(self, frame: Frame, result) -> None:
        from place_recognition.nodes.debug_image import render
        picture = render(frame.image, result.label, result.confidence, result.confident, result.ranking,
                         result.tau, result.cues, result.flags)
        msg = Image(header=frame.msg.header, height=picture.shape[0], width=picture.shape[1], encoding='bgr8',
                    is_bigendian=0, step=picture.shape[1] * 3, data=picture.tobytes())
        self._debug_pub.publish(msg)

    # ------------------------------------------------------------------ watchers and diagnostics (executor thread)
    def _sift_reachable(self) -> bool:
        """A SIFT node is there: its request subscription and its reply publisher are both matched (a
        passive subscriber on sift_request, such as a bag recorder, is not a SIFT node)."""
        return self._request_pub.get_subscription_count() > 0 and self._reply_sub.get_publisher_count() > 0

    @guarded
    def _watch_sift_node(self) -> None:
        """Log (and say on ~/places) when a SIFT node becomes reachable (`_sift_reachable`, the test every
        unsure frame uses too) and when it goes away: until then unsure frames are decided on CRFH alone,
        flagged."""
        connected, matched = self._sift_reachable(), self._request_pub.get_subscription_count()
        with self._lock:
            stream = self.stream
            back, changed = self.sift_watch.look(connected, matched, stream.absent)
            if back:
                stream.peer_back()          # a SIFT node (re)appeared: ask it again without waiting for a probe
                self.get_logger().info(f'a SIFT node appeared on {self._request_pub.topic_name}: unsure frames '
                                       'are sent to it again')
        if back and not changed:
            self._publish_places()             # no longer absent: sift_connected is true again
        if not changed:
            return
        self._publish_places()                 # ~/places says it too (latched: replay waits on it)
        if connected:
            self.get_logger().info(f'SIFT node connected on {self._request_pub.topic_name}')
        else:
            self.get_logger().warn(f'SIFT node gone from {self._request_pub.topic_name}: unsure frames are '
                                   'decided on CRFH alone (flagged) until it is back')

    @guarded
    def _publish_diagnostics(self) -> None:
        with self._lock:
            self.counters.internal_errors = internal_errors(self.callback_errors, self._worker)
            counts = {k: (dict(v) if isinstance(v, dict) else v)
                      for k, v in {**vars(self.counters), **self.slots.counts()}.items()}
            counts['model_swaps_failed'] = self.swap.failed
            stream, slots = self.stream, self.slots
            state = NodeState(
                counts=counts, swap=Swap(**vars(self.swap)), model=self.model.identity, path=slots.current.path,
                loading=slots.loader.loading, method=stream.method, tau=stream.tau, sift_timeout=stream.timeout,
                gate=stream.gate_threshold, queued=len(self._queue),
                pending=sum(s.stream.pending for s in slots.all()),
                retiring=sum(s.stream.undecided for s in slots.retiring), absent=stream.absent,
                sift_connected=self.sift_watch.connected if REMOTE_CUE in self.model.cue_names else None,
                age=time.monotonic() - self._last_frame if self._last_frame is not None else math.nan)
        self._diag_pub.publish(self.diagnostics.status(state))

    def _alive(self) -> bool:
        """False once the node is closing or its context was shut down (a model load's thread may end later)."""
        return not self._closing and context_ok(self)

    def close(self) -> None:
        """Stop the worker thread (called once before the node is destroyed)."""
        self._closing = True
        self._worker.stop(self._lock)


def main(args: list[str] | None = None) -> int:
    """`ros2 run place_recognition place_node [--ros-args ...]`."""
    return run(PlaceNode, args)


if __name__ == '__main__':
    raise SystemExit(main())
