"""Uninformative frames: image statistics, reasons, and what the cascade does with such a frame."""
from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np
import pytest

from place_recognition.cues.output import CueOutput
from place_recognition.data.quality import DEFAULT_THRESHOLDS, ImageQuality, assess, check_thresholds
from place_recognition.runtime.cascade import Cascade

MULTIFLOOR = Path(__file__).resolve().parents[2].parent / 'shared' / 'data' / 'multifloor' / 'places.lst'


def constructed_frames():
    rng = np.random.default_rng(5)
    noisy_black = np.clip(rng.normal(6, 4, (120, 200, 3)), 0, 255).astype(np.uint8)
    return {
        'black': (np.zeros((120, 200, 3), np.uint8), {'dark', 'clipped', 'flat', 'blurred'}),
        'white': (np.full((120, 200, 3), 255, np.uint8), {'bright', 'clipped', 'flat', 'blurred'}),
        'grey': (np.full((120, 200, 3), 128, np.uint8), {'flat', 'blurred'}),
        'noisy black (lens cap)': (noisy_black, {'dark', 'flat'}),
        'burnt out (half 255, rest bright)': (np.dstack([np.where(np.arange(200)[None, :] < 130, 255, 225)
                                                         .repeat(120, 0).astype(np.uint8)] * 3),
                                              {'bright', 'clipped'}),
    }


@pytest.mark.parametrize('name', list(constructed_frames()))
def test_constructed_uninformative_frames_and_their_reasons(name):
    image, expected = constructed_frames()[name]
    q = assess(image)
    assert q.uninformative
    assert expected <= set(q.reasons), (name, q)


def test_statistics_by_hand():
    # Left half 0, right half 200: p05 = 0, p95 = 200, std = 100, clipped = 1/2, sharpness from the one edge.
    image = np.zeros((40, 160), np.uint8)
    image[:, 80:] = 200
    q = assess(image)
    assert (q.p05, q.p95) == (0.0, 200.0)
    assert q.std == pytest.approx(100.0)
    assert q.clipped == pytest.approx(0.5)
    # |I(x+1) - I(x-1)| / 2 = 100 at the two columns next to the edge, per row: 2 * 100 / 158 columns.
    assert q.sharpness == pytest.approx(2 * 100 / 158)
    assert 'blurred' in q.reasons and 'dark' not in q.reasons and 'flat' not in q.reasons


def test_textured_frames_are_informative(synth_image):
    rng = np.random.default_rng(1)
    for place in range(3):
        assert assess(synth_image(place, rng)).reasons == []


def test_statistics_do_not_depend_on_resolution(synth_image):
    image = synth_image(1, np.random.default_rng(2))
    big = cv2.resize(image, (640, 640), interpolation=cv2.INTER_CUBIC)
    a, b = assess(cv2.resize(big, (320, 320), interpolation=cv2.INTER_AREA)), assess(big)
    assert a.sharpness == pytest.approx(b.sharpness, rel=0.1)
    assert a.std == pytest.approx(b.std, rel=0.05)


def test_thresholds_are_checked_and_applied():
    assert check_thresholds(None) == DEFAULT_THRESHOLDS
    assert check_thresholds({'flat_std': 2.0})['flat_std'] == 2.0
    with pytest.raises(ValueError, match='unknown image quality threshold'):
        check_thresholds({'darkness': 1})
    with pytest.raises(ValueError, match='finite'):
        check_thresholds({'flat_std': float('nan')})
    grey = np.full((50, 50), 128, np.uint8)
    relaxed = check_thresholds({'flat_std': -1.0, 'blur_sharpness': -1.0})
    assert assess(grey, relaxed).reasons == []


def test_quality_round_trip_and_bad_documents():
    q = assess(np.zeros((30, 30, 3), np.uint8))
    assert ImageQuality.from_dict(json.loads(json.dumps(q.to_dict()))) == q
    with pytest.raises(ValueError, match='malformed'):
        ImageQuality.from_dict({'p05': 1})
    with pytest.raises(ValueError, match='reason'):
        ImageQuality.from_dict({**q.to_dict(), 'reasons': ['smudged']})


# --------------------------------------------------------------------------- in the cascade
@pytest.mark.parametrize('name', ['black', 'white', 'grey'])
def test_uninformative_frame_is_unknown_never_confident_and_asks_no_second_cue(synth_model, name):
    image, _ = constructed_frames()[name]
    image = cv2.resize(image, (96, 96))
    m = len(synth_model.places)
    for tau in (-np.inf, 0.0, np.inf):          # even a tau that makes everything confident
        runner = Cascade(synth_model, 'moaa', tau)
        state = runner.begin()
        out = runner.evaluate('crfh', image)
        assert out.quality is not None and out.quality['reasons']
        wire = CueOutput.from_dict(json.loads(json.dumps(out.to_dict())), m)   # as the nodes send it
        assert wire.quality == out.quality
        state = runner.advance(state, wire)
        assert not runner.wants_more(state, tau)  # no SIFT request
        r = runner.result(state, tau)
        assert r.uninformative and r.unknown and r.label == 'unknown' and not r.confident
        assert r.reliable is False and r.cues == ['crfh']
        assert r.best_guess in synth_model.places and r.best_guess == r.ranking[0][0]
        assert any(f.startswith('uninformative:') for f in r.flags)
        assert runner.run(image).to_dict() | {'timing_ms': None} == r.to_dict() | {'timing_ms': None}
        j = r.to_dict()
        assert j['uninformative'] is True and j['unknown'] is True and j['confident'] is False
        assert j['quality']['reasons'] == out.quality['reasons']


def test_quality_check_can_be_turned_off(synth_model):
    grey = np.full((96, 96, 3), 128, np.uint8)
    r = Cascade(synth_model, 'moaa', np.inf, check_quality=False).run(grey)
    assert not r.uninformative and r.quality is None and r.cues == ['crfh', 'sift']


@pytest.fixture(scope='module')
def real_frames():
    if not MULTIFLOOR.is_file():
        pytest.skip(f'{MULTIFLOOR} not found: the multifloor frames live in ../shared (CI has them)')
    from place_recognition.data.load import load_dataset
    data = load_dataset(str(MULTIFLOOR))
    return list(data.iter_images(range(0, len(data), 50)))


def test_real_frames_pass_and_their_ruined_versions_do_not(real_frames):
    assert all(not assess(im).uninformative for im in real_frames)
    for im in real_frames:
        assert 'dark' in assess((im * 0.1).astype(np.uint8)).reasons               # lights off
        assert 'bright' in assess(np.clip(im.astype(np.int32) + 220, 0, 255).astype(np.uint8)).reasons  # blinded
        assert 'blurred' in assess(cv2.GaussianBlur(im, (0, 0), 32)).reasons


def test_blur_threshold_follows_the_training_frames():
    from place_recognition.data.quality import BLUR_SHARE, DEFAULT_THRESHOLDS, calibrate_thresholds
    assert calibrate_thresholds(None) == DEFAULT_THRESHOLDS
    sharp = calibrate_thresholds(np.linspace(7.0, 12.0, 100))          # real frames: the default stays
    assert sharp['blur_sharpness'] == DEFAULT_THRESHOLDS['blur_sharpness']
    smeared = calibrate_thresholds(np.r_[np.full(99, 2.5), 8.0])      # frames smeared by motion, as trained on
    assert smeared['blur_sharpness'] == pytest.approx(BLUR_SHARE * 2.5)
    assert {k: v for k, v in smeared.items() if k != 'blur_sharpness'} == \
        {k: v for k, v in DEFAULT_THRESHOLDS.items() if k != 'blur_sharpness'}
