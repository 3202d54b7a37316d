"""`place-recognition experiment` (train and evaluate) and `evaluate` (a saved model).

One module for both: they print the same evaluation (`format_evaluation`, also the demo's report
text), take the same open-set options and warn alike of test frames that are training frames."""
from __future__ import annotations

import argparse

from place_recognition.cli.common import (
    UsageError,
    add_dataset_options,
    add_output_options,
    blocks,
    check_block_size,
    check_outputs,
    load_dataset,
    pct,
    progress,
    skipped_note,
    warn,
    write_outputs,
)
from place_recognition.cli.train import add_training_options, other_building, other_building_from, training_options


def add_open_set_options(q: argparse.ArgumentParser) -> None:
    q.add_argument('--unknown', metavar='DATASET',
                   help='frames of places the model must not know (labels ignored; a folder of images works)')
    q.add_argument('--temporal', action='store_true', help='also evaluate the temporal filter over the test sequence')


def add_parser(subparsers) -> None:
    """The `experiment` command."""
    e = subparsers.add_parser('experiment', help="train and evaluate: the paper's Figs. 4, 5 and 7, with peers")
    e.add_argument('--train', required=True, help='training data set (folder, list file or bag)')
    e.add_argument('--test', required=True, help='test data set (folder, list file or bag)')
    e.add_argument('--report', help='folder for report.md and its PNG plots')
    e.add_argument('--save-model', help='also save the trained model to this folder')
    e.add_argument('--no-peers', action='store_true', help='skip the Platt and bag-of-words peers')
    e.add_argument('--train-blocks', help='use only these blocks of each place for training, e.g. 0,2,4,6,8')
    e.add_argument('--test-blocks', help='use only these blocks of each place for testing, e.g. 1,3,5,7,9')
    e.add_argument('--block-size', type=int, default=25, help='frames per block (default 25)')
    add_open_set_options(e)
    add_output_options(e)
    add_training_options(e)
    add_dataset_options(e)
    e.set_defaults(func=run_experiment)


def add_evaluate_parser(subparsers) -> None:
    """The `evaluate` command."""
    v = subparsers.add_parser('evaluate', help='evaluate a saved model on a labelled data set')
    v.add_argument('model')
    v.add_argument('dataset')
    v.add_argument('--report', help='folder for report.md and its PNG plots')
    v.add_argument('--no-peers', action='store_true', help='skip the peers (trained on the support vectors)')
    add_open_set_options(v)
    add_output_options(v)
    add_dataset_options(v)
    v.set_defaults(func=run_evaluate)


def _blocks_selection(dataset, text: str, block_size: int, option: str):
    selected = dataset.select_blocks(blocks(text), block_size)
    if len(selected) == 0:
        longest = max(dataset.labels.count(p) for p in dataset.places) if len(dataset) else 0
        raise UsageError(f'{option} {text} selects no frames (with --block-size {block_size} the places have '
                         f'blocks 0..{max(0, (longest - 1) // block_size)})')
    return selected


def _load_unknown(args: argparse.Namespace):
    if not getattr(args, 'unknown', None):
        return None
    from place_recognition.data.load import is_bag, load_unlabelled
    if not is_bag(args.unknown):      # the bag options are the test set's; a folder or list file takes none
        return load_unlabelled(args.unknown)
    return load_unlabelled(args.unknown, image_topic=getattr(args, 'image_topic', None),
                           label_topic=getattr(args, 'label_topic', None), labels_csv=getattr(args, 'labels', None),
                           labels_relative=getattr(args, 'labels_relative', False))


def _warn_overlap(result: dict) -> None:
    n = (result.get('meta') or {}).get('test_frames_in_training')
    if n:
        warn(f"{n} of the {result['n_known']} rated test frames are training frames of the model (identical "
             'images): their rates do not measure recognition of new frames (recorded as meta.test_frames_in_training)')


def run_experiment(args: argparse.Namespace) -> int:
    from place_recognition.evaluation.experiment import run_experiment as experiment
    check_outputs(args)
    check_block_size(args)
    options = training_options(args)
    train, test = load_dataset(args, args.train), load_dataset(args, args.test)
    if args.train_blocks:
        train = _blocks_selection(train, args.train_blocks, args.block_size, '--train-blocks')
    if args.test_blocks:
        test = _blocks_selection(test, args.test_blocks, args.block_size, '--test-blocks')
    unknown = _load_unknown(args)
    model, result = experiment(train, test, options, peers=not args.no_peers, unknown_set=unknown,
                               temporal=args.temporal, other_building=other_building(args, args.train),
                               other_building_from=other_building_from(args))
    if args.save_model:
        model.save(args.save_model, overwrite=args.overwrite)
    note = skipped_note(train, args.train, 'as meta.train_skipped')
    if note:
        print(note)
    print(format_evaluation(result))
    _warn_overlap(result)
    write_outputs(args, result)
    return 0


def run_evaluate(args: argparse.Namespace) -> int:
    from place_recognition.evaluation.experiment import evaluate_model
    from place_recognition.model.place_model import PlaceModel
    check_outputs(args)
    model = PlaceModel.load(args.model)
    if args.temporal and not model.calibration.temporal:
        raise UsageError(f'{args.model}: this model has no temporal calibration (saved before temporal filtering '
                         'existed); retrain it to use --temporal')
    dataset, unknown = load_dataset(args, args.dataset), _load_unknown(args)
    result = evaluate_model(model, dataset, progress=progress(args), peers=not args.no_peers,
                            unknown_set=unknown, temporal=args.temporal)
    print(format_evaluation(result))
    _warn_overlap(result)
    write_outputs(args, result)
    return 0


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
        row = ''.join(f"{pct(result['methods'][c][m]['avg_class_rate']):>8}" for c in cues)
        at = result.get('cascade', {}).get(m, {}).get('at_gdas')
        if at:
            row += (f"   {pct(at['avg_class_rate'])} ({at['tau']:.3g}, {pct(at['sift_fraction'])}, "
                    f"{pct(at.get('compute_saving'))})")
        if m in unusable:
            row += '   NOT USABLE with this model (see below)'
        lines.append(f'{m:<10}{row}')
    for name, p in (result.get('peers') or {}).items():
        auroc = p.get('auroc')
        lines.append(f"peer {name}: {pct(p['avg_class_rate'])}  (AUROC {'n/a' if auroc is None else f'{auroc:.3f}'})")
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
    def unknown_flagged(rates: dict) -> str:      # the unknown frames a reliable flag was set on, where there were any
        if not rates.get('n_unknown'):
            return ''
        return (f"; unknown frames flagged {pct(rates.get('unknown_flagged'))}, precision counting them "
                f"{pct(rates.get('precision_with_unknown'))}")

    r = result.get('reliable') or {}
    if r.get('calibrated'):
        lines.append(f"reliable per frame ({r['method']}, target {pct(r.get('target_precision'))}): precision "
                     f"{pct(r.get('precision'))}, coverage {pct(r.get('coverage'))}{unknown_flagged(r)}")
    score = lambda s: 'n/a' if not s else f"{s['score']:g} of {s['frames']}"    # noqa: E731
    clef = o.get('imageclef')
    if clef:
        lines.append(f"ImageCLEF score per frame: {score(clef['with_open_set'])} (refraining unless reliable "
                     f"{score(clef['with_open_set_refrain_unless_reliable'])}; without the open-set rules "
                     f"{score(clef['without_open_set'])})")
    t = result.get('temporal')
    if t:
        delay = t.get('delay_frames_median')
        lines.append(f"temporal filter ({t['method']}): {pct(t.get('avg_class_rate'))} (per frame "
                     f"{pct(t.get('raw_avg_class_rate'))}), switches {t['switches']} (per frame {t['raw_switches']}, "
                     f"true {t['true_switches']}), median delay {'n/a' if delay is None else f'{delay:g}'} frames")
        fr = t.get('reliable') or {}
        if fr.get('threshold') is not None:
            lines.append(f"filtered reliable (posterior >= {fr['threshold']:g}): precision "
                         f"{pct(fr.get('precision'))}, coverage {pct(fr.get('coverage'))}{unknown_flagged(fr)}")
            wg = fr.get('with_gate')
            if wg:
                lines.append(f"filtered reliable with the temporal gate ({wg['gate']:g}), as the node runs: precision "
                             f"{pct(wg.get('precision'))}, coverage {pct(wg.get('coverage'))}{unknown_flagged(wg)}")
        clef = t.get('imageclef')
        if clef:
            without = clef.get('filtered_without_open_set')
            lines.append(f"ImageCLEF score filtered: {score(clef['filtered'])} (refraining unless reliable "
                         f"{score(clef['filtered_refrain_unless_reliable'])}"
                         + ('' if without is None else f"; without the open-set rules {score(without)}") + ')')
        g = t.get('gate')
        if g:
            a, w = g['at_model_gate'], g['without']
            gate = 'off' if g['gate'] is None else f"{g['gate']:g}"
            lines.append(f"temporal gate ({g['method']}, {gate}): "
                         f"per frame {pct(a['avg_class_rate'])} with {pct(a['second_cue_fraction'])} of frames to "
                         f"SIFT (without the gate {pct(w['avg_class_rate'])} with {pct(w['second_cue_fraction'])})")
    return lines
