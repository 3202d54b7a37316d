"""The robot's camera: a 320x240 pinhole with a small sensor and the electronics real robot cameras have.

Per frame, from the scene radiance (linear RGB):
1. auto-exposure: the exposure that would bring the mean luminance to mid-grey, reached with a lag of a
   few frames, first by the exposure time (1/4000 s .. 1/30 s) then by analog gain (1x .. 6x); beyond
   those limits the frame is darker (night) or clips (sun patches, windows);
2. optics: slight lens blur, vignetting, and motion blur along the image rows from the robot's turning
   during the exposure (longer exposures at night blur more);
3. sensor: photon shot noise, read noise and quantisation; gain amplifies them (night frames are noisier);
4. grey-world auto white balance applied only partly (warm lamps stay warm, blue sky stays blue),
   a tone curve, 8 bits.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import cv2
import numpy as np

WIDTH, HEIGHT = 320, 240
H_FOV_DEG = 56.0
T_MIN, T_MAX = 1 / 4000, 1 / 30
GAIN_MAX = 6.0
SENSITIVITY = 10.0            # sensor full-scale per unit radiance per second of exposure
FULL_WELL = 2500.0            # electrons at full scale, gain 1
READ_NOISE = 3.0              # electrons
MID_GREY = 0.18
AWB_STRENGTH = 0.6


def _tone_table(levels: int = 4096) -> np.ndarray:
    x = np.linspace(0.0, 1.0, levels)
    tone = np.power(x, 1 / 2.2) * (1.06 - 0.06 * x)
    return np.clip(tone * 255.0 + 0.5, 0, 255).astype(np.uint8)


_TONE = _tone_table()


@dataclass(frozen=True)
class Intrinsics:
    width: int = WIDTH
    height: int = HEIGHT
    h_fov_deg: float = H_FOV_DEG

    @property
    def focal(self) -> float:
        return self.width / 2 / np.tan(np.radians(self.h_fov_deg) / 2)

    @property
    def centre(self) -> tuple[float, float]:
        return self.width / 2, self.height / 2

    def camera_rays(self) -> np.ndarray:
        """(3, H, W) unit ray directions in the camera frame (right, up, forward)."""
        f = self.focal
        cx, cy = self.centre
        j, i = np.meshgrid(np.arange(self.width) + 0.5, np.arange(self.height) + 0.5)
        d = np.stack([(j - cx) / f, -(i - cy) / f, np.ones_like(j)])
        return d / np.linalg.norm(d, axis=0, keepdims=True)


def camera_basis(yaw: float, pitch: float = 0.0, roll: float = 0.0) -> np.ndarray:
    """Rows: right, up, forward of a camera looking along `yaw` (radians from +x), pitched up by `pitch`."""
    cp, sp = np.cos(pitch), np.sin(pitch)
    forward = np.array([np.cos(yaw) * cp, np.sin(yaw) * cp, sp])
    right = np.array([np.sin(yaw), -np.cos(yaw), 0.0])
    up = np.cross(right, forward)
    if roll:
        cr, sr = np.cos(roll), np.sin(roll)
        right, up = cr * right + sr * up, -sr * right + cr * up
    return np.stack([right, up, forward])


def luminance(rgb: np.ndarray) -> np.ndarray:
    return rgb[..., 0] * 0.2126 + rgb[..., 1] * 0.7152 + rgb[..., 2] * 0.0722


@dataclass
class Sensor:
    """Camera state carried from frame to frame (exposure and white balance adapt with a lag)."""

    intrinsics: Intrinsics = field(default_factory=Intrinsics)
    log_exposure: float | None = None
    awb: np.ndarray | None = None
    last: dict = field(default_factory=dict)

    def __post_init__(self) -> None:
        w, h = self.intrinsics.width, self.intrinsics.height
        yy, xx = np.mgrid[0:h, 0:w].astype(np.float32)
        r2 = ((xx - w / 2) ** 2 + (yy - h / 2) ** 2) / ((w / 2) ** 2 + (h / 2) ** 2)
        self._vignette = (1.0 - 0.28 * r2)[:, :, None].astype(np.float32)
        weight = np.exp(-r2 * 1.5)
        self._metering = (weight / weight.sum()).astype(np.float32)

    def capture(self, radiance: np.ndarray, yaw_rate: float, rng: np.random.Generator) -> np.ndarray:
        """A BGR uint8 frame of `radiance` (H, W, 3 linear RGB) taken while turning at `yaw_rate` rad/s."""
        rad = radiance.astype(np.float32) * self._vignette
        mean = float((luminance(rad) * self._metering).sum())
        target = np.log(MID_GREY / max(mean, 1e-6))
        self.log_exposure = target if self.log_exposure is None else \
            self.log_exposure + 0.55 * (target - self.log_exposure)
        wanted = float(np.exp(self.log_exposure))               # full scale per unit radiance
        t_exp = float(np.clip(wanted / SENSITIVITY, T_MIN, T_MAX))
        gain = float(np.clip(wanted / (SENSITIVITY * t_exp), 1.0, GAIN_MAX))
        scale = SENSITIVITY * t_exp * gain
        # white balance: grey world, partly applied, adapting like the exposure
        means = (rad * self._metering[:, :, None]).sum(axis=(0, 1))
        grey = np.clip(means.mean() / np.maximum(means, 1e-6), 0.5, 2.0)
        want_awb = grey ** AWB_STRENGTH
        self.awb = want_awb if self.awb is None else self.awb + 0.5 * (want_awb - self.awb)
        signal = rad * (scale * self.awb).astype(np.float32)[None, None, :]
        # optics: lens blur and motion blur along the rows during the exposure
        blur_px = abs(yaw_rate) * t_exp * self.intrinsics.focal
        signal = cv2.GaussianBlur(signal, (0, 0), 0.55)
        if blur_px > 0.6:
            k = int(np.ceil(blur_px))
            kernel = np.ones((1, k + 1), np.float32)
            kernel[0, 0] = kernel[0, -1] = 0.5 * (blur_px - (k - 1)) if k > 1 else 0.5
            kernel /= kernel.sum()
            signal = cv2.filter2D(signal, -1, kernel, borderType=cv2.BORDER_REPLICATE)
        # sensor: saturation, shot and read noise scaled by the gain, then the ADC
        signal = np.minimum(signal, 1.0)
        sigma = np.sqrt(signal * (gain / FULL_WELL) + (READ_NOISE * gain / FULL_WELL) ** 2)
        noisy = signal + sigma * rng.standard_normal(signal.shape, dtype=np.float32)
        # tone curve (sRGB-like gamma with a gentle shoulder) and 8 bits, through a 12-bit table
        codes = np.clip(noisy * (_TONE.size - 1) + 0.5, 0, _TONE.size - 1).astype(np.int16)
        out = _TONE[codes]
        self.last = {'exposure_s': t_exp, 'gain': gain, 'mean_luminance': mean, 'motion_blur_px': blur_px}
        return np.ascontiguousarray(out[:, :, ::-1])
