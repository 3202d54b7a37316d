"""The camera model: auto-exposure within limits, gain noise, motion blur from turning."""
import numpy as np

from place_recognition.simulation.camera import GAIN_MAX, T_MAX, T_MIN, Intrinsics, Sensor


def _flat(level, h=240, w=320):
    return np.full((h, w, 3), level, np.float32)


def _settle(sensor, radiance, rate=0.0, n=12):
    rng = np.random.default_rng(0)
    for _ in range(n):
        image = sensor.capture(radiance, rate, rng)
    return image


def test_auto_exposure_brings_normal_scenes_to_mid_grey():
    for level in (0.3, 1.0):
        image = _settle(Sensor(Intrinsics()), _flat(level))
        assert 95 < image[100:140, 140:180].mean() < 140


def test_exposure_limits_dark_and_bright_scenes():
    dark = Sensor(Intrinsics())
    dark_image = _settle(dark, _flat(0.002))
    assert dark.last['exposure_s'] == T_MAX and dark.last['gain'] == GAIN_MAX
    assert dark_image.mean() < 60                           # darker than mid-grey: beyond the limits
    bright = Sensor(Intrinsics())
    _settle(bright, _flat(500.0))
    assert bright.last['exposure_s'] == T_MIN
    assert _settle(Sensor(Intrinsics()), _flat(500.0)).mean() > 250    # over-exposed


def test_gain_makes_noise():
    quiet = _settle(Sensor(Intrinsics()), _flat(1.0)).astype(float)
    noisy = _settle(Sensor(Intrinsics()), _flat(0.03)).astype(float)   # needs gain
    assert noisy[60:180, 80:240].std() > 1.5 * quiet[60:180, 80:240].std()


def test_turning_blurs_along_rows():
    radiance = _flat(0.5)
    radiance[:, 160:] = 1.5                                 # a vertical edge
    still = _settle(Sensor(Intrinsics()), radiance, 0.0).astype(float)
    turning = _settle(Sensor(Intrinsics()), radiance, 1.0).astype(float)
    def width(img):                                          # pixels the edge is spread over (noise averaged out)
        profile = img[:, 140:180, 1].mean(axis=0)
        return int(np.sum(np.abs(np.diff(profile)) > 2.0))
    assert width(turning) > width(still) + 3
