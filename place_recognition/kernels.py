"""Kernels of the two cues, computed on packed feature sets ("banks") without densifying anything.

* chi-square on sparse CRFH histograms: K = exp(-gamma * chi2), chi2(x, y) = sum_i (x_i - y_i)^2 / (x_i + y_i)
  = |x|_1 + |y|_1 - 4 * sum over common bins of x_i y_i / (x_i + y_i). Only bins both histograms hold
  are visited: the second bank is indexed by bin key once, the first bank's entries are looked up in it
  and the matching entries gathered in blocks, so the cost is the number of shared (image, bin) pairs.
* match kernel on local descriptor sets (Wallraven, Caputo, Graf 2003):
  K(A, B) = (Khat(A, B) + Khat(B, A)) / 2, Khat(A, B) = mean_a max_b exp(-gamma |a - b|^2). With unit
  descriptors |a - b|^2 = 2 - 2 a.b and exp is monotone, so max_b needs only the largest dot product:
  blocked matrix products plus a segmented max. An image with no points has kernel 0 with everything.

Both kernels are split into a gamma-free part (`Chi2Distances`, `MatchSimilarities`) and a cheap
`.kernel(gamma)`, so cross-validation over gamma reuses the expensive part.
"""
from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property
from typing import Sequence

import numpy as np
import scipy.sparse as sp

# Entries gathered per block in the chi-square lookup, and matrix elements per block of dot products:
# a few tens of MB of temporaries, whatever the data size.
_CHI2_BLOCK_ENTRIES = 4_000_000
_MATCH_BLOCK_ELEMENTS = 8_000_000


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

    def validate(self) -> str | None:
        """Why the packed arrays are inconsistent, or None."""
        if self.offsets.ndim != 1 or len(self.offsets) < 1 or self.offsets[0] != 0:
            return 'offsets must start at 0'
        if np.any(np.diff(self.offsets) < 0) or self.offsets[-1] != len(self.keys):
            return f'offsets do not cover the {len(self.keys)} entries'
        if len(self.values) != len(self.keys):
            return f'{len(self.keys)} keys but {len(self.values)} values'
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

    def common_terms(self, bank: HistogramBank) -> np.ndarray:
        """S[i, j] = sum over bins held by both bank[i] and indexed histogram j of x y / (x + y)."""
        n = len(bank)
        out = np.zeros((n, self.size), np.float64)
        if n == 0 or self.size == 0 or len(self.unique_keys) == 0:
            return out
        pos = np.searchsorted(self.unique_keys, bank.keys)
        pos_c = np.minimum(pos, len(self.unique_keys) - 1)
        hit = self.unique_keys[pos_c] == bank.keys
        matches = np.where(hit, self.counts[pos_c], 0)
        # Split the queries into blocks of bounded gathered size (whole histograms per block).
        owners = bank.owners
        cum = np.cumsum(np.bincount(owners, weights=matches, minlength=n))
        first = 0
        while first < n:
            limit = (cum[first - 1] if first else 0) + _CHI2_BLOCK_ENTRIES
            last = max(int(np.searchsorted(cum, limit, side='right')), first + 1)
            a, b = bank.offsets[first], bank.offsets[last]
            sel = np.flatnonzero(hit[a:b]) + a
            lengths = self.counts[pos_c[sel]]
            take = _ragged_arange(self.starts[pos_c[sel]], lengths)
            x = np.repeat(bank.values[sel], lengths)
            rows = np.repeat(owners[sel] - first, lengths)
            y = self.values[take]
            denom = x + y
            terms = np.divide(x * y, denom, out=np.zeros_like(denom), where=denom > 0)   # 0/0 := 0
            cells = rows * self.size + self.owners[take]
            block = np.bincount(cells, weights=terms, minlength=(last - first) * self.size)
            out[first:last] = block.reshape(last - first, self.size)
            first = last
        return out


@dataclass
class Chi2Distances:
    """Chi-square distances between two banks; `.kernel(gamma)` gives exp(-gamma * chi2)."""

    distances: np.ndarray

    @classmethod
    def compute(cls, a: HistogramBank, b: HistogramBank | None = None) -> 'Chi2Distances':
        symmetric = b is None
        b = a if symmetric else b
        common = b.index.common_terms(a)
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


# --------------------------------------------------------------------------- local descriptor sets
@dataclass
class DescriptorBank:
    """Descriptor sets packed end to end: rows offsets[i]:offsets[i+1] of `descriptors` are image i's."""

    descriptors: np.ndarray   # float32 (total, d), unit rows
    offsets: np.ndarray       # int64, len n + 1

    @classmethod
    def from_sets(cls, sets: Sequence[np.ndarray], dim: int = 128) -> 'DescriptorBank':
        lengths = np.array([len(s) for s in sets], np.int64)
        rows = [np.asarray(s, np.float32).reshape(-1, dim) for s in sets]
        desc = np.concatenate(rows) if rows else np.zeros((0, dim), np.float32)
        return cls(np.ascontiguousarray(desc, np.float32), _offsets(lengths))

    def __len__(self) -> int:
        return len(self.offsets) - 1

    def __getitem__(self, i: int) -> np.ndarray:
        return self.descriptors[self.offsets[i]:self.offsets[i + 1]]

    @property
    def lengths(self) -> np.ndarray:
        return np.diff(self.offsets)

    def subset(self, indices: Sequence[int]) -> 'DescriptorBank':
        idx = np.asarray(indices, np.int64)
        lengths = self.lengths[idx]
        take = _ragged_arange(self.offsets[idx], lengths)
        return DescriptorBank(self.descriptors[take], _offsets(lengths))

    def to_arrays(self, prefix: str) -> dict[str, np.ndarray]:
        return {f'{prefix}descriptors': self.descriptors, f'{prefix}offsets': self.offsets}

    @classmethod
    def from_arrays(cls, arrays, prefix: str) -> 'DescriptorBank':
        return cls(np.asarray(arrays[f'{prefix}descriptors'], np.float32),
                   np.asarray(arrays[f'{prefix}offsets'], np.int64))

    def validate(self, expected_dim: int = 128) -> str | None:
        """Why the packed arrays are inconsistent, or None."""
        if self.descriptors.ndim != 2 or self.descriptors.shape[1] != expected_dim:
            return f'descriptors must be a 2-D (n, {expected_dim}) array, got shape {self.descriptors.shape}'
        if self.offsets.ndim != 1 or len(self.offsets) < 1 or self.offsets[0] != 0:
            return 'offsets must start at 0'
        if np.any(np.diff(self.offsets) < 0) or self.offsets[-1] != len(self.descriptors):
            return f'offsets do not cover the {len(self.descriptors)} descriptors'
        if not np.all(np.isfinite(self.descriptors)):
            return 'descriptors must be finite'
        return None


def _segment_max_dots(a: np.ndarray, b: DescriptorBank) -> np.ndarray:
    """M[r, j] = max over descriptors of image j of b of a[r] . b_desc; -inf where image j has none."""
    n = len(b)
    out = np.full((len(a), n), -np.inf, np.float32)
    nonempty = np.flatnonzero(b.lengths > 0)
    if len(a) == 0 or len(nonempty) == 0:
        return out
    starts = b.offsets[nonempty]
    rows_per_block = max(1, _MATCH_BLOCK_ELEMENTS // max(1, len(b.descriptors)))
    bt = b.descriptors.T
    for r in range(0, len(a), rows_per_block):
        dots = a[r:r + rows_per_block] @ bt
        out[r:r + rows_per_block, nonempty] = np.maximum.reduceat(dots, starts, axis=1)
    return out


def _mean_pool(bank: DescriptorBank) -> sp.csr_matrix:
    """(n_images, total) matrix whose row i averages image i's rows (all-zero row for an empty image)."""
    lengths = bank.lengths
    total = int(lengths.sum())
    weights = np.repeat(1.0 / np.maximum(lengths, 1), lengths)
    return sp.csr_matrix((weights, np.arange(total), bank.offsets), shape=(len(bank), total))


@dataclass
class MatchSimilarities:
    """Gamma-free part of the match kernel between banks a and b: best dot products both ways."""

    best_ab: np.ndarray         # (total_a, len(b)): for each descriptor of a, best dot with each image of b
    best_ba: np.ndarray         # (total_b, len(a))
    pool_a: sp.csr_matrix
    pool_b: sp.csr_matrix

    @classmethod
    def compute(cls, a: DescriptorBank, b: DescriptorBank | None = None) -> 'MatchSimilarities':
        symmetric = b is None
        b = a if symmetric else b
        best_ab = _segment_max_dots(a.descriptors, b)
        best_ba = best_ab if symmetric else _segment_max_dots(b.descriptors, a)
        return cls(best_ab, best_ba, _mean_pool(a), _mean_pool(b))

    @property
    def shape(self) -> tuple[int, int]:
        return self.pool_a.shape[0], self.pool_b.shape[0]

    def kernel(self, gamma: float) -> np.ndarray:
        """K(A_i, B_j) = (Khat(A_i, B_j) + Khat(B_j, A_i)) / 2 with Khat a mean of best-match similarities."""
        sim_ab = np.exp(-gamma * (2.0 - 2.0 * self.best_ab.astype(np.float64)))
        sim_ba = sim_ab if self.best_ba is self.best_ab else np.exp(-gamma * (2.0 - 2.0 * self.best_ba.astype(np.float64)))
        khat_ab = np.asarray(self.pool_a @ sim_ab)           # (n_a, n_b)
        khat_ba = np.asarray(self.pool_b @ sim_ba)           # (n_b, n_a)
        return 0.5 * (khat_ab + khat_ba.T)

    def gamma_grid(self) -> list[float]:
        return [0.5, 1.0, 2.0, 4.0, 8.0]


def match_kernel(a: DescriptorBank, b: DescriptorBank | None = None, gamma: float = 1.0) -> np.ndarray:
    """Match kernel between every descriptor set of `a` and of `b` (of `a` itself when b is None)."""
    return MatchSimilarities.compute(a, b).kernel(gamma)
