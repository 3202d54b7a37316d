"""CRFH descriptor: known answers from the reference C++ code, plus API behaviour.

The oracle data is read in place from ../shared/data/crfh_oracle (see its README);
tests needing it are skipped with a reason when it is absent.
"""
from __future__ import annotations

import json
import math
import threading
from functools import lru_cache
from pathlib import Path

import cv2
import numpy as np
import pytest

from place_recognition.cues import compiled as accel
from place_recognition.cues import crfh as crfh_module
from place_recognition.cues import crfh_format
from place_recognition.cues.crfh import CRFH
from place_recognition.cues.crfh_filters import gaussian_kernel, illumination
from place_recognition.cues.crfh_format import (
    DEFAULT_DESCRIPTOR,
    FILTER_NAMES,
    Filter,
    Histogram,
    format_descriptor,
    format_histogram,
    parse_descriptor,
    parse_histogram_text,
)

SHARED = Path(__file__).resolve().parents[2].parent / 'shared'
ORACLE = SHARED / 'data' / 'crfh_oracle'
PRODUCED = ORACLE / 'produced'

# name -> (image file, non-empty D6 bins, N) as stated in the oracle README.
IMAGES = {
    'Coffee_nb': ('Coffee_nb.ppm', 15041, 109080),
    'box': ('box.ppm', 6573, 56742),
    'Coffee': ('Coffee.png', 11009, 109080),
    'metro_cover_small': ('metro_cover_small.png', 11711, 45360),
}
D6 = 'Lxx(8,28)+Lxy(8,28)+Lyy(8,28)+Lxx(2,28)+Lxy(2,28)+Lyy(2,28)'


@pytest.fixture(params=['compiled', 'filter2D'])
def fast_path(request, monkeypatch):
    """Runs a test on both implementations of the fast path (exact=False): the compiled pass and the two
    cv2.filter2D passes that run without numba."""
    if request.param == 'compiled' and not accel.AVAILABLE:
        pytest.skip('numba is not installed (or PLACE_RECOGNITION_JIT=0): only the filter2D path exists')
    monkeypatch.setattr(accel, 'AVAILABLE', request.param == 'compiled')
    assert (CRFH()._plan is not None) == (request.param == 'compiled')
    return request.param


def need_oracle() -> None:
    if not ORACLE.is_dir():
        pytest.skip(f'CRFH oracle data not found at {ORACLE}')


@lru_cache(maxsize=None)
def load(file: str) -> np.ndarray:
    need_oracle()
    image = cv2.imread(str(ORACLE / 'images' / file))  # 8-bit BGR, as the reference reads it
    assert image is not None, f'cannot read {file}'
    return image


@lru_cache(maxsize=None)
def histogram(file: str, descriptor: str = D6, exact: bool = True, skip: int = 15) -> Histogram:
    return CRFH(descriptor, skip_border=skip, exact=exact).extract(load(file))


def oracle_text(name: str) -> str:
    return (PRODUCED / name).read_text()


def l1_distance(a: Histogram, keys: np.ndarray, values: np.ndarray) -> float:
    """L1 distance between a histogram and a sparse (keys, values) one."""
    union = np.union1d(a.keys, keys)
    x = np.zeros(union.size)
    y = np.zeros(union.size)
    x[np.searchsorted(union, a.keys)] = a.values
    y[np.searchsorted(union, keys)] = values
    return float(np.abs(x - y).sum())


def bin_reference(responses: list, filters, skip: int) -> Histogram:
    """Plain, uncropped re-implementation of the README's steps 6-9 on full responses."""
    key = None
    for f, r in zip(reversed(filters), reversed(responses)):
        v = r[skip:r.shape[0] - skip, skip:r.shape[1] - skip]
        lo, hi = (0.0, 255.0) if f.name == 'L' else (-128.0, 128.0)
        b = ((v - lo) * (f.bins - np.finfo(np.float64).eps) / (hi - lo)).astype(np.int64)
        key = b if key is None else b + f.bins * key
    keys, counts = np.unique(key, return_counts=True)
    return Histogram(keys, counts, key.size)


# --------------------------------------------------------------------------- known answers

@pytest.mark.parametrize('name', IMAGES)
def test_d6_counts_exact(name):
    file, bins, n = IMAGES[name]
    hist = histogram(file)
    expected = oracle_text(f'{name}_6D.counts')
    assert format_histogram(hist, counts=True) + '\n' == expected
    keys, counts = parse_histogram_text(expected)
    assert np.array_equal(hist.keys, keys) and np.array_equal(hist.counts, counts.astype(np.int64))
    assert (len(hist), hist.n_pixels) == (bins, n)


@pytest.mark.parametrize('name', IMAGES)
def test_d6_normalised_text(name):
    assert format_histogram(histogram(IMAGES[name][0])) == oracle_text(f'{name}_6D.crfh')


@pytest.mark.parametrize('name', ['Coffee_nb', 'box'])
def test_grey_ppm_and_png_agree(name):
    ppm, png = load(f'{name}.ppm'), load(f'{name}.png')
    assert np.array_equal(ppm, png)
    assert histogram(f'{name}.png') == histogram(f'{name}.ppm')


@pytest.mark.parametrize('name', IMAGES)
def test_lxx_produced(name):
    hist = histogram(IMAGES[name][0], 'Lxx(8,28)')
    expected = oracle_text(f'{name}_Lxx(8,28).crfh')
    assert format_histogram(hist) == expected
    keys, values = parse_histogram_text(expected)
    assert np.array_equal(hist.keys, keys)
    assert np.allclose(hist.values, values, rtol=1e-5, atol=0)


@pytest.mark.parametrize('name', ['Coffee_nb', 'box'])
def test_lxx_shipped_reference(name):
    need_oracle()
    expected = (ORACLE / 'reference' / f'{name}_Lxx(8,28).crfh').read_text()
    assert format_histogram(histogram(IMAGES[name][0], 'Lxx(8,28)')) == expected


def test_skip_border_zero_out_of_range_bins():
    hist = histogram('box.ppm', 'Lxx(8,28)', skip=0)
    assert format_histogram(hist) == oracle_text('box_Lxx(8,28)_skip0.crfh')
    assert hist.keys[0] < 0 and hist.n_pixels == 223 * 324  # no clipping at the borders


@pytest.mark.parametrize('name', IMAGES)
def test_illumination_bit_exact(name):
    light = illumination(load(IMAGES[name][0]))
    expected = np.load(PRODUCED / 'responses' / f'{name}_L.npy')
    assert light.dtype == np.float64 and np.array_equal(light, expected)


@pytest.mark.parametrize('name', ['Coffee_nb', 'box'])
def test_responses_bit_exact(name):
    extractor = CRFH(D6, exact=True)
    responses = extractor.responses(load(IMAGES[name][0]))
    assert len(responses) == 6
    for k, (f, response) in enumerate(zip(extractor.filters, responses)):
        expected = np.load(PRODUCED / 'responses' / f'{name}_{k}_{f.name}_t{f.scale:g}.npy')
        assert response.shape == expected.shape
        assert np.array_equal(response, expected), f'{name} response {k} {f}'


@pytest.mark.parametrize('name', IMAGES)
def test_fast_path_matches_nearly_all_mass(name, fast_path):
    file = IMAGES[name][0]
    fast = CRFH(D6, exact=False).extract(load(file))
    keys, counts = parse_histogram_text(oracle_text(f'{name}_6D.counts'))
    assert fast.n_pixels == IMAGES[name][2]
    assert l1_distance(fast, keys, counts / counts.sum()) < 1e-3


ODD = 'L(0,8)+Lx(4,6)+Ly(3,5)+Lxx(0.25,4)+Lxy(2,9)+Lyy(8,7)'   # scale 0 smoothing, non-power-of-two factors


@pytest.mark.parametrize('name', IMAGES)
@pytest.mark.parametrize('descriptor, skip', [(D6, 15), (D6, 0), ('Lxx(8,28)', 0), (ODD, 1), (ODD, 15),
                                              ('Lx(100,16)+Lyy(1,8)', 3), ('L(0,28)+Lx(0,9)', 0)])
def test_compiled_pass_equals_the_exact_path_bit_for_bit(name, descriptor, skip):
    """The compiled fast path repeats the reference's operations in its order: the same counts as
    exact=True (the oracle path), on the oracle images, borders touching the image edge, scale 0 and a
    61-tap kernel included; on the 6-D descriptor these are the oracle's counts."""
    if not accel.AVAILABLE:
        pytest.skip('numba is not installed (or PLACE_RECOGNITION_JIT=0): no compiled pass')
    image = load(IMAGES[name][0])
    compiled = CRFH(descriptor, skip_border=skip, exact=False)
    assert compiled._plan is not None
    expected = histogram(IMAGES[name][0], descriptor, exact=True, skip=skip)
    assert compiled(image) == expected
    assert compiled(image[5:-9, 7:-4]) == CRFH(descriptor, skip_border=skip, exact=True)(image[5:-9, 7:-4])
    if (descriptor, skip) == (D6, 15):
        assert format_histogram(expected, counts=True) + '\n' == oracle_text(f'{name}_6D.counts')


def test_compiled_pass_equals_the_exact_path_on_robot_frames():
    """The shared robot frames (320x180 colour JPEGs): every histogram bit-identical to exact=True."""
    if not accel.AVAILABLE:
        pytest.skip('numba is not installed (or PLACE_RECOGNITION_JIT=0): no compiled pass')
    files = sorted((SHARED / 'data' / 'multifloor').rglob('*.jpg'))[::25]
    if not files:
        pytest.skip(f'multifloor frames not found under {SHARED / "data" / "multifloor"}')
    compiled, exact = CRFH(), CRFH(exact=True)
    for file in files:
        image = cv2.imread(str(file))
        assert compiled(image) == exact(image), file.name
        grey = cv2.cvtColor(image, cv2.COLOR_BGR2GRAY)
        assert compiled(grey) == exact(grey), file.name


def test_compiled_pass_is_not_used_without_numba(monkeypatch):
    """accel.AVAILABLE False (numba missing or PLACE_RECOGNITION_JIT=0): the filter2D passes run instead."""
    monkeypatch.setattr(accel, 'AVAILABLE', False)
    extractor = CRFH()
    assert extractor._plan is None
    monkeypatch.setattr(crfh_module, '_CompiledPlan', None)     # would raise if it were reached
    assert extractor(np.full((40, 40), 9, np.uint8)).n_pixels == 100


# --------------------------------------------------------------------------- consistency

def test_cropped_extraction_equals_full_computation():
    """extract() works on a zero-padded crop; it must equal binning the full-size responses."""
    rng = np.random.default_rng(3)
    image = cv2.GaussianBlur(rng.integers(0, 256, (57, 64, 3), dtype=np.uint8), (5, 5), 1.5)
    descriptor = 'L(0,8)+Lx(1,6)+Ly(3,5)+Lxx(2,4)+Lxy(0.5,3)+Lyy(8,7)'
    for skip in (0, 1, 6):
        extractor = CRFH(descriptor, skip_border=skip, exact=True)
        expected = bin_reference(extractor.responses(image), extractor.filters, skip)
        assert extractor.extract(image) == expected, f'skip {skip}'


@pytest.mark.parametrize('exact', [True, False])
@pytest.mark.parametrize('descriptor', [D6, 'L(0,8)+Lx(4,6)+Ly(3,5)+Lxx(0.25,4)+Lxy(2,9)+Lyy(8,7)'])
def test_power_of_two_folds_in_the_binning_change_no_bit(exact, descriptor, fast_path):
    """The binning folds scalings by t = 2^k and by the 256 span into fewer steps; the keys must equal the
    unfolded formula ((v * factor - min) * (B - eps)) / (max - min) applied to the responses, on both paths,
    out-of-range responses included (skip border 0, hard edges)."""
    rng = np.random.default_rng(11)
    image = cv2.GaussianBlur(rng.integers(0, 256, (70, 96, 3), dtype=np.uint8), (0, 0), 1.0)
    for _ in range(10):
        x, y = (int(v) for v in rng.integers(0, 90, 2))
        cv2.rectangle(image, (x, y), (x + 11, y + 7), [int(v) for v in rng.integers(0, 256, 3)], -1)
    for skip in (0, 15):
        extractor = CRFH(descriptor, skip_border=skip, exact=exact)
        expected = bin_reference(extractor.responses(image), extractor.filters, skip)
        assert extractor.extract(image) == expected, f'skip {skip}'


def test_scale_zero_is_unsmoothed_and_normalised_by_t():
    """Scale 0: identity kernel; like the reference, derivatives are still multiplied by t."""
    rng = np.random.default_rng(4)
    grey = rng.integers(0, 256, (20, 25), dtype=np.uint8)
    light, lxx, ly = CRFH('L(0,10)+Lxx(0,10)+Ly(0,10)', exact=True).responses(grey)
    assert np.array_equal(light, grey.astype(np.float64))
    assert not lxx.any() and not ly.any()
    assert np.array_equal(gaussian_kernel(0), [1.0])
    hist = CRFH('L(0,10)+Lxx(0,3)', skip_border=2)(np.minimum(grey, 254))
    assert np.all(hist.keys // 10 == 1)  # every Lxx value 0 falls in the middle bin


def test_range_maximum_lands_past_the_last_bin_like_the_reference():
    """In float64 B - DBL_EPSILON == B for B >= 3, so L = 255 gets bin B (no clipping)."""
    grey = np.full((5, 5), 255, np.uint8)
    assert CRFH('L(0,28)', skip_border=0)(grey).keys.tolist() == [28]
    assert CRFH('L(0,3)', skip_border=0)(grey).keys.tolist() == [3]
    assert CRFH('L(0,2)', skip_border=0)(grey).keys.tolist() == [1]  # 2 - eps < 2


def test_gaussian_kernel_radius_and_normalisation():
    for t, radius in ((8, 9), (2, 5), (1, 3), (0.01, 1)):
        kernel = gaussian_kernel(t)
        assert kernel.size == 2 * radius + 1
        assert math.isclose(kernel.sum(), 1.0, rel_tol=1e-12)
        assert np.array_equal(kernel, kernel[::-1])


@pytest.mark.parametrize('descriptor', [DEFAULT_DESCRIPTOR, 'Lx(100,16)+Lyy(1,8)'])
def test_fast_and_exact_agree_on_a_natural_like_image(descriptor, fast_path):
    # Lx(100,..) has a 61-tap kernel: the fast path's sepFilter2D branch.
    rng = np.random.default_rng(5)
    image = cv2.GaussianBlur(rng.integers(0, 256, (90, 110, 3), dtype=np.uint8), (0, 0), 2.0)
    for _ in range(12):
        x, y = (int(v) for v in rng.integers(0, 100, 2))
        cv2.rectangle(image, (x, y), (x + 15, y + 9), [int(v) for v in rng.integers(0, 256, 3)], -1)
    fast = CRFH(descriptor, exact=False)
    exact = CRFH(descriptor, exact=True)
    for a, b in zip(fast.responses(image), exact.responses(image)):
        assert np.allclose(a, b, rtol=0, atol=1e-9)
    hf, he = fast(image), exact(image)
    assert l1_distance(hf, he.keys, he.values) < 1e-3


def test_grey_and_equal_channel_bgr_give_same_histogram(fast_path):
    rng = np.random.default_rng(6)
    grey = rng.integers(0, 256, (48, 52), dtype=np.uint8)
    bgr = np.dstack([grey, grey, grey])
    assert np.array_equal(illumination(bgr), grey.astype(np.float64))
    for exact in (True, False):
        extractor = CRFH(exact=exact)
        assert extractor(grey) == extractor(bgr)


def test_illumination_of_colour_is_hls_lightness():
    rng = np.random.default_rng(7)
    bgr = rng.integers(0, 256, (33, 41, 3), dtype=np.uint8)
    expected = cv2.cvtColor(bgr, cv2.COLOR_BGR2HLS)[..., 1].astype(np.float64)
    assert np.array_equal(illumination(bgr), expected)
    assert np.array_equal(illumination(bgr[5:20, 3:30]), expected[5:20, 3:30])  # views


def test_histogram_sums_to_one_and_counts_pixels(fast_path):
    rng = np.random.default_rng(8)
    image = rng.integers(0, 256, (61, 77, 3), dtype=np.uint8)
    hist = CRFH()(image)
    assert hist.n_pixels == (61 - 30) * (77 - 30) == int(hist.counts.sum())
    assert math.isclose(float(hist.values.sum()), 1.0, rel_tol=1e-12)
    assert hist.keys.dtype == np.int64 and hist.counts.dtype == np.int64
    assert np.all(np.diff(hist.keys) > 0) and np.all(hist.counts > 0)
    assert len(hist) == hist.keys.size > 1


def test_tiny_image_raises_clear_error(fast_path):
    extractor = CRFH()
    for shape in ((30, 100), (100, 30), (5, 5), (0, 0)):
        with pytest.raises(ValueError, match='skip border of 15 pixels'):
            extractor(np.zeros(shape, np.uint8))
    one = extractor(np.full((31, 31), 77, np.uint8))  # exactly one counted pixel
    assert one.n_pixels == 1 and len(one) == 1 and one.values[0] == 1.0


@pytest.mark.parametrize('image, message', [
    (np.zeros((40, 40), np.float32), 'uint8'),
    (np.zeros((40, 40, 4), np.uint8), 'HxWx3'),
    (np.zeros((40,), np.uint8), 'HxW'),
    ([[1, 2], [3, 4]], 'numpy array'),
])
def test_bad_images_raise(image, message):
    with pytest.raises(ValueError, match=message):
        illumination(image)
    with pytest.raises(ValueError, match=message):
        CRFH().extract(image)


def test_threads_share_no_state(fast_path):
    rng = np.random.default_rng(9)
    images = [rng.integers(0, 256, (60 + 7 * i, 70, 3), dtype=np.uint8) for i in range(4)]
    extractor = CRFH()
    expected = [extractor(im) for im in images]
    results = [None] * 16

    def work(i):
        results[i] = extractor(images[i % 4])

    threads = [threading.Thread(target=work, args=(i,)) for i in range(16)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert all(r == expected[i % 4] for i, r in enumerate(results))


# --------------------------------------------------------------------------- descriptor text

def test_parse_default_descriptor():
    filters = parse_descriptor(DEFAULT_DESCRIPTOR)
    assert DEFAULT_DESCRIPTOR == D6
    assert filters[0] == Filter('Lxx', 8.0, 28) and filters[4] == Filter('Lxy', 2.0, 28)
    assert len(filters) == 6 and all(f.name in FILTER_NAMES for f in filters)
    assert format_descriptor(filters) == DEFAULT_DESCRIPTOR


@pytest.mark.parametrize('text, canonical', [
    (' Lxx( 8 , 28 ) +\tLyy(2,28) ', 'Lxx(8,28)+Lyy(2,28)'),
    ('L(0,16)+Lx(1.5,4)+Ly(0.25,3)', 'L(0,16)+Lx(1.5,4)+Ly(0.25,3)'),
    ('Lxy(8.0,1)', 'Lxy(8,1)'),
    ('Lxx(1e1,28)', 'Lxx(10,28)'),
    ('Lx(1.23456789,+7)', 'Lx(1.23456789,7)'),  # more digits than %g keeps
    ('Ly(.5,2)', 'Ly(0.5,2)'),
    ('Lyy(1e+1,3)+Lxy(+2.0e-1,4)', 'Lyy(10,3)+Lxy(0.2,4)'),
])
def test_descriptor_round_trip(text, canonical):
    filters = parse_descriptor(text)
    assert format_descriptor(filters) == canonical
    assert parse_descriptor(canonical) == filters
    assert CRFH(text).descriptor == canonical


@pytest.mark.parametrize('text, message', [
    ('Lzz(8,28)', "unknown filter 'Lzz' in descriptor 'Lzz(8,28)' "
                  "(expected one of L, Lx, Ly, Lxx, Lxy, Lyy)"),
    ('', 'empty CRFH descriptor'),
    ('   ', 'empty CRFH descriptor'),
    ('Lxx(8,28)+', "stray '+'"),
    ('Lxx(8,28)++Lyy(8,28)', "stray '+'"),
    ('Lxx8,28', "malformed filter 'Lxx8,28'"),
    ('Lxx(8,28', "malformed filter"),
    ('Lxx(8,28)Lyy(2,3)', "malformed filter 'Lxx(8,28)Lyy(2,3)'"),
    ('Lxx((8,28)', "malformed filter"),
    ('Lxx(8)', 'needs exactly two numbers'),
    ('Lxx(8,28,3)', 'needs exactly two numbers'),
    ('Lxx(a,28)', "bad scale 'a'"),
    ('Lxx(,28)', "bad scale ''"),
    ('Lxx(nan,28)', "bad scale 'nan'"),
    ('Lxx(inf,28)', "bad scale 'inf'"),
    ('Lxx(1_0,28)', "bad scale '1_0'"),
    ('Lxx(-1,28)', 'finite number >= 0'),
    ('Lxx(1e999,28)', 'finite number >= 0'),
    ('Lxx(8,x)', "bad bin count 'x'"),
    ('Lxx(8,2.5)', "bad bin count '2.5'"),
    ('Lxx(8,2_8)', "bad bin count '2_8'"),
    ('Lxx(8,\u0662\u0668)', 'bad bin count'),  # non-ASCII digits
    ('Lxx(8,0)', 'bin count must be >= 1, got 0'),
    ('Lxx(8,-3)', 'bin count must be >= 1, got -3'),
    ('Lxx(8,100000)+Lyy(8,100000)+Lxy(8,100000)+Lxx(2,100000)', 'exceeds int64'),
    ('Lxx(1e9,28)', "scale 1e9 in 'Lxx(1e9,28)' of descriptor 'Lxx(1e9,28)' is above the largest, 4096"),
    ('Lxx(8,28)+Lyy(1e7,28)', "scale 1e7 in 'Lyy(1e7,28)'"),
    ('L(4096.001,4)', 'is above the largest, 4096'),
])
def test_descriptor_errors(text, message):
    with pytest.raises(ValueError) as info:
        parse_descriptor(text)
    text_of_error = str(info.value)
    assert message in text_of_error and '\n' not in text_of_error
    with pytest.raises(ValueError):
        CRFH(text)


def test_product_of_bins_at_the_int64_limit_is_accepted():
    assert len(parse_descriptor('Lxx(8,3037000499)+Lyy(8,3037000499)')) == 2  # < 2**63 - 1


def test_bad_skip_border():
    for skip in (-1, 1.5, True, '15'):
        with pytest.raises(ValueError, match='skip_border'):
            CRFH(skip_border=skip)


def test_config_round_trip():
    extractor = CRFH('Lxx(4,10)+Ly(1,6)', skip_border=3, exact=True)
    cfg = json.loads(json.dumps(extractor.config()))
    assert cfg == {'descriptor': 'Lxx(4,10)+Ly(1,6)', 'skip_border': 3, 'exact': True}
    clone = CRFH.from_config(cfg)
    assert (clone.filters, clone.skip_border, clone.exact) == (extractor.filters, 3, True)
    assert CRFH.from_config({}).config() == CRFH().config()
    with pytest.raises(ValueError, match='unknown CRFH config keys: colour'):
        CRFH.from_config({'colour': 1})


# --------------------------------------------------------------------------- histogram text

def test_format_histogram_like_cpp_ostream():
    hist = Histogram(np.array([-3, 8, 19]), np.array([1, 23220, 33521]), 56742)
    assert format_histogram(hist) == '-3:1.76236e-05 8:0.409221 19:0.590762 '
    assert format_histogram(hist, counts=True) == '-3:1 8:23220 19:33521 '
    assert format_histogram(Histogram(np.array([5]), np.array([4]), 4)) == '5:1 '


def test_histogram_text_round_trip():
    rng = np.random.default_rng(10)
    keys = np.unique(rng.integers(-50, 28 ** 6, 500))
    counts = rng.integers(1, 1000, keys.size)
    hist = Histogram(keys, counts, int(counts.sum()))
    k, c = parse_histogram_text(format_histogram(hist, counts=True))
    assert k.dtype == np.int64 and np.array_equal(k, keys) and np.array_equal(c, counts)
    k, v = parse_histogram_text(format_histogram(hist) + '\n')
    assert np.array_equal(k, keys) and np.allclose(v, hist.values, rtol=5e-6, atol=0)
    assert [len(a) for a in parse_histogram_text('')] == [0, 0]
    with pytest.raises(ValueError, match='bad histogram entry'):
        parse_histogram_text('1:0.5 2-0.5')
    with pytest.raises(ValueError, match='bad histogram entry'):
        parse_histogram_text('x:0.5')


def test_histogram_validation():
    with pytest.raises(ValueError, match='strictly ascending'):
        Histogram(np.array([2, 1]), np.array([1, 1]), 2)
    with pytest.raises(ValueError, match='strictly ascending'):
        Histogram(np.array([1, 1]), np.array([1, 1]), 2)
    with pytest.raises(ValueError, match='> 0'):
        Histogram(np.array([1, 2]), np.array([1, 0]), 2)
    with pytest.raises(ValueError, match='equal length'):
        Histogram(np.array([1, 2]), np.array([1]), 2)
    hist = Histogram([1, 2], [1, 3], 4)
    assert hist == Histogram(np.array([1, 2]), np.array([1, 3]), 4)
    assert hist != Histogram(np.array([1, 3]), np.array([1, 3]), 4)
    with pytest.raises(ValueError):
        hist.keys[0] = 7  # read-only: the dataclass is frozen, so are its arrays


@pytest.mark.parametrize('factor', [1.0, 2.0, 8.0, 0.5, 0.25, math.sqrt(2.0), math.sqrt(3.0), 3.0])
@pytest.mark.parametrize('lo, hi, bins', [(-128.0, 128.0, 28), (0.0, 255.0, 28), (-128.0, 128.0, 7)])
def test_bin_coordinates_equal_the_unfolded_formula_bit_for_bit(factor, lo, hi, bins):
    """The folded binning against ((v * factor) - lo) * (bins - eps) / (hi - lo) on 400,000 values, half
    of them within a few ulps of the responses that land exactly on a bin edge."""
    from place_recognition.cues.crfh_filters import _to_bin_coordinates
    rng = np.random.default_rng(int(factor * 1000) + bins)
    eps = np.finfo(np.float64).eps
    edges = lo + np.arange(-bins, 2 * bins) * (hi - lo) / (bins - eps)         # coordinate k at v * factor
    near = np.repeat(edges / factor, 1000)
    near = near + near * eps * rng.integers(-4, 5, near.size)
    v = np.concatenate([rng.uniform(-4 * (hi - lo), 4 * (hi - lo), 200_000) / factor, near[:200_000]])
    expected = ((v * factor) - lo) * (bins - eps) / (hi - lo)
    got = _to_bin_coordinates(v.copy(), factor, lo, hi, bins)
    np.testing.assert_array_equal(got, expected)


def test_largest_scale_is_accepted_and_quick():
    """The bound (MAX_SCALE, sigma 64 px) itself works on a frame, in well under a second."""
    import time
    assert crfh_format.MAX_SCALE == 4096
    image = np.random.default_rng(0).integers(0, 256, (180, 320, 3), dtype=np.uint8)
    t0 = time.perf_counter()
    for exact in (False, True):
        hist = CRFH('Lxx(4096,28)+Lyy(8,28)', exact=exact).extract(image)
        assert hist.n_pixels == (180 - 30) * (320 - 30)
    assert time.perf_counter() - t0 < 5


@pytest.mark.parametrize('exact', ['yes', 1, None])
def test_exact_must_be_a_boolean(exact):
    """A model file's `exact: "no"` must not silently switch to the oracle path."""
    with pytest.raises(ValueError, match='exact must be true or false'):
        CRFH(exact=exact)
