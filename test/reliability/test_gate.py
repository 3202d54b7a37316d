"""The temporal gate: the filter's prior, the gate's rule and check interval, the gated sequence and its choice."""
from __future__ import annotations

import numpy as np
import pytest

from place_recognition.cues.output import CueOutput
from place_recognition.reliability.calibration import Calibration
from place_recognition.reliability.gate import GATE_GRID, TemporalGate, check_gate, choose_gate, decided_rate, run_gated
from place_recognition.reliability.novelty import OpenDecisions
from place_recognition.reliability.temporal import EvidenceModel, TemporalFilter, fit_transitions
from place_recognition.runtime.cascade import CascadeState
from place_recognition.svm.multiclass import METHODS, decide

PLACES = ['hall', 'kitchen', 'office']
FPS = 5.0


def _filter() -> TemporalFilter:
    """Trained on hall -> kitchen -> office, 20 s each at 5 fps."""
    labels = [p for p in PLACES for _ in range(100)]
    t = fit_transitions(labels, np.arange(len(labels)) / FPS, PLACES)
    e = EvidenceModel({m: [1.5, 1.5] for m in METHODS}, {'crfh': 0.01, 'crfh+sift': 0.01}, 0.5)
    return TemporalFilter(t, e, 'oaa')


def _decisions(best, used: int, gap: float, novelty=None, uninformative=None) -> OpenDecisions:
    """n frames decided `best` (place indices), every other place `gap` behind."""
    best = np.asarray(best, np.int64)
    n, m = len(best), len(PLACES)
    gaps = np.full((n, m), gap)
    gaps[np.arange(n), best] = 0.0
    nov = np.zeros(n) if novelty is None else np.asarray(novelty, float)
    bad = np.zeros(n, bool) if uninformative is None else np.asarray(uninformative, bool)
    order = np.argsort(np.where(gaps == 0, -1.0, gaps), axis=1, kind='stable')
    return OpenDecisions(best, np.full(n, gap), gaps, np.full(n, used), nov, (nov > 1) | bad, bad, np.zeros(n, bool),
                         np.zeros(n, bool), ['crfh' if used == 1 else 'crfh+sift'] * n, order)


# --------------------------------------------------------------------------- the prior
def test_predict_is_the_prior_update_folds_the_frame_into():
    f = _filter()
    for i in range(8):
        f.update_values(np.array([0.0, 1.0, 1.0]), 1, False, False, 'crfh', i / FPS)
    belief, last = f.belief.copy(), f.last_stamp
    prior = f.predict(2.0)
    assert f.last_stamp == last and np.array_equal(f.belief, belief)          # predicting changes nothing
    np.testing.assert_allclose(prior, belief @ f.transitions.matrix(2.0 - last))
    gaps = np.array([1.0, 0.0, 2.0])
    like = f.evidence.likelihoods('oaa', gaps, 2, False, False, 'crfh+sift')
    f.update_values(gaps, 2, False, False, 'crfh+sift', 2.0)
    np.testing.assert_allclose(f.belief, prior * like / np.sum(prior * like))
    assert f.predict(1.0)[-1] == 0.5 and f.predict(1.0)[0] == pytest.approx(0.5 / 3)   # back in time: the start


def test_check_gate():
    assert check_gate(None) is None and check_gate(0.9) == 0.9 and check_gate(1) == 1.0
    for bad in (0, 1.5, -0.1, float('nan'), 'x', True):
        with pytest.raises(ValueError, match='temporal gate'):
            check_gate(bad)


# --------------------------------------------------------------------------- the rule
def test_gate_needs_a_recent_check_that_agrees_and_a_prior_at_the_threshold():
    g = TemporalGate(0.9, check_sec=2.0)
    assert not g.allows(0.99, 'hall', 0.0) and g.last_check == 0.0   # never checked: this frame is the check
    assert not g.allows(0.99, 'hall', 0.1)                           # ... and nothing recorded from it yet
    g.record(_result('hall', ['crfh', 'sift']))
    g.last_check = 0.0
    assert g.allows(0.99, 'hall', 0.2) and g.allows(0.9, 'hall', 1.99)
    assert g.last_check == 0.0                                        # gated frames are not checks
    assert not g.allows(0.89, 'hall', 1.0) and g.last_check == 1.0    # below the threshold: checked
    assert g.allows(0.95, 'hall', 2.99)
    assert not g.allows(0.99, 'hall', 3.0) and g.last_check == 3.0    # 2 s since the last check: checked anyway
    assert not g.allows(0.99, 'hall', 2.5) and g.last_check == 2.5    # a stamp going back: checked
    assert not g.allows(0.99, 'kitchen', 2.6)                         # the last check said hall
    g.record(_result('kitchen', ['crfh']))                            # one cue: not a check, changes nothing
    assert g.last_place == 'hall'
    g.record(_result('unknown', ['crfh', 'sift'], unknown=True))
    assert g.last_place is None and not g.allows(0.99, 'hall', 2.7)
    g.reset()
    assert g.last_check is None and g.last_place is None
    off = TemporalGate(None)
    off.record(_result('hall', ['crfh', 'sift']))
    assert not any(off.allows(1.0, 'hall', t) for t in (0.0, 0.1, 0.2))
    with pytest.raises(ValueError):
        TemporalGate(0.9, check_sec=0)


def _result(label: str, cues, unknown: bool = False):
    from place_recognition.runtime.cascade import Classification
    return Classification(label=label, confidence=0.1, confident=False, ranking=[], cues=list(cues), method='oaa',
                          tau=0.5, unknown=unknown)


def _state(best: int, n_outputs: int = 1, exceeded: bool = False, uninformative: bool = False) -> CascadeState:
    v = np.full((1, len(PLACES)), -1.0)
    v[0, best] = 0.2
    out = CueOutput('crfh', v[0], np.zeros(3))
    return CascadeState([out] * n_outputs, v, decide('oaa', v), [], uninformative, None, None, None, exceeded)


def test_flag_on_cascade_states():
    f = _filter()
    for i in range(10):
        f.update_values(np.array([0.0, 2.0, 2.0]), 2, False, False, 'crfh+sift', i / FPS)
    assert f.predict(2.0)[0] > 0.95
    g = TemporalGate(0.95)
    assert g.flag(f, _state(0), 1.8) is None                  # the first frame asked is a check
    g.record(_result('hall', ['crfh', 'sift']))
    flag = g.flag(f, _state(0), 2.0)
    assert flag == 'temporal gate: prior >= 0.95'
    assert g.flag(f, _state(1), 2.2) is None                  # the first cue says another place: checked
    assert g.flag(f, _state(0, exceeded=True), 2.4) is None   # novel: both cues must see it
    assert g.flag(f, _state(0, uninformative=True), 2.6) is None
    assert g.flag(f, _state(0, n_outputs=2), 2.8) is None     # past the first cue: nothing to gate
    assert g.flag(None, _state(0), 3.0) is None               # no filter (a model without temporal calibration)
    assert TemporalGate(None).flag(f, _state(0), 3.2) is None


# --------------------------------------------------------------------------- a synthetic drive
def _drive(first_after_change: int):
    """30 frames in the hall, then 30 in the kitchen, 5 fps. The two cues together are always right and
    unsure of the first cue; the first cue decides hall and then `first_after_change`."""
    truth = np.r_[np.zeros(30, np.int64), np.ones(30, np.int64)]
    plain = _decisions(truth, 2, 2.0)
    first = _decisions(np.r_[np.zeros(30, np.int64), np.full(30, first_after_change)], 1, 0.5)
    return truth, plain, first, np.arange(60) / FPS


def test_without_a_gate_the_run_is_the_plain_cascade_filtered():
    truth, plain, first, times = _drive(1)
    run = run_gated(_filter(), plain, first, times, None)
    assert not run.gated.any() and np.array_equal(run.decisions.best, plain.best)
    assert np.array_equal(run.decisions.used, plain.used)
    f = _filter()
    expected = [f.update_values(plain.gaps[i], 2, False, False, 'crfh+sift', times[i])[0] for i in range(60)]
    assert run.states.tolist() == expected


def test_the_gate_skips_frames_the_prior_backs_and_checks_every_two_seconds():
    truth, plain, first, times = _drive(1)                   # the first cue is right throughout
    run = run_gated(_filter(), plain, first, times, 0.9)
    assert decided_rate(run.decisions, truth, 3) == 1.0
    gated = run.gated
    assert gated.sum() > 30 and not gated[0]                 # most frames skip SIFT; the first is a check
    assert np.array_equal(run.decisions.used, np.where(gated, 1, 2))
    checks = times[~gated]
    stretches = np.diff(checks)
    assert stretches.max() <= 2.0 + 1e-9                     # at least one check every 2 s
    assert not gated[30]                                     # the change: the first cue disagrees with the prior
    # every gated frame: the first cue's place had at least the gate's prior
    f = _filter()
    for i in range(60):
        if gated[i]:
            assert f.predict(times[i])[first.best[i]] >= 0.9
        d = first if gated[i] else plain
        f.update_values(d.gaps[i], int(d.used[i]), False, False, d.novelty_cues[i], times[i])


def test_a_gated_frame_leaves_its_first_cue_novelty_out_of_the_recent_mean():
    truth, plain, first, times = _drive(1)
    plain.novelty[:] = 0.4          # both cues: every frame a little novel
    first.novelty[:] = -0.3         # the first cue alone reads the same frames as familiar
    f = _filter()
    run = run_gated(f, plain, first, times, 0.9)
    assert run.gated.sum() > 30                                    # the gate works as before
    assert f.recent_novelty == pytest.approx(0.4)                  # only the frames both cues decided count
    # online: a frame flagged by the gate leaves its novelty out the same way
    from place_recognition.reliability.gate import FLAG_PREFIX
    g = _filter()
    for i in range(5):
        c = _result('hall', ['crfh', 'sift'])
        c.novelty, c.novelty_cues = 0.4, 'crfh+sift'
        g.update(c, i / FPS)
    gated = _result('hall', ['crfh'])
    gated.novelty, gated.novelty_cues, gated.flags = -0.3, 'crfh', [f'{FLAG_PREFIX}: prior >= 0.9']
    g.update(gated, 1.0)
    assert g.recent_novelty == pytest.approx(0.4)
    gated.flags = []
    g.update(gated, 1.2)                                           # the same frame decided by CRFH as confident
    assert g.recent_novelty == pytest.approx((5 * 0.4 - 0.3) / 6)


def test_a_look_alike_place_cannot_lock_the_gate():
    """After the change the first cue keeps saying hall: gated frames are wrong until the next check,
    which corrects the belief; without checks the mistake would last for the whole kitchen."""
    truth, plain, first, times = _drive(0)
    run = run_gated(_filter(), plain, first, times, 0.9)
    wrong = np.flatnonzero(run.decisions.best[30:] != 1)
    assert 1 <= len(wrong) <= 10                             # at most 2 s of frames at 5 fps ...
    assert np.array_equal(wrong, np.arange(len(wrong)))      # ... right after the change, up to the first check
    check = 30 + len(wrong)
    assert not run.gated[check:].any()                       # the check said kitchen: the first cue disagrees
    assert run.states[-1] == 1
    locked = run_gated(_filter(), plain, first, times, 0.9, check_sec=1e9)
    assert np.all(locked.decisions.best[30:] == 0)           # never checked: every kitchen frame wrong


def test_novel_and_uninformative_frames_are_never_gated():
    truth, plain, first, times = _drive(1)
    novelty = np.zeros(60)
    novelty[10:15] = 3.0
    first = _decisions(first.best, 1, 0.5, novelty=novelty)
    bad = np.zeros(60, bool)
    bad[20:23] = True
    plain = _decisions(truth, 2, 2.0, uninformative=bad)
    plain.used[20:23] = 1                                    # an uninformative frame gets no further cue
    run = run_gated(_filter(), plain, first, times, 0.8)
    assert not run.gated[10:15].any() and not run.gated[20:23].any()
    assert run.gated.any()


def test_a_frame_its_first_cue_sends_on_is_never_gated_whatever_its_novelty_reads():
    """Where the first cue's threshold is a send threshold (at its median for a send rate of 0.5) the novelty is
    reported in units of the (1 - rate) quantile, so a frame sent on can read below 1: the first cue's own
    decision (unknown: beyond its threshold) is what keeps it from the gate, as the online gate's `exceeded`."""
    truth, plain, first, times = _drive(1)
    first = _decisions(first.best, 1, 0.5, novelty=np.full(60, 0.4))
    first.unknown[10:15] = True                              # beyond the send threshold, novelty 0.4
    run = run_gated(_filter(), _decisions(truth, 2, 2.0), first, times, 0.8)
    assert not run.gated[10:15].any() and run.gated.any()


def test_choose_gate_takes_the_fewest_second_cues_within_half_a_point():
    truth, plain, first, times = _drive(1)
    gate, facts = choose_gate(_filter, plain, first, times, truth, 3)
    rows = {r['gate']: r for r in facts['grid']}
    assert sorted(rows) == sorted(GATE_GRID) and gate in rows
    assert facts['holdout_second_cue_fraction_without'] == 1.0 and facts['chosen'] == gate
    fewest = min(r['second_cue_fraction'] for r in rows.values())
    assert rows[gate]['second_cue_fraction'] == fewest
    assert gate == max(g for g, r in rows.items() if r['second_cue_fraction'] == fewest)   # ties: the safer gate
    # a look-alike place: every gate costs more than half a point, so there is none
    truth, plain, first, times = _drive(0)
    gate, facts = choose_gate(_filter, plain, first, times, truth, 3)
    assert gate is None and facts['chosen'] is None
    assert all(r['avg_class_rate'] < facts['holdout_avg_class_rate_without'] - 0.005 or r['second_cue_fraction'] == 1.0
               for r in facts['grid'])                         # a gate that never gates saves nothing


# --------------------------------------------------------------------------- the model's gate
def test_the_gate_is_stored_with_the_calibration_and_old_models_have_none(synth_model):
    cal = synth_model.calibration
    assert set(cal.gate) == set(METHODS)
    assert all(g is None or 0 < g <= 1 for g in cal.gate.values())
    facts = synth_model.training['calibration']['gate']
    assert all(facts[m]['chosen'] == cal.gate[m] for m in METHODS)
    doc = cal.to_dict()
    again = Calibration.from_dict(doc, synth_model.places, synth_model.cue_names)
    assert again.gate == cal.gate
    del doc['temporal']['gate']                               # saved before the gate existed: off
    assert Calibration.from_dict(doc, synth_model.places, synth_model.cue_names).gate == {m: None for m in METHODS}
    doc['temporal']['gate'] = {'moaa': 2.0}
    with pytest.raises(ValueError, match='temporal gate'):
        Calibration.from_dict(doc, synth_model.places, synth_model.cue_names)


def test_cascade_run_stops_where_the_gate_says(synth_model, synth_test_frames):
    from place_recognition.runtime.cascade import Cascade
    runner = Cascade(synth_model, 'moaa', np.inf)             # every frame wants SIFT
    image = synth_test_frames[0][1]
    asked = []

    def gate(state):
        asked.append(len(state.outputs))
        return 'temporal gate: test'
    gated = runner.run(image, gate=gate)
    assert asked == [1] and gated.cues == ['crfh'] and 'temporal gate: test' in gated.flags
    assert not gated.confident
    assert runner.run(image, gate=lambda state: None).cues == ['crfh', 'sift']
    assert runner.run(image).cues == ['crfh', 'sift']
