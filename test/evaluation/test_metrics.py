"""Evaluation metrics: hand-computed cases, and the sorted curves against brute force."""
import json
import math
from types import SimpleNamespace

import numpy as np
import pytest

from place_recognition.evaluation import metrics as mt
from place_recognition.evaluation import results
from place_recognition.evaluation.scoring import ScoredSet, method_summary
from place_recognition.reliability.calibration import Calibration
from place_recognition.runtime.gdas import accumulate, cascade
from place_recognition.svm.multiclass import METHODS, Decisions, decide
from place_recognition.svm.rates import avg_class_rate


# --------------------------------------------------------------------------- hard decisions
def test_confusion_matrix_and_rates():
    y = np.array([0, 0, 0, 1, 1, 2])
    p = np.array([0, 1, 0, 1, 2, 2])
    cm = mt.confusion_matrix(y, p, 3)
    assert cm.tolist() == [[2, 1, 0], [0, 1, 1], [0, 0, 1]]
    assert cm.dtype.kind == 'i'
    assert mt.overall_accuracy(y, p) == pytest.approx(4 / 6)
    assert mt.avg_class_rate(y, p, 3) == pytest.approx((2 / 3 + 1 / 2 + 1) / 3)
    assert np.allclose(mt.per_place_rate(y, p, 4)[:3], [2 / 3, 0.5, 1.0]) and np.isnan(mt.per_place_rate(y, p, 4)[3])
    with pytest.raises(ValueError):
        mt.confusion_matrix(np.array([0, 3]), np.array([0, 1]), 3)


def test_downsample_keeps_endpoints():
    pts = list(range(1000))
    d = mt.downsample(pts, 200)
    assert len(d) <= 200 and d[0] == 0 and d[-1] == 999 and d == sorted(d)
    assert mt.downsample(pts[:5], 200) == pts[:5]


# --------------------------------------------------------------------------- Fig. 4
def _tiny_decisions():
    # 4 frames, 3 places; y = [0, 0, 1, 2]
    gaps = np.array([[0.0, 0.5, 0.9],     # best 0, right,   confidence 0.5
                     [0.2, 0.0, 0.6],     # best 1, wrong,   confidence 0.2, true gap 0.2
                     [0.8, 0.0, 0.3],     # best 1, right,   confidence 0.3
                     [0.0, 0.4, 0.7]])    # best 0, wrong,   confidence 0.4, true gap 0.7
    best = np.array([0, 1, 1, 0])
    conf = np.array([0.5, 0.2, 0.3, 0.4])
    order = np.argsort(np.where(gaps == 0, -1, gaps), axis=1)
    return Decisions(best, gaps, conf, order), np.array([0, 0, 1, 2])


def test_confidence_curve_by_hand():
    d, y = _tiny_decisions()
    curve = mt.confidence_curve(d, y, 3)
    got = [(p['tau'], p['unsure_fraction'], p['confident_avg_class_rate'], p['soft_avg_class_rate']) for p in curve]
    expected = [  # written by hand, see _tiny_decisions
        (0.0, 0.00, 0.5, 0.5),
        (0.2, 0.00, 0.5, 0.5),
        (0.3, 0.25, 2 / 3, 2 / 3),       # frame 1 unsure {0, 1}: soft-right
        (0.4, 0.50, 1 / 2, 2 / 3),       # place 1 has no confident decision: left out of (a)
        (0.5, 0.75, 1.0, 2 / 3),         # frame 3 unsure {0, 1}: true place 2 not in it
        (math.inf, 1.00, math.nan, 1.0),  # every set holds every place
    ]
    assert len(got) == len(expected)
    for g, e in zip(got, expected):
        assert g[0] == e[0] and g[1] == pytest.approx(e[1]) and g[3] == pytest.approx(e[3])
        assert (math.isnan(g[2]) and math.isnan(e[2])) or g[2] == pytest.approx(e[2])
    # the soft rule is exactly Decisions.unsure_sets
    for tau, _, _, soft in got:
        unsure = d.confidence < tau
        ok = np.where(unsure, d.unsure_sets(tau)[np.arange(4), y], d.best == y)
        assert np.mean([ok[y == j].mean() for j in range(3)]) == pytest.approx(soft)


def test_confidence_curve_matches_brute_force():
    rng = np.random.default_rng(1)
    n, m = 200, 4
    y = rng.integers(0, m, n)
    f = rng.normal(size=(n, m))
    f[np.arange(n), y] += 1.0
    for method, v in (('oaa', f), ('moaa', np.abs(f - 1.0))):
        d = decide(method, v)
        curve = mt.confidence_curve(d, y, m, max_points=None)
        assert len(curve) == len(np.unique(d.confidence)) + 2 - np.any(d.confidence == 0)
        assert len(mt.confidence_curve(d, y, m)) <= mt.MAX_POINTS
        for p in curve[::17] + [curve[-1]]:
            tau = p['tau']
            unsure = d.confidence < tau
            conf = ~unsure
            a = avg_class_rate(y[conf], d.best[conf], m) if conf.any() else math.nan
            ok = np.where(unsure, d.unsure_sets(tau)[np.arange(n), y], d.best == y)
            assert p['unsure_fraction'] == pytest.approx(unsure.mean())
            assert p['soft_avg_class_rate'] == pytest.approx(np.mean([ok[y == j].mean() for j in range(m)]))
            assert (math.isnan(a) and math.isnan(p['confident_avg_class_rate'])) or \
                p['confident_avg_class_rate'] == pytest.approx(a)
        assert curve[0]['unsure_fraction'] == 0 and curve[0]['soft_avg_class_rate'] == pytest.approx(
            avg_class_rate(y, d.best, m))


# --------------------------------------------------------------------------- selective classification
def test_risk_coverage_and_aurc_by_hand():
    conf = np.array([0.7, 0.9, 0.6, 0.8])
    correct = np.array([True, True, False, False])   # sorted: 0.9 R, 0.8 W, 0.7 R, 0.6 W
    cov, risk = mt.risk_coverage(conf, correct)
    assert np.allclose(cov, [0.25, 0.5, 0.75, 1.0])
    assert np.allclose(risk, [0.0, 1 / 2, 1 / 3, 1 / 2])
    assert mt.aurc(conf, correct) == pytest.approx((0 + 1 / 2 + 1 / 3 + 1 / 2) / 4)


def test_risk_coverage_ties_are_order_free():
    cov, risk = mt.risk_coverage(np.array([1.0, 1.0, 0.5]), np.array([True, False, True]))
    assert np.allclose(risk, [0.5, 0.5, 1 / 3])
    _, risk2 = mt.risk_coverage(np.array([1.0, 1.0, 0.5]), np.array([False, True, True]))
    assert np.allclose(risk, risk2)


def test_auroc_cases():
    conf = np.array([0.1, 0.2, 0.8, 0.9])
    assert mt.auroc(conf, np.array([False, False, True, True])) == (1.0, None)
    assert mt.auroc(conf, np.array([True, True, False, False])) == (0.0, None)
    assert mt.auroc(conf, np.array([True, False, True, False]))[0] == pytest.approx(0.25)   # 1 of 4 pairs
    assert mt.auroc(conf, np.array([True, False, False, True]))[0] == pytest.approx(0.5)
    for correct, word in ((np.ones(4, bool), 'right'), (np.zeros(4, bool), 'wrong')):
        value, reason = mt.auroc(conf, correct)
        assert math.isnan(value) and word in reason
    # infinite confidences are ranked, not rejected
    assert mt.auroc(np.array([0.0, np.inf]), np.array([False, True])) == (1.0, None)
    s = mt.selective(conf, np.ones(4, bool))
    assert s['aurc'] == 0.0 and math.isnan(s['auroc']) and s['auroc_note']


# --------------------------------------------------------------------------- Fig. 7
def _random_cues(rng, n, m, method, n_cues):
    y = rng.integers(0, m, n)
    out = []
    for _ in range(n_cues):
        f = rng.normal(size=(n, m))
        f[np.arange(n), y] += rng.uniform(0, 2, n)
        if method == 'oao':
            v = (f[:, :, None] - f[:, None, :]) / 2 + rng.normal(scale=0.2, size=(n, m, m))
            out.append(v - v.transpose(0, 2, 1))
        elif method == 'oaa':
            out.append(f)
        else:
            out.append(np.abs(1.0 - f))
    return out, y


@pytest.mark.parametrize('method', ['oao', 'oaa', 'moaa'])
@pytest.mark.parametrize('n_cues', [2, 3])
def test_cascade_curve_matches_integration_cascade(method, n_cues):
    rng = np.random.default_rng(n_cues)
    m = 4
    per_cue, y = _random_cues(rng, 150, m, method, n_cues)
    weights = [1.0, 0.7, 1.4][:n_cues]
    curve = mt.cascade_curve(method, per_cue, weights, y, m)
    taus = [p['tau'] for p in curve]
    assert taus == sorted(taus) and taus[-1] == math.inf and 0.0 in taus
    for p in curve[::11] + [curve[-1]]:
        result, used = cascade(method, per_cue, weights, p['tau'])
        assert p['avg_class_rate'] == pytest.approx(avg_class_rate(y, result.best, m))
        assert p['sift_fraction'] == pytest.approx(np.mean(used > 1))
    # endpoints: below every confidence = first cue alone, +inf = G-DAS on every frame
    first = decide(method, weights[0] * per_cue[0])
    assert curve[0]['sift_fraction'] == 0.0
    assert curve[0]['avg_class_rate'] == pytest.approx(avg_class_rate(y, first.best, m))
    assert curve[-1]['sift_fraction'] == 1.0
    assert curve[-1]['avg_class_rate'] == pytest.approx(
        avg_class_rate(y, decide(method, accumulate(per_cue, weights)).best, m))
    if method != 'oao':   # confidences are >= 0: tau = 0 is the first cue alone
        p0 = next(p for p in curve if p['tau'] == 0.0)
        assert p0['sift_fraction'] == 0.0


def test_cascade_at_gdas_by_hand():
    # OaA, 2 places. Frames 1 and 3 are wrong by CRFH with confidence 0.1; SIFT fixes them.
    y = np.array([0, 0, 1, 1])
    crfh = np.array([[2.0, 0.0], [0.0, 0.1], [0.0, 2.0], [0.1, 0.0]])
    sift = np.array([[0.0, 0.0], [1.0, 0.0], [0.0, 0.0], [0.0, 1.0]])
    curve = mt.cascade_curve('oaa', [crfh, sift], [1.0, 1.0], y, 2)
    assert [(p['tau'], p['sift_fraction'], p['avg_class_rate']) for p in curve] == [
        (0.0, 0.0, 0.5), (0.1, 0.0, 0.5), (2.0, 0.5, 1.0), (math.inf, 1.0, 1.0)]
    # timings: crfh 2 + 3 ms, sift 10 + 15 ms -> G-DAS 30 ms, cascade 5 + 0.5 * 25 = 17.5 ms
    at = mt.cascade_at_gdas('oaa', [crfh, sift], [1.0, 1.0], y, 2, cue_ms=[2 + 3, 10 + 15])
    assert at['tau'] == 2.0 and at['sift_fraction'] == 0.5 and at['avg_class_rate'] == 1.0
    assert at['gdas_avg_class_rate'] == 1.0
    assert at['compute_saving'] == pytest.approx(1 - 17.5 / 30)
    # the tau it reports reproduces the point when the cascade is run with it
    result, used = cascade('oaa', [crfh, sift], [1.0, 1.0], at['tau'])
    assert np.mean(used > 1) == 0.5 and avg_class_rate(y, result.best, 2) == 1.0
    assert math.isnan(mt.cascade_at_gdas('oaa', [crfh, sift], [1.0, 1.0], y, 2)['compute_saving'])
    p = mt.cascade_point('oaa', [crfh, sift], [1.0, 1.0], y, 2, 0.5, cue_ms=[5, 25])
    assert p == {'tau': 0.5, 'sift_fraction': 0.5, 'avg_class_rate': 1.0,
                 'compute_saving': pytest.approx(1 - 17.5 / 30)}


def test_cascade_at_gdas_needing_every_frame_gives_finite_tau():
    y = np.array([0, 1])
    crfh = np.array([[0.0, 0.3], [0.2, 0.0]])     # both wrong
    sift = np.array([[5.0, 0.0], [0.0, 5.0]])
    at = mt.cascade_at_gdas('oaa', [crfh, sift], [1.0, 1.0], y, 2, cue_ms=[1.0, 1.0])
    assert at['sift_fraction'] == 1.0 and math.isfinite(at['tau']) and at['tau'] > 0.3
    assert at['compute_saving'] == pytest.approx(0.0)


def test_cascade_oracle_by_hand():
    # OaA, place 0 has 3 frames, place 1 one. CRFH: frame 0 right but barely (0.1), frame 1 wrong and
    # sure of it (3.0), frame 2 wrong (0.2), frame 3 (place 1) wrong (0.3). SIFT mends 1, 2 and 3.
    y = np.array([0, 0, 0, 1])
    crfh = np.array([[0.1, 0.0], [0.0, 3.0], [0.0, 0.2], [0.3, 0.0]])
    sift = np.array([[1.0, 0.0], [5.0, 0.0], [1.0, 0.0], [0.0, 1.0]])
    o = mt.cascade_oracle('oaa', [crfh, sift], [1.0, 1.0], y, 2, cue_ms=[5.0, 25.0])
    # start (1/3 + 0) / 2; G-DAS 1.0; gains: frame 3 1/2, frames 1 and 2 1/6 each: all three needed
    assert o['gdas_avg_class_rate'] == 1.0 and o['mendable_fraction'] == 0.75
    assert o['sift_fraction'] == 0.75 and o['avg_class_rate'] == pytest.approx(1.0)
    assert o['compute_saving'] == pytest.approx(1 - (5 + 0.75 * 25) / 30)
    # a looser tolerance: the place-1 frame (gain 1/2) and one place-0 frame reach 1 - 1/6
    o = mt.cascade_oracle('oaa', [crfh, sift], [1.0, 1.0], y, 2, tolerance=0.2)
    assert o['sift_fraction'] == 0.5 and o['avg_class_rate'] == pytest.approx(5 / 6)
    assert math.isnan(o['compute_saving'])
    # the confidence cascade must send frame 1 (confidence 3.0) and so frame 0 too: every frame
    at = mt.cascade_at_gdas('oaa', [crfh, sift], [1.0, 1.0], y, 2)
    assert at['sift_fraction'] == 1.0
    # nothing to mend: the first cue alone is at the G-DAS level
    o = mt.cascade_oracle('oaa', [sift, crfh], [1.0, 0.1], y, 2)
    assert o['sift_fraction'] == 0.0 and o['mendable_fraction'] == 0.0


@pytest.mark.parametrize('method', ['oao', 'oaa', 'moaa'])
def test_cascade_oracle_bounds_every_tau_and_is_minimal(method):
    rng = np.random.default_rng(3)
    m = 3
    per_cue, y = _random_cues(rng, 90, m, method, 2)
    weights = [1.0, 0.9]
    o = mt.cascade_oracle(method, per_cue, weights, y, m)
    target = o['gdas_avg_class_rate'] - mt.TAU_TOLERANCE - 1e-12
    assert o['avg_class_rate'] >= target and o['sift_fraction'] > 0
    # no tau of the confidence cascade reaches the level with fewer frames sent on
    taus, fractions, rates = mt._cascade_sweep(method, per_cue, weights, y, m)
    assert np.all(fractions[0][rates >= target] >= o['sift_fraction'] - 1e-12)
    assert o['sift_fraction'] <= mt.cascade_at_gdas(method, per_cue, weights, y, m)['sift_fraction']
    # brute force over how many mendable frames of each place are sent on
    first = decide(method, per_cue[0]).best
    full = decide(method, accumulate(per_cue, weights)).best
    n_j = np.bincount(y, minlength=m)
    mend_j = np.bincount(y[(first != y) & (full == y)], minlength=m)
    start = avg_class_rate(y, first, m)
    grid = np.stack(np.meshgrid(*[np.arange(k + 1) for k in mend_j], indexing='ij'), -1).reshape(-1, m)
    reach = start + (grid / (m * n_j)).sum(axis=1)
    fewest = grid.sum(axis=1)[reach >= target].min()
    assert o['sift_fraction'] == pytest.approx(fewest / len(y))
    assert o['mendable_fraction'] == pytest.approx(mend_j.sum() / len(y))


# --------------------------------------------------------------------------- evaluate_scored
def synthetic_scored(rng, n=80, places=('a', 'b', 'c'), cues=('crfh', 'sift'), n_unknown=5):
    m = len(places)
    y = rng.integers(0, m, n)
    y[:n_unknown] = -1
    labels = [places[j] if j >= 0 else 'elsewhere' for j in y]
    f_oaa, f_oao, dhat, ext, cls, empty = {}, {}, {}, {}, {}, {}
    pairs = [(i, j) for i in range(m) for j in range(i + 1, m)]
    for k, c in enumerate(cues):
        f = rng.normal(-1, 0.7, size=(n, m))
        known = y >= 0
        f[np.flatnonzero(known), y[known]] += rng.uniform(0.5, 2.5, known.sum())
        f_oaa[c] = f
        f_oao[c] = np.stack([(f[:, i] - f[:, j]) / 2 + rng.normal(0, 0.3, n) for i, j in pairs], axis=1)
        dhat[c] = {'moaa': np.full(m, 0.6), 'moaa-oof': np.full(m, 0.4)}
        ext[c] = rng.uniform(1, 2, n) * (1 + 5 * k)
        cls[c] = rng.uniform(0.5, 1, n) * (1 + 5 * k)
        empty[c] = np.zeros(n, bool)
    scored = ScoredSet(list(places), list(cues), y, labels, f_oaa, f_oao, dhat, ext, cls, empty)
    model = SimpleNamespace(places=list(places), cue_names=list(cues), default_method='moaa',
                            weights={mth: [1.0, 0.8][:len(cues)] for mth in METHODS},
                            tau={mth: 0.3 for mth in METHODS}, calibration=Calibration())
    return model, scored


def test_evaluate_scored_layout_and_json():
    model, scored = synthetic_scored(np.random.default_rng(7))
    peers = {'knn': {'avg_class_rate': 0.7, 'accuracy': 0.72, 'aurc': 0.1, 'auroc': 0.8, 'k': 5}}
    r = results.evaluate_scored(model, scored, peers=peers)
    text = json.dumps(r, allow_nan=False)
    assert json.loads(text) == r
    assert r['places'] == ['a', 'b', 'c'] and r['n_test'] == 80 and r['n_unknown_label'] == 5 and r['n_known'] == 75
    assert r['unknown_labels'] == {'elsewhere': 5}
    assert r['peers'] == peers
    for cue in ('crfh', 'sift', 'gdas'):
        for method in METHODS:
            block = r['methods'][cue][method]
            assert set(block) >= {'avg_class_rate', 'accuracy', 'confusion'}
            cm = np.array(block['confusion'])
            assert cm.shape == (3, 3) and cm.sum() == 75
    for method in METHODS:
        c = r['cascade'][method]
        assert set(c) >= {'curve', 'at_gdas', 'at_model_tau', 'oracle'} and 2 <= len(c['curve']) <= mt.MAX_POINTS
        assert c['oracle']['sift_fraction'] <= c['at_gdas']['sift_fraction']
        assert c['oracle']['compute_saving'] >= c['at_gdas']['compute_saving'] - 1e-12
        assert set(c['curve'][0]) == {'tau', 'sift_fraction', 'avg_class_rate'}
        assert set(c['at_gdas']) >= {'tau', 'sift_fraction', 'avg_class_rate', 'compute_saving'}
        assert set(c['at_model_tau']) >= {'tau', 'sift_fraction', 'avg_class_rate'}
        assert c['at_gdas']['avg_class_rate'] >= r['methods']['gdas'][method]['avg_class_rate'] - 0.005 - 1e-12
        assert 0.0 <= c['at_gdas']['sift_fraction'] <= 1.0 and c['at_gdas']['compute_saving'] <= 1.0
        for key in ('confidence', 'confidence_gdas'):
            block = r[key][method]
            assert set(block) >= {'curve', 'aurc', 'auroc', 'risk_coverage'}
            assert set(block['curve'][0]) == {'tau', 'unsure_fraction', 'confident_avg_class_rate',
                                              'soft_avg_class_rate'}
            assert len(block['risk_coverage']) <= mt.MAX_POINTS and block['risk_coverage'][-1]['coverage'] == 1.0
        assert r['confidence'][method]['cue'] == 'crfh' and r['confidence_gdas'][method]['cue'] == 'gdas'
        # same numbers as the scoring module's own summary
        s = method_summary(model, scored, method)
        assert r['methods']['crfh'][method]['avg_class_rate'] == pytest.approx(s['crfh'])
        assert r['methods']['gdas'][method]['avg_class_rate'] == pytest.approx(s['gdas'])
        assert r['cascade'][method]['at_model_tau']['avg_class_rate'] == pytest.approx(s['cascade']['avg_class_rate'])
        assert r['cascade'][method]['at_model_tau']['sift_fraction'] == pytest.approx(
            s['cascade']['second_cue_fraction'])
    assert set(r['timing_ms']) == {'crfh_extract', 'crfh_classify', 'sift_extract', 'sift_classify'}
    assert r['timing_ms']['crfh_extract'] == pytest.approx(np.median(scored.extract_ms['crfh']))
    assert r['timing_ms_mean']['sift_classify'] == pytest.approx(np.mean(scored.classify_ms['sift']))
    # compute saving from the mean timings
    t = r['timing_ms_mean']
    at = r['cascade']['moaa']['at_gdas']
    full = t['crfh_extract'] + t['crfh_classify'] + t['sift_extract'] + t['sift_classify']
    cost = t['crfh_extract'] + t['crfh_classify'] + at['sift_fraction'] * (t['sift_extract'] + t['sift_classify'])
    assert at['compute_saving'] == pytest.approx(1 - cost / full)


def test_evaluate_scored_single_cue_and_nan_to_none():
    model, scored = synthetic_scored(np.random.default_rng(3), cues=('crfh',), n_unknown=0)
    scored.y[:] = 0                                   # one place only, always decided right by OaA
    scored.f_oaa['crfh'][:, 0] += 100.0
    r = results.evaluate_scored(model, scored)
    json.dumps(r, allow_nan=False)
    assert 'gdas' not in r['methods'] and r['cascade'] == {} and r['confidence_gdas'] == {}
    assert r['confidence']['oaa']['curve'][-1]['confident_avg_class_rate'] is None   # nan -> None
    assert r['confidence']['oaa']['auroc'] is None and 'every decision is right' in r['confidence']['oaa']['auroc_note']
    assert r['n_unknown_label'] == 0


def test_nothing_to_rate_is_a_clear_error():
    """Issue 10, item 4: no frame of a known place -> one clear ValueError, not a reshape error."""
    from types import SimpleNamespace

    from place_recognition.evaluation.results import evaluate_scored
    from place_recognition.evaluation.scoring import ScoredSet
    places, cues, n = ['a', 'b'], ['crfh'], 3
    f = {'crfh': np.zeros((n, 2))}
    scored = ScoredSet(places, cues, np.full(n, -1), ['x'] * n, f, {'crfh': np.zeros((n, 1))},
                       {'crfh': {'moaa': np.zeros(2), 'moaa-oof': np.zeros(2)}})
    model = SimpleNamespace(places=places, cue_names=cues, default_method='moaa',
                            weights={m: [1.0] for m in METHODS}, tau={m: 0.1 for m in METHODS},
                            calibration=Calibration())
    with pytest.raises(ValueError, match=r'none of the 3 test frames is of a place the model knows: nothing to rate '
                                         r'\(test labels x; model places a, b\)'):
        evaluate_scored(model, scored)
    empty = ScoredSet(places, cues, np.zeros(0, np.int64), [], {'crfh': np.zeros((0, 2))},
                      {'crfh': np.zeros((0, 1))}, scored.dhat)
    with pytest.raises(ValueError, match='the test set has no frames: nothing to rate'):
        evaluate_scored(model, empty)


def test_imageclef_score_by_hand():
    from place_recognition.evaluation.metrics import imageclef_score
    truth = np.array([0, 1, -1, -1, 2, 0])
    answer = np.array([0, 2, -1, 1, -1, 0])          # right, wrong, unknown right, wrong, unknown on known, right
    s = imageclef_score(truth, answer)
    assert s == {'score': 3 - 0.5 * 3, 'frames': 6, 'per_frame': 1.5 / 6, 'right': 3, 'wrong': 3, 'refrained': 0}
    refrain = np.array([False, True, False, True, True, False])
    s = imageclef_score(truth, answer, refrain)       # the three wrong answers refrained: 0 each
    assert s['score'] == 3.0 and s['refrained'] == 3 and s['wrong'] == 0
    assert imageclef_score(np.zeros(0), np.zeros(0))['per_frame'] is None
