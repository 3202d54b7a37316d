"""The place node's models: the one deciding new frames, the ones swapped out that still decide the frames
they hold, and a loaded one waiting to take over between two frames (ROS-free; see `model_swap.py` for
the load in a background thread).

A swap never reorders decisions: the frames an old model holds (waiting for SIFT) are decided by it, and
the new model's decisions wait behind them (`ModelSlots.in_order`).
"""
from __future__ import annotations

import itertools
import math
from collections.abc import Callable, Collection
from dataclasses import dataclass
from typing import Any

from place_recognition.nodes.model_swap import ModelLoader
from place_recognition.runtime.streaming import MODEL_GATE, Decision, StreamingCascade, StreamOptions
from place_recognition.svm.multiclass import METHODS

REMOTE_CUE = 'sift'     # the cue the SIFT node computes


@dataclass
class ModelSlot:
    """One model as the node runs it: the model, the folder it came from and the stream of its frames."""

    model: Any
    path: str
    stream: StreamingCascade


@dataclass
class Swap:
    """What the node knows of model swaps (diagnostics)."""

    done: int = 0
    failed: int = 0
    error: str = 'none'                  # why the last swap failed
    load_s: float = math.nan             # how long the last successful load took
    first_frame: int | None = None       # the first frame the current model took


def usable(model, method: str, remote: bool) -> Any:
    """`model` when the node can switch to it (loader thread): its method (`method`, or the model's default
    when empty) is one it can use, and it needs the SIFT topics only when the node has them (`remote`)."""
    method = method or model.default_method
    if method not in METHODS:
        raise ValueError(f"method {method!r} (the model's default): expected one of {', '.join(METHODS)}")
    if REMOTE_CUE in model.cue_names and not remote:
        raise ValueError(f'model {model.identity} has the {REMOTE_CUE} cue and the node was started with a model '
                         f'without it (no SIFT topics): restart the node to use it')
    model.check_usable(method)
    return model


class ModelSlots:
    """The models of one place node. Not thread-safe: the node calls it under its lock (the loader only
    through `offer`).

    `open_stream(model, options, **engine)` builds a model's stream (`StreamingCascade.from_model` with the
    node's engine options); every stream takes its request ids from one counter (`ids`), so the requests
    of an old and a new model never share an id. A new model's stream keeps the running one's SIFT timeout,
    and its tau and temporal gate unless `switch` is told to take the new model's (what the node does for
    the parameters the user never set)."""

    def __init__(self, model, path: str, method: str,
                 open_stream: Callable[..., StreamingCascade]):
        self.method = method                       # the node's `method` parameter ('' : each model's default)
        self._open_stream = open_stream
        self._ids = itertools.count(1)
        self.current = ModelSlot(model, path, open_stream(model, StreamOptions(method or None), ids=self._ids))
        self.retiring: list[ModelSlot] = []        # swapped out, deciding the frames they hold
        self.swap = Swap()
        self.loader = ModelLoader('place_node.model')
        self._ready: tuple | None = None           # (parameter value, folder, model, seconds) for the worker
        self._backlog: list[Decision] = []         # the current model's decisions waiting for the retiring ones
        self._retired_counts: dict[str, int] = {}  # stream counts of the streams dropped after a swap
        self._first_of_model = False

    # ------------------------------------------------------------------ the models
    def all(self) -> list[ModelSlot]:
        """Every model still deciding frames: the retiring ones first, then the current one."""
        return [*self.retiring, self.current]

    def owner(self, request_id: int) -> ModelSlot:
        """The model whose stream sent `request_id` (the current one when none holds it: a late reply)."""
        return next((s for s in self.all() if s.stream.holds(request_id)), self.current)

    def took_frame(self, seq: int) -> None:
        """The current model took frame `seq` (the first one after a swap is recorded)."""
        if self._first_of_model:
            self.swap.first_frame, self._first_of_model = seq, False

    def counts(self) -> dict[str, int]:
        """The stream counts summed over every model the node ran."""
        counts = dict(self._retired_counts)
        for slot in self.all():
            for k, v in vars(slot.stream.stats).items():
                counts[k] = counts.get(k, 0) + v
        return counts

    # ------------------------------------------------------------------ a swap
    def offer(self, value: str, path: str, model, seconds: float) -> None:
        """A loaded model for the worker to switch to (`value`: the `model` parameter it came from)."""
        self._ready = (value, path, model, seconds)

    def failed(self, reason: str) -> None:
        self.swap.failed += 1
        self.swap.error = reason

    @property
    def switch_due(self) -> bool:
        """A loaded model waits and no earlier swap still holds frames (one old model at a time)."""
        return self._ready is not None and not self.retiring

    def switch(self, from_model: Collection[str] = ()) -> tuple[str, ModelSlot]:
        """Between two frames: the loaded model takes the next frame, at the running stream's tau and gate,
        or at the new model's for those named in `from_model` ('tau', 'gate'): as a stream of that model
        starts. Returns the `model` parameter value it came from and the model it replaced."""
        unknown = set(from_model) - {'tau', 'gate'}
        if unknown:
            raise ValueError(f'from_model names {sorted(unknown)}: expected tau and gate only')
        value, path, model, seconds = self._ready
        self._ready = None
        old = self.current
        if old.stream.undecided:
            self.retiring.append(old)
        else:
            self._retire(old)
        options = StreamOptions(self.method or None, None if 'tau' in from_model else old.stream.tau,
                                MODEL_GATE if 'gate' in from_model else old.stream.gate.threshold)
        self.current = ModelSlot(model, path, self._open_stream(model, options, ids=self._ids,
                                                                  timeout=old.stream.timeout))
        self.swap.done += 1
        self.swap.load_s = seconds
        self.swap.first_frame = None
        self._first_of_model = True
        return value, old

    def in_order(self, decisions: list[Decision], slot: ModelSlot) -> list[Decision]:
        """The decisions of `slot`'s update that can be published now, in frame order: the current model's
        wait while a retiring one holds frames, and are released once the last retiring one is done."""
        if slot is self.current and self.retiring:
            self._backlog += decisions
            return []
        out = list(decisions)
        if slot is not self.current:
            for done in [s for s in self.retiring if not s.stream.undecided]:
                self.retiring.remove(done)
                self._retire(done)
            if not self.retiring:
                out += self._backlog
                self._backlog = []
        return out

    def _retire(self, slot: ModelSlot) -> None:
        for k, v in vars(slot.stream.stats).items():
            self._retired_counts[k] = self._retired_counts.get(k, 0) + v
