"""What the nodes do with an unexpected exception: log it, count it, report it in diagnostics, keep running."""
from __future__ import annotations

import time
from types import SimpleNamespace

import pytest
import rclpy
from conftest import image_msg
from rclpy.parameter import Parameter

from place_recognition.nodes.common import WARN, Worker, guarded, internal_errors


class _Logger:
    def __init__(self):
        self.lines = []

    def error(self, text, **kwargs):
        self.lines.append(text)


def test_guarded_logs_and_counts_instead_of_raising():
    class Thing:
        def __init__(self):
            self.callback_errors, self.logger = {}, _Logger()

        def get_logger(self):
            return self.logger

        @guarded
        def on_message(self, value):
            if value < 0:
                raise ValueError(f'bad value {value}')
            return value

    t = Thing()
    assert t.on_message(3) == 3 and t.callback_errors == {}
    assert t.on_message(-1) is None and t.on_message(-2) is None
    assert t.callback_errors == {'on_message': 2}
    assert t.logger.lines == ['on_message: ValueError: bad value -1', 'on_message: ValueError: bad value -2']


def test_after_shutdown_a_failing_callback_or_worker_step_is_silent_and_not_counted():
    """Ctrl-C shuts the context down before the node stops: what then fails (a publish, a graph query)
    fails because of the shutdown, not a bug."""
    class Context:
        def __init__(self):
            self.alive = True

        def ok(self):
            return self.alive

    class Thing:
        def __init__(self):
            self.callback_errors, self.logger, self.context = {}, _Logger(), Context()

        def get_logger(self):
            return self.logger

        @guarded
        def on_timer(self):
            raise RuntimeError("Failed to publish: publisher's context is invalid")

    t = Thing()
    t.on_timer()
    assert t.callback_errors == {'on_timer': 1}
    t.context.alive = False
    t.on_timer()
    assert t.callback_errors == {'on_timer': 1} and len(t.logger.lines) == 1

    alive = [True]

    def step(stop):
        if not alive[0]:
            raise RuntimeError("Failed to publish: publisher's context is invalid")
        stop.wait(0.01)
    logger = _Logger()
    worker = Worker('test.shutdown', step, logger, alive=lambda: alive[0]).start()
    alive[0] = False
    worker._thread.join(10)
    assert not worker.running and worker.errors == 0 and logger.lines == []


WAIT_SET_ERROR = 'failed to initialize wait set: the given context is not valid'


class _SpunNode:
    """Stands in for a node whose spin fails as rclpy's does when the context dies under it."""

    def __init__(self, context):
        self.context, self.closed, self.destroyed = context, False, False

    def close(self):
        self.closed = True

    def destroy_node(self):
        self.destroyed = True


@pytest.fixture
def own_context():
    """A real rclpy context of the test's own (not the default one the probe may hold)."""
    from rclpy.context import Context
    context = Context()
    rclpy.init(context=context)
    yield context
    context.try_shutdown()


def _patched_run(monkeypatch, node, spin):
    from place_recognition.nodes import common
    from place_recognition.util import memory
    shut = []
    monkeypatch.setattr(memory, 'keep_freed_memory', lambda: True)
    monkeypatch.setattr(rclpy, 'init', lambda **kw: None)
    monkeypatch.setattr(rclpy, 'spin', spin)
    monkeypatch.setattr(rclpy, 'try_shutdown', lambda **kw: shut.append(True))
    return lambda: common.run(lambda: node, []), shut


def test_run_exits_0_when_spin_fails_because_the_context_was_shut_down(monkeypatch, own_context):
    """SIGINT shuts the context down from the signal handler; a spin about to wait then raises RCLError
    (wait set on an invalid context): that is the shutdown, exit code 0 and the node cleaned up."""
    from rclpy._rclpy_pybind11 import RCLError
    node = _SpunNode(own_context)

    def spin(n):
        own_context.shutdown()                         # what rclpy's SIGINT handler does meanwhile
        raise RCLError(WAIT_SET_ERROR)
    run, shut = _patched_run(monkeypatch, node, spin)
    assert run() == 0
    assert node.closed and node.destroyed and shut == [True]


def test_run_raises_a_spin_error_while_the_context_is_ok_after_cleaning_up(monkeypatch, own_context):
    from rclpy._rclpy_pybind11 import RCLError
    node = _SpunNode(own_context)

    def spin(n):
        raise RCLError(WAIT_SET_ERROR)
    run, shut = _patched_run(monkeypatch, node, spin)
    with pytest.raises(RCLError, match='failed to initialize wait set'):
        run()
    assert own_context.ok() and node.closed and node.destroyed and shut == [True]


@pytest.mark.parametrize('shut_down', [True, False])
def test_a_background_spin_ends_quietly_only_when_the_context_was_shut_down(monkeypatch, own_context, shut_down):
    import threading

    from rclpy._rclpy_pybind11 import RCLError
    from rclpy.executors import SingleThreadedExecutor

    from place_recognition.nodes.common import spin_in_background
    executor = SingleThreadedExecutor(context=own_context)

    def spin():
        if shut_down:
            own_context.shutdown()
        raise RCLError(WAIT_SET_ERROR)
    monkeypatch.setattr(executor, 'spin', spin)
    raised = []
    monkeypatch.setattr(threading, 'excepthook', lambda args: raised.append(args.exc_value))
    spin_in_background(executor).join(10)
    assert raised == [] if shut_down else [type(e) for e in raised] == [RCLError]


@pytest.mark.parametrize('stopped', [True, False])
def test_a_background_spin_torn_down_by_stop_spinning_ends_quietly(monkeypatch, own_context, stopped):
    """rclpy's executor can raise InvalidHandle (not a RuntimeError) while its shutdown destroys a guard
    condition the spin still triggers (ros2/rclpy#1355): after stop_spinning that is the teardown, before it
    a fault."""
    import threading

    from rclpy._rclpy_pybind11 import InvalidHandle
    from rclpy.executors import SingleThreadedExecutor

    from place_recognition.nodes.common import spin_in_background, stop_spinning
    executor = SingleThreadedExecutor(context=own_context)
    asked, release = threading.Event(), threading.Event()

    def spin():
        asked.set()
        release.wait(10)
        raise InvalidHandle('cannot use Destroyable because destruction was requested')
    monkeypatch.setattr(executor, 'spin', spin)
    raised = []
    monkeypatch.setattr(threading, 'excepthook', lambda args: raised.append(args.exc_value))
    thread = spin_in_background(executor)
    assert asked.wait(10)
    if stopped:
        monkeypatch.setattr(executor, 'shutdown', lambda *a, **k: release.set())
        stop_spinning(executor, thread)
    else:
        release.set()
        thread.join(10)
    assert not thread.is_alive() and own_context.ok()
    assert raised == [] if stopped else [type(e) for e in raised] == [InvalidHandle]


def test_worker_counts_the_errors_of_its_steps_and_keeps_running():
    calls = []

    def step(stop):
        calls.append(1)
        if len(calls) <= 3:
            raise RuntimeError('broken step')
        stop.wait(0.01)

    logger = _Logger()
    worker = Worker('test.worker', step, logger).start()
    deadline = time.monotonic() + 5
    while time.monotonic() < deadline and len(calls) < 6:
        time.sleep(0.01)
    worker.stop()
    assert len(calls) >= 6 and worker.errors == 3
    assert logger.lines[0] == 'internal error: RuntimeError: broken step'
    assert internal_errors({'a': 2, 'b': 1}, worker) == 6
    assert internal_errors({}, SimpleNamespace(errors=0)) == 0


def _status(msg):
    status = msg.status[0]
    return status.level[0], status.message, {kv.key: kv.value for kv in status.values}


@pytest.mark.parametrize('node_name', ['place_node', 'sift_node'])
def test_a_failing_callback_is_counted_and_reported_by_the_nodes_diagnostics(probe, live_model, live_frames,
                                                                            monkeypatch, node_name):
    if node_name == 'place_node':
        from place_recognition.nodes.place_node import PlaceNode as NodeClass
    else:
        from place_recognition.nodes.sift_node import SiftNode as NodeClass
    node = NodeClass(namespace=f'/faults_{node_name}', parameter_overrides=[
        Parameter('model', value=str(live_model[1]))])
    published = []
    real_publish = node._diag_pub.publish
    try:
        def broken_publish(msg):
            raise RuntimeError('publisher gone')
        monkeypatch.setattr(node._diag_pub, 'publish', broken_publish)
        node._publish_diagnostics()                       # raises inside: logged and counted, not raised
        assert node.callback_errors == {'_publish_diagnostics': 1}
        monkeypatch.setattr(node._diag_pub, 'publish', lambda msg: published.append(msg))
        if node_name == 'place_node':                     # and one failure in the worker thread
            def broken_evaluate(*args, **kwargs):
                raise RuntimeError('classifier broken')
            monkeypatch.setattr(node.cascade, 'evaluate', broken_evaluate)
            node._on_image(image_msg(next(live_frames.iter_images()), 100))
            deadline = time.monotonic() + 5
            while time.monotonic() < deadline and node._worker.errors == 0:
                time.sleep(0.01)
            assert node._worker.errors == 1
        node._publish_diagnostics()
    finally:
        monkeypatch.setattr(node._diag_pub, 'publish', real_publish)
        node.close()
        node.destroy_node()
    expected = 2 if node_name == 'place_node' else 1
    level, message, values = _status(published[0])
    assert values['internal errors'] == str(expected)
    assert level == WARN and f'{expected} internal errors' in message


def test_a_start_interrupted_while_the_model_loaded_stops_quietly_instead_of_logging():
    """Ctrl-C while the model loads: rclpy shut the context down, so the next line could not reach /rosout (rcl
    printed 'Failed to publish log message to rosout'); `loaded` stops the start instead (run exits 0)."""
    from place_recognition.nodes.common import Interrupted, loaded
    lines = []
    logger = SimpleNamespace(info=lines.append)
    compiles = SimpleNamespace(count=0, seconds=0.0)
    model = SimpleNamespace(identity='sha256:0')
    alive = SimpleNamespace(context=SimpleNamespace(ok=lambda: True), get_logger=lambda: logger)
    loaded(alive, model, 0.5, compiles)
    assert lines == ['model sha256:0 loaded in 0.50 s']
    stopped = SimpleNamespace(context=SimpleNamespace(ok=lambda: False), get_logger=lambda: logger)
    with pytest.raises(Interrupted):
        loaded(stopped, model, 0.5, compiles)
    assert len(lines) == 1
    # the start's later lines (after the load, up to 'listening on ...') stop the same way
    from place_recognition.nodes.common import starting_line
    starting_line(alive, 'listening')
    with pytest.raises(Interrupted):
        starting_line(stopped, 'listening')
    assert lines[1:] == ['listening']


@pytest.mark.parametrize('node_name', ['place_node', 'sift_node'])
def test_a_start_interrupted_at_its_last_line_stops_the_half_built_node(probe, live_model, monkeypatch, node_name):
    """A signal after the worker started (the 'listening' line): the constructor stops the worker and destroys the
    node before the start ends quietly, since run() never gets the node to clean up."""
    import place_recognition.nodes.place_node as place_module
    import place_recognition.nodes.sift_node as sift_module
    from place_recognition.nodes.common import Interrupted
    module, cls = (place_module, 'PlaceNode') if node_name == 'place_node' else (sift_module, 'SiftNode')
    built = []

    def interrupted(node, text):
        built.append(node)
        raise Interrupted
    monkeypatch.setattr(module, 'starting_line', interrupted)
    node_class = getattr(module, cls)
    destroyed = []
    real_destroy = node_class.destroy_node
    monkeypatch.setattr(node_class, 'destroy_node', lambda self: (destroyed.append(self), real_destroy(self))[1])
    with pytest.raises(Interrupted):
        node_class(namespace=f'/interrupted_{node_name}',
                   parameter_overrides=[Parameter('model', value=str(live_model[1]))])
    node = built[-1]
    assert node._closing and not node._worker._thread.is_alive() and destroyed == [node]
