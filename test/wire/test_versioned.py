"""The versioned-JSON loader both wire formats read with: one-line refusals in each format's error class."""
import json

import pytest

from place_recognition.wire.decisions import DECISION_SCHEMA, MessageError, PlaceDecision
from place_recognition.wire.sift import REQUEST_SCHEMA, ProtocolError, SiftRequest
from place_recognition.wire.versioned import load_versioned


@pytest.mark.parametrize('read, schema, error', [
    (PlaceDecision.from_json, DECISION_SCHEMA, MessageError),
    (SiftRequest.from_json, REQUEST_SCHEMA, ProtocolError),
])
@pytest.mark.parametrize('doc, message', [
    ('{', 'not JSON'),
    ('[1]', "expected a {schema} document, got 'list'"),
    ({'schema': 'other', 'version': 1}, "expected a {schema} document, got 'other'"),
    ({'version': 2}, '{schema} version 2 is not readable by'),
    ({'version': True}, '{schema} version True is not readable by'),
    ({'version': '1'}, "{schema} version '1' is not readable by"),
    ({}, '{schema} version None is not readable by'),
])
def test_both_formats_refuse_alike(read, schema, error, doc, message):
    if isinstance(doc, dict):
        doc = json.dumps({'schema': schema, **doc})
    with pytest.raises(error) as caught:
        read(doc)
    assert str(caught.value).startswith(message.format(schema=schema)) and '\n' not in str(caught.value)


def test_versions_and_reader_are_the_formats():
    doc = json.dumps({'schema': 's', 'version': 2})
    assert load_versioned(doc, 's', (1, 2), ValueError)['version'] == 2
    with pytest.raises(ValueError, match=r'^s version 2 is not readable by this node \(reads version 1\)$'):
        load_versioned(doc, 's', (1, 1), ValueError, 'this node')
    with pytest.raises(KeyError):
        load_versioned('{', 's', (1, 1), KeyError)
