"""SIFT local cue: unit descriptors, the max_points cap, empty results and configuration."""
from __future__ import annotations

import json

import cv2
import numpy as np
import pytest

from place_recognition.cues.cue import make_cue
from place_recognition.cues.sift import DESCRIPTOR_SIZE, DETECTORS, SIFT, l2_normalise, to_grey


def textured(seed=0, size=128):
    """Grey image of random filled rectangles: plenty of corners for Harris-Laplace."""
    rng = np.random.default_rng(seed)
    img = np.full((size, size), 90, np.uint8)
    for _ in range(40):
        x, y = rng.integers(0, size - 10, 2)
        w, h = rng.integers(4, 20, 2)
        cv2.rectangle(img, (int(x), int(y)), (int(x + w), int(y + h)), int(rng.integers(0, 256)), -1)
    return img


def reference_descriptors(grey, **params):
    """All Harris-Laplace points with their responses and normalised SIFT descriptors (built independently)."""
    detector = cv2.xfeatures2d.HarrisLaplaceFeatureDetector_create(
        numOctaves=params.get('octaves', 6), corn_thresh=params.get('corner_threshold', 0.01),
        DOG_thresh=params.get('dog_threshold', 0.01), maxCorners=5000, num_layers=params.get('layers', 4))
    keypoints = detector.detect(grey, None)
    keypoints, desc = cv2.SIFT_create().compute(grey, keypoints)
    desc = desc.astype(np.float64)
    return np.array([k.response for k in keypoints]), desc / np.linalg.norm(desc, axis=1, keepdims=True)


def test_descriptors_are_unit_rows():
    d = SIFT().extract(textured())
    assert d.dtype == np.float32 and d.ndim == 2 and d.shape[1] == DESCRIPTOR_SIZE == 128
    assert len(d) > 20
    np.testing.assert_allclose(np.linalg.norm(d, axis=1), 1.0, atol=1e-5)
    assert np.all(d >= 0)          # SIFT histograms are non-negative


def test_extract_matches_independent_reference():
    grey = textured(1)
    _, ref = reference_descriptors(grey)
    d = SIFT().extract(grey)
    assert len(d) == len(ref)
    # same set of rows (compare after sorting rows lexicographically)
    key = lambda a: a[np.lexsort(a.T[::-1])]
    np.testing.assert_allclose(key(d.astype(np.float64)), key(ref), atol=1e-5)


@pytest.mark.parametrize('cap', [1, 5, 12])
def test_cap_keeps_the_strongest_points(cap):
    grey = textured(2)
    responses, ref = reference_descriptors(grey)
    assert len(ref) > cap + 5
    order = np.argsort(-responses, kind='stable')
    assert responses[order[cap - 1]] > responses[order[cap]]       # no tie at the cut
    strongest = ref[order[:cap]]
    d = SIFT(max_points=cap).extract(grey).astype(np.float64)
    assert d.shape == (cap, 128)
    # every kept descriptor is one of the `cap` strongest, and all of them are kept
    dist = np.linalg.norm(d[:, None, :] - strongest[None, :, :], axis=2)
    assert np.all(dist.min(axis=1) < 1e-5)
    assert np.all(dist.min(axis=0) < 1e-5)
    # the full extraction holds more points
    assert len(SIFT(max_points=10_000).extract(grey)) == len(ref)


def test_cap_larger_than_points_keeps_all():
    grey = textured(3)
    n = len(SIFT(max_points=10_000).extract(grey))
    assert len(SIFT(max_points=n).extract(grey)) == n
    assert len(SIFT(max_points=n - 1).extract(grey)) == n - 1


@pytest.mark.parametrize('detector', DETECTORS)
@pytest.mark.parametrize('value', [0, 128, 255])
def test_flat_image_gives_empty_array(detector, value):
    flat = np.full((96, 96, 3), value, np.uint8)
    d = SIFT(detector=detector).extract(flat)
    assert d.shape == (0, 128) and d.dtype == np.float32
    cue = make_cue('sift')
    feature = cue.extract(flat)
    assert cue.is_empty(feature)
    bank = cue.bank([feature, SIFT().extract(textured())])
    assert bank.lengths[0] == 0 and bank.validate() is None


def test_tiny_image_does_not_crash():
    d = SIFT().extract(np.zeros((8, 8), np.uint8))
    assert d.shape[1] == 128 and d.dtype == np.float32


def test_dog_detector_gives_unit_rows_and_respects_cap():
    grey = textured(4)
    d = SIFT(detector='dog').extract(grey)
    assert len(d) > 5
    np.testing.assert_allclose(np.linalg.norm(d, axis=1), 1.0, atol=1e-5)
    assert len(SIFT(detector='dog', max_points=3).extract(grey)) == 3


def test_bgr_and_grey_inputs_agree():
    grey = textured(5)
    bgr = np.repeat(grey[:, :, None], 3, axis=2)
    np.testing.assert_array_equal(SIFT().extract(bgr), SIFT().extract(grey))
    np.testing.assert_array_equal(SIFT()(grey), SIFT().extract(grey))     # __call__ = extract


def test_config_round_trip():
    s = SIFT(max_points=17, detector='harris-laplace', corner_threshold=0.02, dog_threshold=0.03, octaves=4, layers=2)
    cfg = s.config()
    assert cfg == {'max_points': 17, 'detector': 'harris-laplace', 'corner_threshold': 0.02,
                   'dog_threshold': 0.03, 'octaves': 4, 'layers': 2}
    cfg = json.loads(json.dumps(cfg))
    t = SIFT.from_config(cfg)
    assert t.config() == s.config()
    grey = textured(6)
    np.testing.assert_array_equal(t.extract(grey), s.extract(grey))
    assert SIFT.from_config({}).config() == SIFT().config()
    # the cue wrapper passes the configuration through
    assert make_cue('sift', cfg).config() == cfg


def test_config_parameters_change_extraction():
    grey = textured(7)
    loose = SIFT(corner_threshold=0.001).extract(grey)
    strict = SIFT(corner_threshold=0.1).extract(grey)
    assert len(loose) > len(strict)


def test_bad_parameters():
    with pytest.raises(ValueError, match='detector'):
        SIFT(detector='surf')
    with pytest.raises(ValueError, match='detector'):
        SIFT.from_config({'detector': 'Harris-Laplace'})
    with pytest.raises(ValueError, match='max_points'):
        SIFT(max_points=0)
    with pytest.raises(TypeError):
        SIFT.from_config({'no_such_option': 1})


@pytest.mark.parametrize('params', [{'layers': 3}, {'layers': 1}, {'octaves': 0}, {'octaves': -2}])
def test_bad_detector_parameters_raise_value_error(params):
    with pytest.raises(ValueError):
        SIFT(**params)


def test_to_grey_and_l2_normalise():
    with pytest.raises(ValueError):
        to_grey(np.zeros((4, 4), np.float32))
    with pytest.raises(ValueError):
        to_grey(np.zeros((2, 2, 2, 2), np.uint8))
    with pytest.raises(ValueError):
        SIFT().extract(np.zeros((32, 32), np.float64))
    g = np.arange(12, dtype=np.uint8).reshape(3, 4)
    assert to_grey(g) is g
    bgr = np.zeros((3, 4, 3), np.uint8)
    bgr[..., 2] = 255                                   # pure red
    np.testing.assert_array_equal(to_grey(bgr), cv2.cvtColor(bgr, cv2.COLOR_BGR2GRAY))
    x = l2_normalise(np.array([[3.0, 4.0], [0.0, 0.0]]))
    np.testing.assert_allclose(x, [[0.6, 0.8], [0.0, 0.0]])
    assert x.dtype == np.float32


@pytest.mark.parametrize('params, name', [
    ({'max_points': '300'}, 'max_points'), ({'max_points': 2.5}, 'max_points'), ({'octaves': True}, 'octaves'),
    ({'corner_threshold': float('nan')}, 'corner_threshold'), ({'corner_threshold': -1.0}, 'corner_threshold'),
    ({'dog_threshold': float('inf')}, 'dog_threshold'), ({'dog_threshold': '0.01'}, 'dog_threshold'),
    ({'detector': ['dog']}, 'detector'),
])
def test_parameters_from_a_model_file_are_type_checked(params, name):
    """These came from model.json: each used to load and change the points found without a word."""
    with pytest.raises(ValueError, match=name):
        SIFT.from_config(params)
