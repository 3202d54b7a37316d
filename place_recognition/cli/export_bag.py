"""`place-recognition export-bag DATASET OUT`: a labelled image set written as a rosbag2 bag."""
from __future__ import annotations

import argparse
import math
from pathlib import Path

from place_recognition.cli.common import UsageError, add_dataset_options, check_writable, load_dataset, progress


def add_parser(subparsers) -> None:
    x = subparsers.add_parser('export-bag', help='write a labelled image set as a rosbag2 bag')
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
    add_dataset_options(x)
    x.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from place_recognition.data.bags import export_bag
    from place_recognition.util.checks import check_fps
    check_fps(args.fps, '--fps')
    if not (math.isfinite(args.jitter_ms) and args.jitter_ms >= 0):
        raise UsageError(f'--jitter-ms must be a finite number of milliseconds >= 0, got {args.jitter_ms:g}')
    check_writable(Path(args.out), 'out')
    dataset = load_dataset(args, args.dataset)
    n = export_bag(dataset, args.out, storage=args.storage, image_topic=args.image_topic_out,
                   label_topic=args.label_topic_out, compressed=args.compressed, fps=args.fps,
                   jitter=args.jitter_ms / 1e3, progress=progress(args))
    print(f'wrote {n} frames to {args.out} ({args.storage})')
    return 0
