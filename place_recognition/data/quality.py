"""Uninformative frames: cheap image statistics that say a frame holds too little to classify.

A lens cap, lights off, a camera pointed into a lamp or a frame smeared by fast motion still yields a
CRFH histogram and SVM scores, and the SVMs then answer confidently about nothing. `assess` looks at
the grey image before anything is classified and names what is wrong with it, so the cascade decides
`unknown` for such a frame, never confident, and spends no SIFT on it.

The statistics are computed on the grey image shrunk (area averaging) to at most `WORK_WIDTH` pixels
wide, so they do not depend on the camera resolution and cost about 0.1 ms:

* `p05`, `p95`: 5th and 95th percentile of the grey levels (0..255);
* `std`: standard deviation of the grey levels (contrast);
* `clipped`: fraction of pixels at 0..2 or 253..255 (under- or over-exposed);
* `sharpness`: mean |dI/dx| + |dI/dy| (central differences, grey levels per working pixel), which
  falls with blur and with flat content.

A frame is uninformative for each reason it meets (thresholds in `DEFAULT_THRESHOLDS`):
`dark` (p95 < 40: nearly all of it is black), `bright` (p05 > 215: nearly all of it is white),
`clipped` (more than 60 % of the pixels saturated), `flat` (std < 6: uniform), `blurred`
(sharpness < 3.0). On the 1000 real 320x180 frames of `multifloor` p95 >= 170, std >= 32.7,
clipped <= 0.17 and sharpness >= 7.2 (none is flagged); a Gaussian blur of sigma 8 / 16 / 24 px
flags 19 % / 95 % / 100 % of its 500 test frames (measured in the README).
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Sequence

import cv2
import numpy as np

WORK_WIDTH = 160
DEFAULT_THRESHOLDS = {
    'dark_p95': 40.0,        # dark: 95th percentile of grey below this
    'bright_p05': 215.0,     # bright: 5th percentile of grey above this
    'clipped': 0.6,          # clipped: fraction of pixels at 0..2 or 253..255 above this
    'flat_std': 6.0,         # flat: grey standard deviation below this
    'blur_sharpness': 3.0,   # blurred: mean absolute gradient below this
}
REASONS = ('dark', 'bright', 'clipped', 'flat', 'blurred')


@dataclass
class ImageQuality:
    """The statistics of one frame and the reasons (if any) it is uninformative."""

    p05: float
    p95: float
    std: float
    clipped: float
    sharpness: float
    reasons: list[str] = field(default_factory=list)

    @property
    def uninformative(self) -> bool:
        return bool(self.reasons)

    def to_dict(self) -> dict:
        return {'p05': float(self.p05), 'p95': float(self.p95), 'std': float(self.std),
                'clipped': float(self.clipped), 'sharpness': float(self.sharpness), 'reasons': list(self.reasons)}

    @classmethod
    def from_dict(cls, d: dict) -> 'ImageQuality':
        """Rebuild a `to_dict()` document (ValueError when malformed)."""
        try:
            q = cls(float(d['p05']), float(d['p95']), float(d['std']), float(d['clipped']), float(d['sharpness']),
                    [str(r) for r in d.get('reasons', [])])
        except (KeyError, TypeError, ValueError, AttributeError) as e:
            raise ValueError(f'malformed image quality ({type(e).__name__}: {e})') from None
        unknown = set(q.reasons) - set(REASONS)
        if unknown:
            raise ValueError(f'unknown image quality reason {sorted(unknown)[0]!r}')
        return q


def check_thresholds(thresholds: dict | None) -> dict:
    """DEFAULT_THRESHOLDS updated with `thresholds` (ValueError for unknown keys or non-numbers)."""
    out = dict(DEFAULT_THRESHOLDS)
    for key, value in (thresholds or {}).items():
        if key not in DEFAULT_THRESHOLDS:
            raise ValueError(f"unknown image quality threshold {key!r} "
                             f"(expected one of {', '.join(DEFAULT_THRESHOLDS)})")
        value = float(value)
        if not np.isfinite(value):
            raise ValueError(f'image quality threshold {key} must be finite, got {value}')
        out[key] = value
    return out


BLUR_SHARE = 0.75         # a frame is blurred below this share of the training frames' sharpness (1st percentile)


def calibrate_thresholds(sharpness: Sequence[float] | None) -> dict:
    """The thresholds of a model trained on frames of these sharpnesses: the defaults, with the blur threshold
    lowered to `BLUR_SHARE` of the training frames' 1st percentile when that is below it. A model trained
    on frames smeared by motion decides such frames as well as its others (it was trained on them), so a
    frame is blurred only when it is clearly blurrier than what the model learned from."""
    out = dict(DEFAULT_THRESHOLDS)
    v = np.asarray([] if sharpness is None else sharpness, np.float64)
    v = v[np.isfinite(v)]
    if v.size:
        out['blur_sharpness'] = float(min(out['blur_sharpness'], BLUR_SHARE * np.percentile(v, 1)))
    return out


def _grey_small(image: np.ndarray) -> np.ndarray:
    if image.dtype != np.uint8 or image.ndim not in (2, 3) or image.size == 0:
        raise ValueError(f'expected a non-empty uint8 grey or BGR image, got {image.dtype} array of shape '
                         f'{image.shape}')
    grey = cv2.cvtColor(image, cv2.COLOR_BGR2GRAY) if image.ndim == 3 and image.shape[2] == 3 else (
        image if image.ndim == 2 else image[:, :, 0])
    h, w = grey.shape
    if w > WORK_WIDTH:
        size = (WORK_WIDTH, max(1, round(h * WORK_WIDTH / w)))
        grey = cv2.resize(grey, size, interpolation=cv2.INTER_AREA)
    return grey


def assess(image: np.ndarray, thresholds: dict | None = None) -> ImageQuality:
    """Statistics of a BGR (or grey) uint8 frame and its uninformative reasons (see the module docstring)."""
    t = DEFAULT_THRESHOLDS if thresholds is None else thresholds
    grey = _grey_small(image)
    hist = cv2.calcHist([grey], [0], None, [256], [0, 256]).ravel()
    n = float(hist.sum())
    cdf = np.cumsum(hist) / n
    p05 = float(np.searchsorted(cdf, 0.05))
    p95 = float(np.searchsorted(cdf, 0.95))
    levels = np.arange(256, dtype=np.float64)
    mean = float(hist @ levels) / n
    std = float(np.sqrt(max(float(hist @ (levels - mean) ** 2) / n, 0.0)))
    clipped = float(hist[:3].sum() + hist[253:].sum()) / n
    g = grey.astype(np.float32)
    h, w = g.shape
    gx = np.abs(g[:, 2:] - g[:, :-2]).mean() / 2 if w > 2 else 0.0
    gy = np.abs(g[2:, :] - g[:-2, :]).mean() / 2 if h > 2 else 0.0
    sharpness = float(gx + gy)
    reasons = [r for r, bad in (('dark', p95 < t['dark_p95']), ('bright', p05 > t['bright_p05']),
                                ('clipped', clipped > t['clipped']), ('flat', std < t['flat_std']),
                                ('blurred', sharpness < t['blur_sharpness'])) if bad]
    return ImageQuality(p05, p95, std, clipped, sharpness, reasons)
