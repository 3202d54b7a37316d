"""CRFH's filtering: the illumination channel, Gaussian kernels and the reference's filtering order, and the binning
of responses."""
from __future__ import annotations

import math
import threading

import cv2
import numpy as np

from place_recognition.cues.crfh_format import _DBL_EPSILON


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
