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

Training and updating take frames of another size the same way (`RunSize`): each frame is conformed
before its features are extracted, to the model's frame size for `update` and to the run's most common
size for `train`; what was done is said once and recorded. A run whose frames are too narrow to be
enlarged is refused (a model learned at another scale would be wrong without noticing it).
"""
from __future__ import annotations

from collections import Counter
from dataclasses import dataclass
from fractions import Fraction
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


class TooNarrow(ValueError):
    """Frames too narrow to be enlarged to a model's scale; `index` is the first such frame of the run."""

    def __init__(self, message: str, index: int):
        super().__init__(message)
        self.index = index


def _ratio(width: int, height: int) -> str:
    """'4:3' for 320x240, '16:9' for 640x360 (the reduced fraction of width to height)."""
    f = Fraction(int(width), int(height))
    return f'{f.numerator}:{f.denominator}'


def _same_aspect(a: Sequence[int], b: Sequence[int]) -> bool:
    """Whether two (width, height) have the same aspect ratio within a pixel of rounding."""
    return abs(a[0] * b[1] - b[0] * a[1]) <= max(a[0], b[0])


@dataclass(frozen=True)
class RunSize:
    """How the frames of a run are brought to the frame size a model learns at (see the module docstring).

    `sizes`: (width, height) -> frames of the run at that size; `target`: the size frames are conformed
    to (the model's, or the run's most common); `resized`: the frames `conform` resizes (0 when the
    features were extracted elsewhere, `applied` False)."""

    sizes: dict
    target: tuple[int, int] | None
    resized: int
    applied: bool = True

    def as_given(self) -> 'RunSize':
        """The same run when its features come extracted from the frames as they are (nothing resized)."""
        return RunSize(self.sizes, self.target, 0, False)

    @classmethod
    def plan(cls, shapes: Iterable[Sequence[int]], frame_size: Sequence[int] | None = None) -> 'RunSize':
        """The plan for frames of image shapes (h, w[, c]) and a model's (width, height), None for a model
        that has none yet (the run's most common size is then the target); `TooNarrow` for frames more
        than MAX_ENLARGE times narrower than the target (they cannot be brought to its scale)."""
        first: dict[tuple[int, int], int] = {}
        for i, s in enumerate(shapes):
            first.setdefault((int(s[1]), int(s[0])), i)
        sizes = dict(Counter((int(s[1]), int(s[0])) for s in shapes))
        if frame_size is not None:
            target = (int(frame_size[0]), int(frame_size[1]))
        else:       # the most common size, as `common_size` chooses it
            target = max(sizes.items(), key=lambda kv: (kv[1], kv[0]))[0] if sizes else None
        if target is None:
            return cls(sizes, None, 0)
        resized = 0
        for (w, h), count in sizes.items():
            if abs(w - target[0]) <= TOLERANCE * target[0]:
                continue
            if target[0] / w > MAX_ENLARGE:
                what = 'the model was trained on' if frame_size is not None else 'most of the run has'
                raise TooNarrow(f'{w}x{h} ({count} frame(s) of the run) is more than {MAX_ENLARGE:g} times narrower '
                                f'than the {target[0]}x{target[1]} frames {what}: such frames cannot be enlarged to '
                                'that scale (train a model on this camera alone)', first[(w, h)])
            resized += count
        return cls(sizes, target, resized)

    def notes(self) -> list[str]:
        """What is done to the run's frames, one line per size that is not the target (empty when none)."""
        out = []
        if self.target is None:
            return out
        tw, th = self.target
        for (w, h), count in sorted(self.sizes.items(), key=lambda kv: -kv[1]):
            if (w, h) == (tw, th):
                continue
            resize = abs(w - tw) > TOLERANCE * tw
            if resize and not self.applied:
                line = f'{count} frame(s) of {w}x{h} not resized to the width {tw}: their features were given'
            elif resize:
                rh = max(1, int(round(h * tw / w)))
                line = f'{RESIZED} {count} frame(s) of {w}x{h} to {tw}x{rh} (the frame size is {tw}x{th})'
            else:
                line = (f'{count} frame(s) of {w}x{h} taken at their size '
                        f'(within {100 * TOLERANCE:g} % of the width {tw})')
            if not _same_aspect((w, h), (tw, th)):
                line += (f'; their aspect ratio {_ratio(w, h)} is not the {_ratio(tw, th)} of {tw}x{th}: the width is '
                         'matched (the same horizontal field of view is assumed), so they see '
                         + ('less' if h * tw < th * w else 'more') + ' above and below')
            out.append(line)
        return out

    def facts(self) -> dict:
        """For the model's records: the run's sizes, the target and the frames resized."""
        return {'frame_sizes': {f'{w}x{h}': int(n) for (w, h), n in sorted(self.sizes.items())},
                'frame_size': None if self.target is None else list(self.target), 'resized_frames': int(self.resized),
                'applied': bool(self.applied)}
