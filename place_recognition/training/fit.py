"""One fitting path for `train` and `update`: a model fitted on a run, from the model before it or from nothing.

`train.train_model` is `fit_model(None, run, ...)`, `incremental.update_model` is `fit_model(model, run, ...)`.
Each cue is trained on its samples: the support vectors of the model before (none for `train`), each
standing for the training frames it replaced (`support_weights`), and the run's frames (every `every`-th
of each place). Everything is chosen on those samples only:
1. C and gamma per cue by cross-validation on shuffled folds: `train`'s (`folds.folds_for`, stratified
   by place) over the kept and the new samples alike, so the kept support vectors are held out in turn
   (a choice that forgets the old runs costs rate) and an update whose model kept every frame as a
   support vector cross-validates exactly as batch training on all the frames would (a place with fewer
   than two samples, which `folds_for` cannot split, and `fold_rule='dealt'`, the earlier rule:
   `update_folds`). From nothing over the whole grid, from a model by the update's search rule
   (`folds.search_kernel_parameters`: from the model's point, `climb` by default).
2. The machines on all samples, each weighted by the frames it stands for (a per-sample C), reduced
   as asked (`exact`: repeated features merged; a budget: `reduction.budget_reduce`).
3. Held-out decisions on contiguous stretches of the samples (the run's frames in drive order, the
   kept support vectors in their training order), from machines reduced as the saved ones are: Dhat_oof
   where a reduction changes the machines (otherwise the cross-validation's out-of-fold pass gives it),
   the G-DAS weights, tau and the calibration (`choices`, `calibrate.calibrate_model`; from nothing also
   on unknown frames: each place left out in turn, `folds.left_out_place`, and another building's frames
   if given, with the blur threshold from the training frames' sharpness; an update on its held-out
   known frames alone). The G-DAS
   weights are chosen by the one-standard-error rule nearest a reference: equal weights from nothing,
   and for an update the model's weights scaled by how each cue's scores changed scale against the first
   cue's (`reference_weights`), so a cue whose new machine scores flatter keeps its say in the sum.
4. The default method: the one asked for, refused when training finds it unsound
   (`training.methods_unusable`); a method kept from the model that has become unsound is replaced by
   `DEFAULT_METHOD`, and the training record says so (`default_method_replaced`).
5. Frames of another size than the model's (the run's most common size for `train`) are resized to it
   before extraction as `classify` resizes them (`framesize.RunSize`); the record says what was done.
"""
from __future__ import annotations

import datetime as _dt
import os
import time
from dataclasses import dataclass
from typing import Sequence

import numpy as np
import sklearn

from place_recognition.cues.cue import make_cue
from place_recognition.data.dataset import check_consistent_labels, image_digest, naming_frame
from place_recognition.data.framesize import RunSize, TooNarrow, conform
from place_recognition.data.quality import assess, calibrate_thresholds
from place_recognition.model.place_model import CueModel, PlaceModel
from place_recognition.reliability.novelty import DEFAULT_TARGET_PRECISION, DEFAULT_UNKNOWN_RATE, UNKNOWN
from place_recognition.reliability.temporal import DEFAULT_FPS, sequence_times
from place_recognition.runtime.gdas import accumulate
from place_recognition.svm.multiclass import METHODS, CueSVM, class_means, decide, scores
from place_recognition.svm.rates import avg_class_rate
from place_recognition.training.choices import choose_tau, choose_weights
from place_recognition.training.extraction import available_cores, extract_features
from place_recognition.training.folds import (
    C_GRID,
    KernelMemo,
    OutOfFold,
    _assemble,
    _parallel_map,
    folds_for,
    left_out_place,
    moaa_oof_margins,
    moaa_oof_problem,
    out_of_fold,
    search_kernel_parameters,
)
from place_recognition.training.reduction import Reduction, budget_reduce, exact_reduce, feature_keys

DEFAULT_METHOD = 'moaa'     # the method a model falls back to when the one it had is no longer sound


def frame_digests(train) -> tuple[list[str], list[tuple]]:
    """(digest, shape) of every training frame, read once; two frames with the same pixels and different
    labels are refused (`check_consistent_labels`) before any work."""
    digests, shapes, _ = frame_facts(train)
    return digests, shapes


def _frames_not_in(model: PlaceModel, run) -> int:
    """How many frames of `run` (every one, read once more) have pixels none of the model's frames has: what a
    smaller --every could still add (the error path of an update whose picked frames are all the model's)."""
    held = set(model.training.get('frame_digests') or [])
    return sum(image_digest(image) not in held for image in run.iter_images())


def frame_facts(train) -> tuple[list[str], list[tuple], np.ndarray]:
    """`frame_digests` and the sharpness of every training frame (`quality.assess`, for the blur threshold),
    from one pass over the frames."""
    digests, shapes, sharpness = [], [], []
    for image in train.iter_images():
        digests.append(image_digest(image))
        shapes.append(image.shape)
        sharpness.append(assess(image).sharpness)
    check_consistent_labels(train, digests)
    return digests, shapes, np.asarray(sharpness, np.float64)


def shared_frames(dataset, other) -> list[str]:
    """The files of `other` that are files of `dataset` too (links resolved), or the whole bag when both are the
    same bag: what another building's frames must never be (a model cannot learn what is foreign from its own
    frames). A copy of the files is not found: that would take every frame's pixels."""
    mine, theirs = getattr(dataset, '_paths', None), getattr(other, '_paths', None)
    if mine is not None and theirs is not None:
        known = {os.path.realpath(p) for p in mine}
        return [p for p in theirs if os.path.realpath(p) in known]
    if mine is not None or theirs is not None:
        return []                       # files against a bag's frames: never the same
    same_bag = bool(dataset.root) and _bag_folder(dataset.root) == _bag_folder(other.root)
    return [str(other.root)] if same_bag and len(other) else []


def _bag_folder(root) -> str:
    """The real folder of a bag given as its folder or as one of its storage files."""
    path = os.path.realpath(str(root))
    return path if os.path.isdir(path) else os.path.dirname(path)


def check_other_building(dataset, other) -> None:
    """A ValueError when the frames of another building include files of the training set (`shared_frames`)."""
    shared = shared_frames(dataset, other)
    if shared:
        raise ValueError(f'the other building holds {len(shared)} file(s) of the training set (the first: '
                         f'{shared[0]}): its frames must be of a building the model does not know; give another '
                         'data set or none')


@dataclass(frozen=True)
class FitSettings:
    """What `fit_model` does, resolved from `TrainingOptions` (train) or `UpdateOptions` and the model (update).

    Every value is checked by the options object it comes from; `method_asked` says whether the default
    method was asked for (refused when unsound) or kept from the model (replaced when unsound)."""

    cue_names: tuple[str, ...]
    cue_configs: dict
    every: int = 5
    folds: int = 5
    seed: int = 0
    C_grid: Sequence[float] = C_GRID
    search: str = 'full'                  # C x gamma searched from the model's choice: full, near or climb
    reduce: str | None = None             # None, 'exact' or 'approximate'
    budget: int | None = None
    budget_rule: str = 'project'          # how a budget's kept support vectors get their coefficients
    sv_weight: str = 'count'
    weights_rule: str = 'scale'           # G-DAS weights nearest equal ('equal') or the scale-kept reference
    fold_rule: str = 'train'              # an update's folds: train's (`folds_for`) or 'dealt' (`update_folds`)
    default_method: str = DEFAULT_METHOD
    method_asked: bool = True
    unknown_rate: float | None = None     # None: the model's (the package default from nothing)
    target_precision: float | None = None
    fps: float | None = None
    progress: bool = False
    workers: int | None = 1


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


def _owned(svm: CueSVM, kernel: np.ndarray, y: np.ndarray, stands_for: np.ndarray) -> np.ndarray:
    """Frames each support vector stands for: every training sample's go to its most similar support vector
    of the same place (a support vector keeps its own)."""
    sv = svm.support_
    same = y[:, None] == svm.support_labels_[None, :]
    owner = np.argmax(np.where(same, kernel[:, sv], -np.inf), axis=1)
    owner[sv] = np.arange(len(sv))
    return np.bincount(owner, weights=stands_for, minlength=len(sv))


def _reduce(s: FitSettings, svm: CueSVM, kernel: np.ndarray, y: np.ndarray, svm_weight: np.ndarray | None,
            stands_for: np.ndarray, keys: list[bytes], budget: int | None) -> Reduction:
    """The machines after the reduction the settings ask for (all of them kept when none)."""
    if s.reduce == 'exact':
        return exact_reduce(svm, [keys[i] for i in svm.support_], _owned(svm, kernel, y, stands_for))
    if s.reduce == 'approximate':
        weight = np.ones(len(y)) if svm_weight is None else svm_weight
        return budget_reduce(svm, kernel, y, weight, stands_for, budget, s.budget_rule)
    n = len(svm.support_)
    return Reduction(svm, _owned(svm, kernel, y, stands_for), n, n)


def _held_out(s: FitSettings, kernel, y, m, C, gamma, splits, svm_weight, stands_for, keys, workers) -> OutOfFold:
    """Out-of-fold decisions from machines reduced as the final ones are (budget scaled to the fold)."""
    if s.reduce is None:
        return out_of_fold(kernel, y, m, C, gamma, splits, workers, svm_weight)
    n = len(y)

    def fold(split):
        train, test = split
        sub = kernel[np.ix_(train, train)]
        weight = None if svm_weight is None else svm_weight[train]
        svm = CueSVM(C=C, gamma=gamma).fit(sub, y[train], m, weight)
        budget = None if s.budget is None else max(m, int(round(s.budget * len(train) / n)))
        red = _reduce(s, svm, sub, y[train], weight, stands_for[train], [keys[i] for i in train], budget)
        rows = kernel[np.ix_(test, train[red.svm.support_])]
        a, b = red.svm.decision_function(rows)
        return a, b, red.svm.dhat_, rows.max(axis=1) if rows.shape[1] else np.zeros(len(test))
    return _assemble(_parallel_map(fold, splits, workers), splits, n, m)


def _out_of_fold_means(f_oaa: np.ndarray, y: np.ndarray, m: int, held: np.ndarray, weight: np.ndarray | None,
                       in_sample: np.ndarray) -> np.ndarray:
    """Dhat_oof: per place the mean out-of-fold f_j of its held-out samples (weighted by the frames each
    stands for), the in-sample Dhat for a place none of whose samples is held out."""
    present = np.isin(np.arange(m), y[held])
    if present.all() and len(held) == len(y):
        return class_means(f_oaa, y, m, weight)
    out = np.asarray(in_sample, np.float64).copy()
    for j in np.flatnonzero(present):
        sel = held[y[held] == j]
        out[j] = np.average(f_oaa[sel, j], weights=None if weight is None else weight[sel])
    return out


def median_confidence(method: str, v: np.ndarray) -> float:
    """A cue's score scale under a method: the median confidence (gap between the best hypothesis and the
    next) of its decisions; NaN when none is finite."""
    confidence = decide(method, np.asarray(v, np.float64)).confidence
    finite = confidence[np.isfinite(confidence)]
    return float(np.median(finite)) if len(finite) else float('nan')


def reference_weights(before: dict[str, list[float]], weights: dict[str, list[float]],
                      after: dict[str, list[float]]) -> dict[str, list[float]]:
    """Per method, the G-DAS weights that keep each cue's say in the sum what it was before an update.

    `before[method][p]`: cue p's score scale (`median_confidence`) on the new run's frames under the
    model before the update (which never saw them); `after[method][p]`: under the updated machines, out of
    fold; `weights`: the model's weights. a_p = a_p(model) * (s_p / s_1 before) / (s_p / s_1 after): a cue
    whose scores flatten against the first cue's gets a larger weight in proportion. Where a scale is not
    a positive number the model's weight is the reference."""
    out = {}
    for method, old in weights.items():
        b, a = before[method], after[method]
        ref = []
        for p, w in enumerate(old):
            ratio = (b[p] / b[0]) / (a[p] / a[0]) if min(b[p], b[0], a[p], a[0]) > 0 else float('nan')
            ref.append(float(w * ratio) if np.isfinite(ratio) and ratio > 0 else float(w))
        out[method] = ref
    return out


@dataclass
class _CueFit:
    """One cue's fit: the model part, its held-out decisions and the facts for the record."""

    model: CueModel
    holdout: tuple          # (OutOfFold, dhat_oof, held frame ids, held rows, y)
    facts: dict
    reduction: dict
    problem: str | None
    scale_before: dict      # method -> the model's score scale on the new frames (update only)
    folds: int              # shuffled folds of the cross-validation
    holdout_folds: int      # contiguous hold-out folds
    left_out: list          # [(place, OutOfFold, Dhat_oof)]: each place left out in turn (`train` only)


def _fit_cue(cue, old: CueModel | None, old_weight: np.ndarray, feats: list, y_new: np.ndarray, m: int,
             places: list[str], new_ids: np.ndarray, s: FitSettings, workers: int, leave_out: bool) -> _CueFit:
    """Cross-validate, fit, reduce and hold out one cue on the kept support vectors of `old` and the run
    (`leave_out`: also score each place's frames by a model of the other places, `folds.left_out_place`)."""
    n_old = 0 if old is None else len(old.svm.support_labels_)
    old_y = np.zeros(0, np.int64) if old is None else np.asarray(old.svm.support_labels_, np.int64)
    items = [] if old is None else [old.support_bank[i] for i in range(n_old)]
    bank = cue.bank(items + list(feats))
    y = np.concatenate([old_y, y_new])
    is_old = np.arange(len(y)) < n_old
    stands_for = np.concatenate([old_weight, np.ones(len(y_new))])
    # weights only where samples stand for other frames: from nothing every sample is one frame
    svm_weight = None if old is None else (stands_for if s.sv_weight == 'count' else np.ones(len(y)))
    keys = feature_keys(bank) if s.reduce == 'exact' else [b''] * len(y)
    if old is None or (s.fold_rule == 'train' and np.bincount(y, minlength=m).min() >= 2):
        splits = folds_for(y, s.folds, s.seed)
        holdout = folds_for(y, s.folds, s.seed, contiguous=True)
    else:
        splits = update_folds(y, is_old, s.folds, s.seed)
        holdout = update_folds(y, is_old, s.folds, s.seed, contiguous=True)
    stats = cue.pairwise(bank, workers=workers)
    if old is not None:
        stats = KernelMemo(stats, old.svm.gamma)
    start = None if old is None else (float(old.svm.C), float(old.svm.gamma))
    scale_before = {}
    if old is not None:
        # the model's own machines on the new frames (kernel at its gamma; its support vectors are the kept samples)
        rows = stats.kernel(old.svm.gamma)[np.ix_(np.arange(n_old, len(y)), np.arange(n_old))]
        f_oaa, f_oao = old.svm.decision_function(rows)
        scale_before = {method: median_confidence(method, scores(method, f_oaa, f_oao, old.dhat_for(method)))
                        for method in METHODS}
    cv = search_kernel_parameters(stats, y, m, splits, s.C_grid, s.search if old is not None else 'full', start,
                                  s.progress, cue.name, workers, svm_weight)
    C, gamma, kernel = cv.C, cv.gamma, cv.kernel
    full = CueSVM(C=C, gamma=gamma).fit(kernel, y, m, svm_weight)
    red = _reduce(s, full, kernel, y, svm_weight, stands_for, keys, s.budget)
    oof = _held_out(s, kernel, y, m, C, gamma, holdout, svm_weight, stands_for, keys, workers)
    held = np.unique(np.concatenate([t for _, t in holdout]))
    mean_weight = None if old is None else stands_for
    if s.reduce == 'approximate':       # the saved machines are not the cross-validated ones: their own hold-out
        dhat_oof = _out_of_fold_means(oof.f_oaa, y, m, held, mean_weight, red.svm.dhat_)
        margins = moaa_oof_margins(red.svm.dhat_, dhat_oof, oof.f_oaa[held], y[held])
    else:
        cv_held = np.unique(np.concatenate([t for _, t in splits]))
        dhat_oof = _out_of_fold_means(cv.oof.f_oaa, y, m, cv_held, mean_weight, red.svm.dhat_)
        margins = moaa_oof_margins(red.svm.dhat_, dhat_oof, cv.oof.f_oaa[cv_held], y[cv_held])
    problem = moaa_oof_problem(margins, places, int(np.bincount(y, minlength=m).min()))
    model = CueModel(cue.name, cue.config(), red.svm, bank.subset(red.svm.support_), dhat_oof,
                     None if old is None else red.stands_for)
    ids = np.concatenate([np.zeros(0, np.int64) if old is None else np.asarray(old.svm.support_, np.int64), new_ids])
    red.svm.support_ = ids[red.svm.support_]        # training frame ids (ascending: kept ids < new ids)
    facts = {'C': C, 'gamma': gamma, 'grid': cv.table, 'n_support': int(red.after),
             'empty_features': int(sum(cue.is_empty(f) for f in feats)),
             'moaa_oof_margins': {p: float(v) for p, v in zip(places, margins)}}
    if old is not None:
        facts.update({'n_support_before_reduction': int(red.before), 'kept_support_vectors': int(n_old),
                      'new_frames': int(len(y_new)), 'search': s.search})
    left_out = [(p, left_out_place(kernel, y, m, C, gamma, p), dhat_oof) for p in range(m)] if leave_out else []
    return _CueFit(model, (oof, dhat_oof, ids[held], held, y), facts,
                   {'before': int(red.before), 'after': int(red.after)},
                   f'{cue.name}: {problem}' if problem else None, scale_before, len(splits), len(holdout), left_out)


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
    is_new = np.isin(common, new_ids)
    return {'rows': rows, 'y': y, 'new': is_new, 'new_positions': (common[is_new] - new_ids[0]) if len(new_ids) else [],
            'facts': {'new_frames': int(is_new.sum()), 'kept_support_vectors': int(len(common) - is_new.sum())}}


def _first_entry(model: PlaceModel) -> dict:
    """The history entry of a model trained once (from its training facts)."""
    t = model.training
    entry = {'run': str(t.get('dataset', '')), 'frames': t.get('n_frames'), 'train_frames': t.get('n_train'),
             'every': t.get('every'), 'new_places': list(model.places),
             'frames_per_place': dict(t.get('frames_per_place') or {}), 'reduction': 'none',
             'support_vectors': {c.name: {'before': int(len(c.svm.support_)), 'after': int(len(c.svm.support_))}
                                 for c in model.cues},
             'at': t.get('trained_at')}
    if t.get('frame_sizes'):
        entry['frame_sizes'] = t['frame_sizes']
    return entry


def first_new_id(model: PlaceModel) -> int:
    """The training-frame id the next run's first frame gets: after every frame the model was trained on."""
    return max([int(c.svm.support_.max()) + 1 for c in model.cues if len(c.svm.support_)]
               + [sum(int(h.get('train_frames') or 0) for h in model.history)
                  or int(model.training.get('n_train') or 0)])


def trained_frames(model: PlaceModel, run, digests: Sequence[str]) -> list[int]:
    """Positions in `run` of frames the model was trained on (the same pixels as one of its `frame_digests`).

    A ValueError names the first of them that the run labels otherwise than the model learned it (known where
    the frame is a support vector: its id is its position among the digests): one of the two labels is wrong."""
    held = list(model.training.get('frame_digests') or [])
    position = {d: k for k, d in enumerate(held)}
    learned: dict[int, str] = {}
    if len(held) == first_new_id(model):            # ids and digests line up (every run's frames recorded)
        for cue in model.cues:
            for frame_id, label in zip(cue.svm.support_.tolist(), cue.svm.support_labels_.tolist()):
                learned[int(frame_id)] = model.places[int(label)]
    out = []
    for i, digest in enumerate(digests):
        k = position.get(digest)
        if k is None:
            continue
        was = learned.get(k)
        if was is not None and was != run.labels[i]:
            raise ValueError(f'{run.where(i)}: the same image as a frame the model was trained on as {was!r}, '
                             f'labelled {run.labels[i]!r} here: one of the two labels is wrong')
        out.append(i)
    return out


def _kept_novelty_rule(novelty) -> dict:
    """The novelty rule of a model an update keeps (`calibrate_model` arguments): how the cues combine, the send
    rate of the first cues (None where it was the unknown rate, so it follows a new one) and the one-cue factor;
    nothing for a model without a novelty calibration."""
    if novelty is None:
        return {}
    return {'combine': novelty.combine, 'first_far': novelty.first_far,
            'send_rate': None if novelty.send_rate is None or novelty.send_rate == novelty.rate else novelty.send_rate}


def _calibration_targets(prior: PlaceModel | None, s: FitSettings) -> tuple[float, float, float]:
    """(unknown_rate, target_precision, fps): the settings', else the model's, else the package defaults."""
    kept = {} if prior is None else (prior.training.get('calibration') or {})
    unknown_rate = s.unknown_rate if s.unknown_rate is not None else float(
        kept.get('unknown_rate', DEFAULT_UNKNOWN_RATE))
    target_precision = s.target_precision if s.target_precision is not None else float(
        kept.get('target_precision', DEFAULT_TARGET_PRECISION))
    fps = s.fps if s.fps is not None else (float(prior.calibration.fps) if prior is not None else DEFAULT_FPS)
    return unknown_rate, target_precision, fps


def _check_places(prior: PlaceModel | None, dataset, train, every: int, features) -> tuple[list[str], list[str]]:
    """(places of the fitted model, places new to it), or a ValueError saying why the run cannot be fitted."""
    old = [] if prior is None else list(prior.places)
    if prior is not None and not len(train):
        raise ValueError('the new run has no frames')
    named = next((p for p in train.places if p.casefold() == UNKNOWN), None)   # 'Unknown' reads the same
    if named is not None:
        raise ValueError(f"a place is called {named!r}, and {UNKNOWN!r} (in any case) is reserved for frames of places "
                         f"the model does not know: rename it or leave those frames out of training")
    new = [p for p in train.places if p not in old]
    places = old + new
    if prior is None and len(places) < 2:
        raise ValueError(f"training needs at least two places, got {len(places)}"
                         + (f" ({', '.join(places)})" if places else ''))
    counts = {p: train.labels.count(p) for p in new}
    for p in new:
        if counts[p] < 2:
            if prior is None:
                of = (f' (every {every}-th of its {dataset.labels.count(p)} frames)'
                      if features is None and every > 1 else '')
                raise ValueError(f"place '{p}' has {counts[p]} training frame{of}; every place needs at least "
                                 'two for cross-validation')
            raise ValueError(f"new place '{p}' has {counts[p]} frame(s) in the run; a new place needs at least two")
    return places, new


def fit_model(prior: PlaceModel | None, dataset, s: FitSettings, *, features: dict | None = None,
              sequence=None, other_building=None, other_building_from: str | None = None,
              rules: dict | None = None) -> PlaceModel:
    """A model fitted on the run `dataset` from `prior` (its support vectors kept) or from nothing (None).

    `features` (cue name -> list aligned with `dataset`, already subsampled) skips extraction; `sequence`
    is the run in drive order the temporal transitions are learned from (by default `dataset`; when it
    was passed subsampled, each frame stands for `every` frames of the drive).

    From nothing, the open-set calibration also sees unknown frames (`train_model` says which): with three
    places or more each place left out in turn, and the frames of `other_building` if given; the blur
    threshold comes from the training frames' sharpness. `rules` replaces calibration defaults
    (`train_model`). An update calibrates on its held-out known frames alone, with the fixed blur threshold."""
    from place_recognition.data.dataset import every_nth
    from place_recognition.training.calibrate import calibrate_model
    t_start = time.perf_counter()
    cues = [make_cue(n, s.cue_configs.get(n)) for n in s.cue_names]     # a bad option is refused before any work
    if prior is None and other_building is not None:
        check_other_building(dataset if sequence is None else sequence, other_building)
    train = every_nth(dataset, s.every) if features is None else dataset
    places, new_places = _check_places(prior, dataset, train, s.every, features)
    # which frames the model is trained on (stored, so an evaluation can flag test frames that are training
    # frames); two frames with the same pixels and different labels are refused before any work
    digests, shapes, sharpness = frame_facts(train)
    already = [] if prior is None else trained_frames(prior, train, digests)
    if already:                     # frames the model holds already would count twice: left out of the run
        keep = np.setdiff1d(np.arange(len(train)), already)
        if not len(keep):
            new = _frames_not_in(prior, dataset) if len(train) < len(dataset) else 0
            picked = ('every frame of the run' if not new else
                      f'each of the {len(train)} frames of the run that --every {s.every} picks')
            other = ('' if not new else f'; {new} of its other {len(dataset) - len(train)} frames are new to the '
                     'model: a smaller --every (e.g. 1) picks them')
            raise ValueError(f'{picked} is a frame the model was trained on (the first: {train.where(already[0])}): '
                             f'an update takes frames it has not seen{other}')
        train = train.subset(keep)
        digests, shapes, sharpness = [digests[i] for i in keep], [shapes[i] for i in keep], sharpness[keep]
        if features is not None:
            features = {name: [v[i] for i in keep] for name, v in features.items()}
        places, new_places = _check_places(prior, dataset, train, s.every, features)
    m = len(places)
    y_new = np.array([places.index(label) for label in train.labels], np.int64)
    try:
        size = RunSize.plan(shapes, None if prior is None else prior.frame_size)
    except TooNarrow as e:
        with naming_frame(train, e.index):
            raise ValueError(str(e)) from None
    if features is not None:        # the caller's features, extracted from the frames as they are
        size = size.as_given()
    workers = available_cores() if s.workers is None else max(1, int(s.workers))
    feats = features if features is not None else extract_features(
        train, cues, s.progress, workers, frame_size=size.target if size.resized else None)
    # support_ holds training frame ids common to all cues: kept support vectors keep theirs, the run's
    # frames are numbered after every frame the model was trained on
    base = 0 if prior is None else first_new_id(prior)
    new_ids = base + np.arange(len(y_new), dtype=np.int64)
    fits = []
    for i, cue in enumerate(cues):
        old = None if prior is None else prior.cues[i]
        weight = np.zeros(0) if old is None else support_weights(old, prior.training, prior.places)
        leave_out = prior is None and m >= 3 and (rules or {}).get('left_out', True)
        fits.append(_fit_cue(cue, old, weight, feats[cue.name], y_new, m, places, new_ids, s, workers, leave_out))

    aligned = _aligned_holdout([f.holdout for f in fits], new_ids)
    y_hold = aligned['y']
    problems = [f.problem for f in fits if f.problem]
    unusable = {'moaa-oof': '; '.join(problems)} if problems else {}
    default_method, replaced = s.default_method, None
    if default_method in unusable:
        if s.method_asked:
            raise ValueError(f'default method {default_method} is not usable on this training set: '
                             f'{unusable[default_method]}; choose another method')
        replaced = {'was': default_method, 'now': DEFAULT_METHOD, 'why': unusable[default_method]}
        default_method = DEFAULT_METHOD
    scores_by_method = {method: [f.holdout[0].scores(method, f.holdout[1])[rows]
                                 for f, rows in zip(fits, aligned['rows'])] for method in METHODS}
    if prior is None or s.weights_rule == 'equal':
        references = {method: None for method in METHODS}
    else:
        after = {method: [median_confidence(method, v[aligned['new']]) for v in scores_by_method[method]]
                 for method in METHODS}
        before = {method: [f.scale_before[method] for f in fits] for method in METHODS}
        references = reference_weights(before, {mm: list(prior.weights[mm]) for mm in METHODS}, after)
    weights, taus, oof_rates, tau_facts = {}, {}, {}, {}
    for method in METHODS:
        v = scores_by_method[method]
        weights[method] = choose_weights(method, v, y_hold, m, references[method])
        taus[method], tau_facts[method] = choose_tau(method, v, weights[method], y_hold, m)
        oof_rates[method] = {c.name: avg_class_rate(y_hold, decide(method, v[i]).best, m) for i, c in enumerate(cues)}
        if len(cues) > 1:
            oof_rates[method]['gdas'] = avg_class_rate(y_hold, decide(method, accumulate(v, weights[method])).best, m)

    unknown_rate, target_precision, fps = _calibration_targets(prior, s)
    if sequence is None:
        sequence, step = (dataset, 1) if features is None else (dataset, s.every)
    else:
        step = 1
    times = sequence_times(len(sequence), getattr(sequence, 'stamps', None), fps, step)
    # each training frame stands for `every` frames of the drive when the stamps do not say; kept support
    # vectors (in their training order) come first, a frame period apart
    run_times = sequence_times(len(train), getattr(train, 'stamps', None), fps, s.every)
    n_kept = int(np.sum(~aligned['new']))
    if n_kept:
        run_times = run_times[aligned['new_positions']]
        run_times = run_times - (run_times[0] if len(run_times) else 0.0)
        holdout_times = np.concatenate([np.arange(n_kept) * s.every / fps, run_times + n_kept * s.every / fps])
    else:
        holdout_times = run_times[aligned['new_positions']] if len(run_times) != len(y_hold) else run_times
    similarity = np.stack([f.holdout[0].similarity[rows] for f, rows in zip(fits, aligned['rows'])], axis=1)
    if prior is None:
        unknown = _left_out_frames([f.left_out for f in fits if f.left_out], y_new) + _other_building_frames(
            other_building, [f.model for f in fits], sharpness, getattr(dataset, 'frame_size', None) or size.target,
            s.progress, workers)
        overrides = {k: v for k, v in (rules or {}).items() if k != 'left_out'}
        overrides.setdefault('sharpness', sharpness)
    else:
        # an update has no place left out: the model's check of its places left out stands (a method that could
        # not vouch stays so, one that could says which added places it never saw), and the novelty rule the
        # model was trained with (chosen on its other building, or asked for) is kept
        prior_filtered = (prior.training.get('calibration') or {}).get('filtered_reliable') or {}
        unknown, overrides = [], {'kept': {m: f for m, f in prior_filtered.items() if f},
                                  'added': [p for p in places if p not in prior.places]}
        overrides.update(_kept_novelty_rule(prior.calibration.novelty))
    calibration, calibration_facts = calibrate_model(
        places, [c.name for c in cues], y_hold, scores_by_method, similarity, weights, taus, list(sequence.labels),
        times, holdout_times, unknown_rate, target_precision, fps, unknown=unknown, default_method=default_method,
        **overrides)
    calibration_facts['sequence'] = {'frames': int(len(sequence)),
                                     'times': 'stamps' if getattr(sequence, 'stamps', None) is not None
                                     else f'frame order at {fps:g} fps'
                                     + (f', every {step}th frame' if step > 1 else '')}
    if prior is not None:
        calibration_facts['held_out'] = aligned['facts']
        if prior.calibration.novelty is not None:
            calibration_facts['novelty_choice']['rule'] = 'kept from the model updated (no unknown frames)'

    history = []
    if prior is not None:
        reduction_facts = {f.model.name: f.reduction for f in fits}
        history = [dict(h) for h in prior.history] or [_first_entry(prior)]
        history.append({
            'run': str(getattr(dataset, 'root', '')), 'frames': int(len(dataset)), 'train_frames': int(len(y_new)),
            'skipped_while_reading': dict(getattr(dataset, 'skipped', {}) or {}), 'already_in_model': len(already),
            'every': s.every, 'new_places': new_places,
            'frames_per_place': {p: int(np.sum(y_new == j)) for j, p in enumerate(places) if np.any(y_new == j)},
            'reduction': s.reduce or 'none', 'budget': s.budget, 'sv_weight': s.sv_weight, 'search': s.search,
            'frame_sizes': size.facts(), 'support_vectors': reduction_facts,
            'seconds': round(time.perf_counter() - t_start, 3),
            'at': _dt.datetime.now(_dt.timezone.utc).isoformat(timespec='seconds'),
        })
    frames_per_place = {p: int(np.sum(y_new == j)) for j, p in enumerate(places)}
    if prior is not None:
        before = prior.training.get('frames_per_place') or {}
        frames_per_place = {p: int(before.get(p, 0)) + n for p, n in frames_per_place.items()}
    training = {
        'dataset': str(getattr(dataset, 'root', '')), 'n_frames': int(len(dataset)), 'n_train': int(len(y_new)),
        'skipped_while_reading': dict(getattr(dataset, 'skipped', {}) or {}),
        'every': s.every, 'folds': fits[-1].folds, 'seed': s.seed, 'holdout_folds': fits[-1].holdout_folds,
        'frames_per_place': frames_per_place,
        'cross_validation': {f.model.name: f.facts for f in fits}, 'holdout_avg_class_rate': oof_rates,
        'tau_choice': tau_facts, 'methods_unusable': unusable,
        'frame_digests': ([] if prior is None else list(prior.training.get('frame_digests') or [])) + digests,
        # later frames of another width are resized to it (framesize.py)
        'frame_size': list(prior.frame_size) if prior is not None and prior.frame_size else (
            None if size.target is None else list(size.target)),
        'calibration': calibration_facts,
    }
    if prior is None:
        training['other_building'] = None if other_building is None or len(other_building) == 0 else {
            'frames': int(len(other_building)),
            'from': other_building_from or str(getattr(other_building, 'root', '') or '')}
    if prior is None and size.notes():
        training['frame_sizes'] = size.facts()
    if replaced:
        training['default_method_replaced'] = replaced
    if prior is not None:
        training['incremental'] = {'runs': len(history), 'sv_weight': s.sv_weight, 'reduction': s.reduce or 'none',
                                   'budget': s.budget, 'search': s.search, 'weights': s.weights_rule,
                                   'folds': s.fold_rule,
                                   **({'budget_rule': s.budget_rule} if s.budget is not None else {})}
    training['scikit_learn'] = sklearn.__version__
    training['trained_at'] = _dt.datetime.now(_dt.timezone.utc).isoformat(timespec='seconds')
    return PlaceModel(places, [f.model for f in fits], weights, taus, default_method, training, calibration,
                      history=history)


def _left_out_frames(left_out: list, y: np.ndarray) -> list:
    """`UnknownFrames` of each place left out: per cue [(place, OutOfFold, Dhat_oof)] -> one per place."""
    from place_recognition.training.calibrate import PLACE_LEFT_OUT, UnknownFrames
    out = []
    if not left_out:
        return out
    for p in range(len(left_out[0])):
        rows = np.flatnonzero(y == p)
        keep = [j for j in range(int(y.max()) + 1) if j != p]
        by_method = {method: [oof.scores(method, dhat[keep]) for _, oof, dhat in (cue[p] for cue in left_out)]
                     for method in METHODS}
        similarity = np.stack([cue[p][1].similarity for cue in left_out], axis=1)
        out.append(UnknownFrames(PLACE_LEFT_OUT, by_method, similarity, None, {'place': int(p)}, rows))
    return out


def _other_building_frames(other, cue_models: list, sharpness: np.ndarray, frame_size, progress: bool,
                           workers: int) -> list:
    """`UnknownFrames` of another building's frames, scored by the model's cues (none without frames)."""
    from place_recognition.training.calibrate import OTHER_BUILDING, UnknownFrames
    if other is None or len(other) == 0:
        return []
    thresholds = calibrate_thresholds(sharpness)
    images, bad = [], []
    for image in other.iter_images():
        image, _ = conform(image, frame_size)
        images.append(image)
        bad.append(assess(image, thresholds).uninformative)
    feats = extract_features(_Frames(images), [c.cue for c in cue_models], progress, workers)
    per_method = {method: [] for method in METHODS}
    similarity = []
    for c in cue_models:
        f_oaa, f_oao, sim = c.decision_and_similarity(feats[c.name])
        empty = np.array([c.cue.is_empty(f) for f in feats[c.name]], bool)
        similarity.append(np.where(empty, 0.0, sim))
        for method in METHODS:
            per_method[method].append(scores(method, f_oaa, f_oao, c.dhat_for(method)))
    return [UnknownFrames(OTHER_BUILDING, per_method, np.stack(similarity, axis=1), np.asarray(bad, bool),
                          {'frames': len(images)})]


class _Frames:
    """Images in memory as the extraction pool reads a data set."""

    def __init__(self, images: list):
        self.images = images
        self.labels = [''] * len(images)

    def __len__(self) -> int:
        return len(self.images)

    def iter_images(self, indices=None):
        return iter(self.images if indices is None else [self.images[int(i)] for i in indices])

    def image(self, i: int):
        return self.images[int(i)]
