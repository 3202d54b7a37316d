"""Folds, out-of-fold decisions and cross-validation of the kernel parameters."""
from __future__ import annotations

from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from typing import Sequence

import numpy as np
from sklearn.model_selection import StratifiedKFold
from threadpoolctl import threadpool_limits

from place_recognition.svm.multiclass import CueSVM, decide, scores
from place_recognition.svm.rates import avg_class_rate
from place_recognition.util.progress import progress as show_progress

C_GRID = (0.1, 1.0, 10.0, 100.0, 1000.0)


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


def _parallel_map(fn, items: Sequence, workers: int) -> list:
    """[fn(x) for x in items], on `workers` threads when > 1 (libsvm releases the GIL while it trains);
    BLAS single-threaded meanwhile (no oversubscription)."""
    items = list(items)
    if workers <= 1 or len(items) <= 1:
        return [fn(x) for x in items]
    with threadpool_limits(1), ThreadPoolExecutor(max_workers=min(workers, len(items))) as pool:
        return list(pool.map(fn, items))


def _fold_decisions(kernel: np.ndarray, y: np.ndarray, n_classes: int, C: float, gamma: float,
                    train: np.ndarray, test: np.ndarray, sample_weight: np.ndarray | None = None
                    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    svm = CueSVM(C=C, gamma=gamma).fit(kernel[np.ix_(train, train)], y[train], n_classes,
                                       None if sample_weight is None else sample_weight[train])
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
                splits, workers: int = 1, sample_weight: np.ndarray | None = None) -> OutOfFold:
    """Decision values of every frame from the model of the fold that held it out (folds on `workers` threads;
    `sample_weight` as `CueSVM.fit`)."""
    results = _parallel_map(lambda s: _fold_decisions(kernel, y, n_classes, C, gamma, *s, sample_weight), splits,
                            workers)
    return _assemble(results, splits, len(y), n_classes)


def left_out_place(kernel: np.ndarray, y: np.ndarray, n_classes: int, C: float, gamma: float, place: int) -> OutOfFold:
    """Decision values of the frames of `place` from a model trained on the other places' frames alone (M - 1
    places, in their order without `place`): frames of a room the model does not know, from the user's own data."""
    train, test = np.flatnonzero(y != place), np.flatnonzero(y == place)
    remap = np.full(n_classes, -1, np.int64)
    remap[[j for j in range(n_classes) if j != place]] = np.arange(n_classes - 1)
    svm = CueSVM(C=C, gamma=gamma).fit(kernel[np.ix_(train, train)], remap[y[train]], n_classes - 1)
    rows = kernel[np.ix_(test, train[svm.support_])]
    a, b = svm.decision_function(rows)
    similarity = rows.max(axis=1) if rows.shape[1] else np.zeros(len(test))
    return OutOfFold(a, b, np.repeat(svm.dhat_[None, :], len(test), axis=0), similarity)


@dataclass
class CrossValidation:
    """What the grid search found: the parameters, the table, and the best point's kernel and out-of-fold values."""

    C: float
    gamma: float
    table: list[dict]
    kernel: np.ndarray
    oof: OutOfFold


def cross_validate(stats, y: np.ndarray, n_classes: int, splits, C_grid: Sequence[float] = C_GRID,
                   progress: bool = False, label: str = '', workers: int = 1,
                   sample_weight: np.ndarray | None = None) -> CrossValidation:
    """Grid search over C x gamma by out-of-fold OaA place-averaged rate (ties: smaller C, earlier gamma).

    Each gamma's kernel is computed once and serves every C; the (C, fold) fits of one gamma run on
    `workers` threads. Results do not depend on `workers`. The rate is taken over the frames the splits
    hold out (every frame, for folds that cover them all); `sample_weight` as `CueSVM.fit`.
    """
    table = []
    best = None
    splits = list(splits)
    held = np.unique(np.concatenate([test for _, test in splits]))
    grid = show_progress(range(len(stats.gamma_grid()) * len(C_grid)), desc=f'cross-validating {label}',
                         unit='grid point', enabled=progress, leave=False)
    ticks = iter(grid)
    try:
        for g in stats.gamma_grid():
            kernel = stats.kernel(g)
            tasks = [(C, train, test) for C in C_grid for train, test in splits]
            results = _parallel_map(lambda t: _fold_decisions(kernel, y, n_classes, t[0], g, t[1], t[2],
                                                              sample_weight), tasks, workers)
            for i, C in enumerate(C_grid):
                oof = _assemble(results[i * len(splits):(i + 1) * len(splits)], splits, len(y), n_classes)
                rate = avg_class_rate(y[held], decide('oaa', oof.f_oaa[held]).best, n_classes)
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


SEARCHES = ('climb', 'near', 'full')     # the C x gamma searches of an update (from the model's choice)


class KernelMemo:
    """Kernel inputs that keep the kernel of one gamma once computed (an update needs the model's gamma
    for the model's own scores and its search starts there); other gammas are computed as asked."""

    def __init__(self, stats, gamma: float):
        self.stats, self.gamma = stats, float(gamma)
        self._kept: np.ndarray | None = None

    def gamma_grid(self) -> list[float]:
        return list(self.stats.gamma_grid())

    def kernel(self, gamma: float) -> np.ndarray:
        if float(gamma) != self.gamma:
            return self.stats.kernel(gamma)
        if self._kept is None:
            self._kept = self.stats.kernel(gamma)
        return self._kept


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


def climb(stats, y: np.ndarray, n_classes: int, splits, C_grid: Sequence[float], start: tuple[float, float],
          progress: bool = False, label: str = '', workers: int = 1,
          sample_weight: np.ndarray | None = None) -> CrossValidation:
    """C x gamma by hill climbing on the whole grid from the grid point nearest `start` (C, gamma): the 3 x 3
    block around the best point so far is cross-validated, and the block moves while its best point is not
    its centre (each point once; ties: smaller C, earlier gamma, as `cross_validate`). It reaches any point
    of the grid the rate climbs to, at the cost of the blocks on the way (9 to 15 points from a neighbour)."""
    gammas = list(stats.gamma_grid())
    Cs = sorted(float(c) for c in C_grid)
    splits = list(splits)
    held = np.unique(np.concatenate([test for _, test in splits]))
    done: dict[tuple[int, int], tuple[float, OutOfFold]] = {}
    best_kernel: list = [None, None]          # (gamma index, kernel) of the best point so far
    ticks = iter(show_progress(range(len(Cs) * len(gammas)), desc=f'cross-validating {label}', unit='grid point',
                               enabled=progress, leave=False))

    def evaluate(points: list[tuple[int, int]]) -> None:
        todo = [p for p in points if p not in done]
        for j in sorted({b for _, b in todo}):
            kernel = stats.kernel(gammas[j])
            tasks = [(Cs[i], train, test) for i, b in todo if b == j for train, test in splits]
            results = _parallel_map(lambda t: _fold_decisions(kernel, y, n_classes, t[0], gammas[j], t[1], t[2],
                                                              sample_weight), tasks, workers)
            for k, (i, _) in enumerate([p for p in todo if p[1] == j]):
                oof = _assemble(results[k * len(splits):(k + 1) * len(splits)], splits, len(y), n_classes)
                done[(i, j)] = (avg_class_rate(y[held], decide('oaa', oof.f_oaa[held]).best, n_classes), oof)
                next(ticks, None)
            if best()[1] == j:
                best_kernel[:] = [j, kernel]

    def best() -> tuple[int, int]:
        return max(done, key=lambda p: (done[p][0], -Cs[p[0]], -p[1]))

    centre = (int(np.argmin([abs(np.log(c / start[0])) for c in Cs])),
              int(np.argmin([abs(np.log(g / start[1])) for g in gammas])))
    try:
        while True:
            evaluate([(i, j) for i in range(max(0, centre[0] - 1), min(len(Cs), centre[0] + 2))
                      for j in range(max(0, centre[1] - 1), min(len(gammas), centre[1] + 2))])
            if best() == centre:
                break
            centre = best()
    finally:
        for _ in ticks:
            pass
    i, j = best()
    table = [{'C': Cs[a], 'gamma': gammas[b], 'oof_avg_class_rate': done[(a, b)][0]}
             for b in range(len(gammas)) for a in range(len(Cs)) if (a, b) in done]
    return CrossValidation(Cs[i], gammas[j], table, best_kernel[1], done[(i, j)][1])


def search_kernel_parameters(stats, y: np.ndarray, n_classes: int, splits, C_grid: Sequence[float] = C_GRID,
                             search: str = 'full', start: tuple[float, float] | None = None, progress: bool = False,
                             label: str = '', workers: int = 1,
                             sample_weight: np.ndarray | None = None) -> CrossValidation:
    """C x gamma by cross-validation: the whole grid ('full', and always without a `start`), the grid point
    nearest `start` (a model's C and gamma) and its neighbours ('near'), or a climb from it ('climb')."""
    if search not in SEARCHES:
        raise ValueError(f"search must be one of {', '.join(SEARCHES)}, got {search!r}")
    if start is None or search == 'full':
        return cross_validate(stats, y, n_classes, splits, C_grid, progress, label, workers, sample_weight)
    if search == 'near':
        return cross_validate(_NearGrid(stats, start[1]), y, n_classes, splits, near_C(C_grid, start[0]), progress,
                              label, workers, sample_weight)
    return climb(stats, y, n_classes, splits, C_grid, start, progress, label, workers, sample_weight)


def select_kernel_parameters(stats, y: np.ndarray, n_classes: int, splits, C_grid: Sequence[float] = C_GRID,
                             progress: bool = False, label: str = '', workers: int = 1
                             ) -> tuple[float, float, list[dict]]:
    """(C, gamma, table) with the best out-of-fold OaA place-averaged rate (ties: smaller C, earlier gamma)."""
    cv = cross_validate(stats, y, n_classes, splits, C_grid, progress, label, workers)
    return cv.C, cv.gamma, cv.table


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
