"""Chi-square and match kernels on packed banks, checked against brute-force dense references."""
from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from place_recognition.cues import chi2, chi2_jit, match
from place_recognition.cues import compiled as accel
from place_recognition.cues import match_avx2 as avx2
from place_recognition.cues import match_int16 as int16
from place_recognition.cues import match_vnni as vnni
from place_recognition.cues.chi2 import Chi2Distances, HistogramBank, chi2_kernel
from place_recognition.cues.crfh_format import Histogram
from place_recognition.cues.match import DescriptorBank, MatchSimilarities, match_kernel


@pytest.fixture(params=['numpy', 'numba', 'numba-portable'])
def inner_loops(request, monkeypatch):
    """Runs a test on every implementation of the per-frame inner loops: NumPy, the compiled ones this CPU
    selects (the chi-square rows with their AVX-512 or AVX2 forms, the integer match product: AVX-512 VNNI,
    the AVX2 chunks or 16-bit pairs), and the portable compiled ones (IEEE-division count loop, float32
    matching)."""
    compiled = request.param != 'numpy'
    if compiled and not accel.AVAILABLE:
        pytest.skip('numba is not installed (or PLACE_RECOGNITION_JIT=0): only the NumPy loops exist')
    if request.param == 'numba-portable' and not (accel.AVX512 or accel.AVX2 or vnni.AVAILABLE or avx2.AVAILABLE
                                                  or int16.AVAILABLE):
        pytest.skip('this CPU has neither AVX-512 nor AVX2 loops: the numba case already runs the portable loops')
    monkeypatch.setattr(accel, 'AVAILABLE', compiled)
    monkeypatch.setattr(accel, 'AVX512', accel.AVX512 and request.param == 'numba')
    monkeypatch.setattr(accel, 'AVX2', accel.AVX2 and request.param == 'numba')
    monkeypatch.setattr(vnni, 'AVAILABLE', vnni.AVAILABLE and request.param == 'numba')   # 8-bit SIFT product
    monkeypatch.setattr(avx2, 'AVAILABLE', avx2.AVAILABLE and request.param == 'numba')    # AVX2 chunks
    monkeypatch.setattr(int16, 'AVAILABLE', int16.AVAILABLE and request.param == 'numba')  # 16-bit pairs
    return request.param


# --------------------------------------------------------------------------- references
def random_histograms(rng, n, pool_size=40, max_entries=25, normalise=True, empty=()):
    """n sparse histograms (keys ascending, values > 0) drawing keys from one pool of keys < 10^8."""
    pool = rng.choice(10 ** 8, pool_size, replace=False)
    out = []
    for i in range(n):
        k = 0 if i in empty else int(rng.integers(1, max_entries + 1))
        keys = np.sort(rng.choice(pool, k, replace=False)).astype(np.int64)
        values = rng.uniform(0.01, 1.0, k)
        if normalise and k:
            values = values / values.sum()
        out.append((keys, values))
    return out


def dense_chi2(hists_a, hists_b):
    """chi2(x, y) = sum_i (x_i - y_i)^2 / (x_i + y_i) over the union of the keys present (0/0 = 0)."""
    union = np.unique(np.concatenate([k for k, _ in hists_a + hists_b] + [np.zeros(0, np.int64)]))
    pos = {int(k): i for i, k in enumerate(union)}

    def densify(hists):
        m = np.zeros((len(hists), len(union)))
        for r, (keys, values) in enumerate(hists):
            for k, v in zip(keys, values):
                m[r, pos[int(k)]] += v
        return m

    xa, xb = densify(hists_a), densify(hists_b)
    out = np.zeros((len(hists_a), len(hists_b)))
    for i in range(len(hists_a)):
        for j in range(len(hists_b)):
            s = xa[i] + xb[j]
            nz = s > 0
            out[i, j] = np.sum((xa[i][nz] - xb[j][nz]) ** 2 / s[nz])
    return out


def unit_rows(rng, n, dim=128):
    x = rng.normal(size=(n, dim))
    return (x / np.linalg.norm(x, axis=1, keepdims=True)).astype(np.float32)


def random_sets(rng, n, empty=(), shared=None):
    """n unit-descriptor sets of 0..12 rows; if `shared` is given, some rows are noisy copies of its rows."""
    sets = []
    for i in range(n):
        k = 0 if i in empty else int(rng.integers(1, 13))
        rows = unit_rows(rng, k)
        if shared is not None and k and len(shared):
            take = rng.integers(0, len(shared), max(1, k // 2))
            noisy = shared[take].astype(np.float64) + 0.1 * rng.normal(size=(len(take), shared.shape[1]))
            rows[:len(take)] = (noisy / np.linalg.norm(noisy, axis=1, keepdims=True)).astype(np.float32)
        sets.append(rows)
    return sets


def dense_match(sets_a, sets_b, gamma):
    """K(A, B) = (Khat(A, B) + Khat(B, A)) / 2, Khat(A, B) = mean_a max_b exp(-gamma |a - b|^2); 0 if a set is empty."""
    out = np.zeros((len(sets_a), len(sets_b)))
    for i, a in enumerate(sets_a):
        for j, b in enumerate(sets_b):
            if len(a) == 0 or len(b) == 0:
                continue
            a64, b64 = a.astype(np.float64), b.astype(np.float64)
            d2 = ((a64[:, None, :] - b64[None, :, :]) ** 2).sum(axis=2)
            sim = np.exp(-gamma * d2)
            out[i, j] = 0.5 * (sim.max(axis=1).mean() + sim.max(axis=0).mean())
    return out


@pytest.fixture
def rng():
    return np.random.default_rng(12345)


# --------------------------------------------------------------------------- chi-square
def test_chi2_symmetric_matches_dense_reference(rng):
    hists = random_histograms(rng, 14, empty={3, 9})
    bank = HistogramBank.from_histograms(hists)
    d = Chi2Distances.compute(bank).distances
    ref = dense_chi2(hists, hists)
    assert d.shape == (14, 14)
    np.testing.assert_allclose(d, ref, rtol=1e-10, atol=1e-12)
    assert np.array_equal(d, d.T)
    assert np.all(np.diag(d) == 0)
    off = ~np.eye(14, dtype=bool)
    off[3, 9] = off[9, 3] = False                  # the two empty histograms are equal
    assert d[3, 9] == 0 and np.all(d[off] > 0)     # random histograms all differ


def test_chi2_cross_matches_dense_reference_and_symmetric_form(rng):
    hists = random_histograms(rng, 12, empty={0})
    a, b = hists[:7], hists[7:]
    d = Chi2Distances.compute(HistogramBank.from_histograms(a), HistogramBank.from_histograms(b)).distances
    assert d.shape == (7, 5)
    np.testing.assert_allclose(d, dense_chi2(a, b), rtol=1e-10, atol=1e-12)
    bank = HistogramBank.from_histograms(hists)
    np.testing.assert_allclose(Chi2Distances.compute(bank, bank).distances, Chi2Distances.compute(bank).distances,
                               rtol=1e-12, atol=1e-12)
    # swapping the banks transposes
    d_ba = Chi2Distances.compute(HistogramBank.from_histograms(b), HistogramBank.from_histograms(a)).distances
    np.testing.assert_allclose(d_ba, d.T, rtol=1e-12, atol=1e-12)


def test_chi2_unnormalised_histograms_use_masses(rng):
    hists = random_histograms(rng, 6, normalise=False)
    bank = HistogramBank.from_histograms(hists)
    np.testing.assert_allclose(bank.masses(), [v.sum() for _, v in hists])
    np.testing.assert_allclose(Chi2Distances.compute(bank).distances, dense_chi2(hists, hists), rtol=1e-10, atol=1e-12)


def test_chi2_disjoint_histograms_distance_is_sum_of_masses():
    a = [(np.array([1, 2]), np.array([0.25, 0.75]))]
    b = [(np.array([3, 10 ** 8]), np.array([0.5, 0.5]))]
    d = Chi2Distances.compute(HistogramBank.from_histograms(a), HistogramBank.from_histograms(b)).distances
    np.testing.assert_allclose(d, [[2.0]])


def test_chi2_hand_computed_pair():
    # x = {5: 0.5, 7: 0.5}, y = {5: 0.25, 9: 0.75}
    # chi2 = (0.5-0.25)^2/0.75 + 0.5 + 0.75 = 0.083333.. + 1.25 = 1.3333..
    a = [(np.array([5, 7]), np.array([0.5, 0.5]))]
    b = [(np.array([5, 9]), np.array([0.25, 0.75]))]
    d = Chi2Distances.compute(HistogramBank.from_histograms(a), HistogramBank.from_histograms(b)).distances
    np.testing.assert_allclose(d, [[0.0625 / 0.75 + 1.25]])
    np.testing.assert_allclose(chi2_kernel(HistogramBank.from_histograms(a), HistogramBank.from_histograms(b), 0.5),
                               [[np.exp(-0.5 * (0.0625 / 0.75 + 1.25))]])


def test_chi2_kernel_is_exp_of_dense_distances(rng):
    hists = random_histograms(rng, 9, empty={4})
    bank = HistogramBank.from_histograms(hists)
    ref = dense_chi2(hists, hists)
    for gamma in (0.3, 1.0, 4.0):
        np.testing.assert_allclose(chi2_kernel(bank, gamma=gamma), np.exp(-gamma * ref), rtol=1e-10, atol=1e-12)
        np.testing.assert_allclose(Chi2Distances.compute(bank).kernel(gamma), np.exp(-gamma * ref), rtol=1e-10)


def test_chi2_empty_histograms_and_empty_banks():
    full = (np.array([4, 8]), np.array([0.5, 0.5]))
    empty = (np.zeros(0, np.int64), np.zeros(0))
    bank = HistogramBank.from_histograms([full, empty, empty])
    d = Chi2Distances.compute(bank).distances
    # chi2(empty, x) = |x|_1, chi2(empty, empty) = 0
    np.testing.assert_allclose(d, [[0, 1, 1], [1, 0, 0], [1, 0, 0]])
    none = HistogramBank.from_histograms([])
    assert len(none) == 0
    assert Chi2Distances.compute(none).distances.shape == (0, 0)
    assert Chi2Distances.compute(none, bank).distances.shape == (0, 3)
    assert Chi2Distances.compute(bank, none).distances.shape == (3, 0)
    only_empty = HistogramBank.from_histograms([empty, empty])
    np.testing.assert_array_equal(Chi2Distances.compute(only_empty).distances, np.zeros((2, 2)))
    np.testing.assert_allclose(Chi2Distances.compute(only_empty, bank).distances, [[1, 0, 0], [1, 0, 0]])


@pytest.mark.parametrize('dense_share, max_dense_bytes', [(0.0, None), (0.3, None), (2.0, None), (0.0, 200)])
@pytest.mark.parametrize('chunk', [1, 7, 10 ** 6])
@pytest.mark.parametrize('dtype, tol', [(np.float64, 1e-12), (np.float32, 2e-6)])
def test_chi2_layout_dense_sparse_split_and_chunking(rng, monkeypatch, dense_share, max_dense_bytes, chunk,
                                                     dtype, tol, inner_loops):
    """Every split of the bins into dense and sparse parts, and every chunk size, gives the dense reference."""
    hists = random_histograms(rng, 15, empty={2, 11})
    monkeypatch.setattr(chi2, '_CHI2_CHUNK_ELEMENTS', chunk)
    bank = HistogramBank.from_histograms(hists[:6])
    layout = chi2.Chi2Layout(bank, dtype, dense_share=dense_share, max_dense_bytes=max_dense_bytes)
    n_dense = layout.dense.shape[0]
    if dense_share == 0.0 and max_dense_bytes is None:
        assert n_dense == len(bank.index.unique_keys)         # every bin dense
    if dense_share > 1.0:
        assert n_dense == 0                                   # every bin sparse
    if max_dense_bytes is not None:
        assert 0 < n_dense * 6 * np.dtype(dtype).itemsize <= max_dense_bytes < len(layout.keys) * 6 * 8
    queries = HistogramBank.from_histograms(hists)
    np.testing.assert_allclose(layout.distances(queries), dense_chi2(hists, hists[:6]), rtol=tol, atol=tol)
    np.testing.assert_allclose(layout.kernel(queries, 0.7), np.exp(-0.7 * dense_chi2(hists, hists[:6])),
                               rtol=tol, atol=tol)


@pytest.mark.parametrize('dtype', [np.float32, np.float64])
def test_chi2_layout_query_keys_in_any_order(rng, dtype, inner_loops):
    """The compiled lookup walks the query's keys forward; keys out of order still find their bins."""
    hists = random_histograms(rng, 9, pool_size=30)
    layout = chi2.Chi2Layout(HistogramBank.from_histograms(hists[:5]), dtype, dense_share=0.5)
    shuffled = [(k[order], v[order]) for k, v in hists for order in [rng.permutation(len(k))]]
    np.testing.assert_allclose(layout.distances(HistogramBank.from_histograms(shuffled)),
                               dense_chi2(hists, hists[:5]), rtol=2e-6, atol=2e-6)


@pytest.mark.parametrize('dtype', [np.float32, np.float64])
def test_chi2_layout_kernel_row_equals_the_packed_kernel(rng, dtype, inner_loops):
    """One frame's row (no bank packed) is the packed kernel's row, for a Histogram and for a pair."""
    hists = random_histograms(rng, 9, empty={3})
    layout = chi2.Chi2Layout(HistogramBank.from_histograms(hists[:6]), dtype, dense_share=0.3)
    packed = layout.kernel(HistogramBank.from_histograms(hists), 0.9)
    for i, (keys, values) in enumerate(hists):
        np.testing.assert_allclose(layout.kernel_row((keys, values), 0.9), packed[i], rtol=1e-12, atol=1e-12)
    h = Histogram(np.array([5, 9]), np.array([1, 3]), 4)
    np.testing.assert_allclose(layout.kernel_row(h, 0.9),
                               layout.kernel(HistogramBank.from_histograms([h]), 0.9)[0], rtol=1e-12, atol=1e-12)


@pytest.mark.filterwarnings('error::RuntimeWarning')
def test_chi2_explicit_zero_entries_are_harmless(inner_loops):
    with_zero = [(np.array([1, 5]), np.array([0.0, 1.0])), (np.array([1, 7]), np.array([0.0, 1.0]))]
    without = [(np.array([5]), np.array([1.0])), (np.array([7]), np.array([1.0]))]
    bank = HistogramBank.from_histograms(with_zero)
    assert bank.validate() is None
    np.testing.assert_allclose(Chi2Distances.compute(bank).distances,
                               Chi2Distances.compute(HistogramBank.from_histograms(without)).distances)
    for dtype in (np.float32, np.float64):      # the classification layout too (zeros in the query and the layout)
        layout = chi2.Chi2Layout(bank, dtype, dense_share=0.6)
        np.testing.assert_allclose(layout.distances(bank), [[0, 2], [2, 0]], atol=1e-6)


def test_chi2_gamma_grid_around_inverse_mean_distance(rng):
    hists = random_histograms(rng, 5)
    stats = Chi2Distances.compute(HistogramBank.from_histograms(hists))
    ref = dense_chi2(hists, hists)
    mean_off = ref[~np.eye(5, dtype=bool)].mean()
    np.testing.assert_allclose(stats.gamma_grid(), [f / mean_off for f in (0.25, 0.5, 1, 2, 4, 8)], rtol=1e-10)


# --------------------------------------------------------------------------- 8-bit count layout
@pytest.fixture(params=['avx512', 'avx2', 'portable'])
def count_loops(request, monkeypatch):
    """Runs a test on every compiled loop of the count layout this CPU runs: the AVX-512 one (reciprocal
    estimate, 16 rows per pass), the AVX2 one (the same in 8 lanes) where the CPU has AVX2 and no AVX-512,
    and the portable one (float32 division, four rows per pass)."""
    if not accel.AVAILABLE:
        pytest.skip('numba is not installed (or PLACE_RECOGNITION_JIT=0): the count layout needs it')
    if request.param == 'avx512' and not accel.AVX512:
        pytest.skip('this CPU (or numba target) has no AVX-512 (or PLACE_RECOGNITION_CRFH_ROWS=exact): '
                    'the AVX-512 count loop cannot run here')
    if request.param == 'avx2' and not accel.AVX2:
        pytest.skip('this CPU has AVX-512 or no AVX2 with FMA (or PLACE_RECOGNITION_CRFH_ROWS=exact): '
                    'the AVX2 count loop is not built here')
    monkeypatch.setattr(accel, 'AVX512', request.param == 'avx512')
    monkeypatch.setattr(accel, 'AVX2', request.param == 'avx2')
    return request.param


def count_histograms(rng, n, pool_size=60, max_entries=30, high=(), pool=None):
    """n histograms of pixel counts / their total, as CRFH's; in the histograms of `high` one count is
    above 255 (it cannot be a byte). Keys from one pool so that histograms share bins."""
    pool = rng.choice(10 ** 8, pool_size, replace=False) if pool is None else pool
    out = []
    for i in range(n):
        k = int(rng.integers(1, max_entries + 1))
        keys = np.sort(rng.choice(pool, k, replace=False)).astype(np.int64)
        counts = rng.integers(1, 12, k) * rng.choice([1, 1, 1, 5, 20], k)
        counts[0] = 1
        if i in high:
            counts[-1] = int(rng.integers(256, 4000))
        out.append((keys, counts / float(counts.sum())))
    return out


def test_histogram_totals_recover_the_counted_pixels(rng):
    hists = count_histograms(rng, 6)
    hists.append((np.array([3, 8, 9]), np.array([2.0, 4.0, 6.0]) / 12.0))      # smallest count 2: N = 6 works
    hists.append((np.zeros(0, np.int64), np.zeros(0)))                         # empty: no total
    hists.append((np.array([1, 2]), np.array([0.3, 0.7 + 1e-12])))             # not counts
    hists.append((np.array([1, 2, 4]), np.array([0.0, 0.25, 0.75])))           # an explicit zero is fine
    totals = chi2.histogram_totals(HistogramBank.from_histograms(hists))
    for (keys, values), total in zip(hists[:6], totals[:6]):
        assert total >= 1
        np.testing.assert_array_equal(np.rint(values * total) / total, values)   # bit for bit
    assert totals[6] in (6.0, 12.0)
    assert np.isnan(totals[7]) and np.isnan(totals[8])
    assert totals[9] == 4.0
    assert np.all(np.isnan(chi2.histogram_totals(HistogramBank.from_histograms(random_histograms(rng, 4)))))


@pytest.mark.parametrize('dense_share, max_dense_bytes', [(0.0, None), (0.3, None), (2.0, None), (0.0, 300)])
def test_count_layout_equals_the_dense_reference(rng, dense_share, max_dense_bytes, count_loops):
    """Every split of the bins into the byte block and the sparse part gives the dense reference: counts
    above 255 and a support histogram whose values are not counts go to the sparse part; queries may be
    counts or not."""
    support = count_histograms(rng, 11, high={2, 7})
    support.insert(4, random_histograms(rng, 1, pool_size=60)[0])        # not counts: all of it sparse
    support[4] = (np.sort(rng.choice(np.unique(np.concatenate([k for k, _ in support])), 10, replace=False)),
                  support[4][1][:10] / support[4][1][:10].sum())
    bank = HistogramBank.from_histograms(support)
    layout = chi2.Chi2CountLayout(bank, dense_share=dense_share, max_dense_bytes=max_dense_bytes)
    n_dense = layout.block.shape[0] - 1
    assert layout.block.shape[1] % chi2_jit.COUNT_LINE == 0 and not layout.block[-1].any()   # the zero row
    assert not layout.block[:, 4].any()                     # the histogram of no counts stays sparse
    if dense_share == 0.0 and max_dense_bytes is None:
        assert n_dense == len(layout.keys)
        assert len(layout.sparse_recip) == 2 + len(support[4][0])   # the two counts above 255 and row 4
    if dense_share > 1.0:
        assert n_dense == 0 and len(layout.sparse_recip) == len(bank.keys)
    if max_dense_bytes is not None:
        assert 0 < (n_dense + 1) * layout.block.shape[1] <= max_dense_bytes
    queries = count_histograms(rng, 9, high={3}) + random_histograms(rng, 3, empty={1})
    queries[-1] = (support[5][0], rng.uniform(0.01, 1, len(support[5][0])))   # every bin shared, not normalised
    ref = dense_chi2(queries, support)
    np.testing.assert_allclose(layout.distances(HistogramBank.from_histograms(queries)), ref, rtol=2e-6, atol=2e-6)
    for gamma in (0.4, 3.0):
        rows = np.array([layout.kernel_row(q, gamma) for q in queries])
        np.testing.assert_allclose(rows, np.exp(-gamma * ref), rtol=2e-6, atol=2e-6)
        np.testing.assert_allclose(layout.kernel(HistogramBank.from_histograms(queries), gamma), rows,
                                   rtol=1e-12, atol=1e-12)


@pytest.mark.filterwarnings('error::RuntimeWarning')
def test_count_layout_long_sparse_ranges(rng, count_loops):
    """Sparse bins held by many histograms: the AVX-512 loop takes their ranges 16 entries at a time
    (gather, add, scatter) and the rest one by one; a support value below 1e-30 is dropped (it adds
    less than that), leaving no infinite reciprocal."""
    support = count_histograms(rng, 80, pool_size=24, max_entries=20)
    keys, values = support[3]
    support[3] = (keys, np.concatenate([[1e-35], values[1:]]))
    bank = HistogramBank.from_histograms(support)
    layout = chi2.Chi2CountLayout(bank, dense_share=2.0)           # every bin sparse
    lengths = np.diff(layout.sparse_offsets)
    assert lengths.max() >= 32 and np.any(lengths % 16 > 0)           # whole runs of 16 and remainders
    assert np.isfinite(layout.sparse_recip).all()
    queries = count_histograms(rng, 6, max_entries=20, pool=np.unique(bank.keys))
    ref = dense_chi2(queries, support)
    np.testing.assert_allclose(layout.distances(HistogramBank.from_histograms(queries)), ref, rtol=2e-6, atol=2e-6)
    np.testing.assert_allclose([layout.kernel_row(q, 0.8) for q in queries], np.exp(-0.8 * ref), rtol=2e-6, atol=2e-6)


def test_count_layout_rows_of_histogram_objects_equal_their_values(rng, count_loops):
    """A `cues.crfh.Histogram` goes in as counts and n_pixels (its values are computed in the loop, as
    `.values` computes them), a pair as values: the same row."""
    support = count_histograms(rng, 8)
    layout = chi2.Chi2CountLayout(HistogramBank.from_histograms(support), dense_share=0.2)
    for keys, values in count_histograms(rng, 5):
        n_pixels = int(round(1 / values.min()))
        h = Histogram(keys, np.rint(values * n_pixels).astype(np.int64), n_pixels)
        np.testing.assert_array_equal(layout.kernel_row(h, 1.7), layout.kernel_row((h.keys, h.values), 1.7))
        np.testing.assert_allclose(layout.kernel_row(h, 1.7), np.exp(-1.7 * dense_chi2([(keys, values)], support)[0]),
                                   rtol=2e-6, atol=2e-6)
    empty = Histogram(np.zeros(0, np.int64), np.zeros(0, np.int64), 5)
    np.testing.assert_allclose(layout.kernel_row(empty, 0.5), np.exp(-0.5 * layout.masses))   # chi2 = |y|_1


@pytest.mark.filterwarnings('error::RuntimeWarning')
def test_count_layout_query_edge_cases(rng, count_loops):
    """Zero and denormal query values add nothing (and no infinity or NaN); keys out of order and keys the
    layout lacks are found or skipped as in the reference."""
    support = count_histograms(rng, 7)
    layout = chi2.Chi2CountLayout(HistogramBank.from_histograms(support), dense_share=0.0)
    keys = np.unique(np.concatenate([k for k, _ in support]))[:12]
    values = rng.uniform(0.05, 1.0, 12)
    values[[2, 5]] = [0.0, 1e-40]
    queries = [(keys, values),
               (keys[::-1].copy(), values[::-1].copy()),
               (np.array([-7, keys[0], 2 ** 40]), np.array([0.2, 0.5, 0.3]))]
    rows = layout.distances(HistogramBank.from_histograms(queries))
    assert np.isfinite(rows).all()
    ref = dense_chi2(queries, support)
    np.testing.assert_allclose(rows, ref, rtol=2e-6, atol=2e-6)
    np.testing.assert_allclose([layout.kernel_row(q, 2.0) for q in queries], np.exp(-2.0 * ref), rtol=2e-6, atol=2e-6)


def test_count_layout_table_width_follows_the_keys(rng, count_loops):
    """Keys of 31 bits make an int32 table (half the memory per lookup); larger or negative keys an int64
    one, with the same rows."""
    support = count_histograms(rng, 6)
    shifted = [(k * 8 - 2 ** 35, v) for k, v in support]
    narrow = chi2.Chi2CountLayout(HistogramBank.from_histograms(support))
    wide = chi2.Chi2CountLayout(HistogramBank.from_histograms(shifted))
    assert narrow.table.dtype == np.int32 and wide.table.dtype == np.int64
    queries = count_histograms(rng, 4, pool=np.unique(np.concatenate([k for k, _ in support])))
    np.testing.assert_allclose(narrow.distances(HistogramBank.from_histograms(queries)),
                               wide.distances(HistogramBank.from_histograms(
                                   [(k * 8 - 2 ** 35, v) for k, v in queries])),
                               rtol=0, atol=1e-15)


def test_count_layout_survives_pickling(rng, count_loops):
    import pickle
    support = count_histograms(rng, 6)
    layout = chi2.Chi2CountLayout(HistogramBank.from_histograms(support))
    back = pickle.loads(pickle.dumps(layout))
    q = count_histograms(rng, 1)[0]
    np.testing.assert_array_equal(back.kernel_row(q, 1.0), layout.kernel_row(q, 1.0))


def test_count_layout_is_empty_safe(count_loops):
    empty = HistogramBank.from_histograms([])
    layout = chi2.Chi2CountLayout(empty)
    assert layout.distances(HistogramBank.from_histograms([(np.array([1]), np.array([1.0]))])).shape == (1, 0)
    only_empty = chi2.Chi2CountLayout(HistogramBank.from_histograms([(np.zeros(0, np.int64), np.zeros(0))] * 2))
    np.testing.assert_allclose(only_empty.distances(HistogramBank.from_histograms([(np.array([1]), np.array([1.0]))])),
                               [[1.0, 1.0]])


# --------------------------------------------------------------------------- histogram bank
def test_histogram_bank_from_histogram_objects_and_pairs():
    h1 = Histogram(np.array([3, 10 ** 8]), np.array([1, 3]), 4)
    h2 = Histogram(np.array([3]), np.array([2]), 2)
    bank = HistogramBank.from_histograms([h1, (np.array([7, 9]), np.array([0.5, 0.5])), h2])
    assert len(bank) == 3
    np.testing.assert_array_equal(bank.offsets, [0, 2, 4, 5])
    np.testing.assert_array_equal(bank.lengths, [2, 2, 1])
    np.testing.assert_array_equal(bank.owners, [0, 0, 1, 1, 2])
    keys, values = bank[0]
    np.testing.assert_array_equal(keys, [3, 10 ** 8])
    np.testing.assert_allclose(values, [0.25, 0.75])
    np.testing.assert_allclose(bank.masses(), [1, 1, 1])
    assert bank.keys.dtype == np.int64 and bank.values.dtype == np.float64 and bank.offsets.dtype == np.int64
    assert bank.validate() is None


def test_histogram_bank_subset(rng):
    hists = random_histograms(rng, 8, empty={1, 5})
    bank = HistogramBank.from_histograms(hists)
    for idx in ([6, 1, 1, 0], [5], [], [7, 6, 5, 4, 3, 2, 1, 0], np.array([2, 3])):
        sub = bank.subset(idx)
        assert len(sub) == len(idx)
        assert sub.validate() is None
        for r, i in enumerate(idx):
            np.testing.assert_array_equal(sub[r][0], hists[i][0])
            np.testing.assert_array_equal(sub[r][1], hists[i][1])
    sub = bank.subset([6, 1, 0])
    np.testing.assert_allclose(Chi2Distances.compute(sub, bank).distances,
                               dense_chi2([hists[6], hists[1], hists[0]], hists), rtol=1e-10, atol=1e-12)


def test_histogram_bank_arrays_round_trip(rng):
    bank = HistogramBank.from_histograms(random_histograms(rng, 5, empty={2}))
    arrays = bank.to_arrays('support_')
    assert set(arrays) == {'support_keys', 'support_values', 'support_offsets'}
    back = HistogramBank.from_arrays({k: np.array(v) for k, v in arrays.items()}, 'support_')
    for name in ('keys', 'values', 'offsets'):
        np.testing.assert_array_equal(getattr(back, name), getattr(bank, name))
    np.testing.assert_array_equal(Chi2Distances.compute(back).distances, Chi2Distances.compute(bank).distances)


@pytest.mark.parametrize('mutate, fragment', [
    (lambda b: b.__setattr__('offsets', b.offsets + 1), 'start at 0'),
    (lambda b: b.__setattr__('offsets', np.array([0, 3, 1, 5])), 'cover'),
    (lambda b: b.__setattr__('offsets', np.array([0, 2, 3, 4])), 'cover'),
    (lambda b: b.__setattr__('offsets', np.array([0, 2, 3, 6])), 'cover'),
    (lambda b: b.__setattr__('offsets', np.array([0, 2, 3, 5]).reshape(2, 2)), 'start at 0'),
    (lambda b: b.__setattr__('offsets', np.zeros(0, np.int64)), 'start at 0'),
    (lambda b: b.__setattr__('values', b.values[:-1]), 'values'),
    (lambda b: b.values.__setitem__(1, -0.5), 'non-negative'),
    (lambda b: b.values.__setitem__(0, np.nan), 'finite'),
    (lambda b: b.values.__setitem__(4, np.inf), 'finite'),
    (lambda b: b.keys.__setitem__(slice(0, 2), [2, 1]), 'keys of histogram 0 are not strictly ascending'),
    (lambda b: b.keys.__setitem__(4, 1), 'keys of histogram 2 are not strictly ascending'),     # a repeat
])
def test_histogram_bank_validate_catches_inconsistencies(mutate, fragment):
    bank = HistogramBank.from_histograms([(np.array([1, 2]), np.array([0.5, 0.5])),
                                          (np.array([3]), np.array([1.0])),
                                          (np.array([1, 4]), np.array([0.5, 0.5]))])
    assert bank.validate() is None
    mutate(bank)
    problem = bank.validate()
    assert problem is not None and fragment in problem


# --------------------------------------------------------------------------- match kernel
@pytest.mark.parametrize('gamma', [0.5, 1.0, 3.0])
def test_match_kernel_symmetric_matches_dense_reference(rng, gamma):
    base = unit_rows(rng, 20)
    sets = random_sets(rng, 10, empty={4}, shared=base)
    bank = DescriptorBank.from_sets(sets)
    k = match_kernel(bank, gamma=gamma)
    np.testing.assert_allclose(k, dense_match(sets, sets, gamma), rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose(k, k.T, rtol=1e-12, atol=0)
    diag = np.diag(k)
    np.testing.assert_allclose(np.delete(diag, 4), 1.0, atol=1e-5)   # every descriptor matches itself
    assert np.all(k[4] == 0) and np.all(k[:, 4] == 0)                # no points: 0 with everything, itself too


def test_match_kernel_cross_matches_dense_reference(rng):
    base = unit_rows(rng, 15)
    sets_a = random_sets(rng, 6, empty={0}, shared=base)
    sets_b = random_sets(rng, 4, empty={2}, shared=base)
    a, b = DescriptorBank.from_sets(sets_a), DescriptorBank.from_sets(sets_b)
    for gamma in (0.5, 2.0):
        k = match_kernel(a, b, gamma)
        assert k.shape == (6, 4)
        np.testing.assert_allclose(k, dense_match(sets_a, sets_b, gamma), rtol=1e-5, atol=1e-6)
        np.testing.assert_allclose(match_kernel(b, a, gamma), k.T, rtol=1e-6, atol=1e-7)
        assert np.all(k[0] == 0) and np.all(k[:, 2] == 0)


def test_match_kernel_hand_computed():
    # A = {e0, e1}, B = {e0}: |e0 - e0|^2 = 0, |e1 - e0|^2 = 2.
    # Khat(A, B) = (1 + exp(-2 g)) / 2, Khat(B, A) = 1, K = (Khat(A,B) + Khat(B,A)) / 2.
    e = np.eye(128, dtype=np.float32)
    a, b = DescriptorBank.from_sets([e[:2]]), DescriptorBank.from_sets([e[:1]])
    g = 0.7
    expected = 0.5 * ((1 + np.exp(-2 * g)) / 2 + 1)
    np.testing.assert_allclose(match_kernel(a, b, g), [[expected]], rtol=1e-6)


def test_match_similarities_gamma_free_part_reused(rng):
    sets = random_sets(rng, 5, shared=unit_rows(rng, 10))
    other = random_sets(rng, 3)
    a, b = DescriptorBank.from_sets(sets), DescriptorBank.from_sets(other)
    stats = MatchSimilarities.compute(a, b)
    assert stats.shape == (5, 3)
    for gamma in stats.gamma_grid():
        np.testing.assert_allclose(stats.kernel(gamma), dense_match(sets, other, gamma), rtol=1e-5, atol=1e-6)
    assert MatchSimilarities.compute(a).shape == (5, 5)


def test_match_kernel_empty_sets_and_empty_banks(rng):
    sets = random_sets(rng, 3)
    full = DescriptorBank.from_sets(sets)
    none = DescriptorBank.from_sets([])
    all_empty = DescriptorBank.from_sets([np.zeros((0, 128), np.float32)] * 2)
    assert len(none) == 0 and none.descriptors.shape == (0, 128)
    assert match_kernel(none).shape == (0, 0)
    assert match_kernel(none, full).shape == (0, 3)
    assert match_kernel(full, none).shape == (3, 0)
    np.testing.assert_array_equal(match_kernel(all_empty), np.zeros((2, 2)))
    np.testing.assert_array_equal(match_kernel(all_empty, full), np.zeros((2, 3)))
    np.testing.assert_array_equal(match_kernel(full, all_empty), np.zeros((3, 2)))


@pytest.mark.parametrize('elements', [1, 7, 50])
def test_match_blocking_gives_identical_results(rng, monkeypatch, elements):
    base = unit_rows(rng, 12)
    sets = random_sets(rng, 8, empty={3}, shared=base)
    other = random_sets(rng, 5, empty={0}, shared=base)
    a, b = DescriptorBank.from_sets(sets), DescriptorBank.from_sets(other)
    sym_ref, cross_ref = match_kernel(a, gamma=1.5), match_kernel(a, b, 1.5)
    monkeypatch.setattr(match, '_MATCH_BLOCK_ELEMENTS', elements)
    sym, cross = match_kernel(a, gamma=1.5), match_kernel(a, b, 1.5)
    np.testing.assert_allclose(sym, sym_ref, rtol=1e-6, atol=1e-7)
    np.testing.assert_allclose(cross, cross_ref, rtol=1e-6, atol=1e-7)
    np.testing.assert_allclose(sym, dense_match(sets, sets, 1.5), rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose(cross, dense_match(sets, other, 1.5), rtol=1e-5, atol=1e-6)
    monkeypatch.setattr(match, '_MATCH_ROW_COLUMNS', max(1, elements // 4))   # per-frame rows in blocks
    layout = match.MatchLayout(b)
    np.testing.assert_allclose(layout.kernel(a, 1.5), dense_match(sets, other, 1.5), rtol=1e-5, atol=1e-6)


# --------------------------------------------------------------------------- descriptor bank
def test_descriptor_bank_packing_and_subset(rng):
    sets = random_sets(rng, 6, empty={2})
    bank = DescriptorBank.from_sets(sets)
    assert len(bank) == 6
    assert bank.descriptors.dtype == np.float32 and bank.descriptors.flags.c_contiguous
    np.testing.assert_array_equal(bank.lengths, [len(s) for s in sets])
    np.testing.assert_array_equal(bank.offsets, np.concatenate([[0], np.cumsum([len(s) for s in sets])]))
    for i, s in enumerate(sets):
        np.testing.assert_array_equal(bank[i], s)
    for idx in ([5, 2, 2, 0], [], [2], list(range(6))[::-1]):
        sub = bank.subset(idx)
        assert len(sub) == len(idx) and sub.validate() is None
        for r, i in enumerate(idx):
            np.testing.assert_array_equal(sub[r], sets[i])
    np.testing.assert_allclose(match_kernel(bank.subset([4, 2]), bank, 1.0),
                               dense_match([sets[4], sets[2]], sets, 1.0), rtol=1e-5, atol=1e-6)


def test_descriptor_bank_arrays_round_trip(rng):
    bank = DescriptorBank.from_sets(random_sets(rng, 4, empty={1}))
    arrays = bank.to_arrays('support_')
    assert set(arrays) == {'support_descriptors', 'support_offsets'}
    back = DescriptorBank.from_arrays({k: np.array(v) for k, v in arrays.items()}, 'support_')
    np.testing.assert_array_equal(back.descriptors, bank.descriptors)
    np.testing.assert_array_equal(back.offsets, bank.offsets)
    assert back.descriptors.dtype == np.float32 and back.offsets.dtype == np.int64
    np.testing.assert_array_equal(match_kernel(back), match_kernel(bank))


@pytest.mark.parametrize('mutate, fragment', [
    (lambda b: b.__setattr__('descriptors', b.descriptors.ravel()), '2-D'),
    (lambda b: b.__setattr__('offsets', b.offsets + 1), 'start at 0'),
    (lambda b: b.__setattr__('offsets', np.array([0, 4, 2, 6])), 'cover'),
    (lambda b: b.__setattr__('offsets', np.array([0, 2, 3, 5])), 'cover'),
    (lambda b: b.__setattr__('offsets', np.array([0, 2, 3, 7])), 'cover'),
    (lambda b: b.descriptors.__setitem__((1, 3), np.nan), 'finite'),
    (lambda b: b.descriptors.__setitem__((0, 0), np.inf), 'finite'),
])
def test_descriptor_bank_validate_catches_inconsistencies(rng, mutate, fragment):
    bank = DescriptorBank.from_sets([unit_rows(rng, 2), unit_rows(rng, 1), unit_rows(rng, 3)])
    assert bank.validate() is None
    mutate(bank)
    problem = bank.validate()
    assert problem is not None and fragment in problem


# --------------------------------------------------------------------------- fast layouts on real robot frames
MULTIFLOOR = Path(__file__).resolve().parents[2].parent / 'shared' / 'data' / 'multifloor' / 'places.lst'


@pytest.fixture(scope='module')
def multifloor_features():
    """CRFH and SIFT features of 84 support frames (every 12th) and 16 other query frames of ../shared."""
    if not MULTIFLOOR.is_file():
        pytest.skip(f'{MULTIFLOOR} not found: the multifloor frames live in ../shared (CI has them)')
    from place_recognition.cues.cue import make_cue
    from place_recognition.data.load import load_dataset
    data = load_dataset(str(MULTIFLOOR))
    support = np.arange(0, len(data), 12)
    queries = np.arange(5, len(data), 61)
    places = data.places
    y = np.array([places.index(label) for label in data.labels])
    cues = {name: make_cue(name) for name in ('crfh', 'sift')}
    feats = {name: [] for name in cues}
    for image in data.iter_images(np.concatenate([support, queries])):
        for name, cue in cues.items():
            feats[name].append(cue.extract(image))
    n = len(support)
    return {name: (f[:n], f[n:]) for name, f in feats.items()}, y[support], len(places)


def brute_chi2(support, queries) -> np.ndarray:
    """chi2 by densifying both sets over the union of their keys (float64, the textbook formula)."""
    union = np.unique(np.concatenate([h.keys for h in support + queries]))
    dense_s = np.zeros((len(support), len(union)))
    for i, h in enumerate(support):
        dense_s[i, np.searchsorted(union, h.keys)] = h.values
    out = np.zeros((len(queries), len(support)))
    for i, h in enumerate(queries):
        q = np.zeros(len(union))
        q[np.searchsorted(union, h.keys)] = h.values
        total = dense_s + q
        diff2 = (dense_s - q) ** 2
        out[i] = np.divide(diff2, total, out=np.zeros_like(total), where=total > 0).sum(axis=1)
    return out


def brute_match(support, queries, gamma) -> np.ndarray:
    """Match kernel with float64 dot products of every descriptor pair, image by image."""
    out = np.zeros((len(queries), len(support)))
    for i, a in enumerate(queries):
        for j, b in enumerate(support):
            if len(a) and len(b):
                sim = np.exp(-gamma * (2.0 - 2.0 * (a.astype(np.float64) @ b.astype(np.float64).T)))
                out[i, j] = 0.5 * (sim.max(axis=1).mean() + sim.max(axis=0).mean())
    return out


def test_fast_kernels_equal_brute_force_on_robot_frames(multifloor_features, inner_loops):
    """The by-bin chi-square layout (float32 for classification, float64 for training) and the one-product
    match kernel give the brute-force kernel values on real frames, within float round-off."""
    from place_recognition.cues.cue import make_cue
    feats, _, _ = multifloor_features
    crfh, sift = make_cue('crfh'), make_cue('sift')
    support, queries = feats['crfh']
    ref = brute_chi2(support, queries)
    fast32 = crfh.support_layout(crfh.bank(support)).distances(crfh.bank(queries))
    np.testing.assert_allclose(fast32, ref, rtol=0, atol=2e-5)         # float32 terms, float64 sums
    training = Chi2Distances.compute(crfh.bank(queries), crfh.bank(support)).distances
    np.testing.assert_allclose(training, ref, rtol=0, atol=1e-12)      # float64: the old kernels' precision
    sym = Chi2Distances.compute(crfh.bank(support[:30]), workers=2).distances
    np.testing.assert_allclose(sym, brute_chi2(support[:30], support[:30]), rtol=0, atol=1e-12)
    support, queries = feats['sift']
    ref = brute_match(support[:40], queries[:6], 2.0)
    fast = sift.support_layout(sift.bank(support[:40])).kernel(sift.bank(queries[:6]), 2.0)
    np.testing.assert_allclose(fast, ref, rtol=0, atol=1e-6)           # float32 dot products
    pair = MatchSimilarities.compute(sift.bank(queries[:6]), sift.bank(support[:40]), workers=2).kernel(2.0)
    np.testing.assert_allclose(pair, ref, rtol=0, atol=1e-6)
    sym = MatchSimilarities.compute(sift.bank(support[:24]), workers=2).kernel(2.0)
    np.testing.assert_allclose(sym, brute_match(support[:24], support[:24], 2.0), rtol=0, atol=1e-6)


def test_count_layout_loops_equal_brute_force_on_robot_frames(multifloor_features, count_loops):
    """Both compiled loops of the classification layout give the brute-force chi-square on real frames
    (float32 terms, float64 sums), through packed banks and through one frame's kernel row."""
    from place_recognition.cues.cue import make_cue
    feats, _, _ = multifloor_features
    crfh = make_cue('crfh')
    support, queries = feats['crfh']
    layout = crfh.support_layout(crfh.bank(support))
    assert isinstance(layout, chi2.Chi2CountLayout)
    assert np.isfinite(chi2.histogram_totals(crfh.bank(support))).all()     # CRFH values are counts
    assert layout.block.shape[0] > 1 and layout.block.max() > 1
    ref = brute_chi2(support, queries)
    np.testing.assert_allclose(layout.distances(crfh.bank(queries)), ref, rtol=0, atol=2e-5)
    rows = np.array([layout.kernel_row(h, 1.3) for h in queries])
    np.testing.assert_allclose(rows, np.exp(-1.3 * ref), rtol=0, atol=2e-5)


def test_fast_decisions_equal_brute_force_decisions_on_robot_frames(multifloor_features, inner_loops):
    """A CueModel's fast path (`decision`) decides every query frame as the brute-force kernel does, for
    every method, with decision values within round-off."""
    from place_recognition.cues.cue import make_cue
    from place_recognition.model.place_model import CueModel
    from place_recognition.svm.multiclass import METHODS, CueSVM, decide, scores
    feats, y, m = multifloor_features
    for name, gamma in (('crfh', 1.0), ('sift', 2.0)):
        cue = make_cue(name)
        support, queries = feats[name]
        queries = queries if name == 'crfh' else queries[:8]
        bank = cue.bank(support)
        svm = CueSVM(C=10.0, gamma=gamma).fit(cue.pairwise(bank).kernel(gamma), y, m)
        model = CueModel(name, cue.config(), svm, bank.subset(svm.support_), svm.dhat_)
        sv_feats = [support[i] for i in svm.support_]
        ref_k = (np.exp(-gamma * brute_chi2(sv_feats, queries)) if name == 'crfh'
                 else brute_match(sv_feats, queries, gamma))
        ref = svm.decision_function(ref_k)
        fast = model.decision(queries)
        for a, b in zip(fast, ref):
            np.testing.assert_allclose(a, b, rtol=0, atol=2e-4)
        for method in METHODS:
            d_fast = decide(method, scores(method, *fast, svm.dhat_))
            d_ref = decide(method, scores(method, *ref, svm.dhat_))
            np.testing.assert_array_equal(d_fast.best, d_ref.best)
            np.testing.assert_allclose(d_fast.confidence, d_ref.confidence, rtol=0, atol=5e-4)


def test_jit_can_be_switched_off_and_both_loops_agree_on_robot_frames(multifloor_features, monkeypatch):
    """PLACE_RECOGNITION_JIT=0 selects the NumPy loop; where numba is installed, both give the same rows."""
    code = 'from place_recognition.cues import compiled as accel; print(accel.AVAILABLE)'
    off = subprocess.run([sys.executable, '-c', code], env={**os.environ, 'PLACE_RECOGNITION_JIT': '0'},
                         capture_output=True, text=True, check=True)
    assert off.stdout.strip() == 'False'
    if not accel.AVAILABLE:
        pytest.skip('numba is not installed: only the NumPy loops exist')
    from place_recognition.cues.cue import make_cue
    feats, _, _ = multifloor_features
    rows = {}
    for compiled in (False, True):
        monkeypatch.setattr(accel, 'AVAILABLE', compiled)
        crfh = make_cue('crfh')
        support, queries = feats['crfh']
        for dtype in (np.float32, np.float64):
            layout = chi2.Chi2Layout(crfh.bank(support), dtype)
            rows[compiled, dtype] = layout.distances(crfh.bank(queries))
    np.testing.assert_allclose(rows[True, np.float32], rows[False, np.float32], rtol=0, atol=2e-6)  # other order
    np.testing.assert_allclose(rows[True, np.float64], rows[False, np.float64], rtol=0, atol=1e-13)


def test_jit_without_a_writable_cache_compiles_uncached():
    """Where numba finds no cache folder (it raises at decoration), the loop is compiled without one."""
    if not accel.AVAILABLE:
        pytest.skip('numba is not installed: only the NumPy loop exists')
    code = """
import numba
real = numba.njit
def njit(*args, cache=False, **kw):
    if cache:
        raise RuntimeError('cannot cache function: no locator available for file')
    return real(*args, **kw)
numba.njit = njit
import numpy as np
from place_recognition.cues import match_vnni as vnni
from place_recognition.cues import chi2, chi2_jit, match
from place_recognition.cues import compiled as accel
assert accel.AVAILABLE and type(chi2_jit.chi2_common_row._cache).__name__ == 'NullCache'
bank = chi2.HistogramBank.from_histograms([(np.array([1, 5]), np.array([0.5, 0.5]))])
print(chi2.Chi2Layout(bank, np.float32).distances(bank)[0, 0])
"""
    run = subprocess.run([sys.executable, '-c', code], capture_output=True, text=True, check=True)
    assert float(run.stdout.strip()) == pytest.approx(0.0, abs=1e-6)
