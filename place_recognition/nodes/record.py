"""`place-recognition record TOPIC... --out BAG`: record live topics into a rosbag2 bag without the `ros2` CLI.

An rclpy subscriber takes every message of the topics serialized (byte for byte as published, as
`ros2 bag record` stores them) and writes it with the pure-Python `rosbags` writer, in the format
`export-bag` writes (rosbag2 version 8, sqlite3 or mcap, uncompressed), stamped with its receive
time on the node's clock. Each topic's type comes from its publishers (waited for); its QoS follows
theirs (reliable when they all are, transient local when they all are, so a latched label topic
delivers its last label). Recording stops after `duration` seconds, `frames` image messages, Ctrl-C
(SIGINT) or SIGTERM; in every case the bag is closed, so it is valid and holds what was received.
It never replaces an existing path.
"""
from __future__ import annotations

import importlib
import math
import os
import queue
import shutil
import threading
import time
from contextlib import suppress
from dataclasses import dataclass, field

from place_recognition.data.bags import BAG_VERSION, IMAGE_TYPES, STRING_TYPE, typestore
from place_recognition.nodes.common import spin_in_background, stop_spinning

STORAGES = ('sqlite3', 'mcap')
DOCUMENTED_TYPES = (*IMAGE_TYPES, STRING_TYPE)     # what the data sets read; any Jazzy message type is recorded


class RecordError(Exception):
    """The recording cannot start (output exists, no publisher, unknown type): one line for the CLI."""


@dataclass
class Recorded:
    """What `record` wrote."""

    out: str
    types: dict[str, str]                           # topic -> message type
    counts: dict[str, int] = field(default_factory=dict)   # topic -> messages written
    frames: int = 0                                 # messages on image topics
    seconds: float = 0.0                            # from the first subscription to the stop
    stopped_by: str = ''                            # what ended it: a limit, Ctrl-C, a shutdown signal


def check_request(topics: list[str], out: str, storage: str, duration: float | None, frames: int | None) -> None:
    """Refuse a request before any ROS work: no topic, a repeated topic, an existing output, bad limits."""
    if not topics:
        raise RecordError('give at least one topic to record')
    if len(set(topics)) != len(topics):
        raise RecordError(f'a topic is given twice: {" ".join(topics)}')
    if not out:
        raise RecordError('--out needs a path, got an empty one')
    if os.path.lexists(out):
        raise RecordError(f'{out} exists; remove it or choose another path')
    if storage not in STORAGES:
        raise RecordError(f'{out}: unknown bag storage {storage!r}; use sqlite3 or mcap')
    if duration is not None and not (duration > 0 and math.isfinite(duration)):
        raise RecordError(f'--duration must be a number of seconds > 0, got {duration:g}')
    if frames is not None and frames < 1:
        raise RecordError(f'--frames must be >= 1, got {frames}')


def message_class(msgtype: str):
    """The rclpy class of 'pkg/msg/Name', or None when it is not installed."""
    parts = msgtype.split('/')
    if len(parts) != 3:
        return None
    try:
        return getattr(importlib.import_module(f'{parts[0]}.{parts[1]}'), parts[2], None)
    except ImportError:
        return None


def record(topics: list[str], out: str, *, storage: str = 'sqlite3', duration: float | None = None,
           frames: int | None = None, wait: float = 15.0, on_start=None,
           stop: threading.Event | None = None) -> Recorded:
    """Record `topics` into a new bag at `out` until a limit, Ctrl-C, SIGTERM or `stop` is set.

    `on_start(types)` (optional) is called with {topic: type} once every subscription is made.
    """
    out = os.fspath(out)
    check_request(topics, out, storage, duration, frames)
    import rclpy
    import rclpy.executors
    from rclpy.exceptions import InvalidTopicNameException, NameValidationException
    from rclpy.node import Node
    from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

    store = typestore()
    own_context = not rclpy.ok()
    if own_context:
        rclpy.init(args=['record'])
    node = Node(f'place_recognition_record_{os.getpid()}')
    executor = rclpy.executors.SingleThreadedExecutor()
    executor.add_node(node)
    spinner = spin_in_background(executor)
    sink = None                         # set once the bag is open: from then on it is closed or removed
    recording = False
    try:
        try:
            names = [node.resolve_topic_name(t) for t in topics]
        except (InvalidTopicNameException, NameValidationException) as e:
            lines = [line.strip() for line in str(e).splitlines() if line.strip()]
            raise RecordError(' '.join(lines[:2])) from None
        if len(set(names)) != len(names):
            raise RecordError(f'two topics name the same one: {" ".join(topics)} are {" ".join(names)}')

        publishers: dict[str, list] = {}
        deadline = time.monotonic() + wait
        while True:
            publishers = {n: node.get_publishers_info_by_topic(n) for n in names}
            missing = [n for n in names if not publishers[n]]
            if not missing or time.monotonic() >= deadline:
                break
            if not node.context.ok():           # Ctrl-C / SIGTERM while waiting (rclpy's handler shut it down)
                raise KeyboardInterrupt
            time.sleep(0.05)
        if missing:
            raise RecordError(f'no publisher on {", ".join(missing)} within {wait:g} s (is the camera running, in '
                              f'this ROS_DOMAIN_ID?)')
        types: dict[str, str] = {}
        for n in names:
            found = sorted({info.topic_type for info in publishers[n]})
            if len(found) > 1:
                raise RecordError(f'{n}: publishers of several types ({", ".join(found)}); record one of them')
            types[n] = found[0]
            if types[n] not in store.types or message_class(types[n]) is None:
                raise RecordError(f'{n}: type {types[n]} cannot be recorded here (not a ROS 2 Jazzy message type '
                                  'installed in this Python)')
        image_topics = {n for n in names if types[n] in IMAGE_TYPES}
        if frames is not None and not image_topics:
            raise RecordError(f'--frames counts image messages, and none of {", ".join(names)} is an image topic '
                              f'({" or ".join(IMAGE_TYPES)}); use --duration')

        sink = BagSink(out, storage, types).start_writing()
        result = Recorded(out, types, {n: 0 for n in names})
        lock = threading.Lock()
        done = threading.Event()
        closed = False
        clock = node.get_clock()

        def on_message(topic: str):
            image = topic in image_topics

            def callback(data: bytes) -> None:
                with lock:
                    if closed or done.is_set():
                        return
                    sink.put(topic, clock.now().nanoseconds, bytes(data))
                    result.counts[topic] += 1
                    if image:
                        result.frames += 1
                        if frames is not None and result.frames >= frames:
                            result.stopped_by = 'the --frames limit'
                            done.set()
            return callback

        for n in names:
            infos = publishers[n]
            reliable = all(i.qos_profile.reliability == ReliabilityPolicy.RELIABLE for i in infos)
            latched = all(i.qos_profile.durability == DurabilityPolicy.TRANSIENT_LOCAL for i in infos)
            qos = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=100,
                             reliability=ReliabilityPolicy.RELIABLE if reliable else ReliabilityPolicy.BEST_EFFORT,
                             durability=DurabilityPolicy.TRANSIENT_LOCAL if latched else DurabilityPolicy.VOLATILE)
            node.create_subscription(message_class(types[n]), n, on_message(n), qos, raw=True)
        started, recording = time.monotonic(), True
        if on_start is not None:
            on_start(dict(types))
        try:
            while not done.is_set():
                if duration is not None and time.monotonic() - started >= duration:
                    result.stopped_by = 'the --duration limit'
                    break
                if not node.context.ok():       # SIGTERM / SIGINT: rclpy's handler shuts the context down
                    result.stopped_by = 'a shutdown signal'
                    break
                if stop is not None and stop.is_set():
                    result.stopped_by = 'a stop request'
                    break
                if sink.error is not None:
                    break
                done.wait(0.05)
        except KeyboardInterrupt:
            result.stopped_by = 'Ctrl-C'
        with lock:
            closed = True                   # no callback writes after this
        result.seconds = time.monotonic() - started
        return result
    finally:
        stop_spinning(executor, spinner)
        with suppress(Exception):
            node.destroy_node()
        if own_context:
            rclpy.try_shutdown()
        if sink is not None:
            sink.finish(keep=recording)   # failed before recording anything: nothing is left behind


class BagSink:
    """The rosbags writer on a thread of its own (an sqlite3 bag must be written from the thread that opened
    it): messages are queued by the subscription callbacks and written in arrival order; `finish` closes the
    bag there, so a Ctrl-C in the main thread cannot interrupt the close."""

    def __init__(self, out: str, storage: str, types: dict[str, str]):
        self.out, self.storage, self.types = out, storage, types
        self.queue: queue.SimpleQueue = queue.SimpleQueue()
        self.opened = threading.Event()
        self.error: BaseException | None = None       # an open or write failure
        self.close_error: BaseException | None = None
        self.thread = threading.Thread(target=self._run, name='place_recognition.record.writer', daemon=True)

    def start_writing(self) -> BagSink:
        """Open the bag (RecordError if that fails) and start writing what is put."""
        self.thread.start()
        self._wait(self.opened.wait)
        if self.error is not None:
            self._wait(self.thread.join)
            from rosbags.rosbag2 import WriterError
            if isinstance(self.error, WriterError) and os.path.lexists(self.out):
                raise RecordError(f'{self.out} exists; remove it or choose another path')
            raise RecordError(f'{self.out}: cannot write a bag there ({type(self.error).__name__}: {self.error})')
        return self

    def put(self, topic: str, time_ns: int, data: bytes) -> None:
        self.queue.put((topic, time_ns, data))

    def finish(self, keep: bool = True) -> None:
        """Write what is queued, close the bag (removed if `keep` is false or closing fails)."""
        self.queue.put(None)
        self._wait(self.thread.join)
        if not keep or self.close_error is not None:
            shutil.rmtree(self.out, ignore_errors=True)
        if self.close_error is not None:
            raise RecordError(f'{self.out}: could not close the bag ({type(self.close_error).__name__}: '
                              f'{self.close_error}); removed it')
        if self.error is not None and keep:
            raise RecordError(f'{self.out}: writing stopped ({type(self.error).__name__}: {self.error}); the bag '
                              'holds what was written before')

    @staticmethod
    def _wait(wait) -> None:
        while True:
            try:
                wait()
                return
            except KeyboardInterrupt:        # a second Ctrl-C: the bag is still being closed
                continue

    def _run(self) -> None:
        from rosbags.rosbag2 import StoragePlugin, Writer
        plugins = {'sqlite3': StoragePlugin.SQLITE3, 'mcap': StoragePlugin.MCAP}
        store = typestore()
        try:
            writer = Writer(self.out, version=BAG_VERSION, storage_plugin=plugins[self.storage])
            writer.open()
        except BaseException as e:  # noqa: BLE001 - reported by start_writing
            self.error = e
            self.opened.set()
            return
        try:
            connections = {n: writer.add_connection(n, t, typestore=store) for n, t in self.types.items()}
        except BaseException as e:  # noqa: BLE001
            self.error = e
        self.opened.set()
        while True:
            item = self.queue.get()
            if item is None:
                break
            if self.error is None:
                try:
                    writer.write(connections[item[0]], item[1], item[2])
                except BaseException as e:  # noqa: BLE001 - e.g. a full disk: stop writing, keep the bag valid
                    self.error = e
        try:
            writer.close()
        except BaseException as e:  # noqa: BLE001
            self.close_error = e
