"""The compiled inner loop of the chi-square kernel row (numba), with NumPy as the fallback.

NumPy needs one pass over memory per operation: a chi-square kernel row costs a lookup, a gather, an
add, a reciprocal and a sum over about 1.25 million (bin, support vector) entries per frame with a
large model. Fused into one loop, the same arithmetic (IEEE division in the layout's dtype; only the
order of the float sums differs, within round-off) takes about half the time. numba is optional:
without it (or with `PLACE_RECOGNITION_JIT=0`) `kernels.py` uses its NumPy formulation, which gives
the same values. Compiled code is cached on disk (numba's cache, beside the module or in the user's
cache folder), so a new process loads it instead of compiling.

The match kernel has no compiled loop: its row is one BLAS product plus maxima that NumPy already
takes in one pass each (a fused loop measured 12 % faster on those maxima, under 1 ms of a 20 ms row).
"""
from __future__ import annotations

import os

import numpy as np

AVAILABLE = False
if os.environ.get('PLACE_RECOGNITION_JIT', '1') != '0':
    try:
        from numba import njit
        AVAILABLE = True
    except ImportError:          # optional accelerator: the NumPy paths are used
        pass

# Rows of a chi-square block summed in the layout's dtype before they are added to the float64 row
# (float32 sums of at most this many terms, as in the NumPy path's chunks); a multiple of 4.
FOLD_ROWS = 128


def _compiled(function):
    """njit with numba's on-disk cache; without it where numba finds no writable cache folder (a
    read-only install and no writable home), rather than failing at import: then each process compiles
    once, about a second, when its first layout is built."""
    options = dict(nogil=True, boundscheck=False, error_model='numpy')
    try:
        return njit(cache=True, **options)(function)
    except RuntimeError:         # numba: "cannot cache function ...: no locator available"
        return njit(cache=False, **options)(function)


if AVAILABLE:
    @_compiled
    def chi2_common_row(layout_keys, slot, dense, sparse_offsets, sparse_owners, sparse_recip,
                        keys, u, one, out):  # pragma: no cover - compiled
        """out[j] += sum over bins held by the query and by laid-out histogram j of 1 / (u + 1/y).

        keys: the query's bin keys (ascending, as histograms hold them: the lookup walks forward);
        u = 1/x in the layout's dtype (inf for x = 0); `one` is 1 in that dtype, so every term is
        computed in it. Sparse entries (1/y) go to the float64 row directly; dense rows (1/y, inf
        where y = 0) are summed in the layout's dtype over at most FOLD_ROWS rows, then added to it.
        """
        n = dense.shape[1]
        n_keys = layout_keys.size
        dense_rows = np.empty(keys.size, np.int64)
        dense_u = np.empty(keys.size, u.dtype)
        n_dense = 0
        p = 0
        for i in range(keys.size):
            # Both key lists ascend: gallop forward from the last position, then bisect (cache-friendly
            # where a binary search over all the layout's keys would miss the cache at every probe).
            key = keys[i]
            if i > 0 and key < keys[i - 1]:
                p = 0                   # not ascending (never from CRFH): search from the start again
            step = 1
            while p + step < n_keys and layout_keys[p + step] <= key:
                step *= 2
            lo, hi = p, min(p + step, n_keys)
            while lo < hi:
                mid = (lo + hi) // 2
                if layout_keys[mid] < key:
                    lo = mid + 1
                else:
                    hi = mid
            p = lo
            if p >= n_keys:
                break
            if layout_keys[p] != key:
                continue
            s = slot[p]
            if s >= 0:
                dense_rows[n_dense] = s
                dense_u[n_dense] = u[i]
                n_dense += 1
            else:
                r = -1 - s
                ui = u[i]
                for t in range(sparse_offsets[r], sparse_offsets[r + 1]):
                    out[sparse_owners[t]] += one / (ui + sparse_recip[t])
        # Four rows at a time: the rows a query holds are scattered over the block, so a single stream
        # waits on memory at every row start; four streams keep more loads in flight (15-25 % faster
        # per frame once extraction has evicted the block from the cache) and a quarter of the
        # accumulator traffic.
        acc = np.zeros(n, u.dtype)
        i = 0
        while i < n_dense:
            if i + 4 <= n_dense:
                r0, r1, r2, r3 = (dense[dense_rows[i]], dense[dense_rows[i + 1]], dense[dense_rows[i + 2]],
                                  dense[dense_rows[i + 3]])
                u0, u1, u2, u3 = dense_u[i], dense_u[i + 1], dense_u[i + 2], dense_u[i + 3]
                for j in range(n):
                    acc[j] += ((one / (u0 + r0[j]) + one / (u1 + r1[j]))
                               + (one / (u2 + r2[j]) + one / (u3 + r3[j])))
                i += 4
            else:
                row, ui = dense[dense_rows[i]], dense_u[i]
                for j in range(n):
                    acc[j] += one / (ui + row[j])
                i += 1
            if i % FOLD_ROWS == 0 or i == n_dense:
                for j in range(n):
                    out[j] += acc[j]
                    acc[j] = 0.0

    def warm_up(dtype) -> None:
        """Compile (or load from numba's cache) the loop for the argument types a layout passes."""
        dtype = np.dtype(dtype)
        i64 = np.zeros(1, np.int64)
        chi2_common_row(i64, i64, np.ones((1, 2), dtype), np.array([0, 1], np.int64), np.zeros(1, np.intp),
                        np.ones(1, dtype), i64, np.ones(1, dtype), dtype.type(1.0), np.zeros(2, np.float64))
