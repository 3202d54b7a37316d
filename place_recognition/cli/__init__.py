"""`place-recognition`: the command-line shell over the core library.

User mistakes (missing files, unreadable images, bad descriptors or models) end with one
`place-recognition: error: ...` line on stderr and a non-zero exit, never a traceback
(set PLACE_RECOGNITION_DEBUG=1 to see one).
"""
from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path

from place_recognition.util import jsonio

PROG = 'place-recognition'
# the demo's test run: another seed and lighting than the bundled model's; 500 frames drive the tour at about
# twice the natural pace, so that `make demo` stays well under five minutes
DEMO_LIGHTING, DEMO_HEIGHT, DEMO_SEED, DEMO_FRAMES = 'sunny', 0.98, 7, 500


class UsageError(Exception):
    """A mistake in what the user asked for (exit code 2)."""


def _progress(args) -> bool:
    """Show progress unless --quiet: a bar on a terminal, a line every few seconds otherwise (progress.py)."""
    return not getattr(args, 'quiet', False)


def _warn(message: str) -> None:
    print(f'{PROG}: warning: {message}', file=sys.stderr)


def _read_image(path: str):
    from place_recognition.data.images import ImageFileError, read_image_file
    if not path:
        raise UsageError('no image path given (an empty argument)')
    if Path(path).is_dir():
        raise UsageError(f'{path}: is a folder, not an image file')
    if not Path(path).exists():
        raise UsageError(f'{path}: no such image file')
    try:
        return read_image_file(path)        # also refuses a FIFO and a truncated JPEG
    except ImageFileError as e:
        raise UsageError(str(e)) from None


# --------------------------------------------------------------------------- commands
def cmd_crfh(args) -> int:
    from place_recognition.cues.crfh import CRFH
    from place_recognition.cues.crfh_format import format_histogram
    extractor = CRFH(args.descriptor, skip_border=args.skip_border, exact=not args.fast)
    hist = extractor.extract(_read_image(args.image))
    print(format_histogram(hist, counts=args.counts))
    return 0


def _load_dataset(args, spec: str):
    from place_recognition.data.load import load_dataset
    return load_dataset(spec, image_topic=getattr(args, 'image_topic', None),
                        label_topic=getattr(args, 'label_topic', None), labels_csv=getattr(args, 'labels', None))


def _training_options(args):
    from place_recognition.cues.cue import parse_cues
    from place_recognition.training.train import TrainingOptions
    from place_recognition.util.checks import check_fps
    if args.every < 1:
        raise UsageError(f'--every must be >= 1, got {args.every}')
    if args.folds < 2:
        raise UsageError(f'--folds must be >= 2, got {args.folds}')
    configs = {}
    if args.descriptor:
        configs['crfh'] = {'descriptor': args.descriptor}
    if args.max_points is not None:
        configs['sift'] = {'max_points': args.max_points}
    if not 0 < args.unknown_rate < 0.5:
        raise UsageError(f'--unknown-rate must be in (0, 0.5), got {args.unknown_rate}')
    if not 0 < args.precision < 1:
        raise UsageError(f'--precision must be in (0, 1), got {args.precision}')
    check_fps(args.fps, '--fps')
    if not 0 <= args.seed < 2 ** 32:
        raise UsageError(f'--seed must be a whole number from 0 to 2**32 - 1, got {args.seed}')
    if args.workers is not None and args.workers < 1:
        raise UsageError(f'--workers must be >= 1, got {args.workers}')
    return TrainingOptions(cues=parse_cues(args.cues), cue_configs=configs, every=args.every, folds=args.folds,
                           seed=args.seed, default_method=args.method, progress=_progress(args),
                           unknown_rate=args.unknown_rate, target_precision=args.precision, fps=args.fps,
                           workers=args.workers)


def _check_writable(path: Path, option: str) -> None:
    """The folder that will hold `path` exists or can be created there, and is writable."""
    ancestor = path if path.exists() else path.parent
    while not ancestor.exists() and ancestor != ancestor.parent:
        ancestor = ancestor.parent
    if not ancestor.is_dir() and ancestor != path:
        raise UsageError(f'{option} {path}: {ancestor} is not a folder')
    target = ancestor if ancestor.is_dir() else path
    if not os.access(target, os.W_OK | (os.X_OK if target.is_dir() else 0)):
        raise UsageError(f'{option} {path}: {target} is not writable')


def _check_out(path: str, overwrite: bool, option: str = '--out') -> None:
    """A model folder may be written at `path` (checked before any work)."""
    from place_recognition.model.format import ModelError, check_model_out
    out = Path(path)
    try:
        check_model_out(out, overwrite)
    except ModelError as e:
        raise UsageError(f'{option} {e}') from None
    _check_writable(out, option)


def cmd_train(args) -> int:
    from place_recognition.training.train import train_model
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
    for method, reason in model.methods_unusable.items():
        _warn(f'method {method} is not usable with this model (recorded in model.json): {reason}')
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


def _image_paths(arguments: list[str]) -> list[str]:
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


def cmd_classify(args) -> int:
    from place_recognition.model.place_model import PlaceModel
    from place_recognition.runtime.cascade import Cascade
    model = PlaceModel.load(args.model)
    method = args.method or model.default_method
    if args.tau is not None and args.tau != args.tau:
        raise UsageError('--tau must be a number, got nan')
    runner = Cascade(model, method=method, tau=args.tau)
    sequence = None
    if args.temporal:
        from place_recognition.reliability.temporal import TemporalFilter
        from place_recognition.runtime.gated import GatedCascade
        from place_recognition.util.checks import check_fps
        temporal = TemporalFilter.from_model(model, method)
        fps = model.calibration.fps if args.fps is None else check_fps(args.fps, '--fps')
        threshold = model.calibration.gate.get(method) if args.gate is None else (args.gate or None)
        if threshold is not None and not 0 < threshold <= 1:
            raise UsageError(f'--gate must be in (0, 1], or 0 for off, got {args.gate}')
        sequence = GatedCascade(runner, temporal, threshold)
    elif args.fps is not None or args.gate is not None:
        raise UsageError(f'{"--fps" if args.fps is not None else "--gate"} only applies with --temporal')
    failures = 0
    for i, path in enumerate(_image_paths(args.images)):
        try:
            if Path(path).is_dir():
                raise UsageError(f'{path}: folder holds no image files')
            image = _read_image(path)
            # with --temporal the images are one sequence, in the order given
            result = runner.run(image) if sequence is None else sequence.run(image, i / fps)
        except UsageError as e:
            print(f'{PROG}: error: {e}', file=sys.stderr)
            failures += 1
            continue
        except ValueError as e:             # e.g. an image too small for the CRFH skip border
            print(f'{PROG}: error: {path}: {_one_line(e)}', file=sys.stderr)
            failures += 1
            continue
        if args.json:
            print(jsonio.dumps({'image': path, **result.to_json()}), flush=True)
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
    ranking = ' '.join(f'{p}:{g:.3g}' for p, g in result.ranking)
    flags = f"\tflags: {'; '.join(result.flags)}" if result.flags else ''
    return (f'{path}\t{result.label}\tconfidence={result.confidence:.4g}\t{sure}{extra}\t'
            f'cues={"+".join(result.cues)}{flags}\tgaps {ranking}')


def _check_outputs(args) -> None:
    """Fail before any work if an output path cannot be written or would replace something the user saved."""
    overwrite = getattr(args, 'overwrite', False)
    for option in ('json', 'report', 'save_model'):
        if getattr(args, option, None) == '':
            raise UsageError(f"--{option.replace('_', '-')} needs a path, got an empty one")
    if getattr(args, 'json', None):
        out = Path(args.json)
        if out.is_dir():
            raise UsageError(f'--json {out}: is a folder; give a file name, e.g. {out / "result.json"}')
        if out.exists() and not overwrite:
            raise UsageError(f'{out} exists; choose another --json file or pass --overwrite')
        _check_writable(out, '--json')
    if getattr(args, 'report', None):
        out = Path(args.report)
        if out.exists() and not out.is_dir():
            raise UsageError(f'--report {out}: exists and is not a folder; give a folder for report.md and the plots')
        if (out / 'report.md').exists() and not overwrite:
            raise UsageError(f'{out / "report.md"} exists; choose another --report folder or pass --overwrite')
        _check_writable(out, '--report')
    if getattr(args, 'json', None) and getattr(args, 'report', None):
        js, report = Path(args.json).resolve(), Path(args.report).resolve()
        if js == report or (js.parent == report and (js.name == 'report.md' or js.suffix == '.png')):
            raise UsageError(f'--json {args.json} and --report {args.report}: the report would replace the JSON; '
                             'give them different paths')
    if getattr(args, 'save_model', None):
        _check_out(args.save_model, overwrite, '--save-model')


def _write_outputs(args, result: dict) -> None:
    if args.json:
        Path(args.json).parent.mkdir(parents=True, exist_ok=True)
        Path(args.json).write_text(jsonio.dumps(result, indent=1) + '\n')
        print(f'wrote {args.json}')
    if getattr(args, 'report', None):
        from place_recognition.evaluation.report import write_report
        path = write_report(result, args.report, overwrite=args.overwrite)
        print(f'wrote {path}')


def _pct(x) -> str:
    """A fraction as a percentage with one decimal ('n/a' for None/NaN), so 99.5 % never reads 100 %."""
    return 'n/a' if x is None or x != x else f'{100 * x:.1f}%'


def _counts(counts: dict) -> str:
    return ', '.join(f'{k} {v}' for k, v in counts.items())


def format_test_set(result: dict) -> str:
    """What was rated: rated / not rated / skipped frames and the test set's own places."""
    per_place = result.get('test_frames_per_place') or {}
    present = {p: n for p, n in per_place.items() if n}
    text = (f"{result['n_test']} test frames: {result['n_known']} rated ({len(present)} place"
            f"{'s' * (len(present) != 1)}: {_counts(present)})")
    if result.get('n_unknown_label'):
        text += (f", {result['n_unknown_label']} not rated (places the model does not know: "
                 f"{_counts(result.get('unknown_labels') or {})})")
    skipped = (result.get('meta') or {}).get('test_skipped') or {}
    if skipped:
        text += f', {sum(skipped.values())} skipped while reading ({_counts(skipped)})'
    missing = [p for p in result['places'] if not per_place.get(p)]
    if missing:
        text += f"; model places without test frames: {', '.join(missing)}"
    in_training = (result.get('meta') or {}).get('test_frames_in_training')
    if in_training:
        text += f'; {in_training} of the rated frames are training frames'
    return text


def format_evaluation(result: dict) -> str:
    """What was rated, the Fig. 5 table, the cascade at the G-DAS level and the peers, as plain text."""
    from place_recognition.svm.multiclass import METHODS
    cues = [c for c in (result.get('cue_names') or []) + ['gdas'] if c in result['methods']]
    names = result.get('cue_names') or []
    second = names[1].upper() if len(names) > 1 else ''
    unusable = result.get('methods_unusable') or {}
    header = 'method    ' + ''.join(f'{"G-DAS" if c == "gdas" else c.upper():>8}' for c in cues)
    if result.get('cascade'):
        header += f'   cascade at G-DAS level (tau, % frames with {second}, compute saving)'
    lines = [format_test_set(result), 'place-averaged rate', header]
    for m in METHODS:
        row = ''.join(f"{_pct(result['methods'][c][m]['avg_class_rate']):>8}" for c in cues)
        at = result.get('cascade', {}).get(m, {}).get('at_gdas')
        if at:
            row += (f"   {_pct(at['avg_class_rate'])} ({at['tau']:.3g}, {_pct(at['sift_fraction'])}, "
                    f"{_pct(at.get('compute_saving'))})")
        if m in unusable:
            row += '   NOT USABLE with this model (see below)'
        lines.append(f'{m:<10}{row}')
    for name, p in (result.get('peers') or {}).items():
        auroc = p.get('auroc')
        lines.append(f"peer {name}: {_pct(p['avg_class_rate'])}  (AUROC {'n/a' if auroc is None else f'{auroc:.3f}'})")
    for m, reason in unusable.items():
        lines.append(f'{m}: not usable with this model: {reason}')
    lines += format_open_set(result)
    return '\n'.join(lines)


def format_open_set(result: dict) -> list[str]:
    """Lines on the open-set, reliable and temporal results (absent keys are left out)."""
    def pct(v):
        return 'n/a' if v is None else f'{100 * v:.1f}%'
    lines = []
    o = result.get('open_set') or {}
    if o.get('calibrated'):
        line = (f"open set ({o['method']}): known frames decided unknown {pct(o.get('known_false_unknown'))}")
        if o.get('n_unknown'):
            auc = o.get('auroc')
            line += (f", unknown frames decided unknown {pct(o.get('unknown_recall'))} of {o['n_unknown']}, "
                     f"novelty AUROC {'n/a' if auc is None else f'{auc:.3f}'}")
        lines.append(line)
    r = result.get('reliable') or {}
    if r.get('calibrated'):
        lines.append(f"reliable ({r['method']}, target {pct(r.get('target_precision'))}): precision "
                     f"{pct(r.get('precision'))}, coverage {pct(r.get('coverage'))}")
    t = result.get('temporal')
    if t:
        delay = t.get('delay_frames_median')
        lines.append(f"temporal filter ({t['method']}): {pct(t.get('avg_class_rate'))} (per frame "
                     f"{pct(t.get('raw_avg_class_rate'))}), switches {t['switches']} (per frame {t['raw_switches']}, "
                     f"true {t['true_switches']}), median delay {'n/a' if delay is None else f'{delay:g}'} frames")
        g = t.get('gate')
        if g:
            a, w = g['at_model_gate'], g['without']
            gate = 'off' if g['gate'] is None else f"{g['gate']:g}"
            lines.append(f"temporal gate ({g['method']}, {gate}): "
                         f"per frame {pct(a['avg_class_rate'])} with {pct(a['second_cue_fraction'])} of frames to "
                         f"SIFT (without the gate {pct(w['avg_class_rate'])} with {pct(w['second_cue_fraction'])})")
    return lines


def _warn_overlap(result: dict) -> None:
    n = (result.get('meta') or {}).get('test_frames_in_training')
    if n:
        _warn(f"{n} of the {result['n_known']} rated test frames are training frames of the model (identical "
              'images): their rates do not measure recognition of new frames (recorded as meta.test_frames_in_training)')


def _check_block_size(args) -> None:
    if args.block_size < 1:
        raise UsageError(f'--block-size must be >= 1, got {args.block_size}')


def _blocks_selection(dataset, text: str, block_size: int, option: str):
    selected = dataset.select_blocks(_blocks(text), block_size)
    if len(selected) == 0:
        longest = max(dataset.labels.count(p) for p in dataset.places) if len(dataset) else 0
        raise UsageError(f'{option} {text} selects no frames (with --block-size {block_size} the places have '
                         f'blocks 0..{max(0, (longest - 1) // block_size)})')
    return selected


def cmd_experiment(args) -> int:
    from place_recognition.evaluation.experiment import run_experiment
    _check_outputs(args)
    _check_block_size(args)
    options = _training_options(args)
    train, test = _load_dataset(args, args.train), _load_dataset(args, args.test)
    if args.train_blocks:
        train = _blocks_selection(train, args.train_blocks, args.block_size, '--train-blocks')
    if args.test_blocks:
        test = _blocks_selection(test, args.test_blocks, args.block_size, '--test-blocks')
    unknown = _load_unknown(args)
    model, result = run_experiment(train, test, options, peers=not args.no_peers, unknown_set=unknown,
                                   temporal=args.temporal)
    if args.save_model:
        model.save(args.save_model, overwrite=args.overwrite)
    print(format_evaluation(result))
    _warn_overlap(result)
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


def _load_unknown(args):
    if not getattr(args, 'unknown', None):
        return None
    from place_recognition.data.load import is_bag, load_unlabelled
    if not is_bag(args.unknown):      # the bag options are the test set's; a folder or list file takes none
        return load_unlabelled(args.unknown)
    return load_unlabelled(args.unknown, image_topic=getattr(args, 'image_topic', None),
                           label_topic=getattr(args, 'label_topic', None), labels_csv=getattr(args, 'labels', None))


def cmd_evaluate(args) -> int:
    from place_recognition.evaluation.experiment import evaluate_model
    from place_recognition.model.place_model import PlaceModel
    _check_outputs(args)
    model = PlaceModel.load(args.model)
    if args.temporal and not model.calibration.temporal:
        raise UsageError(f'{args.model}: this model has no temporal calibration (saved before temporal filtering '
                         'existed); retrain it to use --temporal')
    dataset, unknown = _load_dataset(args, args.dataset), _load_unknown(args)
    result = evaluate_model(model, dataset, progress=_progress(args), peers=not args.no_peers,
                            unknown_set=unknown, temporal=args.temporal)
    print(format_evaluation(result))
    _warn_overlap(result)
    _write_outputs(args, result)
    return 0


def cmd_bench(args) -> int:
    from place_recognition.evaluation.bench import format_bench, run_bench
    from place_recognition.model.place_model import PlaceModel
    _check_outputs(args)
    _check_block_size(args)
    model = PlaceModel.load(args.model)
    if args.frames is not None and args.frames < 1:
        raise UsageError(f'--frames must be >= 1, got {args.frames}')
    compare = PlaceModel.load(args.compare_model) if args.compare_model else None
    dataset, selection = _bench_frames(args, _load_dataset(args, args.dataset))
    result = run_bench(model, dataset, method=args.method, max_frames=args.frames,
                       progress=_progress(args), peers=not args.no_peers)
    result.update(model=str(args.model), selection=selection)
    if compare is not None:
        result['compare'] = run_bench(compare, dataset, method=args.method, max_frames=args.frames,
                                      progress=_progress(args), peers=not args.no_peers)
        result['compare'].update(model=str(args.compare_model), selection=selection)
    print(format_bench(result))
    _write_outputs(args, result)
    return 0


def _bench_frames(args, dataset):
    """The frames bench times: --test-blocks, or every block but --train-blocks (the model's training frames)."""
    import numpy as np
    train = _blocks(args.train_blocks) if args.train_blocks else []
    test = _blocks(args.test_blocks) if args.test_blocks else []
    if set(train) & set(test):
        raise UsageError(f'--train-blocks and --test-blocks share blocks {sorted(set(train) & set(test))}: '
                         'timing would include training frames')
    blocks = dataset.blocks(args.block_size)
    if test:
        keep = np.isin(blocks, test)
    else:
        keep = ~np.isin(blocks, train)
    if not keep.any():
        raise UsageError(f'no frames left to benchmark in {args.dataset} with these blocks '
                         f'(block size {args.block_size}; the data set has blocks 0..{int(blocks.max(initial=0))})')
    selection = {'train_blocks': train, 'test_blocks': test, 'block_size': args.block_size,
                 'frames': int(keep.sum()), 'of': len(dataset)}
    return (dataset if keep.all() else dataset.subset(np.flatnonzero(keep))), selection


def cmd_export_bag(args) -> int:
    from place_recognition.data.bags import export_bag
    from place_recognition.util.checks import check_fps
    check_fps(args.fps, '--fps')
    _check_writable(Path(args.out), 'out')
    dataset = _load_dataset(args, args.dataset)
    n = export_bag(dataset, args.out, storage=args.storage, image_topic=args.image_topic_out,
                   label_topic=args.label_topic_out, compressed=args.compressed, fps=args.fps,
                   jitter=args.jitter_ms / 1e3, progress=_progress(args))
    print(f'wrote {n} frames to {args.out} ({args.storage})')
    return 0


def cmd_replay(args) -> int:
    _check_outputs(args)
    if not 0 <= args.wait <= 3600:
        raise UsageError(f'--wait must be from 0 to 3600 seconds, got {args.wait:g}')
    try:
        from place_recognition.nodes.replay import ReplayError, offline_decisions, read_bag_frames, replay
    except ImportError as e:
        raise UsageError(f'replay needs ROS 2 Python (rclpy): {e}') from None
    from place_recognition.evaluation.live_rating import evaluate_live, format_live, live_tau, write_live_report
    frames = read_bag_frames(args.bag, image_topic=args.image_topic, label_topic=args.label_topic,
                             labels_csv=args.labels)
    model = None
    if not args.no_offline:
        from place_recognition.nodes.common import StartupError, load_model
        try:
            model = load_model(args.model or '', parameter='--model')
        except StartupError as e:
            raise UsageError(str(e)) from None
    try:
        recording = replay(frames, rate=args.rate, image_topic=args.publish_topic, decision_topic=args.decision_topic,
                           progress=_progress(args), wait_for_nodes=args.wait)
    except ReplayError as e:
        raise UsageError(str(e)) from None
    places = recording.places.places
    offline = None
    if model is not None:
        if model.identity != recording.places.model:
            raise UsageError(f'the place node holds model {recording.places.model}, --model {args.model or "(bundled)"} '
                             f'is {model.identity}: pass the same model, or --no-offline')
        taus = {k: live_tau(r.doc) for k, r in recording.decisions.items()}
        offline = offline_decisions(model, frames, recording.places.method, taus, recording.places.temporal_gate)
    meta = {'bag': str(args.bag), 'rate': args.rate, 'image_topic': frames.topic, 'published_on': args.publish_topic,
            'decision_topic': args.decision_topic, 'model': recording.places.model, 'method': recording.places.method}
    result = evaluate_live(frames, recording, places, offline, meta)
    print(format_live(result))
    if args.json:
        Path(args.json).parent.mkdir(parents=True, exist_ok=True)
        Path(args.json).write_text(jsonio.dumps(result, indent=1) + '\n')
        print(f'wrote {args.json}')
    if args.report:
        print(f'wrote {write_live_report(result, frames, recording, args.report, overwrite=args.overwrite)}')
    return 0


def _number(text: str, kind, what: str):
    """Parse a numeric option ourselves so a typo is one error line, not argparse's usage block."""
    try:
        return kind(text)
    except (TypeError, ValueError):
        raise UsageError(f'{what} must be {"a whole number" if kind is int else "a number"}, got {text!r}') from None


def cmd_simulate(args) -> int:
    from place_recognition.simulation import write_run
    _check_writable(Path(args.out), 'out')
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
        given = [o for o, v, default in (('--out', args.out, 'demo-out'), ('--model', args.model, None),
                                          ('--overwrite', args.overwrite, False), ('--offline', args.offline, False),
                                          ('--no-report', args.no_report, False)) if v != default]
        if given:
            raise UsageError(f"{given[0]} does not apply with --multifloor (it trains on the shared frames and "
                             "prints its table)")
        return _demo_multifloor(args)
    from place_recognition.data.folders import load_list_file
    from place_recognition.evaluation.experiment import evaluate_model
    from place_recognition.evaluation.report import write_report
    from place_recognition.model.bundled import default_model_dir
    from place_recognition.model.place_model import PlaceModel
    from place_recognition.simulation import check_request, write_run
    height = _number(args.camera_height, float, '--camera-height')
    seed = _number(args.seed, int, '--seed')
    frames = None if args.frames is None else _number(args.frames, int, '--frames')
    check_request(args.lighting, height, seed, frames)
    if args.every < 1:
        raise UsageError(f'--every must be >= 1, got {args.every}')
    model_dir = Path(args.model) if args.model else default_model_dir()
    model = PlaceModel.load(model_dir)
    from place_recognition.simulation.building import PLACES
    if not set(PLACES) & set(model.places):
        raise UsageError(f"model {model_dir} knows none of the simulated office's places ({', '.join(PLACES)}): "
                         f"it knows {', '.join(model.places)}; the demo needs a model of the office")
    out = Path(args.out)
    _check_writable(out, '--out')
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
    summary = _demo_classify(args, model, model_dir, dataset, out)
    print(summary.format(), flush=True)
    (out / 'summary.json').write_text(jsonio.dumps(summary.to_json(), indent=1) + '\n')
    if not args.no_report:
        print('evaluating every cue on every frame for the report (Figs. 4, 5, 7 of the paper)...', flush=True)
        result = evaluate_model(model, dataset, progress=_progress(args), peers=args.peers)
        print(format_evaluation(result))
        (out / 'evaluation.json').write_text(jsonio.dumps(result, indent=1) + '\n')
        print(f"report with plots: {write_report(result, out / 'report')}")
    return 0


def _demo_classify(args, model, model_dir, dataset, out: Path):
    """Classify the run live through place_node + sift_node (separate processes), else in this process."""
    from place_recognition.evaluation.demo import cascade_classifier, run_demo
    graph = None
    if not args.offline:
        try:
            from place_recognition.nodes.graph import GraphError, NodeGraph
            if args.method:
                print('--method applies to the offline cascade only (the nodes use the model default)', flush=True)
            print('starting place_node and sift_node (separate processes, DDS on this machine only)...', flush=True)
            graph = NodeGraph(model_dir, log_dir=out / 'nodes')
            classify = graph.classifier(fps=model.calibration.fps)
        except (ImportError, GraphError) as e:
            if graph is not None:
                graph.stop()
                graph = None
            print(f'the ROS nodes are not available ({_one_line(e)}): running the cascade in this process instead',
                  flush=True)
    if graph is None:
        print(f'classifying frame by frame with the cascade in this process (a line every {args.every} frames):',
              flush=True)
        return run_demo(dataset, cascade_classifier(model, args.method), model.places, every=args.every,
                        progress=_progress(args))
    try:
        print(f'replaying the run into the nodes frame by frame; each line is what place_node decided '
              f'(a line every {args.every} frames; latency = camera frame published to decision received):',
              flush=True)
        summary = run_demo(dataset, classify, model.places, every=args.every, progress=_progress(args))
    finally:
        classify.close()
        codes = graph.stop()
    print(f"nodes stopped ({', '.join(f'{n} exit {c}' for n, c in codes.items())}); their logs: {out / 'nodes'}",
          flush=True)
    return summary


def _demo_multifloor(args) -> int:
    """The earlier demo on the real multifloor frames of ../shared (train blocks 0,2,4,6,8, test 1,3,5,7,9)."""
    from place_recognition.data.load import load_dataset
    from place_recognition.evaluation.scoring import quick_report, score_dataset
    from place_recognition.training.train import TrainingOptions, train_model
    data = load_dataset(str(_shared_data(args)))
    train, test = data.select_blocks([0, 2, 4, 6, 8]), data.select_blocks([1, 3, 5, 7, 9])
    print(f'multifloor: {len(data.places)} places; training on blocks 0,2,4,6,8 (every 5th frame), '
          f'testing on blocks 1,3,5,7,9 ({len(test)} frames)', flush=True)
    model = train_model(train, TrainingOptions(progress=_progress(args)))
    report = quick_report(model, score_dataset(model, test, progress=_progress(args)))
    print(format_quick_report(report, model.methods_unusable))
    return 0


def format_quick_report(report: dict, unusable: dict | None = None) -> str:
    """The demo's table: per method CRFH, SIFT, G-DAS and the cascade at the model's tau."""
    unusable = unusable or {}
    lines = ['method     CRFH    SIFT    G-DAS   cascade (tau, SIFT fraction)']
    for method, r in report.items():
        c = r.get('cascade', {})
        line = (f"{method:<9} {_pct(r.get('crfh')):>7} {_pct(r.get('sift')):>7} {_pct(r.get('gdas')):>7} "
                f"{_pct(c.get('avg_class_rate')):>7} ({c.get('tau', float('nan')):.3g}, "
                f"{_pct(c.get('second_cue_fraction'))})")
        lines.append(line + ('   NOT USABLE with this model' if method in unusable else ''))
    lines += [f'{m}: not usable with this model: {reason}' for m, reason in unusable.items()]
    return '\n'.join(lines)


# --------------------------------------------------------------------------- parser
class _Parser(argparse.ArgumentParser):
    """argparse with a one-line error (the usage block is what --help is for)."""

    def error(self, message: str):
        self.exit(2, f'{self.prog}: error: {message} (see {self.prog} --help)\n')


def build_parser() -> argparse.ArgumentParser:
    from place_recognition.cues.crfh_format import DEFAULT_DESCRIPTOR
    from place_recognition.svm.multiclass import METHODS
    p = _Parser(prog=PROG, description='Visual place recognition with confidence (CRFH + SIFT, G-DAS).')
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
        q.add_argument('--unknown-rate', type=float, default=0.01,
                       help='fraction of held-out known-place frames allowed above the novelty threshold (default 0.01)')
        q.add_argument('--precision', type=float, default=0.99,
                       help='target precision of the reliable flag, chosen on held-out frames (default 0.99)')
        q.add_argument('--fps', type=float, default=5.0,
                       help='frame rate of a training sequence without stamps (list files, folders; default 5)')
        q.add_argument('--workers', type=int, help='cores for feature extraction and SVM fits (default: all; '
                                                   'the model does not depend on it)')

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
    k.add_argument('--temporal', action='store_true',
                   help='filter over time: the images are one sequence in the order given')
    k.add_argument('--fps', type=float, help="with --temporal: frame rate of the sequence (default: the model's)")
    k.add_argument('--gate', type=float, help="with --temporal: the temporal gate, in (0, 1], 0 for off "
                   "(default: the model's for the method)")
    k.set_defaults(func=cmd_classify)

    def open_set_options(q):
        q.add_argument('--unknown', metavar='DATASET',
                       help='frames of places the model must not know (labels ignored; a folder of images works)')
        q.add_argument('--temporal', action='store_true', help='also evaluate the temporal filter over the test sequence')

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
    open_set_options(e)
    output_options(e)
    training_options(e)
    dataset_options(e)
    e.set_defaults(func=cmd_experiment)

    v = sub.add_parser('evaluate', help='evaluate a saved model on a labelled data set')
    v.add_argument('model')
    v.add_argument('dataset')
    v.add_argument('--report', help='folder for report.md and its PNG plots')
    v.add_argument('--no-peers', action='store_true', help='skip the peers (trained on the support vectors)')
    open_set_options(v)
    output_options(v)
    dataset_options(v)
    v.set_defaults(func=cmd_evaluate)

    b = sub.add_parser('bench', help='speed benchmark on one core')
    b.add_argument('model')
    b.add_argument('dataset')
    b.add_argument('--method', choices=METHODS, help="method of the cascade (default: the model's)")
    b.add_argument('--frames', type=int, help='benchmark only the first N frames')
    b.add_argument('--no-peers', action='store_true', help='skip the bag-of-words peer')
    b.add_argument('--train-blocks', help="the model's training blocks of each place: left out of the timing")
    b.add_argument('--test-blocks', help='time only these blocks of each place, e.g. 1,3,5,7,9')
    b.add_argument('--block-size', type=int, default=25, help='frames per block (default 25)')
    b.add_argument('--compare-model', help='also bench this model on the same frames (e.g. one trained on every '
                                           'frame); written as the "compare" block of --json')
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
    x.add_argument('--jitter-ms', type=float, default=0.0,
                   help="a camera's stamp jitter: normal with this standard deviation in ms (default 0: exact stamps)")
    x.add_argument('--quiet', action='store_true', help='no progress')
    dataset_options(x)
    x.set_defaults(func=cmd_export_bag)

    r = sub.add_parser('replay', help='play a bag into the running place_node/sift_node and rate their decisions')
    r.add_argument('bag', help='rosbag2 bag (folder with metadata.yaml, .db3 or .mcap)')
    r.add_argument('--rate', type=float, default=1.0,
                   help="times the bag's own timing (default 1; 0: each frame once the previous one is decided)")
    r.add_argument('--publish-topic', default='image', help='topic to publish the frames on (default image)')
    r.add_argument('--decision-topic', default='place_node/decision',
                   help='decisions to record (default place_node/decision; hypotheses and places beside it)')
    r.add_argument('--model', help='the model the nodes hold, for the offline comparison (default: the bundled one)')
    r.add_argument('--no-offline', action='store_true', help='skip the comparison with the offline cascade')
    r.add_argument('--wait', type=float, default=15.0, help='seconds to wait for place_node to appear (default 15)')
    r.add_argument('--report', help='folder for report.md and its plots')
    output_options(r)
    dataset_options(r)
    r.set_defaults(func=cmd_replay)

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
    d.add_argument('--offline', action='store_true',
                   help='classify in this process instead of through place_node and sift_node')
    d.add_argument('--peers', action='store_true', help='add the Platt and bag-of-words peers to the report (slower)')
    d.add_argument('--multifloor', action='store_true',
                   help='instead: train and evaluate on the real multifloor frames of ../shared (the earlier demo)')
    d.add_argument('--shared', default=str(Path(__file__).resolve().parents[2].parent / 'shared'),
                   help='with --multifloor: the shared folder (default: ../shared beside the checkout)')
    d.add_argument('--quiet', action='store_true', help='no progress bars')
    d.set_defaults(func=cmd_demo)
    return p


def _one_line(e: BaseException) -> str:
    return str(e).strip().splitlines()[0] if str(e).strip() else type(e).__name__


def _is_number(text: str) -> bool:
    try:
        float(text)
    except ValueError:
        return False
    return True


def join_negative_values(argv: list[str]) -> list[str]:
    """`--tau -inf` -> `--tau=-inf`: argparse reads a value that starts with '-' as an option unless it
    looks like -5 or -.5, so `-inf` and `-1e3` would need the `=` form."""
    out: list[str] = []
    i = 0
    while i < len(argv):
        a = argv[i]
        if (a.startswith('--') and '=' not in a and i + 1 < len(argv) and argv[i + 1].startswith('-')
                and _is_number(argv[i + 1])):
            out.append(f'{a}={argv[i + 1]}')
            i += 2
        else:
            out.append(a)
            i += 1
    return out


def _quiet_stdout() -> None:
    """Point stdout at /dev/null so the interpreter's final flush does not fail again."""
    try:
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())
    except (OSError, ValueError, AttributeError):
        pass


def main(argv: list[str] | None = None) -> int:
    try:
        from place_recognition.util.memory import keep_freed_memory
        keep_freed_memory()        # per-frame buffers are reused instead of page-faulted anew (see memory.py)
        parser = build_parser()
        args = parser.parse_args(join_negative_values(sys.argv[1:] if argv is None else list(argv)))
        code = args.func(args)
        sys.stdout.flush()
        return code
    except KeyboardInterrupt:
        print(f'{PROG}: interrupted', file=sys.stderr)
        return 130
    except BrokenPipeError:
        # The reader went away (`... | head`): stop quietly like Unix tools (128 + SIGPIPE).
        _quiet_stdout()
        return 141
    except (UsageError, ValueError, OSError) as e:
        if os.environ.get('PLACE_RECOGNITION_DEBUG'):
            raise
        print(f'{PROG}: error: {_one_line(e)}', file=sys.stderr)
        return 2

