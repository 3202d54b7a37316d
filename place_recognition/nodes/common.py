"""What both nodes share: model lookup, rolling statistics, diagnostics and a clean `main()`."""
from __future__ import annotations

import math
import sys
import threading
from collections import deque
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from typing import Any, Callable, Iterable

import numpy as np

PACKAGE = 'place_recognition'


class StartupError(Exception):
    """The node cannot start (no model, a broken model, a bad parameter): one line, exit code 1."""


def load_model(path: str, parameter: str = 'model'):
    """The `PlaceModel` at `path` (the bundled default when empty); StartupError naming the parameter."""
    from place_recognition.model.bundled import default_model_dir
    from place_recognition.model.format import ModelError
    from place_recognition.model.place_model import PlaceModel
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


@contextmanager
def starting(logger, model_value: str) -> Iterator:
    """Around a node's start: says at once which model it loads, and, the moment numba starts compiling a loop
    it has not cached (a first start after an install: tens of seconds), that it compiles; yields the
    `cues.compiled.Compiles` for `loaded`."""
    from place_recognition.cues.compiled import watch_compiles
    from place_recognition.nodes.model_swap import resolve_model_path
    folder = resolve_model_path(model_value)
    if folder:
        logger.info(f'loading model {folder}')

    def compiling(name: str) -> None:
        logger.info(f"compiling the numba loops for this CPU ({name} first): they are not in numba's cache (the "
                    'first start after an install, or on another CPU); tens of seconds, once')
    with watch_compiles(compiling) as compiles:
        yield compiles


class Interrupted(Exception):
    """Ctrl-C / SIGTERM came while the node was starting (rclpy shut its context down): stop quietly, exit 0."""


def loaded(node, model, seconds: float, compiles) -> None:
    """The line after `starting`: the model is in, how long it took, and what numba compiled for it; Interrupted
    when a signal stopped the start meanwhile (the node's log could no longer reach /rosout)."""
    if not context_ok(node):
        raise Interrupted
    logger = node.get_logger()
    from place_recognition.cues import compiled
    kept = ('numba caches them for the next start' if compiled.CACHED else
            'numba found no writable cache folder: every start compiles them (set NUMBA_CACHE_DIR)')
    built = f'; {compiles.count} numba loops compiled in {compiles.seconds:.1f} s, {kept}' if compiles.count else ''

    logger.info(f'model {model.identity} loaded in {seconds:.2f} s{built}')


def starting_line(node, text: str) -> None:
    """One info line of a node's start after `loaded`; Interrupted when a signal shut the context down meanwhile
    (the line could no longer reach /rosout)."""
    if not context_ok(node):
        raise Interrupted
    node.get_logger().info(text)


@dataclass(frozen=True)
class ParameterSpec:
    """One node parameter: its default (which gives its type), description, range and whether it is read-only.

    `check` is the one validation of a value, at startup and at run time: a double parameter takes an
    integer too (a params file's `sift_timeout: 1`, `ros2 param set ... temporal_gate 0`), NaN never,
    infinities only where `finite` is false."""

    name: str
    default: Any
    description: str
    read_only: bool = True
    low: float | None = None
    high: float | None = None
    finite: bool = True

    @property
    def kind(self) -> type:
        return type(self.default)

    def expected(self) -> str:
        if self.kind is bool:
            return 'true or false'
        if self.kind is str:
            return 'a string'
        what, show = ('an integer', int) if self.kind is int else ('a number', lambda x: f'{x:g}')
        if self.low is not None and self.high is not None:
            return f'{what} from {show(self.low)} to {show(self.high)}'
        return what

    def check(self, value: Any) -> Any:
        """`value` as the parameter's type; ValueError('must be ..., got ...') when it is not one."""
        kind, given = self.kind, value
        if kind is bool or kind is str:
            ok = isinstance(value, kind)
        elif isinstance(value, bool) or not isinstance(value, (int, float)):
            ok = False
        elif kind is int:
            ok = isinstance(value, int)
        else:
            value = float(value)
            ok = not math.isnan(value) and (math.isfinite(value) or not self.finite)
        if ok and kind in (int, float):
            ok = (self.low is None or value >= self.low) and (self.high is None or value <= self.high)
        if not ok:
            raise ValueError(f'must be {self.expected()}, got {given!r}')
        return value

    def descriptor(self):
        from rcl_interfaces.msg import FloatingPointRange, IntegerRange, ParameterDescriptor
        ranges = {}
        if self.low is not None and self.high is not None:
            if self.kind is int:
                ranges['integer_range'] = [IntegerRange(from_value=int(self.low), to_value=int(self.high), step=1)]
            elif self.kind is float:
                ranges['floating_point_range'] = [FloatingPointRange(from_value=float(self.low),
                                                                     to_value=float(self.high), step=0.0)]
        return ParameterDescriptor(description=self.description, read_only=self.read_only, **ranges)


def check_given(node, spec: ParameterSpec) -> None:
    """StartupError (one line naming it) when the value given for `spec` at startup is bad: for a parameter
    declared only after the slow part of a start (its default comes from the model), checked before it."""
    given = getattr(node, '_parameter_overrides', {})
    if spec.name in given:
        try:
            spec.check(given[spec.name].value)
        except ValueError as e:
            raise StartupError(f"parameter '{spec.name}' {e}") from None


def declare(node, spec: ParameterSpec) -> Any:
    """Declare `spec` on `node` and return its value; StartupError (one line naming it) for a bad value.

    The value given at startup (command line, params file, `parameter_overrides`) is checked by
    `spec.check` before it is declared, so a wrong type or range is a one-line reason, not rclpy's
    traceback, and a YAML integer for a double parameter is taken as that number."""
    from rclpy.exceptions import ParameterException
    given = getattr(node, '_parameter_overrides', {})      # rclpy's startup values of this node
    try:
        if spec.name in given:
            raw = given[spec.name].value
            try:
                value = spec.check(raw)
            except ValueError as e:
                raise StartupError(f"parameter '{spec.name}' {e}") from None
            return node.declare_parameter(spec.name, value, spec.descriptor(), ignore_override=True).value
        return node.declare_parameter(spec.name, spec.check(spec.default), spec.descriptor()).value
    except ParameterException as e:            # not expected after the check above; still one line
        raise StartupError(f"parameter '{spec.name}': {e}") from None


def integers_as_doubles(specs: Iterable[ParameterSpec]) -> Callable:
    """A pre-set-parameters callback: an integer set for a double parameter at run time becomes that double
    (`ros2 param set /place_node temporal_gate 0`), so the declared type and range apply to it."""
    from rclpy.parameter import Parameter
    doubles = {s.name for s in specs if s.kind is float}

    def coerce(params):
        return [Parameter(p.name, Parameter.Type.DOUBLE, float(p.value))
                if p.name in doubles and p.type_ == Parameter.Type.INTEGER else p for p in params]
    return coerce


# 1920x1200: 1920x1080 cameras fit; SIFT there took 1.3 GB and 1 s per frame (README, "Parameters")
MAX_IMAGE_PIXELS = 1920 * 1200


def max_image_pixels_spec() -> ParameterSpec:
    """`max_image_pixels`, the same parameter in both nodes."""
    return ParameterSpec('max_image_pixels', MAX_IMAGE_PIXELS,
                         'frames with more pixels (width x height) are refused as bad frames (too large) before '
                         'they are decoded (compressed: from the size in their header); the default 2304000 '
                         '(1920x1200) keeps 1920x1080 working', low=1, high=1_000_000_000)


def context_ok(node) -> bool:
    """False once the node's context was shut down (Ctrl-C: rclpy's signal handler shuts it down while the
    worker may still be publishing); True for objects without one."""
    context = getattr(node, 'context', None)
    return context is None or context.ok()


def ended_by_shutdown(error: BaseException, context) -> bool:
    """True when `error`, raised by a spin, is the shutdown and not a fault: a RuntimeError (rclpy's
    `RCLError` is one) once `context` is no longer ok. rclpy's signal handler shuts the context down
    from another thread, so a spin that had just checked it may still build a wait set on the dead
    context: `RCLError: failed to initialize wait set: the given context is not valid`."""
    return isinstance(error, RuntimeError) and context is not None and not context.ok()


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
    node's diagnostics report as internal errors. After the context was shut down (Ctrl-C) a failing
    callback (a publish or graph query into the dead context) is neither logged nor counted."""
    import functools

    @functools.wraps(method)
    def wrapper(self, *args, **kwargs):
        try:
            return method(self, *args, **kwargs)
        except Exception as e:  # noqa: BLE001 - a node keeps running; the error is logged and counted
            if not context_ok(self):
                return None
            self.get_logger().error(f'{method.__name__}: {type(e).__name__}: {e}', throttle_duration_sec=5.0)
            self.callback_errors[method.__name__] = self.callback_errors.get(method.__name__, 0) + 1
    return wrapper


def internal_errors(callback_errors: dict, worker: 'Worker') -> int:
    """Exceptions caught so far in a node's callbacks (`guarded`) and in its worker thread."""
    return sum(callback_errors.values()) + worker.errors


def startup_logger(error: BaseException):
    """The logger of the node whose constructor raised `error` (its name as namespaced and remapped, found in the
    constructor's frame), or the package's when it failed before the node existed."""
    import rclpy
    from rclpy.node import Node
    tb = error.__traceback__
    while tb is not None:
        node = tb.tb_frame.f_locals.get('self')
        if isinstance(node, Node):
            return node.get_logger()
        tb = tb.tb_next
    return rclpy.logging.get_logger(PACKAGE)


def run(node_factory: Callable[[], object], args: list[str] | None = None) -> int:
    """Spin one node until Ctrl-C / SIGTERM / shutdown, then clean up; the `main()` of both nodes.

    Exit code 0 on a normal stop (a spin that fails because the context was shut down under it is
    one, see `ended_by_shutdown`), 1 when the node cannot start (the reason is logged in one line).
    Any other exception of the spin is raised, after the node is cleaned up.
    """
    import rclpy
    from rclpy.executors import ExternalShutdownException
    from rclpy.utilities import get_default_context

    from place_recognition.util.blas import single_blas_thread
    from place_recognition.util.memory import keep_freed_memory
    keep_freed_memory()         # per-frame buffers are reused, not page-faulted in again (see memory.py)
    single_blas_thread()        # small matrices: more BLAS threads only spin between calls (see blas.py)
    rclpy.init(args=sys.argv if args is None else args)
    node = None
    code = 0
    try:
        node = node_factory()
        rclpy.spin(node)
    except StartupError as e:
        startup_logger(e).fatal(str(e))
        code = 1
    except (KeyboardInterrupt, ExternalShutdownException, Interrupted):
        pass
    except RuntimeError as e:
        if not ended_by_shutdown(e, get_default_context() if node is None else node.context):
            raise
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
    """Spin `executor` on a daemon thread until it (or the context) is shut down, without a stray traceback
    (any other exception of the spin ends the thread with its traceback, see `ended_by_shutdown`).

    Once `stop_spinning` has asked the executor to shut down, whatever the spin raises is part of that: rclpy's
    executor can trigger a guard condition that its shutdown is destroying (`InvalidHandle: cannot use
    Destroyable because destruction was requested`, ros2/rclpy#1355), which is no fault of the program."""
    from rclpy.executors import ExternalShutdownException
    stopping = threading.Event()

    def spin() -> None:
        try:
            executor.spin()
        except ExternalShutdownException:
            pass
        except Exception as e:
            if not (stopping.is_set() or ended_by_shutdown(e, executor.context)):
                raise
    thread = threading.Thread(target=spin, name=SPIN_THREAD, daemon=True)
    thread.stopping = stopping      # set by stop_spinning before the executor's shutdown
    thread.start()
    return thread


def stop_spinning(executor, thread: threading.Thread | None, timeout: float = 5.0) -> None:
    """Shut `executor` down and wait for its spin thread to return.

    A spin thread still inside rclpy's wait when the interpreter exits aborts the process
    ("terminate called without an active exception", ros2/rclpy#1484), so it is joined first."""
    stopping = getattr(thread, 'stopping', None)
    if stopping is not None:
        stopping.set()
    executor.shutdown()
    if thread is not None and thread is not threading.current_thread():
        thread.join(timeout)


class Worker:
    """A daemon thread running `step(stop_event)` in a loop until `stop()`; exceptions are logged (throttled)
    and counted in `errors`, not fatal.

    `alive` (e.g. the node's context.ok): a step that fails once it is false failed because the node
    is shutting down (Ctrl-C shuts the context down before the node stops its worker: a publish then
    raises "publisher's context is invalid"); the loop ends quietly, nothing logged or counted."""

    def __init__(self, name: str, step: Callable[[threading.Event], None], logger,
                 alive: Callable[[], bool] | None = None):
        self.errors = 0
        self._stop = threading.Event()
        self._step, self._logger, self._alive = step, logger, alive
        self._thread = threading.Thread(target=self._loop, name=name, daemon=True)

    def start(self) -> 'Worker':
        self._thread.start()
        return self

    def _loop(self) -> None:
        while not self._stop.is_set():
            try:
                self._step(self._stop)
            except Exception as e:  # noqa: BLE001 - a node keeps running; the error is logged and counted
                if self._alive is not None and not self._alive():
                    return
                self.errors += 1
                self._logger.error(f'internal error: {type(e).__name__}: {e}', throttle_duration_sec=5.0)

    @property
    def running(self) -> bool:
        return self._thread.is_alive()

    def stop(self, condition: threading.Condition | None = None, timeout: float = 2.0) -> None:
        """Stop the loop; `condition` (the one `step` waits on, if any) is notified so it wakes at once."""
        self._stop.set()
        if condition is not None:
            with condition:
                condition.notify_all()
        self._thread.join(timeout)
