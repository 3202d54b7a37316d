"""Running the nodes for tests: separate processes (as `ros2 run` starts them) and a probe node in the test process.

DDS stays on loopback with a random domain id per test run (set in test/conftest.py).
"""
from __future__ import annotations

import json
import os
import signal
import struct
import subprocess
import sys
import threading
import time
import zlib

import numpy as np
import pytest

rclpy = pytest.importorskip('rclpy', reason='ROS 2 Python (rclpy) is not installed')

READY = {'place_node': 'listening on', 'sift_node': 'answering SIFT requests'}
CONNECTED = 'SIFT node connected'      # place_node's line once it reaches a SIFT node


class NodeProcess:
    """One node in its own process; its log lines are collected; `stop()` sends SIGINT and returns the exit code."""

    def __init__(self, node: str, params: dict | None = None, namespace: str | None = None, executable=None,
                 remaps: dict | None = None, params_file: str | None = None, env: dict | None = None):
        cmd = list(executable) if executable else [sys.executable, '-m', f'place_recognition.nodes.{node}']
        cmd += ['--ros-args']
        if params_file:
            cmd += ['--params-file', str(params_file)]
        for k, v in (params or {}).items():
            cmd += ['-p', f'{k}:={v}']
        if namespace:
            cmd += ['-r', f'__ns:={namespace}']
        for a, b in (remaps or {}).items():
            cmd += ['-r', f'{a}:={b}']
        self.node, self.namespace = node, namespace
        env = dict(os.environ, PYTHONUNBUFFERED='1', RCUTILS_LOGGING_BUFFERED_STREAM='0', **(env or {}))
        self.proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, env=env)
        self.lines: list[str] = []
        self._interrupted = False
        self._reader = threading.Thread(target=self._read, daemon=True)
        self._reader.start()

    def _read(self) -> None:
        for line in self.proc.stdout:
            self.lines.append(line.rstrip('\n'))

    @property
    def output(self) -> str:
        return '\n'.join(self.lines)

    def wait_ready(self, timeout: float = 180.0) -> None:
        # 180 s: the graph starts 17 node processes at once, about 4 s of CPU each, and on a loaded
        # 2-core machine the last ones came up after more than 60 s (alone a node is ready in 1-2 s)
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            if READY[self.node] in self.output:
                return
            if self.proc.poll() is not None:
                self._reader.join(2)
                raise AssertionError(f'{self.node} exited with {self.proc.returncode}:\n{self.output}')
            time.sleep(0.05)
        raise AssertionError(f'{self.node} not ready after {timeout} s:\n{self.output}')

    def wait_for(self, text: str, timeout: float = 30.0) -> None:
        """Until a log line holds `text` (AssertionError with the log after `timeout`)."""
        deadline = time.monotonic() + timeout
        while text not in self.output:
            if time.monotonic() > deadline or self.proc.poll() is not None:
                raise AssertionError(f'{self.node}: {text!r} not logged within {timeout} s:\n{self.output}')
            time.sleep(0.05)

    def interrupt(self, sig=signal.SIGINT) -> None:
        """Send `sig` once (a second SIGINT would interrupt the node's own clean shutdown)."""
        if self.proc.poll() is None and not self._interrupted:
            self.proc.send_signal(sig)
            self._interrupted = True

    def stop(self, sig=signal.SIGINT, timeout: float = 15.0) -> int:
        if self.proc.poll() is None:
            self.interrupt(sig)
            try:
                self.proc.wait(timeout)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()
        self._reader.join(2)
        return self.proc.returncode


class RecordingLogger:
    """Stands in for a node's logger (`monkeypatch.setattr(node, 'get_logger', lambda: rec)`): records
    (level, text, keyword arguments) of every call, throttled or not. It does not pass them on: rclpy keys
    a logger's severity and throttling by call site, and here every call would come from one."""

    def __init__(self):
        self.lines: list[tuple] = []

    def __getattr__(self, level):
        def log(text, **kwargs):
            self.lines.append((level, text, kwargs))
            return True
        return log

    def said(self, level: str, text: str) -> list[tuple]:
        """The records at `level` ('warning' and 'warn' alike) whose text holds `text`."""
        levels = {'warn', 'warning'} if level in ('warn', 'warning') else {level}
        return [r for r in self.lines if r[0] in levels and text in r[1]]


def wait_until(condition, timeout: float = 20.0, what: str = 'condition') -> None:
    """Poll `condition()` until true (AssertionError after `timeout` s: generous, for a loaded machine)."""
    deadline = time.monotonic() + timeout
    while not condition():
        if time.monotonic() > deadline:
            raise AssertionError(f'{what} not reached within {timeout} s')
        time.sleep(0.02)


class Probe:
    """The test's own rclpy node: publishes frames, records topics, sets parameters; spun in a thread."""

    def __init__(self):
        from rclpy.executors import SingleThreadedExecutor
        from rclpy.node import Node
        if not rclpy.ok():
            rclpy.init()
        self.node = Node(f'test_probe_{os.getpid()}')
        self.lock = threading.Lock()
        self.diagnostics: dict[str, object] = {}
        self._subs = []
        self._recorded: dict = {}       # topic -> the subscription `record` made
        from diagnostic_msgs.msg import DiagnosticArray
        self._subs.append(self.node.create_subscription(DiagnosticArray, '/diagnostics', self._on_diag, 50))
        self.executor = SingleThreadedExecutor()
        self.executor.add_node(self.node)
        from place_recognition.nodes.common import spin_in_background
        self._thread = spin_in_background(self.executor)

    def _on_diag(self, msg) -> None:
        with self.lock:
            for status in msg.status:
                self.diagnostics[status.name] = (time.monotonic(), status)

    def diagnostic(self, name: str, timeout: float = 5.0, newer_than: float = 0.0):
        """The latest status called `name` that arrived after `newer_than` (time.monotonic())."""
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            with self.lock:
                arrived, status = self.diagnostics.get(name, (None, None))
            if status is not None and arrived > newer_than:
                return status
            time.sleep(0.05)
        raise AssertionError(f'no diagnostics {name!r}; have {sorted(self.diagnostics)}')

    def record(self, msg_type, topic: str, qos=None):
        """A list that fills with (time.monotonic(), message) of `topic`."""
        from rclpy.qos import QoSProfile, ReliabilityPolicy
        got: list = []
        qos = qos or QoSProfile(depth=200, reliability=ReliabilityPolicy.RELIABLE)
        self._subs.append(self.node.create_subscription(msg_type, topic, lambda m: got.append((time.monotonic(), m)),
                                                        qos))
        self._recorded[topic] = self._subs[-1]
        return got

    def wait_matched(self, topic: str, timeout: float = 30.0) -> None:
        """Wait until the recording of `topic` has matched a publisher: a message published before that is
        not delivered to it (discovery runs in the background, and under load it can lag a node's start)."""
        sub = self._recorded[topic]
        wait_until(lambda: sub.get_publisher_count() > 0, timeout, f'a publisher of {topic} matched')

    def publisher(self, msg_type, topic: str, qos=None, wait: bool = True):
        """A publisher on `topic` (reliable, depth 100 unless `qos`); with `wait`, once a subscriber matched."""
        from rclpy.qos import QoSProfile, ReliabilityPolicy
        pub = self.node.create_publisher(msg_type, topic,
                                         qos or QoSProfile(depth=100, reliability=ReliabilityPolicy.RELIABLE))
        deadline = time.monotonic() + 20
        while wait and pub.get_subscription_count() == 0 and time.monotonic() < deadline:
            time.sleep(0.05)
        time.sleep(0.3)
        return pub

    def set_parameter(self, node: str, name: str, value):
        """SetParameters on `node` (fully qualified); returns the SetParametersResult."""
        from rcl_interfaces.srv import SetParameters
        from rclpy.parameter import Parameter
        client = self.node.create_client(SetParameters, f'{node}/set_parameters')
        assert client.wait_for_service(timeout_sec=20), f'{node}/set_parameters not available'
        future = client.call_async(SetParameters.Request(parameters=[Parameter(name, value=value).to_parameter_msg()]))
        deadline = time.monotonic() + 20
        while not future.done() and time.monotonic() < deadline:
            time.sleep(0.02)
        self.node.destroy_client(client)
        return future.result().results[0]

    def close(self) -> None:
        self.executor.shutdown()
        self.node.destroy_node()


def diag_values(status) -> dict:
    return {kv.key: kv.value for kv in status.values}


def image_msg(image: np.ndarray, stamp_sec: int, frame_id: str = 'camera'):
    from sensor_msgs.msg import Image
    h, w = image.shape[:2]
    msg = Image(height=h, width=w, encoding='bgr8', is_bigendian=0, step=w * 3, data=image.tobytes())
    msg.header.stamp.sec = int(stamp_sec)
    msg.header.frame_id = frame_id
    return msg


def png_header(width: int, height: int) -> bytes:
    """The first bytes of a PNG of width x height (signature and IHDR), nothing after: what a size check reads."""
    ihdr = struct.pack('>IIBBBBB', width, height, 8, 2, 0, 0, 0)
    return b'\x89PNG\r\n\x1a\n' + struct.pack('>I', 13) + b'IHDR' + ihdr + struct.pack('>I', zlib.crc32(b'IHDR' + ihdr))


@pytest.fixture(scope='session')
def probe():
    p = Probe()
    yield p
    p.close()


@pytest.fixture(scope='session')
def live_dir(tmp_path_factory):
    return tmp_path_factory.mktemp('live')


@pytest.fixture(scope='session')
def live_model(synth_model, live_dir):
    """The synthetic model saved for the nodes, and a copy that differs (another identity)."""
    from place_recognition.model.place_model import PlaceModel
    path = live_dir / 'model'
    synth_model.save(path, overwrite=True)
    other = live_dir / 'other_model'
    synth_model.save(other, overwrite=True)
    manifest = json.loads((other / 'model.json').read_text())
    manifest['training']['note'] = 'another model'
    (other / 'model.json').write_text(json.dumps(manifest))
    model = PlaceModel.load(path)
    assert PlaceModel.load(other).identity != model.identity
    return model, path, other


@pytest.fixture(scope='session')
def live_frames(synth_test_frames):
    """The synthetic test frames (4 per place) as a Dataset, in a fixed interleaved order."""
    from place_recognition.data.dataset import Dataset
    from place_recognition.training.train import TrainingOptions  # noqa: F401  (conftest's synth places)
    labels = ['alpha', 'beta', 'gamma']
    return Dataset(names=[f'f{i:02d}' for i in range(len(synth_test_frames))],
                   labels=[labels[p] for p, _ in synth_test_frames], root='synthetic',
                   _frames=[img for _, img in synth_test_frames])


@pytest.fixture(scope='session')
def live_bags(live_frames, live_dir):
    from place_recognition.data.bags import export_bag
    raw, comp = live_dir / 'raw_bag', live_dir / 'compressed_bag'
    export_bag(live_frames, str(raw), fps=5.0, t0=100.0)
    export_bag(live_frames, str(comp), fps=5.0, t0=100.0, compressed=True)
    return raw, comp


@pytest.fixture(scope='session')
def tau_split(live_model, live_frames):
    """A tau between two CRFH confidences of the test frames: some frames need SIFT, some do not."""
    from place_recognition.runtime.cascade import Cascade
    model = live_model[0]
    runner = Cascade(model, 'moaa', np.inf)
    conf = np.unique([runner.run(img, stop_after=1).confidence for img in live_frames.iter_images()])
    mid = len(conf) // 2
    return float((conf[mid - 1] + conf[mid]) / 2)


@pytest.fixture(scope='session')
def graph(live_model, tau_split):
    """Every node the live tests use, started together (in parallel) and stopped at the end.

    /          place_node + sift_node, the healthy pair
    /mismatch  place_node + sift_node holding another model
    /alone     place_node with no SIFT node (queue 1: bursts drop frames; debug image on)
    /killed    place_node + sift_node (the SIFT node is killed during a test)
    /bad       place_node for bad raw frames
    /comp      place_node (compressed) + sift_node
    /r1, /r2   two place nodes (robots) sharing the SIFT node of /shared
    /gated     place_node (every frame unsure, temporal gate 0.5) + sift_node
    /qos       place_node with the default image QoS (reliable), no SIFT node
    /qos_be    place_node whose image subscription is made best effort by its qos_overrides parameter
    """
    model, path, other = live_model
    # the plain cascade (the temporal gate has its own pair below)
    common = {'model': str(path), 'method': 'moaa', 'tau': f'{tau_split:.12f}', 'temporal_gate': 0.0}
    nodes = {
        'place': NodeProcess('place_node', {**common, 'sift_timeout': 3.0}),
        'sift': NodeProcess('sift_node', {'model': str(path)}),
        'mismatch_place': NodeProcess('place_node', common, '/mismatch'),
        'mismatch_sift': NodeProcess('sift_node', {'model': str(other)}, '/mismatch'),
        'alone': NodeProcess('place_node', {**common, 'queue_size': 1, 'debug_image': 'true'}, '/alone'),
        'killed_place': NodeProcess('place_node', {**common, 'sift_timeout': 0.4}, '/killed'),
        'killed_sift': NodeProcess('sift_node', {'model': str(path)}, '/killed'),
        'bad': NodeProcess('place_node', common, '/bad'),
        'comp_place': NodeProcess('place_node', {**common, 'compressed': 'true', 'sift_timeout': 3.0}, '/comp'),
        'comp_sift': NodeProcess('sift_node', {'model': str(path)}, '/comp'),
        'shared_sift': NodeProcess('sift_node', {'model': str(path)}, '/shared'),
        'gated_place': NodeProcess('place_node', {**common, 'tau': 1e9, 'temporal_gate': 0.5, 'sift_timeout': 3.0},
                                   '/gated'),
        'gated_sift': NodeProcess('sift_node', {'model': str(path)}, '/gated'),
        'qos_place': NodeProcess('place_node', {**common, 'tau': -1e9}, '/qos'),
        'qos_be_place': NodeProcess('place_node', {
            **common, 'tau': -1e9, 'qos_overrides./qos_be/image.subscription.reliability': 'best_effort'}, '/qos_be'),
        **{f'robot{i}': NodeProcess('place_node', {**common, 'sift_timeout': 3.0}, f'/r{i}',
                                    remaps={'sift_request': '/shared/sift_request', 'sift_reply': '/shared/sift_reply'})
           for i in (1, 2)},
    }
    try:
        for n in nodes.values():
            n.wait_ready()
        for name in ('place', 'mismatch_place', 'killed_place', 'comp_place', 'robot1', 'robot2', 'gated_place'):
            nodes[name].wait_for(CONNECTED)     # DDS discovery of the SIFT node: else frames go CRFH-only
        yield nodes
    finally:
        for n in nodes.values():          # all at once: each node's shutdown overlaps the others'
            n.interrupt()
        for n in nodes.values():
            n.stop()
