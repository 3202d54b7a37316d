"""The place node's `~/debug_image`: the frame with its decision and the ranking as bars (the paper's Fig. 3).

A panel under the frame lists the hypotheses best first; each bar is the gap of that place behind
the best one (the best has none), the confidence is the shortest bar, and a vertical line marks tau:
bars left of it are the places the decision is unsure between. ROS-free (OpenCV drawing only).
"""
from __future__ import annotations

import math

import cv2
import numpy as np

_FONT = cv2.FONT_HERSHEY_SIMPLEX
_GREEN, _ORANGE, _GREY, _WHITE = (60, 180, 60), (0, 140, 255), (150, 150, 150), (255, 255, 255)


def render(image: np.ndarray, label: str, confidence: float | None, confident: bool,
           ranking: list[tuple[str, float]], tau: float | None, cues: list[str], flags: list[str]) -> np.ndarray:
    """BGR uint8 image: `image` (at least 320 px wide) above a panel of one bar per hypothesis."""
    frame = np.ascontiguousarray(image)
    if frame.shape[1] < 320:
        scale = 320 / frame.shape[1]
        frame = cv2.resize(frame, (320, max(1, round(frame.shape[0] * scale))), interpolation=cv2.INTER_NEAREST)
    width = frame.shape[1]
    row = 16
    panel = np.full((row * (len(ranking) + 2) + 6, width, 3), 32, np.uint8)
    colour = _GREEN if confident else _ORANGE
    conf_text = 'n/a' if confidence is None or not math.isfinite(confidence) else f'{confidence:.3g}'
    head = f"{label}  C={conf_text}  {'confident' if confident else 'unsure'}  [{'+'.join(cues)}]"
    cv2.putText(panel, head, (6, row - 3), _FONT, 0.45, colour, 1, cv2.LINE_AA)
    gaps = [g for _, g in ranking[1:] if math.isfinite(g)]
    finite_tau = tau is not None and math.isfinite(tau)
    top = max(gaps + ([tau] if finite_tau and tau > 0 else []) + [1e-9])
    x0, x1 = 110, width - 8
    for i, (place, gap) in enumerate(ranking):
        y = row * (i + 2)
        cv2.putText(panel, place[:14], (6, y - 3), _FONT, 0.4, _WHITE, 1, cv2.LINE_AA)
        if i == 0 or not math.isfinite(gap):
            continue
        length = int(round((x1 - x0) * min(max(gap, 0.0), top) / top))
        unsure = finite_tau and gap < tau
        cv2.rectangle(panel, (x0, y - 11), (x0 + max(length, 1), y - 3), _ORANGE if unsure else _GREY, -1)
    if finite_tau and tau > 0:
        xt = x0 + int(round((x1 - x0) * min(tau, top) / top))
        cv2.line(panel, (xt, row + 2), (xt, panel.shape[0] - 4), _WHITE, 1)
        cv2.putText(panel, 'tau', (max(x0, xt - 24), panel.shape[0] - 6), _FONT, 0.35, _WHITE, 1, cv2.LINE_AA)
    if flags:
        cv2.putText(frame, '; '.join(flags)[:60], (4, frame.shape[0] - 6), _FONT, 0.4, _ORANGE, 1, cv2.LINE_AA)
    return np.vstack([frame, panel])
