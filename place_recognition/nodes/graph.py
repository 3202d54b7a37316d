"""Run the two nodes as separate processes and classify frames through them (what `demo` does).

`NodeGraph(model_dir)` starts `place_node` and `sift_node` the way `ros2 run` does (their own
processes, a namespace of their own, DDS kept on this machine), and `NodeGraph.classifier()` returns a
callable for `demo.run_demo`: it publishes one frame on the place node's camera topic, waits for its
decision on `~/decision` and returns it as a `runtime.cascade.Classification`.
"""
from __future__ import annotations

import os
import random
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np

from place_recognition.cues.output import CueTiming
from place_recognition.nodes.common import spin_in_background, stop_spinning
from place_recognition.runtime.cascade import Classification

READY = {'place_node': 'listening on', 'sift_node': 'answering SIFT requests'}


class GraphError(Exception):
    """The nodes could not be started or do not answer (one line)."""


def isolate_dds() -> None:
    """Keep DDS on this machine, on a random domain (unless the user chose one), before any rclpy context."""
    os.environ.setdefault('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
    os.environ.setdefault('ROS_DOMAIN_ID', str(random.SystemRandom().randint(1, 100)))


class NodeGraph:
    """`place_node` + `sift_node` in their own processes, in namespace `namespace`."""

    def __init__(self, model_dir: str | os.PathLike, namespace: str | None = None, startup_timeout: float = 60.0,
                 log_dir: str | os.PathLike | None = None):
        isolate_dds()
        self.namespace = namespace or f'/place_recognition_demo_{os.getpid()}'
        self.log_dir = Path(log_dir) if log_dir else None
        self._procs: dict[str, subprocess.Popen] = {}
        self._logs: dict[str, list[str]] = {}
        try:
            for name in ('sift_node', 'place_node'):
                self._start(name, model_dir)
            deadline = time.monotonic() + startup_timeout
            for name in self._procs:
                self._wait_ready(name, deadline)
        except BaseException:
            self.stop()
            raise

    def _start(self, name: str, model_dir) -> None:
        cmd = [sys.executable, '-m', f'place_recognition.nodes.{name}', '--ros-args', '-p', f'model:={model_dir}',
               '-r', f'__ns:={self.namespace}']
        env = dict(os.environ, PYTHONUNBUFFERED='1', RCUTILS_LOGGING_BUFFERED_STREAM='0')
        proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, env=env)
        lines: list[str] = []
        threading.Thread(target=lambda: [lines.append(line.rstrip('\n')) for line in proc.stdout], daemon=True).start()
        self._procs[name], self._logs[name] = proc, lines

    def _wait_ready(self, name: str, deadline: float) -> None:
        proc, lines = self._procs[name], self._logs[name]
        while time.monotonic() < deadline:
            if any(READY[name] in line for line in lines):
                return
            if proc.poll() is not None:
                time.sleep(0.2)
                last = next((line for line in reversed(lines) if line.strip()), f'exit code {proc.returncode}')
                raise GraphError(f'{name} did not start: {last}')
            time.sleep(0.05)
        raise GraphError(f'{name} did not start within the timeout')

    def log(self, name: str) -> str:
        return '\n'.join(self._logs.get(name, []))

    def stop(self) -> dict[str, int | None]:
        """SIGINT to both (as Ctrl-C in `ros2 run`), then wait; the exit codes; logs saved to `log_dir`."""
        for proc in self._procs.values():
            if proc.poll() is None:
                proc.send_signal(signal.SIGINT)
        codes = {}
        for name, proc in self._procs.items():
            try:
                codes[name] = proc.wait(15)
            except subprocess.TimeoutExpired:
                proc.kill()
                codes[name] = proc.wait()
            if self.log_dir is not None:
                self.log_dir.mkdir(parents=True, exist_ok=True)
                (self.log_dir / f'{name}.log').write_text(self.log(name) + '\n')
        return codes

    def classifier(self, timeout: float = 10.0, fps: float = 5.0) -> 'NodeClassifier':
        return NodeClassifier(self.namespace, timeout, fps)


class NodeClassifier:
    """Publish a frame to the place node and return its decision (a callable for `demo.run_demo`)."""

    def __init__(self, namespace: str, timeout: float = 10.0, fps: float = 5.0):
        import rclpy
        import rclpy.executors
        from rclpy.node import Node
        from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
        from sensor_msgs.msg import Image
        from std_msgs.msg import String

        from place_recognition.wire.decisions import PlaceSet

        self._Image, self.timeout = Image, timeout
        self.fps = float(fps)                                  # frames are stamped 1 / fps seconds apart
        self._own_context = not rclpy.ok()
        if self._own_context:
            rclpy.init(args=['place_recognition_demo'])
        self.node = Node(f'demo_client_{os.getpid()}')
        self._cond = threading.Condition()
        self._decisions: dict[int, object] = {}
        self.places: PlaceSet | None = None
        reliable = QoSProfile(depth=50, reliability=ReliabilityPolicy.RELIABLE)
        latched = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE,
                             durability=DurabilityPolicy.TRANSIENT_LOCAL)
        self.node.create_subscription(String, f'{namespace}/place_node/decision', self._on_decision, reliable)
        self.node.create_subscription(String, f'{namespace}/place_node/places', self._on_places, latched)
        self._pub = self.node.create_publisher(Image, f'{namespace}/image', reliable)
        self._executor = rclpy.executors.SingleThreadedExecutor()
        self._executor.add_node(self.node)
        self._spinner = spin_in_background(self._executor)
        deadline = time.monotonic() + 20
        while time.monotonic() < deadline and (self._pub.get_subscription_count() == 0 or self.places is None):
            time.sleep(0.05)
        if self._pub.get_subscription_count() == 0 or self.places is None:
            self.close()
            raise GraphError(f'the place node in {namespace} does not answer')
        # DDS discovery between the two nodes can take seconds; frames sent before it ends would be decided
        # on CRFH alone, so wait (as `replay` does) until the latched ~/places says the SIFT node is reached.
        deadline = time.monotonic() + 30
        while time.monotonic() < deadline and self.places.sift_connected is False:
            time.sleep(0.05)
        if self.places.sift_connected is False:
            self.close()
            raise GraphError(f'the place node in {namespace} does not reach the SIFT node')
        time.sleep(0.3)
        self._count = 0

    def _on_places(self, msg) -> None:
        from place_recognition.wire.decisions import MessageError, PlaceSet
        try:
            self.places = PlaceSet.from_msg(msg)
        except MessageError:
            pass

    def _on_decision(self, msg) -> None:
        from place_recognition.wire.decisions import MessageError, PlaceDecision
        try:
            doc = PlaceDecision.from_msg(msg)
        except MessageError:
            return
        with self._cond:
            self._decisions[doc.stamp.nanoseconds] = doc
            self._cond.notify_all()

    def __call__(self, image: np.ndarray) -> Classification:
        self._count += 1
        key = round(self._count * 1e9 / self.fps)              # stamp: frame k at k / fps seconds
        h, w = image.shape[:2]
        msg = self._Image(height=h, width=w, encoding='bgr8', is_bigendian=0, step=w * 3,
                          data=np.ascontiguousarray(image).tobytes())
        msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(key, 1_000_000_000)
        msg.header.frame_id = 'camera'
        self._pub.publish(msg)
        with self._cond:
            self._cond.wait_for(lambda: key in self._decisions, timeout=self.timeout)
            doc = self._decisions.pop(key, None)
        if doc is None:
            return Classification('unknown', float('-inf'), False, [], [], flags=['demo: no decision in time'],
                                  unknown=True)
        return to_classification(doc)

    def close(self) -> None:
        import rclpy
        stop_spinning(self._executor, self._spinner)
        self.node.destroy_node()
        if self._own_context:
            rclpy.try_shutdown()


def to_classification(doc) -> Classification:
    """A `wire.decisions.PlaceDecision` back as the core's `Classification` (what the demo summary reads)."""
    timing = {c: CueTiming(float(t.get('extract', 0.0)), float(t.get('classify', 0.0)))
              for c, t in (doc.timing_ms or {}).items()}
    tau = doc.tau if doc.tau is not None else (-float('inf') if doc.confident else float('inf'))
    confidence = doc.confidence if doc.confidence is not None else float('inf')
    out = Classification(doc.label, confidence, doc.confident, list(doc.ranking), list(doc.cues), timing,
                         list(doc.flags), doc.method, tau, uninformative=doc.uninformative, unknown=doc.unknown,
                         novelty=doc.novelty, reliable=doc.reliable, notes=list(doc.notes))
    out.filtered = doc.filtered
    return out
