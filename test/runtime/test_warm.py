"""The frame path run once before the first frame (the nodes' start, and an install's compile of the loops)."""
from __future__ import annotations

import numpy as np

from place_recognition.runtime import warm


def test_the_warm_frame_is_the_models_size_informative_and_the_same_every_time(synth_model):
    from place_recognition.data.quality import assess
    frame = warm.warm_frame(synth_model)
    width, height = synth_model.frame_size or warm.DEFAULT_SIZE
    assert frame.shape == (height, width, 3) and frame.dtype == np.uint8
    assert np.array_equal(frame, warm.warm_frame(synth_model))
    assert not assess(frame, synth_model.calibration.quality).reasons           # not uninformative
    for name in synth_model.cue_names:                    # every cue finds something in it
        cue = synth_model.cue(name)
        assert not cue.evaluate(cue.cue.extract(frame)).empty, name


def test_warm_up_runs_the_cues_asked_for(synth_model, monkeypatch):
    evaluated = []
    for name in synth_model.cue_names:
        cue = synth_model.cue(name)
        real = cue.evaluate
        monkeypatch.setattr(cue, 'evaluate', lambda feature, _real=real, _name=name: evaluated.append(_name)
                            or _real(feature))
    warm.warm_up(synth_model, ['crfh'])
    assert evaluated == ['crfh']
    warm.warm_up(synth_model)
    assert evaluated == ['crfh', *synth_model.cue_names]


def test_the_module_warms_a_saved_model_and_says_what_numba_compiled(synth_model, tmp_path, capsys):
    synth_model.save(tmp_path / 'model')
    assert warm.main([str(tmp_path / 'model')]) == 0
    assert 'numba loops compiled in' in capsys.readouterr().out
    assert warm.main([]) == 2 and 'usage' in capsys.readouterr().err
