"""The place node's `/diagnostics` and its watchers: whether the SIFT node is reached and frames arrive."""
from __future__ import annotations

import math
import time

from place_recognition.nodes.common import (
    ERROR,
    OK,
    WARN,
    diagnostic_array,
    guarded,
    internal_errors,
)
from place_recognition.nodes.image_input import (
    no_frames_reason,
    qos_text,
)
from place_recognition.nodes.place_status import (
    WARN_WINDOW,
    count_values,
    window_problems,
)
from place_recognition.nodes.place_swap import Swap


class PlaceDiagnostics:
    """Diagnostics and watchers of `PlaceNode` (a mixin: it works on the node's own attributes)."""

    @guarded
    def _watch_sift_node(self) -> None:
        """Log (and say on ~/places) when a SIFT node becomes reachable (`_sift_reachable`, the test every
        unsure frame uses too) and when it goes away: until then unsure frames are decided on CRFH alone,
        flagged."""
        connected, matched = self._sift_reachable(), self._request_pub.get_subscription_count()
        with self._lock:
            if self.engine.absent and connected and (matched > self._sift_matched or not self._sift_connected):
                self.engine.peer_back()          # a SIFT node (re)appeared: ask it again without waiting for a probe
                self.get_logger().info(f'a SIFT node appeared on {self._request_pub.topic_name}: unsure frames '
                                       'are sent to it again')
            self._sift_matched = matched
        if connected == self._sift_connected:
            return
        self._sift_connected = connected
        self._publish_places()                 # ~/places says it too (latched: replay waits on it)
        if connected:
            self.get_logger().info(f'SIFT node connected on {self._request_pub.topic_name}')
        else:
            self.get_logger().warn(f'SIFT node gone from {self._request_pub.topic_name}: unsure frames are '
                                   'decided on CRFH alone (flagged) until it is back')

    def _watch_frames(self, window_full: bool, frames_in_window: int) -> str | None:
        """The "no frames" problem of this tick (None while frames come), logged when it starts or changes."""
        problem = (no_frames_reason(self, self._image_sub, self._image_qos, WARN_WINDOW)
                   if window_full and frames_in_window == 0 else None)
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
            self.counters.internal_errors = internal_errors(self.callback_errors, self._worker)
            snapshot = {k: (dict(v) if isinstance(v, dict) else v)
                        for k, v in {**vars(self.counters), **self._stream_counts()}.items()}
            snapshot['model_swaps_failed'] = self.swap.failed
            swap = Swap(**vars(self.swap))
            path, loading = self._active.path, self._loader.loading
            window_full = len(self._history) == WARN_WINDOW
            last = self._history[0] if self._history else {}
            self._history.append(snapshot)
            queued, absent = len(self._queue), self.engine.absent
            pending = sum(a.engine.pending for a in self._engines())
            retiring = sum(a.engine.undecided for a in self._retiring)
            tau, timeout = self.cascade.tau, self.sift_timeout
            gate = self._gate.threshold if self._filter is not None else None     # no filter: nothing to gate on
            age = time.monotonic() - self._last_frame if self._last_frame is not None else math.nan

        problems, all_bad = window_problems(snapshot, last)
        if snapshot['model_swaps_failed'] > last.get('model_swaps_failed', 0):
            problems.append(f'model swap failed ({swap.error}): still deciding with model {self.model.identity}')
        no_frames = self._watch_frames(window_full, snapshot['frames_in'] - last.get('frames_in', 0))
        if no_frames:
            problems.insert(0, no_frames)
        level = ERROR if all_bad else WARN if problems else OK
        values = [
            *count_values(snapshot),
            ('hypothesis latency p50 ms', self._latency_hypothesis.percentile(50)),
            ('hypothesis latency p95 ms', self._latency_hypothesis.percentile(95)),
            ('decision latency p50 ms', self._latency_decision.percentile(50)),
            ('decision latency p95 ms', self._latency_decision.percentile(95)),
            ('SIFT decision latency p95 ms', self._latency_sift_decision.percentile(95)),
            ('queued frames', queued), ('pending SIFT requests', pending),
            ('seconds since the last frame', age), ('image topic', self._image_sub.topic_name),
            ('image QoS', qos_text(self._image_qos)),
            ('image publishers matched', self._image_sub.get_publisher_count()),
            ('image publishers incompatible', snapshot['qos_incompatible']),
            ('SIFT node connected', ('absent (timeouts)' if absent else 'yes' if self._sift_connected else 'no')
             if self._needs_remote else 'not needed'),
            ('tau', tau), ('sift_timeout s', timeout), ('temporal_gate', gate if gate is not None else 'off'),
            ('max_image_pixels', self._max_pixels), ('method', self.cascade.method), ('model', self.model.identity),
            ('model path', path), ('model loading', loading or 'no'), ('model swaps', swap.done),
            ('model swaps failed', swap.failed), ('model swap error', swap.error),
            ('model load s', swap.load_s),
            ('first frame of the model', swap.first_frame if swap.first_frame is not None else 'startup'),
            ('frames decided by the previous model', retiring),
        ]
        message = '; '.join(problems) if problems else 'ok'
        self._diag_pub.publish(diagnostic_array(self, 'place recognition', self._hardware_id, level, message, values))
