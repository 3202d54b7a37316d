"""`place-recognition replay BAG`: play a bag into the running nodes and rate their decisions."""
from __future__ import annotations

import argparse

from place_recognition.cli.common import (
    UsageError,
    add_dataset_options,
    add_output_options,
    check_outputs,
    progress,
    warn,
    write_json,
)


def add_parser(subparsers) -> None:
    r = subparsers.add_parser('replay',
                              help='play a bag into the running place_node/sift_node and rate their decisions')
    r.add_argument('bag', help='rosbag2 bag (folder with metadata.yaml, .db3 or .mcap)')
    r.add_argument('--rate', type=float, default=1.0,
                   help="times the bag's own timing (default 1; 0: each frame once the previous one is decided)")
    r.add_argument('--publish-topic', help='topic to publish the frames on (default: image, or image/compressed for '
                   "a bag of CompressedImage: the topics place_node subscribes to with compressed:=false / true)")
    r.add_argument('--decision-topic', default='place_node/decision',
                   help='decisions to record (default place_node/decision; hypotheses and places beside it)')
    r.add_argument('--model', help='the model the nodes hold, for the offline comparison (default: the bundled one)')
    r.add_argument('--no-offline', action='store_true', help='skip the comparison with the offline cascade')
    r.add_argument('--wait', type=float, default=15.0, help='seconds to wait for place_node to appear (default 15)')
    r.add_argument('--report', help='folder for report.md and its plots')
    add_output_options(r)
    add_dataset_options(r)
    r.set_defaults(func=run)


def default_publish_topic(msgtype: str) -> str:
    """The topic place_node subscribes to for the bag's image type (`nodes.image_input.image_topic`)."""
    from place_recognition.data.bags import COMPRESSED_TYPE
    from place_recognition.nodes.image_input import image_topic
    return image_topic(msgtype == COMPRESSED_TYPE)


def run(args: argparse.Namespace) -> int:
    check_outputs(args)
    if not 0 <= args.wait <= 3600:
        raise UsageError(f'--wait must be from 0 to 3600 seconds, got {args.wait:g}')
    try:
        from place_recognition.nodes.replay import ReplayError, offline_decisions, read_bag_frames, replay
    except ImportError as e:
        raise UsageError(f'replay needs ROS 2 Python (rclpy): {e}') from None
    from place_recognition.evaluation.live_rating import evaluate_live, format_live, live_tau, write_live_report
    try:
        frames = read_bag_frames(args.bag, image_topic=args.image_topic, label_topic=args.label_topic,
                                 labels_csv=args.labels, labels_relative=args.labels_relative)
    except ReplayError as e:
        raise UsageError(str(e)) from None
    bad = frames.bad_for_the_node()
    if bad:
        kinds = ', '.join(f'{kind} x{n}' for kind, n in sorted(bad.items(), key=lambda kv: -kv[1]))
        if sum(bad.values()) == len(frames):
            raise UsageError(f'{args.bag}: the place node decodes none of its {len(frames)} frames on {frames.topic} '
                             f'({kinds}): nothing to replay (evaluate reads frames the node does not: see docs/cli.md, '
                             'Rosbags)')
        warn(f'{sum(bad.values())} of the {len(frames)} frames on {frames.topic} are ones the place node counts as bad '
             f'({kinds}): replayed, they get no decision')
    for note in frames.notes:
        warn(note)
    model = None
    if not args.no_offline:
        from place_recognition.nodes.common import StartupError, load_model
        try:
            model = load_model(args.model or '', parameter='--model')
        except StartupError as e:
            raise UsageError(str(e)) from None
    if args.publish_topic is None:
        args.publish_topic = default_publish_topic(frames.msgtype)
    try:
        recording = replay(frames, rate=args.rate, image_topic=args.publish_topic, decision_topic=args.decision_topic,
                           progress=progress(args), wait_for_nodes=args.wait)
    except ReplayError as e:
        raise UsageError(str(e)) from None
    places = recording.places.places
    offline = None
    if model is not None:
        if model.identity != recording.places.model:
            given = args.model or '(bundled)'
            raise UsageError(f'the place node holds model {recording.places.model}, --model {given} '
                             f'is {model.identity}: pass the same model, or --no-offline')
        taus = {k: live_tau(r.doc) for k, r in recording.decisions.items()}
        offline = offline_decisions(model, frames, recording.places.method, taus, recording.places.temporal_gate)
    meta = {'bag': str(args.bag), 'rate': args.rate, 'image_topic': frames.topic, 'published_on': args.publish_topic,
            'decision_topic': args.decision_topic, 'model': recording.places.model, 'method': recording.places.method}
    result = evaluate_live(frames, recording, places, offline, meta)
    print(format_live(result))
    if args.json:
        write_json(args.json, result)
    if args.report:
        print(f'wrote {write_live_report(result, frames, recording, args.report, overwrite=args.overwrite)}')
    return 0
