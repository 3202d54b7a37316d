"""`place-recognition simulate OUT`: render a drive through the simulated five-room office."""
from __future__ import annotations

import argparse
from pathlib import Path

from place_recognition.cli.common import UsageError, check_writable, number, progress


def camera_size(text: str | None) -> tuple[int, int] | None:
    """'640x480' -> (640, 480); None for None (the simulator checks the range)."""
    if text is None:
        return None
    parts = text.lower().split('x')
    if len(parts) != 2 or not all(p.strip().isdigit() for p in parts):
        raise UsageError(f'--size must be WIDTHxHEIGHT in whole pixels, e.g. 640x480, got {text!r}')
    return int(parts[0]), int(parts[1])


def add_parser(subparsers) -> None:
    s = subparsers.add_parser('simulate',
                              help='render a drive through the simulated five-room office (images + places.lst)')
    s.add_argument('out', help='folder to create (must not exist, or be empty)')
    s.add_argument('--lighting', required=True, help='cloudy, sunny or night')
    s.add_argument('--camera-height', required=True, help='camera height in metres, e.g. 0.98 or 0.36')
    s.add_argument('--seed', required=True, help='run seed: drive, furniture, doors, lamps, people, noise')
    s.add_argument('--frames', help='frames of the whole tour at 5 fps (default: the tour at about 0.35 m/s)')
    s.add_argument('--bag', action='store_true', help='also write OUT/bag, a rosbag2 bag as export-bag writes')
    s.add_argument('--tour', choices=('default', 'extended'), default='default',
                   help='default: the five places of IDOL2; extended: also enters four rooms beyond them')
    s.add_argument('--visit', help='rooms beyond the five places to enter as well, e.g. meeting,storage')
    s.add_argument('--size', help='camera width x height in pixels at the same horizontal field of view, e.g. '
                                  '640x480 (default 320x240): another robot\'s camera')
    s.add_argument('--quiet', action='store_true', help='no progress bar')
    s.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from place_recognition.simulation import visit_list, write_run
    check_writable(Path(args.out), 'out')
    height = number(args.camera_height, float, '--camera-height')
    seed = number(args.seed, int, '--seed')
    frames = None if args.frames is None else number(args.frames, int, '--frames')
    visit = visit_list(args.tour, args.visit)
    size = camera_size(args.size)
    facts = write_run(args.out, args.lighting, height, seed, frames, bag=args.bag, progress=progress(args),
                      visit=visit, size=size)
    rooms = {**facts['frames_per_place'], **facts.get('frames_per_room', {})}
    per_place = ', '.join(f'{p} {n}' for p, n in rooms.items())
    fps = facts['frames'] / max(facts['render_seconds'], 1e-9)
    w, h = facts['image_size']
    print(f"wrote {facts['frames']} frames ({per_place}) to {args.out}: {args.lighting}, camera at {height:g} m, "
          f"{w}x{h}, seed {seed}, {facts['speed_m_per_s']:.2f} m/s{', with a rosbag2 bag' if args.bag else ''}")
    print(f"rendered at {fps:.1f} frames/s after {facts['setup_seconds']:.1f} s of set-up (light bake)")
    return 0
