"""`one_line`: the one text every one-line error is made of (CLI, model loader, bag reader, nodes)."""
import cv2
import numpy as np

from place_recognition.util.errors import one_line


def test_the_first_line_or_the_type_name():
    assert one_line(ValueError('bad value\n  detail below')) == 'bad value'
    assert one_line(ValueError('\n  bad value  \n')) == 'bad value'
    assert one_line(ValueError('')) == 'ValueError'
    assert one_line(KeyError()) == 'KeyError'


def test_with_the_type_name_for_library_errors():
    assert one_line(KeyError('topic'), with_type=True) == "KeyError: 'topic'"
    assert one_line(struct_error(), with_type=True) == 'error: unpack requires a buffer of 4 bytes'
    assert one_line(RuntimeError(), with_type=True) == 'RuntimeError'


def struct_error():
    import struct
    try:
        struct.unpack('<i', b'')
    except struct.error as e:
        return e


def test_whole_joins_every_line():
    assert one_line(RuntimeError('invalid qos\n  depth must be >= 0\n'), whole=True) == \
        'invalid qos depth must be >= 0'


def test_opencv_errors_give_their_own_message():
    try:
        cv2.resize(np.zeros((0, 0), np.uint8), (4, 4))
    except cv2.error as e:
        error = e
    assert str(error).startswith('OpenCV(') and error.err
    assert one_line(error) == error.err.strip() and one_line(error, whole=True) == ' '.join(error.err.split())
    assert 'OpenCV(' not in one_line(error)
