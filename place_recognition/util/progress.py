"""Progress of long loops: a tqdm bar on a terminal, a short line every few seconds otherwise.

On a robot, training and evaluation run in scripts, under systemd or over ssh with stderr sent to
a log: a tqdm bar there is either nothing or one endless line of carriage returns. `progress`
wraps an iterable and shows, on stderr,
* a tqdm bar when stderr is a terminal;
* otherwise one line every `interval` seconds (`extracting features: 120/1000 frames (12.0 %),
  13 s elapsed, about 95 s left`) and a final `... done` line if any line was printed, so short
  loops stay silent;
* nothing when disabled (`--quiet`).
"""
from __future__ import annotations

import sys
import time
from collections.abc import Iterable, Iterator
from typing import TextIO, TypeVar

from tqdm import tqdm

T = TypeVar('T')
INTERVAL_S = 5.0


def progress(iterable: Iterable[T], *, total: int | None = None, desc: str = '', unit: str = 'it',
             enabled: bool = True, interval: float | None = None, stream: TextIO | None = None,
             leave: bool = True) -> Iterator[T]:
    """Yield the items of `iterable`, showing progress on `stream` (default stderr) as described above.

    `interval`: seconds between lines when `stream` is not a terminal (default `INTERVAL_S`).
    """
    stream = sys.stderr if stream is None else stream
    if not enabled:
        yield from iterable
        return
    if total is None and hasattr(iterable, '__len__'):
        total = len(iterable)  # type: ignore[arg-type]
    isatty = getattr(stream, 'isatty', None)
    if isatty is not None and isatty():
        yield from tqdm(iterable, total=total, desc=desc, unit=unit, file=stream, leave=leave)
        return
    yield from _lines(iterable, total, desc, unit, INTERVAL_S if interval is None else interval, stream)


def _lines(iterable: Iterable[T], total: int | None, desc: str, unit: str, interval: float,
           stream: TextIO) -> Iterator[T]:
    start = time.monotonic()
    next_report = start + interval
    done = 0
    printed = False
    for item in iterable:
        yield item
        done += 1
        now = time.monotonic()
        if now >= next_report:
            print(_line(desc, done, total, unit, now - start), file=stream, flush=True)
            printed = True
            next_report = now + interval
    if printed:
        print(f'{desc}: {done} {unit}s done in {time.monotonic() - start:.0f} s', file=stream, flush=True)


def _line(desc: str, done: int, total: int | None, unit: str, elapsed: float) -> str:
    if not total:
        return f'{desc}: {done} {unit}s, {elapsed:.0f} s elapsed'
    left = elapsed / done * (total - done) if done else float('nan')
    return (f'{desc}: {done}/{total} {unit}s ({100 * done / total:.1f} %), {elapsed:.0f} s elapsed, '
            f'about {left:.0f} s left')
