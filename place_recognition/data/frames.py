"""A frame for the nodes: its size checked against `max_image_pixels` before it is decoded (ROS-free).

The cost of a frame grows with its pixels (SIFT: about 420 bytes and 0.4 us per pixel here, see the
README), so both nodes refuse a frame above the limit before the heavy work: a raw `Image` by its
`height` x `width`, a `CompressedImage` by the size in its header (PNG, JPEG, BMP, GIF, WebP and TIFF
headers are read without decoding), and any other compressed format right after decoding. A refused
frame is a `FrameError` of kind 'too large', counted as a bad frame.
"""
from __future__ import annotations

import struct
from typing import Any

import numpy as np

from place_recognition.data.images import FrameError, decode_compressed, decode_image

TOO_LARGE = 'too large'

# JPEG start-of-frame markers (C0..CF except DHT C4, JPG C8 and DAC CC) carry the frame's size
_JPEG_SOF = frozenset(range(0xC0, 0xD0)) - {0xC4, 0xC8, 0xCC}


def _view(data: Any) -> memoryview:
    """A message's uint8[] field (bytes, array.array, ndarray or list) as flat bytes, without a copy where it can."""
    try:
        return memoryview(data).cast('B')
    except TypeError:
        return memoryview(bytes(data))


def _jpeg_size(b: memoryview) -> tuple[int, int] | None:
    i = 2
    while i + 4 <= len(b):
        if b[i] != 0xFF:
            return None
        marker = b[i + 1]
        if marker == 0xFF:                    # fill byte
            i += 1
            continue
        if marker in (0x01, 0xD8) or 0xD0 <= marker <= 0xD7:
            i += 2
            continue
        if marker in (0xD9, 0xDA):            # end of image / start of scan before any frame header
            return None
        length = struct.unpack_from('>H', b, i + 2)[0]
        if marker in _JPEG_SOF:
            if i + 9 > len(b):
                return None
            height, width = struct.unpack_from('>HH', b, i + 5)
            return (width, height) if height else None        # height 0: set later by a DNL marker
        i += 2 + length
    return None


def _tiff_size(b: memoryview) -> tuple[int, int] | None:
    endian = '<' if b[:2] == b'II' else '>'
    (offset,) = struct.unpack_from(endian + 'I', b, 4)
    if offset + 2 > len(b):
        return None
    (count,) = struct.unpack_from(endian + 'H', b, offset)
    size: dict[int, int] = {}
    for k in range(count):
        at = offset + 2 + 12 * k
        if at + 12 > len(b):
            break
        tag, kind = struct.unpack_from(endian + 'HH', b, at)
        if tag in (256, 257):                 # ImageWidth, ImageLength: SHORT or LONG
            size[tag] = struct.unpack_from(endian + ('H' if kind == 3 else 'I'), b, at + 8)[0]
    return (size[256], size[257]) if len(size) == 2 else None


def compressed_size(data: Any) -> tuple[int, int] | None:
    """(width, height) from the header of a compressed image, without decoding it; None for a format
    whose header is not read here (or a header too short to hold the size)."""
    view = _view(data)
    b = bytes(view[:64])                      # every header's size is in its first bytes, JPEG's after its segments
    try:
        if b.startswith(b'\x89PNG\r\n\x1a\n') and b[12:16] == b'IHDR':
            return struct.unpack_from('>II', b, 16)
        if b.startswith(b'\xff\xd8'):
            return _jpeg_size(view)
        if b.startswith(b'BM'):
            (header,) = struct.unpack_from('<I', b, 14)
            if header == 12:
                return struct.unpack_from('<HH', b, 18)
            width, height = struct.unpack_from('<ii', b, 18)
            return abs(width), abs(height)
        if b[:6] in (b'GIF87a', b'GIF89a'):
            return struct.unpack_from('<HH', b, 6)
        if b.startswith(b'RIFF') and b[8:12] == b'WEBP':
            chunk = b[12:16]
            if chunk == b'VP8 ' and b[23:26] == b'\x9d\x01\x2a':
                width, height = struct.unpack_from('<HH', b, 26)
                return width & 0x3FFF, height & 0x3FFF
            if chunk == b'VP8L' and b[20] == 0x2F:
                (bits,) = struct.unpack_from('<I', b, 21)
                return (bits & 0x3FFF) + 1, ((bits >> 14) & 0x3FFF) + 1
            if chunk == b'VP8X':
                return (int.from_bytes(b[24:27], 'little') + 1, int.from_bytes(b[27:30], 'little') + 1)
            return None
        if b[:4] in (b'II*\x00', b'MM\x00*'):
            return _tiff_size(view)
    except (struct.error, IndexError):
        return None
    return None


def _refuse(width: int, height: int, max_pixels: int, what: str) -> None:
    pixels = int(width) * int(height)
    if pixels > max_pixels:
        raise FrameError(TOO_LARGE, f'{what} {width}x{height} = {pixels} pixels, more than max_image_pixels '
                                    f'{max_pixels}')


def decode_frame(msg: Any, compressed: bool, max_pixels: int) -> np.ndarray:
    """The BGR frame of an Image (or, `compressed`, CompressedImage) message, refused as 'too large' above
    `max_pixels` before it is decoded where its size can be read first; other FrameErrors as
    `images.decode_*(strict=True)` raises them."""
    if compressed:
        size = compressed_size(msg.data)
        if size is not None:
            _refuse(*size, max_pixels, 'compressed image of')
        image = decode_compressed(msg, strict=True)
        _refuse(image.shape[1], image.shape[0], max_pixels, 'compressed image decoded to')
        return image
    _refuse(msg.width, msg.height, max_pixels, 'image of')
    return decode_image(msg, strict=True)
