"""The configured stream: `StreamingCascade.from_model` and its `StreamOptions`, the tau the stream owns, and
request ids shared by the streams of one node."""
from __future__ import annotations

import dataclasses
import itertools
import math

import numpy as np
import pytest

from place_recognition.reliability.calibration import Calibration
from place_recognition.reliability.temporal import TemporalFilter
from place_recognition.runtime.cascade import Cascade, check_tau, resolve_tau
from place_recognition.runtime.streaming import StreamingCascade, StreamOptions
from place_recognition.util.checks import InvalidOption


def key(result) -> tuple:
    return (result.label, tuple(result.cues), tuple(result.flags), result.confidence, result.tau,
            None if result.filtered is None else (result.filtered['label'], result.filtered['posterior']))


@pytest.fixture(scope='module')
def frames(synth_test_frames):
    return [img for _, img in synth_test_frames[:8]], [1.0 + 0.2 * i for i in range(8)]


def test_from_model_is_the_cascade_with_the_models_filter_and_gate(synth_model, frames):
    images, stamps = frames
    stream = StreamingCascade.from_model(synth_model)
    assert stream.method == synth_model.default_method and stream.tau == synth_model.tau[stream.method]
    assert stream.filter is not None and stream.gate.threshold == synth_model.calibration.gate.get(stream.method)
    by_hand = StreamingCascade(Cascade(synth_model), TemporalFilter.from_model(synth_model),
                               synth_model.calibration.gate.get(synth_model.default_method))
    assert [key(stream.run(i, s)) for i, s in zip(images, stamps)] == \
        [key(by_hand.run(i, s)) for i, s in zip(images, stamps)]


def test_options_choose_method_tau_gate_and_filter(synth_model):
    s = StreamingCascade.from_model(synth_model, StreamOptions('oaa', 0.25, 0.9))
    assert (s.method, s.tau, s.gate.threshold, s.gate_threshold) == ('oaa', 0.25, 0.9, 0.9)
    off = StreamingCascade.from_model(synth_model, StreamOptions(gate=None))
    assert off.filter is not None and off.gate_threshold is None
    plain = StreamingCascade.from_model(synth_model, StreamOptions(gate=0.9, temporal=False))
    assert plain.filter is None and plain.gate_threshold is None      # nothing to gate on
    uncalibrated = dataclasses.replace(synth_model, calibration=Calibration())
    assert StreamingCascade.from_model(uncalibrated).filter is None
    with pytest.raises(ValueError, match='no temporal calibration'):
        StreamingCascade.from_model(uncalibrated, StreamOptions(temporal=True))


@pytest.mark.parametrize('options, name', [
    (dict(tau=float('nan')), 'tau'), (dict(tau='high'), 'tau'), (dict(gate=1.5), 'gate'), (dict(gate=0), 'gate'),
    (dict(temporal='yes'), 'temporal'),
])
def test_stream_options_name_the_bad_field(options, name):
    with pytest.raises(InvalidOption) as e:
        StreamOptions(**options)
    assert e.value.name == name and str(e.value).startswith(f'{name} must be')


def test_tau_is_resolved_and_checked_in_one_place(synth_model):
    assert resolve_tau(synth_model, 'oao') == synth_model.tau['oao'] and resolve_tau(synth_model, 'oao', 2) == 2.0
    assert check_tau(math.inf) == math.inf and check_tau(-math.inf) == -math.inf
    for bad in (math.nan, 'x', None):
        with pytest.raises(InvalidOption, match='tau must be a number'):
            check_tau(bad)
    stream = StreamingCascade.from_model(synth_model)
    with pytest.raises(InvalidOption):
        stream.tau = math.nan
    with pytest.raises(InvalidOption):
        Cascade(synth_model, tau=math.nan)
    stream.tau = 0.5
    assert stream.cascade.tau == 0.5 and stream.tau == 0.5


def test_a_frame_keeps_the_tau_it_was_submitted_with(synth_model, frames):
    images, stamps = frames
    stream = StreamingCascade.from_model(synth_model, StreamOptions(tau=1e9, gate=None))
    (request,) = stream.submit(images[0], stamps[0], now=0.0).requests
    stream.tau = -1e9                                   # changed while the frame waits for SIFT
    (decision,) = stream.answer(request.request_id, stream.evaluate(request.cue, request.image), now=0.0).decisions
    assert decision.result.tau == 1e9 and not decision.result.confident
    assert stream.submit(images[1], stamps[1], now=0.0).hypothesis.tau == -1e9


def test_streams_sharing_an_id_counter_never_share_a_request_id(synth_model, frames):
    images, stamps = frames
    ids = itertools.count(1)
    a, b = (StreamingCascade.from_model(synth_model, StreamOptions(tau=np.inf, gate=None), ids=ids) for _ in range(2))
    sent = [r.request_id for i in range(3) for s in (a, b) for r in s.submit(images[i], stamps[i], now=0.0).requests]
    assert sent == [1, 2, 3, 4, 5, 6] and a.holds(1) and b.holds(2) and not a.holds(2)
