"""`place-recognition`: the command-line shell over the core library.

User mistakes (missing files, unreadable images, bad descriptors or models) end with one
`place-recognition: error: ...` line on stderr and a non-zero exit, never a traceback
(set PLACE_RECOGNITION_DEBUG=1 to see one).
"""
from __future__ import annotations

import argparse
import json
import os
import sys
from pathlib import Path

PROG = 'place-recognition'
# the demo's test run: another seed and lighting than the bundled model's; 500 frames drive the tour at about
# twice the natural pace, so that `make demo` stays well under five minutes
DEMO_LIGHTING, DEMO_HEIGHT, DEMO_SEED, DEMO_FRAMES = 'sunny', 0.98, 7, 500


class UsageError(Exception):
    """A mistake in what the user asked for (exit code 2)."""


def _progress(args) -> bool:
    return not getattr(args, 'quiet', False) and sys.stderr.isatty()


def _read_image(path: str):
    import cv2
    if not Path(path).is_file():
        raise UsageError(f'{path}: no such image file')
    image = cv2.imread(path, cv2.IMREAD_COLOR)
    if image is None:
        raise UsageError(f'{path}: not a readable image')
    return image


# --------------------------------------------------------------------------- commands
def cmd_crfh(args) -> int:
    from .cues.crfh import CRFH, format_histogram
    extractor = CRFH(args.descriptor, skip_border=args.skip_border, exact=not args.fast)
    hist = extractor.extract(_read_image(args.image))
    print(format_histogram(hist, counts=args.counts))
    return 0


def _load_dataset(args, spec: str):
    from .datasets import load_dataset
    return load_dataset(spec, image_topic=getattr(args, 'image_topic', None),
                        label_topic=getattr(args, 'label_topic', None), labels_csv=getattr(args, 'labels', None))


def _training_options(args):
    from .cues.cue import parse_cues
    from .training import TrainingOptions
    if args.every < 1:
        raise UsageError(f'--every must be >= 1, got {args.every}')
    if args.folds < 2:
        raise UsageError(f'--folds must be >= 2, got {args.folds}')
    configs = {}
    if args.descriptor:
        configs['crfh'] = {'descriptor': args.descriptor}
    if args.max_points is not None:
        configs['sift'] = {'max_points': args.max_points}
    return TrainingOptions(cues=parse_cues(args.cues), cue_configs=configs, every=args.every, folds=args.folds,
                           seed=args.seed, default_method=args.method, progress=_progress(args))


def _check_out(path: str, overwrite: bool) -> None:
    out = Path(path)
    if out.exists() and not overwrite and (not out.is_dir() or any(out.iterdir())):
        raise UsageError(f'{out}: already exists; remove it, choose another --out, or pass --overwrite')


def cmd_train(args) -> int:
    from .training import train_model
    _check_out(args.out, args.overwrite)
    options = _training_options(args)
    dataset = _load_dataset(args, args.dataset)
    model = train_model(dataset, options)
    model.save(args.out, overwrite=args.overwrite)
    t = model.training
    cv = ', '.join(f"{c}: C={v['C']:g} gamma={v['gamma']:.3g} ({v['n_support']} SV)"
                   for c, v in t['cross_validation'].items())
    print(f"trained on {t['n_train']} of {t['n_frames']} frames ({len(model.places)} places); {cv}")
    print(f"default method {model.default_method}, tau {model.tau[model.default_method]:.4g}; saved {args.out}")
    return 0


def cmd_classify(args) -> int:
    from .integration import Cascade
    from .model import PlaceModel
    model = PlaceModel.load(args.model)
    method = args.method or model.default_method
    if args.tau is not None and args.tau != args.tau:
        raise UsageError('--tau must be a number, got nan')
    runner = Cascade(model, method=method, tau=args.tau)
    failures = 0
    for path in args.images:
        try:
            image = _read_image(path)
        except UsageError as e:
            print(f'{PROG}: error: {e}', file=sys.stderr)
            failures += 1
            continue
        result = runner.run(image)
        if args.json:
            print(json.dumps({'image': path, **result.to_json()}))
        else:
            sure = 'confident' if result.confident else 'unsure: ' + ' or '.join(result.unsure_between())
            ranking = ' '.join(f'{p}:{g:.3g}' for p, g in result.ranking)
            print(f'{path}\t{result.label}\tconfidence={result.confidence:.4g}\t{sure}\t'
                  f'cues={"+".join(result.cues)}\tgaps {ranking}')
    return 1 if failures else 0


def _check_outputs(args) -> None:
    """Fail before any work if a report or JSON file would replace something the user saved."""
    if getattr(args, 'overwrite', False):
        return
    if getattr(args, 'report', None) and (Path(args.report) / 'report.md').exists():
        raise UsageError(f'{Path(args.report) / "report.md"} exists; choose another --report folder or pass --overwrite')
    if getattr(args, 'json', None) and Path(args.json).exists():
        raise UsageError(f'{args.json} exists; choose another --json file or pass --overwrite')


def _write_outputs(args, result: dict) -> None:
    from .evaluation.metrics import jsonable
    if args.json:
        Path(args.json).parent.mkdir(parents=True, exist_ok=True)
        Path(args.json).write_text(json.dumps(jsonable(result), indent=1, allow_nan=False) + '\n')
        print(f'wrote {args.json}')
    if getattr(args, 'report', None):
        from .evaluation.report import write_report
        path = write_report(result, args.report, overwrite=args.overwrite)
        print(f'wrote {path}')


def format_evaluation(result: dict) -> str:
    """The Fig. 5 table, the cascade at the G-DAS level and the peers, as plain text."""
    from .multiclass import METHODS
    cues = [c for c in ('crfh', 'sift', 'gdas') if c in result['methods']]
    lines = [f"{result['n_test']} test frames, {len(result['places'])} places; place-averaged rate",
             'method    ' + ''.join(f'{c.upper():>8}' for c in cues) + '   cascade at G-DAS level (tau, SIFT, saving)']
    for m in METHODS:
        row = ''.join(f"{100 * result['methods'][c][m]['avg_class_rate']:7.1f}%" for c in cues)
        at = result.get('cascade', {}).get(m, {}).get('at_gdas')
        if at:
            saving = at.get('compute_saving')
            row += (f"   {100 * at['avg_class_rate']:.1f}% ({at['tau']:.3g}, {100 * at['sift_fraction']:.0f}%, "
                    f"{'n/a' if saving is None else f'{100 * saving:.0f}%'})")
        lines.append(f'{m:<10}{row}')
    for name, p in (result.get('peers') or {}).items():
        lines.append(f"peer {name}: {100 * p['avg_class_rate']:.1f}%  (AUROC {p.get('auroc') or float('nan'):.3f})")
    return '\n'.join(lines)


def cmd_experiment(args) -> int:
    from .evaluation.experiment import run_experiment
    _check_outputs(args)
    options = _training_options(args)
    train, test = _load_dataset(args, args.train), _load_dataset(args, args.test)
    if args.train_blocks:
        train = train.select_blocks(_blocks(args.train_blocks), args.block_size)
    if args.test_blocks:
        test = test.select_blocks(_blocks(args.test_blocks), args.block_size)
    model, result = run_experiment(train, test, options, peers=not args.no_peers)
    if args.save_model:
        _check_out(args.save_model, args.overwrite)
        model.save(args.save_model, overwrite=args.overwrite)
    print(format_evaluation(result))
    _write_outputs(args, result)
    return 0


def _blocks(text: str) -> list[int]:
    try:
        blocks = [int(t) for t in text.split(',') if t.strip()]
    except ValueError:
        raise UsageError(f'blocks must be comma-separated integers, got {text!r}') from None
    if not blocks or min(blocks) < 0:
        raise UsageError(f'blocks must be non-negative integers, got {text!r}')
    return blocks


def cmd_evaluate(args) -> int:
    from .evaluation.experiment import evaluate_model
    from .model import PlaceModel
    _check_outputs(args)
    model = PlaceModel.load(args.model)
    result = evaluate_model(model, _load_dataset(args, args.dataset), progress=_progress(args), peers=not args.no_peers)
    print(format_evaluation(result))
    _write_outputs(args, result)
    return 0


def cmd_bench(args) -> int:
    from .evaluation.bench import format_bench, run_bench
    from .model import PlaceModel
    _check_outputs(args)
    model = PlaceModel.load(args.model)
    if args.frames is not None and args.frames < 1:
        raise UsageError(f'--frames must be >= 1, got {args.frames}')
    result = run_bench(model, _load_dataset(args, args.dataset), method=args.method, max_frames=args.frames,
                       progress=_progress(args), peers=not args.no_peers)
    print(format_bench(result))
    _write_outputs(args, result)
    return 0


def cmd_export_bag(args) -> int:
    from .bags import export_bag
    dataset = _load_dataset(args, args.dataset)
    n = export_bag(dataset, args.out, storage=args.storage, image_topic=args.image_topic_out,
                   label_topic=args.label_topic_out, compressed=args.compressed, fps=args.fps)
    print(f'wrote {n} frames to {args.out} ({args.storage})')
    return 0


def _number(text: str, kind, what: str):
    """Parse a numeric option ourselves so a typo is one error line, not argparse's usage block."""
    try:
        return kind(text)
    except (TypeError, ValueError):
        raise UsageError(f'{what} must be {"a whole number" if kind is int else "a number"}, got {text!r}') from None


def cmd_simulate(args) -> int:
    from .simulation import write_run
    height = _number(args.camera_height, float, '--camera-height')
    seed = _number(args.seed, int, '--seed')
    frames = None if args.frames is None else _number(args.frames, int, '--frames')
    facts = write_run(args.out, args.lighting, height, seed, frames, bag=args.bag, progress=_progress(args))
    per_place = ', '.join(f'{p} {n}' for p, n in facts['frames_per_place'].items())
    fps = facts['frames'] / max(facts['render_seconds'], 1e-9)
    print(f"wrote {facts['frames']} frames ({per_place}) to {args.out}: {args.lighting}, camera at {height:g} m, "
          f"seed {seed}, {facts['speed_m_per_s']:.2f} m/s{', with a rosbag2 bag' if args.bag else ''}")
    print(f"rendered at {fps:.1f} frames/s after {facts['setup_seconds']:.1f} s of set-up (light bake)")
    return 0


def _shared_data(args) -> Path:
    root = Path(args.shared) / 'data' / 'multifloor' / 'places.lst'
    if not root.is_file():
        raise UsageError(f'{root}: not found (the demo reads the multifloor frames from ../shared)')
    return root


DEMO_MARKER = '.place_recognition_demo'


def _prepare_demo_out(out: Path, overwrite: bool) -> None:
    """Create the demo's output folder; replace an earlier one only with --overwrite, and only if the
    demo made it (marker file), so a mistyped --out never deletes anything else."""
    import shutil
    if out.exists() and (not out.is_dir() or any(out.iterdir())):
        if not overwrite:
            raise UsageError(f'{out}: already exists; choose another --out, or pass --overwrite to replace '
                             'an earlier demo there')
        if not (out / DEMO_MARKER).is_file():
            raise UsageError(f'{out}: exists and is not a demo output folder (no {DEMO_MARKER}); not replacing it')
        shutil.rmtree(out)
    out.mkdir(parents=True, exist_ok=True)
    (out / DEMO_MARKER).write_text('made by place-recognition demo; --overwrite may replace this folder\n')


def cmd_demo(args) -> int:
    if args.multifloor:
        return _demo_multifloor(args)
    from .bundled import default_model_dir
    from .datasets import load_list_file
    from .demo import cascade_classifier, run_demo
    from .evaluation.experiment import evaluate_model
    from .evaluation.metrics import jsonable
    from .evaluation.report import write_report
    from .model import PlaceModel
    from .simulation import check_request, write_run
    height = _number(args.camera_height, float, '--camera-height')
    seed = _number(args.seed, int, '--seed')
    frames = None if args.frames is None else _number(args.frames, int, '--frames')
    check_request(args.lighting, height, seed, frames)
    if args.every < 1:
        raise UsageError(f'--every must be >= 1, got {args.every}')
    model_dir = Path(args.model) if args.model else default_model_dir()
    model = PlaceModel.load(model_dir)
    out = Path(args.out)
    _prepare_demo_out(out, args.overwrite)
    trained = model.training.get('dataset', '?')
    print(f"model {model_dir}: {len(model.places)} places, cues {'+'.join(model.cue_names)}, "
          f"trained on {model.training.get('n_train', '?')} frames of {trained}", flush=True)
    print(f'test run: a simulated drive (not recorded frames), {args.lighting} light, camera at {height:g} m, '
          f'seed {seed}', flush=True)
    facts = write_run(out / 'run', args.lighting, height, seed, frames, progress=_progress(args))
    print(f"simulated {facts['frames']} frames in {facts['setup_seconds'] + facts['render_seconds']:.0f} s "
          f"({', '.join(f'{p} {n}' for p, n in facts['frames_per_place'].items())}) into {out / 'run'}", flush=True)
    dataset = load_list_file(str(out / 'run' / 'places.lst'))
    print(f'classifying frame by frame with the cascade (a line every {args.every} frames):', flush=True)
    summary = run_demo(dataset, cascade_classifier(model, args.method), model.places, every=args.every,
                       progress=_progress(args))
    print(summary.format(), flush=True)
    (out / 'summary.json').write_text(json.dumps(jsonable(summary.to_json()), indent=1, allow_nan=False) + '\n')
    if not args.no_report:
        print('evaluating every cue on every frame for the report (Figs. 4, 5, 7 of the paper)...', flush=True)
        result = evaluate_model(model, dataset, progress=_progress(args), peers=args.peers)
        print(format_evaluation(result))
        (out / 'evaluation.json').write_text(json.dumps(jsonable(result), indent=1, allow_nan=False) + '\n')
        print(f"report with plots: {write_report(result, out / 'report')}")
    return 0


def _demo_multifloor(args) -> int:
    """The earlier demo on the real multifloor frames of ../shared (train blocks 0,2,4,6,8, test 1,3,5,7,9)."""
    from .datasets import load_dataset
    from .evaluation.scoring import quick_report, score_dataset
    from .training import TrainingOptions, train_model
    data = load_dataset(str(_shared_data(args)))
    train, test = data.select_blocks([0, 2, 4, 6, 8]), data.select_blocks([1, 3, 5, 7, 9])
    print(f'multifloor: {len(data.places)} places; training on blocks 0,2,4,6,8 (every 5th frame), '
          f'testing on blocks 1,3,5,7,9 ({len(test)} frames)', flush=True)
    model = train_model(train, TrainingOptions(progress=_progress(args)))
    report = quick_report(model, score_dataset(model, test, progress=_progress(args)))
    print(format_quick_report(report))
    return 0


def format_quick_report(report: dict) -> str:
    lines = ['method     CRFH    SIFT    G-DAS   cascade (tau, SIFT fraction)']
    for method, r in report.items():
        c = r.get('cascade', {})
        lines.append(f"{method:<9} {100 * r.get('crfh', float('nan')):6.1f}% {100 * r.get('sift', float('nan')):6.1f}% "
                     f"{100 * r.get('gdas', float('nan')):6.1f}% {100 * c.get('avg_class_rate', float('nan')):6.1f}% "
                     f"({c.get('tau', float('nan')):.3g}, {100 * c.get('second_cue_fraction', float('nan')):.0f}%)")
    return '\n'.join(lines)


# --------------------------------------------------------------------------- parser
def build_parser() -> argparse.ArgumentParser:
    from .cues.crfh import DEFAULT_DESCRIPTOR
    from .multiclass import METHODS
    p = argparse.ArgumentParser(prog=PROG, description='Visual place recognition with confidence (CRFH + SIFT, G-DAS).')
    sub = p.add_subparsers(dest='command', required=True, metavar='COMMAND')

    c = sub.add_parser('crfh', help='print the CRFH histogram of an image in the reference text format')
    c.add_argument('image')
    c.add_argument('--descriptor', default=DEFAULT_DESCRIPTOR, help='e.g. "Lxx(8,28)+Lxy(8,28)" (default: the 6-D one)')
    c.add_argument('--skip-border', type=int, default=15, help='pixels ignored at each border (default 15)')
    c.add_argument('--counts', action='store_true', help='print integer pixel counts instead of normalised values')
    c.add_argument('--fast', action='store_true', help='OpenCV filtering (the default is the bit-exact reference order)')
    c.set_defaults(func=cmd_crfh)

    def dataset_options(q):
        q.add_argument('--image-topic', help='bag data sets: the image topic (default: the only one)')
        q.add_argument('--label-topic', help='bag data sets: std_msgs/String label topic (default: the only one)')
        q.add_argument('--labels', help='bag data sets: CSV of start_sec,end_sec,label instead of a label topic')

    def training_options(q):
        q.add_argument('--cues', default='crfh,sift', help='cues in cascade order (default crfh,sift)')
        q.add_argument('--every', type=int, default=5, help='train on every N-th frame of each place (default 5)')
        q.add_argument('--folds', type=int, default=5, help='cross-validation folds (default 5)')
        q.add_argument('--seed', type=int, default=0, help='seed of the shuffled folds (default 0)')
        q.add_argument('--method', choices=METHODS, default='moaa', help='default method stored in the model')
        q.add_argument('--descriptor', help='CRFH descriptor (default: the 6-D one of the paper)')
        q.add_argument('--max-points', type=int, help='SIFT points kept per image (default 300)')

    t = sub.add_parser('train', help='train a model on a labelled data set')
    t.add_argument('dataset', help='folder per place, places.lst-style list file, or rosbag2 bag')
    t.add_argument('--out', required=True, help='model folder to create')
    t.add_argument('--overwrite', action='store_true', help='replace an existing model folder')
    t.add_argument('--quiet', action='store_true', help='no progress bars')
    training_options(t)
    dataset_options(t)
    t.set_defaults(func=cmd_train)

    k = sub.add_parser('classify', help='classify images with a model (cascade)')
    k.add_argument('model')
    k.add_argument('images', nargs='+')
    k.add_argument('--method', choices=METHODS, help="multi-class method (default: the model's)")
    k.add_argument('--tau', type=float, help="confidence threshold (default: the model's for the method)")
    k.add_argument('--json', action='store_true', help='one JSON object per line')
    k.set_defaults(func=cmd_classify)

    def output_options(q):
        q.add_argument('--json', help='write every number to this JSON file')
        q.add_argument('--overwrite', action='store_true', help='replace an existing report/JSON')
        q.add_argument('--quiet', action='store_true', help='no progress bars')

    e = sub.add_parser('experiment', help="train and evaluate: the paper's Figs. 4, 5 and 7, with peers")
    e.add_argument('--train', required=True, help='training data set (folder, list file or bag)')
    e.add_argument('--test', required=True, help='test data set (folder, list file or bag)')
    e.add_argument('--report', help='folder for report.md and its PNG plots')
    e.add_argument('--save-model', help='also save the trained model to this folder')
    e.add_argument('--no-peers', action='store_true', help='skip the Platt and bag-of-words peers')
    e.add_argument('--train-blocks', help='use only these blocks of each place for training, e.g. 0,2,4,6,8')
    e.add_argument('--test-blocks', help='use only these blocks of each place for testing, e.g. 1,3,5,7,9')
    e.add_argument('--block-size', type=int, default=25, help='frames per block (default 25)')
    output_options(e)
    training_options(e)
    dataset_options(e)
    e.set_defaults(func=cmd_experiment)

    v = sub.add_parser('evaluate', help='evaluate a saved model on a labelled data set')
    v.add_argument('model')
    v.add_argument('dataset')
    v.add_argument('--report', help='folder for report.md and its PNG plots')
    v.add_argument('--no-peers', action='store_true', help='skip the peers (trained on the support vectors)')
    output_options(v)
    dataset_options(v)
    v.set_defaults(func=cmd_evaluate)

    b = sub.add_parser('bench', help='speed benchmark on one core')
    b.add_argument('model')
    b.add_argument('dataset')
    b.add_argument('--method', choices=METHODS, help="method of the cascade (default: the model's)")
    b.add_argument('--frames', type=int, help='benchmark only the first N frames')
    b.add_argument('--no-peers', action='store_true', help='skip the bag-of-words peer')
    output_options(b)
    dataset_options(b)
    b.set_defaults(func=cmd_bench)

    x = sub.add_parser('export-bag', help='write a labelled image set as a rosbag2 bag')
    x.add_argument('dataset')
    x.add_argument('out')
    x.add_argument('--storage', choices=('sqlite3', 'mcap'), default='sqlite3')
    x.add_argument('--image-topic-out', default='/camera/image_raw', help='image topic to write')
    x.add_argument('--label-topic-out', default='/place_label', help='std_msgs/String label topic to write')
    x.add_argument('--compressed', action='store_true', help='sensor_msgs/CompressedImage (JPEG) instead of raw bgr8')
    x.add_argument('--fps', type=float, default=5.0, help='frame rate of the stamps (default 5)')
    dataset_options(x)
    x.set_defaults(func=cmd_export_bag)

    s = sub.add_parser('simulate', help='render a drive through the simulated five-room office (images + places.lst)')
    s.add_argument('out', help='folder to create (must not exist, or be empty)')
    s.add_argument('--lighting', required=True, help='cloudy, sunny or night')
    s.add_argument('--camera-height', required=True, help='camera height in metres, e.g. 0.98 or 0.36')
    s.add_argument('--seed', required=True, help='run seed: drive, furniture, doors, lamps, people, noise')
    s.add_argument('--frames', help='frames of the whole tour at 5 fps (default: the tour at about 0.35 m/s)')
    s.add_argument('--bag', action='store_true', help='also write OUT/bag, a rosbag2 bag as export-bag writes')
    s.add_argument('--quiet', action='store_true', help='no progress bar')
    s.set_defaults(func=cmd_simulate)

    d = sub.add_parser('demo', help='simulate a test run and classify it live with the bundled model, then report')
    d.add_argument('--out', default='demo-out', help='output folder: the run, summary.json, the report (default demo-out)')
    d.add_argument('--overwrite', action='store_true', help='replace an earlier demo output folder')
    d.add_argument('--model', help='model folder (default: the bundled models/default)')
    d.add_argument('--lighting', default=DEMO_LIGHTING, help=f'lighting of the test run (default {DEMO_LIGHTING})')
    d.add_argument('--camera-height', default=str(DEMO_HEIGHT), help=f'camera height, m (default {DEMO_HEIGHT})')
    d.add_argument('--seed', default=str(DEMO_SEED), help=f'seed of the test run (default {DEMO_SEED})')
    d.add_argument('--frames', default=None if DEMO_FRAMES is None else str(DEMO_FRAMES),
                   help=f'frames of the test run (default {DEMO_FRAMES or "the natural pace"})')
    d.add_argument('--method', choices=METHODS, help="multi-class method of the cascade (default: the model's)")
    d.add_argument('--every', type=int, default=10, help='print a live line every N frames (default 10)')
    d.add_argument('--no-report', action='store_true', help='skip the full evaluation and its plots')
    d.add_argument('--peers', action='store_true', help='add the Platt and bag-of-words peers to the report (slower)')
    d.add_argument('--multifloor', action='store_true',
                   help='instead: train and evaluate on the real multifloor frames of ../shared (the earlier demo)')
    d.add_argument('--shared', default=str(Path(__file__).resolve().parents[1].parent / 'shared'),
                   help='with --multifloor: the shared folder (default: ../shared beside the checkout)')
    d.add_argument('--quiet', action='store_true', help='no progress bars')
    d.set_defaults(func=cmd_demo)
    return p


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return args.func(args)
    except KeyboardInterrupt:
        print(f'{PROG}: interrupted', file=sys.stderr)
        return 130
    except (UsageError, ValueError, OSError) as e:
        if os.environ.get('PLACE_RECOGNITION_DEBUG'):
            raise
        message = str(e).strip().splitlines()[0] if str(e).strip() else type(e).__name__
        print(f'{PROG}: error: {message}', file=sys.stderr)
        return 2


if __name__ == '__main__':
    sys.exit(main())
