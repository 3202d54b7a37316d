"""`place-recognition demo`: simulate a test run, classify it live with the bundled model, then report.

The steps are `evaluation.demo`'s (and `simulation.write_run`); this module reads the options, starts
the nodes for `evaluation.demo.classify_run` and prints what happened."""
from __future__ import annotations

import argparse
from pathlib import Path

from place_recognition.cli.common import UsageError, check_writable, number, pct, progress
from place_recognition.util import jsonio
from place_recognition.util.errors import one_line

# the demo's test run: another seed and lighting than the bundled model's; 500 frames drive the tour at about
# twice the natural pace, so that `make demo` stays well under five minutes
DEMO_LIGHTING, DEMO_HEIGHT, DEMO_SEED, DEMO_FRAMES = 'sunny', 0.98, 7, 500


def add_parser(subparsers) -> None:
    from place_recognition.svm.multiclass import METHODS
    d = subparsers.add_parser('demo',
                              help='simulate a test run and classify it live with the bundled model, then report')
    d.add_argument('--out', default='demo-out',
                   help='output folder: the run, summary.json, the report (default demo-out)')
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
    d.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    if args.multifloor:
        return _run_multifloor(args)
    from place_recognition.cli.experiment import format_evaluation
    from place_recognition.data.folders import load_list_file
    from place_recognition.evaluation.demo import check_demo_model, classify_run, prepare_demo_out, report_demo
    from place_recognition.model.bundled import default_model_dir
    from place_recognition.model.place_model import PlaceModel
    from place_recognition.simulation import check_request, write_run
    from place_recognition.simulation.building import PLACES
    height = number(args.camera_height, float, '--camera-height')
    seed = number(args.seed, int, '--seed')
    frames = None if args.frames is None else number(args.frames, int, '--frames')
    check_request(args.lighting, height, seed, frames)
    if args.every < 1:
        raise UsageError(f'--every must be >= 1, got {args.every}')
    model_dir = Path(args.model) if args.model else default_model_dir()
    model = PlaceModel.load(model_dir)
    check_demo_model(model, model_dir, PLACES)
    out = Path(args.out)
    check_writable(out, '--out')
    prepare_demo_out(out, args.overwrite)
    trained = model.training.get('dataset', '?')
    print(f"model {model_dir}: {len(model.places)} places, cues {'+'.join(model.cue_names)}, "
          f"trained on {model.training.get('n_train', '?')} frames of {trained}", flush=True)
    print(f'test run: a simulated drive (not recorded frames), {args.lighting} light, camera at {height:g} m, '
          f'seed {seed}', flush=True)
    facts = write_run(out / 'run', args.lighting, height, seed, frames, progress=progress(args))
    print(f"simulated {facts['frames']} frames in {facts['setup_seconds'] + facts['render_seconds']:.0f} s "
          f"({', '.join(f'{p} {n}' for p, n in facts['frames_per_place'].items())}) into {out / 'run'}", flush=True)
    dataset = load_list_file(str(out / 'run' / 'places.lst'))
    if not args.offline and args.method:
        print('--method applies to the offline cascade only (the nodes use the model default)', flush=True)
    summary = classify_run(dataset, model, None if args.offline else _node_starter(model, model_dir, out / 'nodes'),
                           method=args.method, every=args.every, progress=progress(args), nodes_log=str(out / 'nodes'))
    print(summary.format(), flush=True)
    (out / 'summary.json').write_text(jsonio.dumps(summary.to_dict(), indent=1) + '\n')
    if not args.no_report:
        print('evaluating every cue on every frame for the report (Figs. 4, 5, 7 of the paper)...', flush=True)
        path = report_demo(model, dataset, out, peers=args.peers, progress=progress(args),
                           show=lambda result: print(format_evaluation(result)))
        print(f'report with plots: {path}')
    return 0


def _node_starter(model, model_dir: Path, log_dir: Path):
    """`classify_run`'s start_nodes: place_node and sift_node as separate processes (`nodes.graph`)."""
    from place_recognition.evaluation.demo import NodesUnavailable

    def start():
        try:
            from place_recognition.nodes.graph import GraphError, NodeGraph
        except ImportError as e:           # no ROS 2 Python here
            raise NodesUnavailable(one_line(e)) from None
        graph = None
        try:
            graph = NodeGraph(model_dir, log_dir=log_dir)
            return graph.classifier(fps=model.calibration.fps), graph.stop
        except (ImportError, GraphError) as e:
            if graph is not None:
                graph.stop()
            raise NodesUnavailable(one_line(e)) from None
    return start


def _run_multifloor(args: argparse.Namespace) -> int:
    """The earlier demo on the real multifloor frames of ../shared."""
    from place_recognition.evaluation.demo import multifloor_demo
    given = [o for o, v, default in (('--out', args.out, 'demo-out'), ('--model', args.model, None),
                                      ('--overwrite', args.overwrite, False), ('--offline', args.offline, False),
                                      ('--no-report', args.no_report, False),
                                      ('--lighting', args.lighting, DEMO_LIGHTING),
                                      ('--camera-height', args.camera_height, str(DEMO_HEIGHT)),
                                      ('--seed', args.seed, str(DEMO_SEED)),
                                      ('--frames', args.frames, None if DEMO_FRAMES is None else str(DEMO_FRAMES)),
                                      ('--method', args.method, None), ('--every', args.every, 10),
                                      ('--peers', args.peers, False)) if v != default]
    if given:
        raise UsageError(f"{given[0]} does not apply with --multifloor (it trains on the shared frames and "
                         "prints its table)")
    root = Path(args.shared) / 'data' / 'multifloor' / 'places.lst'
    if not root.is_file():
        raise UsageError(f'{root}: not found (the demo reads the multifloor frames from ../shared)')
    model, report = multifloor_demo(str(root), progress=progress(args))
    print(format_quick_report(report, model.methods_unusable))
    return 0


def format_quick_report(report: dict, unusable: dict | None = None) -> str:
    """The demo's table: per method CRFH, SIFT, G-DAS and the cascade at the model's tau."""
    unusable = unusable or {}
    lines = ['method     CRFH    SIFT    G-DAS   cascade (tau, SIFT fraction)']
    for method, r in report.items():
        c = r.get('cascade', {})
        line = (f"{method:<9} {pct(r.get('crfh')):>7} {pct(r.get('sift')):>7} {pct(r.get('gdas')):>7} "
                f"{pct(c.get('avg_class_rate')):>7} ({c.get('tau', float('nan')):.3g}, "
                f"{pct(c.get('second_cue_fraction'))})")
        lines.append(line + ('   NOT USABLE with this model' if method in unusable else ''))
    lines += [f'{m}: not usable with this model: {reason}' for m, reason in unusable.items()]
    return '\n'.join(lines)
