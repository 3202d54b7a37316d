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
5. Calibration (`calibrate.calibrate_model`), on the contiguous hold-out stretches as well: the
   novelty thresholds (`unknown_rate` of held-out frames above them), the `reliable` thresholds for
   `target_precision`, the temporal filter's likelihood temperatures, and its transitions from the
   training sequence in order."""
from __future__ import annotations

import datetime as _dt
from dataclasses import dataclass, field
from pathlib import Path
from typing import Sequence

import numpy as np
import sklearn

from place_recognition.cues.cue import CUE_NAMES, make_cue, parse_cues
from place_recognition.data.dataset import check_consistent_labels, image_digest
from place_recognition.data.framesize import common_size, conform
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
    cross_validate,
    folds_for,
    left_out_place,
    moaa_oof_margins,
    moaa_oof_problem,
    out_of_fold,
)
from place_recognition.util.checks import InvalidOption, check_fps, is_number, is_whole


def _cue_names(cues) -> tuple[str, ...]:
    """Cue names in cascade order from 'crfh,sift' or a sequence of names, with `parse_cues`' messages."""
    return tuple(parse_cues(cues if isinstance(cues, str) else tuple(cues)))


def frame_digests(train) -> tuple[list[str], list[tuple]]:
    """(digest, shape) of every training frame, read once; two frames with the same pixels and different
    labels are refused (`check_consistent_labels`) before any work."""
    digests, shapes, _ = frame_facts(train)
    return digests, shapes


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
                sequence=None, other_building=None, rules: dict | None = None) -> PlaceModel:
    """Train a `PlaceModel` on a labelled data set (subsampled to every `options.every`-th frame per place).

    `features` (cue name -> list aligned with `dataset`, already subsampled) skips extraction,
    for callers that have them already. `sequence` is the whole training drive in order (labels,
    stamps) the temporal filter learns its transitions from: by default `dataset` itself (when it was
    passed subsampled, each frame stands for `every` frames of the drive). `other_building`: frames of
    another building (their labels are ignored), e.g. the simulated office rendered for a model of a
    real one; the calibration chooses the novelty rule and its margin on them (`calibrate.choose_novelty`).
    With three places or more, each place is also left out in turn (`folds.left_out_place`): its frames,
    scored by a model of the other places, are the unknown rooms of the calibration. `rules`: keyword
    arguments of `calibrate.calibrate_model` after the options that replace the defaults (e.g. {'margin': 0}), plus
    'left_out': False to leave no place out and 'sharpness': None for the fixed blur threshold; for
    comparisons of the rules (scripts/open_set_table.py), the SVMs do not depend on them.
    """
    from place_recognition.data.dataset import every_nth
    from place_recognition.training.calibrate import calibrate_model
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
    y = np.array([places.index(label) for label in train.labels], np.int64)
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
    digests, shapes, sharpness = frame_facts(train)
    workers = available_cores() if opt.workers is None else max(1, int(opt.workers))
    feats = features if features is not None else extract_features(train, cues, opt.progress, workers)
    splits = folds_for(y, opt.folds, opt.seed)
    holdout = folds_for(y, opt.folds, opt.seed, contiguous=True)

    per_cue_holdout, cue_models, cv_tables, moaa_oof_problems, left_out = [], [], {}, [], []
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
        if m >= 3 and (rules or {}).get('left_out', True):
            left_out.append([(p, left_out_place(kernel, y, m, C, gamma, p), dhat_oof) for p in range(m)])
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
    unknown = _left_out_frames(left_out, y) + _other_building_frames(other_building, cue_models, sharpness,
                                                                     getattr(dataset, 'frame_size', None) or
                                                                     common_size(shapes), opt)
    # each training frame stands for `every` frames of the drive when the stamps do not say
    holdout_times = sequence_times(len(train), getattr(train, 'stamps', None), opt.fps, opt.every)
    overrides = {k: v for k, v in (rules or {}).items() if k != 'left_out'}
    overrides.setdefault('sharpness', sharpness)
    calibration, calibration_facts = calibrate_model(
        places, [c.name for c in cues], y,
        {method: [oof.scores(method, dh) for oof, dh in per_cue_holdout] for method in METHODS},
        np.stack([oof.similarity for oof, _ in per_cue_holdout], axis=1), weights, taus,
        list(sequence.labels), times, holdout_times, opt.unknown_rate, opt.target_precision, opt.fps,
        unknown=unknown, default_method=opt.default_method, **overrides)
    calibration_facts['sequence'] = {'frames': int(len(sequence)),
                                     'times': 'stamps' if getattr(sequence, 'stamps', None) is not None
                                     else f'frame order at {opt.fps:g} fps'
                                     + (f', every {step}th frame' if step > 1 else '')}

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
        'other_building': None if other_building is None or len(other_building) == 0 else
        {'frames': int(len(other_building)), 'from': Path(str(getattr(other_building, 'root', '') or '')).name},
        'scikit_learn': sklearn.__version__,
        'trained_at': _dt.datetime.now(_dt.timezone.utc).isoformat(timespec='seconds'),
    }
    return PlaceModel(places, cue_models, weights, taus, opt.default_method, training, calibration)


def _left_out_frames(left_out: list, y: np.ndarray) -> list:
    """`UnknownFrames` of each place left out: per cue [(place, OutOfFold, Dhat_oof)] -> one per place."""
    from place_recognition.training.calibrate import PLACE_LEFT_OUT, UnknownFrames
    out = []
    if not left_out:
        return out
    for p in range(len(left_out[0])):
        rows = np.flatnonzero(y == p)
        keep = [j for j in range(int(y.max()) + 1) if j != p]
        scores = {method: [oof.scores(method, dhat[keep]) for _, oof, dhat in (cue[p] for cue in left_out)]
                  for method in METHODS}
        similarity = np.stack([cue[p][1].similarity for cue in left_out], axis=1)
        out.append(UnknownFrames(PLACE_LEFT_OUT, scores, similarity, None, {'place': int(p)}, rows))
    return out


def _other_building_frames(other, cue_models: list, sharpness: np.ndarray, frame_size, opt: TrainingOptions) -> list:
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
    feats = extract_features(_Frames(images), [c.cue for c in cue_models], opt.progress,
                             available_cores() if opt.workers is None else max(1, int(opt.workers)))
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
