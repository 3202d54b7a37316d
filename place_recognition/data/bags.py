"""rosbag2 bags as labelled image sets, read and written with the pure-Python `rosbags` library.

A bag holds an image topic (`sensor_msgs/msg/Image` or `CompressedImage`) and place labels,
either as a `std_msgs/msg/String` topic (a label holds from its message until the next one)
or in a CSV file of `start_sec,end_sec,label` intervals. Frames are decoded in one pass
over the bag and kept in memory as BGR uint8 arrays (the bags used here are small).
"""
from __future__ import annotations

import csv
import math
import os
import shutil
from collections.abc import Callable
from contextlib import suppress
from dataclasses import dataclass
from functools import lru_cache
from typing import Any

import cv2
import numpy as np
from rosbags.rosbag2 import Reader, StoragePlugin, Writer, WriterError
from rosbags.typesys import Stores, get_typestore
from rosbags.typesys.store import Typestore

from place_recognition.data.dataset import Dataset, DatasetError
from place_recognition.data.folders import storage_files
from place_recognition.data.images import ENCODINGS, UnsupportedEncoding, decode_compressed, decode_image  # noqa: F401
from place_recognition.util.checks import check_fps
from place_recognition.util.errors import one_line
from place_recognition.util.progress import progress as show_progress

IMAGE_TYPE = 'sensor_msgs/msg/Image'
COMPRESSED_TYPE = 'sensor_msgs/msg/CompressedImage'
STRING_TYPE = 'std_msgs/msg/String'
IMAGE_TYPES = (IMAGE_TYPE, COMPRESSED_TYPE)
NO_LABEL = 'no label'
UNDECODABLE = 'undecodable frame'
BAG_VERSION = 8  # rosbag2 format of ROS 2 Jazzy, so `ros2 bag` there can read what we write


@lru_cache(maxsize=1)
def typestore() -> Typestore:
    """The ROS 2 Jazzy message types (built once; building takes a noticeable moment)."""
    return get_typestore(Stores.ROS2_JAZZY)


def stamp_ns(msg: Any, receive_ns: int) -> int:
    """The message's header stamp in nanoseconds, or the bag receive time when the stamp is zero."""
    stamp = header_ns(msg)
    return stamp if stamp != 0 else int(receive_ns)


def header_ns(msg: Any) -> int:
    """The message's header stamp in nanoseconds (0: not stamped)."""
    return int(msg.header.stamp.sec) * 1_000_000_000 + int(msg.header.stamp.nanosec)


@dataclass
class Interval:
    """One row of a labels CSV: `label` holds for stamps in [start_ns, end_ns); `line` is its line in the file."""

    start_ns: int
    end_ns: int
    label: str
    line: int = 0


def read_labels_csv(path: str) -> list[Interval]:
    """Rows `start_sec,end_sec,label` (an optional header line, blank lines and # comments allowed).

    Intervals may touch or overlap when they give the same label; overlapping intervals with different
    labels are contradictory: a DatasetError naming both lines.
    """
    if not os.path.isfile(path):
        raise DatasetError(f'{path}: labels CSV not found')
    intervals: list[Interval] = []
    try:
        with open(path, newline='', encoding='utf-8') as stream:
            rows = list(csv.reader(stream))
    except (UnicodeDecodeError, csv.Error) as err:
        raise DatasetError(f'{path}: not a readable CSV file ({err})') from None
    first_row = True
    for number, row in enumerate(rows, start=1):
        cells = [cell.strip() for cell in row]
        if not any(cells) or cells[0].startswith('#'):
            continue
        is_first, first_row = first_row, False
        if len(cells) != 3 or not cells[2]:
            raise DatasetError(f'{path}:{number}: expected start_sec,end_sec,label, got {",".join(row)!r}')
        try:
            start, end = float(cells[0]), float(cells[1])
        except ValueError:
            if is_first:  # a header line
                continue
            raise DatasetError(f'{path}:{number}: start and end must be numbers (seconds), '
                               f'got {cells[0]!r}, {cells[1]!r}') from None
        if not np.isfinite([start, end]).all() or end <= start:
            raise DatasetError(f'{path}:{number}: need start < end, got {cells[0]}, {cells[1]}')
        intervals.append(Interval(round(start * 1e9), round(end * 1e9), cells[2], number))
    if not intervals:
        raise DatasetError(f'{path}: no label intervals (expected start_sec,end_sec,label rows)')
    check_contradictions(path, intervals)
    return intervals


def check_contradictions(path: str, intervals: list[Interval]) -> None:
    """DatasetError naming the first two overlapping intervals (in file order) whose labels differ."""
    def text(iv: Interval) -> str:
        return f'{path}:{iv.line} [{iv.start_ns / 1e9:g}, {iv.end_ns / 1e9:g}) {iv.label}'
    clashes = []
    active: list[Interval] = []          # intervals that began earlier and have not ended yet
    for iv in sorted(intervals, key=lambda iv: (iv.start_ns, iv.line)):
        active = [a for a in active if a.end_ns > iv.start_ns]
        clashes += [tuple(sorted((a, iv), key=lambda x: x.line)) for a in active if a.label != iv.label]
        active.append(iv)
    if clashes:
        first, second = min(clashes, key=lambda pair: (pair[1].line, pair[0].line))
        raise DatasetError(f'{text(second)} overlaps {text(first)} with another label: contradictory labels')


def span_text(start_ns: int, end_ns: int) -> str:
    return f'{start_ns / 1e9:.3f}..{end_ns / 1e9:.3f} s'


def relative_to(intervals: list[Interval], origin_ns: int) -> list[Interval]:
    """The intervals of a CSV whose times count from `origin_ns` (the bag's first frame stamp), on the bag's clock."""
    return [Interval(iv.start_ns + origin_ns, iv.end_ns + origin_ns, iv.label, iv.line) for iv in intervals]


def csv_mismatch(labels_csv: str, intervals: list[Interval], stamps: list[int], topic: str,
                 origin_ns: int | None) -> str:
    """Why the CSV's intervals label no frame: both ranges, and the option to try (`origin_ns`: with
    --labels-relative)."""
    lo, hi = min(iv.start_ns for iv in intervals), max(iv.end_ns for iv in intervals)
    first, last = min(stamps), max(stamps)
    if origin_ns is None:
        csv_range = f'the CSV spans {span_text(lo, hi)}'
    else:
        csv_range = (f'the CSV spans {span_text(lo - origin_ns, hi - origin_ns)} after the first frame '
                     f'({first / 1e9:.3f} s), i.e. {span_text(lo, hi)}')
    text = f'{labels_csv}: no frame on {topic} falls in a label interval: {csv_range}, the frames are stamped ' \
           f'{span_text(first, last)}'
    if hi <= first or lo > last:
        if origin_ns is None and lo < first:
            text += "; if the CSV counts from the bag's first frame, pass --labels-relative"
        elif origin_ns is not None and lo - origin_ns >= first:
            text += '; the CSV holds bag stamps? then leave out --labels-relative'
    return text


def topics_text(topics: dict[str, str]) -> str:
    """'a (type), b (type)' for error messages."""
    return ', '.join(f'{name} ({msgtype})' for name, msgtype in sorted(topics.items())) or 'none'


def pick_topic(bag: str, topics: dict[str, str], wanted: str | None, types: tuple[str, ...], what: str,
               flag: str, hint: str = '') -> str:
    """The topic to read: `wanted` (checked against the bag), else the only topic of `types` (`hint`: what to
    do when the bag has none)."""
    if wanted is not None:
        if wanted not in topics:
            raise DatasetError(f"{bag}: topic '{wanted}' is not in the bag; topics: {topics_text(topics)}")
        if topics[wanted] not in types:
            raise DatasetError(f"{bag}: topic '{wanted}' has type {topics[wanted]}, "
                               f"expected {' or '.join(types)}")
        return wanted
    candidates = sorted(name for name, msgtype in topics.items() if msgtype in types)
    if len(candidates) == 1:
        return candidates[0]
    if not candidates:
        raise DatasetError(f'{bag}: no {what} topic ({" or ".join(types)}); topics: {topics_text(topics)}{hint}')
    raise DatasetError(f'{bag}: several {what} topics ({", ".join(candidates)}); choose one with {flag}')


NO_LABEL_TOPIC_HINT = '; give the labels as a CSV of start_sec,end_sec,label rows with --labels'


def open_bag_request(path, label_topic: str | None, labels_csv: str | None,
                     labels_relative: bool = False) -> tuple[str, list | None]:
    """Check a bag request before reading: the bag exists, at most one label source; the CSV's intervals."""
    path = os.fspath(path)
    if not os.path.exists(path):
        raise DatasetError(f'{path}: no such bag')
    if os.path.isdir(path) and not os.path.isfile(os.path.join(path, 'metadata.yaml')):
        storage = storage_files(path)
        hint = f' (give the storage file itself, e.g. {os.path.join(path, storage[0])})' if storage else ''
        raise DatasetError(f'{path}: a folder without metadata.yaml is no rosbag2 bag{hint}')
    if labels_csv is not None and label_topic is not None:
        raise DatasetError(f'{path}: give either a label topic or a labels CSV, not both')
    if labels_relative and labels_csv is None:
        raise DatasetError(f'{path}: --labels-relative applies to a --labels CSV only')
    return path, (read_labels_csv(labels_csv) if labels_csv is not None else None)


def csv_labels(path: str, labels_csv: str, intervals: list[Interval], stamps: list[int], topic: str,
               labels_relative: bool) -> list[Interval]:
    """The CSV's intervals on the bag clock (shifted to the first frame stamp if `labels_relative`); a
    DatasetError naming both ranges when no frame stamp falls in any interval."""
    if not stamps:
        return intervals
    origin = min(stamps) if labels_relative else None
    placed = relative_to(intervals, origin) if labels_relative else intervals
    t = np.asarray(stamps, dtype=np.int64)[:, None]
    inside = (t >= np.asarray([iv.start_ns for iv in placed])[None, :]) & \
        (t < np.asarray([iv.end_ns for iv in placed])[None, :])
    if not inside.any():
        raise DatasetError(csv_mismatch(labels_csv, placed, stamps, topic, origin) + f' (bag {path})')
    return placed


@dataclass
class BagWalk:
    """What one pass over a bag found besides the image messages: the topics it read and the labels."""

    path: str
    image_topic: str
    image_type: str              # its message type (IMAGE_TYPE or COMPRESSED_TYPE)
    label_topic: str | None
    label_times: list[int]       # receive times of the label messages, ns
    label_texts: list[str]


def walk_bag(path: str, image_topic: str | None, label_topic: str | None, *, csv_labelled: bool,
             labels_optional: bool, on_image: Callable[[Any, int, bytes], None]) -> BagWalk:
    """One pass over a bag in receive order: `on_image(connection, receive_ns, raw)` for each message of
    the image topic, the label topic's Strings collected (none when `csv_labelled`). The image topic and
    the label topic are picked as `pick_topic` says; with `labels_optional` a bag without a String topic
    has no label topic instead of an error. A bag that cannot be read is a DatasetError naming it."""
    store = typestore()
    label_times: list[int] = []
    label_texts: list[str] = []
    try:
        with Reader(path) as reader:
            topics = {name: info.msgtype or '?' for name, info in reader.topics.items()}
            image_topic = pick_topic(path, topics, image_topic, IMAGE_TYPES, 'image', '--image-topic')
            if csv_labelled:
                label_topic = None
            elif label_topic or not labels_optional or any(t == STRING_TYPE for t in topics.values()):
                label_topic = pick_topic(path, topics, label_topic, (STRING_TYPE,), 'label (String)',
                                         '--label-topic or --labels', '' if labels_optional else NO_LABEL_TOPIC_HINT)
            wanted = [c for c in reader.connections if c.topic in (image_topic, label_topic)]
            for connection, receive_ns, raw in reader.messages(connections=wanted):
                if connection.topic == label_topic:
                    label_times.append(int(receive_ns))
                    label_texts.append(str(store.deserialize_cdr(raw, connection.msgtype).data))
                else:
                    on_image(connection, int(receive_ns), raw)
    except DatasetError:
        raise
    except Exception as err:  # noqa: BLE001 - rosbags/apsw/struct errors all mean "broken bag"
        raise DatasetError(f'{path}: not a readable rosbag2 bag ({one_line(err, with_type=True)})') from None
    return BagWalk(path, image_topic, topics[image_topic], label_topic, label_times, label_texts)


def load_bag(path: str, *, image_topic: str | None = None, label_topic: str | None = None,
             labels_csv: str | None = None, labels_relative: bool = False) -> Dataset:
    """A labelled image set from a rosbag2 bag (folder with metadata.yaml, or .mcap / .db3 file).

    Labels come from `labels_csv` (intervals on the image header stamps) or a String topic (each
    label holds from its receive time until the next one, compared with the frames' receive times,
    which share the bag clock). With `labels_relative` the CSV's times count from the first frame's stamp.
    Unlabelled, undecodable and unsupported frames are counted in `Dataset.skipped`; a bag that cannot be
    read raises DatasetError naming it, and so does a CSV whose intervals hold no frame stamp (naming both
    ranges).
    """
    path, intervals = open_bag_request(path, label_topic, labels_csv, labels_relative)

    skipped: dict[str, int] = {}
    frames: list[np.ndarray] = []
    frame_stamps: list[int] = []     # header stamp (or receive time), ns
    frame_receive: list[int] = []    # bag receive time, ns
    all_stamps: list[int] = []       # every image message's stamp (the receive time of one that does not parse)
    store = typestore()

    def on_image(connection, receive_ns: int, raw: bytes) -> None:
        all_stamps.append(receive_ns)
        try:
            msg = store.deserialize_cdr(raw, connection.msgtype)
            stamp = all_stamps[-1] = stamp_ns(msg, receive_ns)
            frame = decode_image(msg) if connection.msgtype == IMAGE_TYPE else decode_compressed(msg)
        except UnsupportedEncoding as err:
            reason = f'unsupported encoding {err.encoding}'
            skipped[reason] = skipped.get(reason, 0) + 1
            return
        except Exception:  # noqa: BLE001 - any broken frame is a counted skip, not a crash
            skipped[UNDECODABLE] = skipped.get(UNDECODABLE, 0) + 1
            return
        frames.append(frame)
        frame_stamps.append(stamp)
        frame_receive.append(receive_ns)

    walk = walk_bag(path, image_topic, label_topic, csv_labelled=intervals is not None, labels_optional=False,
                    on_image=on_image)
    image_topic, label_topic = walk.image_topic, walk.label_topic
    label_times, label_texts = walk.label_times, walk.label_texts

    if intervals is not None:
        intervals = csv_labels(path, labels_csv, intervals, all_stamps, image_topic, labels_relative)
    labels = assign_labels(intervals, frame_stamps, frame_receive, label_times, label_texts)
    keep = [i for i, label in enumerate(labels) if label is not None]
    if len(keep) < len(frames):
        skipped[NO_LABEL] = skipped.get(NO_LABEL, 0) + len(frames) - len(keep)
    if not keep:
        found = f'{len(frames)} decodable frames' if frames else 'no decodable frames'
        details = ', '.join(f'{reason}: {count}' for reason, count in sorted(skipped.items()))
        where = ''
        if intervals is None and label_times and frame_receive:
            where = (f'; the label messages on {label_topic} arrive {span_text(min(label_times), max(label_times))}, '
                     f'the frames {span_text(min(frame_receive), max(frame_receive))} (bag receive times)')
        raise DatasetError(f'{path}: empty data set: no labelled frames on {image_topic} '
                           f'({found}; skipped {details or "none"}){where}')
    return Dataset(names=[f'{image_topic}@{frame_stamps[i]}' for i in keep],
                   labels=[labels[i] for i in keep], root=path,
                   stamps=[frame_stamps[i] / 1e9 for i in keep], skipped=skipped,
                   _frames=[frames[i] for i in keep])


def assign_labels(intervals: list[Interval] | None, stamps: list[int], receive: list[int],
                  label_times: list[int], label_texts: list[str]) -> list[str | None]:
    """Per frame its label, or None: the first CSV interval holding its stamp, else the latest String label."""
    if intervals is not None:
        t = np.asarray(stamps, dtype=np.int64)[:, None]
        starts = np.asarray([iv.start_ns for iv in intervals], dtype=np.int64)[None, :]
        ends = np.asarray([iv.end_ns for iv in intervals], dtype=np.int64)[None, :]
        inside = (t >= starts) & (t < ends)
        first = inside.argmax(axis=1)
        return [intervals[j].label if inside[i, j] else None for i, j in enumerate(first)]
    order = np.argsort(np.asarray(label_times, dtype=np.int64), kind='stable')
    times = np.asarray(label_times, dtype=np.int64)[order]
    which = np.searchsorted(times, np.asarray(receive, dtype=np.int64), side='right') - 1
    return [label_texts[order[j]] if j >= 0 else None for j in which]


EXPORT_T0 = 1.0        # s: the first exported frame's stamp (a stamp of 0 means "not stamped" to ROS nodes)


def export_bag(dataset: Dataset, out_path: str, *, storage: str = 'sqlite3',
               image_topic: str = '/camera/image_raw', label_topic: str = '/place_label',
               compressed: bool = False, fps: float = 5.0, t0: float = EXPORT_T0, jitter: float = 0.0,
               progress: bool = False) -> int:
    """Write a labelled image set as a rosbag2 bag (so a ROS graph can replay it); returns frames written.

    Frame i becomes a bgr8 Image (or a jpeg quality-95 CompressedImage if `compressed`) stamped
    t0 + i/fps with frame_id 'camera' (t0 > 0, default 1 s: a node takes a zero stamp for a frame without
    one); a String label message is written at a frame's time whenever the label changes (and for the
    first frame). Never overwrites `out_path`.
    `jitter` (seconds, >= 0) adds a camera's jitter to every stamp (and bag time): normal with that
    standard deviation, clipped to 0.4 frame periods so the frames stay in order, from a fixed seed
    (the same bag every time); 0 gives the exact stamps.
    `progress` shows progress on stderr (`place_recognition.progress`).
    """
    out_path = os.fspath(out_path)
    if os.path.lexists(out_path):
        raise DatasetError(f'{out_path} exists; remove it or choose another path')
    plugins = {'sqlite3': StoragePlugin.SQLITE3, 'mcap': StoragePlugin.MCAP}
    if storage not in plugins:
        raise DatasetError(f'{out_path}: unknown bag storage {storage!r}; use sqlite3 or mcap')
    try:
        fps = check_fps(fps, 'fps')     # the stamps feed the temporal filter of a model trained on the bag
    except ValueError as e:
        raise DatasetError(f'{out_path}: {e}') from None
    if image_topic == label_topic:
        raise DatasetError(f'{out_path}: image and label topics must differ, both are {image_topic}')
    if not (math.isfinite(t0) and t0 > 0):
        raise DatasetError(f'{out_path}: the first stamp must be a positive number of seconds (0 means not '
                           f'stamped), got {t0}')
    if not (jitter >= 0 and math.isfinite(jitter)):
        raise DatasetError(f'{out_path}: the stamp jitter must be a finite number of seconds >= 0, got {jitter}')
    store = typestore()
    types = store.types
    Header, Time, String = types['std_msgs/msg/Header'], types['builtin_interfaces/msg/Time'], \
        types['std_msgs/msg/String']
    image_type = COMPRESSED_TYPE if compressed else IMAGE_TYPE
    start_ns = round(t0 * 1e9)
    period_ns = 1e9 / fps
    shift_ns = np.clip(np.random.default_rng(0).normal(0.0, jitter * 1e9, len(dataset)),
                       -0.4 * period_ns, 0.4 * period_ns) if jitter > 0 else np.zeros(len(dataset))

    writer = Writer(out_path, version=BAG_VERSION, storage_plugin=plugins[storage])
    try:
        writer.open()
    except WriterError:
        raise DatasetError(f'{out_path} exists; remove it or choose another path') from None
    written = 0
    try:
        image_conn = writer.add_connection(image_topic, image_type, typestore=store)
        label_conn = writer.add_connection(label_topic, STRING_TYPE, typestore=store)
        previous_label: str | None = None
        frames = show_progress(dataset.iter_images(), total=len(dataset), desc='writing bag', unit='frame',
                               enabled=progress)
        for i, frame in enumerate(frames):
            time_ns = max(start_ns + round(i * period_ns + shift_ns[i]), min(start_ns, 0))   # jitter: never before 0
            label = dataset.labels[i]
            if label != previous_label:
                writer.write(label_conn, time_ns, store.serialize_cdr(String(data=label), STRING_TYPE))
                previous_label = label
            header = Header(stamp=Time(sec=time_ns // 1_000_000_000, nanosec=time_ns % 1_000_000_000),
                            frame_id='camera')
            msg = encode_frame(types, header, frame, compressed)
            writer.write(image_conn, time_ns, store.serialize_cdr(msg, image_type))
            written += 1
        writer.close()
    except BaseException:
        with suppress(Exception):
            writer.abort()
        shutil.rmtree(out_path, ignore_errors=True)  # we created it: never leave a half-written bag
        raise
    return written


def encode_frame(types: dict[str, Any], header: Any, frame: np.ndarray, compressed: bool) -> Any:
    """A BGR uint8 frame as an Image (bgr8) or a jpeg CompressedImage message."""
    frame = np.ascontiguousarray(frame, dtype=np.uint8)
    if compressed:
        ok, buffer = cv2.imencode('.jpg', frame, [cv2.IMWRITE_JPEG_QUALITY, 95])
        if not ok:
            raise DatasetError(f'cannot jpeg-encode a {frame.shape} frame')
        return types[COMPRESSED_TYPE](header=header, format='jpeg', data=buffer.ravel())
    height, width = frame.shape[:2]
    return types[IMAGE_TYPE](header=header, height=height, width=width, encoding='bgr8',
                             is_bigendian=0, step=width * 3, data=frame.reshape(-1))
