"""Frames of another size than the model was trained on: resize them to the training frames' width.

Both cues measure in pixels: CRFH's Gaussian derivatives have fixed scales (sigma 1, 2, 4 px ...) and
the SIFT detector's points thin out or crowd with resolution. A model trained on 320 x 180 frames that
is given the same views at 640 x 360 decides them at another scale, and loses accuracy without
noticing it (on the multifloor test frames of the `train --every 5` model: 88 % at the training size,
75 % at twice and 64 % at half of it; the novelty does not flag them). So every frame whose width
differs from the training frames' by more than `TOLERANCE` is resized to that width, keeping its aspect
ratio (INTER_AREA when shrinking, INTER_LINEAR when enlarging), and its decision carries a note saying
so (a note, not a flag: the resized frame is decided as well as a training-sized one). A frame more
than `MAX_ENLARGE` times narrower is not enlarged but taken as it comes, and that decision is flagged
(it is made at another scale). Matching the width assumes the new camera sees about the same
horizontal field of view.

The training frames' size is stored by `train` in `model.json` (`training.frame_size`, [width,
height], the most common size); a model saved before has none and takes frames as they come.
"""
from __future__ import annotations

from collections import Counter
from typing import Iterable, Sequence

import numpy as np

TOLERANCE = 0.1      # widths within 10 % of the training width are taken as they are
MAX_ENLARGE = 2.0    # a frame is enlarged at most twice: detail it never had cannot be made up
RESIZED = 'resized'  # the first word of conform's note


def common_size(shapes: Iterable[Sequence[int]]) -> list[int] | None:
    """[width, height] of the most common frame size among image shapes (h, w[, c]); None for none."""
    counts = Counter((int(s[1]), int(s[0])) for s in shapes)
    if not counts:
        return None
    (width, height), _ = max(counts.items(), key=lambda kv: (kv[1], kv[0]))
    return [width, height]


def check_frame_size(value) -> tuple[int, int] | None:
    """The stored `training.frame_size` as (width, height), None when absent; ValueError when malformed."""
    if value is None:
        return None
    if (not isinstance(value, (list, tuple)) or len(value) != 2
            or not all(isinstance(v, int) and not isinstance(v, bool) and v > 0 for v in value)):
        raise ValueError(f'training frame_size must be [width, height] in whole pixels > 0, got {value!r}')
    return int(value[0]), int(value[1])


def conform(image: np.ndarray, frame_size: tuple[int, int] | None) -> tuple[np.ndarray, str | None]:
    """(frame, remark): the frame resized to the training width when it differs by more than TOLERANCE,
    with the note `resized ...`; a frame too narrow to enlarge as it is, with the flag `not resized: ...`
    (`is_note` tells them apart); else the frame itself and None."""
    if frame_size is None or image is None:
        return image, None
    height, width = image.shape[:2]
    target_width = frame_size[0]
    if width <= 0 or abs(width - target_width) <= TOLERANCE * target_width:
        return image, None
    import cv2
    scale = target_width / width
    if scale > MAX_ENLARGE:
        return image, (f'not resized: {width}x{height} is more than {MAX_ENLARGE:g} times narrower than the '
                       f'{frame_size[0]}x{frame_size[1]} frames the model was trained on')
    target_height = max(1, int(round(height * scale)))
    interpolation = cv2.INTER_AREA if scale < 1 else cv2.INTER_LINEAR
    resized = cv2.resize(image, (target_width, target_height), interpolation=interpolation)
    note = (f'{RESIZED} {width}x{height} to {target_width}x{target_height} '
            f'(the model was trained on {frame_size[0]}x{frame_size[1]} frames)')
    return resized, note


def is_note(remark: str) -> bool:
    """True for the `resized ...` note of `conform` (the decision is as good as at the training size),
    False for its `not resized: ...` flag (the decision is made at another scale)."""
    return remark.startswith(RESIZED + ' ')
