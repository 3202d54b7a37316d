"""CRFH descriptors and histograms as text: `parse_descriptor` / `format_descriptor`, the sparse `Histogram` and its
text form."""
from __future__ import annotations

import math
import re
import sys
from dataclasses import dataclass
from typing import Iterable

import numpy as np

_DBL_EPSILON = sys.float_info.epsilon
_INT64_MAX = np.iinfo(np.int64).max
_INT32_MIN, _INT32_MAX = int(np.iinfo(np.int32).min), int(np.iinfo(np.int32).max)

# Value range [min, max] mapped onto the bins of one histogram dimension.
_RANGE_L = (0.0, 255.0)
_RANGE_DERIVATIVE = (-128.0, 128.0)



DEFAULT_DESCRIPTOR = "Lxx(8,28)+Lxy(8,28)+Lyy(8,28)+Lxx(2,28)+Lxy(2,28)+Lyy(2,28)"


FILTER_NAMES = ("L", "Lx", "Ly", "Lxx", "Lxy", "Lyy")


# Largest scale (Gaussian variance t) a descriptor may ask for: sigma 64 px, a smoothing radius of
# ceil(3 sigma) = 192 px and a 385-tap kernel, already wider than the frames this package is built for
# (320x240 and smaller) so a coarser scale only measures the zero padding around the image; the
# smoothed crop grows as (H + 6 sigma)(W + 6 sigma) and the work with sigma times that, so without a
# bound a typo such as 1e9 asks for hundreds of GB and 1e7 for minutes per frame. Lxx(4096,28) takes
# about 10 ms on a 320x180 frame.
MAX_SCALE = 4096.0


# Derivative order (x, y) of each filter.
_ORDERS = {"L": (0, 0), "Lx": (1, 0), "Ly": (0, 1), "Lxx": (2, 0), "Lxy": (1, 1), "Lyy": (0, 2)}


# Filter codes of the compiled pass (crfh_jit.crfh_keys).
_KINDS = {name: code for code, name in enumerate(FILTER_NAMES)}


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
