"""The published documents: PlaceDecision / PlaceSet JSON in std_msgs/String, and their decoders."""
from __future__ import annotations

import json
import math

import pytest

from place_recognition.cues.output import CueTiming
from place_recognition.runtime.cascade import Classification
from place_recognition.wire.decisions import DECISION_SCHEMA, MessageError, PlaceDecision, PlaceSet, Stamp


def classification(**over):
    base = dict(label='kitchen', confidence=0.25, confident=False,
                ranking=[('kitchen', 0.0), ('corridor', 0.25), ('office', 1.5)], cues=['crfh', 'sift'],
                timing_ms={'crfh': CueTiming(2.0, 1.0), 'sift': CueTiming(12.0, 3.0)}, flags=[], method='moaa',
                tau=0.5)
    base.update(over)
    return Classification(**base)


def test_decision_round_trips_through_a_string_message():
    doc = PlaceDecision.from_classification(classification(), kind='decision', stamp=Stamp(12, 345),
                                            frame_id='camera', frame=7, latency_ms=18.5, model='sha256:ab')
    msg = doc.to_msg()
    assert type(msg).__name__ == 'String'
    back = PlaceDecision.from_msg(msg)
    assert back == doc
    raw = json.loads(msg.data)
    assert raw['schema'] == DECISION_SCHEMA and raw['version'] == 1
    assert raw['header'] == {'stamp': {'sec': 12, 'nanosec': 345}, 'frame_id': 'camera'}
    # vision_msgs meaning: hypotheses best first, class_id + score, higher is better
    assert [r['class_id'] for r in raw['results']] == ['kitchen', 'corridor', 'office']
    assert [r['score'] for r in raw['results']] == [0.0, -0.25, -1.5]
    assert raw['unsure_between'] == ['kitchen', 'corridor']       # gap < tau
    assert raw['timing_ms'] == {'crfh': {'extract': 2.0, 'classify': 1.0}, 'sift': {'extract': 12.0, 'classify': 3.0}}
    assert back.stamp.nanoseconds == 12_000_000_345


def test_strict_json_for_infinite_values_and_later_fields_are_kept():
    c = classification(confidence=math.inf, tau=-math.inf, confident=True)
    c_json = c.to_dict()
    doc = PlaceDecision.from_classification(c, kind='hypothesis', stamp=Stamp(), frame_id='')
    text = doc.to_json()
    raw = json.loads(text, parse_constant=lambda name: pytest.fail(f'non-strict JSON constant {name}'))
    assert doc.confidence is None and doc.tau == -math.inf and raw['tau'] == '-inf'
    # a field a later core version adds to Classification.to_dict() reaches subscribers unchanged
    extended = PlaceDecision.from_classification(type('C', (), {'to_dict': lambda self: {**c_json, 'later': [1, 2]}})(),
                                                 kind='decision', stamp=Stamp(), frame_id='')
    extra = PlaceDecision.from_json(extended.to_json()).extra
    assert extra['later'] == [1, 2]
    assert {'unknown', 'uninformative', 'novelty', 'reliable', 'best_guess'} <= set(extra)     # issue 8's fields


@pytest.mark.parametrize('tau, written', [(math.inf, 'inf'), (-math.inf, '-inf'), (0.75, 0.75)])
def test_the_infinities_of_tau_are_told_apart_in_decisions_and_place_sets(tau, written):
    """+inf (every informative frame to SIFT) and -inf (only novel ones) mean opposite things: each is a string
    a strict parser reads, and each decodes back to its float."""
    strict = dict(parse_constant=lambda name: pytest.fail(f'non-strict JSON constant {name}'))
    doc = PlaceDecision.from_classification(classification(tau=tau), kind='decision', stamp=Stamp(), frame_id='')
    assert json.loads(doc.to_json(), **strict)['tau'] == written
    assert PlaceDecision.from_json(doc.to_json()).tau == tau
    places = PlaceSet(['a'], 'sha256:01', 'moaa', tau, ['crfh'])
    assert json.loads(places.to_json(), **strict)['tau'] == written
    assert PlaceSet.from_json(places.to_json()).tau == tau


def test_a_null_tau_of_an_older_document_still_decodes_and_a_bad_one_is_refused():
    raw = json.loads(PlaceDecision.from_classification(classification(), kind='decision', stamp=Stamp(),
                                                       frame_id='').to_json())
    raw['tau'] = None
    assert PlaceDecision.from_json(json.dumps(raw)).tau is None
    places = json.loads(PlaceSet(['a'], 'sha256:01', 'moaa', 0.5, ['crfh']).to_json())
    places['tau'] = None
    assert PlaceSet.from_json(json.dumps(places)).tau is None
    for bad in ('infinity', 'nan', True):
        raw['tau'] = places['tau'] = bad
        with pytest.raises(MessageError, match='tau must be'):
            PlaceDecision.from_json(json.dumps(raw))
        with pytest.raises(MessageError, match='tau must be'):
            PlaceSet.from_json(json.dumps(places))


def test_notes_travel_apart_from_flags():
    """A resized frame's note is in `notes`, not `flags`: a decision with notes only is not weakened."""
    note = 'resized 640x480 to 320x240 (the model was trained on 320x240 frames)'
    c = classification(notes=[note], flags=['sift: timeout'])
    doc = PlaceDecision.from_classification(c, kind='decision', stamp=Stamp(), frame_id='')
    raw = json.loads(doc.to_json())
    assert raw['notes'] == [note] and raw['flags'] == ['sift: timeout'] and 'notes' not in doc.extra
    back = PlaceDecision.from_json(doc.to_json())
    assert back == doc and back.notes == [note] and back.flags == ['sift: timeout']
    clean = PlaceDecision.from_classification(classification(notes=[note]), kind='decision', stamp=Stamp(),
                                              frame_id='')
    assert PlaceDecision.from_json(clean.to_json()).flags == []


def test_a_document_written_before_notes_still_decodes_with_its_resized_flag_as_a_note():
    note = 'resized 640x480 to 320x240 (the model was trained on 320x240 frames)'
    raw = json.loads(PlaceDecision.from_classification(classification(), kind='decision', stamp=Stamp(),
                                                       frame_id='').to_json())
    del raw['notes']
    raw['flags'] = [note, 'sift: timeout']
    old = PlaceDecision.from_json(json.dumps(raw))
    assert old.notes == [note] and old.flags == ['sift: timeout']
    raw['flags'] = []
    assert PlaceDecision.from_json(json.dumps(raw)).notes == []


@pytest.mark.parametrize('text, match', [
    ('not json', 'not JSON'),
    ('[1, 2]', 'expected a place_recognition/PlaceDecision'),
    (json.dumps({'schema': 'other'}), 'expected a place_recognition/PlaceDecision'),
    (json.dumps({'schema': DECISION_SCHEMA, 'version': 99}), 'version 99'),
    (json.dumps({'schema': DECISION_SCHEMA, 'version': 1, 'kind': 'decision'}), 'malformed'),
])
def test_decoder_refuses_what_it_cannot_read(text, match):
    with pytest.raises(MessageError, match=match):
        PlaceDecision.from_json(text)


def test_kind_is_checked():
    with pytest.raises(ValueError, match='kind'):
        PlaceDecision.from_classification(classification(), kind='guess', stamp=Stamp(), frame_id='')


def test_place_set_round_trip():
    s = PlaceSet(['a', 'b'], 'sha256:01', 'moaa', math.inf, ['crfh', 'sift'])
    back = PlaceSet.from_msg(s.to_msg())
    assert (back.places == ['a', 'b'] and back.model == 'sha256:01' and back.tau == math.inf
            and back.cues == ['crfh', 'sift'])
    with pytest.raises(MessageError):
        PlaceSet.from_json(json.dumps({'schema': 'place_recognition/PlaceSet', 'version': 1}))


def test_place_set_carries_the_temporal_gate():
    for gate in (0.9, 1.0, None):
        doc = PlaceSet(['a'], 'sha256:01', 'moaa', 0.5, ['crfh', 'sift'], True, gate)
        assert PlaceSet.from_msg(doc.to_msg()).temporal_gate == gate
    older = {'schema': 'place_recognition/PlaceSet', 'version': 1, 'places': ['a'], 'cues': ['crfh', 'sift']}
    assert PlaceSet.from_json(json.dumps(older)).temporal_gate is None        # a node without the gate: off
    for bad in (0, 1.5, 'x', True):
        with pytest.raises(MessageError, match='temporal_gate'):
            PlaceSet.from_json(json.dumps({**older, 'temporal_gate': bad}))


def test_place_set_says_whether_the_sift_node_is_reached():
    for connected in (True, False, None):
        doc = PlaceSet(['a'], 'sha256:01', 'moaa', 0.5, ['crfh', 'sift'], connected)
        assert PlaceSet.from_msg(doc.to_msg()).sift_connected is connected
    older = {'schema': 'place_recognition/PlaceSet', 'version': 1, 'places': ['a'], 'cues': ['crfh', 'sift']}
    assert PlaceSet.from_json(json.dumps(older)).sift_connected is None       # a node that does not say
    with pytest.raises(MessageError, match='sift_connected'):
        PlaceSet.from_json(json.dumps({**older, 'sift_connected': 'yes'}))


def test_the_filtered_answer_travels_with_its_unknown_and_reliable_flags():
    c = classification(reliable=False, unknown=False, novelty=0.2)
    c.filtered = {'label': 'kitchen', 'posterior': 0.9995, 'unknown': False, 'reliable': True}
    msg = PlaceDecision.from_classification(c, kind='decision', stamp=Stamp(3, 5), frame_id='cam')
    back = PlaceDecision.from_json(msg.to_json())
    assert back.filtered == c.filtered and back.reliable is False
    assert back.filtered_reliable is True and back.filtered_unknown is False
    # a document written before the filtered flags: the filter's label alone, the flags read as None / False
    doc = json.loads(msg.to_json())
    doc['filtered'] = {'label': 'unknown', 'posterior': 0.7}
    old = PlaceDecision.from_json(json.dumps(doc))
    assert old.filtered_reliable is None and old.filtered_unknown is True
    doc.pop('filtered')
    assert PlaceDecision.from_json(json.dumps(doc)).filtered_reliable is None
