"""Camera messages to BGR frames, shared by the bag reader and the ROS nodes (ROS-free, duck-typed).

Works on any object with the fields of `sensor_msgs/msg/Image` (`encoding`, `height`, `width`,
`step`, `is_bigendian`, `data`) or `sensor_msgs/msg/CompressedImage` (`format`, `data`): rclpy
messages and `rosbags` messages alike, so a frame decodes to the same array in a live node and in
an offline evaluation of the bag it came from.

`FrameError` says in one line why a frame cannot be used; the nodes count it by `kind`.
"""
from __future__ import annotations

from typing import Any

import cv2
import numpy as np

# encoding -> (channels, bytes per channel, channel order to take for BGR, or None for grey)
ENCODINGS: dict[str, tuple[int, int, tuple[int, ...] | None]] = {
    'bgr8': (3, 1, (0, 1, 2)),
    '8UC3': (3, 1, (0, 1, 2)),
    'rgb8': (3, 1, (2, 1, 0)),
    'bgra8': (4, 1, (0, 1, 2)),
    'rgba8': (4, 1, (2, 1, 0)),
    'mono8': (1, 1, None),
    '8UC1': (1, 1, None),
    'mono16': (1, 2, None),
    '16UC1': (1, 2, None),
}
SIXTEEN_BIT = frozenset(e for e, (_, depth, _) in ENCODINGS.items() if depth == 2)
COMPRESSIONS = ('jpeg', 'jpg', 'png', 'tiff', 'webp', 'bmp')


class FrameError(ValueError):
    """A frame that cannot be classified; `kind` is a short counter name (e.g. 'unsupported encoding')."""

    def __init__(self, kind: str, detail: str):
        super().__init__(f'{kind}: {detail}')
        self.kind = kind


class UnsupportedEncoding(FrameError):
    """An Image message in an encoding this package does not decode."""

    def __init__(self, encoding: str):
        super().__init__('unsupported encoding', encoding)
        self.encoding = encoding


def _bytes(data: Any) -> np.ndarray:
    """A message's uint8[] field (bytes, array.array, list or ndarray) as a flat uint8 view."""
    if isinstance(data, (bytes, bytearray, memoryview)):
        return np.frombuffer(data, np.uint8)
    try:
        return np.frombuffer(data, np.uint8)          # array.array('B') and ndarrays: no copy
    except (TypeError, ValueError):
        return np.asarray(data, dtype=np.uint8).ravel()


def decode_image(msg: Any, *, strict: bool = False) -> np.ndarray:
    """A sensor_msgs/Image as BGR uint8 HxWx3; honours `step` padding and 16-bit endianness.

    16-bit grey images are scaled to 8 bits (high byte) unless `strict` (the live nodes refuse them:
    a 16-bit stream is usually depth or IR, not the camera the model was trained on).
    """
    encoding = str(msg.encoding)
    if encoding not in ENCODINGS:
        raise UnsupportedEncoding(encoding)
    if encoding in SIXTEEN_BIT and strict:
        raise FrameError('16-bit image', f'{encoding} is not an 8-bit camera image')
    channels, depth, order = ENCODINGS[encoding]
    height, width, step = int(msg.height), int(msg.width), int(msg.step)
    row_bytes = width * channels * depth
    data = _bytes(msg.data)
    if data.size == 0:
        raise FrameError('empty image', f'{width}x{height} {encoding} with no data')
    if height <= 0 or width <= 0 or step < row_bytes or data.size < step * height:
        raise FrameError('size mismatch', f'{width}x{height} {encoding} with step {step} does not fit '
                                          f'{data.size} bytes')
    rows = data[:step * height].reshape(height, step)[:, :row_bytes]
    if depth == 2:
        dtype = np.dtype('>u2' if msg.is_bigendian else '<u2')
        pixels = (np.ascontiguousarray(rows).view(dtype).reshape(height, width) >> 8).astype(np.uint8)
    else:
        pixels = rows.reshape(height, width, channels)
    if order is None:
        return cv2.cvtColor(np.ascontiguousarray(pixels.reshape(height, width)), cv2.COLOR_GRAY2BGR)
    if order == (0, 1, 2) and channels == 3:
        return np.ascontiguousarray(pixels)
    return np.ascontiguousarray(pixels[:, :, list(order)])


def compressed_format(fmt: str) -> tuple[str | None, str | None]:
    """(original encoding or None, compression) of a CompressedImage `format` field.

    image_transport writes e.g. 'bgr8; jpeg compressed bgr8', 'mono16; png compressed mono16' or
    'rgb8; compressedDepth png'; older publishers just 'jpeg' or 'png'.
    """
    text = str(fmt).strip().lower()
    if ';' in text:
        original, rest = (t.strip() for t in text.split(';', 1))
        words = rest.replace('compressed', ' ').split()
        compression = next((w for w in words if w in COMPRESSIONS or w == 'compresseddepth'), words[0] if words else '')
        if 'compresseddepth' in rest.replace(' ', ''):
            compression = 'compressedDepth'
        return original or None, compression
    return None, text


def decode_compressed(msg: Any, *, strict: bool = False) -> np.ndarray:
    """A sensor_msgs/CompressedImage (jpeg, png, ...) as BGR uint8 HxWx3, its `format` read as image_transport writes it.

    Compressed depth is refused; with `strict` (the live nodes) so are 16-bit and Bayer originals.
    """
    original, compression = compressed_format(getattr(msg, 'format', '') or '')
    if compression == 'compressedDepth':
        raise FrameError('unsupported encoding', f'compressed depth image ({msg.format!r})')
    if strict and original is not None and original.upper() in {e.upper() for e in SIXTEEN_BIT}:
        raise FrameError('16-bit image', f'compressed {original} is not an 8-bit camera image')
    if strict and original is not None and original.startswith('bayer'):
        raise FrameError('unsupported encoding', f'compressed {original}')
    buffer = _bytes(msg.data)
    if buffer.size == 0:
        raise FrameError('empty image', 'compressed image with no data')
    image = cv2.imdecode(buffer, cv2.IMREAD_COLOR)
    if image is None or image.size == 0:
        raise FrameError('undecodable', f'{len(buffer)} bytes of {compression or "unknown format"} '
                                        'that OpenCV cannot decode')
    return image

