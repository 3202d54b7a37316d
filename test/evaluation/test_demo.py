"""The demo loop on any classifier: live lines, summary numbers, decisions outside the model's places; the
offline classifier with the model's temporal filter and gate."""
import io

import numpy as np
import pytest

from place_recognition.cues.output import CueTiming
from place_recognition.data.dataset import Dataset
from place_recognition.evaluation.demo import run_demo
from place_recognition.runtime.cascade import Classification

PLACES = ['a', 'b', 'c']


def _dataset(labels):
    frames = [np.full((8, 8, 3), i, np.uint8) for i in range(len(labels))]
    return Dataset(names=[f'f{i}' for i in range(len(labels))], labels=labels, root='mem', _frames=frames)


class Scripted:
    """Answers from a script, keyed by the frame's pixel value (= its index)."""

    def __init__(self, answers):
        self.answers = answers

    def __call__(self, image):
        label, cues, confident = self.answers[int(image[0, 0, 0])]
        timing = {'crfh': CueTiming(2.0, 1.0)}
        if 'sift' in cues:
            timing['sift'] = CueTiming(10.0, 2.0)
        flags = ['temporal gate: prior >= 0.8'] if cues == ['crfh'] and not confident else []
        return Classification(label=label, confidence=0.5 if confident else 0.1, confident=confident,
                              ranking=[(label, 0.0)], cues=list(cues), timing_ms=timing, method='moaa', tau=0.3,
                              flags=flags)


def test_summary_and_live_lines():
    labels = ['a', 'a', 'b', 'b', 'c', 'c', 'x']               # 'x': a place the model does not know
    answers = [('a', ['crfh'], True), ('b', ['crfh', 'sift'], True), ('b', ['crfh'], True),
               ('b', ['crfh', 'sift'], False), ('c', ['crfh'], True), ('zzz', ['crfh', 'sift'], True),
               ('a', ['crfh'], True)]
    out = io.StringIO()
    s = run_demo(_dataset(labels), Scripted(answers), PLACES, every=3, out=out)
    lines = out.getvalue().splitlines()
    assert [int(line.split()[0]) for line in lines] == [0, 3, 6]   # every 3rd frame and the last
    assert 'true a' in lines[0] and '-> a' in lines[0] and 'cues crfh ' in lines[0]
    assert 'ERR' not in lines[1] and 'unsure' in lines[1]
    assert s.n_frames == 7 and s.n_known == 6
    assert s.per_place_rate == {'a': 0.5, 'b': 1.0, 'c': 0.5}   # 'zzz' counts as wrong
    assert s.avg_class_rate == pytest.approx(2 / 3)
    assert s.second_cue_fraction == pytest.approx(3 / 7)
    assert s.unsure_fraction == pytest.approx(1 / 7)
    # cost of CRFH 3 ms on every frame, SIFT 12 ms on 3 of 7: saving = 1 - (3 + 3/7 * 12) / 15
    assert s.compute_saving == pytest.approx(1 - (3 + 12 * 3 / 7) / 15)
    assert set(s.latency_ms) == {'median', 'p95', 'max', 'mean'} and s.method == 'moaa'
    text = s.format()
    assert 'per-place-averaged classification rate  66.7 %' in text and 'needed SIFT' in text
    assert s.gated_fraction == 0 and 'temporal gate' not in text
    answers[2] = ('b', ['crfh'], False)                         # an unsure CRFH decision: the gate's
    gated = run_demo(_dataset(labels), Scripted(answers), PLACES, every=3, out=io.StringIO())
    assert gated.gated_fraction == pytest.approx(1 / 7)
    assert 'the temporal gate kept 14.3 % more from it' in gated.format()


def test_the_offline_classifier_runs_the_models_filter_and_gate(synth_model, synth_test_frames):
    from place_recognition.evaluation.demo import SequenceClassifier
    from place_recognition.reliability.gate import TemporalGate
    from place_recognition.reliability.temporal import TemporalFilter
    from place_recognition.runtime.cascade import Cascade
    runs = [img for p in range(3) for q, img in synth_test_frames if q == p]     # 4 frames of each place in turn
    classify = SequenceClassifier(synth_model, tau=1e9)          # every frame unsure (tau inf: the gate is off)
    classify.runner.gate = TemporalGate(0.5)
    results = [classify(img) for img in runs]
    gated = [any(f.startswith('temporal gate') for f in r.flags) for r in results]
    assert any(gated) and not gated[0]
    assert all((r.cues == ['crfh']) == g for r, g in zip(results, gated))
    assert all(r.filtered is not None for r in results)
    # the same frames through a filter and gate of their own, frame k at k / 5 s, as place_node would
    filt, gate = TemporalFilter.from_model(synth_model), TemporalGate(0.5)
    runner = Cascade(synth_model, tau=1e9)
    for k, (img, r) in enumerate(zip(runs, results)):
        again = runner.run(img, gate=lambda state: gate.flag(filt, state, k / 5.0))
        filt.update(again, k / 5.0)
        gate.record(again)
        assert again.label == r.label and again.cues == r.cues and again.flags == r.flags


def test_every_must_be_positive():
    with pytest.raises(ValueError):
        run_demo(_dataset(['a']), Scripted([('a', ['crfh'], True)]), PLACES, every=0)
