"""`place-recognition replay BAG`: play a bag's camera frames into the running nodes and rate what they decide.

The frames are published byte for byte as recorded (the serialized messages from the bag, as
`ros2 bag play` does) at the bag's own timing times `rate` (`rate=0`: the next frame as soon as the
previous one is decided). The place node's decisions (and hypotheses) are recorded and matched to
the frames by header stamp; `evaluation.live_rating` then rates them, checks every live decision against
the offline cascade on the same frame (same model, method and tau), and reports latency and drops.
"""
from __future__ import annotations

import math
import os
import threading
import time
from dataclasses import dataclass, field

import numpy as np

from place_recognition.data.bags import (
    COMPRESSED_TYPE,
    NO_LABEL_TOPIC_HINT,
    assign_labels,
    csv_labels,
    header_ns,
    open_bag_request,
    stamp_ns,
    typestore,
    walk_bag,
)
from place_recognition.data.dataset import DatasetError
from place_recognition.data.images import FrameError, UnsupportedEncoding, decode_compressed, decode_image
from place_recognition.nodes.common import spin_in_background, stop_spinning
from place_recognition.util.progress import progress as show_progress


class ReplayError(Exception):
    """The replay cannot run (no bag, no node listening, another model): one line for the CLI."""


@dataclass
class BagFrames:
    """The image messages of one topic of a bag, in bag order, with labels where the bag has them."""

    topic: str
    msgtype: str
    raw: list[bytes]                  # serialized messages exactly as recorded
    receive_ns: list[int]
    stamps_ns: list[int]              # header stamps (the receive time when a stamp is 0)
    frame_ids: list[str]
    labels: list[str | None]
    notes: list[str] = field(default_factory=list)   # what the user should know before the replay (warnings)

    def __len__(self) -> int:
        return len(self.raw)

    def bad_for_the_node(self) -> dict[str, int]:
        """How many frames the place node would count as bad, by kind (e.g. '16-bit image', 'unsupported
        encoding: yuv422'): what the replay should say before it plays them."""
        counts: dict[str, int] = {}
        for i in range(len(self)):
            try:
                self.decode(i)
            except FrameError as e:
                kind = str(e) if isinstance(e, UnsupportedEncoding) else e.kind
                counts[kind] = counts.get(kind, 0) + 1
            except Exception:  # noqa: BLE001 - a message that does not even deserialize: bad for the node too
                counts['undecodable'] = counts.get('undecodable', 0) + 1
        return counts

    def decode(self, i: int) -> np.ndarray:
        """Frame i decoded exactly as the place node decodes it (FrameError for a bad frame)."""
        store = typestore()
        msg = store.deserialize_cdr(self.raw[i], self.msgtype)
        return (decode_compressed(msg, strict=True) if self.msgtype == COMPRESSED_TYPE
                else decode_image(msg, strict=True))


def read_bag_frames(path: str, image_topic: str | None = None, label_topic: str | None = None,
                    labels_csv: str | None = None, labels_relative: bool = False) -> BagFrames:
    """One pass over a bag: raw image messages, their stamps and labels (a String topic or a CSV).

    A CSV whose intervals hold no frame stamp is a DatasetError naming both ranges (before anything is
    played); a bag without labels is played unrated, with a note saying so.
    """
    path, intervals = open_bag_request(path, label_topic, labels_csv, labels_relative)
    store = typestore()
    raw, receive, stamps, frame_ids, headers = [], [], [], [], []

    def on_image(connection, receive_ns: int, data) -> None:
        data = bytes(data)
        try:
            msg = store.deserialize_cdr(data, connection.msgtype)
            stamp, frame_id = stamp_ns(msg, receive_ns), str(msg.header.frame_id)
            headers.append(header_ns(msg))
        except Exception:  # noqa: BLE001 - a frame the node will count as bad; replay it anyway
            stamp, frame_id = receive_ns, ''
        raw.append(data)
        receive.append(receive_ns)
        stamps.append(stamp)
        frame_ids.append(frame_id)

    walk = walk_bag(path, image_topic, label_topic, csv_labelled=intervals is not None, labels_optional=True,
                    on_image=on_image)
    image_topic, label_topic = walk.image_topic, walk.label_topic
    label_times, label_texts = walk.label_times, walk.label_texts
    msgtype = walk.image_type
    if not raw:
        raise DatasetError(f'{path}: no messages on {image_topic}')
    unstamped, shared = headers.count(0), len(headers) - len(set(headers))
    if unstamped or shared:
        what = (f'{unstamped} of its {len(raw)} frames on {image_topic} carry header stamp 0 (not stamped)' if unstamped
                else f'{shared} of its {len(raw)} frames on {image_topic} share a header stamp with another')
        raise ReplayError(f'{path}: {what}, and the replay matches the node\'s decisions to the frames by their '
                          f'stamps; `place-recognition export-bag {path} NEW_BAG` writes a copy stamped from 1 s '
                          '(evaluate reads this bag as it is)')
    notes = []
    if intervals is None and label_topic is None:
        labels: list[str | None] = [None] * len(raw)
        notes.append(f'{path}: no label topic (std_msgs/msg/String), so the decisions are not rated'
                     + NO_LABEL_TOPIC_HINT)
    else:
        if intervals is not None:
            intervals = csv_labels(path, labels_csv, intervals, stamps, image_topic, labels_relative)
        labels = assign_labels(intervals, stamps, receive, label_times, label_texts)
        if not any(label is not None for label in labels):
            why = (f'every frame comes before the first message on {label_topic}' if label_times
                   else f'no messages on {label_topic}')
            notes.append(f'{path}: no frame on {image_topic} has a label ({why}), so the decisions are not rated')
    return BagFrames(image_topic, msgtype, raw, receive, stamps, frame_ids, labels, notes)


@dataclass
class Received:
    """A place node message as the replay received it."""

    doc: object                       # messages.PlaceDecision
    at: float                         # time.monotonic() of arrival


@dataclass
class Recording:
    published_at: dict = field(default_factory=dict)     # stamp_ns -> time.monotonic() of publication
    decisions: dict = field(default_factory=dict)        # stamp_ns -> Received (the first one)
    hypotheses: dict = field(default_factory=dict)
    duplicates: int = 0
    foreign: int = 0                                      # decisions for stamps the replay did not send
    places: object = None                                 # messages.PlaceSet
    diagnostics: dict = field(default_factory=dict)       # status name -> {key: value}


def replay(frames: BagFrames, *, rate: float = 1.0, image_topic: str = 'image',
           decision_topic: str = 'place_node/decision', hypothesis_topic: str | None = None,
           places_topic: str | None = None, wait_for_nodes: float = 15.0, settle: float = 3.0,
           frame_timeout: float = 5.0, progress: bool = False, on_decision=None) -> Recording:
    """Publish `frames` to `image_topic` and record the place node's answers (rclpy must be importable).

    `on_decision(frame_index, decision)` (optional) is called for each decision as it arrives.
    """
    import rclpy
    import rclpy.executors
    from diagnostic_msgs.msg import DiagnosticArray
    from rclpy.exceptions import NameValidationException
    from rclpy.node import Node
    from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
    from sensor_msgs.msg import CompressedImage, Image
    from std_msgs.msg import String

    from place_recognition.wire.decisions import MessageError, PlaceDecision, PlaceSet

    if not (rate >= 0 and math.isfinite(rate)):
        raise ReplayError(f'--rate must be a finite number >= 0, got {rate}')
    base = decision_topic.rsplit('/', 1)[0] if '/' in decision_topic else ''
    hypothesis_topic = hypothesis_topic or (f'{base}/hypothesis' if base else 'hypothesis')
    places_topic = places_topic or (f'{base}/places' if base else 'places')
    sent_stamps = set(frames.stamps_ns)
    frame_index = {k: i for i, k in enumerate(frames.stamps_ns)}
    if len(sent_stamps) != len(frames):
        raise ReplayError(f'{frames.topic}: {len(frames) - len(sent_stamps)} frames share a header stamp with '
                          'another frame; decisions could not be matched to frames')
    rec = Recording()
    lock = threading.Lock()
    decided = threading.Condition(lock)

    own_context = not rclpy.ok()
    if own_context:
        rclpy.init(args=['replay'])
    node = Node(f'place_recognition_replay_{os.getpid()}')
    executor = rclpy.executors.SingleThreadedExecutor()
    spinner = None
    try:
        reliable = QoSProfile(depth=100, reliability=ReliabilityPolicy.RELIABLE)
        latched = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE,
                             durability=DurabilityPolicy.TRANSIENT_LOCAL)

        def on_result(target: dict):
            def callback(msg):
                now = time.monotonic()
                try:
                    doc = PlaceDecision.from_msg(msg)
                except MessageError:
                    return
                key = doc.stamp.nanoseconds
                with decided:
                    if key not in sent_stamps:
                        rec.foreign += 1
                    elif key in target:
                        rec.duplicates += 1
                    else:
                        target[key] = Received(doc, now)
                        if on_decision is not None and target is rec.decisions:
                            on_decision(frame_index[key], doc)
                    decided.notify_all()
            return callback

        def on_places(msg):
            try:
                rec.places = PlaceSet.from_msg(msg)
            except MessageError:
                pass

        def on_diagnostics(msg):
            for status in msg.status:
                rec.diagnostics[status.name] = {kv.key: kv.value for kv in status.values}

        msg_class = CompressedImage if frames.msgtype == COMPRESSED_TYPE else Image
        try:
            node.create_subscription(String, decision_topic, on_result(rec.decisions), reliable)
            node.create_subscription(String, hypothesis_topic, on_result(rec.hypotheses), reliable)
            node.create_subscription(String, places_topic, on_places, latched)
            node.create_subscription(DiagnosticArray, '/diagnostics', on_diagnostics, 10)
            publisher = node.create_publisher(msg_class, image_topic,
                                              QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE))
        except NameValidationException as e:
            lines = [line.strip() for line in str(e).splitlines() if line.strip()]
            raise ReplayError(' '.join(lines[:2])) from None
        executor.add_node(node)
        spinner = spin_in_background(executor)

        deadline = time.monotonic() + wait_for_nodes
        while time.monotonic() < deadline and (publisher.get_subscription_count() == 0 or rec.places is None):
            time.sleep(0.05)
        if publisher.get_subscription_count() == 0:
            kind = 'CompressedImage' if frames.msgtype == COMPRESSED_TYPE else 'Image'
            started = 'compressed:=true' if kind == 'CompressedImage' else 'compressed:=false (the default)'
            raise ReplayError(f'no node subscribes to {publisher.topic_name} with sensor_msgs/{kind} (is place_node '
                              f'running, in this ROS_DOMAIN_ID, with {started}?)')
        if rec.places is None:
            raise ReplayError(f'nothing on {node.resolve_topic_name(places_topic)} within {wait_for_nodes:g} s '
                              '(is place_node running?)')
        # Frames sent before the place node reaches its SIFT node (DDS discovery can take seconds) would be
        # decided on CRFH alone: wait, within wait_for_nodes, until its latched ~/places says it does (a
        # model without SIFT, or an older node that does not say, gives None: go on).
        while time.monotonic() < deadline and rec.places.sift_connected is False:
            time.sleep(0.05)
        time.sleep(0.3)              # let the reliable reader of the node match our writer
        t_start = time.monotonic()
        t0_bag = frames.receive_ns[0]
        for i, data in enumerate(show_progress(frames.raw, desc='replaying', unit='frame', enabled=progress)):
            if rate > 0:
                due = t_start + (frames.receive_ns[i] - t0_bag) / 1e9 / rate
                pause = due - time.monotonic()
                if pause > 0:
                    time.sleep(pause)
            key = frames.stamps_ns[i]
            with decided:
                rec.published_at[key] = time.monotonic()
            publisher.publish(data)
            if rate == 0:
                with decided:
                    decided.wait_for(lambda key=key: key in rec.decisions, timeout=frame_timeout)
        with decided:
            decided.wait_for(lambda: len(rec.decisions) >= len(frames), timeout=settle + frame_timeout)
        time.sleep(min(settle, 1.2))     # one more diagnostics period with the final counters
    finally:
        stop_spinning(executor, spinner)  # on errors too: a spinning executor left behind busy-waits for ever
        node.destroy_node()
        if own_context:
            rclpy.try_shutdown()
    return rec


def offline_decisions(model, frames: BagFrames, method: str, taus: dict[int, float],
                      temporal_gate: float | None = None) -> dict:
    """stamp_ns -> the in-process cascade's Classification at the tau the live node used (or FrameError text).

    With `temporal_gate` (the node's, from `~/places`) the frames decided live go through the model's
    temporal filter in stamp order, gated as the node gates them. One BLAS thread, as in the nodes:
    SIFT's float32 products round differently with another thread count (`util/blas.py`).
    """
    from place_recognition.runtime.streaming import StreamingCascade, StreamOptions
    from place_recognition.util.blas import one_blas_thread
    sequence = StreamingCascade.from_model(model, StreamOptions(method, gate=temporal_gate,
                                                                temporal=None if temporal_gate is not None else False))
    out = {}
    with one_blas_thread():
        for i, key in enumerate(frames.stamps_ns):
            if key not in taus:
                continue
            try:
                image = frames.decode(i)
            except FrameError as e:
                out[key] = str(e)
                continue
            out[key] = sequence.run(image, key * 1e-9, tau=taus[key])
    return out
