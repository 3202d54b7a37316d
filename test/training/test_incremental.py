"""Incremental update of a model with a new run: new places, weights, history, exact and budget reduction."""
from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from place_recognition.model.place_model import PlaceModel
from place_recognition.svm.multiclass import CueSVM
from place_recognition.training.incremental import UpdateOptions, support_weights, update_folds, update_model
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
        assert new.support_weight.sum() == pytest.approx(before.sum() + len(synth_dataset))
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


def test_update_of_an_update_numbers_frames_after_the_earlier_ones(updated, synth_dataset):
    again = update_model(updated, synth_dataset.subset(range(0, 30, 2)), UpdateOptions(**FAST))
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
    from place_recognition.training.incremental import near_C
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
