"""Image files and camera messages to BGR frames, shared by the data sets, the bag reader and the ROS nodes
(ROS-free, duck-typed).

The message decoders work on any object with the fields of `sensor_msgs/msg/Image` (`encoding`,
`height`, `width`, `step`, `is_bigendian`, `data`) or `sensor_msgs/msg/CompressedImage` (`format`,
`data`): rclpy messages and `rosbags` messages alike, so a frame decodes to the same array in a live
node and in an offline evaluation of the bag it came from. `FrameError` says in one line why a frame
cannot be used; the nodes count it by `kind`.

`read_image_file` reads an image file the user named (data sets, `crfh`, `classify`): only a regular
file, and a JPEG only when it is complete (OpenCV decodes a truncated JPEG into a partly grey frame,
with a libjpeg warning on stderr that names no file); `ImageFileError` names the file.
"""
from __future__ import annotations

import os
from typing import Any

import cv2
import numpy as np

from place_recognition.util.files import not_regular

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


class ImageFileError(ValueError):
    """An image file that cannot be used: the message is one line naming the file and the problem."""


# JPEG markers that stand alone (no length field): TEM and the restart markers RST0..RST7.
_STANDALONE = frozenset([0x01, *range(0xD0, 0xD8)])


def jpeg_problem(data: bytes) -> str | None:
    """Why the bytes of a JPEG file (starting with the SOI marker) are incomplete, or None.

    The marker segments are walked by their lengths to the first start of scan (so an EXIF thumbnail,
    which holds an end-of-image marker of its own, is skipped); after it, a marker is an 0xFF byte
    followed by anything but 0x00 (byte stuffing), 0xFF (fill) or a restart marker, and the segments
    between the scans of a progressive JPEG are skipped by their lengths too. The file is complete when
    an end-of-image marker (FFD9) follows; bytes after it (padding, appended data) are allowed. The
    marker search is vectorised: about 20 us for a 50 kB frame.
    """
    n = len(data)
    pos = 2
    while True:                                    # header segments up to the first start of scan
        while pos + 1 < n and data[pos] == 0xFF and data[pos + 1] == 0xFF:
            pos += 1                               # fill bytes before a marker
        if pos + 4 > n:
            return f'truncated JPEG: it ends in the header after {n} bytes'
        if data[pos] != 0xFF:
            return f'corrupt JPEG: no marker at byte {pos} of the header'
        marker = data[pos + 1]
        if marker == 0xD9:                         # an image without a scan: the decoder refuses it
            return None
        if marker in _STANDALONE:
            pos += 2
            continue
        pos += 2 + int.from_bytes(data[pos + 2:pos + 4], 'big')
        if marker == 0xDA:
            break
    body = np.frombuffer(data, np.uint8)
    ff = np.flatnonzero(body[pos:-1] == 0xFF) + pos
    follow = body[ff + 1]
    markers = ff[(follow != 0x00) & (follow != 0xFF) & ((follow < 0xD0) | (follow > 0xD7))]
    k = int(np.searchsorted(markers, pos))
    while k < len(markers):                        # the end, or a segment between scans to skip
        at = int(markers[k])
        if data[at + 1] == 0xD9:
            return None
        if at + 4 > n:
            break
        pos = at + 2 + int.from_bytes(data[at + 2:at + 4], 'big')
        k = int(np.searchsorted(markers, pos))
    return f'truncated JPEG: no end-of-image marker after the image data ({n} bytes)'


def read_image_file(path: str | os.PathLike) -> np.ndarray:
    """The image file at `path` as BGR uint8 HxWx3 (EXIF orientation applied, as cv2.imread).

    Refuses, with an ImageFileError naming the file: a path that is not a regular file (a FIFO would
    block), a file OpenCV cannot decode, and a JPEG without its end-of-image marker (`jpeg_problem`).
    The file is read once and decoded from memory, as fast as cv2.imread.
    """
    problem = not_regular(path)
    if problem:
        raise ImageFileError(f'{path}: image file is {problem}' if problem == 'missing' else f'{path}: {problem}')
    try:
        with open(path, 'rb') as stream:
            data = stream.read()
    except OSError as e:
        raise ImageFileError(f'{path}: cannot read image file ({e.strerror})') from None
    if data[:3] == b'\xff\xd8\xff':
        problem = jpeg_problem(data)
        if problem:
            raise ImageFileError(f'{path}: {problem}')
    image = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_COLOR) if data else None
    if image is None or image.size == 0:
        raise ImageFileError(f'{path}: not a readable image (corrupt or unsupported file)')
    return image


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
    """A sensor_msgs/CompressedImage (jpeg, png, ...) as BGR uint8 HxWx3, its `format` read as image_transport writes
    it.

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

