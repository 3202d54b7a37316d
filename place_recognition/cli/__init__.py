"""`place-recognition`: the command-line shell over the core library.

One module per command (`crfh`, `train`, `update`, `classify`, `experiment` with `evaluate`, `bench`, `export_bag`,
`replay`, `record`, `simulate`, `demo`), each with its `add_parser(subparsers)`, its `run(args)` and its formatters;
`common` holds the error policy and what they share. User mistakes (missing files, unreadable images, bad
descriptors or models) end with one `place-recognition: error: ...` line on stderr and a non-zero exit,
never a traceback (set PLACE_RECOGNITION_DEBUG=1 to see one).
"""
from __future__ import annotations

import argparse
import os
import sys

from place_recognition.cli import (
    bench,
    classify,
    crfh,
    demo,
    experiment,
    export_bag,
    record,
    replay,
    simulate,
    train,
    update,
)
from place_recognition.cli.common import PROG, Parser, UsageError, join_negative_values, quiet_stdout
from place_recognition.util.errors import one_line


def build_parser() -> argparse.ArgumentParser:
    """The parser of every command, in the order `--help` lists them."""
    p = Parser(prog=PROG, description='Visual place recognition with confidence (CRFH + SIFT, G-DAS).')
    sub = p.add_subparsers(dest='command', required=True, metavar='COMMAND')
    for add_parser in (crfh.add_parser, train.add_parser, update.add_parser, classify.add_parser, experiment.add_parser,
                       experiment.add_evaluate_parser, bench.add_parser, export_bag.add_parser, replay.add_parser,
                       record.add_parser, simulate.add_parser, demo.add_parser):
        add_parser(sub)
    return p


def main(argv: list[str] | None = None) -> int:
    """Run one command; the exit code: 0, 1 (some images failed), 2 (a mistake), 130 (Ctrl-C), 141 (closed pipe)."""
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
        quiet_stdout()
        return 141
    except (UsageError, ValueError, OSError) as e:
        if os.environ.get('PLACE_RECOGNITION_DEBUG'):
            raise
        print(f'{PROG}: error: {one_line(e)}', file=sys.stderr)
        return 2
