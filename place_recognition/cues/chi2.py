"""Kernels of the two cues, computed on packed feature sets ("banks") without densifying anything.

* chi-square on sparse CRFH histograms: K = exp(-gamma * chi2), chi2(x, y) = sum_i (x_i - y_i)^2 / (x_i + y_i)
  = |x|_1 + |y|_1 - 4 * sum over common bins of x_i y_i / (x_i + y_i). Only bins both histograms hold
  are visited: the second bank is indexed by bin key once, the first bank's entries are looked up in it
  and the matching entries gathered in blocks, so the cost is the number of shared (image, bin) pairs.
  Training kernels use `Chi2Layout` in float64; a frame's classification row uses `Chi2CountLayout`,
  the support histograms' frequent bins as 8-bit pixel counts.
* match kernel on local descriptor sets (Wallraven, Caputo, Graf 2003):
  K(A, B) = (Khat(A, B) + Khat(B, A)) / 2, Khat(A, B) = mean_a max_b exp(-gamma |a - b|^2). With unit
  descriptors |a - b|^2 = 2 - 2 a.b and exp is monotone, so max_b needs only the largest dot product:
  blocked matrix products plus a segmented max. An image with no points has kernel 0 with everything.

Both kernels are split into a gamma-free part (`Chi2Distances`, `MatchSimilarities`) and a cheap
`.kernel(gamma)`, so cross-validation over gamma reuses the expensive part."""
from __future__ import annotations

import threading
from dataclasses import dataclass
from functools import cached_property
from typing import Sequence

import numpy as np

from place_recognition.cues import chi2_jit, compiled
from place_recognition.cues.banks import _offsets, _parallel, _ragged_arange

# Elements per chunk of the dense chi-square block (fits in the L2 cache), the memory bound of the dense
# block, and matrix elements per block of dot products: bounded temporaries whatever the data size.
_CHI2_CHUNK_ELEMENTS = 131_072


_CHI2_DENSE_BYTES = 256 << 20


# --------------------------------------------------------------------------- sparse histograms
@dataclass
class HistogramBank:
    """Sparse histograms packed end to end: entries offsets[i]:offsets[i+1] belong to histogram i."""

    keys: np.ndarray      # int64, ascending within each histogram
    values: np.ndarray    # float64
    offsets: np.ndarray   # int64, len n + 1

    @classmethod
    def from_histograms(cls, histograms: Sequence) -> 'HistogramBank':
        """From objects with `.keys` and `.values` (e.g. `cues.crfh.Histogram`) or (keys, values) pairs."""
        pairs = [(h.keys, h.values) if hasattr(h, 'keys') else h for h in histograms]
        lengths = np.array([len(k) for k, _ in pairs], np.int64)
        keys = np.concatenate([np.asarray(k, np.int64) for k, _ in pairs]) if pairs else np.zeros(0, np.int64)
        values = (np.concatenate([np.asarray(v, np.float64) for _, v in pairs]) if pairs
                  else np.zeros(0, np.float64))
        return cls(keys, values, _offsets(lengths))

    def __len__(self) -> int:
        return len(self.offsets) - 1

    def __getitem__(self, i: int) -> tuple[np.ndarray, np.ndarray]:
        a, b = self.offsets[i], self.offsets[i + 1]
        return self.keys[a:b], self.values[a:b]

    @property
    def lengths(self) -> np.ndarray:
        return np.diff(self.offsets)

    @property
    def owners(self) -> np.ndarray:
        """Histogram index of every entry."""
        return np.repeat(np.arange(len(self), dtype=np.int64), self.lengths)

    def masses(self) -> np.ndarray:
        """L1 mass of every histogram (1 for normalised CRFH)."""
        return np.bincount(self.owners, weights=self.values, minlength=len(self))

    def subset(self, indices: Sequence[int]) -> 'HistogramBank':
        idx = np.asarray(indices, np.int64)
        starts, lengths = self.offsets[idx], self.lengths[idx]
        take = _ragged_arange(starts, lengths)
        return HistogramBank(self.keys[take], self.values[take], _offsets(lengths))

    def to_arrays(self, prefix: str) -> dict[str, np.ndarray]:
        return {f'{prefix}keys': self.keys, f'{prefix}values': self.values, f'{prefix}offsets': self.offsets}

    @classmethod
    def from_arrays(cls, arrays, prefix: str) -> 'HistogramBank':
        return cls(np.asarray(arrays[f'{prefix}keys'], np.int64), np.asarray(arrays[f'{prefix}values'], np.float64),
                   np.asarray(arrays[f'{prefix}offsets'], np.int64))

    @cached_property
    def index(self) -> 'BinIndex':
        """Entries sorted by bin key, built once per bank (banks are treated as immutable)."""
        return BinIndex(self)

    @cached_property
    def chi2_layout(self) -> 'Chi2Layout':
        """The bank laid out by bin in float64 (training and reference kernels), built once per bank."""
        return Chi2Layout(self, np.float64)

    def validate(self) -> str | None:
        """Why the packed arrays are inconsistent, or None."""
        if self.offsets.ndim != 1 or len(self.offsets) < 1 or self.offsets[0] != 0:
            return 'offsets must start at 0'
        if np.any(np.diff(self.offsets) < 0) or self.offsets[-1] != len(self.keys):
            return f'offsets do not cover the {len(self.keys)} entries'
        if len(self.values) != len(self.keys):
            return f'{len(self.keys)} keys but {len(self.values)} values'
        # keys strictly ascending within each histogram (the bin index and the layouts rely on it):
        # every step between neighbouring entries rises, except where a new histogram starts
        rising = np.diff(self.keys) > 0
        rising[self.offsets[1:-1][(self.offsets[1:-1] > 0) & (self.offsets[1:-1] < len(self.keys))] - 1] = True
        if not rising.all():
            i = int(np.searchsorted(self.offsets, np.argmin(rising) + 1, side='right')) - 1
            return f'keys of histogram {i} are not strictly ascending'
        if not np.all(np.isfinite(self.values)) or np.any(self.values < 0):
            return 'histogram values must be finite and non-negative'
        return None


class BinIndex:
    """A bank's entries sorted by bin key: for each distinct key, the (histogram, value) pairs holding it."""

    def __init__(self, bank: HistogramBank):
        order = np.argsort(bank.keys, kind='stable')
        sorted_keys = bank.keys[order]
        self.unique_keys, self.starts, self.counts = np.unique(sorted_keys, return_index=True, return_counts=True)
        self.owners = bank.owners[order]
        self.values = bank.values[order]
        self.size = len(bank)


class _Scratch(threading.local):
    """Per-thread scratch buffer of a layout (fresh large temporaries per frame cost page faults)."""

    def __init__(self) -> None:
        self.buffer: np.ndarray | None = None

    def get(self, size: int, dtype) -> np.ndarray:
        if self.buffer is None or self.buffer.size < size or self.buffer.dtype != dtype:
            self.buffer = np.empty(size, dtype)
        return self.buffer[:size]


class _Chi2Rows:
    """What a chi-square layout derives from its `common_row`: whole matrices of common terms, distances
    and kernel values against many query histograms."""

    size: int
    masses: np.ndarray

    def common_row(self, keys: np.ndarray, values: np.ndarray, out: np.ndarray) -> np.ndarray:
        raise NotImplementedError

    def common_terms(self, bank: HistogramBank, workers: int = 1) -> np.ndarray:
        """S[i, j] = sum over bins held by both bank[i] and laid-out histogram j of x y / (x + y)."""
        out = np.zeros((len(bank), self.size), np.float64)

        def rows(chunk: range) -> None:
            for i in chunk:
                a, b = bank.offsets[i], bank.offsets[i + 1]
                self.common_row(bank.keys[a:b], bank.values[a:b], out[i])

        step = 16
        _parallel(rows, [range(i, min(i + step, len(bank))) for i in range(0, len(bank), step)], workers)
        return out

    def distances(self, bank: HistogramBank, workers: int = 1) -> np.ndarray:
        """chi2 between every histogram of `bank` (rows) and the laid-out histograms (columns)."""
        d = bank.masses()[:, None] + self.masses[None, :] - 4.0 * self.common_terms(bank, workers)
        np.maximum(d, 0.0, out=d)      # round-off only; chi2 >= 0
        return d

    def kernel(self, bank: HistogramBank, gamma: float) -> np.ndarray:
        """exp(-gamma * chi2) between every histogram of `bank` (rows) and the laid-out histograms."""
        return np.exp(-gamma * self.distances(bank))

    def kernel_row(self, histogram, gamma: float) -> np.ndarray:
        """exp(-gamma * chi2) of one histogram (`.keys`/`.values`, or a (keys, values) pair) against the
        laid-out histograms: `kernel` without packing a bank, for a robot's one frame at a time."""
        keys, values = (histogram.keys, histogram.values) if hasattr(histogram, 'keys') else histogram
        values = np.asarray(values, np.float64)
        row = self.common_row(np.asarray(keys, np.int64), values, np.empty(self.size, np.float64))
        d = (float(values.sum()) + self.masses) - 4.0 * row
        np.maximum(d, 0.0, out=d)
        d *= -gamma
        return np.exp(d, out=d)


class Chi2Layout(_Chi2Rows):
    """The histograms of a bank laid out by bin, for chi-square rows of many query histograms against them.

    With u = 1/x and r = 1/y the common term is x y / (x + y) = 1 / (u + r) (0 when either value is 0,
    since then u or r is infinite), so a query row needs, for each bin the query holds, one add and one
    reciprocal per histogram holding the bin, then a sum. Bins held by at least `dense_share` of the
    histograms (the bins of the frequent near-zero responses: about 3/4 of all shared (bin, histogram)
    pairs on CRFH) form a dense (bins x histograms) block of r, infinite where a histogram lacks the bin;
    a query gathers the rows of the bins it holds and reduces them with vectorised arithmetic and one
    matrix-vector product (BLAS). The other bins stay sparse, by bin, and are gathered entry by entry.
    Nothing is ever densified over the 28^6 possible bins: the dense block has one row per frequent bin.

    `dtype` float32 (classification: half the memory traffic) or float64 (training kernels: the same
    values as the pairwise formula up to float64 round-off).
    """

    def __init__(self, bank: HistogramBank, dtype=np.float64, dense_share: float = 0.1,
                 max_dense_bytes: int | None = None):
        index = bank.index
        self.dtype = np.dtype(dtype)
        self.size = n = len(bank)
        self.keys = index.unique_keys
        self.masses = bank.masses()
        counts = index.counts
        dense = counts >= max(1, int(np.ceil(dense_share * n)))
        limit = _CHI2_DENSE_BYTES if max_dense_bytes is None else max_dense_bytes
        max_rows = limit // max(1, n * self.dtype.itemsize)
        if int(dense.sum()) > max_rows:       # keep the most widely held bins within the memory bound
            keep = np.argsort(-counts, kind='stable')[:max_rows]
            dense = np.zeros_like(dense)
            dense[keep] = True
        n_dense = int(dense.sum())
        # slot >= 0: row of the dense block; slot < 0: -1 - row of the sparse part.
        self.slot = np.where(dense, np.cumsum(dense) - 1, -np.cumsum(~dense)).astype(np.int64)
        with np.errstate(divide='ignore'):
            recip = 1.0 / index.values
        take = _ragged_arange(index.starts[dense], counts[dense])
        self.dense = np.full((n_dense, n), np.inf, self.dtype)
        self.dense[np.repeat(np.arange(n_dense), counts[dense]), index.owners[take]] = recip[take]
        take = _ragged_arange(index.starts[~dense], counts[~dense])
        self.sparse_offsets = _offsets(counts[~dense])
        self.sparse_owners = index.owners[take].astype(np.intp)
        self.sparse_recip = recip[take].astype(self.dtype)
        self.chunk_rows = max(8, _CHI2_CHUNK_ELEMENTS // max(1, n))
        self._ones = np.ones(self.chunk_rows, self.dtype)
        self._scratch = _Scratch()
        if compiled.AVAILABLE:
            chi2_jit.warm_up(self.dtype)      # compiled now, not on a node's first frame

    def __getstate__(self):
        state = self.__dict__.copy()
        del state['_scratch']
        return state

    def __setstate__(self, state):
        self.__dict__.update(state)
        self._scratch = _Scratch()

    def common_row(self, keys: np.ndarray, values: np.ndarray, out: np.ndarray) -> np.ndarray:
        """out[j] = sum over bins held by the query and by histogram j of x y / (x + y) (float64)."""
        out[:] = 0.0
        if len(keys) == 0 or len(self.keys) == 0 or self.size == 0:
            return out
        if compiled.AVAILABLE:
            with np.errstate(divide='ignore'):
                u = (1.0 / np.asarray(values, np.float64)).astype(self.dtype)
            chi2_jit.chi2_common_row(self.keys, self.slot, self.dense, self.sparse_offsets, self.sparse_owners,
                                self.sparse_recip, np.asarray(keys, np.int64), u, self.dtype.type(1.0), out)
            return out
        pos = np.searchsorted(self.keys, keys)
        np.minimum(pos, len(self.keys) - 1, out=pos)
        hit = self.keys[pos] == keys
        slot = self.slot[pos[hit]]
        with np.errstate(divide='ignore'):
            u = (1.0 / values[hit]).astype(self.dtype)
        is_dense = slot >= 0
        rows, ud = slot[is_dense], u[is_dense]
        step, n = self.chunk_rows, self.size
        buffer = self._scratch.get(step * n, self.dtype)
        for a in range(0, len(rows), step):
            k = min(step, len(rows) - a)
            block = buffer[:k * n].reshape(k, n)
            np.take(self.dense, rows[a:a + k], axis=0, out=block, mode='clip')   # indices are valid
            np.add(block, ud[a:a + k, None], out=block)
            np.reciprocal(block, out=block)
            out += self._ones[:k] @ block
        if not is_dense.all():
            srows, us = -1 - slot[~is_dense], u[~is_dense]
            starts = self.sparse_offsets[srows]
            lengths = self.sparse_offsets[srows + 1] - starts
            take = _ragged_arange(starts, lengths)
            terms = self.sparse_recip[take] + np.repeat(us, lengths)
            np.reciprocal(terms, out=terms)
            out += np.bincount(self.sparse_owners[take], weights=terms, minlength=n)
        return out


def histogram_totals(bank: HistogramBank, max_smallest_count: int = 8) -> np.ndarray:
    """For each histogram a total N such that every value is exactly (in float64) an integer count / N, as
    CRFH's count / n_pixels are; NaN where there is none (values that are not counts) or it is empty.

    The smallest count m is tried from 1 (it is 1 in almost every CRFH histogram) up to
    `max_smallest_count`: N = m / smallest value, then each value must equal rint(value N) / N bit for bit.
    """
    n = len(bank)
    totals = np.full(n, np.nan)
    lengths = bank.lengths
    positive = np.where(bank.values > 0, bank.values, np.inf)
    has = np.flatnonzero(lengths > 0)
    if len(has) == 0:
        return totals
    smallest = np.full(n, np.inf)
    smallest[has] = np.minimum.reduceat(positive, bank.offsets[has])
    owners = bank.owners
    for m in range(1, max_smallest_count + 1):
        open_ = np.isnan(totals) & np.isfinite(smallest)
        if not open_.any():
            break
        candidate = np.rint(m / smallest)
        with np.errstate(invalid='ignore', divide='ignore'):
            per_entry = candidate[owners]
            ok = np.rint(bank.values * per_entry) / per_entry == bank.values
        bad = np.bincount(owners[~ok], minlength=n) > 0
        found = open_ & ~bad & (candidate >= 1) & np.isfinite(candidate)
        totals[found] = candidate[found]
    return totals


class Chi2CountLayout(_Chi2Rows):
    """The classification layout of histograms of pixel counts (CRFH): the frequent bins as 8-bit counts.

    A CRFH value is y = b / N_j (b pixels of the N_j counted in histogram j), so with u = 1/x the common
    term is x y / (x + y) = b / (b u + N_j): the dense block stores b in one byte per (bin, histogram), a
    quarter of float32's memory traffic, and N_j once per histogram (`histogram_totals`). Entries that do
    not fit (b > 255, or a histogram whose values are not counts) and the bins held by fewer than
    `dense_share` of the histograms stay sparse: (histogram, 1/y) by bin as in `Chi2Layout`. Bins are
    found through a hash table of one record per bin (`chi2_jit.key_table`).

    The compiled row (`chi2_jit.chi2_count_row`) computes the dense terms in float32 and sums at most FOLD_ROWS
    of them before adding to the float64 row; where the CPU has AVX-512 the reciprocal is an estimate
    refined by one Newton step (a few float32 ulps). The values match `Chi2Layout`'s float32 ones within
    round-off. `kernel_row` does a whole frame's kernel row in one compiled call. Needs numba
    (`compiled.AVAILABLE`); `CRFHCue.support_layout` falls back to `Chi2Layout` without it.
    """

    def __init__(self, bank: HistogramBank, dense_share: float = 0.05, max_dense_bytes: int | None = None):
        index = bank.index
        self.size = n = len(bank)
        self.keys = index.unique_keys
        self.masses = bank.masses()
        columns = -(-n // chi2_jit.COUNT_LINE) * chi2_jit.COUNT_LINE    # whole cache lines; padding columns are zero
        totals = histogram_totals(bank)
        key_of = np.repeat(np.arange(len(self.keys), dtype=np.int64), index.counts)
        owners, values = index.owners, index.values
        held = values >= 1.0 / chi2_jit.COUNT_HUGE             # zeros (and y < 1e-30) add nothing: dropped
        with np.errstate(invalid='ignore'):
            counts = np.rint(values * totals[owners])     # NaN where the histogram has no total
            fits = held & (counts >= 1) & (counts <= 255)
        dense_key = index.counts >= max(1, int(np.ceil(dense_share * n)))
        limit = _CHI2_DENSE_BYTES if max_dense_bytes is None else max_dense_bytes
        max_rows = max(0, limit // columns - 1) if n else 0
        if int(dense_key.sum()) > max_rows:               # keep the most widely held bins within the bound
            keep = np.argsort(-index.counts, kind='stable')[:max_rows]
            dense_key = np.zeros_like(dense_key)
            dense_key[keep] = True
        n_dense = int(dense_key.sum())
        dense_row = np.where(dense_key, np.cumsum(dense_key) - 1, -1).astype(np.int64)
        in_block = fits & dense_key[key_of]
        # The last row is all zeros: the compiled loop pads the query's rows with it.
        self.block = np.zeros((n_dense + 1, columns), np.uint8)
        self.block[dense_row[key_of[in_block]], owners[in_block]] = counts[in_block]
        self.totals = np.ones(columns, np.float32)
        has_total = np.isfinite(totals)
        self.totals[:n][has_total] = totals[has_total]
        sparse = held & ~in_block                         # index order: by key, so ranges per key
        self.sparse_offsets = _offsets(np.bincount(key_of[sparse], minlength=len(self.keys)))
        self.sparse_owners = owners[sparse].astype(np.int32)
        self.sparse_recip = (1.0 / values[sparse]).astype(np.float32)          # <= 1e30: finite
        bits = max(1, int(np.ceil(np.log2(1.25 * max(1, len(self.keys))))))   # at most 80 % full
        small = (len(self.keys) == 0 or (self.keys.min() >= 0 and self.keys.max() < 2 ** 31)) \
            and self.sparse_offsets[-1] < 2 ** 31 and n_dense < 2 ** 31
        self.table = np.empty((1 << bits, 4), np.int32 if small else np.int64)    # int32: half the misses
        chi2_jit.key_table(self.keys, dense_row, self.sparse_offsets, self.table)
        self._choose_loops()
        chi2_jit.warm_up_counts(self._row, self._kernel_row)       # compiled now, not on a node's first frame

    def _choose_loops(self) -> None:
        if compiled.AVX512:
            self._row, self._kernel_row = chi2_jit.chi2_count_row_avx512, chi2_jit.chi2_count_kernel_row_avx512
        elif compiled.AVX2:
            self._row, self._kernel_row = chi2_jit.chi2_count_row_avx2, chi2_jit.chi2_count_kernel_row_avx2
        else:
            self._row, self._kernel_row = chi2_jit.chi2_count_row, chi2_jit.chi2_count_kernel_row

    def __getstate__(self):
        state = self.__dict__.copy()
        del state['_row'], state['_kernel_row']      # compiled functions are not pickled: chosen on load
        return state

    def __setstate__(self, state):
        self.__dict__.update(state)
        self._choose_loops()

    def kernel_row(self, histogram, gamma: float) -> np.ndarray:
        """exp(-gamma * chi2) of one histogram against the laid-out ones, in one compiled call."""
        if hasattr(histogram, 'counts') and hasattr(histogram, 'n_pixels'):    # cues.crfh.Histogram
            keys, values, divisor = histogram.keys, histogram.counts, float(histogram.n_pixels)
        else:
            keys, values = (histogram.keys, histogram.values) if hasattr(histogram, 'keys') else histogram
            values, divisor = np.asarray(values, np.float64), 1.0
        if len(keys) == 0 or len(self.keys) == 0 or self.size == 0:
            return super().kernel_row((keys, np.asarray(values) / divisor), gamma)
        out = np.empty(self.size, np.float64)
        self._kernel_row(self.table, self.sparse_owners, self.sparse_recip, self.block, self.totals, self.masses,
                         np.asarray(keys, np.int64), values, divisor, float(gamma), out)
        return out

    def common_row(self, keys: np.ndarray, values: np.ndarray, out: np.ndarray) -> np.ndarray:
        """out[j] = sum over bins held by the query and by histogram j of x y / (x + y) (float64)."""
        out[:] = 0.0
        if len(keys) == 0 or len(self.keys) == 0 or self.size == 0:
            return out
        with np.errstate(divide='ignore', over='ignore'):      # x = 0 or x < 1e-38: u = inf, skipped
            u = (1.0 / np.asarray(values, np.float64)).astype(np.float32)
        self._row(self.table, self.sparse_owners, self.sparse_recip, self.block, self.totals,
                  np.asarray(keys, np.int64), u, out)
        return out


@dataclass
class Chi2Distances:
    """Chi-square distances between two banks; `.kernel(gamma)` gives exp(-gamma * chi2)."""

    distances: np.ndarray

    @classmethod
    def compute(cls, a: HistogramBank, b: HistogramBank | None = None, workers: int = 1) -> 'Chi2Distances':
        symmetric = b is None
        b = a if symmetric else b
        common = b.chi2_layout.common_terms(a, workers)
        if symmetric:
            common = (common + common.T) / 2
        d = a.masses()[:, None] + b.masses()[None, :] - 4.0 * common
        np.maximum(d, 0.0, out=d)      # round-off only; chi2 >= 0
        if symmetric:
            np.fill_diagonal(d, 0.0)
        return cls(d)

    @property
    def shape(self) -> tuple[int, int]:
        return self.distances.shape

    def kernel(self, gamma: float) -> np.ndarray:
        return np.exp(-gamma * self.distances)

    def gamma_grid(self) -> list[float]:
        """Candidate gammas around 1 / mean distance (the usual chi-square heuristic)."""
        off = self.distances[~np.eye(*self.shape, dtype=bool)] if self.shape[0] == self.shape[1] else self.distances
        scale = float(np.mean(off)) if off.size and np.mean(off) > 0 else 1.0
        return [f / scale for f in (0.25, 0.5, 1.0, 2.0, 4.0, 8.0)]


def chi2_kernel(a: HistogramBank, b: HistogramBank | None = None, gamma: float = 1.0) -> np.ndarray:
    """exp(-gamma * chi2) between every histogram of `a` and of `b` (of `a` itself when b is None)."""
    return Chi2Distances.compute(a, b).kernel(gamma)
