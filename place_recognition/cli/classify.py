"""`place-recognition classify MODEL IMAGE...`: the cascade on images, one line (or JSON object) each."""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

from place_recognition.cli.common import PROG, UsageError, named_options, read_image
from place_recognition.util import jsonio
from place_recognition.util.errors import one_line

OPTION_OF_FIELD = {'method': '--method', 'tau': '--tau', 'gate': '--gate'}


def add_parser(subparsers) -> None:
    from place_recognition.svm.multiclass import METHODS
    k = subparsers.add_parser('classify', help='classify images with a model (cascade)')
    k.add_argument('model')
    k.add_argument('images', nargs='+')
    k.add_argument('--method', choices=METHODS, help="multi-class method (default: the model's)")
    k.add_argument('--tau', type=float, help="confidence threshold (default: the model's for the method)")
    k.add_argument('--json', action='store_true', help='one JSON object per line')
    k.add_argument('--temporal', action='store_true',
                   help='filter over time: the images are one sequence in the order given')
    k.add_argument('--fps', type=float, help="with --temporal: frame rate of the sequence (default: the model's)")
    k.add_argument('--gate', type=float, help="with --temporal: the temporal gate, in (0, 1], 0 for off "
                   "(default: the model's for the method)")
    k.set_defaults(func=run)


def image_paths(arguments: list[str]) -> list[str]:
    """Image arguments with every folder replaced by the images below it (sorted, as for data sets)."""
    from place_recognition.data.folders import image_files_below
    paths = []
    for a in arguments:
        if Path(a).is_dir():
            found = image_files_below(a)
            paths += [str(Path(a) / f) for f in found] if found else [a]   # an empty folder is reported
        else:
            paths.append(a)
    return paths


def run(args: argparse.Namespace) -> int:
    from place_recognition.data.load import is_bag
    from place_recognition.model.place_model import PlaceModel
    from place_recognition.runtime.cascade import Cascade
    from place_recognition.runtime.streaming import MODEL_GATE, StreamingCascade, StreamOptions
    from place_recognition.util.checks import check_fps
    model = PlaceModel.load(args.model)
    runner = sequence = None
    if args.gate is not None and not (args.gate == 0 or 0 < args.gate <= 1):
        raise UsageError(f'--gate must be in (0, 1], or 0 for off, got {args.gate:g}')
    if args.gate and len(model.cue_names) < 2:
        raise UsageError(f'--gate decides a frame by its first cue instead of asking the next one; this model has one '
                         f'cue ({model.cue_names[0]})')
    with named_options(OPTION_OF_FIELD):          # the library checks each value; its error names the option
        if args.temporal:
            gate = MODEL_GATE if args.gate is None else (args.gate or None)      # 0: off
            sequence = StreamingCascade.from_model(model, StreamOptions(args.method, args.tau, gate, temporal=True))
        else:
            runner = Cascade(model, method=args.method, tau=args.tau)
    if args.temporal:
        fps = model.calibration.fps if args.fps is None else check_fps(args.fps, '--fps')
    elif args.fps is not None or args.gate is not None:
        raise UsageError(f'{"--fps" if args.fps is not None else "--gate"} only applies with --temporal')
    failures = 0
    for i, path in enumerate(image_paths(args.images)):
        try:
            if is_bag(path):
                raise UsageError(f'{path}: is a rosbag2 bag; classify takes image files (evaluate MODEL_DIR BAG rates '
                                 'a bag, replay plays it into the nodes)')
            if Path(path).is_dir():
                raise UsageError(f'{path}: folder holds no image files')
            image = read_image(path)
            # with --temporal the images are one sequence, in the order given
            result = runner.run(image) if sequence is None else sequence.run(image, i / fps)
        except UsageError as e:
            print(f'{PROG}: error: {e}', file=sys.stderr)
            failures += 1
            continue
        except ValueError as e:             # e.g. an image too small for the CRFH skip border
            print(f'{PROG}: error: {path}: {one_line(e)}', file=sys.stderr)
            failures += 1
            continue
        if args.json:
            print(jsonio.dumps({'image': path, **result.to_dict()}), flush=True)
        else:
            print(format_classification(path, result), flush=True)
    return 1 if failures else 0


def format_classification(path: str, result) -> str:
    """The plain-text line of `classify` for one image."""
    if result.uninformative:
        sure = 'uninformative: ' + ', '.join((result.quality or {}).get('reasons', []))
    elif result.unknown:
        sure = f'unknown place (novelty {result.novelty:.3g}; best guess {result.best_guess})'
    elif result.confident:
        sure = 'confident'
    else:
        sure = 'unsure: ' + ' or '.join(result.unsure_between())
    extra = '' if result.reliable is None else ('\treliable' if result.reliable else '\tnot reliable')
    if result.filtered is not None:
        extra += f"\tfiltered {result.filtered['label']} ({result.filtered['posterior']:.3f})"
        if result.filtered.get('reliable') is not None:
            extra += ' reliable' if result.filtered['reliable'] else ' not reliable'
    ranking = ' '.join(f'{p}:{g:.3g}' for p, g in result.ranking)
    flags = f"\tflags: {'; '.join(result.flags)}" if result.flags else ''
    notes = f"\tnotes: {'; '.join(result.notes)}" if result.notes else ''
    return (f'{path}\t{result.label}\tconfidence={result.confidence:.4g}\t{sure}{extra}\t'
            f'cues={"+".join(result.cues)}{flags}{notes}\tgaps {ranking}')
