"""The temporal filter: transitions from a training sequence, likelihoods, and the online filter."""
from __future__ import annotations

import json

import numpy as np
import pytest

from place_recognition.reliability.novelty import UNKNOWN
from place_recognition.reliability.temporal import (
    RELIABLE_DWELL_SEC,
    RELIABLE_FAMILIAR_NOVELTY,
    RELIABLE_FAMILIAR_SEC,
    RELIABLE_QUIET_SEC,
    EvidenceModel,
    TemporalFilter,
    TransitionModel,
    fit_beta,
    fit_transitions,
    sequence_times,
    softmax_gaps,
)
from place_recognition.runtime.cascade import Classification
from place_recognition.svm.multiclass import METHODS
from place_recognition.util.checks import FPS_MAX, FPS_MIN, check_fps

PLACES = ['hall', 'kitchen', 'office']


# --------------------------------------------------------------------------- transitions
def test_fit_transitions_by_hand():
    # 1 s per frame: hall 4 s, kitchen 2 s, hall 2 s, office 2 s. Runs: 4 (mean 2.5 s).
    labels = ['hall'] * 4 + ['kitchen'] * 2 + ['hall'] * 2 + ['office'] * 2
    t = fit_transitions(labels, np.arange(10.0), PLACES, smoothing=0.5)
    assert t.states == PLACES + [UNKNOWN]
    assert t.facts['mean_run_sec'] == 2.5
    assert t.facts['transitions_seen'] == {'hall->kitchen': 1, 'kitchen->hall': 1, 'hall->office': 1}
    # rate = (exits + 1) / (seconds + mean run): hall (2 + 1) / (6 + 2.5), kitchen 2 / 4.5, office 1 / 4.5
    np.testing.assert_allclose(t.rates, [3 / 8.5, 2 / 4.5, 1 / 4.5, 1 / 2.5])
    # jumps ∝ counts + 0.5 over the other states, unknown included
    np.testing.assert_allclose(t.jump[0], np.array([0, 1.5, 1.5, 0.5]) / 3.5)
    np.testing.assert_allclose(t.jump[1], np.array([1.5, 0, 0.5, 0.5]) / 2.5)
    np.testing.assert_allclose(t.jump[2], np.array([0.5, 0.5, 0, 0.5]) / 1.5)
    np.testing.assert_allclose(t.jump[3], [1 / 3, 1 / 3, 1 / 3, 0])


def test_a_transition_never_seen_stays_possible():
    t = fit_transitions(['hall'] * 5 + ['kitchen'] * 5, np.arange(10.0), PLACES)
    p = t.matrix(1.0)
    assert p[1, 2] > 0 and p[0, 2] > 0 and p[2, 0] > 0 and p[0, 3] > 0      # kitchen->office etc. never seen
    assert p[0, 1] > p[0, 2]                                                 # the seen one is likelier


def test_transition_matrix_is_a_semigroup_in_time():
    t = fit_transitions(['hall'] * 3 + ['kitchen'] * 6 + ['office'] * 4, np.arange(13.0) / 5, PLACES)
    np.testing.assert_allclose(t.matrix(0.0), np.eye(4), atol=1e-12)
    np.testing.assert_allclose(t.matrix(0.2).sum(axis=1), 1.0)
    # five steps at 5 fps are one second: the frame rate does not change the dynamics
    np.testing.assert_allclose(np.linalg.matrix_power(t.matrix(0.2), 5), t.matrix(1.0), atol=1e-9)
    np.testing.assert_allclose(np.linalg.matrix_power(t.matrix(1 / 30), 30), t.matrix(1.0), atol=1e-6)
    long = t.matrix(1e4)
    np.testing.assert_allclose(long, np.repeat(long[:1], 4, axis=0), atol=1e-6)   # forgets where it was


def test_fit_transitions_checks_its_input():
    with pytest.raises(ValueError, match='not a place'):
        fit_transitions(['hall', 'garage'], np.arange(2.0), PLACES)
    with pytest.raises(ValueError, match='one time per label'):
        fit_transitions(['hall'], np.arange(2.0), PLACES)


def test_sequence_times():
    np.testing.assert_allclose(sequence_times(3, None, 5.0), [0, 0.2, 0.4])
    np.testing.assert_allclose(sequence_times(3, None, 5.0, step=5), [0, 1, 2])
    np.testing.assert_allclose(sequence_times(2, [3.5, 3.7], 5.0), [3.5, 3.7])
    with pytest.raises(ValueError, match='positive'):
        sequence_times(2, None, 0.0)


def test_transition_model_round_trip_and_checks():
    t = fit_transitions(['hall'] * 3 + ['office'] * 3, np.arange(6.0), PLACES)
    again = TransitionModel.from_dict(json.loads(json.dumps(t.to_dict())), PLACES)
    np.testing.assert_allclose(again.rates, t.rates)
    np.testing.assert_allclose(again.jump, t.jump)
    with pytest.raises(ValueError, match='do not match'):
        TransitionModel.from_dict(t.to_dict(), ['hall', 'office'])
    bad = t.to_dict()
    bad['jump'][0][0] = 0.5
    with pytest.raises(ValueError, match='jump'):
        TransitionModel.from_dict(bad, PLACES)


# --------------------------------------------------------------------------- likelihoods
def test_fit_beta_recovers_the_temperature_of_its_data():
    rng = np.random.default_rng(0)
    gaps = rng.uniform(0, 2, (4000, 3))
    gaps -= gaps.min(axis=1, keepdims=True)
    q = softmax_gaps(gaps, 2.5)
    y = np.array([rng.choice(3, p=row) for row in q])
    assert fit_beta(gaps, y) == pytest.approx(2.5, rel=0.1)


def test_evidence_model():
    e = EvidenceModel({m: [2.0, 1.0] for m in METHODS}, {'crfh': 0.02, 'crfh+sift': 0.01}, 0.5)
    gaps = np.array([0.0, 1.0, 3.0])
    like = e.likelihoods('oaa', gaps, 1, False, None, None)
    np.testing.assert_allclose(like[:3], 3 * softmax_gaps(gaps[None], 2.0)[0])
    assert like[3] == 1.0
    np.testing.assert_allclose(e.likelihoods('oaa', gaps, 1, True, True, 'crfh'), np.ones(4))   # uninformative
    novel = e.likelihoods('oaa', gaps, 2, False, True, 'crfh+sift')
    np.testing.assert_allclose(novel, np.r_[3 * softmax_gaps(gaps[None], 1.0)[0] * 0.01, 0.5])
    typical = e.likelihoods('oaa', gaps, 2, False, False, 'crfh+sift')
    np.testing.assert_allclose(typical, np.r_[3 * softmax_gaps(gaps[None], 1.0)[0] * 0.99, 0.5])
    again = EvidenceModel.from_dict(json.loads(json.dumps(e.to_dict())), 2)
    assert again == e
    with pytest.raises(ValueError, match='2 betas'):
        EvidenceModel.from_dict({**e.to_dict(), 'beta': {m: [1.0] for m in METHODS}}, 2)


# --------------------------------------------------------------------------- the filter on a synthetic sequence
def _filter():
    """hall -> kitchen -> office, 10 s each, at 5 fps (the training drive)."""
    labels = ['hall'] * 50 + ['kitchen'] * 50 + ['office'] * 50
    t = fit_transitions(labels, np.arange(150) / 5.0, PLACES)
    e = EvidenceModel({m: [1.5, 1.5] for m in METHODS}, {'crfh': 0.01, 'crfh+sift': 0.01}, 0.5)
    return TemporalFilter(t, e, 'oaa')


def _frame(best: str, gap: float = 1.0, novelty: float | None = 0.0, uninformative: bool = False,
           cues=('crfh',)) -> Classification:
    ranking = [(best, 0.0)] + [(p, gap) for p in PLACES if p != best]
    return Classification(label=best, confidence=gap, confident=True, ranking=ranking, cues=list(cues),
                          method='oaa', tau=0.5, uninformative=uninformative, novelty=novelty,
                          novelty_cues='+'.join(cues))


def test_filter_corrects_isolated_errors_and_follows_a_real_change():
    # truth: 40 frames hall, then 40 frames kitchen; per-frame errors at 10, 25, 26 and 55.
    truth = ['hall'] * 40 + ['kitchen'] * 40
    raw = list(truth)
    for i, wrong in ((10, 'office'), (25, 'kitchen'), (26, 'kitchen'), (55, 'office')):
        raw[i] = wrong
    f = _filter()
    out = [f.update(_frame(p), i / 5.0) for i, p in enumerate(raw)]
    labels = [o.label for o in out]
    assert labels[:40] == ['hall'] * 40          # the isolated errors are smoothed away
    first = labels.index('kitchen', 30)
    assert 40 <= first <= 43                     # the real change is followed within 3 frames
    assert labels[first:] == ['kitchen'] * (80 - first)
    assert all(0 < o.posterior <= 1 for o in out)
    assert sum(a != b for a, b in zip(labels, labels[1:])) == 1


def test_filter_records_its_answer_in_the_classification_json():
    f = _filter()
    c = _frame('hall')
    out = f.update(c, 0.0)
    assert c.filtered == {'label': out.label, 'posterior': out.posterior, 'unknown': out.label == UNKNOWN}
    assert c.to_dict()['filtered'] == c.filtered
    assert set(out.probabilities) == set(PLACES + [UNKNOWN])
    assert sum(out.probabilities.values()) == pytest.approx(1.0)


def test_filter_moves_to_unknown_on_novel_frames_and_back():
    f = _filter()
    for i in range(20):
        f.update(_frame('hall'), i / 5.0)
    labels = [f.update(_frame('kitchen', novelty=3.0, cues=('crfh', 'sift')), (20 + i) / 5.0).label
              for i in range(20)]
    assert labels[0] == 'hall' and labels[-1] == UNKNOWN      # not after one novel frame, but after a few
    back = [f.update(_frame('hall'), (40 + i) / 5.0).label for i in range(20)]
    assert back[-1] == 'hall'


def test_uninformative_frames_carry_no_evidence():
    f = _filter()
    for i in range(20):
        f.update(_frame('kitchen'), i / 5.0)
    before = f.belief.copy()
    out = f.update(_frame('office', gap=5.0, uninformative=True), 20 / 5.0)
    assert out.label == 'kitchen'
    np.testing.assert_allclose(f.belief, before @ f.transitions.matrix(0.2))     # only time passed


def test_filter_does_not_depend_on_the_frame_rate():
    """Between evidence, the belief moves with elapsed time, not with the number of frames: a second of
    uninformative frames at 30 fps leaves the same belief as a second of them at 5 fps."""
    a, b = _filter(), _filter()
    for f in (a, b):
        for i in range(10):
            f.update(_frame('kitchen'), i / 5.0)
    for k in range(1, 6):
        a.update(_frame('hall', uninformative=True), 1.8 + k / 5.0)
    for k in range(1, 31):
        b.update(_frame('hall', uninformative=True), 1.8 + k / 30.0)
    np.testing.assert_allclose(a.belief, b.belief, atol=1e-6)


def test_reset_and_a_stamp_going_back_restart_the_filter():
    f = _filter()
    for i in range(10):
        f.update(_frame('office'), i / 5.0)
    assert f.update(_frame('office'), 3.0).label == 'office'
    out = f.update(_frame('hall'), 1.0)                 # bag replayed: stamps went back
    assert out.label == 'hall' and f.last_stamp == 1.0  # the ten office frames are forgotten
    f.reset()
    assert f.last_stamp is None and f.belief[-1] == 0.5


def test_filter_of_a_trained_model(synth_model, synth_test_frames):
    from place_recognition.runtime.cascade import Cascade
    f = TemporalFilter.from_model(synth_model)
    runner = Cascade(synth_model)
    frames = [img for p, img in synth_test_frames if p == 1]
    labels = [f.update(runner.run(img), i / 5.0).label for i, img in enumerate(frames)]
    assert labels[-1] == 'beta'
    transitions = synth_model.calibration.transitions
    assert transitions.states == synth_model.places + [UNKNOWN]
    assert synth_model.training['calibration']['temporal']['transitions_seen'] == {'alpha->beta': 1, 'beta->gamma': 1}


def test_a_model_without_temporal_calibration_is_refused(synth_model):
    from dataclasses import replace

    from place_recognition.reliability.calibration import Calibration
    bare = replace(synth_model, calibration=Calibration())
    with pytest.raises(ValueError, match='no temporal calibration'):
        TemporalFilter.from_model(bare)


# --------------------------------------------------------------------------- frame rates and huge gaps
@pytest.mark.parametrize('fps', [1e-20, 0.0, -5.0, 1e-4, 2e4, float('inf'), float('nan'), 'x', None])
def test_frame_rates_outside_the_bounds_are_refused(fps):
    with pytest.raises(ValueError, match='positive number of frames per second') as info:
        check_fps(fps, '--fps')
    assert str(info.value).startswith('--fps ') and '\n' not in str(info.value)
    with pytest.raises(ValueError):
        sequence_times(3, None, fps)


def test_frame_rates_inside_the_bounds_are_accepted():
    assert (FPS_MIN, FPS_MAX) == (1e-3, 1e4)
    for fps in (FPS_MIN, 5, 30.0, FPS_MAX):
        assert check_fps(fps) == float(fps)


def test_training_options_and_calibration_refuse_a_frame_rate_out_of_bounds():
    from place_recognition.reliability.calibration import Calibration
    from place_recognition.training.train import TrainingOptions
    with pytest.raises(ValueError, match='frames per second'):
        TrainingOptions(fps=1e-20)          # before any work, not after extracting every frame
    with pytest.raises(ValueError, match='calibration fps'):
        Calibration.from_dict({'fps': 1e-20}, PLACES, ['crfh'])


@pytest.mark.filterwarnings('error::RuntimeWarning')
@pytest.mark.parametrize('dt', [1e4, 1e7, 1e20, 1e300, float('inf')])
def test_a_huge_gap_gives_the_stationary_distribution(dt):
    """expm of a huge Q dt overflowed into NaN; now any gap gives a stochastic matrix, a huge one the
    stationary distribution (pi Q = 0) in every row."""
    t = fit_transitions(['hall'] * 3 + ['kitchen'] * 6 + ['office'] * 4, np.arange(13.0) / 5, PLACES)
    q = t.generator()
    a = np.vstack([q.T, np.ones(len(q))])
    pi = np.linalg.lstsq(a, np.r_[np.zeros(len(q)), 1.0], rcond=None)[0]
    m = t.matrix(dt)
    assert np.all(np.isfinite(m)) and np.all(m >= 0)
    np.testing.assert_allclose(m.sum(axis=1), 1.0)
    np.testing.assert_allclose(m, np.repeat(pi[None, :], len(pi), axis=0), atol=1e-9)


def test_squaring_equals_expm_where_expm_is_exact():
    """A gap just past the span handed to expm at once gives what expm gives on it directly."""
    from scipy.linalg import expm
    t = fit_transitions(['hall'] * 3 + ['kitchen'] * 6 + ['office'] * 4, np.arange(13.0) / 5, PLACES)
    for dt in (10.0, 100.0, 500.0):
        np.testing.assert_allclose(t.matrix(dt), expm(t.generator() * dt), atol=1e-12)


@pytest.mark.filterwarnings('error::RuntimeWarning')
def test_filter_over_a_huge_time_gap_relaxes_to_the_stationary_belief():
    """`classify --temporal --fps 1e-20`: frames 1e20 s apart printed overflow warnings and a nan posterior."""
    f = _filter()
    for i in range(10):
        f.update(_frame('kitchen'), i / 5.0)
    prior = f.predict(1e20)
    np.testing.assert_allclose(prior, f.transitions.matrix(float('inf'))[0], atol=1e-9)
    out = f.update(_frame('office'), 1e20)
    assert np.isfinite(out.posterior) and 0 < out.posterior <= 1 and out.label == 'office'
    with pytest.raises(ValueError, match='finite'):
        f.update(_frame('office'), float('nan'))


def _jittered_stamps(n: int, fps: float = 15.0, sd: float = 0.003, seed: int = 0) -> np.ndarray:
    """A camera's stamps: frame i at i / fps plus normal jitter (sd seconds), in order."""
    rng = np.random.default_rng(seed)
    return np.sort(np.arange(n) / fps + rng.normal(0.0, sd, n)) + 1.0


def test_jittered_stamps_do_not_compute_a_matrix_exponential_per_frame(monkeypatch):
    """With a camera's jittered stamps every dt is new: the transition was expm(Q dt) per frame (and
    OpenBLAS's threads spun between the calls). Now expm runs once per whole millisecond of dt."""
    from place_recognition.reliability import temporal
    calls = []

    def counting_expm(a):
        calls.append(a)
        return temporal_expm(a)
    temporal_expm = temporal.expm
    monkeypatch.setattr(temporal, 'expm', counting_expm)
    f = _filter()
    stamps = _jittered_stamps(1000)
    for i, stamp in enumerate(stamps):
        f.update(_frame(PLACES[(i // 300) % 3]), stamp)
    whole_ms = {int(round(d, 9) * 1e3) for d in np.diff(stamps)}
    assert len({round(d, 9) for d in np.diff(stamps)}) > 900          # nearly every dt is new
    assert len(calls) <= len(whole_ms) + 1 < 60


@pytest.mark.parametrize('speed', [1.0, 100.0, 240.0, 300.0])
def test_transitions_agree_with_expm_for_any_dt(speed):
    """P(dt) = expm(Q g) x series(Q r) (g whole milliseconds, r the rest) is expm(Q dt) within 1e-14, for
    the rates of a drive (speed 1) and for places left up to 300 times faster (beyond 250/s: expm itself)."""
    from scipy.linalg import expm
    t = fit_transitions(['hall'] * 3 + ['kitchen'] * 6 + ['office'] * 4, np.arange(13.0) / 5, PLACES)
    t = TransitionModel(t.states, t.rates * speed, t.jump)
    rng = np.random.default_rng(1)
    dts = np.r_[rng.uniform(0.0, 3.0 / speed, 300), rng.uniform(0.0, 0.002, 100), np.diff(_jittered_stamps(100))]
    for dt in dts:
        m = t.matrix(dt)
        np.testing.assert_allclose(m, expm(t.generator() * round(dt, 9)), rtol=0, atol=1e-14)
        np.testing.assert_allclose(m.sum(axis=1), 1.0, rtol=0, atol=1e-15)
        assert np.all(m >= 0)


def test_a_dt_of_whole_milliseconds_is_expm_bit_for_bit():
    """Frames of a list at 5 fps (and whole-millisecond gaps) get exactly the matrix expm gives: the
    recorded results of --temporal stay equal to the last bit."""
    t = fit_transitions(['hall'] * 3 + ['kitchen'] * 6 + ['office'] * 4, np.arange(13.0) / 5, PLACES)
    times = np.arange(40) / 5.0
    for dt in np.r_[np.diff(times), 0.0, 0.001, 7.25, 3600.0]:
        assert np.array_equal(t.matrix(dt), TransitionModel(t.states, t.rates, t.jump)._propagator(round(dt, 9)))


@pytest.mark.parametrize('seed', [0, 1, 2])
@pytest.mark.parametrize('error_rate', [0.03, 0.05, 0.08, 0.15])
def test_filter_is_never_below_per_frame_on_long_stretches_with_scattered_errors(seed, error_rate):
    # one place per long stretch (60 frames = 12 s at 5 fps), places in the training drive's order and
    # back; isolated wrong frames (never two in a row, never on a change), as confident as the right ones.
    # A causal filter cannot tell the first frame of a real change from an isolated error, so it pays a
    # lag of a few frames per change: it is never below per-frame once isolated errors outnumber that
    # lag (from about 5 % here); below that, every frame it gets wrong is one of the lag frames.
    rng = np.random.default_rng(seed)
    order = ['hall', 'kitchen', 'office', 'kitchen', 'hall', 'kitchen', 'office']
    truth = [p for p in order for _ in range(60)]
    raw = list(truth)
    changes = {i for i in range(1, len(truth)) if truth[i] != truth[i - 1]}
    for i in range(len(truth)):
        near_change = any(abs(i - c) <= 1 for c in changes)
        if not near_change and raw[i - 1] == truth[i - 1] and rng.random() < error_rate:
            raw[i] = str(rng.choice([p for p in PLACES if p != truth[i]]))
    assert raw != truth
    f = _filter()
    filtered = [f.update(_frame(p, gap=float(rng.uniform(0.5, 1.5))), i / 5.0).label for i, p in enumerate(raw)]
    per_frame = np.mean([a == b for a, b in zip(raw, truth)])
    rate = np.mean([a == b for a, b in zip(filtered, truth)])
    wrong = [i for i, (a, b) in enumerate(zip(filtered, truth)) if a != b]
    assert all(any(0 <= i - c <= 4 for c in changes) for i in wrong)    # every isolated error corrected
    if error_rate >= 0.05:
        assert rate >= per_frame


# --------------------------------------------------------------------------- unknown over time
def _curve_filter(curve=None, reliable=None):
    f = _filter()
    if curve is not None:
        f.evidence.novelty_curve = {'crfh': dict(curve), 'crfh+sift': dict(curve)}
    if reliable is not None:
        f.evidence.reliable = {m: reliable for m in METHODS}
    return f


def test_novelty_ratio_is_the_clipped_exponential_of_the_curve():
    from place_recognition.reliability.temporal import DEFAULT_NOVELTY_CURVE, novelty_ratio
    c = {'slope': 2.0, 'centre': 0.5, 'limit': 1.5}
    assert novelty_ratio(0.5, c) == pytest.approx(1.0)
    assert novelty_ratio(1.0, c) == pytest.approx(np.exp(1.0))
    assert novelty_ratio(10.0, c) == pytest.approx(np.exp(1.5))
    assert novelty_ratio(-10.0, c) == pytest.approx(np.exp(-1.5))
    assert set(DEFAULT_NOVELTY_CURVE) == {'slope', 'centre', 'limit'}


def test_a_run_of_frames_each_below_the_threshold_drives_the_curve_filter_to_unknown():
    # novelty 0.9: below the per-frame threshold (1), so no frame alone is decided unknown
    def run(f):
        for i in range(20):
            f.update(_frame('hall'), i / 5.0)
        return [f.update(_frame('kitchen', gap=0.2, novelty=0.9), (20 + i) / 5.0).label for i in range(40)]
    with_curve = run(_curve_filter({'slope': 1.5, 'centre': 0.5, 'limit': 2.0}))
    step = run(_filter())
    assert with_curve[0] != UNKNOWN and with_curve[-1] == UNKNOWN
    assert UNKNOWN not in step                      # the step of the exceed rates never sees them


def test_typical_frames_keep_the_curve_filter_on_the_known_place():
    f = _curve_filter({'slope': 1.5, 'centre': 0.5, 'limit': 2.0})
    labels = [f.update(_frame('hall', novelty=0.2), i / 5.0).label for i in range(60)]
    assert labels[-40:] == ['hall'] * 40


def test_filtered_answer_carries_unknown_and_reliable():
    f = _curve_filter({'slope': 1.5, 'centre': 0.5, 'limit': 2.0}, reliable=0.99)
    n = int(RELIABLE_DWELL_SEC * 5) + 10                # a stretch longer than the dwell, at 5 fps
    outs = [f.update(_frame('hall', gap=2.0, novelty=0.0), i / 5.0) for i in range(n)]
    assert outs[-1].label == 'hall' and outs[-1].reliable and outs[-1].posterior >= 0.99
    assert outs[-1].to_dict() == {'label': 'hall', 'posterior': outs[-1].posterior, 'unknown': False,
                                  'reliable': True}
    assert not outs[0].reliable                     # one frame is not a stretch: the posterior is low
    # a frame that disagrees with the filtered place is not vouched for by the stretch before it
    c = _frame('kitchen', gap=2.0, novelty=0.0)
    out = f.update(c, n / 5.0)
    assert out.label == 'hall' and out.reliable is False and c.filtered['reliable'] is False
    # nor is a frame outside what the model knows (novelty above RELIABLE_NOVELTY)
    f.update(_frame('hall', gap=2.0), n / 5.0 + 0.2)
    out = f.update(_frame('hall', gap=2.0, novelty=0.8), n / 5.0 + 0.4)
    assert out.label == 'hall' and out.reliable is False


def test_filtered_reliable_rule_on_arrays():
    from place_recognition.reliability.temporal import filtered_reliable
    states = np.array([0, 0, 1, 3, 0, 0])            # 3 places: index 3 is unknown
    posterior = np.array([0.999, 0.9, 0.999, 0.999, 0.999, 0.999])
    best = np.array([0, 0, 1, 0, 2, 0])
    unknown = np.array([False, False, False, False, False, True])
    novelty = np.array([0.0, 0.0, np.nan, 0.0, 0.0, 0.0])
    held = np.full(6, RELIABLE_DWELL_SEC + 3.0)
    got = filtered_reliable(states, posterior, best, unknown, novelty, 0.99, 3, held)
    assert got.tolist() == [True, False, True, False, False, False]
    assert not filtered_reliable(states, posterior, best, unknown, novelty, None, 3, held).any()
    # an answer that has named its place for less than RELIABLE_DWELL_SEC is not vouched for
    short = held.copy()
    short[0] = RELIABLE_DWELL_SEC - 0.2
    assert filtered_reliable(states, posterior, best, unknown, novelty, 0.99, 3, short).tolist()[0] is False
    assert filtered_reliable(states, posterior, best, unknown, novelty, 0.99, 3, short, dwell_min=0.0)[0]


def test_nothing_is_vouched_for_until_quiet_after_a_frame_decided_unknown_by_its_novelty():
    from place_recognition.reliability.temporal import filtered_reliable, since_novel
    unknown = np.array([False, True, False, False, True, False])
    uninformative = np.array([False, False, False, False, True, False])     # an uninformative frame is no sign
    times = np.array([0.0, 1.0, 2.0, 7.5, 8.0, 9.0])
    assert since_novel(unknown, uninformative, times).tolist() == [np.inf, 0.0, 1.0, 6.5, 7.0, 8.0]
    assert since_novel(np.zeros(0, bool), np.zeros(0, bool), np.zeros(0)).size == 0
    n = len(times)
    states, best = np.zeros(n, int), np.zeros(n, int)
    got = filtered_reliable(states, np.full(n, 0.999), best, unknown, np.zeros(n), 0.99, 3,
                            np.full(n, RELIABLE_DWELL_SEC + 1), quiet=since_novel(unknown, uninformative, times))
    assert RELIABLE_QUIET_SEC < 6.5
    assert got.tolist() == [True, False, False, True, False, True]
    # online: a novel frame in the middle of a long stay withholds the flag for RELIABLE_QUIET_SEC
    f = _curve_filter({'slope': 1.5, 'centre': 0.5, 'limit': 2.0}, reliable=0.99)
    hall = [f.update(_frame('hall', gap=2.0, novelty=0.0), i / 5.0) for i in range(100)]
    assert hall[-1].reliable and f.quiet == np.inf
    novel = _frame('hall', gap=2.0, novelty=0.3)
    novel.label, novel.unknown = UNKNOWN, True        # decided unknown by one cue alone, its novelty below 1
    assert f.update(novel, 20.0).reliable is False and f.quiet == 0.0
    after = [f.update(_frame('hall', gap=2.0, novelty=0.0), 20.0 + (i + 1) / 5.0) for i in range(40)]
    first = next(i for i, o in enumerate(after) if o.reliable)
    assert (first + 1) / 5.0 > RELIABLE_QUIET_SEC and first / 5.0 <= RELIABLE_QUIET_SEC + 1e-9
    assert all(o.label == 'hall' for o in after)      # the filtered answer itself does not move
    f.reset()
    assert f.quiet == np.inf


def test_recent_novelty_is_the_clipped_mean_of_the_last_stretch():
    from place_recognition.reliability.temporal import NOVELTY_CLIP, recent_novelty
    times = np.array([0.0, 10.0, 20.0, 30.0, 40.0, 41.0])
    novelty = np.array([0.3, np.nan, 100.0, -0.3, 0.0, 0.6])
    got = recent_novelty(novelty, times, 30.0)
    # each mean covers the frames of the last 30 s (the one 30 s before included); nan frames are left out and
    # 100 counts as NOVELTY_CLIP
    assert got == pytest.approx([0.3, 0.3, (0.3 + NOVELTY_CLIP) / 2, (0.3 + NOVELTY_CLIP - 0.3) / 3,
                                 (NOVELTY_CLIP - 0.3) / 3, (NOVELTY_CLIP - 0.3 + 0.0 + 0.6) / 4])
    assert np.isnan(recent_novelty(np.full(2, np.nan), times[:2])).all()
    assert recent_novelty(np.zeros(0), np.zeros(0)).size == 0


def test_nothing_is_vouched_for_while_the_recent_frames_are_mildly_novel_on_average():
    from place_recognition.reliability.temporal import filtered_reliable, recent_novelty
    n = 400                                    # 80 s at 5 fps: the first 40 s familiar, then every frame mildly novel
    times = np.arange(n) / 5.0
    novelty = np.where(times < 40.0, -0.1, 0.4)     # each frame inside RELIABLE_NOVELTY (0.5)
    recent = recent_novelty(novelty, times)
    got = filtered_reliable(np.zeros(n, int), np.full(n, 0.9999), np.zeros(n, int), np.zeros(n, bool), novelty,
                            0.999, 3, np.full(n, RELIABLE_DWELL_SEC + 1), recent=recent)
    # vouched for while the mean of the last 30 s is at most RELIABLE_FAMILIAR_NOVELTY, then never again
    assert got[times < 40.0].all()
    first_off = int(np.argmax(~got))
    assert recent[first_off] > RELIABLE_FAMILIAR_NOVELTY >= recent[first_off - 1]
    assert not got[first_off:].any()
    assert 40.0 < times[first_off] < 40.0 + RELIABLE_FAMILIAR_SEC
    # without novelty (a model without its calibration) nothing is checked
    assert filtered_reliable([0], [0.9999], [0], [False], [np.nan], 0.999, 3, [RELIABLE_DWELL_SEC + 1],
                             recent=[np.nan])[0]
    # online: the filter keeps the same mean and withholds the flag the same way
    f = _curve_filter({'slope': 1.5, 'centre': 0.5, 'limit': 2.0}, reliable=0.99)
    out = [f.update(_frame('hall', gap=3.0, novelty=float(v)), t) for v, t in zip(novelty, times)]
    assert [o.label for o in out] == ['hall'] * n          # the filtered answer itself does not move
    assert f.recent_novelty == pytest.approx(recent[-1])
    online = np.array([o.reliable for o in out])
    held = times >= RELIABLE_DWELL_SEC + 1.0               # past the dwell of the online filter's first answer
    assert online[held & (times < 40.0)].all() and not online[first_off:].any()
    f.reset()
    assert np.isnan(f.recent_novelty)


def test_state_dwell_is_the_time_since_the_answer_last_changed():
    from place_recognition.reliability.temporal import state_dwell
    states = np.array([5, 0, 0, 0, 2, 2, 0])
    times = np.array([0.0, 0.2, 0.4, 0.7, 1.0, 1.5, 2.0])
    assert state_dwell(states, times) == pytest.approx([0.0, 0.0, 0.2, 0.5, 0.0, 0.5, 0.0])
    assert state_dwell(np.zeros(0, int), np.zeros(0)).size == 0


def test_a_gap_in_the_stamps_starts_the_dwell_again_online_and_offline():
    # 20 s in the hall, then the camera is out for 20 minutes (an outage, a restart): the filter relaxes and is
    # back on the hall within a frame or two, but what the camera did not see it did not hold, so the answer is
    # vouched for again only once it has named the hall for RELIABLE_DWELL_SEC of frames after the gap
    from place_recognition.reliability.temporal import RELIABLE_GAP_SEC, state_dwell
    f = _curve_filter({'slope': 1.5, 'centre': 0.5, 'limit': 2.0}, reliable=0.99)
    times = np.r_[np.arange(100) / 5.0, 1220.0 + np.arange(80) / 5.0]
    out = [f.update(_frame('hall', gap=2.0, novelty=0.0), t) for t in times]
    after = np.flatnonzero(times >= 1220.0)
    assert out[after[0] - 1].reliable and [o.label for o in out[after[0]:]] == ['hall'] * len(after)
    flagged = [i for i in after if out[i].reliable]
    assert flagged and times[flagged[0]] - 1220.0 >= RELIABLE_DWELL_SEC - 1e-9
    dwell = state_dwell(np.zeros(len(times), int), times)
    assert dwell[after[0]] == 0.0 and dwell[after[0] - 1] == pytest.approx(19.8)
    assert state_dwell(np.zeros(3, int), np.array([0.0, RELIABLE_GAP_SEC, 2 * RELIABLE_GAP_SEC])) == \
        pytest.approx([0.0, RELIABLE_GAP_SEC, 2 * RELIABLE_GAP_SEC])     # a gap of just the bound keeps it


def test_a_frame_entering_an_unknown_room_is_not_flagged_reliable_by_the_stretch_before_it():
    # 20 s in the hall, then an unknown room that looks like the kitchen to every cue (confident, novelty
    # inside): the filter follows it to `kitchen` within a few frames and its posterior is back above the
    # threshold long before the room could be told from a real change; the answer is not vouched for
    # until it has named the kitchen for RELIABLE_DWELL_SEC
    from place_recognition.reliability.temporal import state_dwell
    f = _curve_filter({'slope': 1.5, 'centre': 0.5, 'limit': 2.0}, reliable=0.99)
    hall = [f.update(_frame('hall', gap=2.0, novelty=0.0), i / 5.0) for i in range(100)]
    assert hall[-1].reliable
    room = [f.update(_frame('kitchen', gap=2.0, novelty=0.0), 20.0 + i / 5.0)
            for i in range(int(RELIABLE_DWELL_SEC * 5) + 20)]
    labels = [o.label for o in room]
    switched = labels.index('kitchen')
    high = [i for i, o in enumerate(room) if o.label == 'kitchen' and o.posterior >= 0.99]
    assert high and (high[0] - switched) / 5.0 < RELIABLE_DWELL_SEC   # the posterior alone would vouch for it
    flagged = [i for i, o in enumerate(room) if o.reliable]
    assert flagged and (flagged[0] - switched) / 5.0 >= RELIABLE_DWELL_SEC - 1e-9
    assert not any(o.reliable for o in room[:switched + int(RELIABLE_DWELL_SEC * 5)])
    # the online flag is the rule on arrays, with the dwell of the filter's own answers
    states = np.array([f.places.index(o.label) if o.label in f.places else len(f.places) for o in hall + room])
    times = np.r_[np.arange(100) / 5.0, 20.0 + np.arange(len(room)) / 5.0]
    assert f.dwell == pytest.approx(state_dwell(states, times)[-1])
    f.reset()
    assert f.dwell == 0.0


def test_evidence_model_round_trips_its_curve_and_filtered_threshold():
    e = EvidenceModel({m: [2.0, 1.0] for m in METHODS}, {'crfh': 0.02, 'crfh+sift': 0.01}, 0.5,
                      {'crfh': {'slope': 1.5, 'centre': 0.5, 'limit': 2.0}}, {m: 0.999 for m in METHODS})
    again = EvidenceModel.from_dict(json.loads(json.dumps(e.to_dict())), 2)
    assert again == e
    old = {k: v for k, v in e.to_dict().items() if k not in ('novelty_curve', 'reliable')}
    loaded = EvidenceModel.from_dict(old, 2)        # a model saved before them: the step, no filtered flag
    assert loaded.novelty_curve == {} and loaded.reliable == {}
    with pytest.raises(ValueError, match='novelty curve'):
        EvidenceModel.from_dict({**e.to_dict(), 'novelty_curve': {'crfh': {'slope': -1, 'centre': 0, 'limit': 1}}}, 2)
    with pytest.raises(ValueError, match='malformed'):
        EvidenceModel.from_dict({**e.to_dict(), 'novelty_curve': {'crfh': {'slope': 1}}}, 2)
    with pytest.raises(ValueError, match='filtered reliable'):
        EvidenceModel.from_dict({**e.to_dict(), 'reliable': {'oaa': 1.5}}, 2)
