"""What both nodes share: model lookup, rolling statistics, diagnostics and a clean `main()`."""
from __future__ import annotations

import math
import sys
import threading
from collections import deque
from typing import Callable, Iterable

import numpy as np

PACKAGE = 'place_recognition'


class StartupError(Exception):
    """The node cannot start (no model, a broken model, a bad parameter): one line, exit code 1."""


def load_model(path: str, parameter: str = 'model'):
    """The `PlaceModel` at `path` (the bundled default when empty); StartupError naming the parameter."""
    from ..bundled import default_model_dir
    from ..model import ModelError, PlaceModel
    if not path:
        try:
            path = str(default_model_dir())
        except FileNotFoundError:
            raise StartupError(f"no model: parameter '{parameter}' is empty and no bundled model was found in "
                               f'share/{PACKAGE}/models/default; set it, e.g. --ros-args -p {parameter}:=/path/to/model'
                               ) from None
    try:
        return PlaceModel.load(path)
    except ModelError as e:
        raise StartupError(f"parameter '{parameter}' = {path!r}: {e}") from None


class Rolling:
    """The last `size` values of a measurement, for p50/p95 in diagnostics (thread-safe enough: appends)."""

    def __init__(self, size: int = 1000):
        self.values: deque[float] = deque(maxlen=size)

    def add(self, value: float) -> None:
        self.values.append(float(value))

    def percentile(self, q: float) -> float:
        return float(np.percentile(np.fromiter(self.values, float), q)) if self.values else math.nan


def key_values(pairs: Iterable[tuple[str, object]]):
    """diagnostic_msgs/KeyValue list; floats with 4 significant digits, as diagnostic_updater shows them."""
    from diagnostic_msgs.msg import KeyValue

    def text(v: object) -> str:
        if isinstance(v, float):
            return 'nan' if math.isnan(v) else f'{v:.4g}'
        return str(v)
    return [KeyValue(key=k, value=text(v)) for k, v in pairs]


def diagnostics_publisher(node):
    """The node's publisher on /diagnostics (diagnostic_msgs is imported here, not at module import)."""
    from diagnostic_msgs.msg import DiagnosticArray
    return node.create_publisher(DiagnosticArray, '/diagnostics', 10)


def diagnostic_array(node, task: str, hardware_id: str, level: int, message: str, values):
    """One DiagnosticArray with one status named '<node>: <task>' (diagnostic_updater's convention).

    The node is named with its namespace (e.g. 'robot1/place_node') so several robots' nodes stay apart.
    """
    from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
    name = node.get_fully_qualified_name().lstrip('/')
    status = DiagnosticStatus(level=bytes([level]), name=f'{name}: {task}', message=message,
                              hardware_id=hardware_id, values=key_values(values))
    array = DiagnosticArray(status=[status])
    array.header.stamp = node.get_clock().now().to_msg()
    return array


OK, WARN, ERROR = 0, 1, 2


def guarded(method):
    """A node callback that logs (throttled) instead of raising: an exception in a callback would end spin().

    What it catches is counted in the node's `callback_errors` (callback name -> count), which the
    node's diagnostics report as internal errors."""
    import functools

    @functools.wraps(method)
    def wrapper(self, *args, **kwargs):
        try:
            return method(self, *args, **kwargs)
        except Exception as e:  # noqa: BLE001 - a node keeps running; the error is logged and counted
            self.get_logger().error(f'{method.__name__}: {type(e).__name__}: {e}', throttle_duration_sec=5.0)
            self.callback_errors[method.__name__] = self.callback_errors.get(method.__name__, 0) + 1
    return wrapper


def internal_errors(callback_errors: dict, worker: 'Worker') -> int:
    """Exceptions caught so far in a node's callbacks (`guarded`) and in its worker thread."""
    return sum(callback_errors.values()) + worker.errors


def run(node_factory: Callable[[], object], args: list[str] | None = None) -> int:
    """Spin one node until Ctrl-C / SIGTERM / shutdown, then clean up; the `main()` of both nodes.

    Exit code 0 on a normal stop, 1 when the node cannot start (the reason is logged in one line).
    """
    import rclpy
    from rclpy.executors import ExternalShutdownException

    from ..memory import keep_freed_memory
    keep_freed_memory()         # per-frame buffers are reused, not page-faulted in again (see memory.py)
    rclpy.init(args=sys.argv if args is None else args)
    node = None
    code = 0
    try:
        node = node_factory()
        rclpy.spin(node)
    except StartupError as e:
        rclpy.logging.get_logger(PACKAGE).fatal(str(e))
        code = 1
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        if node is not None:
            close = getattr(node, 'close', None)
            if close is not None:
                close()
            node.destroy_node()
        rclpy.try_shutdown()
    return code


SPIN_THREAD = 'place_recognition.spin'


def spin_in_background(executor) -> threading.Thread:
    """Spin `executor` on a daemon thread until it (or the context) is shut down, without a stray traceback."""
    from rclpy.executors import ExternalShutdownException

    def spin() -> None:
        try:
            executor.spin()
        except ExternalShutdownException:
            pass
    thread = threading.Thread(target=spin, name=SPIN_THREAD, daemon=True)
    thread.start()
    return thread


def stop_spinning(executor, thread: threading.Thread | None, timeout: float = 5.0) -> None:
    """Shut `executor` down and wait for its spin thread to return.

    A spin thread still inside rclpy's wait when the interpreter exits aborts the process
    ("terminate called without an active exception", ros2/rclpy#1484), so it is joined first."""
    executor.shutdown()
    if thread is not None and thread is not threading.current_thread():
        thread.join(timeout)


class Worker:
    """A daemon thread running `step(stop_event)` in a loop until `stop()`; exceptions are logged (throttled)
    and counted in `errors`, not fatal."""

    def __init__(self, name: str, step: Callable[[threading.Event], None], logger):
        self.errors = 0
        self._stop = threading.Event()
        self._step, self._logger = step, logger
        self._thread = threading.Thread(target=self._loop, name=name, daemon=True)

    def start(self) -> 'Worker':
        self._thread.start()
        return self

    def _loop(self) -> None:
        while not self._stop.is_set():
            try:
                self._step(self._stop)
            except Exception as e:  # noqa: BLE001 - a node keeps running; the error is logged and counted
                self.errors += 1
                self._logger.error(f'internal error: {type(e).__name__}: {e}', throttle_duration_sec=5.0)

    def stop(self, condition: threading.Condition | None = None, timeout: float = 2.0) -> None:
        """Stop the loop; `condition` (the one `step` waits on, if any) is notified so it wakes at once."""
        self._stop.set()
        if condition is not None:
            with condition:
                condition.notify_all()
        self._thread.join(timeout)
