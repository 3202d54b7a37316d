"""`place-recognition update MODEL DATASET --out NEW_MODEL [--budget N | --reduce exact|approximate]`.

Adds a run to a model without the frames of the runs it was trained on (`training.incremental`) and
writes the result as a new model folder. MODEL is never written; --out is refused when it is MODEL, and
an existing --out is replaced only with --overwrite and only when it is a model folder (`check_model_out`).
Mistakes are ValueErrors (`UpdateOptions` checks every option; a `UsageError` names the one typed), which the
CLI prints as one `place-recognition: error: ...` line.
"""
from __future__ import annotations

import argparse
from pathlib import Path

from place_recognition.cli.common import (
    add_dataset_options,
    check_out,
    frame_size_notes,
    load_dataset,
    named_options,
    number,
    skipped_note,
    warn,
)


def add_parser(subparsers) -> argparse.ArgumentParser:
    """Register the `update` command on an argparse subparsers object; returns its parser."""
    from place_recognition.svm.multiclass import METHODS
    u = subparsers.add_parser('update', help='add a run to a model without the old frames (incremental learning)')
    u.add_argument('model', help='model folder to update (not changed)')
    u.add_argument('dataset', help='the new run: folder per place, places.lst-style list file, or rosbag2 bag')
    u.add_argument('--out', required=True, help='model folder to create for the updated model')
    u.add_argument('--overwrite', action='store_true', help='replace an existing model folder at --out')
    u.add_argument('--budget', help='keep at most N support vectors per cue (approximate reduction)')
    u.add_argument('--reduce', choices=('exact', 'approximate'),
                   help='exact: drop support vectors the others express (no decision changes); '
                        'approximate: needs --budget')
    u.add_argument('--every', default='5', help='train on every N-th frame of each place of the run (default 5)')
    u.add_argument('--folds', default='5', help='cross-validation folds (default 5)')
    u.add_argument('--seed', default='0', help='seed of the shuffled folds (default 0)')
    u.add_argument('--sv-weight', choices=('count', 'one'), default='count',
                   help='old support vectors weigh the frames they stand for (count, default) or one frame each')
    u.add_argument('--grid', choices=('climb', 'near', 'full'), default='climb',
                   help="C x gamma searched from the model's choice: a climb on the whole grid (climb, default), "
                        "the model's grid point and its neighbours (near), or all of it (full)")
    u.add_argument('--method', choices=METHODS,
                   help="default method stored in the updated model (default: the model's; replaced by moaa, "
                        "with a warning, if the update makes it unsound)")
    u.add_argument('--workers', help='cores for feature extraction and SVM fits (default: all)')
    u.add_argument('--quiet', action='store_true', help='no progress bars')
    add_dataset_options(u)
    u.set_defaults(func=run)
    return u


# the CLI option of each UpdateOptions field, so the object's one-line message names what the user typed
OPTION_OF_FIELD = {'every': '--every', 'folds': '--folds', 'seed': '--seed', 'workers': '--workers',
                   'budget': '--budget', 'reduce': '--reduce', 'sv_weight': '--sv-weight', 'grid': '--grid',
                   'default_method': '--method'}


def _check_out(model: Path, out: Path, overwrite: bool) -> None:
    """--out is a new folder (or, with --overwrite, a model folder), never the model being updated."""
    if out.resolve() == model.resolve():
        raise ValueError(f'--out {out}: is the model being updated; choose a new folder (nothing was written)')
    check_out(str(out), overwrite, '--out')


def run(args: argparse.Namespace) -> int:
    """The `update` command (0 on success; mistakes raise ValueError)."""
    from place_recognition.model.place_model import PlaceModel
    from place_recognition.training.incremental import UpdateOptions, update_model
    model_dir, out = Path(args.model), Path(args.out)
    whole = {field: None if getattr(args, field) is None else number(getattr(args, field), int, OPTION_OF_FIELD[field])
             for field in ('every', 'folds', 'seed', 'workers', 'budget')}          # given as text
    with named_options(OPTION_OF_FIELD):          # UpdateOptions checks every value; its error names the option
        options = UpdateOptions(**whole, reduce=args.reduce, sv_weight=args.sv_weight, grid=args.grid,
                                default_method=args.method, progress=not args.quiet)
    _check_out(model_dir, out, args.overwrite)
    model = PlaceModel.load(model_dir)
    dataset = load_dataset(args, args.dataset)
    updated = update_model(model, dataset, options)
    updated.save(out, overwrite=args.overwrite)
    entry = updated.history[-1]
    for line in frame_size_notes(entry.get('frame_sizes')) + [skipped_note(dataset, args.dataset)]:
        if line:
            print(line)
    if entry.get('already_in_model'):
        print(f"note: {entry['already_in_model']} frame(s) of the run are frames the model was trained on; left out "
              f"(they would count twice)")
    cv = updated.training['cross_validation']
    cues = ', '.join(f"{c}: C={v['C']:g} gamma={v['gamma']:.3g}, {v['kept_support_vectors']} kept + "
                     f"{v['new_frames']} new -> {v['n_support_before_reduction']} SV"
                     + (f" -> {v['n_support']} after reduction" if v['n_support'] != v['n_support_before_reduction']
                        else '') for c, v in cv.items())
    new = f"; new places: {', '.join(entry['new_places'])}" if entry['new_places'] else ''
    print(f"updated {model_dir} with {entry['train_frames']} of {entry['frames']} frames of {args.dataset}{new}")
    print(f'{cues}')
    print(f"{len(updated.history)} runs in the model; default method {updated.default_method}, "
          f"tau {updated.tau[updated.default_method]:.4g}; saved {out} in {entry['seconds']:.1f} s")
    replaced = updated.training.get('default_method_replaced')
    if replaced:
        warn(f"the model's default method {replaced['was']} is not usable after the update, so the updated model's "
             f"is {replaced['now']} (recorded in model.json; --method chooses another)")
    for method, reason in updated.methods_unusable.items():
        warn(f'method {method} is not usable with this model: {reason}')
    return 0
