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
from place_recognition.data.images import ENCODINGS, UnsupportedEncoding, decode_compressed, decode_image  # noqa: F401
from place_recognition.util.checks import check_fps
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
    stamp = msg.header.stamp
    header_ns = int(stamp.sec) * 1_000_000_000 + int(stamp.nanosec)
    return header_ns if header_ns != 0 else int(receive_ns)


@dataclass
class Interval:
    """One row of a labels CSV: `label` holds for stamps in [start_ns, end_ns)."""

    start_ns: int
    end_ns: int
    label: str


def read_labels_csv(path: str) -> list[Interval]:
    """Rows `start_sec,end_sec,label` (an optional header line, blank lines and # comments allowed)."""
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
        intervals.append(Interval(round(start * 1e9), round(end * 1e9), cells[2]))
    if not intervals:
        raise DatasetError(f'{path}: no label intervals (expected start_sec,end_sec,label rows)')
    return intervals


def topics_text(topics: dict[str, str]) -> str:
    """'a (type), b (type)' for error messages."""
    return ', '.join(f'{name} ({msgtype})' for name, msgtype in sorted(topics.items())) or 'none'


def pick_topic(bag: str, topics: dict[str, str], wanted: str | None, types: tuple[str, ...], what: str,
               flag: str) -> str:
    """The topic to read: `wanted` (checked against the bag), else the only topic of `types`."""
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
        raise DatasetError(f'{bag}: no {what} topic ({" or ".join(types)}); topics: {topics_text(topics)}')
    raise DatasetError(f'{bag}: several {what} topics ({", ".join(candidates)}); choose one with {flag}')


def one_line(err: BaseException) -> str:
    """An exception as a single short line."""
    text = str(err).strip().splitlines()
    return f'{type(err).__name__}: {text[0]}' if text else type(err).__name__


def open_bag_request(path, label_topic: str | None, labels_csv: str | None) -> tuple[str, list | None]:
    """Check a bag request before reading: the bag exists, at most one label source; the CSV's intervals."""
    path = os.fspath(path)
    if not os.path.exists(path):
        raise DatasetError(f'{path}: no such bag')
    if labels_csv is not None and label_topic is not None:
        raise DatasetError(f'{path}: give either a label topic or a labels CSV, not both')
    return path, (read_labels_csv(labels_csv) if labels_csv is not None else None)


def load_bag(path: str, *, image_topic: str | None = None, label_topic: str | None = None,
             labels_csv: str | None = None) -> Dataset:
    """A labelled image set from a rosbag2 bag (folder with metadata.yaml, or .mcap / .db3 file).

    Labels come from `labels_csv` (intervals on the image header stamps) or a String topic (each
    label holds from its receive time until the next one, compared with the frames' receive times,
    which share the bag clock). Unlabelled, undecodable and unsupported frames are counted in
    `Dataset.skipped`; a bag that cannot be read raises DatasetError naming it.
    """
    path, intervals = open_bag_request(path, label_topic, labels_csv)

    skipped: dict[str, int] = {}
    frames: list[np.ndarray] = []
    frame_stamps: list[int] = []     # header stamp (or receive time), ns
    frame_receive: list[int] = []    # bag receive time, ns
    label_times: list[int] = []
    label_texts: list[str] = []
    store = typestore()
    try:
        with Reader(path) as reader:
            topics = {name: info.msgtype or '?' for name, info in reader.topics.items()}
            image_topic = pick_topic(path, topics, image_topic, IMAGE_TYPES, 'image', '--image-topic')
            if intervals is None:
                label_topic = pick_topic(path, topics, label_topic, (STRING_TYPE,), 'label (String)',
                                         '--label-topic or --labels')
            wanted = [c for c in reader.connections if c.topic in (image_topic, label_topic)]
            for connection, receive_ns, raw in reader.messages(connections=wanted):
                if connection.topic == label_topic:
                    label_times.append(int(receive_ns))
                    label_texts.append(str(store.deserialize_cdr(raw, connection.msgtype).data))
                    continue
                try:
                    msg = store.deserialize_cdr(raw, connection.msgtype)
                    frame = decode_image(msg) if connection.msgtype == IMAGE_TYPE else decode_compressed(msg)
                    stamp = stamp_ns(msg, receive_ns)
                except UnsupportedEncoding as err:
                    reason = f'unsupported encoding {err.encoding}'
                    skipped[reason] = skipped.get(reason, 0) + 1
                    continue
                except Exception:  # noqa: BLE001 - any broken frame is a counted skip, not a crash
                    skipped[UNDECODABLE] = skipped.get(UNDECODABLE, 0) + 1
                    continue
                frames.append(frame)
                frame_stamps.append(stamp)
                frame_receive.append(int(receive_ns))
    except DatasetError:
        raise
    except Exception as err:  # noqa: BLE001 - rosbags/apsw/struct errors all mean "broken bag"
        raise DatasetError(f'{path}: not a readable rosbag2 bag ({one_line(err)})') from None

    labels = assign_labels(intervals, frame_stamps, frame_receive, label_times, label_texts)
    keep = [i for i, label in enumerate(labels) if label is not None]
    if len(keep) < len(frames):
        skipped[NO_LABEL] = skipped.get(NO_LABEL, 0) + len(frames) - len(keep)
    if not keep:
        found = f'{len(frames)} decodable frames' if frames else 'no decodable frames'
        details = ', '.join(f'{reason}: {count}' for reason, count in sorted(skipped.items()))
        raise DatasetError(f'{path}: empty data set: no labelled frames on {image_topic} '
                           f'({found}; skipped {details or "none"})')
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


def export_bag(dataset: Dataset, out_path: str, *, storage: str = 'sqlite3',
               image_topic: str = '/camera/image_raw', label_topic: str = '/place_label',
               compressed: bool = False, fps: float = 5.0, t0: float = 0.0, jitter: float = 0.0,
               progress: bool = False) -> int:
    """Write a labelled image set as a rosbag2 bag (so a ROS graph can replay it); returns frames written.

    Frame i becomes a bgr8 Image (or a jpeg quality-95 CompressedImage if `compressed`) stamped
    t0 + i/fps with frame_id 'camera'; a String label message is written at a frame's time
    whenever the label changes (and for the first frame). Never overwrites `out_path`.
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
