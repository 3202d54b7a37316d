"""The SIFT cue's match kernel on packed descriptor sets (paper section III-C)."""
from __future__ import annotations

from dataclasses import dataclass
from typing import Sequence

import cv2
import numpy as np

from place_recognition.cues import match_avx2 as avx2
from place_recognition.cues import match_int16 as int16
from place_recognition.cues import match_vnni as vnni
from place_recognition.cues.banks import _offsets, _parallel, _ragged_arange

_MATCH_BLOCK_ELEMENTS = 8_000_000


_MATCH_PAIR_BLOCK = 1024       # descriptors per side of a block pair of a kernel matrix (transposes stay in cache)


_SIMILARITY_CHUNK = 32_768      # elements per chunk of exp(-gamma |a - b|^2)


_MATCH_ROW_COLUMNS = 8192      # support descriptors per product of a kernel row (cache-sized blocks)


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


def _image_blocks(bank: DescriptorBank, limit: int) -> list[tuple[object, int, int, np.ndarray]]:
    """Runs of consecutive non-empty images holding at most `limit` descriptors (at least one image each):
    (image indices: a slice when contiguous, first row, end row, image starts relative to the first row)."""
    nonempty = np.flatnonzero(bank.lengths > 0)
    starts = bank.offsets[nonempty]
    total = len(bank.descriptors)
    blocks, i = [], 0
    while i < len(nonempty):
        r0 = int(starts[i])
        j = max(int(np.searchsorted(starts, r0 + limit, side='right')), i + 1)
        r1 = int(starts[j]) if j < len(nonempty) else total
        images = nonempty[i:j]
        cols = slice(int(images[0]), int(images[-1]) + 1) if images[-1] - images[0] == j - i - 1 else images
        blocks.append((cols, r0, r1, starts[i:j] - r0))
        i = j
    return blocks


def _best_matches(a: DescriptorBank, b: DescriptorBank | None, workers: int = 1) -> tuple[np.ndarray, np.ndarray]:
    """best_ab[r, j] = max over descriptors of image j of b of a_r . b (and best_ba the other way); -inf
    where the image has no descriptors. One float32 product per pair of image blocks serves both
    directions (the transposed block, cv2.transpose, for the other one); for b = a (symmetric) only
    the upper triangle of blocks is multiplied. Block pairs run on `workers` threads."""
    symmetric = b is None
    b = a if symmetric else b
    best_ab = np.full((len(a.descriptors), len(b)), -np.inf, np.float32)
    best_ba = best_ab if symmetric else np.full((len(b.descriptors), len(a)), -np.inf, np.float32)
    limit = max(1, min(_MATCH_PAIR_BLOCK, int(np.sqrt(_MATCH_BLOCK_ELEMENTS))))
    a_blocks = _image_blocks(a, limit)
    b_blocks = a_blocks if symmetric else _image_blocks(b, limit)
    a_rows = np.ascontiguousarray(a.descriptors, np.float32)
    b_cols = np.ascontiguousarray(np.asarray(b.descriptors, np.float32).T)
    pairs = [(p, q) for p in range(len(a_blocks)) for q in range(p if symmetric else 0, len(b_blocks))]

    def block_pair(pq: tuple[int, int]) -> None:
        (a_img, r0, r1, a_starts), (b_img, s0, s1, b_starts) = a_blocks[pq[0]], b_blocks[pq[1]]
        dots = a_rows[r0:r1] @ b_cols[:, s0:s1]
        best_ab[r0:r1, b_img] = np.maximum.reduceat(dots, b_starts, axis=1)
        if not (symmetric and pq[0] == pq[1]):
            best_ba[s0:s1, a_img] = np.maximum.reduceat(cv2.transpose(dots), a_starts, axis=1)

    _parallel(block_pair, pairs, workers)
    return best_ab, best_ba


def _similarity(best: np.ndarray, gamma: float) -> np.ndarray:
    """exp(-gamma |a - b|^2) = exp(-gamma (2 - 2 a.b)) of best dot products, in float64, by row blocks."""
    out = np.empty(best.shape, np.float64)
    rows = max(1, _SIMILARITY_CHUNK // max(1, best.shape[1] if best.ndim == 2 else 1))
    for r in range(0, len(best), rows):             # cache-sized chunks: the four passes stay in L2
        block = out[r:r + rows]
        np.multiply(best[r:r + rows], 2.0, out=block, dtype=np.float64)
        np.subtract(2.0, block, out=block)
        np.multiply(block, -gamma, out=block)
        np.exp(block, out=block)
    return out


def _pooled_similarity(best: np.ndarray, offsets: np.ndarray, gamma: float, workers: int = 1) -> np.ndarray:
    """(n_images, columns): mean over each image's rows of exp(-gamma (2 - 2 best)), 0 for an empty image.

    Works through image-aligned, cache-sized chunks (the similarity matrix is never materialised whole).
    """
    lengths = np.diff(offsets)
    out = np.zeros((len(lengths), best.shape[1]), np.float64)
    nonempty = np.flatnonzero(lengths > 0)
    starts = offsets[nonempty]
    per_chunk = max(1, _SIMILARITY_CHUNK // max(1, best.shape[1]))
    chunks, i = [], 0
    while i < len(nonempty):
        j = max(int(np.searchsorted(starts, starts[i] + per_chunk, side='right')), i + 1)
        chunks.append((i, j))
        i = j

    def chunk(ij: tuple[int, int]) -> None:
        i, j = ij
        r0, r1 = starts[i], offsets[nonempty[j - 1] + 1]
        sums = np.add.reduceat(_similarity(best[r0:r1], gamma), starts[i:j] - r0, axis=0)
        out[nonempty[i:j]] = sums / lengths[nonempty[i:j], None]

    _parallel(chunk, chunks, workers)
    return out


def exact_kernel() -> str | None:
    """The integer product a new `MatchLayout` uses on this machine: 'avx512-vnni', 'avx2-byte-chunks',
    'int16-pairs' or None (the float32 product)."""
    if vnni.AVAILABLE:
        return 'avx512-vnni'
    if avx2.AVAILABLE:
        return 'avx2-byte-chunks'
    if int16.AVAILABLE:
        return 'int16-pairs'
    return None


def exact_tiles(bank: DescriptorBank) -> 'vnni.MatchTiles | avx2.ChunkTiles | int16.PairTiles | None':
    """The bank's tiles for this machine's integer product, or None (no such product here, descriptors
    that are not OpenCV SIFT's, or an empty bank)."""
    kind = exact_kernel()
    if kind == 'avx512-vnni':
        return vnni.MatchTiles.from_bank(bank.descriptors, bank.offsets)
    if kind == 'avx2-byte-chunks':
        return avx2.ChunkTiles.from_bank(bank.descriptors, bank.offsets)
    if kind == 'int16-pairs':
        return int16.PairTiles.from_bank(bank.descriptors, bank.offsets)
    return None


class MatchLayout:
    """The descriptor sets of a bank laid out for match-kernel rows of query sets against all of them.

    One query set A costs one float32 matrix product A B^T against all support descriptors (in blocks
    of whole images, bounded memory), a segmented max along the support descriptors (best match of each
    query descriptor in each image) and a max along the query descriptors (best match of each support
    descriptor in A): both halves of K = (Khat(A, B) + Khat(B, A)) / 2 come from the same product.
    """

    def __init__(self, bank: DescriptorBank):
        self.size = len(bank)
        # Descriptors as columns: (d, total) C-ordered makes A B^T a plain product of C-ordered blocks,
        # about 20 % faster in OpenBLAS than the transposed row layout.
        self.columns = np.ascontiguousarray(np.asarray(bank.descriptors, np.float32).T)
        self.offsets = bank.offsets
        self.nonempty = np.flatnonzero(bank.lengths > 0)
        self.starts = bank.offsets[self.nonempty]
        self.lengths = bank.lengths[self.nonempty].astype(np.float64)
        # Integer tiles for the exact product where the descriptors are OpenCV SIFT's: 8-bit with AVX-512
        # VNNI (match_vnni.py), bytes in 16-bit chunks with AVX2 (match_avx2.py), 16-bit pairs with NEON
        # (match_int16.py); otherwise (or for a frame whose descriptors are not SIFT's) the float32 product.
        self.tiles = exact_tiles(bank)

    def kernel_row(self, query: np.ndarray, gamma: float) -> np.ndarray:
        """K(query, B_j) for every set j of the bank (0 where either set is empty), float64."""
        out = np.zeros(self.size, np.float64)
        a = np.asarray(query, np.float32)
        if len(a) == 0 or len(self.nonempty) == 0:
            return out
        best = self.tiles.best_matches(a) if self.tiles is not None else None
        if best is not None:
            best_ab, best_ba = best
        else:
            best_ab, best_ba = self._best_matches_float32(a)
        khat_ab = _similarity(best_ab, gamma).mean(axis=0)
        khat_ba = np.add.reduceat(_similarity(best_ba, gamma), self.starts) / self.lengths
        out[self.nonempty] = 0.5 * (khat_ab + khat_ba)
        return out

    def _best_matches_float32(self, a: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Best dot product of each query row with each non-empty image, and of each support row with
        the query rows, from float32 products in blocks of whole images."""
        total = self.columns.shape[1]
        best_ab = np.empty((len(a), len(self.nonempty)), np.float32)
        best_ba = np.empty(total, np.float32)
        per_block = max(1, min(_MATCH_ROW_COLUMNS, _MATCH_BLOCK_ELEMENTS // len(a)))
        # Blocks of whole non-empty images holding at most per_block descriptors (at least one image).
        i = 0
        while i < len(self.nonempty):
            r0 = self.starts[i]
            j = max(int(np.searchsorted(self.starts, r0 + per_block, side='right')), i + 1)
            r1 = self.starts[j] if j < len(self.nonempty) else total
            dots = a @ self.columns[:, r0:r1]
            best_ab[:, i:j] = np.maximum.reduceat(dots, self.starts[i:j] - r0, axis=1)
            np.max(dots, axis=0, out=best_ba[r0:r1])
            i = j
        return best_ab, best_ba

    def kernel(self, queries: DescriptorBank, gamma: float) -> np.ndarray:
        """(len(queries), len(bank)) match kernel."""
        out = np.zeros((len(queries), self.size), np.float64)
        for i in range(len(queries)):
            out[i] = self.kernel_row(queries[i], gamma)
        return out


@dataclass
class MatchSimilarities:
    """Gamma-free part of the match kernel between banks a and b: best dot products both ways."""

    best_ab: np.ndarray         # (total_a, len(b)): for each descriptor of a, best dot with each image of b
    best_ba: np.ndarray         # (total_b, len(a))
    offsets_a: np.ndarray       # image offsets of the rows of best_ab
    offsets_b: np.ndarray
    workers: int = 1

    @classmethod
    def compute(cls, a: DescriptorBank, b: DescriptorBank | None = None, workers: int = 1) -> 'MatchSimilarities':
        best_ab, best_ba = _best_matches(a, b, workers)
        return cls(best_ab, best_ba, a.offsets, (a if b is None else b).offsets, workers)

    @property
    def shape(self) -> tuple[int, int]:
        return len(self.offsets_a) - 1, len(self.offsets_b) - 1

    def kernel(self, gamma: float) -> np.ndarray:
        """K(A_i, B_j) = (Khat(A_i, B_j) + Khat(B_j, A_i)) / 2 with Khat a mean of best-match similarities."""
        khat_ab = _pooled_similarity(self.best_ab, self.offsets_a, gamma, self.workers)     # (n_a, n_b)
        if self.best_ba is self.best_ab:                   # symmetric: Khat(B, A) is Khat(A, B) transposed
            return 0.5 * (khat_ab + khat_ab.T)
        khat_ba = _pooled_similarity(self.best_ba, self.offsets_b, gamma, self.workers)     # (n_b, n_a)
        return 0.5 * (khat_ab + khat_ba.T)

    def gamma_grid(self) -> list[float]:
        return [0.5, 1.0, 2.0, 4.0, 8.0]


def match_kernel(a: DescriptorBank, b: DescriptorBank | None = None, gamma: float = 1.0) -> np.ndarray:
    """Match kernel between every descriptor set of `a` and of `b` (of `a` itself when b is None)."""
    return MatchSimilarities.compute(a, b).kernel(gamma)
