"""Training: features, kernel parameters by cross-validation, G-DAS weights and the default tau.

Everything that is chosen is chosen on the training set only, with shuffled, stratified folds
(contiguous folds of a drive hold whole stretches of one place out and bias the estimates):
1. C and gamma per cue: the grid point with the best out-of-fold place-averaged OaA rate.
2. Out-of-fold decision values of every training frame, with the chosen C and gamma. They give
   Dhat_oof (mean out-of-fold f_j over place j: the `moaa-oof` method) and the scores on which the
   weights and tau are chosen (for `moaa` each held-out frame uses the Dhat of the fold's model).
   `moaa_oof_margins` checks that Dhat_oof can work with the final model; where it cannot (few frames
   per place), `training.methods_unusable` records why and the method is refused downstream.
3. G-DAS weights per method, on the contiguous hold-out stretches: a_1 = 1 for the first cue, each
   further a_p from a log grid by the one-standard-error rule (among the weights whose hold-out rate is
   within one standard error of the best, the one nearest equal weighting; see `choose_weights`).
4. Default tau per method, on the same stretches: the larger of the smallest tau whose hold-out cascade
   rate is within 0.5 points of hold-out G-DAS and the tau that sends 80 % of the first cue's hold-out
   errors to the next cue (see `choose_tau`). A one-cue model has no cascade: its tau is the 90th
   percentile of the hold-out confidence of the frames it got wrong (90 % of its errors flagged unsure).
5. Calibration (`calibration.calibrate_model`), on the contiguous hold-out stretches as well: the
   novelty thresholds (`unknown_rate` of held-out frames above them), the `reliable` thresholds for
   `target_precision`, the temporal filter's likelihood temperatures, and its transitions from the
   training sequence in order.
"""
from __future__ import annotations

import datetime as _dt
import multiprocessing
import os
import threading
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from typing import Sequence

import numpy as np
import sklearn
from sklearn.model_selection import StratifiedKFold
from threadpoolctl import threadpool_limits

from .cues.cue import make_cue
from .datasets import naming_frame
from .framesize import common_size
from .integration import accumulate, cascade
from .model import CueModel, PlaceModel
from .multiclass import METHODS, CueSVM, class_means, decide, scores
from .progress import progress as show_progress
from .openset import DEFAULT_TARGET_PRECISION, DEFAULT_UNKNOWN_RATE, UNKNOWN
from .temporal import DEFAULT_FPS, check_fps, sequence_times

C_GRID = (0.1, 1.0, 10.0, 100.0, 1000.0)
WEIGHT_GRID = tuple(float(2.0 ** k) for k in np.arange(-4, 4.5, 0.5))
TAU_TOLERANCE = 0.005
ERROR_COVERAGE = 0.8      # the default tau sends at least this share of the first cue's hold-out errors on ...
MIN_ERRORS = 10           # ... when it makes at least this many (fewer say too little about its confidence)


def avg_class_rate(y_true: np.ndarray, y_pred: np.ndarray, n_classes: int) -> float:
    """Per-place classification rate averaged with equal weights over the places present (the paper's measure)."""
    rates = [np.mean(y_pred[y_true == j] == j) for j in range(n_classes) if np.any(y_true == j)]
    return float(np.mean(rates)) if rates else float('nan')


def folds_for(y: np.ndarray, folds: int, seed: int, contiguous: bool = False) -> list[tuple[np.ndarray, np.ndarray]]:
    """Stratified folds (as many as the smallest place allows, at least 2).

    shuffled: frames of a place dealt to folds at random; contiguous: each place's frames cut, in
    order, into `folds` consecutive stretches (held-out frames are then not neighbours of training ones).
    """
    smallest = int(np.bincount(y).min())
    k = max(2, min(folds, smallest))
    if smallest < 2:
        raise ValueError('every place needs at least two training frames for cross-validation')
    if not contiguous:
        splitter = StratifiedKFold(n_splits=k, shuffle=True, random_state=seed)
        return list(splitter.split(np.zeros(len(y)), y))
    fold_of = np.zeros(len(y), np.int64)
    for j in np.unique(y):
        idx = np.flatnonzero(y == j)
        fold_of[idx] = np.arange(len(idx)) * k // len(idx)
    return [(np.flatnonzero(fold_of != f), np.flatnonzero(fold_of == f)) for f in range(k)]


@dataclass
class OutOfFold:
    """Out-of-fold decision values of one cue on the training frames."""

    f_oaa: np.ndarray
    f_oao: np.ndarray
    dhat_fold: np.ndarray      # (n, M): in-sample Dhat of the fold model that scored each frame
    similarity: np.ndarray | None = None   # (n,): largest kernel value against that model's support vectors

    def scores(self, method: str, dhat_oof: np.ndarray) -> np.ndarray:
        if method == 'moaa':
            return np.abs(self.dhat_fold - self.f_oaa)
        return scores(method, self.f_oaa, self.f_oao, dhat_oof if method == 'moaa-oof' else None)


def available_cores() -> int:
    """Cores this process may run on (the affinity mask, not the machine's count)."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except (AttributeError, OSError):
        return max(1, os.cpu_count() or 1)


def _parallel_map(fn, items: Sequence, workers: int) -> list:
    """[fn(x) for x in items], on `workers` threads when > 1 (libsvm releases the GIL while it trains);
    BLAS single-threaded meanwhile (no oversubscription)."""
    items = list(items)
    if workers <= 1 or len(items) <= 1:
        return [fn(x) for x in items]
    with threadpool_limits(1), ThreadPoolExecutor(max_workers=min(workers, len(items))) as pool:
        return list(pool.map(fn, items))


def _fold_decisions(kernel: np.ndarray, y: np.ndarray, n_classes: int, C: float, gamma: float,
                    train: np.ndarray, test: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    svm = CueSVM(C=C, gamma=gamma).fit(kernel[np.ix_(train, train)], y[train], n_classes)
    rows = kernel[np.ix_(test, train[svm.support_])]
    a, b = svm.decision_function(rows)
    similarity = rows.max(axis=1) if rows.shape[1] else np.zeros(len(test))   # for the novelty calibration
    return a, b, svm.dhat_, similarity


def _assemble(results, splits, n: int, m: int) -> OutOfFold:
    f_oaa = np.zeros((n, m))
    f_oao = np.zeros((n, m * (m - 1) // 2))
    dhat_fold = np.zeros((n, m))
    similarity = np.zeros(n)
    for (_, test), (a, b, dhat, sim) in zip(splits, results):
        f_oaa[test], f_oao[test], dhat_fold[test], similarity[test] = a, b, dhat, sim
    return OutOfFold(f_oaa, f_oao, dhat_fold, similarity)


def out_of_fold(kernel: np.ndarray, y: np.ndarray, n_classes: int, C: float, gamma: float,
                splits, workers: int = 1) -> OutOfFold:
    """Decision values of every frame from the model of the fold that held it out (folds on `workers` threads)."""
    results = _parallel_map(lambda s: _fold_decisions(kernel, y, n_classes, C, gamma, *s), splits, workers)
    return _assemble(results, splits, len(y), n_classes)


@dataclass
class CrossValidation:
    """What the grid search found: the parameters, the table, and the best point's kernel and out-of-fold values."""

    C: float
    gamma: float
    table: list[dict]
    kernel: np.ndarray
    oof: OutOfFold


def cross_validate(stats, y: np.ndarray, n_classes: int, splits, C_grid: Sequence[float] = C_GRID,
                   progress: bool = False, label: str = '', workers: int = 1) -> CrossValidation:
    """Grid search over C x gamma by out-of-fold OaA place-averaged rate (ties: smaller C, earlier gamma).

    Each gamma's kernel is computed once and serves every C; the (C, fold) fits of one gamma run on
    `workers` threads. Results do not depend on `workers`.
    """
    table = []
    best = None
    splits = list(splits)
    grid = show_progress(range(len(stats.gamma_grid()) * len(C_grid)), desc=f'cross-validating {label}',
                         unit='grid point', enabled=progress, leave=False)
    ticks = iter(grid)
    try:
        for g in stats.gamma_grid():
            kernel = stats.kernel(g)
            tasks = [(C, train, test) for C in C_grid for train, test in splits]
            results = _parallel_map(lambda t: _fold_decisions(kernel, y, n_classes, t[0], g, t[1], t[2]),
                                    tasks, workers)
            for i, C in enumerate(C_grid):
                oof = _assemble(results[i * len(splits):(i + 1) * len(splits)], splits, len(y), n_classes)
                rate = avg_class_rate(y, decide('oaa', oof.f_oaa).best, n_classes)
                table.append({'C': C, 'gamma': g, 'oof_avg_class_rate': rate})
                key = (rate, -C)
                if best is None or key > best[0]:
                    best = (key, C, g, kernel, oof)
                next(ticks, None)
    finally:
        for _ in ticks:        # finish the progress display
            pass
    _, C, g, kernel, oof = best
    return CrossValidation(C, g, table, kernel, oof)


def select_kernel_parameters(stats, y: np.ndarray, n_classes: int, splits, C_grid: Sequence[float] = C_GRID,
                             progress: bool = False, label: str = '', workers: int = 1
                             ) -> tuple[float, float, list[dict]]:
    """(C, gamma, table) with the best out-of-fold OaA place-averaged rate (ties: smaller C, earlier gamma)."""
    cv = cross_validate(stats, y, n_classes, splits, C_grid, progress, label, workers)
    return cv.C, cv.gamma, cv.table


def place_rate_se(y_true: np.ndarray, y_pred: np.ndarray, n_classes: int) -> float:
    """Standard error of the place-averaged rate: sqrt(sum_j r_j (1 - r_j) / n_j) / (places present)."""
    terms = [np.mean(y_pred[y_true == j] == j) for j in range(n_classes) if np.any(y_true == j)]
    counts = [int(np.sum(y_true == j)) for j in range(n_classes) if np.any(y_true == j)]
    return float(np.sqrt(sum(r * (1 - r) / n for r, n in zip(terms, counts))) / len(terms)) if terms else 0.0


def choose_weights(method: str, per_cue: Sequence[np.ndarray], y: np.ndarray, n_classes: int) -> list[float]:
    """G-DAS weights: a_1 = 1, then each a_p over WEIGHT_GRID (greedy), by the one-standard-error rule.

    The hold-out rate is an estimate from a few hundred frames, with a standard error of a few points,
    and it is flat over a wide range of weights; its maximum is then mostly noise (on a simulated run it
    picked a_2 = 16 where equal weights generalise to other lighting far better). So among the weights
    whose hold-out rate is within one standard error of the best one (Breiman's rule), the one nearest
    equal weighting (|log a| smallest) is chosen; with a perfect best rate the error is 0 and only the
    best weights qualify.
    """
    weights = [1.0]
    for p in range(1, len(per_cue)):
        preds = [decide(method, accumulate(per_cue[:p + 1], weights + [a])).best for a in WEIGHT_GRID]
        rates = np.array([avg_class_rate(y, pred, n_classes) for pred in preds])
        top = int(np.argmax(rates))
        tolerance = place_rate_se(y, preds[top], n_classes) + 1e-12
        eligible = [a for a, r in zip(WEIGHT_GRID, rates) if r >= rates[top] - tolerance]
        weights.append(min(eligible, key=lambda a: (abs(np.log(a)), -a)))
    return weights


def choose_tau(method: str, per_cue: Sequence[np.ndarray], weights: Sequence[float], y: np.ndarray,
               n_classes: int) -> tuple[float, dict]:
    """Default tau by the rule in the module docstring; returns (tau, facts about the choice).

    With two or more cues tau is the larger of (a) the smallest tau whose hold-out cascade rate is within
    TAU_TOLERANCE of hold-out G-DAS and (b), when the first cue makes at least MIN_ERRORS hold-out errors,
    the tau below which ERROR_COVERAGE of those errors' confidences lie (so that many of the first cue's
    mistakes get the second cue). (a) alone trusts the hold-out gain of G-DAS over the first cue, which on
    a single training drive can be a point or two (it was on the simulated office, where G-DAS gains 4-8
    points on new runs) and then sends almost nothing to the second cue; (b) needs only the first cue.
    """
    first = decide(method, weights[0] * np.asarray(per_cue[0], np.float64))
    wrong = first.confidence[(first.best != y) & np.isfinite(first.confidence)]
    if len(per_cue) == 1:
        tau = float(np.percentile(wrong, 90)) if len(wrong) else 0.0
        return tau, {'rule': '90th percentile of hold-out confidence of errors', 'holdout_errors': int(len(wrong))}
    target = avg_class_rate(y, decide(method, accumulate(per_cue, weights)).best, n_classes)
    # cascade() sends on the frames with confidence < tau: the smallest confidence sends none, and
    # just above each confidence sends that frame and all less confident ones.
    conf = np.unique(first.confidence[np.isfinite(first.confidence)])
    candidates = np.concatenate([conf[:1], np.nextafter(conf, np.inf)]) if len(conf) else np.zeros(1)
    tau_gdas = None
    for tau in candidates:
        result, used = cascade(method, per_cue, weights, float(tau))
        if avg_class_rate(y, result.best, n_classes) >= target - TAU_TOLERANCE:
            tau_gdas = float(tau)
            break
    if tau_gdas is None:
        raise AssertionError('unreachable: tau above every confidence reproduces G-DAS')
    tau_errors = (float(np.nextafter(np.percentile(wrong, 100 * ERROR_COVERAGE), np.inf))
                  if len(wrong) >= MIN_ERRORS else None)
    tau = tau_gdas if tau_errors is None else max(tau_gdas, tau_errors)
    result, used = cascade(method, per_cue, weights, tau)
    return tau, {
        'rule': (f'larger of: smallest tau with hold-out cascade rate within {100 * TAU_TOLERANCE:g} points of '
                 f'hold-out G-DAS; tau sending {100 * ERROR_COVERAGE:g} % of the first cue\'s hold-out errors on '
                 f'(when it makes at least {MIN_ERRORS})'),
        'tau_gdas_rule': tau_gdas, 'tau_error_rule': tau_errors, 'holdout_first_cue_errors': int(len(wrong)),
        'holdout_gdas_avg_class_rate': target, 'holdout_cascade_avg_class_rate': avg_class_rate(y, result.best, n_classes),
        'holdout_second_cue_fraction': float(np.mean(used > 1))}


def moaa_oof_margins(dhat: np.ndarray, dhat_oof: np.ndarray, f_oaa_oof: np.ndarray, y: np.ndarray) -> np.ndarray:
    """Per place j: (Dhat_oof_j - mean out-of-fold f_j of the other places' frames) - (Dhat_j - Dhat_oof_j).

    `moaa-oof` decides by V_j = |Dhat_oof_j - f_j|. A frame of place j that the final model scores as
    typically as its training frames (f_j = in-sample Dhat_j) gets V_j = Dhat_j - Dhat_oof_j; a frame of
    another place gets about Dhat_oof_j - (their mean out-of-fold f_j). The rule can only prefer the right
    place when the first is smaller, i.e. when the margin is positive for every place. With few frames
    per fold it is not: the fold machines barely separate the places (Dhat_oof_j at or below the other
    places' values) while the final machine does, and the rule then prefers the wrong places, below chance.
    """
    m = len(dhat)
    others = np.array([f_oaa_oof[y != j, j].mean() for j in range(m)])
    return (dhat_oof - others) - (dhat - dhat_oof)


def moaa_oof_problem(margins: np.ndarray, places: Sequence[str], frames_per_place: int) -> str | None:
    """Why `moaa-oof` is not usable for a cue with these `moaa_oof_margins` (None when it is)."""
    j = int(np.argmin(margins))
    if margins[j] > 0:
        return None
    return (f"for place '{places[j]}' the out-of-fold Dhat is nearer the other places' out-of-fold scores than "
            f"the in-sample Dhat (margin {margins[j]:.3g}), so frames as typical as the training frames would be "
            f"classified as other places ({frames_per_place} training frames in the smallest place)")


_WORKER_CUES: list = []
_MIN_FRAMES_PER_WORKER = 32      # below this, starting worker processes costs more than it saves


def _init_worker(specs: list[tuple[str, dict]]) -> None:
    """Worker process: build the cues once and run OpenCV and BLAS on one thread (the pool is the parallelism)."""
    import cv2

    from .memory import keep_freed_memory
    keep_freed_memory()
    cv2.setNumThreads(1)
    threadpool_limits(1)
    _WORKER_CUES[:] = [make_cue(name, config) for name, config in specs]


def _extract_in_worker(image: np.ndarray) -> list | ValueError:
    """The features of one frame, or the ValueError it raised: returned, not raised, because a raised
    error comes back for its whole chunk of frames and would no longer say which frame it was."""
    try:
        return [c.extract(image) for c in _WORKER_CUES]
    except ValueError as e:
        return e


def _pool_ignoring_sigint(context, workers: int, specs: list[tuple[str, dict]]):
    """A worker pool whose processes ignore Ctrl-C: the parent alone handles it (and terminates them when
    the `with` block ends), so an interrupt prints one line instead of a traceback from every worker.

    The workers are started while SIGINT is ignored; an ignored signal stays ignored across exec, and
    Python installs its own Ctrl-C handler only where SIGINT is at its default."""
    import signal
    if threading.current_thread() is not threading.main_thread():
        return context.Pool(workers, initializer=_init_worker, initargs=(specs,))
    previous = signal.signal(signal.SIGINT, signal.SIG_IGN)
    try:
        return context.Pool(workers, initializer=_init_worker, initargs=(specs,))
    finally:
        signal.signal(signal.SIGINT, previous)


def extract_features(dataset, cues: Sequence, progress: bool = False, workers: int | None = 1) -> dict[str, list]:
    """Every cue's feature of every frame, decoding each image once.

    With `workers` > 1 (None: every available core) and enough frames, the frames are decoded here
    and their features extracted by a pool of worker processes, in data set order; the features are
    the same as serial extraction. The pool starts processes by spawning, so a script that asks for it
    needs the usual `if __name__ == '__main__':` guard; the library default is one worker (the CLI
    uses every core).
    """
    workers = available_cores() if workers is None else int(workers)
    workers = max(1, min(workers, len(dataset) // _MIN_FRAMES_PER_WORKER))
    out = {c.name: [] for c in cues}
    images = dataset.iter_images()
    ticks = iter(show_progress(range(len(dataset)), desc='extracting features', enabled=progress, unit='frame'))
    done = 0            # frames finished: an error is about the next one, and names its file (naming_frame)
    try:
        if workers == 1:
            for image in images:
                with naming_frame(dataset, done):
                    for c in cues:
                        out[c.name].append(c.extract(image))
                done += 1
                next(ticks, None)
            return out
        specs = [(c.name, c.config()) for c in cues]
        context = multiprocessing.get_context('spawn')    # no fork of a process with BLAS/OpenCV threads
        with _pool_ignoring_sigint(context, workers, specs) as pool:
            results = pool.imap(_extract_in_worker, images, chunksize=4)
            while done < len(dataset):
                with naming_frame(dataset, done):
                    features = next(results)
                    if isinstance(features, ValueError):
                        raise features
                for c, f in zip(cues, features):
                    out[c.name].append(f)
                done += 1
                next(ticks, None)
    finally:
        for _ in ticks:
            pass
    return out


@dataclass
class TrainingOptions:
    cues: Sequence[str] = ('crfh', 'sift')
    cue_configs: dict = field(default_factory=dict)
    every: int = 5
    folds: int = 5
    seed: int = 0
    C_grid: Sequence[float] = C_GRID
    default_method: str = 'moaa'
    progress: bool = False
    unknown_rate: float = DEFAULT_UNKNOWN_RATE        # held-out known frames allowed above the novelty threshold
    target_precision: float = DEFAULT_TARGET_PRECISION  # precision of the `reliable` flag on held-out frames
    fps: float = DEFAULT_FPS                          # frame rate of a training sequence without stamps
    workers: int | None = 1         # cores for extraction and SVM fits (None: all available; the CLI default); same results

    def __post_init__(self) -> None:
        """Refuse a frame rate the temporal filter cannot use (`temporal.check_fps`) before any work."""
        self.fps = check_fps(self.fps, 'the training frame rate (fps)')


def train_model(dataset, options: TrainingOptions | None = None, *, features: dict | None = None,
                sequence=None) -> PlaceModel:
    """Train a `PlaceModel` on a labelled data set (subsampled to every `options.every`-th frame per place).

    `features` (cue name -> list aligned with `dataset`, already subsampled) skips extraction,
    for callers that have them already. `sequence` is the whole training drive in order (labels,
    stamps) the temporal filter learns its transitions from: by default `dataset` itself (when it was
    passed subsampled, each frame stands for `every` frames of the drive).
    """
    from .calibration import calibrate_model
    from .datasets import check_consistent_labels, every_nth, image_digest
    opt = options or TrainingOptions()
    cues = [make_cue(n, opt.cue_configs.get(n)) for n in opt.cues]     # a bad option is refused before any work
    train = every_nth(dataset, opt.every) if features is None else dataset
    places = list(train.places)
    if len(places) < 2:
        raise ValueError(f"training needs at least two places, got {len(places)}"
                         + (f" ({', '.join(places)})" if places else ''))
    if UNKNOWN in places:
        raise ValueError(f"a place is called {UNKNOWN!r}, which is reserved for frames of places the model does "
                         f"not know: rename it or leave those frames out of training")
    y = np.array([places.index(l) for l in train.labels], np.int64)
    m = len(places)
    counts = np.bincount(y, minlength=m)
    if counts.min() < 2:
        j = int(np.argmin(counts))
        of = (f' (every {opt.every}-th of its {dataset.labels.count(places[j])} frames)'
              if features is None and opt.every > 1 else '')
        raise ValueError(f"place '{places[j]}' has {counts[j]} training frame{of}; every place needs at least "
                         'two for cross-validation')
    # which frames the model is trained on (stored, so an evaluation can flag test frames that are training
    # frames); two frames with the same pixels and different labels are refused before any work
    digests, shapes = [], []
    for image in train.iter_images():
        digests.append(image_digest(image))
        shapes.append(image.shape)
    check_consistent_labels(train, digests)
    workers = available_cores() if opt.workers is None else max(1, int(opt.workers))
    feats = features if features is not None else extract_features(train, cues, opt.progress, workers)
    splits = folds_for(y, opt.folds, opt.seed)
    holdout = folds_for(y, opt.folds, opt.seed, contiguous=True)

    per_cue_holdout, cue_models, cv_tables, moaa_oof_problems = [], [], {}, []
    for cue in cues:
        bank = cue.bank(feats[cue.name])
        stats = cue.pairwise(bank, workers=workers)
        cv = cross_validate(stats, y, m, splits, opt.C_grid, opt.progress, cue.name, workers)
        C, gamma, table, kernel = cv.C, cv.gamma, cv.table, cv.kernel
        dhat_oof = class_means(cv.oof.f_oaa, y, m)      # the grid's out-of-fold pass at (C, gamma)
        svm = CueSVM(C=C, gamma=gamma).fit(kernel, y, m)
        margins = moaa_oof_margins(svm.dhat_, dhat_oof, cv.oof.f_oaa, y)
        problem = moaa_oof_problem(margins, places, int(np.bincount(y).min()))
        if problem:
            moaa_oof_problems.append(f'{cue.name}: {problem}')
        cue_models.append(CueModel(cue.name, cue.config(), svm, bank.subset(svm.support_), dhat_oof))
        per_cue_holdout.append((out_of_fold(kernel, y, m, C, gamma, holdout, workers), dhat_oof))
        cv_tables[cue.name] = {'C': C, 'gamma': gamma, 'grid': table, 'n_support': int(len(svm.support_)),
                               'empty_features': int(sum(cue.is_empty(f) for f in feats[cue.name])),
                               'moaa_oof_margins': {p: float(v) for p, v in zip(places, margins)}}

    unusable = {'moaa-oof': '; '.join(moaa_oof_problems)} if moaa_oof_problems else {}
    if opt.default_method in unusable:
        raise ValueError(f'default method {opt.default_method} is not usable on this training set: '
                         f'{unusable[opt.default_method]}; choose another method')
    weights, taus, oof_rates, tau_facts = {}, {}, {}, {}
    for method in METHODS:
        v = [oof.scores(method, dh) for oof, dh in per_cue_holdout]
        weights[method] = choose_weights(method, v, y, m)
        taus[method], tau_facts[method] = choose_tau(method, v, weights[method], y, m)
        oof_rates[method] = {c.name: avg_class_rate(y, decide(method, v[i]).best, m) for i, c in enumerate(cues)}
        if len(cues) > 1:
            oof_rates[method]['gdas'] = avg_class_rate(y, decide(method, accumulate(v, weights[method])).best, m)

    if sequence is None:
        sequence, step = (dataset, 1) if features is None else (dataset, opt.every)
    else:
        step = 1
    times = sequence_times(len(sequence), getattr(sequence, 'stamps', None), opt.fps, step)
    # each training frame stands for `every` frames of the drive when the stamps do not say
    holdout_times = sequence_times(len(train), getattr(train, 'stamps', None), opt.fps, opt.every)
    calibration, calibration_facts = calibrate_model(
        places, [c.name for c in cues], y,
        {method: [oof.scores(method, dh) for oof, dh in per_cue_holdout] for method in METHODS},
        np.stack([oof.similarity for oof, _ in per_cue_holdout], axis=1), weights, taus,
        list(sequence.labels), times, holdout_times, opt.unknown_rate, opt.target_precision, opt.fps)
    calibration_facts['sequence'] = {'frames': int(len(sequence)),
                                     'times': 'stamps' if getattr(sequence, 'stamps', None) is not None
                                     else f'frame order at {opt.fps:g} fps' + (f', every {step}th frame' if step > 1 else '')}

    training = {
        'dataset': str(getattr(dataset, 'root', '')), 'n_frames': int(len(dataset)), 'n_train': int(len(y)),
        'every': opt.every, 'folds': len(splits), 'seed': opt.seed,
        'holdout_folds': len(holdout),
        'frames_per_place': {p: int(np.sum(y == j)) for j, p in enumerate(places)},
        'cross_validation': cv_tables, 'holdout_avg_class_rate': oof_rates, 'tau_choice': tau_facts,
        'methods_unusable': unusable,
        'frame_digests': digests,
        'frame_size': common_size(shapes),     # later frames of another width are resized to it (framesize.py)
        'calibration': calibration_facts,
        'scikit_learn': sklearn.__version__,
        'trained_at': _dt.datetime.now(_dt.timezone.utc).isoformat(timespec='seconds'),
    }
    return PlaceModel(places, cue_models, weights, taus, opt.default_method, training, calibration)
