"""The place node <-> SIFT node documents: frames travel byte for byte, replies hold scores or an error."""
from __future__ import annotations

import json

import cv2
import numpy as np
import pytest
from sensor_msgs.msg import CompressedImage, Image

from place_recognition.data.images import decode_compressed, decode_image
from place_recognition.wire.sift import COMPRESSED, RAW, ProtocolError, SiftReply, SiftRequest


def test_raw_request_keeps_every_byte_and_field():
    rng = np.random.default_rng(0)
    pixels = rng.integers(0, 256, (7, 9, 3), dtype=np.uint8)
    msg = Image(height=7, width=9, encoding='rgb8', step=30, is_bigendian=0,
                data=np.pad(pixels.reshape(7, 27), ((0, 0), (0, 3))).tobytes())
    msg.header.stamp.sec, msg.header.stamp.nanosec = 5, 6
    request = SiftRequest.from_image_msg(msg, request_id=3, client='/robot1/place_node', model='sha256:aa')
    back = SiftRequest.from_json(request.to_json())
    assert back == request and back.image_type == RAW and back.data == bytes(msg.data) and back.stamp == (5, 6)
    np.testing.assert_array_equal(decode_image(back.image_message()), decode_image(msg))


def test_compressed_request_stays_compressed():
    image = np.random.default_rng(1).integers(0, 256, (16, 16, 3), dtype=np.uint8)
    ok, jpeg = cv2.imencode('.jpg', image)
    msg = CompressedImage(format='bgr8; jpeg compressed bgr8', data=jpeg.tobytes())
    back = SiftRequest.from_json(SiftRequest.from_image_msg(msg, request_id=1, client='c', model='m').to_json())
    assert back.image_type == COMPRESSED and back.data == jpeg.tobytes() and back.fields == {'format': msg.format}
    np.testing.assert_array_equal(decode_compressed(back.image_message()), decode_compressed(msg))


def test_reply_holds_output_or_error():
    ok = SiftReply(4, 'c', 'm', output={'cue': 'sift', 'f_oaa': [1.0], 'f_oao': []}, node='/sift_node')
    assert SiftReply.from_json(ok.to_json()) == ok
    err = SiftReply(4, 'c', 'm', error='model mismatch')
    assert SiftReply.from_json(err.to_json()).error == 'model mismatch'
    for bad in ({**json.loads(ok.to_json()), 'error': 'x'}, {**json.loads(ok.to_json()), 'output': None}):
        with pytest.raises(ProtocolError, match='exactly one'):
            SiftReply.from_json(json.dumps(bad))


@pytest.mark.parametrize('text', ['{', json.dumps({'schema': 'place_recognition/SiftRequest', 'version': 2}),
                                  json.dumps({'schema': 'place_recognition/SiftRequest', 'version': 1, 'id': 1}),
                                  json.dumps({'schema': 'place_recognition/SiftRequest', 'version': 1, 'id': 1,
                                              'client': 'c', 'model': 'm',
                                              'image': {'type': RAW, 'data_base64': '!!'}})])
def test_bad_requests_are_protocol_errors(text):
    with pytest.raises(ProtocolError):
        SiftRequest.from_json(text)


def test_ids_and_sizes_must_be_integers_and_a_request_with_a_bad_image_can_still_be_answered():
    msg = Image(height=2, width=2, encoding='bgr8', step=6, is_bigendian=0, data=bytes(12))
    text = SiftRequest.from_image_msg(msg, request_id=7, client='/robot1/place_node', model='sha256:aa').to_json()
    assert SiftRequest.from_json(text.replace('"id":7', '"id":7.0')).request_id == 7          # integral: taken
    for bad_id in ('1.5', '1e400', 'NaN', 'true', '"7"'):
        with pytest.raises(ProtocolError, match='id must be an integer') as e:
            SiftRequest.from_json(text.replace('"id":7', f'"id":{bad_id}'))
        assert e.value.request is None                                     # nobody to answer
    for field, value in (('"height":2', '"height":1e400'), ('"width":2', '"width":2.5'),
                         ('"data_base64":"', '"data_base64":"!')):
        with pytest.raises(ProtocolError, match='malformed image') as e:
            SiftRequest.from_json(text.replace(field, value))
        assert (e.value.request.request_id, e.value.request.client) == (7, '/robot1/place_node')
    reply = SiftReply(3, 'c', 'm', error='x').to_json()
    for bad_id in ('1e400', '2.5'):
        with pytest.raises(ProtocolError, match='id must be an integer'):
            SiftReply.from_json(reply.replace('"id":3', f'"id":{bad_id}'))
