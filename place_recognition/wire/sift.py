"""The place node <-> SIFT node protocol: versioned JSON documents in `std_msgs/String` (ROS-free).

A request carries the frame exactly as the camera sent it (the bytes of the `sensor_msgs/Image` or
`CompressedImage` data, base64 in the JSON: no re-encoding, compressed stays compressed), the
identity of the model the place node holds, a request id and the asking node's name, so several
place nodes can share one SIFT node over DDS with no shared file system or clock. A reply carries
the SIFT cue's discriminant values for every machine (`cues.output.CueOutput`) or an error.
"""
from __future__ import annotations

import base64
import binascii
import json
from dataclasses import dataclass, field
from types import SimpleNamespace
from typing import Any

from place_recognition.wire.versioned import load_versioned

REQUEST_SCHEMA = 'place_recognition/SiftRequest'
REPLY_SCHEMA = 'place_recognition/SiftReply'
VERSION = 1
RAW, COMPRESSED = 'sensor_msgs/msg/Image', 'sensor_msgs/msg/CompressedImage'
OVERLOADED = 'overloaded'        # the error of a reply to a request the SIFT node's full queue refused


class ProtocolError(ValueError):
    """A request or reply document that cannot be read.

    For a request whose id, client and model are readable but whose image is not, `request` holds a
    SiftRequest with those (and no image), so the SIFT node can still answer `bad frame: ...`."""

    def __init__(self, text: str, request: 'SiftRequest | None' = None):
        super().__init__(text)
        self.request = request


def integer(value: Any, what: str) -> int:
    """`value` as an int: JSON integers, and floats only when integral (2.0); ValueError for 1.5, 1e400
    (inf), NaN, booleans, strings and the rest."""
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise ValueError(f'{what} must be an integer, got {value!r}')
    if isinstance(value, float) and not value.is_integer():     # also inf and nan
        raise ValueError(f'{what} must be an integer, got {value!r}')
    return int(value)


def _load(text: str, schema: str) -> dict:
    return load_versioned(text, schema, (VERSION, VERSION), ProtocolError, 'this node')


@dataclass
class SiftRequest:
    """Evaluate the SIFT cue on this frame with the model `model`, reply to `client` with `request_id`."""

    request_id: int
    client: str                      # fully qualified name of the asking place node
    model: str                       # model identity the scores must come from
    image_type: str                  # RAW or COMPRESSED
    fields: dict                     # encoding/height/width/step/is_bigendian (raw) or format (compressed)
    data: bytes                      # the image message's data, byte for byte
    stamp: tuple[int, int] = (0, 0)  # the image header's stamp, for logs

    @classmethod
    def from_image_msg(cls, msg: Any, *, request_id: int, client: str, model: str) -> 'SiftRequest':
        """From an rclpy `sensor_msgs/Image` or `CompressedImage` (the data is taken as is)."""
        if hasattr(msg, 'encoding'):
            image_type = RAW
            fields = {'encoding': str(msg.encoding), 'height': int(msg.height), 'width': int(msg.width),
                      'step': int(msg.step), 'is_bigendian': int(msg.is_bigendian)}
        else:
            image_type, fields = COMPRESSED, {'format': str(msg.format)}
        stamp = (int(msg.header.stamp.sec), int(msg.header.stamp.nanosec))
        return cls(request_id, client, model, image_type, fields, bytes(msg.data), stamp)

    def image_message(self) -> SimpleNamespace:
        """A duck-typed image message for `place_recognition.images.decode_*`."""
        return SimpleNamespace(**self.fields, data=self.data)

    def to_json(self) -> str:
        return json.dumps({'schema': REQUEST_SCHEMA, 'version': VERSION, 'id': self.request_id,
                           'client': self.client, 'model': self.model, 'cue': 'sift',
                           'stamp': {'sec': self.stamp[0], 'nanosec': self.stamp[1]},
                           'image': {'type': self.image_type, **self.fields,
                                     'data_base64': base64.b64encode(self.data).decode('ascii')}},
                          separators=(',', ':'))

    @classmethod
    def from_json(cls, text: str) -> 'SiftRequest':
        """The request; ProtocolError when it cannot be read (with `.request` set when only its image is bad)."""
        doc = _load(text, REQUEST_SCHEMA)
        try:
            if not isinstance(doc.get('client'), str) or not isinstance(doc.get('model'), str):
                raise ValueError('client and model must be strings')
            envelope = cls(integer(doc['id'], 'id'), doc['client'], doc['model'], '', {}, b'')
        except (KeyError, TypeError, ValueError) as e:
            raise ProtocolError(f'malformed {REQUEST_SCHEMA} ({type(e).__name__}: {e})') from None
        try:
            image = dict(doc['image'])
            image_type = image.pop('type')
            data = base64.b64decode(image.pop('data_base64'), validate=True)
            if image_type == RAW:
                fields = {k: (str(image[k]) if k == 'encoding' else integer(image[k], k))
                          for k in ('encoding', 'height', 'width', 'step', 'is_bigendian')}
            elif image_type == COMPRESSED:
                fields = {'format': str(image['format'])}
            else:
                raise ValueError(f'unknown image type {image_type!r}')
            stamp = doc.get('stamp', {})
            envelope.stamp = (integer(stamp.get('sec', 0), 'stamp.sec'),
                              integer(stamp.get('nanosec', 0), 'stamp.nanosec'))
            envelope.image_type, envelope.fields, envelope.data = image_type, fields, data
            return envelope
        except (KeyError, TypeError, ValueError, AttributeError, binascii.Error) as e:
            raise ProtocolError(f'malformed image in {REQUEST_SCHEMA} ({type(e).__name__}: {e})',
                                envelope) from None


@dataclass
class SiftReply:
    """The SIFT node's answer: `output` (a CueOutput.to_dict()) or `error` (then no scores)."""

    request_id: int
    client: str
    model: str                                  # the identity of the model the SIFT node holds
    output: dict | None = None
    error: str | None = None
    node: str = ''                              # the answering SIFT node
    timing_ms: dict = field(default_factory=dict)   # decode / extract / classify on the SIFT node

    def to_json(self) -> str:
        return json.dumps({'schema': REPLY_SCHEMA, 'version': VERSION, 'id': self.request_id,
                           'client': self.client, 'model': self.model, 'output': self.output,
                           'error': self.error, 'node': self.node, 'timing_ms': self.timing_ms},
                          separators=(',', ':'), allow_nan=False)

    @classmethod
    def from_json(cls, text: str) -> 'SiftReply':
        doc = _load(text, REPLY_SCHEMA)
        try:
            reply = cls(integer(doc['id'], 'id'), str(doc['client']), str(doc['model']), doc.get('output'),
                        None if doc.get('error') is None else str(doc['error']), str(doc.get('node', '')),
                        dict(doc.get('timing_ms') or {}))
        except (KeyError, TypeError, ValueError, AttributeError) as e:
            raise ProtocolError(f'malformed {REPLY_SCHEMA} ({type(e).__name__}: {e})') from None
        if (reply.output is None) == (reply.error is None):
            raise ProtocolError(f'{REPLY_SCHEMA} must hold exactly one of output and error')
        return reply
