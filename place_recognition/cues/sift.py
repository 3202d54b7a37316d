"""Local cue: Harris-Laplace interest points described by SIFT (paper section III-C).

The descriptors are L2-normalised float32 rows so that |a - b|^2 = 2 - 2 a.b, which lets the match
kernel (`cues.match`) work on dot products alone. An image may yield no points at all
(a blank wall, a dark frame): that is a valid, flagged result (an empty (0, 128) array), not an error.
"""
from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

DETECTORS = ('harris-laplace', 'dog')
DESCRIPTOR_SIZE = 128


@dataclass
class SIFT:
    """Harris-Laplace (or DoG) keypoints + SIFT descriptors, the `max_points` strongest kept.

    Defaults follow OpenCV contrib's Harris-Laplace detector; on 320x180 indoor frames it finds
    about 50-130 points, so the cap of 300 rarely bites but bounds the matching cost.
    """

    max_points: int = 300
    detector: str = 'harris-laplace'
    corner_threshold: float = 0.01
    dog_threshold: float = 0.01
    octaves: int = 6
    layers: int = 4

    def __post_init__(self) -> None:
        """Check the parameters (they also come from model files): ValueError naming the bad one."""
        if not isinstance(self.detector, str) or self.detector not in DETECTORS:
            raise ValueError(f"unknown SIFT detector {self.detector!r} (expected one of {', '.join(DETECTORS)})")
        for name in ('max_points', 'octaves', 'layers'):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, (int, np.integer)):
                raise ValueError(f'{name} must be a whole number, got {value!r}')
        for name in ('corner_threshold', 'dog_threshold'):     # NaN would silently change the points found
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, (int, float, np.number)) \
                    or not np.isfinite(value) or value < 0:
                raise ValueError(f'{name} must be a finite number >= 0, got {value!r}')
        if int(self.max_points) < 1:
            raise ValueError(f'max_points must be >= 1, got {self.max_points}')
        self.max_points = int(self.max_points)
        if int(self.octaves) < 1:
            raise ValueError(f'octaves must be >= 1, got {self.octaves}')
        if int(self.layers) not in (2, 4):
            raise ValueError(f'layers must be 2 or 4 (what OpenCV Harris-Laplace supports), got {self.layers}')
        self._sift = cv2.SIFT_create()
        if self.detector == 'harris-laplace':
            self._detector = cv2.xfeatures2d.HarrisLaplaceFeatureDetector_create(
                numOctaves=int(self.octaves), corn_thresh=float(self.corner_threshold),
                DOG_thresh=float(self.dog_threshold), maxCorners=5000, num_layers=int(self.layers))
        else:
            self._detector = self._sift

    def extract(self, image: np.ndarray) -> np.ndarray:
        """(n, 128) float32 L2-normalised SIFT descriptors of the strongest points; n may be 0."""
        grey = to_grey(image)
        keypoints = self._detector.detect(grey, None)
        if not keypoints:
            return np.zeros((0, DESCRIPTOR_SIZE), np.float32)
        if len(keypoints) > self.max_points:
            strength = np.fromiter((k.response for k in keypoints), np.float64, len(keypoints))
            keep = np.argsort(-strength, kind='stable')[:self.max_points]
            keypoints = [keypoints[i] for i in keep]
        _, descriptors = self._sift.compute(grey, keypoints)
        if descriptors is None or len(descriptors) == 0:
            return np.zeros((0, DESCRIPTOR_SIZE), np.float32)
        return l2_normalise(descriptors)

    __call__ = extract

    def config(self) -> dict:
        """JSON-serialisable parameters (stored in model manifests)."""
        return {'max_points': self.max_points, 'detector': self.detector,
                'corner_threshold': self.corner_threshold, 'dog_threshold': self.dog_threshold,
                'octaves': self.octaves, 'layers': self.layers}

    @classmethod
    def from_config(cls, cfg: dict) -> 'SIFT':
        return cls(**cfg)


def to_grey(image: np.ndarray) -> np.ndarray:
    """uint8 single-channel view of a BGR or grey uint8 image."""
    if image.dtype != np.uint8 or image.ndim not in (2, 3):
        raise ValueError(f'expected a uint8 grey or BGR image, got {image.dtype} array of shape {image.shape}')
    if image.ndim == 3:
        return cv2.cvtColor(image, cv2.COLOR_BGR2GRAY)
    return image


def l2_normalise(descriptors: np.ndarray) -> np.ndarray:
    """Rows scaled to unit L2 norm (all-zero rows stay zero)."""
    d = np.asarray(descriptors, np.float32)
    norms = np.linalg.norm(d, axis=1, keepdims=True)
    return np.divide(d, norms, out=np.zeros_like(d), where=norms > 0)
