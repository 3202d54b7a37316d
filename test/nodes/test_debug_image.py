"""The debug image: the frame above one bar per hypothesis (the paper's Fig. 3)."""
from __future__ import annotations

import math

import numpy as np

from place_recognition.nodes.debug_image import render


def test_render_draws_frame_and_one_row_per_hypothesis():
    frame = np.full((96, 96, 3), 90, np.uint8)
    ranking = [('alpha', 0.0), ('beta', 0.2), ('gamma', 0.9)]
    out = render(frame, 'alpha', 0.2, False, ranking, 0.5, ['crfh', 'sift'], ['sift: timeout'])
    assert out.dtype == np.uint8 and out.ndim == 3 and out.shape[1] == 320     # small frames are scaled up
    assert out.shape[0] == 320 + 16 * (len(ranking) + 2) + 6
    panel = out[320:]
    orange = np.all(panel == (0, 140, 255), axis=2)       # bars below tau: the places it is unsure between
    grey = np.all(panel == (150, 150, 150), axis=2)
    assert orange.sum() > 0 and grey.sum() > 0
    assert orange.sum() < grey.sum()                      # the 0.2 bar is shorter than the 0.9 one
    confident = render(frame, 'alpha', 0.9, True, ranking, -math.inf, ['crfh'], [])
    assert not np.all(confident[320:] == (0, 140, 255), axis=2).any()
