"""Composed Receptive Field Histograms (CRFH): the global visual cue.

A CRFH is a sparse multi-dimensional histogram of the responses of several
scale-normalised Gaussian derivative filters applied to the illumination channel
(Linde & Lindeberg; used as the global cue in Pronobis & Caputo, "Confidence-based
cue integration", section III-C).  This module reproduces the reference C++
implementation (pronobis/rocs) bit for bit when ``exact=True`` (NumPy, every float
operation in the C++ order) and offers a fast path (``exact=False``).  With numba the
fast path is one compiled pass (``jit.crfh_keys``) that repeats those operations in the
same order, so it gives the oracle's counts too.  Without numba it smooths with
cv2.filter2D, which on the tested OpenCV build accumulates in the same order and so
gives the same counts; that is not guaranteed by OpenCV, but any difference is confined
to responses within round-off of a bin edge.

Algorithm (see ``shared/data/crfh_oracle/README.md``):

1. L channel of HLS (grey value for grey images), float64.
2. Per scale t (Gaussian variance): separable Gaussian, taps exp(-x^2/(2t)) for
   |x| <= max(ceil(3 sqrt t), 1), normalised by their sequential sum, vertical pass
   first, zero padding.  t = 0 means no smoothing.
3. 3-tap derivatives [-0.5, 0, 0.5] / [1, -2, 1] (correlation) on the smoothed image,
   times sqrt(t) (first order) or t (second order).
4. Only pixels with row and column in [skip, size - skip - 1] are counted.
5. b = trunc((v - min) * (B - DBL_EPSILON) / (max - min)), no clipping;
   key = b_0 + B_0 * (b_1 + B_1 * (...)); value = count / N.

Only the region that feeds the counted pixels is computed (a zero-padded crop), so
the result equals the full-image computation.
"""
from __future__ import annotations

import math
import re
import sys
import threading
from dataclasses import dataclass
from typing import Iterable

import cv2
import numpy as np

from .. import jit

__all__ = [
    "DEFAULT_DESCRIPTOR",
    "FILTER_NAMES",
    "MAX_SCALE",
    "Filter",
    "Histogram",
    "CRFH",
    "parse_descriptor",
    "format_descriptor",
    "illumination",
    "format_histogram",
    "parse_histogram_text",
]

DEFAULT_DESCRIPTOR = "Lxx(8,28)+Lxy(8,28)+Lyy(8,28)+Lxx(2,28)+Lxy(2,28)+Lyy(2,28)"
FILTER_NAMES = ("L", "Lx", "Ly", "Lxx", "Lxy", "Lyy")

# Largest scale (Gaussian variance t) a descriptor may ask for: sigma 64 px, a smoothing radius of
# ceil(3 sigma) = 192 px and a 385-tap kernel, already wider than the frames this package is built for
# (320x240 and smaller) so a coarser scale only measures the zero padding around the image; the
# smoothed crop grows as (H + 6 sigma)(W + 6 sigma) and the work with sigma times that, so without a
# bound a typo such as 1e9 asks for hundreds of GB and 1e7 for minutes per frame. Lxx(4096,28) takes
# about 10 ms on a 320x180 frame.
MAX_SCALE = 4096.0
_DBL_EPSILON = sys.float_info.epsilon
_INT64_MAX = np.iinfo(np.int64).max
_INT32_MIN, _INT32_MAX = int(np.iinfo(np.int32).min), int(np.iinfo(np.int32).max)
# Value range [min, max] mapped onto the bins of one histogram dimension.
_RANGE_L = (0.0, 255.0)
_RANGE_DERIVATIVE = (-128.0, 128.0)
# Derivative order (x, y) of each filter.
_ORDERS = {"L": (0, 0), "Lx": (1, 0), "Ly": (0, 1), "Lxx": (2, 0), "Lxy": (1, 1), "Lyy": (0, 2)}
# Filter codes of the compiled pass (jit.crfh_keys).
_KINDS = {name: code for code, name in enumerate(FILTER_NAMES)}


# --------------------------------------------------------------------------- descriptor

@dataclass(frozen=True)
class Filter:
    """One histogram dimension: filter `name` at Gaussian variance `scale`, `bins` bins."""

    name: str
    scale: float
    bins: int

    @property
    def value_range(self) -> tuple[float, float]:
        """[min, max] of the response mapped onto the bins."""
        return _RANGE_L if self.name == "L" else _RANGE_DERIVATIVE

    @property
    def order(self) -> int:
        """Total derivative order (0, 1 or 2): the response is multiplied by t**(order/2)."""
        return sum(_ORDERS[self.name])

    @property
    def factor(self) -> float:
        """Scale normalisation of the response: t for second, sqrt(t) for first derivatives, 1 for L."""
        if not self.order:
            return 1.0
        return self.scale if self.order == 2 else math.sqrt(self.scale)


_FILTER_RE = re.compile(r"^([A-Za-z]+)\(([^()]*)\)$")
_SCALE_RE = re.compile(r"^[+-]?(?:[0-9]+\.?[0-9]*|\.[0-9]+)(?:[eE][+-]?[0-9]+)?$")  # ASCII only
_BINS_RE = re.compile(r"^[+-]?[0-9]+$")
_TERM_SPLIT_RE = re.compile(r"\+(?![^()]*\))")


def parse_descriptor(text: str) -> tuple[Filter, ...]:
    """Parse a descriptor string such as ``"Lxx(8,28)+Lxy(8,28)"`` into filters.

    Whitespace is ignored. Raises ValueError (one line naming the bad part) for unknown
    filter names, malformed or non-finite numbers, scale < 0 or > MAX_SCALE (4096: see there
    why), bins < 1, an empty string or a total number of bins that does not fit in an int64 key.
    """
    if not isinstance(text, str):
        raise ValueError(f"descriptor must be a string, got {type(text).__name__}")
    compact = re.sub(r"\s+", "", text)
    if not compact:
        raise ValueError("empty CRFH descriptor (expected e.g. 'Lxx(8,28)+Lyy(8,28)')")
    filters = []
    total_bins = 1
    for part in _TERM_SPLIT_RE.split(compact):  # '+' outside parentheses ('1e+1' is fine)
        if not part:
            raise ValueError(f"empty filter term in descriptor {text!r} (stray '+')")
        match = _FILTER_RE.match(part)
        if match is None:
            raise ValueError(
                f"malformed filter {part!r} in descriptor {text!r} "
                f"(expected Name(scale,bins) terms joined by '+')")
        name, args = match.group(1), match.group(2).split(",")
        if name not in FILTER_NAMES:
            raise ValueError(f"unknown filter {name!r} in descriptor {text!r} "
                             f"(expected one of {', '.join(FILTER_NAMES)})")
        if len(args) != 2:
            raise ValueError(
                f"filter {part!r} in descriptor {text!r} needs exactly two numbers (scale,bins)")
        if not _SCALE_RE.match(args[0]):
            raise ValueError(f"bad scale {args[0]!r} in {part!r} of descriptor {text!r} "
                             f"(expected a number >= 0)")
        scale = float(args[0])
        if not math.isfinite(scale) or scale < 0:
            raise ValueError(
                f"scale must be a finite number >= 0, got {args[0]!r} in {part!r} "
                f"of descriptor {text!r}")
        if scale > MAX_SCALE:
            raise ValueError(
                f"scale {args[0]} in {part!r} of descriptor {text!r} is above the largest, "
                f"{MAX_SCALE:g} (a Gaussian of sigma {math.sqrt(MAX_SCALE):g} px, wider than the frames)")
        if not _BINS_RE.match(args[1]):
            raise ValueError(f"bad bin count {args[1]!r} in {part!r} of descriptor {text!r} "
                             f"(expected an integer >= 1)")
        bins = int(args[1])
        if bins < 1:
            raise ValueError(
                f"bin count must be >= 1, got {bins} in {part!r} of descriptor {text!r}")
        total_bins *= bins
        if total_bins > _INT64_MAX:
            raise ValueError(
                f"too many bins in descriptor {text!r}: product of bin counts exceeds int64")
        filters.append(Filter(name, scale, bins))
    return tuple(filters)


def _format_scale(scale: float) -> str:
    """'%g' (8 -> '8'), or the shortest exact repr when '%g' would round the value."""
    text = f"{scale:g}"
    return text if float(text) == scale else repr(float(scale))


def format_descriptor(filters: Iterable[Filter]) -> str:
    """Canonical descriptor text of `filters` (inverse of parse_descriptor), e.g. 'Lxx(8,28)'."""
    return "+".join(f"{f.name}({_format_scale(f.scale)},{f.bins})" for f in filters)


# --------------------------------------------------------------------------- histogram

@dataclass(frozen=True)
class Histogram:
    """Sparse, ordered CRFH histogram: non-empty bins only, keys strictly ascending."""

    keys: np.ndarray
    counts: np.ndarray
    n_pixels: int

    def __post_init__(self) -> None:
        keys = np.asarray(self.keys)
        counts = np.asarray(self.counts)
        if keys.ndim != 1 or counts.shape != keys.shape:
            raise ValueError(f"keys and counts must be 1-D of equal length, got shapes "
                             f"{keys.shape} and {counts.shape}")
        keys = np.array(keys, dtype=np.int64)        # own copies: made read-only below
        counts = np.array(counts, dtype=np.int64)
        if keys.size > 1 and not np.all(keys[1:] > keys[:-1]):
            raise ValueError("histogram keys must be strictly ascending")
        if counts.size and counts.min() <= 0:
            raise ValueError("histogram counts must be > 0 (sparse histogram)")
        if int(self.n_pixels) <= 0:
            raise ValueError(f"n_pixels must be > 0, got {self.n_pixels}")
        keys.flags.writeable = False
        counts.flags.writeable = False
        object.__setattr__(self, "keys", keys)
        object.__setattr__(self, "counts", counts)
        object.__setattr__(self, "n_pixels", int(self.n_pixels))

    @property
    def values(self) -> np.ndarray:
        """Normalised bin values, counts / n_pixels (float64, sums to 1)."""
        return self.counts / float(self.n_pixels)

    def __len__(self) -> int:
        return int(self.keys.size)

    def __eq__(self, other: object) -> bool:
        if not isinstance(other, Histogram):
            return NotImplemented
        return (self.n_pixels == other.n_pixels and np.array_equal(self.keys, other.keys)
                and np.array_equal(self.counts, other.counts))

    __hash__ = None  # type: ignore[assignment]  # holds arrays: not hashable


def format_histogram(hist: Histogram, counts: bool = False) -> str:
    """The oracle text format: ``"key:value "`` pairs, trailing space, no newline.

    Values are printed like C++'s default ostream (6 significant digits, '%g');
    with ``counts=True`` the integer pixel counts are printed instead.
    """
    keys = hist.keys.tolist()
    if counts:
        return "".join(f"{k}:{c} " for k, c in zip(keys, hist.counts.tolist()))
    return "".join(f"{k}:{v:g} " for k, v in zip(keys, hist.values.tolist()))


def parse_histogram_text(text: str) -> tuple[np.ndarray, np.ndarray]:
    """Parse ``"key:value key:value ..."`` text into (int64 keys, float64 values)."""
    pairs = text.split()
    keys = np.empty(len(pairs), dtype=np.int64)
    values = np.empty(len(pairs), dtype=np.float64)
    for i, pair in enumerate(pairs):
        key, sep, value = pair.partition(":")
        if not sep:
            raise ValueError(f"bad histogram entry {pair!r} (expected key:value)")
        try:
            keys[i] = int(key)
            values[i] = float(value)
        except ValueError:
            raise ValueError(f"bad histogram entry {pair!r} (expected key:value)") from None
    return keys, values


# --------------------------------------------------------------------------- illumination

def _illumination_lut() -> np.ndarray:
    """L of HLS for every (max, min) pair of 8-bit channels, as OpenCV's 8-bit BGR2HLS.

    OpenCV computes l = (max/255 + min/255) / 2 with x/255 evaluated as x * (1.f/255.f)
    in float32 and stores round-half-even(l * 255.f); the table holds that value.
    """
    scaled = np.arange(256, dtype=np.float32) * (np.float32(1.0) / np.float32(255.0))
    light = (scaled[:, None] + scaled[None, :]) * np.float32(0.5) * np.float32(255.0)
    return np.rint(light).astype(np.float64).ravel()


_L_LUT = _illumination_lut()


class _Workspace(threading.local):
    """Per-thread scratch buffers reused across frames.

    Fresh ~0.5 MB NumPy temporaries cost a page fault per 4 KiB on every frame
    (about 1200 faults, >2 ms per 320x240 frame here); reusing buffers removes
    that.  Buffers above _CACHE_LIMIT elements are not kept, to bound memory.
    """

    def __init__(self) -> None:
        self.buffers: dict = {}
        self.zeroed: dict = {}      # buffer name -> geometry whose outside is known to be zero

    def get(self, name: object, size: int, dtype: type = np.float64) -> np.ndarray:
        """A 1-D buffer of `size` elements (uninitialised contents)."""
        if size > _CACHE_LIMIT:
            return np.empty(size, dtype)
        buf = self.buffers.get(name)
        if buf is None or buf.size < size or buf.dtype != dtype:
            buf = np.empty(size, dtype)
            self.buffers[name] = buf
        return buf[:size]


_FILTER2D_MAX_TAPS = 50  # cv2.filter2D uses a DFT for float64 kernels of >= 50 taps
_CACHE_LIMIT = 1 << 20  # elements (8 MB of float64) per cached buffer
_WORKSPACE = _Workspace()


def _into(dst: np.ndarray, result: np.ndarray) -> np.ndarray:
    """Make sure an OpenCV call given ``dst=`` wrote there (it may reallocate instead)."""
    if result is not dst:
        np.copyto(dst, result.reshape(dst.shape))
    return dst


def _is_power_of_two(x: float) -> bool:
    """x == 2**k for an integer k (then multiplying or dividing by x is exact in binary floating point)."""
    return x > 0 and math.isfinite(x) and math.frexp(x)[0] == 0.5


def _binning_steps(factor: float, lo: float, hi: float, bins: int) -> tuple[float, float, float, float]:
    """(m1, s1, m2, d) with ((v * m1 - s1) * m2) / d, bit for bit, equal to the reference's binning
    ((v * factor) - lo) * (bins - DBL_EPSILON) / (hi - lo).

    Folding the steps into one multiply-add would move values at bin edges. But scaling by a power of
    two is exact and commutes with rounding, so where the factor (t = 2, 8) or the span (256) is one,
    steps fold without changing a bit: (v*p - lo) == p*(v - lo/p) and x*c/p == x*(c/p). The folded
    steps become multiplications and divisions by 1, which are exact.
    """
    span = hi - lo
    if _is_power_of_two(factor):
        m1, s1, scale = 1.0, lo / factor, factor * (bins - _DBL_EPSILON)
    else:
        m1, s1, scale = factor, lo, bins - _DBL_EPSILON
    if _is_power_of_two(span):
        return m1, s1, scale / span, 1.0
    return m1, s1, scale, span


def _to_bin_coordinates(v: np.ndarray, factor: float, lo: float, hi: float, bins: int) -> np.ndarray:
    """In place: v <- ((v * factor) - lo) * (bins - DBL_EPSILON) / (hi - lo), bit for bit in the
    reference's order (with the exact folds of `_binning_steps`)."""
    m1, s1, m2, d = _binning_steps(factor, lo, hi, bins)
    if m1 != 1.0:
        np.multiply(v, m1, out=v)
    np.subtract(v, s1, out=v)
    np.multiply(v, m2, out=v)
    if d != 1.0:
        np.divide(v, d, out=v)
    return v


def _check_image(image: np.ndarray) -> None:
    """ValueError unless `image` is HxW or HxWx3 uint8."""
    if not isinstance(image, np.ndarray):
        raise ValueError(f"image must be a numpy array, got {type(image).__name__}")
    if image.dtype != np.uint8:
        raise ValueError(f"image must be uint8 (8-bit grey or BGR), got dtype {image.dtype}")
    if not (image.ndim == 2 or (image.ndim == 3 and image.shape[2] == 3)):
        raise ValueError(f"image must be HxW (grey) or HxWx3 (BGR), got shape {image.shape}")


def _illumination_into(image: np.ndarray, out: np.ndarray, ws: _Workspace) -> np.ndarray:
    """illumination(image) written into the float64 array `out` (same HxW), no allocation."""
    if image.ndim == 2:
        np.copyto(out, image)
        return out
    n = image.shape[0] * image.shape[1]
    shape = image.shape[:2]
    hi = ws.get("l_hi", n, np.uint8).reshape(shape)
    lo = ws.get("l_lo", n, np.uint8).reshape(shape)
    pair = ws.get("l_pair", 2 * n, np.uint8).reshape(shape + (2,))
    index = ws.get("l_index", n, np.intp).reshape(shape)
    blue, green, red = cv2.split(image)          # planar copies: faster than strided ops
    _into(hi, cv2.max(blue, green, dst=hi))
    _into(hi, cv2.max(hi, red, dst=hi))
    _into(lo, cv2.min(blue, green, dst=lo))
    _into(lo, cv2.min(lo, red, dst=lo))
    # Little-endian uint16 of the (lo, hi) byte pair is the table index hi * 256 + lo.
    _into(pair, cv2.merge([lo, hi], dst=pair))
    np.copyto(index, pair.view("<u2")[..., 0])
    np.take(_L_LUT, index, out=out, mode="clip")  # indices are always in range
    return out


def illumination(image: np.ndarray) -> np.ndarray:
    """Illumination channel (L of HLS) of an 8-bit image as float64.

    Accepts HxW uint8 grey (returned as is) or HxWx3 uint8 BGR as cv2.imread gives;
    equals OpenCV's 8-bit BGR2HLS L, which the reference uses.
    """
    _check_image(image)
    return _illumination_into(image, np.empty(image.shape[:2]), _Workspace())


# --------------------------------------------------------------------------- filtering

def gaussian_radius(scale: float) -> int:
    """Kernel half-width max(ceil(3*sigma), 1) for variance `scale` (0 for no smoothing)."""
    return 0 if scale == 0 else max(math.ceil(3.0 * math.sqrt(scale)), 1)


def gaussian_kernel(scale: float) -> np.ndarray:
    """Normalised Gaussian taps exp(-x^2/(2t)), x = -r..r, as the reference computes them.

    libm exp (math.exp) and a sequential sum, so the taps match the C++ code exactly.
    Scale 0 gives the identity kernel [1].
    """
    radius = gaussian_radius(scale)
    if radius == 0:
        return np.ones(1)
    taps = [math.exp(-(x * x) / (2.0 * scale)) for x in range(-radius, radius + 1)]
    total = 0.0
    for tap in taps:
        total += tap
    return np.array([tap / total for tap in taps], dtype=np.float64)


def _correlate_flat(src: np.ndarray, kernel: np.ndarray, step: int, out: np.ndarray,
                    tmp: np.ndarray) -> None:
    """out[q] = sum_d src[q + d*step] * kernel[d] over len(out), in the reference's order.

    ((0 + s0*k0) + s1*k1) + ...: one whole-array multiply and add per tap, ascending,
    so every sample sees the float64 operations of the C++ loop (zero samples add +0,
    a no-op).  `step` 1 is a horizontal pass on a row-major buffer, `step` = row
    length a vertical one; all slices are 1-D contiguous, the fastest NumPy path.
    """
    n = out.size
    for d, weight in enumerate(kernel.tolist()):
        window = src[d * step:d * step + n]
        if d == 0:
            np.multiply(window, weight, out=out)
        else:
            np.multiply(window, weight, out=tmp)
            np.add(out, tmp, out=out)


class CRFH:
    """CRFH extractor. exact=True: bit-exact reference order in NumPy (oracle counts);
    exact=False: fast.

    exact=False runs the compiled pass (numba; the same operations in the same order,
    so the same counts) when numba is available.  Otherwise it smooths with two 1-D
    cv2.filter2D passes (cv2.sepFilter2D for kernels of 50+ taps), and everything after
    the smoothing is shared with exact=True.  responses() always uses the NumPy/OpenCV code.

    Only the part of the image that feeds the counted pixels is processed.  Every
    intermediate is a flat row-major buffer with one common row length (the
    "canvas": region width + a margin), so shifts along x and y are 1-D slices.
    """

    def __init__(self, descriptor: str = DEFAULT_DESCRIPTOR, skip_border: int = 15,
                 exact: bool = False) -> None:
        self.filters: tuple[Filter, ...] = parse_descriptor(descriptor)
        self.descriptor: str = format_descriptor(self.filters)
        if isinstance(skip_border, bool) or not isinstance(skip_border, (int, np.integer)) \
                or skip_border < 0:
            raise ValueError(f"skip_border must be an integer >= 0, got {skip_border!r}")
        self.skip_border: int = int(skip_border)
        if not isinstance(exact, (bool, np.bool_)):
            raise ValueError(f"exact must be true or false, got {exact!r}")
        self.exact: bool = bool(exact)
        self._kernels = {f.scale: gaussian_kernel(f.scale) for f in self.filters}
        self._margin = max(k.size // 2 for k in self._kernels.values()) + 1
        self._plan = _CompiledPlan(self.filters, self._kernels) if not self.exact and jit.AVAILABLE else None

    # ------------------------------------------------------------------ config

    def config(self) -> dict:
        """JSON-serialisable settings; CRFH.from_config(c.config()) rebuilds the extractor."""
        return {"descriptor": self.descriptor, "skip_border": self.skip_border, "exact": self.exact}

    @classmethod
    def from_config(cls, cfg: dict) -> "CRFH":
        """Build an extractor from a config() dict (missing keys take the defaults)."""
        unknown = set(cfg) - {"descriptor", "skip_border", "exact"}
        if unknown:
            raise ValueError(f"unknown CRFH config keys: {', '.join(sorted(unknown))}")
        return cls(descriptor=cfg.get("descriptor", DEFAULT_DESCRIPTOR),
                   skip_border=cfg.get("skip_border", 15), exact=cfg.get("exact", False))

    def __repr__(self) -> str:
        return (f"CRFH(descriptor={self.descriptor!r}, skip_border={self.skip_border}, "
                f"exact={self.exact})")

    # ------------------------------------------------------------------ filtering

    def _smooth(self, light: np.ndarray, origin: tuple[int, int], shape: tuple[int, int],
                rows: tuple[int, int], cols: tuple[int, int], width: int, scale: float,
                ws: _Workspace) -> tuple[np.ndarray, int]:
        """Gaussian-smoothed L on image rows [r0-1, r1+1), cols [c0-1, c1+1).

        `light` is the L channel of the image part starting at `origin` (it must
        cover the kernel support inside the image); `shape` is the full image size.
        Returns (flat buffer, base): smoothed pixel (r0-1+i, c0-1+j) is at
        buffer[base + i*width + j].  Samples outside the image are zero, both in the
        Gaussian's input and in the smoothed result (the derivatives' zero padding),
        so the values equal the full-image computation.  The buffer has at least two
        readable elements past the last smoothed row.
        """
        height, img_width = shape
        oy, ox = origin
        kernel = self._kernels[scale]
        radius = kernel.size // 2
        (r0, r1), (c0, c1) = rows, cols
        rows_s = r1 - r0 + 2                      # smoothed rows incl. the 1-pixel margin
        rows_p = rows_s + 2 * radius              # Gaussian input rows
        top, left = r0 - 1 - radius, c0 - 1 - radius  # image coords of padded[0, 0]
        padded_flat = ws.get(("padded", radius), rows_p * width + 2)
        # In-image part of the padded window (columns past the kernel support of the
        # region only feed the canvas margin and may lie outside `light`: left 0).
        ia, ib = max(top, 0), min(top + rows_p, height, oy + light.shape[0])
        ja, jb = max(left, 0), min(left + width, img_width, ox + light.shape[1])
        # The zeros around the copied window survive from the previous frame of the same
        # geometry in the same buffer (only the window is ever written): skip the fill then.
        geometry = (padded_flat.__array_interface__["data"][0], padded_flat.size, width,
                    ia - top, ib - top, ja - left, jb - left)
        if ws.zeroed.get(("padded", radius)) != geometry:
            padded_flat.fill(0.0)
            ws.zeroed[("padded", radius)] = geometry
        padded = padded_flat[:rows_p * width].reshape(rows_p, width)
        padded[ia - top:ib - top, ja - left:jb - left] = light[ia - oy:ib - oy, ja - ox:jb - ox]
        if radius == 0:
            flat, base = padded_flat, 0
        elif self.exact:
            n = rows_s * width
            vertical = ws.get("vertical", n)
            tmp = ws.get("tmp", n)
            _correlate_flat(padded_flat, kernel, width, vertical, tmp)
            flat = ws.get(("smooth", scale), n + 2)
            flat[n - 2 * radius:] = 0.0           # tail the horizontal pass leaves unset
            _correlate_flat(vertical, kernel, 1, flat[:n - 2 * radius], tmp[:n - 2 * radius])
            base = 0
        elif kernel.size < _FILTER2D_MAX_TAPS:
            # Two 1-D cv2.filter2D passes: OpenCV's generic Filter2D accumulates the
            # taps in kernel order from 0, like the reference, so on this build the
            # result is bit-identical to exact=True (verified by the tests), at ~60%
            # more cost than sepFilter2D, whose symmetric-kernel sums round otherwise.
            vertical = ws.get("vertical", rows_p * width).reshape(rows_p, width)
            _into(vertical, cv2.filter2D(padded, cv2.CV_64F, kernel.reshape(-1, 1),
                                         dst=vertical, borderType=cv2.BORDER_CONSTANT))
            flat = ws.get(("smooth", scale), rows_s * width + radius + 2)
            flat[rows_s * width:] = 0.0
            dst = flat[:rows_s * width].reshape(rows_s, width)
            _into(dst, cv2.filter2D(vertical[radius:radius + rows_s], cv2.CV_64F,
                                    kernel.reshape(1, -1), dst=dst,
                                    borderType=cv2.BORDER_CONSTANT))
            base = radius
        else:
            # Long kernels would make filter2D switch to a DFT: use the separable filter.
            flat = ws.get(("smooth", scale), rows_p * width)
            dst = flat.reshape(rows_p, width)
            _into(dst, cv2.sepFilter2D(padded, cv2.CV_64F, kernel, kernel, dst=dst,
                                       borderType=cv2.BORDER_CONSTANT))
            base = radius * width + radius
        # The smoothed signal is zero outside the image (only when the region touches it).
        if r0 < 1 or c0 < 1 or r1 + 1 > height or c1 + 1 > img_width:
            view = flat[base:base + rows_s * width].reshape(rows_s, width)
            view[:max(0, 1 - r0)] = 0.0
            view[max(0, height - r0 + 1):] = 0.0
            view[:, :max(0, 1 - c0)] = 0.0
            view[:, max(0, img_width - c0 + 1):] = 0.0
        return flat, base

    @staticmethod
    def _derivative(flat: np.ndarray, base: int, width: int, n: int, name: str,
                    out: np.ndarray, ws: _Workspace) -> np.ndarray:
        """3-tap derivative `name` of a smoothed buffer into out[:n] (row stride `width`).

        Written in the reference's accumulation order: first derivative
        (0 + a*-0.5) + b*0 + c*0.5 == (c - a) * 0.5 exactly; second derivative
        ((0 + a) + b*-2) + c == (a - 2b) + c; Lxy = x kernel, then y kernel.
        """
        c = base + width + 1                     # buffer index of output pixel 0
        centre = flat[c:c + n]
        if name == "L":
            np.copyto(out, centre)
        elif name in ("Lx", "Ly"):
            s = 1 if name == "Lx" else width
            np.subtract(flat[c + s:c + s + n], flat[c - s:c - s + n], out=out)
            np.multiply(out, 0.5, out=out)
        elif name in ("Lxx", "Lyy"):
            s = 1 if name == "Lxx" else width
            np.multiply(centre, 2.0, out=out)
            np.subtract(flat[c - s:c - s + n], out, out=out)
            np.add(out, flat[c + s:c + s + n], out=out)
        else:  # Lxy
            m = n + 2 * width                    # dx on the smoothed rows 0 .. rows+1
            dx = ws.get("dx", m)
            np.subtract(flat[base + 2:base + 2 + m], flat[base:base + m], out=dx)
            np.multiply(dx, 0.5, out=dx)
            np.subtract(dx[2 * width:2 * width + n], dx[:n], out=out)
            np.multiply(out, 0.5, out=out)
        return out

    def _compute(self, image: np.ndarray, rows: tuple[int, int], cols: tuple[int, int],
                 bin_values: bool, ws: _Workspace) -> tuple[list[np.ndarray], int]:
        """Per filter a flat buffer (row stride `width`) over image rows/cols [a, b).

        bin_values=False: the scale-normalised responses.  bin_values=True: the
        untruncated bin coordinates (v - min) * (B - DBL_EPSILON) / (max - min).
        Returns (buffers, width); the buffers live in `ws`.
        """
        (r0, r1), (c0, c1) = rows, cols
        margin = self._margin
        width = (c1 - c0) + 2 * margin
        # Only the part of the image that feeds the region is converted to L.
        height, img_width = image.shape[:2]
        ia, ib = max(r0 - margin, 0), min(r1 + margin, height)
        ja, jb = max(c0 - margin, 0), min(c1 + margin, img_width)
        light = ws.get("light", (ib - ia) * (jb - ja)).reshape(ib - ia, jb - ja)
        _illumination_into(image[ia:ib, ja:jb], light, ws)
        n = (r1 - r0) * width
        smoothed = {t: self._smooth(light, (ia, ja), (height, img_width), rows, cols, width, t, ws)
                    for t in self._kernels}
        out = []
        for k, f in enumerate(self.filters):
            flat, base = smoothed[f.scale]
            v = self._derivative(flat, base, width, n, f.name, ws.get(("response", k), n), ws)
            lo, hi = f.value_range
            factor = f.factor
            if not bin_values:
                if f.order:
                    np.multiply(v, factor, out=v)
                out.append(v)
                continue
            _to_bin_coordinates(v, factor, lo, hi, f.bins)
            out.append(v)
        return out, width

    def responses(self, image: np.ndarray) -> list[np.ndarray]:
        """Float64 scale-normalised responses, one per filter, full image size.

        These are the values that get binned (the skip border is not applied);
        meant for inspection and for tests against the reference.
        """
        _check_image(image)
        height, width = image.shape[:2]
        if height == 0 or width == 0:
            raise ValueError(f"empty image of shape {image.shape}")
        flats, stride = self._compute(image, (0, height), (0, width), False, _Workspace())
        return [f[:height * stride].reshape(height, stride)[:, :width].copy() for f in flats]

    # ------------------------------------------------------------------ histogram

    def extract(self, image: np.ndarray) -> Histogram:
        """CRFH of `image` (HxW grey or HxWx3 BGR uint8) over the pixels inside the skip border."""
        _check_image(image)
        height, width = image.shape[:2]
        skip = self.skip_border
        if height - 2 * skip < 1 or width - 2 * skip < 1:
            raise ValueError(f"image of size {height}x{width} leaves no pixel inside the "
                             f"skip border of {skip} pixels (needs at least "
                             f"{2 * skip + 1}x{2 * skip + 1})")
        ws = _WORKSPACE
        rows, cols = height - 2 * skip, width - 2 * skip
        if self._plan is not None:
            valid = self._plan.keys(image, skip, rows, cols, ws)
        else:
            coords, stride = self._compute(image, (skip, height - skip), (skip, width - skip), True, ws)
            # Key = b_0 + B_0*(b_1 + B_1*(...)), Horner from the last dimension; the cast
            # truncates toward zero like the C++ one (no clipping).
            n = rows * stride
            keys = ws.get("keys", n, np.int64)
            bins = ws.get("bins", n, np.int64)
            np.copyto(keys, coords[-1], casting="unsafe")
            for f, coord in zip(reversed(self.filters[:-1]), reversed(coords[:-1])):
                np.multiply(keys, f.bins, out=keys)
                np.copyto(bins, coord, casting="unsafe")
                np.add(keys, bins, out=keys)
            valid = keys.reshape(rows, stride)[:, :cols]   # without the canvas margin
        # Sort in int32 when the keys allow it (about 2x faster).
        small = _INT32_MIN <= valid.min() and valid.max() <= _INT32_MAX
        counted = ws.get("counted32" if small else "counted", rows * cols,
                         np.int32 if small else np.int64)
        np.copyto(counted.reshape(rows, cols), valid, casting="unsafe")
        counted.sort()
        starts = ws.get("starts", counted.size, np.bool_)
        starts[0] = True
        np.not_equal(counted[1:], counted[:-1], out=starts[1:])
        first = np.flatnonzero(starts)
        return Histogram(counted[first], np.diff(first, append=counted.size), counted.size)

    __call__ = extract


class _CompiledPlan:
    """The fast path's one compiled pass (jit.crfh_keys): its constant arrays, built once per extractor.

    It repeats the exact path's float64 operations in the same order, so its keys equal exact=True's bit
    for bit (tested on the oracle images and the robot frames); about a quarter of the two filter2D
    passes' cost, because the image is read once and no intermediate makes a trip through memory.
    """

    def __init__(self, filters: tuple[Filter, ...], kernels: dict) -> None:
        scales = list(kernels)
        width = max(k.size for k in kernels.values())
        self.taps = np.zeros((len(scales), width))
        for s, t in enumerate(scales):
            self.taps[s, :kernels[t].size] = kernels[t]
        self.radii = np.array([kernels[t].size // 2 for t in scales], np.int64)
        self.radius = int(self.radii.max())
        self.kinds = np.array([_KINDS[f.name] for f in filters], np.int64)
        self.scale_of = np.array([scales.index(f.scale) for f in filters], np.int64)
        steps = np.array([_binning_steps(f.factor, *f.value_range, f.bins) for f in filters])
        self.m1, self.s1, self.m2, self.dv = (np.ascontiguousarray(c) for c in steps.T)
        self.bins = np.array([f.bins for f in filters], np.int64)
        self.keys(np.zeros((3, 3, 3), np.uint8), 1, 1, 1, _Workspace())   # compile (or load) now

    def keys(self, image: np.ndarray, skip: int, rows: int, cols: int, ws: _Workspace) -> np.ndarray:
        """(rows, cols) int64 keys of the pixels inside the skip border (a view of a scratch buffer)."""
        image = np.ascontiguousarray(image)
        if image.ndim == 2:
            image = image[:, :, None]
        big = 2 * self.radius + 2
        canvas = ws.get("jit_canvas", (rows + big) * (cols + big)).reshape(rows + big, cols + big)
        vertical = ws.get("jit_vertical", cols + big)
        smooth = ws.get("jit_smooth", self.radii.size * (rows + 2) * (cols + 2)).reshape(
            self.radii.size, rows + 2, cols + 2)
        keys = ws.get("jit_keys", rows * cols, np.int64).reshape(rows, cols)
        jit.crfh_keys(image, _L_LUT, skip, skip, rows, cols, self.taps, self.radii, self.kinds,
                      self.scale_of, self.m1, self.s1, self.m2, self.dv, self.bins, canvas, vertical,
                      smooth, keys)
        return keys
