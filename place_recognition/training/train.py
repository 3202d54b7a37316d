"""Training: features, kernel parameters by cross-validation, G-DAS weights and the default tau.

`train_model` is the fitting path `update` uses (`fit.fit_model`) started from an empty model; its options
are `TrainingOptions`. Everything that is chosen is chosen on the training set only, with shuffled,
stratified folds (contiguous folds of a drive hold whole stretches of one place out and bias the estimates):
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
5. Calibration (`calibrate.calibrate_model`), on the contiguous hold-out stretches as well: the
   novelty thresholds (`unknown_rate` of held-out frames above them), the `reliable` thresholds for
   `target_precision`, the temporal filter's likelihood temperatures, and its transitions from the
   training sequence in order."""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Sequence

import numpy as np

from place_recognition.cues.cue import CUE_NAMES, make_cue, parse_cues
from place_recognition.model.place_model import PlaceModel
from place_recognition.reliability.novelty import DEFAULT_TARGET_PRECISION, DEFAULT_UNKNOWN_RATE
from place_recognition.reliability.temporal import DEFAULT_FPS
from place_recognition.svm.multiclass import METHODS
from place_recognition.training.fit import FitSettings, fit_model
from place_recognition.training.folds import C_GRID
from place_recognition.util.checks import InvalidOption, check_fps, is_number, is_whole


def _cue_names(cues) -> tuple[str, ...]:
    """Cue names in cascade order from 'crfh,sift' or a sequence of names, with `parse_cues`' messages."""
    return tuple(parse_cues(cues if isinstance(cues, str) else tuple(cues)))


@dataclass
class TrainingOptions:
    """What `train_model` does, each field checked when the options are made (a bad one is an
    `InvalidOption`, or the cue's own ValueError for `cues` / `cue_configs`, before any work).

    `cues` is a sequence of cue names in cascade order or their comma-separated text ('crfh,sift')."""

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
    # cores for extraction and SVM fits (None: all available; the CLI default); same results
    workers: int | None = 1

    def __post_init__(self) -> None:
        """Refuse every value training cannot use, in the order the CLI has always reported them."""
        if not is_whole(self.every) or self.every < 1:
            raise InvalidOption('every', f'must be >= 1, got {self.every}')
        if not is_whole(self.folds) or self.folds < 2:
            raise InvalidOption('folds', f'must be >= 2, got {self.folds}')
        if not is_number(self.unknown_rate) or not 0 < self.unknown_rate < 0.5:
            raise InvalidOption('unknown_rate', f'must be in (0, 0.5), got {self.unknown_rate}')
        if not is_number(self.target_precision) or not 0 < self.target_precision < 1:
            raise InvalidOption('target_precision', f'must be in (0, 1), got {self.target_precision}')
        try:
            self.fps = check_fps(self.fps, 'fps')       # a rate the temporal filter can use
        except ValueError as e:
            raise InvalidOption('fps', str(e).removeprefix('fps ')) from None
        if not is_whole(self.seed) or not 0 <= self.seed < 2 ** 32:
            raise InvalidOption('seed', f'must be a whole number from 0 to 2**32 - 1, got {self.seed}')
        if self.workers is not None and (not is_whole(self.workers) or self.workers < 1):
            raise InvalidOption('workers', f'must be >= 1, got {self.workers}')
        self.cues = _cue_names(self.cues)
        if self.default_method not in METHODS:
            raise InvalidOption('default_method', f"must be one of {', '.join(METHODS)}, got {self.default_method!r}")
        if not isinstance(self.cue_configs, dict) or not all(
                n in CUE_NAMES and isinstance(c, dict) for n, c in self.cue_configs.items()):
            raise InvalidOption('cue_configs', f'must map cue names ({", ".join(CUE_NAMES)}) to dicts of their '
                                f'options, got {self.cue_configs!r}')
        for name in self.cues:
            try:
                make_cue(name, self.cue_configs.get(name))  # the cue refuses a bad value (e.g. a CRFH descriptor)
            except TypeError as e:                          # an option the cue does not have
                raise InvalidOption('cue_configs', f'{name}: {e}') from None
        try:
            grid = tuple(self.C_grid) if not isinstance(self.C_grid, str) else ()
        except TypeError:
            grid = ()
        if not grid or not all(is_number(c) and 0 < c < np.inf for c in grid):
            raise InvalidOption('C_grid', 'must be a non-empty sequence of positive finite numbers, '
                                f'got {self.C_grid!r}')
        self.C_grid = tuple(float(c) for c in grid)
        if not isinstance(self.progress, (bool, np.bool_)):
            raise InvalidOption('progress', f'must be True or False, got {self.progress!r}')


def train_model(dataset, options: TrainingOptions | None = None, *, features: dict | None = None,
                sequence=None, other_building=None, other_building_from: str | None = None,
                rules: dict | None = None) -> PlaceModel:
    """Train a `PlaceModel` on a labelled data set (subsampled to every `options.every`-th frame per place):
    the fitting path of `update` from an empty model (`fit.fit_model`).

    `features` (cue name -> list aligned with `dataset`, already subsampled) skips extraction,
    for callers that have them already. `sequence` is the whole training drive in order (labels,
    stamps) the temporal filter learns its transitions from: by default `dataset` itself (when it was
    passed subsampled, each frame stands for `every` frames of the drive). `other_building`: frames of
    another building (their labels are ignored), e.g. the simulated office rendered for a model of a
    real one; the calibration chooses the novelty rule and its margin on them (`calibrate.choose_novelty`);
    `other_building_from` says where they came from in `training.other_building` (default: their data set's path).
    With three places or more, each place is also left out in turn (`folds.left_out_place`): its frames,
    scored by a model of the other places, are the unknown rooms of the calibration. `rules`: keyword
    arguments of `calibrate.calibrate_model` after the options that replace the defaults (e.g. {'margin': 0}), plus
    'left_out': False to leave no place out and 'sharpness': None for the fixed blur threshold; for
    comparisons of the rules (scripts/open_set_table.py), the SVMs do not depend on them.
    """
    opt = options or TrainingOptions()
    settings = FitSettings(
        cue_names=tuple(opt.cues), cue_configs=dict(opt.cue_configs), every=opt.every, folds=opt.folds, seed=opt.seed,
        C_grid=tuple(opt.C_grid), default_method=opt.default_method, method_asked=True,
        unknown_rate=opt.unknown_rate, target_precision=opt.target_precision, fps=opt.fps, progress=opt.progress,
        workers=opt.workers)
    return fit_model(None, dataset, settings, features=features, sequence=sequence, other_building=other_building,
                     other_building_from=other_building_from, rules=rules)
