"""The exact 8-bit SIFT product (AVX-512 VNNI): integer recovery, tiles against float64 references, and the
fallback to the float32 product for descriptors that are not OpenCV SIFT's."""
from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import cv2
import numpy as np
import pytest

from place_recognition.cues import match
from place_recognition.cues import match_vnni as vnni
from place_recognition.cues.match import DescriptorBank
from place_recognition.cues.sift import SIFT, l2_normalise

MULTIFLOOR = Path(__file__).resolve().parents[2].parent / 'shared' / 'data' / 'multifloor'


def need_vnni() -> None:
    if not vnni.AVAILABLE:
        pytest.skip('no AVX-512 VNNI here (or numba missing, or PLACE_RECOGNITION_JIT=0): '
                    'the match kernel uses the float32 product only')


@pytest.fixture
def rng():
    return np.random.default_rng(2024)


def sift_like(rng, n: int) -> np.ndarray:
    """n unit rows made as OpenCV makes SIFT rows: entries clipped at 0.2 of the norm, scaled to norm 512,
    rounded and saturated at 255 (where one entry dominates), then normalised as the package does."""
    v = rng.gamma(0.5, 1.0, size=(n, 128))
    v[rng.random((n, 128)) < 0.3] = 0.0
    v[:, 0] += np.where(rng.random(n) < 0.3, 40.0, 0.0)          # a dominant entry: saturates at 255
    v = np.minimum(v, 0.2 * np.linalg.norm(v, axis=1, keepdims=True))
    raw = np.minimum(np.rint(v * (512.0 / np.linalg.norm(v, axis=1, keepdims=True))), 255.0)
    return l2_normalise(raw.astype(np.float32))


def sift_sets(rng, lengths) -> list[np.ndarray]:
    return [sift_like(rng, k) for k in lengths]


def reference_best(query: np.ndarray, sets: list[np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
    """float64 best dot of each query row with each non-empty set, and of each set row with the query."""
    q = query.astype(np.float64)
    nonempty = [s for s in sets if len(s)]
    best_ab = np.stack([(q @ s.astype(np.float64).T).max(axis=1) for s in nonempty], axis=1)
    best_ba = np.concatenate([(q @ s.astype(np.float64).T).max(axis=0) for s in nonempty])
    return best_ab, best_ba


# --------------------------------------------------------------------------- integer recovery
def test_integer_descriptors_recover_opencv_sift_integers(synth_image):
    """OpenCV's SIFT rows are integers 0..255 (255 where saturated); normalised, they recover exactly."""
    rng = np.random.default_rng(5)
    images = [synth_image(p, rng) for p in range(3)]
    files = sorted(MULTIFLOOR.rglob('*.jpg'))[::100]
    images += [cv2.imread(str(f)) for f in files]
    sift = SIFT()
    for image in images:
        grey = cv2.cvtColor(image, cv2.COLOR_BGR2GRAY)
        _, raw = sift._sift.compute(grey, sift._detector.detect(grey, None))
        assert np.array_equal(raw, np.rint(raw)) and raw.min() >= 0 and raw.max() <= 255
        recovered = vnni.integer_descriptors(l2_normalise(raw))
        assert recovered is not None and recovered.dtype == np.uint8
        np.testing.assert_array_equal(recovered, raw)


def test_integer_descriptors_recover_saturated_rows(rng):
    """Rows whose largest entry saturated at 255 have a norm below 512: recovered from 255 / max."""
    rows = sift_like(rng, 400)
    ints = vnni.integer_descriptors(rows)
    assert ints is not None
    saturated = ints.max(axis=1) == 255
    assert 50 < saturated.sum() < 400
    norms = np.linalg.norm(ints[saturated].astype(np.float64), axis=1)
    assert norms.min() < 505
    np.testing.assert_array_equal(l2_normalise(ints.astype(np.float32)), rows)


@pytest.mark.parametrize('rows', [
    np.full((3, 128), 1 / np.sqrt(128), np.float32) * np.array([[1], [1], [-1]], np.float32),   # negative
    np.full((1, 64), 0.125, np.float32),                                                        # not 128-D
    np.full((2, 128), np.nan, np.float32),
])
def test_integer_descriptors_reject_rows_that_are_not_sift(rows):
    assert vnni.integer_descriptors(rows) is None


def test_integer_descriptors_reject_unit_rows_of_no_integer_vector(rng):
    x = np.abs(rng.normal(size=(5, 128)))
    assert vnni.integer_descriptors(l2_normalise(x.astype(np.float32))) is None
    over = np.zeros((1, 128), np.float32)
    over[0, :2] = (300.0, 1.0)                    # an integer vector, but above 255
    assert vnni.integer_descriptors(l2_normalise(over)) is None


def test_integer_descriptors_keep_zero_rows_and_empty_sets():
    rows = np.zeros((2, 128), np.float32)
    rows[1, 3] = 1.0
    out = vnni.integer_descriptors(rows)
    assert out is not None and not out[0].any() and out[1, 3] > 0
    assert vnni.integer_descriptors(np.zeros((0, 128), np.float32)).shape == (0, 128)


# --------------------------------------------------------------------------- tiles
@pytest.mark.parametrize('n_query', [1, 15, 16, 17, 80, 96, 97, 200, 300])
def test_tiles_equal_the_float64_reference(rng, n_query):
    """Every register remainder (1..6 registers of 16 query rows, several passes above 96 rows) and image
    lengths not a multiple of the tile's four rows: the maxima of the float64 dot products, within
    float32 round-off."""
    need_vnni()
    lengths = [1, 3, 4, 5, 0, 9, 2, 17, 0, 8]
    sets = sift_sets(rng, lengths)
    bank = DescriptorBank.from_sets(sets)
    tiles = vnni.MatchTiles.from_bank(bank.descriptors, bank.offsets)
    assert tiles is not None
    query = sift_like(rng, n_query)
    best_ab, best_ba = tiles.best_matches(query)
    ref_ab, ref_ba = reference_best(query, sets)
    assert best_ab.shape == ref_ab.shape and best_ba.shape == ref_ba.shape
    np.testing.assert_allclose(best_ab, ref_ab, rtol=0, atol=3e-7)
    np.testing.assert_allclose(best_ba, ref_ba, rtol=0, atol=3e-7)


def test_tiles_handle_zero_rows_and_repeated_rows(rng):
    """A zero row has cosine 0 with everything (1/|v| taken as 0); repeated rows tie without harm."""
    need_vnni()
    sets = sift_sets(rng, [4, 6])
    sets[0][1] = 0.0
    sets[1][2] = sets[1][0]
    bank = DescriptorBank.from_sets(sets)
    tiles = vnni.MatchTiles.from_bank(bank.descriptors, bank.offsets)
    query = sift_like(rng, 7)
    query[3] = 0.0
    best_ab, best_ba = tiles.best_matches(query)
    ref_ab, ref_ba = reference_best(query, sets)
    np.testing.assert_allclose(best_ab, ref_ab, rtol=0, atol=3e-7)
    np.testing.assert_allclose(best_ba, ref_ba, rtol=0, atol=3e-7)
    assert best_ba[1] == 0.0 and np.all(best_ab[3] == 0.0)


def test_banks_and_queries_that_are_not_sift_take_the_float32_product(rng, monkeypatch):
    """A bank of arbitrary unit rows has no tiles; a query of them against a SIFT bank falls back per frame.
    Both give the kernel of the float32 product."""
    need_vnni()
    sets = sift_sets(rng, [3, 7, 5])
    bank = DescriptorBank.from_sets(sets)
    layout = match.MatchLayout(bank)
    assert layout.tiles is not None
    other = rng.normal(size=(6, 128))
    other = l2_normalise(other.astype(np.float32))
    assert layout.tiles.best_matches(other) is None
    calls = []
    real = match.MatchLayout._best_matches_float32
    monkeypatch.setattr(match.MatchLayout, '_best_matches_float32', lambda self, a: calls.append(1) or real(self, a))
    row = layout.kernel_row(other, 1.5)
    assert calls == [1]
    for j, s in enumerate(sets):
        sim = np.exp(-1.5 * (2.0 - 2.0 * other.astype(np.float64) @ s.astype(np.float64).T))
        assert row[j] == pytest.approx(0.5 * (sim.max(axis=1).mean() + sim.max(axis=0).mean()), abs=1e-6)
    plain = match.MatchLayout(DescriptorBank.from_sets([other, sets[0]]))
    assert plain.tiles is None


@pytest.mark.parametrize('gamma', [0.5, 2.0])
def test_kernel_rows_with_and_without_tiles_agree(rng, gamma):
    """MatchLayout.kernel_row on SIFT-like rows: the tiles' row equals the float32 product's."""
    need_vnni()
    sets = sift_sets(rng, [5, 0, 12, 3, 40, 1])
    layout = match.MatchLayout(DescriptorBank.from_sets(sets))
    assert layout.tiles is not None
    for n in (1, 33, 120):
        query = sift_like(rng, n)
        fast = layout.kernel_row(query, gamma)
        tiles, layout.tiles = layout.tiles, None
        slow = layout.kernel_row(query, gamma)
        layout.tiles = tiles
        np.testing.assert_allclose(fast, slow, rtol=0, atol=1e-6)
        assert fast[1] == 0.0


def test_switches_turn_the_8_bit_product_off():
    """PLACE_RECOGNITION_VNNI=0 (or PLACE_RECOGNITION_JIT=0) leaves only the float32 product."""
    code = 'from place_recognition.cues import match_vnni; print(match_vnni.AVAILABLE)'
    for variable in ('PLACE_RECOGNITION_VNNI', 'PLACE_RECOGNITION_JIT'):
        out = subprocess.run([sys.executable, '-c', code], env={**os.environ, variable: '0'},
                             capture_output=True, text=True, check=True)
        assert out.stdout.strip() == 'False', variable
