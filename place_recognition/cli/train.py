"""`place-recognition train DATASET --out MODEL`, and the training options it shares with `experiment`."""
from __future__ import annotations

import argparse

from place_recognition.cli.common import (
    add_dataset_options,
    check_out,
    frame_size_notes,
    load_dataset,
    named_options,
    progress,
    skipped_note,
    warn,
)

# the CLI option of each TrainingOptions field, so the object's one-line message names what the user typed
OPTION_OF_FIELD = {'every': '--every', 'folds': '--folds', 'seed': '--seed', 'workers': '--workers',
                   'unknown_rate': '--unknown-rate', 'target_precision': '--precision', 'fps': '--fps',
                   'default_method': '--method'}


def add_training_options(q: argparse.ArgumentParser) -> None:
    """The options of `train` and `experiment` that become `TrainingOptions`."""
    from place_recognition.reliability.novelty import DEFAULT_UNKNOWN_RATE
    from place_recognition.svm.multiclass import METHODS
    q.add_argument('--cues', default='crfh,sift', help='cues in cascade order (default crfh,sift)')
    q.add_argument('--every', type=int, default=5, help='train on every N-th frame of each place (default 5)')
    q.add_argument('--folds', type=int, default=5, help='cross-validation folds (default 5)')
    q.add_argument('--seed', type=int, default=0, help='seed of the shuffled folds (default 0)')
    q.add_argument('--method', choices=METHODS, default='moaa', help='default method stored in the model')
    q.add_argument('--descriptor', help='CRFH descriptor (default: the 6-D one of the paper)')
    q.add_argument('--max-points', type=int, help='SIFT points kept per image (default 300)')
    q.add_argument('--unknown-rate', type=float, default=DEFAULT_UNKNOWN_RATE,
                   help='fraction of held-out known-place frames allowed above the novelty threshold '
                        f'(default {DEFAULT_UNKNOWN_RATE:g})')
    q.add_argument('--precision', type=float, default=0.99,
                   help='target precision of the reliable flag, chosen on held-out frames (default 0.99)')
    q.add_argument('--fps', type=float, default=5.0,
                   help='frame rate of a training sequence without stamps (list files, folders; default 5)')
    q.add_argument('--workers', type=int, help='cores for feature extraction and SVM fits (default: all; the '
                                               'features and support vectors do not depend on it, the SVM '
                                               'coefficients only in their last digits)')
    q.add_argument('--other-building', default=SIMULATED, metavar='simulated|none|DATASET',
                   help="frames of another building for the open-set calibration: 'simulated' (default: a short "
                        "run of the simulated office, rendered once into the cache; skipped when the training "
                        "frames are a simulator run), 'none', or a data set (folder, list file or bag; labels "
                        'ignored)')


SIMULATED = 'simulated'


def other_building(args: argparse.Namespace, training_spec: str):
    """The frames of another building `train` / `experiment` calibrate with (None: none), as `--other-building` says."""
    choice = args.other_building
    if choice == 'none':
        return None
    if choice == SIMULATED:
        from place_recognition.simulation.other_building import is_simulated_run, other_building_run
        if is_simulated_run(training_spec):
            return None                 # the simulated office is no other building for a model of it
        from place_recognition.data.load import load_unlabelled
        return load_unlabelled(str(other_building_run(progress(args))))
    from place_recognition.data.load import load_unlabelled
    return load_unlabelled(choice, image_topic=getattr(args, 'image_topic', None))


def other_building_from(args: argparse.Namespace) -> str:
    """Where `other_building` takes its frames from, as the model records it (`training.other_building.from`)."""
    return 'simulated office (rendered into the cache)' if args.other_building == SIMULATED else args.other_building


def training_options(args: argparse.Namespace):
    """`TrainingOptions` of the command line; the object checks every value, and a bad one becomes a
    UsageError naming the option."""
    from place_recognition.training.train import TrainingOptions
    configs = {}
    if args.descriptor:
        configs['crfh'] = {'descriptor': args.descriptor}
    if args.max_points is not None:
        configs['sift'] = {'max_points': args.max_points}
    with named_options(OPTION_OF_FIELD):
        return TrainingOptions(cues=args.cues, cue_configs=configs, every=args.every, folds=args.folds,
                               seed=args.seed, default_method=args.method, progress=progress(args),
                               unknown_rate=args.unknown_rate, target_precision=args.precision, fps=args.fps,
                               workers=args.workers)


def add_parser(subparsers) -> None:
    t = subparsers.add_parser('train', help='train a model on a labelled data set')
    t.add_argument('dataset', help='folder per place, places.lst-style list file, or rosbag2 bag')
    t.add_argument('--out', required=True, help='model folder to create')
    t.add_argument('--overwrite', action='store_true', help='replace an existing model folder')
    t.add_argument('--quiet', action='store_true', help='no progress bars')
    add_training_options(t)
    add_dataset_options(t)
    t.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from place_recognition.training.train import train_model
    check_out(args.out, args.overwrite)
    options = training_options(args)
    dataset = load_dataset(args, args.dataset)
    model = train_model(dataset, options, other_building=other_building(args, args.dataset),
                        other_building_from=other_building_from(args))
    model.save(args.out, overwrite=args.overwrite)
    t = model.training
    for line in frame_size_notes(t.get('frame_sizes')) + [skipped_note(dataset, args.dataset)]:
        if line:
            print(line)
    cv = ', '.join(f"{c}: C={v['C']:g} gamma={v['gamma']:.3g} ({v['n_support']} SV)"
                   for c, v in t['cross_validation'].items())
    print(f"trained on {t['n_train']} of {t['n_frames']} frames ({len(model.places)} places); {cv}")
    print(f"default method {model.default_method}, tau {model.tau[model.default_method]:.4g}; saved {args.out}")
    for method, reason in model.methods_unusable.items():
        warn(f'method {method} is not usable with this model (recorded in model.json): {reason}')
    print(format_calibration(model))
    return 0


def format_calibration(model) -> str:
    """One line on the novelty and reliable calibration (held-out figures)."""
    cal = model.calibration
    if cal.novelty is None or cal.reliable is None:
        return 'not calibrated for novelty / reliable (model saved before they existed)'
    facts = cal.reliable.holdout.get(model.default_method, {})
    precision, coverage = facts.get('holdout_precision'), facts.get('holdout_coverage')
    fmt = lambda v: 'n/a' if v is None or v != v else f'{100 * v:.1f}%'   # noqa: E731
    return (f'unknown above novelty 1 ({100 * cal.novelty.rate:g}% of held-out known frames); reliable at '
            f'{100 * cal.reliable.target:g}% target precision: held-out precision {fmt(precision)}, '
            f'coverage {fmt(coverage)}')
