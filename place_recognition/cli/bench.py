"""`place-recognition bench MODEL DATASET`: the speed benchmark on one core (`evaluation.bench`)."""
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
    progress,
    write_outputs,
)


def add_parser(subparsers) -> None:
    from place_recognition.svm.multiclass import METHODS
    b = subparsers.add_parser('bench', help='speed benchmark on one core')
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
    add_output_options(b)
    add_dataset_options(b)
    b.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from place_recognition.evaluation.bench import format_bench, run_bench
    from place_recognition.model.place_model import PlaceModel
    check_outputs(args)
    check_block_size(args)
    model = PlaceModel.load(args.model)
    if args.frames is not None and args.frames < 1:
        raise UsageError(f'--frames must be >= 1, got {args.frames}')
    compare = PlaceModel.load(args.compare_model) if args.compare_model else None
    dataset, selection = bench_frames(args, load_dataset(args, args.dataset))
    result = run_bench(model, dataset, method=args.method, max_frames=args.frames,
                       progress=progress(args), peers=not args.no_peers)
    result.update(model=str(args.model), selection={**selection, 'timed': result['frames']})
    if compare is not None:
        result['compare'] = run_bench(compare, dataset, method=args.method, max_frames=args.frames,
                                      progress=progress(args), peers=not args.no_peers)
        result['compare'].update(model=str(args.compare_model),
                                 selection={**selection, 'timed': result['compare']['frames']})
    print(format_bench(result))
    write_outputs(args, result)
    return 0


def bench_frames(args: argparse.Namespace, dataset):
    """The frames bench times: --test-blocks, or every block but --train-blocks (the model's training frames)."""
    import numpy as np
    train = blocks(args.train_blocks) if args.train_blocks else []
    test = blocks(args.test_blocks) if args.test_blocks else []
    if set(train) & set(test):
        raise UsageError(f'--train-blocks and --test-blocks share blocks {sorted(set(train) & set(test))}: '
                         'timing would include training frames')
    in_block = dataset.blocks(args.block_size)
    if test:
        keep = np.isin(in_block, test)
    else:
        keep = ~np.isin(in_block, train)
    if not keep.any():
        raise UsageError(f'no frames left to benchmark in {args.dataset} with these blocks '
                         f'(block size {args.block_size}; the data set has blocks 0..{int(in_block.max(initial=0))})')
    selection = {'train_blocks': train, 'test_blocks': test, 'block_size': args.block_size,
                 'frames': int(keep.sum()), 'of': len(dataset)}
    return (dataset if keep.all() else dataset.subset(np.flatnonzero(keep))), selection
