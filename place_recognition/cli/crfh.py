"""`place-recognition crfh IMAGE`: the CRFH histogram of an image in the reference text format."""
from __future__ import annotations

import argparse

from place_recognition.cli.common import read_image


def add_parser(subparsers) -> None:
    from place_recognition.cues.crfh_format import DEFAULT_DESCRIPTOR
    c = subparsers.add_parser('crfh', help='print the CRFH histogram of an image in the reference text format')
    c.add_argument('image')
    c.add_argument('--descriptor', default=DEFAULT_DESCRIPTOR, help='e.g. "Lxx(8,28)+Lxy(8,28)" (default: the 6-D one)')
    c.add_argument('--skip-border', type=int, default=15, help='pixels ignored at each border (default 15)')
    c.add_argument('--counts', action='store_true', help='print integer pixel counts instead of normalised values')
    c.add_argument('--fast', action='store_true',
                   help='OpenCV filtering (the default is the bit-exact reference order)')
    c.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from place_recognition.cues.crfh import CRFH
    from place_recognition.cues.crfh_format import format_histogram
    extractor = CRFH(args.descriptor, skip_border=args.skip_border, exact=not args.fast)
    hist = extractor.extract(read_image(args.image))
    print(format_histogram(hist, counts=args.counts))
    return 0
