"""Camera messages to BGR frames: every encoding the nodes and the bag reader accept, and every refusal."""
from __future__ import annotations

import re
from types import SimpleNamespace

import cv2
import numpy as np
import pytest

from place_recognition.data.images import (
    FrameError,
    UnsupportedEncoding,
    compressed_format,
    decode_compressed,
    decode_image,
)

RNG = np.random.default_rng(3)
BGR = RNG.integers(0, 256, (6, 5, 3), dtype=np.uint8)


def raw(encoding, pixels, step=None, bigendian=0, data=None):
    h, w = pixels.shape[:2]
    row = pixels.reshape(h, -1).view(np.uint8).reshape(h, -1)
    step = row.shape[1] if step is None else step
    padded = np.zeros((h, step), np.uint8)
    padded[:, :row.shape[1]] = row
    return SimpleNamespace(encoding=encoding, height=h, width=w, step=step, is_bigendian=bigendian,
                           data=padded.tobytes() if data is None else data)


@pytest.mark.parametrize('encoding, pixels, expected', [
    ('bgr8', BGR, BGR),
    ('8UC3', BGR, BGR),
    ('rgb8', BGR[:, :, ::-1].copy(), BGR),
    ('bgra8', np.dstack([BGR, np.full(BGR.shape[:2], 7, np.uint8)]), BGR),
    ('rgba8', np.dstack([BGR[:, :, ::-1], np.full(BGR.shape[:2], 7, np.uint8)]), BGR),
    ('mono8', BGR[:, :, 1].copy(), np.repeat(BGR[:, :, 1:2], 3, axis=2)),
])
def test_raw_encodings_to_bgr(encoding, pixels, expected):
    out = decode_image(raw(encoding, pixels))
    assert out.dtype == np.uint8 and out.shape == expected.shape
    np.testing.assert_array_equal(out, expected)
    # row padding (step > width * channels) is skipped, whatever the padding holds
    padded = raw(encoding, pixels, step=pixels.shape[1] * (pixels.shape[2] if pixels.ndim == 3 else 1) + 3)
    np.testing.assert_array_equal(decode_image(padded), expected)


def test_sixteen_bit_scaled_in_bags_refused_by_the_nodes():
    grey = RNG.integers(0, 65536, (4, 3), dtype=np.uint16)
    little = raw('mono16', grey.astype('<u2'))
    big = raw('mono16', grey.astype('>u2'), bigendian=1)
    np.testing.assert_array_equal(decode_image(little)[:, :, 0], (grey >> 8).astype(np.uint8))
    np.testing.assert_array_equal(decode_image(big)[:, :, 0], (grey >> 8).astype(np.uint8))
    with pytest.raises(FrameError) as e:
        decode_image(little, strict=True)
    assert e.value.kind == '16-bit image'


@pytest.mark.parametrize('msg, kind', [
    (raw('bayer_rggb8', BGR[:, :, 0].copy()), 'unsupported encoding'),
    (raw('32FC1', BGR[:, :, 0].copy()), 'unsupported encoding'),
    (raw('bgr8', BGR, data=b''), 'empty image'),
    (raw('bgr8', BGR, data=BGR.tobytes()[:-1]), 'size mismatch'),
    (SimpleNamespace(encoding='bgr8', height=6, width=5, step=10, is_bigendian=0, data=bytes(90)), 'size mismatch'),
    (SimpleNamespace(encoding='bgr8', height=0, width=5, step=15, is_bigendian=0, data=bytes(15)), 'size mismatch'),
])
def test_raw_refusals_name_their_kind(msg, kind):
    with pytest.raises(FrameError) as e:
        decode_image(msg, strict=True)
    assert e.value.kind == kind
    assert kind in str(e.value)


def test_unsupported_encoding_keeps_the_encoding():
    with pytest.raises(UnsupportedEncoding) as e:
        decode_image(raw('yuv422', BGR[:, :, :2].copy()))
    assert e.value.encoding == 'yuv422'


@pytest.mark.parametrize('fmt, expected', [
    ('jpeg', (None, 'jpeg')),
    ('png', (None, 'png')),
    ('bgr8; jpeg compressed bgr8', ('bgr8', 'jpeg')),
    ('rgb8; jpeg compressed bgr8', ('rgb8', 'jpeg')),
    ('mono16; png compressed mono16', ('mono16', 'png')),
    ('16UC1; compressedDepth png', ('16uc1', 'compressedDepth')),
])
def test_compressed_format_is_read_as_image_transport_writes_it(fmt, expected):
    assert compressed_format(fmt) == expected


def test_compressed_decodes_and_refuses():
    image = RNG.integers(0, 256, (24, 32, 3), dtype=np.uint8)
    ok, png = cv2.imencode('.png', image)
    out = decode_compressed(SimpleNamespace(format='bgr8; png compressed bgr8', data=png.tobytes()), strict=True)
    np.testing.assert_array_equal(out, image)
    for fmt, data, kind in [('jpeg', b'', 'empty image'), ('jpeg', b'not a jpeg at all', 'undecodable'),
                            ('16UC1; compressedDepth png', png.tobytes(), 'unsupported encoding'),
                            ('mono16; png compressed mono16', png.tobytes(), '16-bit image'),
                            ('bayer_rggb8; png compressed bayer_rggb8', png.tobytes(), 'unsupported encoding')]:
        with pytest.raises(FrameError) as e:
            decode_compressed(SimpleNamespace(format=fmt, data=data), strict=True)
        assert e.value.kind == kind, fmt



# --------------------------------------------------------------------------- image files
from place_recognition.data.images import ImageFileError, jpeg_problem, read_image_file  # noqa: E402


def _jpeg(progressive: bool = False) -> bytes:
    image = np.random.default_rng(5).integers(0, 256, (48, 64, 3), dtype=np.uint8)
    params = [cv2.IMWRITE_JPEG_PROGRESSIVE, 1] if progressive else []
    ok, buffer = cv2.imencode('.jpg', image, params)
    assert ok
    return buffer.tobytes()


@pytest.mark.parametrize('progressive', [False, True])
def test_a_jpeg_cut_anywhere_is_refused(progressive):
    data = _jpeg(progressive)
    assert jpeg_problem(data) is None
    for cut in range(4, len(data) - 1, 37):
        assert jpeg_problem(data[:cut]), cut
    assert jpeg_problem(data[:-1]) and jpeg_problem(data[:-2])        # the end marker cut in two, or off


def test_bytes_after_the_end_marker_are_allowed():
    data = _jpeg()
    assert jpeg_problem(data + b'\0' * 64) is None                    # padding
    assert jpeg_problem(data + b'\xff' * 3 + b'trailer of a camera') is None


def test_an_end_marker_inside_a_header_segment_does_not_count():
    """An EXIF thumbnail holds a whole JPEG, end marker included, before the image data."""
    data, thumbnail = _jpeg(), _jpeg()
    segment = b'\xff\xfe' + (len(thumbnail) + 2).to_bytes(2, 'big') + thumbnail    # a comment holding a JPEG
    with_thumbnail = data[:2] + segment + data[2:]
    assert jpeg_problem(with_thumbnail) is None
    assert cv2.imdecode(np.frombuffer(with_thumbnail, np.uint8), cv2.IMREAD_COLOR) is not None
    assert jpeg_problem(with_thumbnail[:len(segment) + 600])


def test_read_image_file_refuses_a_truncated_jpeg_naming_it(tmp_path):
    path = tmp_path / 'frame.jpg'
    path.write_bytes(_jpeg()[:600])
    with pytest.raises(ImageFileError) as info:
        read_image_file(path)
    assert str(info.value).startswith(f'{path}: truncated JPEG') and '\n' not in str(info.value)


def test_read_image_file_equals_imread(tmp_path):
    for name, data in (('a.jpg', _jpeg()), ('b.jpg', _jpeg(True))):
        (tmp_path / name).write_bytes(data)
        np.testing.assert_array_equal(read_image_file(tmp_path / name), cv2.imread(str(tmp_path / name)))
    grey = np.arange(35, dtype=np.uint8).reshape(5, 7)
    assert cv2.imwrite(str(tmp_path / 'g.png'), grey)
    np.testing.assert_array_equal(read_image_file(str(tmp_path / 'g.png')), cv2.imread(str(tmp_path / 'g.png')))


def test_read_image_file_refuses_fifos_folders_and_junk_without_blocking(tmp_path, within):
    import os
    os.mkfifo(tmp_path / 'pipe.jpg')              # opening it would block until a writer comes
    (tmp_path / 'junk.png').write_bytes(b'not an image')
    (tmp_path / 'empty.jpg').write_bytes(b'')
    for name, fragment in (('pipe.jpg', 'a FIFO (named pipe), not a regular file'), ('.', 'a folder'),
                           ('junk.png', 'not a readable image'), ('empty.jpg', 'not a readable image'),
                           ('gone.jpg', 'image file is missing')):
        with pytest.raises(ImageFileError, match=re.escape(fragment)):
            within(20, read_image_file, tmp_path / name)
