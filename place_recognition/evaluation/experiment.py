"""The paper's experiments on any labelled sequence: train (or load), score every test frame once, evaluate.

`run_experiment` trains on one data set and evaluates on another, with the peer baselines trained on
exactly the same training frames and features; `evaluate_model` evaluates a saved model, its peers
trained on the model's support vectors (with C chosen by cross-validation nearly every training frame
is one; the result says how many).
"""
from __future__ import annotations

import numpy as np

from place_recognition.cues.cue import make_cue
from place_recognition.data.dataset import every_nth
from place_recognition.evaluation.results import evaluate_scored, nothing_to_rate
from place_recognition.evaluation.scoring import ScoredSet, score_dataset
from place_recognition.training.extraction import extract_features
from place_recognition.training.fit import check_other_building
from place_recognition.training.train import TrainingOptions, train_model


def peer_results(train_features: dict, y_train: np.ndarray, model, scored: ScoredSet,
                 progress: bool = False) -> dict:
    """Platt (on the CRFH SVM's C and gamma) and bag-of-words peers on the same frames: name -> summary."""
    from place_recognition.evaluation.peers import BagOfWordsPeer, PlattPeer
    known = scored.known
    y, m = scored.y[known], len(model.places)
    out = {}
    if 'crfh' in train_features and 'crfh' in scored.features:
        c = model.cue('crfh')
        peer = PlattPeer(C=c.svm.C, gamma=c.svm.gamma).fit(c.cue.bank(train_features['crfh']), y_train, m)
        pred, conf, ms = peer.predict(c.cue.bank([f for f, k in zip(scored.features['crfh'], known) if k]))
        out['platt'] = _summary('platt', pred, conf, ms, y, m, {'on': 'crfh', 'C': c.svm.C, 'gamma': c.svm.gamma})
    if 'sift' in train_features and 'sift' in scored.features:
        s = model.cue('sift')
        peer = BagOfWordsPeer().fit(s.cue.bank(train_features['sift']), y_train, m)
        pred, conf, ms = peer.predict(s.cue.bank([f for f, k in zip(scored.features['sift'], known) if k]))
        out['bow'] = _summary('bow', pred, conf, ms, y, m, getattr(peer, 'info_', {}))
    return out


def _summary(name, pred, conf, ms, y, m, info) -> dict:
    from place_recognition.evaluation.peers import PeerResult
    return PeerResult(name, np.asarray(pred), np.asarray(conf), 0.0, np.asarray(ms), dict(info)).summary(y, m)


def check_test_set(test_set, places) -> None:
    """Fail before any work (ValueError, one line) when no frame of `test_set` could be rated."""
    labels = list(getattr(test_set, 'labels', []))
    if not set(labels) & set(places):
        raise ValueError(nothing_to_rate(len(labels), sorted(set(labels)), list(places)))


def score_unknown(model, unknown_set, progress: bool = False):
    """Score frames of places the model must not know; their labels are ignored (all count as unknown)."""
    if unknown_set is None:
        return None
    scored = score_dataset(model, unknown_set, progress=progress)
    scored.y[:] = -1
    return scored


def run_experiment(train_set, test_set, options: TrainingOptions | None = None, peers: bool = True,
                   unknown_set=None, temporal: bool = False, other_building=None,
                   other_building_from: str | None = None) -> tuple:
    """Train on `train_set` (every options.every-th frame per place), evaluate on all of `test_set`
    (and on `unknown_set`, frames of places the model must not know, for the open-set figures);
    `other_building`: frames of another building for the calibration (`train_model`)."""
    opt = options or TrainingOptions()
    if other_building is not None:
        check_other_building(train_set, other_building)         # before any extraction
    if len(train_set) == 0:
        raise ValueError('the training set has no frames')
    check_test_set(test_set, train_set.places)
    train = every_nth(train_set, opt.every)
    cues = [make_cue(n, opt.cue_configs.get(n)) for n in opt.cues]
    features = extract_features(train, cues, opt.progress, opt.workers)
    model = train_model(train, opt, features=features, sequence=train_set, other_building=other_building,
                        other_building_from=other_building_from)
    model.training['dataset'] = str(getattr(train_set, 'root', ''))
    model.training['n_frames'] = len(train_set)
    scored = score_dataset(model, test_set, progress=opt.progress, keep_features=peers)
    y_train = np.array([model.places.index(label) for label in train.labels], np.int64)
    peer = peer_results(features, y_train, model, scored, opt.progress) if peers else {}
    meta = {'train': str(getattr(train_set, 'root', '')), 'test': str(getattr(test_set, 'root', '')),
            'n_train': len(train), 'every': opt.every,
            'peers_trained_on': 'the same training frames' if peers else 'no peers (not asked for)',
            'train_skipped': dict(getattr(train_set, 'skipped', {}) or {}),
            'test_skipped': dict(getattr(test_set, 'skipped', {}) or {})}
    if unknown_set is not None:
        meta['unknown'] = str(getattr(unknown_set, 'root', ''))
    unknown = score_unknown(model, unknown_set, opt.progress)
    return model, evaluate_scored(model, scored, peers=peer, meta=meta, unknown_scored=unknown, temporal=temporal)


def evaluate_model(model, test_set, progress: bool = False, peers: bool = True, unknown_set=None,
                   temporal: bool = False) -> dict:
    """Evaluate a saved model on `test_set`; peers are trained on the model's support vectors."""
    check_test_set(test_set, model.places)
    scored = score_dataset(model, test_set, progress=progress, keep_features=peers)
    peer, n_sv = {}, {}
    if peers:
        # Every cue has its own support set: each peer is trained on its own cue's support vectors.
        for c in model.cues:
            bank = c.support_bank
            support = [bank[i] if c.name == 'sift' else _histogram(bank[i]) for i in range(len(bank))]
            n_sv[c.name] = len(bank)
            peer.update(peer_results({c.name: support}, c.svm.support_labels_, model, scored, progress))
    meta = {'test': str(getattr(test_set, 'root', '')), 'model_training': model.training.get('dataset', ''),
            'peers_trained_on': ('the support vectors of the model: ' + ', '.join(f'{c} {n}' for c, n in n_sv.items())
                                 if peers else 'no peers (not asked for)'),
            'test_skipped': dict(getattr(test_set, 'skipped', {}) or {})}
    if unknown_set is not None:
        meta['unknown'] = str(getattr(unknown_set, 'root', ''))
    unknown = score_unknown(model, unknown_set, progress)
    return evaluate_scored(model, scored, peers=peer, meta=meta, unknown_scored=unknown, temporal=temporal)


class _histogram:
    """(keys, values) of a support histogram in the shape HistogramBank.from_histograms reads."""

    def __init__(self, pair):
        self.keys, self.values = pair
