"""The place node's `/diagnostics` status and its watchers: whether the SIFT node is reached and frames arrive.

`PlaceDiagnostics` owns what only diagnostics need (the counts of the last ticks, the latencies, the
camera's frame id, the "no frames" problem last logged) and turns what the node holds at a tick
(`NodeState`, read under the node's lock) into one status; `SiftWatch` remembers what the last look at the
SIFT node's topics found.
"""
from __future__ import annotations

from collections import deque
from dataclasses import dataclass

from place_recognition.nodes.common import ERROR, OK, WARN, Rolling, diagnostic_array
from place_recognition.nodes.image_input import no_frames_reason, qos_text
from place_recognition.nodes.place_status import WARN_WINDOW, count_values, window_problems
from place_recognition.nodes.place_swap import Swap


@dataclass
class NodeState:
    """What the place node holds at one diagnostics tick."""

    counts: dict                 # the node's `Counters`, the stream counts and `model_swaps_failed`
    swap: Swap
    model: str                   # identity of the running model
    path: str                    # its folder
    loading: str | None          # the folder being loaded
    method: str
    tau: float
    sift_timeout: float
    gate: float | None           # the temporal gate in effect (None: off)
    queued: int                  # frames waiting for the worker
    pending: int                 # SIFT requests in flight
    retiring: int                # frames the previous model still holds
    absent: bool                 # the SIFT node counts as absent (timeouts)
    sift_connected: bool | None  # None: the running model has no SIFT cue
    age: float                   # seconds since the last frame (nan before the first)


class SiftWatch:
    """What the last look at the SIFT topics found: a SIFT node reachable, and the request subscriptions matched."""

    def __init__(self):
        self.connected = False
        self.matched = 0

    def look(self, connected: bool, matched: int, absent: bool) -> tuple[bool, bool]:
        """(back, changed): a SIFT node (re)appeared while the stream counts it absent (ask it again without
        waiting for a probe), and whether `connected` changed since the last look."""
        back = absent and connected and (matched > self.matched or not self.connected)
        changed = connected != self.connected
        self.connected, self.matched = connected, matched
        return back, changed


class PlaceDiagnostics:
    """The place node's diagnostics status, one per tick (`status`), and the latencies it reports."""

    def __init__(self, node, image_sub, image_qos, max_pixels: int, kernels: str):
        self._node = node                        # for its logger, name, clock and graph
        self._kernels = kernels                  # the CPU's SIMD features and each stage's kernel, named at start
        self._image_sub, self._image_qos = image_sub, image_qos
        self._max_pixels = max_pixels
        self.hardware_id = 'camera'              # the frame id of the last frame classified
        self.latency_hypothesis, self.latency_decision = Rolling(), Rolling()
        self.latency_sift_decision = Rolling()
        self._history: deque[dict] = deque(maxlen=WARN_WINDOW)   # counts at the last ticks
        self._image_problem: str | None = None   # the "no frames" reason last logged

    def decided(self, latency_ms: float, cues: int) -> None:
        self.latency_decision.add(latency_ms)
        if cues > 1:
            self.latency_sift_decision.add(latency_ms)

    def status(self, state: NodeState):
        """The DiagnosticArray of this tick: WARN for a problem within the window, ERROR when every frame of
        it was bad."""
        counts = state.counts
        window_full = len(self._history) == WARN_WINDOW
        last = self._history[0] if self._history else {}
        self._history.append(counts)
        problems, all_bad = window_problems(counts, last)
        if counts['model_swaps_failed'] > last.get('model_swaps_failed', 0):
            problems.append(f'model swap failed ({state.swap.error}): still deciding with model {state.model}')
        no_frames = self._watch_frames(window_full, counts['frames_in'] - last.get('frames_in', 0))
        if no_frames:
            problems.insert(0, no_frames)
        level = ERROR if all_bad else WARN if problems else OK
        swap = state.swap
        values = [
            *count_values(counts),
            ('hypothesis latency p50 ms', self.latency_hypothesis.percentile(50)),
            ('hypothesis latency p95 ms', self.latency_hypothesis.percentile(95)),
            ('decision latency p50 ms', self.latency_decision.percentile(50)),
            ('decision latency p95 ms', self.latency_decision.percentile(95)),
            ('SIFT decision latency p95 ms', self.latency_sift_decision.percentile(95)),
            ('queued frames', state.queued), ('pending SIFT requests', state.pending),
            ('seconds since the last frame', state.age), ('image topic', self._image_sub.topic_name),
            ('image QoS', qos_text(self._image_qos)),
            ('image publishers matched', self._image_sub.get_publisher_count()),
            ('image publishers incompatible', counts['qos_incompatible']),
            ('SIFT node connected', 'not needed' if state.sift_connected is None else
             'absent (timeouts)' if state.absent else 'yes' if state.sift_connected else 'no'),
            ('tau', state.tau), ('sift_timeout s', state.sift_timeout),
            ('temporal_gate', state.gate if state.gate is not None else 'off'),
            ('max_image_pixels', self._max_pixels), ('method', state.method), ('model', state.model),
            ('model path', state.path), ('model loading', state.loading or 'no'), ('model swaps', swap.done),
            ('model swaps failed', swap.failed), ('model swap error', swap.error),
            ('model load s', swap.load_s if swap.done else 'none yet'),
            ('first frame of the model', swap.first_frame if swap.first_frame is not None else
             'startup' if not swap.done else 'none yet'),
            ('frames decided by the previous model', state.retiring),
            ('kernels', self._kernels),
        ]
        message = '; '.join(problems) if problems else 'ok'
        return diagnostic_array(self._node, 'place recognition', self.hardware_id, level, message, values)

    def _watch_frames(self, window_full: bool, frames_in_window: int) -> str | None:
        """The "no frames" problem of this tick (None while frames come), logged when it starts or changes."""
        problem = (no_frames_reason(self._node, self._image_sub, self._image_qos, WARN_WINDOW)
                   if window_full and frames_in_window == 0 else None)
        if problem != self._image_problem:
            if problem is not None:
                self._node.get_logger().warn(problem, throttle_duration_sec=30.0)
            elif self._image_problem is not None:
                self._node.get_logger().info(f'frames arrive on {self._image_sub.topic_name}')
            self._image_problem = problem
        return problem
