"""Update a trained model with a new run, without the frames of the runs it was trained on.

The fixed-partition incremental SVM (Luo, Pronobis, Caputo and Jensfelt, IROS 2007): the support
vectors of the model stand for the data it was trained on (a machine trained on its support vectors
alone is the machine trained on all its frames), so the new machines of each cue are trained on the old
support vectors (their features are the model's support bank) plus the new run's frames. `update_model`
is the fitting path of `train` (`fit.fit_model`) started from the model instead of from nothing.

Weights. Each old support vector stands for some training frames: the frames of its place that it
replaced, written in the model as `support_weight` (a model trained once, with no such array, has its
place's training frames spread evenly over the place's support vectors). With `sv_weight='count'` (the
default) it enters the new machines with that weight as a per-sample C (libsvm's
`sample_weight`: 0 <= alpha_i <= C w_i) and in the means Dhat; so an old run of 200 frames kept as 60
support vectors still counts as 200 frames against the new run's frames instead of 60 (Rueping 2001
weights old support vectors the same way). `sv_weight='one'` treats them as ordinary frames. After
training, every training sample hands its frames to the most similar support vector of its place, so
the new model's `support_weight` again says how many frames each one stands for.

Choices, as `train` makes them, on the new run's frames plus the kept support vectors (`fit`):
1. C and gamma per cue by cross-validation: `train`'s shuffled folds over both (the kept support
   vectors are held out in turn as well, so a choice that forgets the old runs is penalised; a model that
   kept every frame cross-validates as batch training would; `fold_rule='dealt'`: kept and new samples
   dealt round the folds separately, the earlier rule). By default
   (`grid='climb'`) a climb on the whole grid from the model's C and gamma (`folds.climb`): the 3 x 3
   block around the best point, moved until its centre is best, so it reaches what the whole grid would
   choose where the rate rises towards it, at about half the fits of the whole grid; `grid='near'`
   searches only the block around the model's point, `grid='full'` the whole grid as `train` does.
2. Dhat_oof, the G-DAS weights (nearest the weights that keep each cue's say: `fit.reference_weights`;
   `weights='equal'`: nearest equal weights as `train`), tau and the calibration (novelty, `reliable`,
   the temporal filter's temperatures and gate) on held-out decisions of both: contiguous stretches of
   the new run, and the kept support vectors in their training order, each held out by machines trained
   on the rest.
3. The temporal filter's transitions from the new run's sequence (places it never visits keep the
   smoothed prior).
With a reduction the held-out machines are reduced the same way (the budget scaled to their share of
the samples), so the calibration sees decisions like the saved model's.

New places: places of the run the model does not know are appended to its places; the old support
vectors keep their labels and the new machines learn the new places from the run. Places absent from the
run stay, learned from their kept support vectors only.

Frames of another size: resized to the model's frame size before extraction, as `classify` resizes them
(`framesize.RunSize`; a run too narrow to enlarge is refused).

The model's `history` gains one entry per update: the run, its frames and their sizes, new places, the
support vectors per cue before and after reduction, and the seconds the update took.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Sequence

from place_recognition.model.place_model import PlaceModel
from place_recognition.svm.multiclass import METHODS
from place_recognition.training.fit import FitSettings, fit_model
from place_recognition.training.folds import C_GRID, SEARCHES
from place_recognition.training.reduction import BUDGET_RULES
from place_recognition.util.checks import InvalidOption, check_fps, is_whole

REDUCTIONS = ('exact', 'approximate')
SV_WEIGHTS = ('count', 'one')
GRIDS = SEARCHES
WEIGHT_RULES = ('scale', 'equal')
FOLD_RULES = ('train', 'dealt')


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
    grid: str = 'climb'              # C x gamma searched from the model's choice: climb, near or full
    weights: str = 'scale'           # G-DAS weights nearest those keeping each cue's say ('scale') or equal
    budget_rule: str = 'project'     # a budget's kept support vectors: coefficients projected, or 'retrain'
    fold_rule: str = 'train'         # cross-validation folds: train's over all samples, or 'dealt' (kept, new)
    default_method: str | None = None   # None: the model's (replaced by moaa, and said, if no longer sound)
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
        if self.weights not in WEIGHT_RULES:
            raise InvalidOption('weights', f"must be one of {', '.join(WEIGHT_RULES)}, got {self.weights!r}")
        if self.fold_rule not in FOLD_RULES:
            raise InvalidOption('fold_rule', f"must be one of {', '.join(FOLD_RULES)}, got {self.fold_rule!r}")
        if self.budget_rule not in BUDGET_RULES:
            raise InvalidOption('budget_rule', f"must be one of {', '.join(BUDGET_RULES)}, got {self.budget_rule!r}")
        if self.default_method is not None and self.default_method not in METHODS:
            raise InvalidOption('default_method', f"must be one of {', '.join(METHODS)}, got {self.default_method!r}")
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


def update_model(model: PlaceModel, dataset, options: UpdateOptions | None = None, *,
                 features: dict | None = None, sequence=None) -> PlaceModel:
    """A new `PlaceModel`: `model` updated with the run `dataset` (see the module docstring); `model` is not changed.

    `features` (cue name -> list aligned with `dataset`, already subsampled) skips extraction; `sequence` is
    the run in drive order for the temporal transitions (default: `dataset`).
    """
    opt = options or UpdateOptions()
    settings = FitSettings(
        cue_names=tuple(model.cue_names), cue_configs={c.name: c.config for c in model.cues}, every=opt.every,
        folds=opt.folds, seed=opt.seed, C_grid=tuple(opt.C_grid), search=opt.grid, reduce=opt.reduce,
        budget=opt.budget, budget_rule=opt.budget_rule, sv_weight=opt.sv_weight, weights_rule=opt.weights,
        fold_rule=opt.fold_rule,
        default_method=opt.default_method or model.default_method, method_asked=opt.default_method is not None,
        unknown_rate=opt.unknown_rate, target_precision=opt.target_precision, fps=opt.fps, progress=opt.progress,
        workers=opt.workers)
    return fit_model(model, dataset, settings, features=features, sequence=sequence)
