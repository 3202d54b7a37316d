"""Frames of another size than the training frames are resized to the training width (framesize.py)."""
from __future__ import annotations

import copy
import json
from pathlib import Path

import cv2
import numpy as np
import pytest

from place_recognition.data.framesize import TOLERANCE, check_frame_size, common_size, conform, is_note
from place_recognition.model.format import MANIFEST, ModelError
from place_recognition.model.place_model import PlaceModel
from place_recognition.runtime.cascade import Cascade

SHARED_FLOOR = Path(__file__).resolve().parents[2].parent / 'shared' / 'data' / 'multifloor' / 'floor1'


def test_common_size_is_the_most_frequent_width_and_height():
    shapes = [(180, 320, 3)] * 5 + [(240, 320, 3)] * 2 + [(90, 160)]
    assert common_size(shapes) == [320, 180]
    assert common_size([]) is None


@pytest.mark.parametrize('value', [[320], [320, 0], [320.0, 180], ['320', 180], [True, 180], {'w': 320}, 320])
def test_a_malformed_stored_frame_size_is_refused(value):
    with pytest.raises(ValueError, match='frame_size must be'):
        check_frame_size(value)
    assert check_frame_size(None) is None and check_frame_size([320, 180]) == (320, 180)


def test_conform_resizes_only_beyond_the_tolerance_and_keeps_the_aspect():
    frame = np.zeros((180, 320, 3), np.uint8)
    assert conform(frame, None) == (frame, None)
    same, flag = conform(frame, (320, 180))
    assert same is frame and flag is None
    near = np.zeros((180, int(320 * (1 + TOLERANCE)) - 1, 3), np.uint8)
    assert conform(near, (320, 180))[1] is None
    vga = np.zeros((480, 640, 3), np.uint8)
    resized, flag = conform(vga, (320, 180))
    assert resized.shape == (240, 320, 3)
    assert flag == 'resized 640x480 to 320x240 (the model was trained on 320x180 frames)' and is_note(flag)
    small, flag = conform(np.zeros((90, 160), np.uint8), (320, 180))
    assert small.shape == (180, 320) and flag.startswith('resized 160x90 to 320x180')
    tiny = np.zeros((60, 100), np.uint8)
    same, flag = conform(tiny, (320, 180))
    assert same is tiny and flag.startswith('not resized: 100x60 is more than 2 times narrower')
    assert not is_note(flag)


def test_training_stores_the_frame_size_and_loading_checks_it(synth_model, tmp_path):
    assert synth_model.training['frame_size'] == [96, 96] and synth_model.frame_size == (96, 96)
    folder = synth_model.save(tmp_path / 'm')
    assert PlaceModel.load(folder).frame_size == (96, 96)
    manifest = json.loads((folder / MANIFEST).read_text())
    manifest['training']['frame_size'] = [96, -1]
    (folder / MANIFEST).write_text(json.dumps(manifest))
    with pytest.raises(ModelError, match='frame_size must be'):
        PlaceModel.load(folder)
    del manifest['training']['frame_size']          # a model saved before it was stored
    (folder / MANIFEST).write_text(json.dumps(manifest))
    assert PlaceModel.load(folder).frame_size is None


def test_the_cascade_decides_a_larger_frame_as_the_training_sized_one(synth_model, synth_test_frames):
    """A frame at twice the training size is resized back: the same decision, with a note (not a flag:
    it does not weaken the decision); a model that does not know its frame size takes the frame as it comes."""
    runner = Cascade(synth_model)
    old = copy.copy(synth_model)
    old.training = {k: v for k, v in synth_model.training.items() if k != 'frame_size'}
    plain = Cascade(old)
    for _, frame in synth_test_frames[:6]:
        big = cv2.resize(frame, None, fx=2, fy=2, interpolation=cv2.INTER_NEAREST)
        a, b = runner.run(frame), runner.run(big)
        assert b.label == a.label and b.confidence == pytest.approx(a.confidence)
        assert b.notes == ['resized 192x192 to 96x96 (the model was trained on 96x96 frames)']
        assert b.flags == a.flags and not any(f.startswith('resized') for f in b.flags)
        assert b.to_dict()['notes'] == b.notes and b.to_dict()['flags'] == b.flags
        assert a.notes == [] and plain.run(big).notes == []


def test_a_frame_too_narrow_to_enlarge_is_flagged_not_noted(synth_model, synth_test_frames):
    """A frame more than twice narrower than the training frames is decided at another scale: a flag."""
    tiny = cv2.resize(synth_test_frames[0][1], (40, 40), interpolation=cv2.INTER_AREA)
    runner = Cascade(synth_model)
    r = runner.run(tiny)
    assert r.notes == [] and r.flags[0].startswith('not resized: 40x40 is more than 2 times narrower')
    image, state = runner.prepare(tiny)
    assert image is tiny and state.notes == [] and state.flags == [r.flags[0]]


def test_real_frames_at_twice_the_size_come_back_unchanged():
    """On real frames (when ../shared is there): INTER_AREA of a 2x enlargement gives the frame back."""
    frames = sorted(SHARED_FLOOR.glob('*.jpg'))[:3]
    if not frames:
        pytest.skip(f'{SHARED_FLOOR} not found: the multifloor frames live in ../shared')
    for path in frames:
        frame = cv2.imread(str(path))
        big = cv2.resize(frame, None, fx=2, fy=2, interpolation=cv2.INTER_NEAREST)
        back, flag = conform(big, (frame.shape[1], frame.shape[0]))
        assert flag and back.shape == frame.shape
        assert np.abs(back.astype(int) - frame.astype(int)).max() <= 1


def test_a_run_of_another_size_is_planned_to_the_models_size_with_one_note_per_size():
    from place_recognition.data.framesize import RunSize
    shapes = [(480, 640, 3)] * 3 + [(240, 320, 3)] * 2 + [(240, 330, 3)]
    plan = RunSize.plan(shapes, (320, 240))
    assert plan.target == (320, 240) and plan.resized == 3
    notes = plan.notes()
    assert notes[0].startswith('resized 3 frame(s) of 640x480 to 320x240') and 'aspect' not in notes[0]
    assert 'taken at their size' in notes[1] and len(notes) == 2
    assert plan.facts() == {'frame_sizes': {'320x240': 2, '330x240': 1, '640x480': 3}, 'frame_size': [320, 240],
                            'resized_frames': 3, 'applied': True}
    wide = RunSize.plan([(360, 640, 3)] * 4, (320, 240))
    assert wide.resized == 4 and 'to 320x180' in wide.notes()[0]
    assert 'aspect ratio 16:9 is not the 4:3 of 320x240' in wide.notes()[0] and 'see less above' in wide.notes()[0]
    with pytest.raises(ValueError, match='80x60 .1 frame.s. of the run. is more than 2 times narrower'):
        RunSize.plan([(60, 80, 3)], (320, 240))
    # a model without a frame size yet (train): the run's most common size, the others conformed to it
    mixed = RunSize.plan([(240, 320, 3)] * 3 + [(480, 640, 3)], None)
    assert mixed.target == (320, 240) and mixed.resized == 1
    assert RunSize.plan([(240, 320, 3)] * 3, None).notes() == []

