"""`sift_node`: the costly cue on request. Harris-Laplace + SIFT and the SIFT SVM, only for frames it is sent.

Listens on `sift_request` (JSON requests from one or more place nodes, see `protocol.py`), decodes
the frame exactly as the place node does, checks that the request names the model it holds, and
answers on `sift_reply` with the SIFT cue's discriminant values (or an error: another model, a bad
frame, overloaded). Idle when nothing is asked; one worker thread, a bounded queue (the oldest
request is refused with `overloaded` when it overflows). A frame above `max_image_pixels` is
answered `bad frame: too large: ...` before it is decoded.

The `model` parameter (and `~/reload`) swaps the model without a restart: the new one loads in a thread
while the old one answers; once it is in, the node holds both (the new one and the one before it) and
answers each request with the model it names, so frames a place node took before its own swap get
their scores; a request naming neither is answered `model mismatch`.
"""
from __future__ import annotations

import threading
import time
from collections import OrderedDict, deque
from dataclasses import dataclass
from typing import Any

import cv2
from rcl_interfaces.msg import SetParametersResult
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from std_msgs.msg import String

from place_recognition.cues.kernel_paths import describe, model_kernel_paths
from place_recognition.data.frames import decode_frame
from place_recognition.data.framesize import conform
from place_recognition.data.images import FrameError
from place_recognition.nodes.common import (
    OK,
    WARN,
    Interrupted,
    ParameterSpec,
    Rolling,
    StartupError,
    Worker,
    context_ok,
    declare,
    diagnostic_array,
    diagnostics_publisher,
    guarded,
    internal_errors,
    load_model,
    loaded,
    max_image_pixels_spec,
    run,
    starting,
    starting_line,
)
from place_recognition.nodes.model_swap import (
    ModelLoader,
    model_path_problem,
    resolve_model_path,
    set_back,
)
from place_recognition.runtime.warm import warm_up
from place_recognition.util.errors import one_line
from place_recognition.wire.sift import (
    COMPRESSED,
    OVERLOADED,
    ProtocolError,
    SiftReply,
    SiftRequest,
)

CUE = 'sift'
REPLY_MATCH_WAIT = 1.0      # seconds the first reply waits for the requester's reply reader to be discovered
RELIABLE_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=50, reliability=ReliabilityPolicy.RELIABLE,
                          durability=DurabilityPolicy.VOLATILE)
HELD = 2                    # models held at once after a swap: the new one and the one before it


@dataclass
class Held:
    """A model the node answers with."""

    model: Any
    cue: Any
    path: str


class SiftNode(Node):
    """Evaluates the SIFT cue for the frames place nodes ask about."""

    def __init__(self, **kwargs):
        super().__init__('sift_node', **kwargs)
        self.callback_errors: dict[str, int] = {}     # counted by `guarded`
        self._closing = False                           # set by close(): a model load ending later changes nothing
        model = declare(self, ParameterSpec(
            'model', '', 'model folder; empty: the bundled share/place_recognition/models/default. Must be the '
                         'model the place nodes hold (requests name its content hash); settable at run time: the '
                         'new model loads beside the old one, and both answer the requests naming them until the '
                         'next swap (~/reload loads the folder again)', read_only=False))
        self._queue_size = declare(self, ParameterSpec(
            'queue_size', 4, 'requests waiting; when full the oldest is answered "overloaded"', low=1, high=1000))
        self._max_pixels = declare(self, max_image_pixels_spec())
        started = time.perf_counter()
        with starting(self.get_logger(), model) as compiles:     # said at once; the slow part of a start
            self.model = load_model(model)
            if CUE not in self.model.cue_names:
                raise StartupError(f'model {self.model.identity} has no {CUE} cue '
                                   f'(cues: {", ".join(self.model.cue_names)})')
            warm_up(self.model, [CUE])                           # the first request compiles or loads nothing
        loaded(self, self.model, time.perf_counter() - started, compiles)
        self._cue = self.model.cue(CUE)
        self._model_path = model
        self._kernels = describe(model_kernel_paths([self._cue]))       # the CPU's SIMD path, for diagnostics
        self._models: OrderedDict[str, Held] = OrderedDict(
            {self.model.identity: Held(self.model, self._cue, resolve_model_path(model))})
        self._loader = ModelLoader('sift_node.model')
        self.swaps = {'done': 0, 'failed': 0, 'error': 'none', 'load_s': float('nan')}
        self._lock = threading.Condition()
        self._queue: deque[SiftRequest] = deque()
        self.counts = {'requests': 0, 'replies': 0, 'dropped': 0, 'model mismatches': 0, 'bad frames': 0,
                       'bad requests': 0, 'internal errors': 0, 'model swaps failed': 0}
        self._history: deque[dict] = deque(maxlen=5)     # counts at the last diagnostics ticks (WARN window)
        self._extract_ms, self._total_ms = Rolling(), Rolling()
        self._reply_pub = self.create_publisher(String, 'sift_reply', RELIABLE_QOS)
        self._reply_reader_missing = False      # a reply waited in vain for a reader (see _await_reply_reader)
        self._diag_pub = diagnostics_publisher(self)
        self._diag_timer = self.create_timer(1.0, self._publish_diagnostics)
        self.add_on_set_parameters_callback(self._on_set_parameters)
        from std_srvs.srv import Trigger
        self._reload_srv = self.create_service(Trigger, '~/reload', self._on_reload)
        self._worker = Worker('sift_node.sift', self._work, self.get_logger(), alive=lambda: context_ok(self)).start()
        self._request_sub = self.create_subscription(String, 'sift_request', self._on_request, RELIABLE_QOS)
        try:
            starting_line(self, f'model {self.model.identity}: answering SIFT requests on '
                                f'{self._request_sub.topic_name}')
        except Interrupted:             # run() never gets this node: its worker and handles end here
            self.close()
            self.destroy_node()
            raise

    # ------------------------------------------------------------------ model swaps
    def _on_set_parameters(self, params) -> SetParametersResult:
        for p in params:
            if p.name != 'model' or p.value == self._model_path:
                continue                                # the running model (~/reload loads it again)
            problem = self._start_load(p.value)
            if problem is not None:
                return SetParametersResult(successful=False, reason=problem)
        return SetParametersResult(successful=True)

    def _on_reload(self, request, response):
        """`~/reload`: load the folder of the running model again."""
        problem = self._start_load(self._model_path)
        response.success = problem is None
        response.message = problem or f'loading {resolve_model_path(self._model_path)}'
        return response

    def _start_load(self, value) -> str | None:
        problem = model_path_problem(value)
        if problem is not None:
            problem = f'model {problem}'
        elif not self._loader.start(resolve_model_path(value), self._build, lambda *a: self._loaded(value, *a),
                                    lambda: self.get_logger().info(f'loading model {resolve_model_path(value)}; model '
                                                                   f'{self.model.identity} answers until it is in')):
            problem = f'model: a model is loading already ({self._loader.loading}); set it again once that one is in'
        if problem is not None:
            self._failed(problem)
        return problem

    def _failed(self, reason: str) -> None:
        with self._lock:
            self.counts['model swaps failed'] += 1
            self.swaps['failed'] += 1
            self.swaps['error'] = reason
        # not throttled: a swap is a user's action, and each failed one says why
        self.get_logger().warn(f'model swap failed: {reason}; still answering with model {self.model.identity}')

    @staticmethod
    def _build(model) -> tuple:
        if CUE not in model.cue_names:
            raise ValueError(f'model {model.identity} has no {CUE} cue (cues: {", ".join(model.cue_names)})')
        warm_up(model, [CUE])
        return model, model.cue(CUE)

    def _loaded(self, value: str, built, reason: str | None, seconds: float) -> None:
        if not self._alive():
            return                                   # shut down while it loaded
        if built is None:
            self._failed(f'{resolve_model_path(value)}: {reason}')
            set_back(self, value, self._model_path, alive=self._alive)  # the parameter says which model runs
            return
        model, cue = built
        with self._lock:
            old = self.model
            self._models.pop(model.identity, None)
            self._models[model.identity] = Held(model, cue, resolve_model_path(value))
            while len(self._models) > HELD:
                self._models.popitem(last=False)
            self.model, self._cue, self._model_path = model, cue, value
            self.swaps['done'] += 1
            self.swaps['load_s'] = seconds
            held = list(self._models)
        self.get_logger().info(f'model {model.identity} ({resolve_model_path(value)}) loaded in {seconds:.2f} s in '
                               f'place of {old.identity}: answering requests for {" and ".join(held)}')

    # ------------------------------------------------------------------ requests
    @guarded
    def _on_request(self, msg) -> None:
        try:
            request = SiftRequest.from_json(msg.data)
        except ProtocolError as e:
            with self._lock:
                self.counts['bad requests'] += 1
            if e.request is None:          # no id or client to answer to
                self.get_logger().warn(f'unreadable SIFT request: {e}', throttle_duration_sec=5.0)
            else:
                self.get_logger().warn(f'SIFT request {e.request.request_id} of {e.request.client}: {e}',
                                       throttle_duration_sec=5.0)
                self._reply(e.request, error=f'bad frame: {e}')
            return
        refused = None
        with self._lock:
            self.counts['requests'] += 1
            self._queue.append(request)
            if len(self._queue) > self._queue_size:
                refused = self._queue.popleft()
                self.counts['dropped'] += 1
                dropped = self.counts['dropped']
            self._lock.notify()
        if refused is not None:
            self.get_logger().warn(f'queue full ({self._queue_size} requests waiting): request {refused.request_id} '
                                   f'of {refused.client} answered {OVERLOADED} ({dropped} so far)',
                                   throttle_duration_sec=5.0)
            self._reply(refused, error=OVERLOADED)

    def _work(self, stop: threading.Event) -> None:
        with self._lock:
            while not self._queue and not stop.is_set():
                self._lock.wait()
            request = self._queue.popleft() if self._queue else None
        if request is not None:
            self._answer(request)

    def _answer(self, request: SiftRequest) -> None:
        t0 = time.perf_counter()
        with self._lock:
            held = self._models.get(request.model)
            holds = ' and '.join(self._models)
            if held is None:
                self.counts['model mismatches'] += 1
        if held is None:
            self.get_logger().warn(f'{request.client} asks with model {request.model}; this node holds '
                                   f'{holds}', throttle_duration_sec=5.0)
            self._reply(request, error=f'model mismatch: the SIFT node holds {holds}, '
                                       f'the request names {request.model}')
            return
        try:
            image = decode_frame(request.image_message(), request.image_type == COMPRESSED, self._max_pixels)
            t1 = time.perf_counter()
            image, _ = conform(image, held.model.frame_size)   # as the place node saw it (framesize.py)
            try:
                feature = held.cue.cue.extract(image)
            except cv2.error as e:             # e.g. a 2x2 or 1x5000 frame: no scale space to detect in
                raise FrameError('unusable image', f'{image.shape[1]}x{image.shape[0]}: Harris-Laplace SIFT failed '
                                                   f'(OpenCV: {one_line(e, whole=True)})') from None
            t2 = time.perf_counter()
            output = held.cue.evaluate(feature, extract_ms=1000 * (t2 - t1))
        except (FrameError, ValueError) as e:
            with self._lock:
                self.counts['bad frames'] += 1
            self.get_logger().warn(f'SIFT request {request.request_id} of {request.client}: bad frame: {e}',
                                   throttle_duration_sec=5.0)
            self._reply(request, error=f'bad frame: {e}', model=held.model.identity)
            return
        total = 1000 * (time.perf_counter() - t0)
        self._extract_ms.add(output.extract_ms)
        self._total_ms.add(total)
        self._reply(request, output=output.to_dict(), model=held.model.identity,
                    timing_ms={'decode': 1000 * (t1 - t0), 'extract': output.extract_ms,
                               'classify': output.classify_ms, 'total': total})

    def _await_reply_reader(self) -> None:
        """Wait (up to REPLY_MATCH_WAIT s) until the reply topic has a reader, when it has none yet.

        Discovery is not symmetric: a place node may see this node's request reader and reply writer, and
        send a request, before this node has discovered the place node's reply reader; a reply published
        then reaches nobody and the frame waits out sift_timeout. A request is proof that a reader is
        coming, so the first reply waits for it; when none comes, later replies do not wait again until
        a reader has been seen."""
        if self._reply_pub.get_subscription_count() > 0:
            self._reply_reader_missing = False
            return
        if self._reply_reader_missing:
            return
        deadline = time.monotonic() + REPLY_MATCH_WAIT
        while self._reply_pub.get_subscription_count() == 0:
            if time.monotonic() >= deadline:
                self._reply_reader_missing = True
                return
            time.sleep(0.005)

    def _reply(self, request: SiftRequest, output: dict | None = None, error: str | None = None,
               timing_ms: dict | None = None, model: str | None = None) -> None:
        """Answer `request`, naming the model that answered (`model`; the current one for refusals)."""
        reply = SiftReply(request.request_id, request.client, model or self.model.identity, output, error,
                          self.get_fully_qualified_name(), timing_ms or {})
        self._await_reply_reader()
        self._reply_pub.publish(String(data=reply.to_json()))
        with self._lock:
            self.counts['replies'] += 1

    @guarded
    def _publish_diagnostics(self) -> None:
        with self._lock:
            self.counts['internal errors'] = internal_errors(self.callback_errors, self._worker)
            counts = dict(self.counts)
            last = self._history[0] if self._history else {k: 0 for k in counts}
            self._history.append(counts)
            queued = len(self._queue)
            swaps, held = dict(self.swaps), list(self._models.values())
        problems = [f'{counts[k] - last[k]} {k}' for k in ('dropped', 'model mismatches', 'bad frames', 'bad requests',
                                                          'internal errors')
                    if counts[k] != last[k]]
        if counts['model swaps failed'] != last.get('model swaps failed', 0):
            problems.append(f'model swap failed ({swaps["error"]}): still answering with model '
                            f'{held[-1].model.identity}')
        values = [*counts.items(), ('queued requests', queued), ('max_image_pixels', self._max_pixels),
                  ('SIFT extraction p50 ms', self._extract_ms.percentile(50)),
                  ('SIFT extraction p95 ms', self._extract_ms.percentile(95)),
                  ('request p95 ms', self._total_ms.percentile(95)), ('model', held[-1].model.identity),
                  ('model path', held[-1].path), ('models held', ' '.join(h.model.identity for h in held)),
                  ('model loading', self._loader.loading or 'no'), ('model swaps', swaps['done']),
                  ('model swap error', swaps['error']),
                  ('model load s', swaps['load_s'] if swaps['done'] else 'none yet'),
                  ('kernels', self._kernels)]
        message = '; '.join(problems) if problems else ('idle' if counts['requests'] == last['requests'] else 'ok')
        self._diag_pub.publish(diagnostic_array(self, 'SIFT cue', held[-1].model.identity, WARN if problems else OK,
                                                message, values))

    def _alive(self) -> bool:
        """False once the node is closing or its context was shut down (a model load's thread may end later)."""
        return not self._closing and context_ok(self)

    def close(self) -> None:
        self._closing = True
        self._worker.stop(self._lock)


def main(args: list[str] | None = None) -> int:
    """`ros2 run place_recognition sift_node [--ros-args ...]`."""
    return run(SiftNode, args)


if __name__ == '__main__':
    raise SystemExit(main())
