"""Features of every training frame, in a pool of worker processes."""
from __future__ import annotations

import multiprocessing
import os
import threading
from typing import Sequence

import numpy as np
from threadpoolctl import threadpool_limits

from place_recognition.cues.cue import make_cue
from place_recognition.data.dataset import naming_frame
from place_recognition.data.framesize import conform
from place_recognition.util.progress import progress as show_progress


def available_cores() -> int:
    """Cores this process may run on (the affinity mask, not the machine's count)."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except (AttributeError, OSError):
        return max(1, os.cpu_count() or 1)


_WORKER_CUES: list = []


_MIN_FRAMES_PER_WORKER = 32      # below this, starting worker processes costs more than it saves


def _init_worker(specs: list[tuple[str, dict]]) -> None:
    """Worker process: build the cues once and run OpenCV and BLAS on one thread (the pool is the parallelism)."""
    import cv2

    from place_recognition.util.memory import keep_freed_memory
    keep_freed_memory()
    cv2.setNumThreads(1)
    threadpool_limits(1)
    _WORKER_CUES[:] = [make_cue(name, config) for name, config in specs]


def _extract_in_worker(image: np.ndarray) -> list | ValueError:
    """The features of one frame, or the ValueError it raised: returned, not raised, because a raised
    error comes back for its whole chunk of frames and would no longer say which frame it was."""
    try:
        return [c.extract(image) for c in _WORKER_CUES]
    except ValueError as e:
        return e


def _pool_ignoring_sigint(context, workers: int, specs: list[tuple[str, dict]]):
    """A worker pool whose processes ignore Ctrl-C: the parent alone handles it (and terminates them when
    the `with` block ends), so an interrupt prints one line instead of a traceback from every worker.

    The workers are started while SIGINT is ignored; an ignored signal stays ignored across exec, and
    Python installs its own Ctrl-C handler only where SIGINT is at its default."""
    import signal
    if threading.current_thread() is not threading.main_thread():
        return context.Pool(workers, initializer=_init_worker, initargs=(specs,))
    previous = signal.signal(signal.SIGINT, signal.SIG_IGN)
    try:
        return context.Pool(workers, initializer=_init_worker, initargs=(specs,))
    finally:
        signal.signal(signal.SIGINT, previous)


def extract_features(dataset, cues: Sequence, progress: bool = False, workers: int | None = 1,
                     frame_size: Sequence[int] | None = None) -> dict[str, list]:
    """Every cue's feature of every frame, decoding each image once (each conformed to `frame_size`,
    (width, height), first as `framesize.conform` does for classification, when one is given).

    With `workers` > 1 (None: every available core) and enough frames, the frames are decoded here
    and their features extracted by a pool of worker processes, in data set order; the features are
    the same as serial extraction. The pool starts processes by spawning, so a script that asks for it
    needs the usual `if __name__ == '__main__':` guard; the library default is one worker (the CLI
    uses every core).
    """
    workers = available_cores() if workers is None else int(workers)
    workers = max(1, min(workers, len(dataset) // _MIN_FRAMES_PER_WORKER))
    out = {c.name: [] for c in cues}
    images = dataset.iter_images()
    if frame_size is not None:
        size = (int(frame_size[0]), int(frame_size[1]))
        images = (conform(image, size)[0] for image in images)
    ticks = iter(show_progress(range(len(dataset)), desc='extracting features', enabled=progress, unit='frame'))
    done = 0            # frames finished: an error is about the next one, and names its file (naming_frame)
    try:
        if workers == 1:
            for image in images:
                with naming_frame(dataset, done):
                    for c in cues:
                        out[c.name].append(c.extract(image))
                done += 1
                next(ticks, None)
            return out
        specs = [(c.name, c.config()) for c in cues]
        context = multiprocessing.get_context('spawn')    # no fork of a process with BLAS/OpenCV threads
        with _pool_ignoring_sigint(context, workers, specs) as pool:
            results = pool.imap(_extract_in_worker, images, chunksize=4)
            while done < len(dataset):
                with naming_frame(dataset, done):
                    features = next(results)
                    if isinstance(features, ValueError):
                        raise features
                for c, f in zip(cues, features):
                    out[c.name].append(f)
                done += 1
                next(ticks, None)
    finally:
        for _ in ticks:
            pass
    return out
