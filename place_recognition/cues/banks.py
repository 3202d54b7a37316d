"""Packed feature sets ("banks"): ragged offsets and the thread pool the kernels share."""
from __future__ import annotations

from concurrent.futures import ThreadPoolExecutor

import numpy as np
from threadpoolctl import threadpool_limits


def _offsets(lengths: np.ndarray) -> np.ndarray:
    out = np.zeros(len(lengths) + 1, np.int64)
    np.cumsum(lengths, out=out[1:])
    return out


def _ragged_arange(starts: np.ndarray, lengths: np.ndarray) -> np.ndarray:
    """Concatenation of arange(s, s + n) for each (s, n), vectorised."""
    total = int(lengths.sum())
    if total == 0:
        return np.zeros(0, np.int64)
    ends = np.cumsum(lengths)
    shift = np.repeat(starts - (ends - lengths), lengths)
    return np.arange(total, dtype=np.int64) + shift


def _parallel(fn, items: list, workers: int) -> None:
    """fn(x) for every x, on `workers` threads when > 1 (NumPy and BLAS release the GIL in these loops).

    BLAS runs single-threaded meanwhile: its own threads on top of ours would oversubscribe the cores
    (OpenBLAS spin-waits; a match kernel matrix took 2.7x the time that way).
    """
    if workers <= 1 or len(items) <= 1:
        for x in items:
            fn(x)
        return
    with threadpool_limits(1), ThreadPoolExecutor(max_workers=min(workers, len(items))) as pool:
        for _ in pool.map(fn, items):
            pass
