"""Taking a new model without a restart (both nodes): the quick check of a `model` value and the load in a
background thread, so the node goes on with the model it holds while the new one loads (ROS-free)."""
from __future__ import annotations

import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

from place_recognition.util.errors import one_line


def resolve_model_path(path: str) -> str:
    """The folder a `model` value names (the bundled default for an empty one; '' when there is none)."""
    if path:
        return str(path)
    from place_recognition.model.bundled import default_model_dir
    try:
        return str(default_model_dir())
    except FileNotFoundError:
        return ''


def model_path_problem(path: Any) -> str | None:
    """Why `path` obviously is no model folder (checked in the parameter callback, before any load), or None
    when it may be one (the load finds the rest: a broken model.json, missing arrays, ...)."""
    if not isinstance(path, str):
        return f'must be a string (a model folder), got {path!r}'
    folder = resolve_model_path(path)
    if not folder:
        return 'is empty and no bundled model was found in share/place_recognition/models/default'
    p = Path(folder)
    if not p.exists():
        return f'= {folder!r}: no such folder'
    if not p.is_dir():
        return f'= {folder!r}: not a folder'
    if not (p / 'model.json').is_file():
        return f'= {folder!r}: no model.json in it'
    return None


class ModelLoader:
    """Loads one model at a time beside the one the node holds: `start(path, build, done, started)` returns at
    once; `started()` runs first (the node's "loading" line, so it comes before anything the load says), then
    a thread runs `build(PlaceModel.load(path))` and `done(result, None, seconds)`, or
    `done(None, reason, seconds)` when the load or `build` raised (the node keeps its model)."""

    def __init__(self, name: str):
        self.name = name
        self._lock = threading.Lock()
        self.loading: str | None = None        # the folder being loaded

    @property
    def busy(self) -> bool:
        with self._lock:
            return self.loading is not None

    def start(self, path: str, build: Callable[[Any], Any], done: Callable[[Any, str | None, float], None],
              started: Callable[[], None] | None = None) -> bool:
        """False (nothing started) while another load is running."""
        with self._lock:
            if self.loading is not None:
                return False
            self.loading = path
        if started is not None:
            started()
        threading.Thread(target=self._run, args=(path, build, done), name=self.name, daemon=True).start()
        return True

    def _run(self, path: str, build, done) -> None:
        from place_recognition.model.place_model import PlaceModel
        t0 = time.perf_counter()
        result, reason = None, None
        try:
            result = build(PlaceModel.load(path))
        except Exception as e:  # noqa: BLE001 - a broken model must not take the node down
            reason = one_line(e, whole=True)
        seconds = time.perf_counter() - t0
        with self._lock:
            self.loading = None
        done(result, reason, seconds)


def set_back(node, value: str, running: str, wait: float = 2.0, alive: Callable[[], bool] = lambda: True) -> None:
    """After a failed load of `value`, set the node's `model` parameter back to `running` (what it still runs).

    A load can fail before rclpy has stored the value its parameter callback accepted: wait for it first.
    `alive`: False once the node is closing; a node destroyed meanwhile (shut down during a failed swap) has no
    parameters to set, and that is the shutdown, not a fault."""
    if value == running:
        return
    from rclpy.parameter import Parameter
    deadline = time.monotonic() + wait
    while alive() and node.get_parameter('model').value != value and time.monotonic() < deadline:
        time.sleep(0.01)
    if not alive() or node.get_parameter('model').value != value:
        return
    try:
        node.set_parameters([Parameter('model', value=running)])
    except Exception:
        if alive():
            raise
