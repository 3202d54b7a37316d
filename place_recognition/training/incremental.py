"""Update a trained model with a new run, without the frames of the runs it was trained on.

The fixed-partition incremental SVM (Luo, Pronobis, Caputo and Jensfelt, IROS 2007): the support
vectors of the model stand for the data it was trained on (a machine trained on its support vectors
alone is the machine trained on all its frames), so the new machines of each cue are trained on the old
support vectors (their features are the model's support bank) plus the new run's frames.

Weights. Each old support vector stands for some training frames: the frames of its place that it
replaced, written in the model as `support_weight` (a model trained once, with no such array, has its
place's training frames spread evenly over the place's support vectors). With `sv_weight='count'` (the
default) it enters the new machines with that weight as a per-sample C (libsvm's
`sample_weight`: 0 <= alpha_i <= C w_i) and in the means Dhat; so an old run of 200 frames kept as 60
support vectors still counts as 200 frames against the new run's frames instead of 60 (Rueping 2001
weights old support vectors the same way). `sv_weight='one'` treats them as ordinary frames. After
training, every training sample hands its frames to the most similar support vector of its place, so
the new model's `support_weight` again says how many frames each one stands for.

Choices, as `train.train_model` makes them, on the new run's frames plus the kept support vectors:
1. C and gamma per cue by cross-validation: shuffled folds dealt per place over both (the kept support
   vectors are held out in turn as well, so a choice that forgets the old runs is penalised). By default
   (`grid='near'`) over the grid points next to the model's C and gamma (3 x 3 instead of 5 x 6 or 5 x 5):
   the cross-validation fits are most of an update's time, and each update can still move the choice
   by a grid step; `grid='full'` searches the whole grid as `train` does.
2. Dhat_oof, the G-DAS weights, tau and the calibration (novelty, `reliable`, the temporal filter's
   temperatures and gate) on held-out decisions of both: contiguous stretches of the new run, and the kept
   support vectors in their training order, each held out by machines trained on the rest.
3. The temporal filter's transitions from the new run's sequence (places it never visits keep the
   smoothed prior).
With a reduction the held-out machines are reduced the same way (the budget scaled to their share of
the samples), so the calibration sees decisions like the saved model's.

New places: places of the run the model does not know are appended to its places; the old support
vectors keep their labels and the new machines learn the new places from the run. Places absent from the
run stay, learned from their kept support vectors only.

The model's `history` gains one entry per update: the run, its frames, new places, the support vectors
per cue before and after reduction, and the seconds the update took.
"""
from __future__ import annotations

import datetime as _dt
import time
from dataclasses import dataclass
from typing import Sequence

import numpy as np
import sklearn

from place_recognition.cues.cue import make_cue
from place_recognition.data.framesize import TOLERANCE, common_size
from place_recognition.model.place_model import CueModel, PlaceModel
from place_recognition.reliability.novelty import DEFAULT_TARGET_PRECISION, DEFAULT_UNKNOWN_RATE, UNKNOWN
from place_recognition.reliability.temporal import sequence_times
from place_recognition.runtime.gdas import accumulate
from place_recognition.svm.multiclass import METHODS, CueSVM, decide
from place_recognition.svm.rates import avg_class_rate
from place_recognition.training.choices import choose_tau, choose_weights
from place_recognition.training.extraction import available_cores, extract_features
from place_recognition.training.folds import (
    C_GRID,
    OutOfFold,
    _assemble,
    _parallel_map,
    cross_validate,
    moaa_oof_margins,
    moaa_oof_problem,
)
from place_recognition.training.reduction import Reduction, budget_reduce, exact_reduce, feature_keys
from place_recognition.training.train import frame_digests
from place_recognition.util.checks import InvalidOption, check_fps, is_whole

REDUCTIONS = ('exact', 'approximate')
SV_WEIGHTS = ('count', 'one')
GRIDS = ('near', 'full')


class _NearGrid:
    """Kernel inputs whose gamma grid is the grid point nearest the model's gamma and its two neighbours."""

    def __init__(self, stats, gamma: float):
        self.stats = stats
        grid = list(stats.gamma_grid())
        i = int(np.argmin([abs(np.log(g / gamma)) for g in grid]))
        self.grid = grid[max(0, i - 1):i + 2]

    def gamma_grid(self) -> list[float]:
        return self.grid

    def kernel(self, gamma: float) -> np.ndarray:
        return self.stats.kernel(gamma)


def near_C(C_grid: Sequence[float], C: float) -> list[float]:
    """The grid C nearest the model's C and its two neighbours."""
    grid = sorted(float(c) for c in C_grid)
    i = int(np.argmin([abs(np.log(c / C)) for c in grid]))
    return grid[max(0, i - 1):i + 2]


@dataclass
class UpdateOptions:
    """How `update_model` adds a run. `unknown_rate`, `target_precision` and `fps` default to the model's."""

    every: int = 5
    folds: int = 5
    seed: int = 0
    C_grid: Sequence[float] = C_GRID
    reduce: str | None = None        # None, 'exact' or 'approximate' ('approximate' needs a budget)
    budget: int | None = None        # at most this many support vectors per cue (implies 'approximate')
    sv_weight: str = 'count'         # old support vectors weighted by the frames they stand for, or 'one'
    grid: str = 'near'               # C x gamma searched: the model's grid point and its neighbours, or 'full'
    unknown_rate: float | None = None
    target_precision: float | None = None
    fps: float | None = None
    progress: bool = False
    workers: int | None = 1

    def __post_init__(self) -> None:
        """Refuse bad options before any work: an `InvalidOption` naming the field (one line each)."""
        for name, low in (('every', 1), ('folds', 2)):
            value = getattr(self, name)
            if not is_whole(value):
                raise InvalidOption(name, f'must be a whole number, got {value!r}')
            if value < low:
                raise InvalidOption(name, f'must be >= {low}, got {value}')
        if not is_whole(self.seed) or not 0 <= self.seed < 2 ** 32:
            raise InvalidOption('seed', f'must be a whole number from 0 to 2**32 - 1, got {self.seed!r}')
        if self.workers is not None and (not is_whole(self.workers) or self.workers < 1):
            raise InvalidOption('workers', f'must be a whole number >= 1, got {self.workers!r}')
        if self.reduce is not None and self.reduce not in REDUCTIONS:
            raise InvalidOption('reduce', f"must be one of {', '.join(REDUCTIONS)}, got {self.reduce!r}")
        if self.budget is not None:
            if not is_whole(self.budget) or self.budget < 2:
                raise InvalidOption('budget', f'must be a whole number of support vectors >= 2, got {self.budget!r}')
            if self.reduce == 'exact':
                raise InvalidOption('budget', 'is an approximate reduction: give either a budget or exact '
                                              'reduction, not both')
            self.reduce = 'approximate'
        elif self.reduce == 'approximate':
            raise InvalidOption('reduce', 'approximate needs a budget (support vectors per cue)')
        if self.grid not in GRIDS:
            raise InvalidOption('grid', f"must be one of {', '.join(GRIDS)}, got {self.grid!r}")
        if self.sv_weight not in SV_WEIGHTS:
            raise InvalidOption('sv_weight', f"must be one of {', '.join(SV_WEIGHTS)}, got {self.sv_weight!r}")
        if self.unknown_rate is not None and not 0 < self.unknown_rate < 0.5:
            raise InvalidOption('unknown_rate', f'must be in (0, 0.5), got {self.unknown_rate}')
        if self.target_precision is not None and not 0 < self.target_precision < 1:
            raise InvalidOption('target_precision', f'must be in (0, 1), got {self.target_precision}')
        if self.fps is not None:
            try:
                self.fps = check_fps(self.fps, 'fps')
            except ValueError as e:
                raise InvalidOption('fps', str(e).removeprefix('fps ')) from None


def support_weights(cue: CueModel, training: dict, places: Sequence[str]) -> np.ndarray:
    """Training frames each support vector of `cue` stands for: the stored `support_weight`, else the
    place's training frames (`training.frames_per_place`) spread evenly over its support vectors."""
    if cue.support_weight is not None:
        return np.asarray(cue.support_weight, np.float64)
    labels = cue.svm.support_labels_
    per_place = training.get('frames_per_place') or {}
    counts = np.bincount(labels, minlength=len(places)).astype(np.float64)
    frames = np.array([float(per_place.get(p, counts[j])) for j, p in enumerate(places)])
    return np.maximum(frames[labels] / np.maximum(counts[labels], 1.0), 1.0)


def update_folds(y: np.ndarray, old: np.ndarray, folds: int, seed: int,
                 contiguous: bool = False) -> list[tuple[np.ndarray, np.ndarray]]:
    """Folds over kept support vectors (`old`) and new frames together, dealt per place.

    Shuffled: each place's samples (kept ones, then new ones, each in random order) dealt round the folds
    from a random start. Contiguous: each place's kept and new samples each cut in order into `folds`
    stretches (the new ones numbered from the last fold back, so a place with one of each splits).
    A place with fewer than two samples is never held out (every fold must train on every place).
    """
    y = np.asarray(y, np.int64)
    counts = np.bincount(y)
    eligible = counts[counts >= 2]
    if not len(eligible):
        raise ValueError('every place has fewer than two training samples')
    k = max(2, min(int(folds), int(eligible.min())))
    rng = np.random.default_rng(seed)
    fold_of = np.full(len(y), -1, np.int64)
    for j in np.flatnonzero(counts >= 2):
        a, b = np.flatnonzero((y == j) & old), np.flatnonzero((y == j) & ~old)
        if contiguous:
            fold_of[a] = np.arange(len(a)) * k // max(len(a), 1)
            fold_of[b] = (k - 1) - np.arange(len(b)) * k // max(len(b), 1)
        else:
            idx = np.concatenate([rng.permutation(a), rng.permutation(b)])
            fold_of[idx] = (np.arange(len(idx)) + rng.integers(k)) % k
    return [(np.flatnonzero(fold_of != f), np.flatnonzero(fold_of == f)) for f in range(k)]


def _reduce(opt: UpdateOptions, svm: CueSVM, kernel: np.ndarray, y: np.ndarray, svm_weight: np.ndarray,
            stands_for: np.ndarray, keys: list[bytes], budget: int | None) -> Reduction:
    """The machines after the reduction the options ask for (all of them kept when none)."""
    if opt.reduce == 'exact':
        merged = exact_reduce(svm, [keys[i] for i in svm.support_], _owned(svm, kernel, y, stands_for))
        return merged
    if opt.reduce == 'approximate':
        return budget_reduce(svm, kernel, y, svm_weight, stands_for, budget)
    n = len(svm.support_)
    return Reduction(svm, _owned(svm, kernel, y, stands_for), n, n)


def _owned(svm: CueSVM, kernel: np.ndarray, y: np.ndarray, stands_for: np.ndarray) -> np.ndarray:
    """Frames each support vector stands for: every training sample's go to its most similar support vector
    of the same place (a support vector keeps its own)."""
    sv = svm.support_
    same = y[:, None] == svm.support_labels_[None, :]
    owner = np.argmax(np.where(same, kernel[:, sv], -np.inf), axis=1)
    owner[sv] = np.arange(len(sv))
    return np.bincount(owner, weights=stands_for, minlength=len(sv))


def _held_out(opt, kernel, y, m, C, gamma, splits, svm_weight, stands_for, keys, workers) -> OutOfFold:
    """Out-of-fold decisions from machines reduced as the final ones are (budget scaled to the fold)."""
    n = len(y)

    def fold(split):
        train, test = split
        sub = kernel[np.ix_(train, train)]
        svm = CueSVM(C=C, gamma=gamma).fit(sub, y[train], m, svm_weight[train])
        budget = None if opt.budget is None else max(m, int(round(opt.budget * len(train) / n)))
        red = _reduce(opt, svm, sub, y[train], svm_weight[train], stands_for[train], [keys[i] for i in train],
                      budget)
        rows = kernel[np.ix_(test, train[red.svm.support_])]
        a, b = red.svm.decision_function(rows)
        return a, b, red.svm.dhat_, rows.max(axis=1) if rows.shape[1] else np.zeros(len(test))
    return _assemble(_parallel_map(fold, splits, workers), splits, n, m)


def _bank_items(bank) -> list:
    return [bank[i] for i in range(len(bank))]


def update_model(model: PlaceModel, dataset, options: UpdateOptions | None = None, *,
                 features: dict | None = None, sequence=None) -> PlaceModel:
    """A new `PlaceModel`: `model` updated with the run `dataset` (see the module docstring); `model` is not changed.

    `features` (cue name -> list aligned with `dataset`, already subsampled) skips extraction; `sequence` is
    the run in drive order for the temporal transitions (default: `dataset`).
    """
    from place_recognition.data.dataset import every_nth
    from place_recognition.training.calibrate import calibrate_model
    t_start = time.perf_counter()
    opt = options or UpdateOptions()
    calibration_facts = model.training.get('calibration') or {}
    unknown_rate = opt.unknown_rate if opt.unknown_rate is not None else float(
        calibration_facts.get('unknown_rate', DEFAULT_UNKNOWN_RATE))
    target_precision = opt.target_precision if opt.target_precision is not None else float(
        calibration_facts.get('target_precision', DEFAULT_TARGET_PRECISION))
    fps = opt.fps if opt.fps is not None else float(model.calibration.fps)
    cues = [make_cue(c.name, c.config) for c in model.cues]
    train = every_nth(dataset, opt.every) if features is None else dataset
    if not len(train):
        raise ValueError('the new run has no frames')
    if UNKNOWN in train.places:
        raise ValueError(f"a place is called {UNKNOWN!r}, which is reserved for frames of places the model does "
                         f"not know: rename it or leave those frames out")
    old_places = list(model.places)
    new_places = [p for p in train.places if p not in old_places]
    places = old_places + new_places
    m = len(places)
    y_new = np.array([places.index(label) for label in train.labels], np.int64)
    for p in new_places:
        if int(np.sum(y_new == places.index(p))) < 2:
            raise ValueError(f"new place '{p}' has {int(np.sum(y_new == places.index(p)))} frame(s) in the run; "
                             'a new place needs at least two')
    digests, shapes = frame_digests(train)
    size = common_size(shapes)
    old_size = model.frame_size
    if size and old_size and abs(size[0] - old_size[0]) > TOLERANCE * old_size[0]:
        raise ValueError(f'the run has {size[0]}x{size[1]} frames, the model was trained on '
                         f'{old_size[0]}x{old_size[1]}: resize the run first')
    workers = available_cores() if opt.workers is None else max(1, int(opt.workers))
    feats = features if features is not None else extract_features(train, cues, opt.progress, workers)

    per_cue_holdout, cue_models, cv_tables, problems, reduction_facts = [], [], {}, [], {}
    # support_ holds training frame ids common to all cues: the old support vectors keep theirs, the new
    # run's frames are numbered after every frame the model was trained on
    base = max([int(c.svm.support_.max()) + 1 for c in model.cues if len(c.svm.support_)]
               + [sum(int(h.get('train_frames') or 0) for h in model.history)
                  or int(model.training.get('n_train') or 0)])
    new_ids = base + np.arange(len(y_new), dtype=np.int64)
    for cue, old in zip(cues, model.cues):
        old_weight = support_weights(old, model.training, old_places)
        old_y = np.asarray(old.svm.support_labels_, np.int64)
        n_old = len(old_y)
        bank = cue.bank(_bank_items(old.support_bank) + list(feats[cue.name]))
        y = np.concatenate([old_y, y_new])
        is_old = np.arange(len(y)) < n_old
        stands_for = np.concatenate([old_weight, np.ones(len(y_new))])
        svm_weight = stands_for if opt.sv_weight == 'count' else np.ones(len(y))
        keys = feature_keys(bank) if opt.reduce == 'exact' else [b''] * len(y)
        splits = update_folds(y, is_old, opt.folds, opt.seed)
        holdout = update_folds(y, is_old, opt.folds, opt.seed, contiguous=True)
        stats = cue.pairwise(bank, workers=workers)
        C_grid = opt.C_grid
        if opt.grid == 'near':
            stats, C_grid = _NearGrid(stats, old.svm.gamma), near_C(opt.C_grid, old.svm.C)
        cv = cross_validate(stats, y, m, splits, C_grid, opt.progress, cue.name, workers, svm_weight)
        C, gamma, kernel = cv.C, cv.gamma, cv.kernel
        full = CueSVM(C=C, gamma=gamma).fit(kernel, y, m, svm_weight)
        red = _reduce(opt, full, kernel, y, svm_weight, stands_for, keys, opt.budget)
        oof = _held_out(opt, kernel, y, m, C, gamma, holdout, svm_weight, stands_for, keys, workers)
        held = np.unique(np.concatenate([t for _, t in holdout]))
        dhat_oof = red.svm.dhat_.copy()
        for j in range(m):      # out-of-fold Dhat over the held-out samples (in-sample for a place never held out)
            sel = held[y[held] == j]
            if len(sel):
                dhat_oof[j] = np.average(oof.f_oaa[sel, j], weights=stands_for[sel])
        margins = moaa_oof_margins(red.svm.dhat_, dhat_oof, oof.f_oaa[held], y[held])
        problem = moaa_oof_problem(margins, places, int(np.bincount(y, minlength=m).min()))
        if problem:
            problems.append(f'{cue.name}: {problem}')
        cue_models.append(CueModel(cue.name, cue.config(), red.svm, bank.subset(red.svm.support_), dhat_oof,
                                   red.stands_for))
        ids = np.concatenate([np.asarray(old.svm.support_, np.int64), new_ids])
        per_cue_holdout.append((oof, dhat_oof, ids[held], held, y))
        red.svm.support_ = ids[red.svm.support_]        # training frame ids (ascending: kept ids < new ids)
        cv_tables[cue.name] = {'C': C, 'gamma': gamma, 'grid': cv.table, 'n_support': int(red.after),
                               'n_support_before_reduction': int(red.before),
                               'kept_support_vectors': int(n_old), 'new_frames': int(len(y_new)),
                               'empty_features': int(sum(cue.is_empty(f) for f in feats[cue.name])),
                               'moaa_oof_margins': {p: float(v) for p, v in zip(places, margins)}}
        reduction_facts[cue.name] = {'before': int(red.before), 'after': int(red.after)}

    aligned = _aligned_holdout(per_cue_holdout, new_ids)
    y_hold = aligned['y']
    unusable = {'moaa-oof': '; '.join(problems)} if problems else {}
    default_method = model.default_method
    if default_method in unusable:
        usable = [mm for mm in ('moaa', 'oaa', 'oao') if mm not in unusable]
        default_method = usable[0]
    weights, taus, oof_rates, tau_facts, scores_by_method = {}, {}, {}, {}, {}
    for method in METHODS:
        v = [oof.scores(method, dh)[rows] for (oof, dh, *_), rows in zip(per_cue_holdout, aligned['rows'])]
        scores_by_method[method] = v
        weights[method] = choose_weights(method, v, y_hold, m)
        taus[method], tau_facts[method] = choose_tau(method, v, weights[method], y_hold, m)
        oof_rates[method] = {c.name: avg_class_rate(y_hold, decide(method, v[i]).best, m) for i, c in enumerate(cues)}
        if len(cues) > 1:
            oof_rates[method]['gdas'] = avg_class_rate(y_hold, decide(method, accumulate(v, weights[method])).best, m)
    seq = dataset if sequence is None else sequence
    step = opt.every if (sequence is None and features is not None) else 1
    times = sequence_times(len(seq), getattr(seq, 'stamps', None), fps, step)
    holdout_times = np.arange(len(y_hold)) * opt.every / fps
    similarity = np.stack([oof.similarity[rows] for (oof, *_), rows in zip(per_cue_holdout, aligned['rows'])],
                          axis=1)
    calibration, cal_facts = calibrate_model(places, [c.name for c in cues], y_hold, scores_by_method, similarity,
                                             weights, taus, list(seq.labels), times, holdout_times, unknown_rate,
                                             target_precision, fps)
    cal_facts['sequence'] = {'frames': int(len(seq)), 'times': 'stamps' if getattr(seq, 'stamps', None) is not None
                             else f'frame order at {fps:g} fps' + (f', every {step}th frame' if step > 1 else '')}
    cal_facts['held_out'] = aligned['facts']

    old_frames = model.training.get('frames_per_place') or {}
    frames_per_place = {p: int(old_frames.get(p, 0)) + int(np.sum(y_new == j)) for j, p in enumerate(places)}
    seconds = time.perf_counter() - t_start
    history = [dict(h) for h in model.history] or [_first_entry(model)]
    history.append({
        'run': str(getattr(dataset, 'root', '')), 'frames': int(len(dataset)), 'train_frames': int(len(y_new)),
        'every': opt.every, 'new_places': new_places,
        'frames_per_place': {p: int(np.sum(y_new == j)) for j, p in enumerate(places) if np.any(y_new == j)},
        'reduction': opt.reduce or 'none', 'budget': opt.budget, 'sv_weight': opt.sv_weight,
        'support_vectors': reduction_facts, 'seconds': round(seconds, 3),
        'at': _dt.datetime.now(_dt.timezone.utc).isoformat(timespec='seconds'),
    })
    training = {
        'dataset': str(getattr(dataset, 'root', '')), 'n_frames': int(len(dataset)), 'n_train': int(len(y_new)),
        'every': opt.every, 'folds': len(splits), 'seed': opt.seed, 'holdout_folds': len(holdout),
        'frames_per_place': frames_per_place,
        'cross_validation': cv_tables, 'holdout_avg_class_rate': oof_rates, 'tau_choice': tau_facts,
        'methods_unusable': unusable,
        'frame_digests': list(model.training.get('frame_digests') or []) + digests,
        'frame_size': list(old_size) if old_size else size,
        'calibration': {**cal_facts, 'unknown_rate': unknown_rate, 'target_precision': target_precision},
        'incremental': {'runs': len(history), 'sv_weight': opt.sv_weight, 'reduction': opt.reduce or 'none',
                        'budget': opt.budget},
        'scikit_learn': sklearn.__version__,
        'trained_at': _dt.datetime.now(_dt.timezone.utc).isoformat(timespec='seconds'),
    }
    return PlaceModel(places, cue_models, weights, taus, default_method, training, calibration, history=history)


def _aligned_holdout(per_cue_holdout, new_ids: np.ndarray) -> dict:
    """Rows (per cue) of the held-out samples that are the same frames for every cue, in frame id order.

    G-DAS, tau and the calibration combine the cues frame by frame; each cue kept its own support vectors,
    so the kept frames held out are those every cue kept (by frame id), plus all the new run's frames.
    """
    common = None
    for _, _, held_ids, _, _ in per_cue_holdout:
        common = held_ids if common is None else np.intersect1d(common, held_ids)
    rows = []
    for _, _, held_ids, held, _ in per_cue_holdout:
        position = dict(zip(held_ids.tolist(), held.tolist()))
        rows.append(np.array([position[i] for i in common.tolist()], np.int64))
    y = per_cue_holdout[0][4][rows[0]]
    n_new = int(np.isin(common, new_ids).sum())
    return {'rows': rows, 'y': y, 'facts': {'new_frames': n_new, 'kept_support_vectors': int(len(common) - n_new)}}


def _first_entry(model: PlaceModel) -> dict:
    """The history entry of a model trained once (from its training facts)."""
    t = model.training
    return {'run': str(t.get('dataset', '')), 'frames': t.get('n_frames'), 'train_frames': t.get('n_train'),
            'every': t.get('every'), 'new_places': list(model.places),
            'frames_per_place': dict(t.get('frames_per_place') or {}), 'reduction': 'none',
            'support_vectors': {c.name: {'before': int(len(c.svm.support_)), 'after': int(len(c.svm.support_))}
                                for c in model.cues},
            'at': t.get('trained_at')}
