"""`place-recognition record TOPIC... --out BAG`: record live topics into a rosbag2 bag without the ros2 CLI."""
from __future__ import annotations

import argparse
from pathlib import Path

from place_recognition.cli.common import UsageError, check_writable, progress


def add_parser(subparsers) -> None:
    rec = subparsers.add_parser('record',
                                help='record live topics (camera, labels) into a rosbag2 bag, without the ros2 CLI')
    rec.add_argument('topics', nargs='+', metavar='TOPIC', help='topics to record, e.g. /camera/image_raw /place_label')
    rec.add_argument('--out', required=True, help='bag folder to create (never replaced)')
    rec.add_argument('--storage', choices=('sqlite3', 'mcap'), default='sqlite3')
    rec.add_argument('--duration', type=float, help='stop after this many seconds')
    rec.add_argument('--frames', type=int, help='stop after this many image messages')
    rec.add_argument('--wait', type=float, default=15.0,
                     help='seconds to wait for a publisher of every topic (default 15)')
    rec.add_argument('--quiet', action='store_true', help='no start line')
    rec.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    try:
        from place_recognition.nodes.record import RecordError, check_request, record
    except ImportError as e:
        raise UsageError(f'record needs ROS 2 Python (rclpy): {e}') from None
    try:
        check_request(args.topics, args.out, args.storage, args.duration, args.frames)
        check_writable(Path(args.out), '--out')
        if not 0 <= args.wait <= 3600:
            raise UsageError(f'--wait must be from 0 to 3600 seconds, got {args.wait:g}')
        started = (lambda types: print(f"recording {', '.join(f'{t} ({ty})' for t, ty in types.items())} to "
                                       f'{args.out}; Ctrl-C to stop', flush=True)) if progress(args) else None
        done = record(args.topics, args.out, storage=args.storage, duration=args.duration, frames=args.frames,
                      wait=args.wait, on_start=started)
    except RecordError as e:
        raise UsageError(str(e)) from None
    counts = ', '.join(f'{t} {n}' for t, n in done.counts.items())
    print(f'wrote {sum(done.counts.values())} messages ({counts}) in {done.seconds:.1f} s to {args.out} '
          f'({args.storage}); stopped by {done.stopped_by}')
    return 0
