"""G-DAS accumulation (paper section V) and the confidence cascade (section VI)."""
from __future__ import annotations

import json

import numpy as np
import pytest

from place_recognition.cues.output import CueOutput
from place_recognition.runtime.cascade import Cascade, Classification
from place_recognition.runtime.gdas import accumulate, cascade, gdas
from place_recognition.svm.multiclass import METHODS, decide, oao_matrix, scores


# --------------------------------------------------------------------------- accumulate / G-DAS
def test_accumulate_weighted_sum_by_hand():
    v1 = np.array([[1.0, 2.0, 3.0], [0.0, -1.0, 4.0]])
    v2 = np.array([[3.0, 0.0, -1.0], [2.0, 2.0, 2.0]])
    # 1 * v1 + 0.5 * v2
    np.testing.assert_allclose(accumulate([v1, v2], [1.0, 0.5]), [[2.5, 2.0, 2.5], [1.0, 0.0, 5.0]])
    # 2 * v1 alone
    np.testing.assert_allclose(accumulate([v1], [2.0]), 2 * v1)
    # pairwise (n, M, M) scores are summed element-wise too
    p1, p2 = oao_matrix(np.array([[0.5, 0.4, -0.1]]), 3), oao_matrix(np.array([[-0.8, 0.1, 0.3]]), 3)
    np.testing.assert_allclose(accumulate([p1, p2], [1.0, 3.0]), oao_matrix(np.array([[-1.9, 0.7, 0.8]]), 3))


def test_accumulate_needs_one_weight_per_cue():
    v = np.zeros((2, 3))
    with pytest.raises(ValueError):
        accumulate([v, v], [1.0])
    with pytest.raises(ValueError):
        accumulate([v], [1.0, 1.0])
    with pytest.raises(ValueError):
        accumulate([], [])


def test_gdas_oaa_both_cues_wrong_combination_right():
    # The situation of the paper's Fig. 6: true place 1.
    # cue 1: f = (0.6, 0.5, -1.0) -> j* = 0 (wrong); cue 2: f = (-1.0, 0.5, 0.6) -> j* = 2 (wrong).
    # sum with a = (1, 1): (-0.4, 1.0, -0.4) -> j* = 1, C = 1.0 - (-0.4) = 1.4.
    c1, c2 = np.array([[0.6, 0.5, -1.0]]), np.array([[-1.0, 0.5, 0.6]])
    assert decide('oaa', c1).best[0] == 0 and decide('oaa', c2).best[0] == 2
    d = gdas('oaa', [c1, c2], [1.0, 1.0])
    assert d.best[0] == 1
    np.testing.assert_allclose(d.confidence, [1.4])
    np.testing.assert_allclose(d.gaps, [[1.4, 0.0, 1.4]])


def test_gdas_oaa_weights_matter():
    # cue 1: (0.2, 0.5, 0.1), cue 2: (0.9, -0.4, 0.3).
    # a = (1, 1):   (1.1, 0.1, 0.4)    -> j* = 0, C = 1.1 - 0.4 = 0.7
    # a = (1, 0.1): (0.29, 0.46, 0.13) -> j* = 1, C = 0.46 - 0.29 = 0.17
    c1, c2 = np.array([[0.2, 0.5, 0.1]]), np.array([[0.9, -0.4, 0.3]])
    d = gdas('oaa', [c1, c2], [1.0, 1.0])
    assert d.best[0] == 0
    np.testing.assert_allclose(d.confidence, [0.7])
    d = gdas('oaa', [c1, c2], [1.0, 0.1])
    assert d.best[0] == 1
    np.testing.assert_allclose(d.confidence, [0.17])


def test_gdas_modified_oaa_by_hand():
    # cue 1: Dhat = (1, 1, 1), f = (0.9, 0.7, 0.1)      -> V = (0.1, 0.3, 0.9), alone j* = 0
    # cue 2: Dhat = (0.5, 0.5, 0.5), f = (1.3, 0.3, 0.0) -> V = (0.8, 0.2, 0.5), alone j* = 1
    # a = (1, 2): V = (0.1 + 1.6, 0.3 + 0.4, 0.9 + 1.0) = (1.7, 0.7, 1.9) -> j* = 1, C = 1.7 - 0.7 = 1.0
    # a = (1, 0.25): V = (0.3, 0.35, 1.025) -> j* = 0, C = 0.05
    v1 = scores('moaa', np.array([[0.9, 0.7, 0.1]]), np.zeros((1, 3)), np.array([1.0, 1.0, 1.0]))
    v2 = scores('moaa', np.array([[1.3, 0.3, 0.0]]), np.zeros((1, 3)), np.array([0.5, 0.5, 0.5]))
    d = gdas('moaa', [v1, v2], [1.0, 2.0])
    assert d.best[0] == 1
    np.testing.assert_allclose(d.confidence, [1.0])
    np.testing.assert_allclose(d.gaps, [[1.0, 0.0, 1.2]])
    d = gdas('moaa-oof', [v1, v2], [1.0, 0.25])
    assert d.best[0] == 0
    np.testing.assert_allclose(d.confidence, [0.05])


def test_gdas_oao_accumulates_pairwise_scores_then_votes():
    # pairs (0,1), (0,2), (1,2).
    # cue 1: f = (0.5, 0.4, -0.1): votes 0, 0, 2 -> j* = 0.   cue 2: f = (-0.8, 0.1, 0.3): votes 1, 0, 1 -> j* = 1.
    # Summing the per-cue votes would give (3, 2, 1) -> 0. G-DAS sums the scores first:
    # f = (-0.3, 0.5, 0.2): votes 1 (V10 = 0.3), 0 (V02 = 0.5), 1 (V12 = 0.2) -> (1, 2, 0) -> j* = 1,
    # C = min(V10, V12) = min(0.3, 0.2) = 0.2, gaps V[1, :] = (0.3, 0, 0.2).
    p1 = scores('oao', np.zeros((1, 3)), np.array([[0.5, 0.4, -0.1]]), None)
    p2 = scores('oao', np.zeros((1, 3)), np.array([[-0.8, 0.1, 0.3]]), None)
    assert decide('oao', p1).best[0] == 0 and decide('oao', p2).best[0] == 1
    d = gdas('oao', [p1, p2], [1.0, 1.0])
    assert d.best[0] == 1
    np.testing.assert_allclose(d.confidence, [0.2])
    np.testing.assert_allclose(d.gaps, [[0.3, 0.0, 0.2]])
    # with a_2 = 0.25: f = (0.3, 0.425, -0.025): votes 0, 0, 2 -> j* = 0, C = min(0.3, 0.425) = 0.3
    d = gdas('oao', [p1, p2], [1.0, 0.25])
    assert d.best[0] == 0
    np.testing.assert_allclose(d.confidence, [0.3])


# --------------------------------------------------------------------------- cascade on precomputed scores
def random_scores(rng, method, n, m, cues):
    out = []
    for _ in range(cues):
        f_oaa = rng.normal(size=(n, m))
        f_oao = rng.normal(size=(n, m * (m - 1) // 2))
        out.append(scores(method, f_oaa, f_oao, rng.normal(size=m)))
    return out


def reference_cascade(method, per_cue, weights, tau):
    """The paper's algorithm (section VI-A) frame by frame."""
    n = per_cue[0].shape[0]
    best, conf, used = np.zeros(n, int), np.zeros(n), np.zeros(n, int)
    for i in range(n):
        k = 0
        total = weights[0] * per_cue[0][i:i + 1]
        while True:
            d = decide(method, total)
            if d.confidence[0] < tau and k + 1 < len(per_cue):
                k += 1
                total = total + weights[k] * per_cue[k][i:i + 1]
                continue
            best[i], conf[i], used[i] = d.best[0], d.confidence[0], k + 1
            break
    return best, conf, used


@pytest.mark.parametrize('method', METHODS)
def test_cascade_tau_extremes(method):
    rng = np.random.default_rng(5)
    per_cue = random_scores(rng, method, 40, 4, 2)
    weights = [2.0, 0.7]
    # tau = -inf: no frame is ever below it -> only the first cue (scaled by a_1)
    d, used = cascade(method, per_cue, weights, -np.inf)
    first = decide(method, 2.0 * per_cue[0])
    assert np.all(used == 1)
    np.testing.assert_array_equal(d.best, first.best)
    np.testing.assert_allclose(d.confidence, first.confidence)
    # tau = inf: every frame uses every cue -> G-DAS
    d, used = cascade(method, per_cue, weights, np.inf)
    g = gdas(method, per_cue, weights)
    assert np.all(used == 2)
    np.testing.assert_array_equal(d.best, g.best)
    np.testing.assert_allclose(d.confidence, g.confidence)
    np.testing.assert_allclose(d.gaps, g.gaps)


@pytest.mark.parametrize('method', ['oaa', 'moaa', 'moaa-oof'])
def test_cascade_tau_zero_uses_first_cue_only_for_oaa_family(method):
    rng = np.random.default_rng(6)
    per_cue = random_scores(rng, method, 30, 3, 2)
    d, used = cascade(method, per_cue, [1.0, 1.0], 0.0)
    assert np.all(used == 1)
    np.testing.assert_array_equal(d.best, decide(method, per_cue[0]).best)


def test_cascade_confidence_equal_to_tau_stays_with_one_cue():
    # OaA, binary-exact values. Confidences of cue 1: 0.5, 0.25, 0.75. tau = 0.5: the rule is C < tau,
    # so only frame 1 goes on. Cue 2 would flip every frame it is used on to place 2.
    c1 = np.array([[1.0, 0.5, 0.0], [1.0, 0.75, 0.0], [1.0, 0.25, 0.0]])
    c2 = np.array([[0.0, 0.0, 4.0]] * 3)
    d, used = cascade('oaa', [c1, c2], [1.0, 1.0], 0.5)
    np.testing.assert_array_equal(used, [1, 2, 1])
    np.testing.assert_array_equal(d.best, [0, 2, 0])
    np.testing.assert_allclose(d.confidence, [0.5, 3.0, 0.75])
    d, used = cascade('oaa', [c1, c2], [1.0, 1.0], np.nextafter(0.5, 1.0))
    np.testing.assert_array_equal(used, [2, 2, 1])


def test_cascade_three_cues_by_hand():
    # tau = 0.5, OaA, a = (1, 1, 1).
    # frame 0: cue 1 (1, 0.75, 0) C = 0.25 -> on; + cue 2 (0, 1, 0) = (1, 1.75, 0), C = 0.75 -> stop: j* = 1, 2 cues.
    # frame 1: cue 1 (1, 0.875, 0) C = 0.125 -> on; + (0, 0.25, 0) = (1, 1.125, 0), C = 0.125 -> on;
    #          + cue 3 (5, 0, 0) = (6, 1.125, 0) -> j* = 0, C = 4.875, 3 cues.
    # frame 2: cue 1 (0, 0, 2) C = 2 -> stop: j* = 2, 1 cue.
    c1 = np.array([[1.0, 0.75, 0.0], [1.0, 0.875, 0.0], [0.0, 0.0, 2.0]])
    c2 = np.array([[0.0, 1.0, 0.0], [0.0, 0.25, 0.0], [9.0, 0.0, 0.0]])
    c3 = np.array([[5.0, 0.0, 0.0], [5.0, 0.0, 0.0], [9.0, 0.0, 0.0]])
    d, used = cascade('oaa', [c1, c2, c3], [1.0, 1.0, 1.0], 0.5)
    np.testing.assert_array_equal(used, [2, 3, 1])
    np.testing.assert_array_equal(d.best, [1, 0, 2])
    np.testing.assert_allclose(d.confidence, [0.75, 4.875, 2.0])


@pytest.mark.parametrize('method', METHODS)
@pytest.mark.parametrize('tau', [0.1, 0.4, 1.0])
def test_cascade_equals_frame_by_frame_reference(method, tau):
    rng = np.random.default_rng(100 * METHODS.index(method) + int(10 * tau))
    per_cue = random_scores(rng, method, 60, 4, 3)
    weights = [1.0, 0.5, 2.0]
    d, used = cascade(method, per_cue, weights, tau)
    best, conf, ref_used = reference_cascade(method, per_cue, weights, tau)
    np.testing.assert_array_equal(used, ref_used)
    np.testing.assert_array_equal(d.best, best)
    np.testing.assert_allclose(d.confidence, conf)
    assert len(set(used.tolist())) > 1      # the thresholds really split the frames


# --------------------------------------------------------------------------- Cascade on a trained model
@pytest.fixture(scope='module')
def test_features(synth_model, synth_test_frames):
    """Per cue, the features of the synthetic test frames."""
    return {c.name: [c.cue.extract(img) for _, img in synth_test_frames] for c in synth_model.cues}


def per_cue_scores(model, features, method):
    out = []
    for c in model.cues:
        f_oaa, f_oao = c.decision(features[c.name])
        out.append(scores(method, f_oaa, f_oao, c.dhat_for(method)))
    return out


def split_tau(confidence):
    """A tau halfway between two distinct first-cue confidences near the median (no frame sits on it)."""
    c = np.unique(confidence)
    mid = len(c) // 2
    return float((c[mid - 1] + c[mid]) / 2)


@pytest.mark.parametrize('method', METHODS)
def test_cascade_class_equals_cascade_on_precomputed_scores(synth_model, synth_test_frames, test_features, method):
    model = synth_model
    v = per_cue_scores(model, test_features, method)
    weights = model.weights[method]
    tau = split_tau(decide(method, weights[0] * v[0]).confidence)
    ref, used = cascade(method, v, weights, tau)
    assert set(used.tolist()) == {1, 2}
    runner = Cascade(model, method, tau)
    assert runner.method == method and runner.tau == tau
    for i, (_, image) in enumerate(synth_test_frames):
        r = runner.run(image)
        assert isinstance(r, Classification)
        assert r.label == model.places[ref.best[i]]
        assert r.cues == model.cue_names[:used[i]]
        assert r.confidence == pytest.approx(ref.confidence[i], rel=1e-6, abs=1e-9)
        assert r.confident == (r.confidence >= tau)
        assert [p for p, _ in r.ranking] == [model.places[j] for j in ref.order[i]]
        np.testing.assert_allclose([g for _, g in r.ranking], ref.gaps[i, ref.order[i]], rtol=1e-6, atol=1e-9)
        assert set(r.timing_ms) == set(r.cues)
        assert r.method == method and r.tau == tau


def test_cascade_class_with_supplied_features_does_not_extract(synth_model, test_features, monkeypatch):
    model = synth_model
    method = 'moaa'
    v = per_cue_scores(model, test_features, method)
    tau = split_tau(decide(method, model.weights[method][0] * v[0]).confidence)
    ref, used = cascade(method, v, model.weights[method], tau)

    def boom(image):
        raise AssertionError('extract must not be called when features are supplied')

    for c in model.cues:
        monkeypatch.setattr(c.cue, 'extract', boom)
    runner = Cascade(model, method, tau)
    asked = []
    for i in range(len(used)):
        feats = {name: test_features[name][i] for name in test_features}
        r = runner.run(None, features=feats)
        assert r.label == model.places[ref.best[i]] and len(r.cues) == used[i]

        def source(name, i=i):
            asked.append(name)
            return test_features[name][i]

        r2 = runner.run(None, feature_source=source)
        assert r2.label == r.label and r2.cues == r.cues
        assert r2.confidence == pytest.approx(r.confidence)
    assert asked.count('crfh') == len(used) and asked.count('sift') == int(np.sum(used == 2))


def test_cascade_class_defaults_stop_after_and_tau_inf(synth_model, synth_test_frames, test_features):
    model = synth_model
    runner = Cascade(model)
    assert runner.method == model.default_method
    assert runner.tau == model.tau[model.default_method]
    assert runner.weights == model.weights[model.default_method]
    image = synth_test_frames[0][1]
    full = Cascade(model, 'oaa', np.inf).run(image)
    assert full.cues == ['crfh', 'sift'] and not full.confident
    g = gdas('oaa', per_cue_scores(model, {k: v[:1] for k, v in test_features.items()}, 'oaa'), model.weights['oaa'])
    assert full.label == model.places[g.best[0]]
    assert full.confidence == pytest.approx(g.confidence[0], rel=1e-6)
    assert set(full.unsure_between()) == set(model.places)      # every gap < inf
    first = Cascade(model, 'oaa', np.inf).run(image, stop_after=1)
    assert first.cues == ['crfh']
    one = decide('oaa', model.weights['oaa'][0] * per_cue_scores(model, {k: v[:1] for k, v in test_features.items()},
                                                                 'oaa')[0])
    assert first.label == model.places[one.best[0]]
    assert Cascade(model, 'oaa', -np.inf).run(image).cues == ['crfh']


@pytest.mark.parametrize('method', ['oao', 'moaa'])
def test_cascade_class_confidence_equal_to_tau_stays(synth_model, synth_test_frames, method):
    image = synth_test_frames[1][1]
    first = Cascade(synth_model, method, np.inf).run(image, stop_after=1)
    assert first.cues == ['crfh']
    c = first.confidence
    at = Cascade(synth_model, method, c).run(image)
    assert at.cues == ['crfh'] and at.confident and at.confidence == c
    above = Cascade(synth_model, method, float(np.nextafter(c, np.inf))).run(image)
    assert above.cues == ['crfh', 'sift']


def test_cascade_flat_image_flags_empty_sift(synth_model):
    # A flat frame is uninformative and never reaches SIFT (test_quality.py); with the image-quality
    # check off it does, and the empty SIFT feature is flagged.
    flat = np.full((96, 96, 3), 128, np.uint8)
    r = Cascade(synth_model, 'moaa', np.inf, check_quality=False).run(flat)
    assert r.cues == ['crfh', 'sift']
    assert any(f.startswith('sift:') for f in r.flags)
    assert r.best_guess in synth_model.places
    assert np.isfinite(r.confidence)
    out = r.to_dict()
    json.dumps(out)
    assert out['cues'] == ['crfh', 'sift'] and out['flags'] == r.flags
    assert out['unsure_between'] == r.unsure_between()    # not confident at tau = inf


def test_classification_unsure_between_and_json():
    c = Classification(label='a', confidence=0.2, confident=False,
                       ranking=[('a', 0.0), ('b', 0.2), ('c', 0.9)], cues=['crfh'], method='oaa', tau=0.5)
    assert c.unsure_between() == ['a', 'b']
    j = c.to_dict()
    assert j['unsure_between'] == ['a', 'b'] and j['ranking'] == [['a', 0.0], ['b', 0.2], ['c', 0.9]]
    json.dumps(j)
    c2 = Classification(label='a', confidence=0.7, confident=True,
                        ranking=[('a', 0.0), ('b', 0.7)], cues=['crfh'], method='oaa', tau=0.5)
    assert c2.to_dict()['unsure_between'] == ['a']
    assert c2.to_dict()['confident'] is True


def test_unsure_between_always_includes_best_like_unsure_sets():
    # OaO row B of the multiclass hand table: f = (-0.4, 0.2, -0.9) -> j* = 2, gaps (-0.2, 0.9, 0), C = -0.2.
    d = decide('oao', oao_matrix(np.array([[-0.4, 0.2, -0.9]]), 3))
    tau = -0.1
    places = ['p0', 'p1', 'p2']
    expected = [places[j] for j in range(3) if d.unsure_sets(tau)[0, j]]
    assert expected == ['p0', 'p2']
    c = Classification(label=places[d.best[0]], confidence=float(d.confidence[0]), confident=False,
                       ranking=[(places[j], float(d.gaps[0, j])) for j in d.order[0]], cues=['crfh'],
                       method='oao', tau=tau)
    assert sorted(c.unsure_between()) == expected


# --------------------------------------------------------------------------- step-wise cascade (the ROS nodes' API)
@pytest.mark.parametrize('method', METHODS)
def test_stepwise_cascade_with_outputs_sent_as_json_equals_run(synth_model, synth_test_frames, test_features, method):
    model = synth_model
    v = per_cue_scores(model, test_features, method)
    tau = split_tau(decide(method, model.weights[method][0] * v[0]).confidence)
    runner = Cascade(model, method, tau)
    m = len(model.places)
    for _, image in synth_test_frames:
        ref = runner.run(image)
        state = runner.begin()
        assert runner.wants_more(state, tau) and runner.next_cue(state) == 'crfh'
        while runner.wants_more(state, tau):
            out = runner.evaluate(runner.next_cue(state), image)
            # what the SIFT node sends and the place node rebuilds: a JSON round trip, exact
            wire = CueOutput.from_dict(json.loads(json.dumps(out.to_dict())), m)
            np.testing.assert_array_equal(wire.f_oaa, out.f_oaa)
            np.testing.assert_array_equal(wire.f_oao, out.f_oao)
            state = runner.advance(state, wire)
        r = runner.result(state, tau)
        assert (r.label, r.cues, r.confident) == (ref.label, ref.cues, ref.confident)
        assert r.confidence == ref.confidence
        assert r.ranking == ref.ranking


def test_stepwise_cascade_checks_order_and_result_flags(synth_model, synth_test_frames):
    runner = Cascade(synth_model, 'moaa', np.inf)
    image = synth_test_frames[0][1]
    state = runner.begin()
    with pytest.raises(ValueError, match='no cue'):
        runner.result(state, np.inf)
    with pytest.raises(ValueError, match="expected the output of cue 'crfh'"):
        runner.advance(state, runner.evaluate('sift', image))
    state = runner.advance(state, runner.evaluate('crfh', image))
    assert state.cues == ['crfh'] and runner.wants_more(state, np.inf) and runner.next_cue(state) == 'sift'
    r = runner.result(state, np.inf, flags=['sift: timeout'])
    assert r.cues == ['crfh'] and r.flags == ['sift: timeout'] and not r.confident
    state = runner.advance(state, runner.evaluate('sift', image))
    assert not runner.wants_more(state, np.inf) and runner.next_cue(state) is None
    state = runner.advance(runner.begin(), runner.evaluate('crfh', image))
    assert runner.wants_more(state, np.inf) and not runner.wants_more(state, -np.inf)   # the tau of the frame


@pytest.mark.parametrize('bad, match', [
    ({'cue': 'sift', 'f_oaa': [0.0, 1.0], 'f_oao': [0.0, 0.0, 0.0]}, 'expected 3 \\+ 3'),
    ({'cue': 'sift', 'f_oaa': [0.0, 1.0, 2.0], 'f_oao': [0.0, 0.0]}, 'expected 3 \\+ 3'),
    ({'cue': 'sift', 'f_oaa': [0.0, 1.0, float('nan')], 'f_oao': [0.0, 0.0, 0.0]}, 'non-finite'),
    ({'cue': 'sift', 'f_oaa': [0.0, 1.0, 2.0]}, 'malformed'),
    ({'cue': 'sift', 'f_oaa': 'abc', 'f_oao': [0.0, 0.0, 0.0]}, 'malformed'),
])
def test_cue_output_from_dict_rejects_bad_documents(bad, match):
    with pytest.raises(ValueError, match=match):
        CueOutput.from_dict(bad, 3)


def test_cue_output_carries_similarity_and_quality_and_checks_them():
    doc = {'cue': 'sift', 'f_oaa': [0.0, 1.0, 2.0], 'f_oao': [0.0, 0.0, 0.0]}
    old = CueOutput.from_dict(doc, 3)                 # a sender without them: novelty just leaves the cue out
    assert old.similarity is None and old.quality is None
    q = {'p05': 1.0, 'p95': 9.0, 'std': 2.0, 'clipped': 0.9, 'sharpness': 0.1, 'reasons': ['dark']}
    full = CueOutput.from_dict({**doc, 'similarity': 0.25, 'quality': q}, 3)
    assert full.similarity == 0.25 and full.quality == q
    again = CueOutput.from_dict(json.loads(json.dumps(full.to_dict())), 3)
    assert (again.similarity, again.quality) == (full.similarity, full.quality)
    np.testing.assert_array_equal(again.f_oaa, full.f_oaa)
    for bad in (-0.5, float('nan'), 'x'):
        with pytest.raises(ValueError):
            CueOutput.from_dict({**doc, 'similarity': bad}, 3)
    with pytest.raises(ValueError, match='quality'):
        CueOutput.from_dict({**doc, 'quality': {'p05': 1.0}}, 3)


def test_a_frame_made_unusable_by_its_resize_says_the_size_it_came_in():
    """A wide frame resized to the model's width can end up too low for the CRFH skip border: the error names
    the frame's own size (width first) and the resize, not only the size it was resized to."""
    from place_recognition.model.bundled import default_model_dir
    from place_recognition.model.place_model import PlaceModel
    from place_recognition.runtime.streaming import StreamingCascade, StreamOptions
    model = PlaceModel.load(default_model_dir())
    width, height = model.frame_size
    wide = np.full((100, 20 * width // 3, 3), 128, np.uint8)          # resized to width x 16
    with pytest.raises(ValueError) as cascade_error:
        Cascade(model).run(wide)
    with pytest.raises(ValueError) as stream_error:
        StreamingCascade.from_model(model, StreamOptions()).prepare(wide)
    for e in (cascade_error, stream_error):
        message = str(e.value)
        assert f'resized {20 * width // 3}x100 to {width}x' in message and 'skip border' in message, message
        assert f'image of size {width}x' in message                      # width first, as every other message
    with pytest.raises(ValueError, match=r'image of size 40x30 ') as small:
        Cascade(model).evaluate(model.cue_names[0], np.zeros((30, 40, 3), np.uint8))
    assert 'resized' not in str(small.value)
