"""The streaming cascade without a ROS graph: requests and answers in any order, holding for the gate,
timeouts, an absent peer and its probes, stamps going back, and the synchronous run the offline paths use."""
from __future__ import annotations

import random

import numpy as np
import pytest

from place_recognition.reliability.gate import TemporalGate
from place_recognition.reliability.temporal import TemporalFilter
from place_recognition.runtime.cascade import Cascade
from place_recognition.runtime.streaming import StreamingCascade

GATE = 0.5


@pytest.fixture(scope='module')
def runs(synth_test_frames):
    """Frames in runs of one place (4 alpha, 4 beta, 4 gamma, then the alphas again), 0.2 s apart from 1 s."""
    ordered = [img for _, img in sorted(synth_test_frames, key=lambda f: f[0])]
    images = ordered + ordered[:4]
    return images, [1.0 + 0.2 * i for i in range(len(images))]


def engine(model, tau=1e9, gate=GATE, **kw) -> StreamingCascade:
    return StreamingCascade(Cascade(model, 'moaa', tau), TemporalFilter.from_model(model, 'moaa'), gate, **kw)


def inline(e: StreamingCascade, request):
    """What a SIFT node would answer: the cue evaluated on the frame the request carries."""
    return e.cascade.evaluate(request.cue, request.image)


def key(result) -> tuple:
    return (result.label, tuple(result.cues), tuple(result.flags), round(result.confidence, 12),
            result.filtered['label'], round(result.filtered['posterior'], 12))


def reference(model, images, stamps, tau=1e9, gate=GATE) -> list:
    """The cascade frame by frame as the offline paths ran it before the streaming engine: gate, decide,
    fold into the filter, note with the gate."""
    cascade = Cascade(model, 'moaa', tau)
    filt, g = TemporalFilter.from_model(model, 'moaa'), TemporalGate(gate)
    out = []
    for image, stamp in zip(images, stamps):
        result = cascade.run(image, gate=lambda state, stamp=stamp: g.flag(filt, state, stamp))
        filt.update(result, stamp)
        g.record(result)
        out.append(result)
    return out


def test_the_synchronous_run_equals_the_cascade_gated_frame_by_frame(synth_model, runs):
    images, stamps = runs
    e = engine(synth_model)
    got = [e.run(image, stamp) for image, stamp in zip(images, stamps)]
    want = reference(synth_model, images, stamps)
    assert [key(r) for r in got] == [key(r) for r in want]
    gated = [any(f.startswith('temporal gate') for f in r.flags) for r in got]
    assert any(gated) and not all(gated)                          # the gate stops some frames, not all
    assert e.stats.sift_gated == sum(gated) and e.stats.held == 0 and e.undecided == 0


@pytest.mark.parametrize('seed', [0, 1, 2])
def test_answers_arriving_late_and_in_any_order_give_the_synchronous_decisions(synth_model, runs, seed):
    """Every frame is entered before any reply comes, the replies come in a random order: each decision is
    still the one of the synchronous run (a frame's gate waits for the decisions before it)."""
    images, stamps = runs
    want = [key(r) for r in reference(synth_model, images, stamps)]
    e = engine(synth_model)
    rng = random.Random(seed)
    waiting, released = [], []
    for image, stamp in zip(images, stamps):
        update = e.submit(image, stamp, now=0.0)
        waiting += update.requests
        released += update.decisions
        if waiting and rng.random() < 0.3:                        # now and then one reply gets through
            request = waiting.pop(rng.randrange(len(waiting)))
            step = e.answer(request.request_id, inline(e, request), now=0.0)
            waiting += step.requests
            released += step.decisions
    while waiting:
        request = waiting.pop(rng.randrange(len(waiting)))
        step = e.answer(request.request_id, inline(e, request), now=0.0)
        waiting += step.requests
        released += step.decisions
    assert [d.seq for d in released] == list(range(len(images)))  # in frame order
    assert [key(d.result) for d in released] == want
    assert e.stats.held > 0                                       # some frames did wait for an earlier one


def test_only_a_frame_the_gate_could_stop_is_held_and_its_request_follows_the_earlier_decision(synth_model, runs):
    images, stamps = runs
    e = engine(synth_model)
    first = e.submit(images[0], stamps[0], now=0.0)
    second = e.submit(images[1], stamps[1], now=0.0)
    assert len(first.requests) == 1 and second.requests == [] and second.hypothesis is not None
    assert e.stats.held == 1 and e.pending == 1
    step = e.answer(first.requests[0].request_id, inline(e, first.requests[0]), now=0.0)
    assert [d.seq for d in step.decisions] == [0] + ([1] if not step.requests else [])
    assert len(step.requests) + len(step.decisions) == 2          # frame 1: gated at once, or asked now
    off = engine(synth_model, gate=None)                          # gate off: nothing waits
    assert len(off.submit(images[0], stamps[0], now=0.0).requests) == 1
    assert len(off.submit(images[1], stamps[1], now=0.0).requests) == 1 and off.stats.held == 0


def test_tau_inf_sends_every_informative_frame_even_with_the_gate_on(synth_model, runs):
    images, stamps = runs
    assert any(f.startswith('temporal gate') for r in reference(synth_model, images, stamps) for f in r.flags)
    e = engine(synth_model, tau=np.inf)
    results = [e.run(image, stamp) for image, stamp in zip(images, stamps)]
    assert all(r.cues == ['crfh', 'sift'] for r in results if not r.uninformative)
    assert e.stats.sift_gated == 0 and e.stats.sift_requests == sum(not r.uninformative for r in results)


def test_a_stamp_going_back_restarts_the_filter_and_the_gate(synth_model, runs):
    images, stamps = runs
    e = engine(synth_model)
    for image, stamp in zip(images[:4], stamps[:4]):
        e.run(image, stamp)
    assert e.gate.last_check is not None and e.gate.last_place == 'alpha'
    submitted = e.submit(images[4], 0.5, now=0.0)                 # before the last stamp: a replayed bag
    assert e.stats.filter_restarts == 1 and len(submitted.requests) == 1
    decisions = e.expire(10.0).decisions                          # its SIFT reply never comes
    assert decisions[0].restarted_after == pytest.approx(stamps[3])
    assert (e.gate.last_check, e.gate.last_place) == (0.5, None)  # the gate forgot the place SIFT said before
    fresh = engine(synth_model)
    fresh.submit(images[4], 0.5, now=0.0)
    assert key(decisions[0].result) == key(fresh.expire(10.0).decisions[0].result)   # as if the stream began there


def test_timeouts_in_a_row_make_the_peer_absent_and_a_probe_reply_brings_it_back(synth_model, runs):
    images, stamps = runs
    e = engine(synth_model, gate=None, timeout=0.4, absent_after=3, probe_period=2.0)
    now = 0.0
    for i in range(3):                                            # three requests nobody answers
        assert len(e.submit(images[i], stamps[i], now=now).requests) == 1
        now += 0.5
        timed_out = e.expire(now)
        assert [d.result.flags[-1] for d in timed_out.decisions] == ['sift: timeout']
    assert timed_out.absent and e.absent
    # absent: an unsure frame is decided at once, flagged, with a probe every probe_period seconds
    probe = e.submit(images[3], stamps[3], now=now + 2.0)
    assert [d.result.flags for d in probe.decisions] == [['sift: absent']]
    assert len(probe.requests) == 1 and probe.requests[0].probe
    quiet = e.submit(images[4], stamps[4], now=now + 2.5)
    assert quiet.requests == [] and quiet.decisions[0].result.flags == ['sift: absent']
    assert e.stats.sift_absent == 2 and e.stats.sift_probes == 1
    back = e.answer(probe.requests[0].request_id, inline(e, probe.requests[0]), now=now + 2.6)
    assert back.back and not e.absent and back.decisions == []    # the probe's frame was decided already
    asked = e.submit(images[5], stamps[5], now=now + 2.7)
    assert len(asked.requests) == 1 and not asked.requests[0].probe


def test_a_late_reply_to_a_probe_ends_the_absence_of_a_peer_slower_than_the_timeout(synth_model, runs):
    images, stamps = runs
    e = engine(synth_model, gate=None, timeout=0.4, absent_after=1, probe_period=2.0)
    e.submit(images[0], stamps[0], now=0.0)
    e.expire(0.5)
    assert e.absent
    probe = e.submit(images[1], stamps[1], now=2.5).requests[0]
    assert probe.probe
    e.expire(3.0)                                                 # the probe times out too
    late = e.answer(probe.request_id, inline(e, probe), now=3.2)  # and its answer comes after all
    assert late.late and late.back and not e.absent and e.stats.sift_late_replies == 1
    asked = e.submit(images[2], stamps[2], now=3.3)
    assert len(asked.requests) == 1 and not asked.requests[0].probe


def test_a_confident_frame_behind_an_absent_peer_is_released_at_once(synth_model, runs, synth_test_frames):
    images, stamps = runs
    e = engine(synth_model, gate=None, timeout=0.4, absent_after=1)
    e.submit(images[0], stamps[0], now=0.0)
    e.expire(1.0)
    assert e.absent
    e.tau = -1e9                                                  # a confident frame
    confident = e.submit(images[1], stamps[1], now=1.0)
    e.tau = 1e9
    unsure = e.submit(images[2], stamps[2], now=1.0)
    assert [d.seq for d in confident.decisions + unsure.decisions] == [1, 2] and e.undecided == 0


def test_unreachable_peer_full_pending_late_and_bad_replies_are_flagged_and_counted(synth_model, runs):
    images, stamps = runs
    reachable = [False]
    e = engine(synth_model, gate=None, max_pending=1, reachable=lambda: reachable[0])
    assert e.submit(images[0], stamps[0], now=0.0).decisions[0].result.flags == ['sift: no SIFT node']
    reachable[0] = True
    asked = e.submit(images[1], stamps[1], now=0.0).requests[0]
    assert e.submit(images[2], stamps[2], now=0.0).requests == []  # max_pending 1: decided, released after 1
    wrong = inline(e, asked)
    wrong.cue = 'crfh'                                            # the output of another cue
    step = e.answer(asked.request_id, wrong, now=0.0)
    assert step.bad_reply and step.decisions[0].result.flags[0].startswith('sift: bad reply (')
    assert step.decisions[1].result.flags == ['sift: overloaded'] and step.decisions[0].result.cues == ['crfh']
    assert e.answer(asked.request_id, inline(e, asked)).late
    s = e.stats
    assert (s.sift_unavailable, s.sift_overloaded, s.sift_replies, s.sift_late_replies) == (1, 1, 1, 1)
    failed = e.submit(images[3], stamps[3], now=0.0).requests[0]
    done = e.answer(failed.request_id, failure='sift: overloaded', overloaded=True)
    assert done.decisions[0].result.flags == ['sift: overloaded'] and e.stats.sift_overloaded == 2
