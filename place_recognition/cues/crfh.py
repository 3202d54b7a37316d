"""Composed Receptive Field Histograms (CRFH): the global visual cue.

A CRFH is a sparse multi-dimensional histogram of the responses of several
scale-normalised Gaussian derivative filters applied to the illumination channel
(Linde & Lindeberg; used as the global cue in Pronobis & Caputo, "Confidence-based
cue integration", section III-C).  This module reproduces the reference C++
implementation (pronobis/rocs) bit for bit when ``exact=True`` (NumPy, every float
operation in the C++ order) and offers a fast path (``exact=False``).  With numba the
fast path is one compiled pass (``crfh_jit.crfh_keys``) that repeats those operations in the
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
the result equals the full-image computation."""
from __future__ import annotations

import cv2
import numpy as np

from place_recognition.cues import compiled, crfh_jit
from place_recognition.cues.crfh_filters import (
    _FILTER2D_MAX_TAPS,
    _L_LUT,
    _WORKSPACE,
    _binning_steps,
    _check_image,
    _correlate_flat,
    _illumination_into,
    _into,
    _to_bin_coordinates,
    _Workspace,
    gaussian_kernel,
)
from place_recognition.cues.crfh_format import (
    _INT32_MAX,
    _INT32_MIN,
    _KINDS,
    DEFAULT_DESCRIPTOR,
    Filter,
    Histogram,
    format_descriptor,
    parse_descriptor,
)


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
        self._plan = _CompiledPlan(self.filters, self._kernels) if not self.exact and compiled.AVAILABLE else None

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
            raise ValueError(f"image of size {width}x{height} leaves no pixel inside the "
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
    """The fast path's one compiled pass (crfh_jit.crfh_keys): its constant arrays, built once per extractor.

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
        crfh_jit.crfh_keys(image, _L_LUT, skip, skip, rows, cols, self.taps, self.radii, self.kinds,
                      self.scale_of, self.m1, self.s1, self.m2, self.dv, self.bins, canvas, vertical,
                      smooth, keys)
        return keys
