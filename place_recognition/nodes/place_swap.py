"""The place node's side of a model swap: the new model is loaded beside the old one and taken between
two frames; frames in flight finish with the model they started with (see `model_swap.py` for the load)."""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

from place_recognition.nodes.common import (
    context_ok,
)
from place_recognition.nodes.model_swap import (
    model_path_problem,
    resolve_model_path,
    set_back,
)
from place_recognition.runtime.cascade import Cascade
from place_recognition.runtime.streaming import StreamingCascade
from place_recognition.svm.multiclass import METHODS

REMOTE_CUE = 'sift'     # the cue the SIFT node computes


@dataclass
class Active:
    """One model as the node runs it: the model, its cascade and the streaming cascade of its frames."""

    model: Any
    path: str
    cascade: Cascade
    engine: StreamingCascade | None = None


@dataclass
class Swap:
    """What the node knows of model swaps (diagnostics)."""

    done: int = 0
    failed: int = 0
    error: str = 'none'                  # why the last swap failed
    load_s: float = math.nan             # how long the last successful load took
    first_frame: int | None = None       # the first frame the current model took


class PlaceModelSwap:
    """The model swap of `PlaceNode` (a mixin: it works on the node's own attributes)."""

    # ------------------------------------------------------------------ model swaps
    def _attach(self, active: Active, filt, gate: float | None, first_id: int) -> None:
        """Give `active` its streaming cascade and make it the node's model (lock held after startup)."""
        active.engine = StreamingCascade(
            active.cascade, filt, gate, remote=(REMOTE_CUE,) if self._needs_remote else (),
            timeout=self.sift_timeout, reachable=lambda: self._sift_reachable(), first_id=first_id,
            **self._stream_options)
        self._active = active
        self.model, self.cascade, self.engine = active.model, active.cascade, active.engine
        self._filter, self._gate = self.engine.filter, self.engine.gate

    def _swap_problem(self, path) -> str | None:
        """Why a load of `path` cannot start now (None: it started)."""
        problem = model_path_problem(path)
        if problem is not None:
            return f'model {problem}'
        if not self._loader.start(resolve_model_path(path), self._build, lambda *a: self._loaded(path, *a)):
            return f'model: a model is loading already ({self._loader.loading}); set it again once that one is in'
        return None

    def _refused(self, reason: str) -> None:
        with self._lock:
            self.swap.failed += 1
            self.swap.error = reason
        self.get_logger().warn(f'model swap refused: {reason}; still deciding with model {self.model.identity}',
                               throttle_duration_sec=5.0)

    def _build(self, model) -> tuple:
        """The new model's cascade and temporal filter (loader thread; raises what makes the model unusable)."""
        method = self._method or model.default_method
        if method not in METHODS:
            raise ValueError(f"method {method!r} (the model's default): expected one of {', '.join(METHODS)}")
        if REMOTE_CUE in model.cue_names and not self._needs_remote:
            raise ValueError(f'model {model.identity} has the {REMOTE_CUE} cue and the node was started with a model '
                             f'without it (no SIFT topics): restart the node to use it')
        cascade = Cascade(model, method)
        with self._lock:
            cascade.tau = self.cascade.tau                    # tau and the gate are the node's parameters
        return model, cascade, self._temporal_filter(model, method, quiet=True)

    def _loaded(self, value: str, built, reason: str | None, seconds: float) -> None:
        """The loader's result: hand it to the worker, or say why the old model stays."""
        if not context_ok(self):
            return                                   # shut down while it loaded
        if built is None:
            with self._lock:
                self.swap.failed += 1
                self.swap.error = f'{resolve_model_path(value)}: {reason}'
                running = self._model_path
            self.get_logger().warn(f'model swap failed after {seconds:.2f} s: {reason}; still deciding with model '
                                   f'{self.model.identity} ({self._active.path})', throttle_duration_sec=5.0)
            set_back(self, value, running)           # the parameter says which model runs
            return
        with self._lock:
            self._ready = (value, built, seconds)
            self._lock.notify()

    def _switch_due(self) -> bool:
        """A loaded model waits and no earlier swap still holds frames (one old model at a time)."""
        return self._ready is not None and not self._retiring

    def _switch(self) -> None:
        """Between two frames (worker, lock held): the loaded model takes the next frame."""
        value, (model, cascade, filt), seconds = self._ready
        self._ready = None
        old = self._active
        if old.engine.undecided:
            self._retiring.append(old)
        else:
            self._retire(old)
        gate = self._gate.threshold
        self._attach(Active(model, resolve_model_path(value), cascade), filt, gate, self._next_request_id)
        self._model_path = value
        self.swap.done += 1
        self.swap.load_s = seconds
        self.swap.first_frame = None
        self._first_of_model = True
        self._publish_places()
        self.get_logger().info(
            f'model {model.identity} ({self._active.path}, {len(model.places)} places: {", ".join(model.places)}) '
            f'loaded in {seconds:.2f} s, in place of {old.model.identity}: it decides from the next frame on'
            f'{f"; the old one decides the {old.engine.undecided} frames it holds" if old.engine.undecided else ""}')

    def _retire(self, active: Active) -> None:
        for k, v in vars(active.engine.stats).items():
            self._retired_counts[k] = self._retired_counts.get(k, 0) + v

    def _engines(self) -> list[Active]:
        return [*self._retiring, self._active]

    def _stream_counts(self) -> dict:
        counts = dict(self._retired_counts)
        for active in self._engines():
            for k, v in vars(active.engine.stats).items():
                counts[k] = counts.get(k, 0) + v
        return counts

    def _on_reload(self, request, response):
        """`~/reload`: load the folder of the running model again (e.g. retrained in place)."""
        problem = self._swap_problem(self._model_path)
        if problem is not None:
            self._refused(problem)
        response.success = problem is None
        response.message = problem or f'loading {resolve_model_path(self._model_path)}'
        return response
