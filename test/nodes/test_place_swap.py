"""The place node's model slots without a ROS graph: a swap takes the running stream's tau, gate and timeout,
keeps request ids apart, and releases the new model's decisions only after the old one's."""
from __future__ import annotations

import numpy as np
import pytest

from place_recognition.nodes.place_swap import ModelSlots, usable
from place_recognition.runtime.streaming import StreamingCascade


def slots_of(model) -> ModelSlots:
    return ModelSlots(model, '/models/a', '', lambda m, options, **engine: StreamingCascade.from_model(
        m, options, **engine))


def test_a_swap_keeps_the_running_settings_and_the_order_of_decisions(synth_model, synth_test_frames):
    images = [img for _, img in synth_test_frames[:3]]
    slots = slots_of(synth_model)
    old = slots.current
    old.stream.tau, old.stream.timeout = np.inf, 7.0        # every frame asks SIFT
    old.stream.gate.threshold = 0.9
    (request,) = old.stream.submit(images[0], 1.0, now=0.0).requests
    slots.offer('b', '/models/b', synth_model, 0.5)
    assert slots.switch_due
    value, replaced = slots.switch()
    new = slots.current
    assert (value, replaced, new.path) == ('b', old, '/models/b') and slots.retiring == [old]
    assert (new.stream.tau, new.stream.timeout, new.stream.gate.threshold) == (np.inf, 7.0, 0.9)
    assert slots.swap.done == 1 and slots.swap.load_s == 0.5 and not slots.switch_due
    update = new.stream.submit(images[1], 1.2, now=0.0)
    (second,) = update.requests
    assert second.request_id == request.request_id + 1 and slots.owner(second.request_id) is new
    assert slots.owner(request.request_id) is old
    slots.took_frame(5)
    assert slots.swap.first_frame == 5
    done = new.stream.answer(second.request_id, new.stream.evaluate(second.cue, second.image), now=0.0)
    assert slots.in_order(done.decisions, new) == []          # waits behind the frame the old model holds
    step = old.stream.answer(request.request_id, old.stream.evaluate(request.cue, request.image), now=0.0)
    released = slots.in_order(step.decisions, old)
    assert [d.stamp for d in released] == [1.0, 1.2] and slots.retiring == []
    assert slots.counts()['decisions'] == 2 and slots.counts()['sift_requests'] == 2


def test_a_model_the_node_cannot_switch_to_is_refused_in_the_loader(synth_model):
    assert usable(synth_model, '', remote=True) is synth_model
    with pytest.raises(ValueError, match="method 'best'"):
        usable(synth_model, 'best', remote=True)
    with pytest.raises(ValueError, match='restart the node'):       # a SIFT model on a node without SIFT topics
        usable(synth_model, '', remote=False)


def test_a_swap_takes_the_new_models_tau_and_gate_where_told(synth_model, synth_test_frames):
    """What the node asks for the parameters the user never set: the new model's own tau and gate (as its
    fresh stream has them), the running timeout all the same."""
    slots = slots_of(synth_model)
    fresh = StreamingCascade.from_model(synth_model)
    slots.current.stream.tau, slots.current.stream.timeout = 0.9, 7.0
    slots.current.stream.gate.threshold = 0.4
    slots.offer('b', '/models/b', synth_model, 0.5)
    slots.switch(from_model=('tau', 'gate'))
    new = slots.current.stream
    assert (new.tau, new.gate.threshold, new.timeout) == (fresh.tau, fresh.gate.threshold, 7.0)
    slots.offer('c', '/models/c', synth_model, 0.5)
    slots.switch(from_model=('gate',))
    assert (slots.current.stream.tau, slots.current.stream.gate.threshold) == (fresh.tau, fresh.gate.threshold)
    with pytest.raises(ValueError, match='tau and gate only'):
        slots.offer('d', '/models/d', synth_model, 0.5) or slots.switch(from_model=('timeout',))
