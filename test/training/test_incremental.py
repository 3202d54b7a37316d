"""Incremental update of a model with a new run: new places, weights, history, exact and budget reduction."""
from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from place_recognition.model.place_model import PlaceModel
from place_recognition.svm.multiclass import CueSVM
from place_recognition.training.fit import support_weights, update_folds
from place_recognition.training.incremental import UpdateOptions, update_model
from place_recognition.training.reduction import budget_reduce, exact_reduce, feature_keys
from place_recognition.training.train import TrainingOptions, train_model

REPO = Path(__file__).resolve().parents[2]
FAST = dict(every=1, folds=3)


@pytest.fixture(scope='module')
def two_place_model(synth_dataset):
    """A model of alpha and beta only (gamma comes with the update)."""
    known = [i for i, label in enumerate(synth_dataset.labels) if label != 'gamma']
    return train_model(synth_dataset.subset(known), TrainingOptions(cues=('crfh', 'sift'), **FAST))


@pytest.fixture(scope='module')
def updated(two_place_model, synth_dataset):
    return update_model(two_place_model, synth_dataset, UpdateOptions(**FAST))


def test_update_adds_the_new_place_and_keeps_the_old(two_place_model, updated, synth_test_frames):
    assert updated.places == ['alpha', 'beta', 'gamma']
    assert two_place_model.places == ['alpha', 'beta']          # the input model is not changed
    for cue in updated.cues:
        feats = [cue.cue.extract(img) for _, img in synth_test_frames]
        f_oaa, _ = cue.decision(feats)
        truth = np.array([p for p, _ in synth_test_frames])
        assert np.mean(np.argmax(f_oaa, axis=1) == truth) >= 0.9, cue.name


def test_support_weights_account_for_every_frame(two_place_model, updated, synth_dataset):
    """Each support vector stands for some frames; together they stand for all the frames ever trained on."""
    for old, new in zip(two_place_model.cues, updated.cues):
        before = support_weights(old, two_place_model.training, two_place_model.places)
        assert before.sum() == pytest.approx(sum(two_place_model.training['frames_per_place'].values()))
        # the run's alpha and beta frames are the model's own: left out, not counted twice
        assert updated.history[-1]['already_in_model'] == 20 and updated.history[-1]['train_frames'] == 10
        assert new.support_weight.sum() == pytest.approx(before.sum() + len(synth_dataset) - 20)
        assert np.all(np.diff(new.svm.support_) > 0)


def test_history_and_weights_survive_saving_and_old_models_still_load(updated, tmp_path):
    folder = updated.save(tmp_path / 'm')
    loaded = PlaceModel.load(folder)
    assert [h['run'] for h in loaded.history] == [h['run'] for h in updated.history]
    assert len(loaded.history) == 2 and loaded.history[1]['new_places'] == ['gamma']
    sv = loaded.history[1]['support_vectors']
    assert set(sv) == {'crfh', 'sift'} and all(v['after'] <= v['before'] for v in sv.values())
    for a, b in zip(loaded.cues, updated.cues):
        np.testing.assert_array_equal(a.support_weight, b.support_weight)
        np.testing.assert_array_equal(a.svm.support_, b.svm.support_)
    old = PlaceModel.load(REPO / 'models' / 'default')       # written before history and weights existed
    assert old.history == [] and all(c.support_weight is None for c in old.cues)
    w = support_weights(old.cues[0], old.training, old.places)
    assert w.sum() == pytest.approx(old.training['n_train'])


def test_a_broken_support_weight_is_refused(updated, tmp_path):
    folder = updated.save(tmp_path / 'm')
    with np.load(folder / 'crfh.npz') as data:
        arrays = {k: data[k] for k in data.files}
    arrays['support_weight'] = -arrays['support_weight']
    np.savez_compressed(folder / 'crfh.npz', **arrays)
    with pytest.raises(ValueError, match='support_weight'):
        PlaceModel.load(folder)


def test_update_of_an_update_numbers_frames_after_the_earlier_ones(updated, synth_run2):
    again = update_model(updated, synth_run2.subset(range(0, 30, 2)), UpdateOptions(**FAST))
    assert len(again.history) == 3
    n_before = sum(h['train_frames'] for h in updated.history)
    for cue in again.cues:
        new = cue.svm.support_[cue.svm.support_ >= n_before]
        assert np.all(new < n_before + 15)


def test_exact_reduction_leaves_every_decision_unchanged(two_place_model, synth_dataset, synth_test_frames):
    """A run with repeated frames: exact reduction merges the repeats and no decision value moves.

    Both decision functions are evaluated with one kernel value per distinct feature (a repeated feature's
    kernel value computed twice can differ in the last float32 bits of the match kernel's blocks)."""
    repeated = synth_dataset.subset(list(range(len(synth_dataset))) * 2)
    plain = update_model(two_place_model, repeated, UpdateOptions(**FAST))
    exact = update_model(two_place_model, repeated, UpdateOptions(reduce='exact', **FAST))
    for a, b in zip(plain.cues, exact.cues):
        assert len(b.svm.support_) < len(a.svm.support_)
        test = b.cue.bank([b.cue.extract(img) for _, img in synth_test_frames])
        rows = b.cue.pairwise(test, b.support_bank).kernel(b.svm.gamma)
        where = {k: i for i, k in enumerate(feature_keys(b.support_bank))}
        column = np.array([where[k] for k in feature_keys(a.support_bank)])   # every plain SV's feature is kept
        fa, ga = a.svm.decision_function(rows[:, column])
        fb, gb = b.svm.decision_function(rows)
        assert np.max(np.abs(fa - fb)) <= 1e-9 and np.max(np.abs(ga - gb)) <= 1e-9
        assert np.array_equal(np.argmax(fa, 1), np.argmax(fb, 1))
        assert b.support_weight.sum() == pytest.approx(a.support_weight.sum())
    assert exact.weights == plain.weights and exact.tau == pytest.approx(plain.tau)


def test_exact_reduce_on_a_machine_with_repeated_samples(synth_dataset):
    from place_recognition.cues.cue import make_cue
    cue = make_cue('crfh')
    feats = [cue.extract(img) for img in synth_dataset.iter_images()]
    y = np.array([synth_dataset.places.index(label) for label in synth_dataset.labels])
    idx = np.concatenate([np.arange(len(y)), np.arange(0, len(y), 3)])
    bank = cue.bank([feats[i] for i in idx])
    kernel = cue.pairwise(bank).kernel(2.0)
    svm = CueSVM(C=100.0, gamma=2.0).fit(kernel, y[idx], 3)
    keys = feature_keys(bank)
    red = exact_reduce(svm, [keys[i] for i in svm.support_], np.ones(len(svm.support_)))
    assert red.after < red.before
    test = cue.bank(feats[::2])
    rows = cue.pairwise(test, bank).kernel(2.0)
    a = svm.decision_function(rows[:, svm.support_])
    b = red.svm.decision_function(rows[:, red.svm.support_])
    for u, v in zip(a, b):
        assert np.max(np.abs(u - v)) <= 1e-9
    assert red.stands_for.sum() == len(svm.support_)
    # equal features of two places (two frames without SIFT points) are kept apart, exactly
    other = exact_reduce(svm, [b'same'] * len(svm.support_), np.ones(len(svm.support_)))
    assert sorted(other.svm.support_labels_.tolist()) == [0, 1, 2]


def test_feature_keys_tell_equal_features_including_empty_ones():
    from place_recognition.cues.match import DescriptorBank
    a = np.eye(3, 128, dtype=np.float32)
    bank = DescriptorBank.from_sets([a, np.zeros((0, 128), np.float32), a.copy(), a[:2], np.zeros((0, 128))])
    keys = feature_keys(bank)
    assert keys[0] == keys[2] and keys[1] == keys[4] and len(set(keys)) == 3


def test_budget_keeps_at_most_n_per_cue_and_most_decisions(two_place_model, synth_dataset, synth_test_frames):
    full = update_model(two_place_model, synth_dataset, UpdateOptions(**FAST))
    small = update_model(two_place_model, synth_dataset, UpdateOptions(budget=9, **FAST))
    for a, b in zip(full.cues, small.cues):
        assert len(b.svm.support_) <= 9 < len(a.svm.support_)
        assert b.support_weight.sum() == pytest.approx(a.support_weight.sum())
        feats = [a.cue.extract(img) for _, img in synth_test_frames]
        agree = np.mean(np.argmax(a.decision(feats)[0], 1) == np.argmax(b.decision(feats)[0], 1))
        assert agree >= 0.75, (a.name, agree)
    assert small.history[-1]['reduction'] == 'approximate' and small.history[-1]['budget'] == 9


def test_budget_reduce_keeps_every_place_and_respects_the_budget():
    rng = np.random.default_rng(0)
    x = np.concatenate([rng.normal(c, 1.0, (30, 2)) for c in (0, 3, 6)])
    y = np.repeat(np.arange(3), 30)
    kernel = np.exp(-0.5 * ((x[:, None] - x[None]) ** 2).sum(-1))
    svm = CueSVM(C=1.0, gamma=0.5).fit(kernel, y, 3)
    red = budget_reduce(svm, kernel, y, np.ones(90), np.ones(90), 12)
    assert len(svm.support_) > 30 and red.after <= 12 and set(red.svm.support_labels_.tolist()) == {0, 1, 2}
    assert red.stands_for.sum() == pytest.approx(90)
    agree = np.mean(np.argmax(svm.decision_function(kernel[:, svm.support_])[0], 1)
                    == np.argmax(red.svm.decision_function(kernel[:, red.svm.support_])[0], 1))
    assert agree >= 0.85
    with pytest.raises(ValueError, match='one per place'):
        budget_reduce(svm, kernel, y, np.ones(90), np.ones(90), 2)


def test_budget_reduce_with_two_places_of_frames_without_a_feature():
    """Frames with no SIFT point have no kernel value with any frame: the OaO machine of two places made only of
    such frames had nothing to solve for ("Singular matrix" from `update --budget`); its coefficients are 0 now."""
    rng = np.random.default_rng(2)
    x = np.concatenate([rng.normal(c, 1.0, (12, 2)) for c in (0, 3, 6)])
    y = np.r_[np.repeat(np.arange(3), 12), 3, 3, 4, 4]
    kernel = np.zeros((40, 40))
    kernel[:36, :36] = np.exp(-0.5 * ((x[:, None] - x[None]) ** 2).sum(-1))     # the last four: empty features
    svm = CueSVM(C=1.0, gamma=0.5).fit(kernel, y, 5)
    red = budget_reduce(svm, kernel, y, np.ones(40), np.ones(40), 8)
    assert red.after <= 8 and np.all(np.isfinite(red.svm.coef_)) and np.all(np.isfinite(red.svm.intercept_))
    pair = next(k for k, p in enumerate(red.svm.pairs_.tolist()) if sorted(p) == [3, 4])
    assert np.all(red.svm.coef_[:, 5 + pair] == 0.0)


def test_sample_weight_two_is_a_repeated_sample():
    """A sample of weight 2 gives the machine that the sample given twice gives (libsvm's per-sample C)."""
    rng = np.random.default_rng(1)
    x = np.concatenate([rng.normal(c, 1.2, (15, 2)) for c in (0, 2)])
    y = np.repeat([0, 1], 15)
    k = lambda a, b: np.exp(-0.5 * ((a[:, None] - b[None]) ** 2).sum(-1))   # noqa: E731
    twice = np.concatenate([np.arange(30), np.arange(0, 30, 2)])
    weight = np.where(np.arange(30) % 2 == 0, 2.0, 1.0)
    a = CueSVM(C=1.0).fit(k(x[twice], x[twice]), y[twice], 2)
    b = CueSVM(C=1.0).fit(k(x, x), y, 2, sample_weight=weight)
    grid = rng.normal(1, 2, (40, 2))
    fa = a.decision_function(k(grid, x[twice][a.support_]))[0]
    fb = b.decision_function(k(grid, x[b.support_]))[0]
    assert np.max(np.abs(fa - fb)) < 1e-2
    plain = CueSVM(C=1.0).fit(k(x, x), y, 2)
    ones = CueSVM(C=1.0).fit(k(x, x), y, 2, sample_weight=np.ones(30))
    np.testing.assert_allclose(plain.coef_, ones.coef_)
    with pytest.raises(ValueError, match='sample_weight'):
        CueSVM().fit(k(x, x), y, 2, sample_weight=np.zeros(30))


def test_update_folds_train_on_every_place_and_hold_out_every_sample():
    y = np.array([0] * 6 + [1] * 5 + [2] * 2 + [0] * 4 + [1] * 3 + [3] * 1)
    old = np.arange(len(y)) < 13
    for contiguous in (False, True):
        splits = update_folds(y, old, 5, 0, contiguous)
        held = np.concatenate([t for _, t in splits])
        assert sorted(held.tolist()) == [i for i in range(len(y)) if y[i] != 3]
        for train, test in splits:
            assert set(y[train].tolist()) == {0, 1, 2, 3}
            assert not set(train.tolist()) & set(test.tolist())
    assert [t.tolist() for _, t in update_folds(y, old, 5, 0)] == [t.tolist() for _, t in update_folds(y, old, 5, 0)]


@pytest.mark.parametrize('kwargs, message', [
    (dict(budget=5, reduce='exact'), 'either a budget'),
    (dict(reduce='approximate'), 'needs a budget'),
    (dict(reduce='lossy'), 'reduce must be'),
    (dict(budget=1), 'budget must be'),
    (dict(sv_weight='half'), 'sv_weight'),
    (dict(folds=1), 'folds'),
    (dict(grid='wide'), 'grid must be'),
])
def test_update_options_refuse_bad_values(kwargs, message):
    with pytest.raises(ValueError, match=message):
        UpdateOptions(**kwargs)


def test_the_near_grid_is_the_models_point_and_its_neighbours(two_place_model, updated):
    from place_recognition.training.folds import near_C
    assert near_C((0.1, 1.0, 10.0, 100.0, 1000.0), 10.0) == [1.0, 10.0, 100.0]
    assert near_C((0.1, 1.0, 10.0, 100.0, 1000.0), 0.1) == [0.1, 1.0]
    for old in two_place_model.cues:
        grid = updated.training['cross_validation'][old.name]['grid']
        assert {row['C'] for row in grid} == set(near_C((0.1, 1.0, 10.0, 100.0, 1000.0), old.svm.C))
        assert len({row['gamma'] for row in grid}) <= 3


def test_a_new_place_with_one_frame_is_refused(two_place_model, synth_dataset):
    one_gamma = [i for i, label in enumerate(synth_dataset.labels) if label != 'gamma'][:12] + [20]
    with pytest.raises(ValueError, match="new place 'gamma'"):
        update_model(two_place_model, synth_dataset.subset(one_gamma), UpdateOptions(**FAST))


# --------------------------------------------------------------------------- runs from another camera
def _frames_dataset(images, labels, root):
    from place_recognition.data.dataset import Dataset
    return Dataset(names=[f'{root}/{i:03d}.png' for i in range(len(images))], labels=list(labels), root=root,
                   _frames=list(images))


def test_a_run_at_another_frame_size_updates_the_model_as_the_run_resized_by_hand(two_place_model, synth_dataset):
    """A run at twice the model's frame size: resized to the model's size before extraction (as classify
    resizes), so the updated model is the one the same run resized by hand gives; the history says so."""
    import cv2

    from place_recognition.data.framesize import conform
    size = two_place_model.frame_size
    images = [cv2.resize(im, None, fx=2, fy=2, interpolation=cv2.INTER_LINEAR) for im in synth_dataset.iter_images()]
    big = _frames_dataset(images, synth_dataset.labels, 'big')
    by_hand = _frames_dataset([conform(im, size)[0] for im in images], synth_dataset.labels, 'by-hand')
    a = update_model(two_place_model, big, UpdateOptions(**FAST))
    b = update_model(two_place_model, by_hand, UpdateOptions(**FAST))
    for x, y in zip(a.cues, b.cues):
        np.testing.assert_array_equal(x.svm.coef_, y.svm.coef_)
        np.testing.assert_array_equal(x.svm.support_, y.svm.support_)
    assert a.weights == b.weights and a.frame_size == size
    facts = a.history[-1]['frame_sizes']
    assert facts['resized_frames'] == len(big) and facts['frame_size'] == list(size)
    assert facts['frame_sizes'] == {f'{2 * size[0]}x{2 * size[1]}': len(big)}
    assert b.history[-1]['frame_sizes']['resized_frames'] == 0
    from place_recognition.cli.common import frame_size_notes
    assert frame_size_notes(facts) == [f'note: resized {len(big)} frame(s) of {2 * size[0]}x{2 * size[1]} to '
                                       f'{size[0]}x{size[1]} (the frame size is {size[0]}x{size[1]})']


def test_a_run_of_another_aspect_ratio_is_resized_to_the_width_with_a_note(two_place_model, synth_dataset):
    import cv2
    w, h = two_place_model.frame_size
    images = [cv2.resize(im, (2 * w, h), interpolation=cv2.INTER_LINEAR) for im in synth_dataset.iter_images()]
    wide = update_model(two_place_model, _frames_dataset(images, synth_dataset.labels, 'wide'),
                        UpdateOptions(**FAST))
    from place_recognition.cli.common import frame_size_notes
    note, = frame_size_notes(wide.history[-1]['frame_sizes'])
    assert f'to {w}x{h // 2}' in note and 'aspect ratio 2:1 is not the 1:1' in note and 'less above and below' in note


def test_a_run_too_narrow_to_enlarge_is_refused_naming_its_first_frame(two_place_model, synth_dataset):
    import cv2
    images = [cv2.resize(im, (40, 40), interpolation=cv2.INTER_AREA) for im in synth_dataset.iter_images()]
    small = _frames_dataset(images, synth_dataset.labels, 'small')
    with pytest.raises(ValueError, match=r'small: frame small/000\.png: 40x40 \(30 frame\(s\) of the run\) is more '
                                         r'than 2 times narrower than the 96x96 frames the model was trained on'):
        update_model(two_place_model, small, UpdateOptions(**FAST))


def test_train_takes_a_minority_of_frames_at_another_size_resized_to_the_most_common(synth_dataset):
    import cv2
    images = list(synth_dataset.iter_images())
    mixed = [cv2.resize(im, None, fx=2, fy=2) if i % 5 == 0 else im for i, im in enumerate(images)]
    model = train_model(_frames_dataset(mixed, synth_dataset.labels, 'mixed'), TrainingOptions(cues=('crfh',), **FAST))
    assert model.frame_size == (96, 96)
    assert model.training['frame_sizes']['resized_frames'] == 6
    assert 'frame_sizes' not in train_model(synth_dataset, TrainingOptions(cues=('crfh',), **FAST)).training


# --------------------------------------------------------------------------- the search, the weights, the budget
class _RingStats:
    """RBF kernel inputs of points on three concentric rings: wide kernels (small gamma) cannot tell the rings
    apart, so cross-validation rises towards the large gammas of the grid."""

    def __init__(self, seed: int = 0):
        rng = np.random.default_rng(seed)
        self.y = np.repeat(np.arange(3), 40)
        angle = rng.uniform(0, 2 * np.pi, len(self.y))
        radius = self.y + 1.0 + rng.normal(0, 0.25, len(self.y))
        x = np.stack([radius * np.cos(angle), radius * np.sin(angle)], 1)
        self.d = ((x[:, None] - x[None]) ** 2).sum(-1)

    def gamma_grid(self):
        return [0.003, 0.01, 0.03, 0.1, 0.3, 1.0, 3.0]

    def kernel(self, gamma):
        return np.exp(-gamma * self.d)


def test_the_climb_reaches_the_whole_grids_choice_where_the_near_grid_cannot():
    """From a model's choice at the grid's corner, the near grid stays there; the climb reaches the point the
    whole grid chooses, cross-validating fewer points."""
    from place_recognition.training.folds import climb, cross_validate, folds_for, search_kernel_parameters
    stats = _RingStats()
    splits = folds_for(stats.y, 4, 0)
    C_grid = (0.1, 1.0, 10.0, 100.0, 1000.0)
    full = cross_validate(stats, stats.y, 3, splits, C_grid)
    start = (0.1, 0.003)
    near = search_kernel_parameters(stats, stats.y, 3, splits, C_grid, 'near', start)
    up = climb(stats, stats.y, 3, splits, C_grid, start)
    assert (up.C, up.gamma) == (full.C, full.gamma)
    assert (near.C, near.gamma) != (full.C, full.gamma) and near.gamma <= 0.01
    best = max(r['oof_avg_class_rate'] for r in full.table)
    assert max(r['oof_avg_class_rate'] for r in near.table) < best - 0.1
    assert len(up.table) < len(full.table)
    np.testing.assert_array_equal(up.oof.f_oaa, full.oof.f_oaa)
    assert search_kernel_parameters(stats, stats.y, 3, splits, C_grid, 'climb', start).gamma == full.gamma
    # without a model's choice (train) every search is the whole grid
    assert search_kernel_parameters(stats, stats.y, 3, splits, C_grid, 'climb', None).table == full.table


def test_reference_weights_keep_each_cues_say_when_its_scores_flatten():
    from place_recognition.training.fit import reference_weights
    before = {'moaa': [0.4, 0.2]}
    after = {'moaa': [0.4, 0.1]}       # the second cue's scores now half as spread: twice the weight
    assert reference_weights(before, {'moaa': [1.0, 1.5]}, after) == {'moaa': [1.0, 3.0]}
    assert reference_weights({'moaa': [0.4, float('nan')]}, {'moaa': [1.0, 1.5]}, after) == {'moaa': [1.0, 1.5]}


def test_choose_weights_prefers_the_reference_among_the_weights_within_one_standard_error():
    from place_recognition.training.choices import WEIGHT_GRID, choose_weights
    rng = np.random.default_rng(3)
    y = rng.integers(0, 3, 60)
    a = rng.normal(0, 1, (60, 3))
    b = a + rng.normal(0, 1e-3, (60, 3))      # two cues alike: every weight gives the same decisions
    assert choose_weights('oaa', [a, b], y, 3) == [1.0, 1.0]
    assert choose_weights('oaa', [a, b], y, 3, [1.0, 4.0]) == [1.0, 4.0]
    assert choose_weights('oaa', [a, b], y, 3, [1.0, 100.0]) == [1.0, max(WEIGHT_GRID)]


def test_an_update_records_its_search_and_weights_rules(two_place_model, updated):
    cv = updated.training['cross_validation']
    assert all(v['search'] == 'climb' for v in cv.values())
    assert updated.training['incremental']['weights'] == 'scale'
    assert updated.history[-1]['search'] == 'climb'


def test_a_default_method_kept_from_the_model_is_replaced_when_unsound_and_refused_when_asked(
        two_place_model, synth_dataset, monkeypatch):
    """One rule for train and update: a default method asked for is refused when training finds it unsound;
    one kept from the model is replaced by moaa, and the record says so."""
    import dataclasses

    from place_recognition.training import fit
    model = dataclasses.replace(two_place_model, default_method='moaa-oof')
    monkeypatch.setattr(fit, 'moaa_oof_problem', lambda margins, places, n: 'a constructed reason')
    out = update_model(model, synth_dataset, UpdateOptions(**FAST))
    assert out.default_method == 'moaa'
    assert out.training['default_method_replaced'] == {'was': 'moaa-oof', 'now': 'moaa',
                                                       'why': 'crfh: a constructed reason; sift: a constructed reason'}
    with pytest.raises(ValueError, match='default method moaa-oof is not usable on this training set'):
        update_model(model, synth_dataset, UpdateOptions(default_method='moaa-oof', **FAST))
    with pytest.raises(ValueError, match='default method moaa-oof is not usable on this training set'):
        train_model(synth_dataset, TrainingOptions(default_method='moaa-oof', **FAST))


def test_a_budget_keeps_every_place_in_every_cue(two_place_model, synth_dataset):
    """Even a budget of one support vector per place keeps every place (old and new) in every cue, and the
    kept support vectors stand for every frame ever trained on."""
    small = update_model(two_place_model, synth_dataset, UpdateOptions(budget=3, **FAST))
    for cue in small.cues:
        assert len(cue.svm.support_) <= 3
        assert set(cue.svm.support_labels_.tolist()) == {0, 1, 2}
        assert cue.support_weight.sum() == pytest.approx(
            sum(two_place_model.training['frames_per_place'].values()) + small.history[-1]['train_frames'])


@pytest.mark.parametrize('rule', ['project', 'retrain'])
def test_budget_rules_keep_every_place_and_the_projection_stays_nearer_the_full_machine(rule):
    rng = np.random.default_rng(0)
    x = np.concatenate([rng.normal(c, 1.0, (30, 2)) for c in (0, 3, 6)] + [rng.normal(9, 0.3, (4, 2))])
    y = np.concatenate([np.repeat(np.arange(3), 30), np.full(4, 3)])
    kernel = np.exp(-0.5 * ((x[:, None] - x[None]) ** 2).sum(-1))
    svm = CueSVM(C=1.0, gamma=0.5).fit(kernel, y, 4)
    full = np.argmax(svm.decision_function(kernel[:, svm.support_])[0], 1)
    agree = {}
    for r in ('project', 'retrain'):
        red = budget_reduce(svm, kernel, y, np.ones(len(y)), np.ones(len(y)), 12, r)
        assert red.after <= 12 and set(red.svm.support_labels_.tolist()) == {0, 1, 2, 3}
        assert red.stands_for.sum() == pytest.approx(len(y))
        agree[r] = np.mean(full == np.argmax(red.svm.decision_function(kernel[:, red.svm.support_])[0], 1))
    assert agree['project'] >= agree['retrain'] and agree[rule] >= 0.85, agree


def test_an_update_of_a_model_that_kept_every_frame_cross_validates_as_batch_training(synth_dataset):
    """The update's folds are train's over kept and new samples alike: where the model kept every frame as a
    support vector (each standing for itself; a small C keeps them all), the update cross-validates exactly
    as training on all the frames; the earlier rule (kept and new samples dealt apart) does not."""
    small_C = dict(C_grid=(0.1,), **FAST)
    known = [i for i, label in enumerate(synth_dataset.labels) if label != 'gamma']
    prior = train_model(synth_dataset.subset(known), TrainingOptions(cues=('crfh', 'sift'), **small_C))
    assert all(len(c.svm.support_) == len(known) for c in prior.cues)
    run = synth_dataset.subset([i for i, label in enumerate(synth_dataset.labels) if label == 'gamma'])
    upd = update_model(prior, run, UpdateOptions(grid='full', **small_C))
    batch = train_model(synth_dataset, TrainingOptions(cues=('crfh', 'sift'), **small_C))
    dealt = update_model(prior, run, UpdateOptions(grid='full', fold_rule='dealt', **small_C))
    for u, b, d in zip(upd.cues, batch.cues, dealt.cues):    # Dhat_oof: the mean out-of-fold value per place
        assert (u.svm.C, u.svm.gamma) == (b.svm.C, b.svm.gamma)
        np.testing.assert_allclose(u.dhat_oof, b.dhat_oof, rtol=1e-9, atol=1e-12)
        assert not np.allclose(d.dhat_oof, b.dhat_oof, rtol=1e-6)


def test_train_calibrates_on_places_left_out_and_an_update_on_its_held_out_frames_alone(synth_model, updated):
    """The one fitting path: from nothing (three places) each place is left out in turn as unknown frames of
    the calibration; an update calibrates on its held-out known frames alone (no place left out, no other
    building)."""
    trained = synth_model.training['calibration']
    assert trained['unknown_frames'] == {'place left out': len(synth_model.training['frame_digests'])}
    assert synth_model.training['other_building'] is None
    upd = updated.training['calibration']
    assert upd['unknown_frames'] == {} and 'other_building' not in updated.training


def test_an_update_keeps_the_novelty_rule_the_model_was_trained_with(synth_model, synth_run2):
    """An update has no unknown frames to choose a rule on: it recalibrates the thresholds under the model's own
    rule (chosen on another building, or asked for), never the package's rule for a model without one."""
    from dataclasses import replace
    trained = synth_model.calibration.novelty
    assert trained.combine == 'min' and trained.first_far is not None
    plain = update_model(synth_model, synth_run2, UpdateOptions(**FAST))
    assert (plain.calibration.novelty.combine, plain.calibration.novelty.first_far) == ('min', trained.first_far)
    assert plain.calibration.novelty.send_rate == plain.calibration.novelty.rate
    # a model whose rule was chosen on another building: SIFT alone decides, CRFH sends above its median
    chose = PlaceModel(**{**synth_model.__dict__, 'calibration': replace(
        synth_model.calibration, novelty=replace(trained, combine='last', send_rate=0.5, first_far=None))})
    kept = update_model(chose, synth_run2, UpdateOptions(**FAST))
    nov = kept.calibration.novelty
    assert (nov.combine, nov.send_rate, nov.first_far) == ('last', 0.5, None)
    assert kept.training['calibration']['novelty_choice']['rule'].startswith('kept from the model')
    assert nov.threshold != trained.threshold or nov.center != trained.center     # recalibrated, not copied


def test_an_update_leaves_out_frames_the_model_was_trained_on_and_refuses_one_labelled_otherwise(
        two_place_model, synth_dataset, synth_run2, tmp_path):
    """A frame the model already holds would count twice: it is left out of the run (and counted in the history);
    a run of nothing else is refused, and so is such a frame under another label than the model learned."""
    import shutil
    alpha = [i for i, label in enumerate(synth_dataset.labels) if label == 'alpha']
    with pytest.raises(ValueError, match='every frame of the run is a frame the model was trained on'):
        update_model(two_place_model, synth_dataset.subset(alpha), UpdateOptions(**FAST))
    with pytest.raises(ValueError, match='every frame of the run is a frame the model was trained on'):
        update_model(two_place_model, synth_dataset.subset(alpha), UpdateOptions(every=2, folds=3))
    # at --every 2 the frames it picks are all the model's, the others new: the error says a smaller --every adds them
    from place_recognition.data.folders import load_list_file
    fresh = sorted((Path(synth_run2.root) / 'alpha').glob('*.png'))[:len(alpha)]
    mixed = tmp_path / 'mixed.lst'
    mixed.write_text(''.join(f'{synth_dataset.path(i)} alpha\n{new} alpha\n' for i, new in zip(alpha, fresh)))
    with pytest.raises(ValueError, match=rf'each of the {len(fresh)} frames of the run that --every 2 picks is a '
                                         rf'frame the model was trained on .*; {len(fresh)} of its other {len(fresh)} '
                                         r'frames are new to the model: a smaller --every \(e.g. 1\) picks them'):
        update_model(two_place_model, load_list_file(str(mixed)), UpdateOptions(every=2, folds=3))
    # the model's alpha frame 000 copied into beta's folder of a new run
    run = tmp_path / 'run'
    shutil.copytree(synth_run2.root, run)
    shutil.copy(synth_dataset.path(alpha[0]), run / 'beta' / 'copy.png')
    from place_recognition.data.folders import load_place_folders
    with pytest.raises(ValueError, match=r"copy.png: the same image as a frame the model was trained on as 'alpha', "
                                         r"labelled 'beta' here"):
        update_model(two_place_model, load_place_folders(str(run)), UpdateOptions(**FAST))
    (run / 'beta' / 'copy.png').unlink()
    shutil.copy(synth_dataset.path(alpha[0]), run / 'alpha' / 'copy.png')      # the same label: left out
    again = update_model(two_place_model, load_place_folders(str(run)), UpdateOptions(**FAST))
    assert again.history[-1]['already_in_model'] == 1 and again.history[-1]['train_frames'] == 30


def test_an_update_keeps_the_models_check_of_its_places_left_out_and_names_the_places_it_never_saw(
        two_place_model, updated):
    """An update leaves no place out: whether the filtered answer may vouch stays what training showed, and a
    model that vouches says which of its places that check never saw."""
    before = two_place_model.training['calibration']['filtered_reliable']
    after = updated.training['calibration']['filtered_reliable']
    for method, facts in after.items():
        assert facts['vouches'] == before[method]['vouches']
        assert facts['left_out_frames'] == before[method]['left_out_frames']
        assert facts['left_out_flagged_share'] == before[method]['left_out_flagged_share']
        assert facts['vouches_why'].startswith(before[method]['vouches_why'])
        if facts['vouches']:
            assert facts['vouches_why'].endswith('(kept from the model updated; the places it adds were never '
                                                 'left out: gamma)')
        assert (updated.calibration.evidence.reliable[method] is None) == (not facts['vouches'])
