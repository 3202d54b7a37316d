"""A model's frame path run once on a made-up frame before the first camera frame, so that nothing on the first
frames compiles or loads: the compiled loops (numba, read from its cache or compiled and cached), OpenCV's and
the cues' first-call set-up.

The nodes call `warm_up` while they start; `python -m place_recognition.runtime.warm MODEL_DIR` runs it for every
cue of a model, which an install (setup.py, as colcon builds the package) does once so that numba's cache beside
the installed code holds the loops before the first start.
"""
from __future__ import annotations

import sys
from collections.abc import Sequence

import numpy as np

from place_recognition.data.quality import assess

DEFAULT_SIZE = (320, 240)       # (width, height) for a model that does not say its frame size


def warm_frame(model) -> np.ndarray:
    """A BGR frame of the model's training size with texture everywhere (informative: the cues find features
    in it and the quality check passes), the same every time."""
    width, height = model.frame_size or DEFAULT_SIZE
    rng = np.random.default_rng(0)
    blocks = rng.integers(0, 256, (height // 8 + 1, width // 8 + 1, 3), dtype=np.uint8)
    return np.ascontiguousarray(np.repeat(np.repeat(blocks, 8, 0), 8, 1)[:height, :width])


def warm_up(model, cues: Sequence[str] | None = None) -> None:
    """Extract and classify each of `cues` (every cue of the model when None) on `warm_frame`, with the quality
    check the first cue runs: what the first real frame would otherwise pay for."""
    frame = warm_frame(model)
    assess(frame, model.calibration.quality)
    for name in cues if cues is not None else model.cue_names:
        cue = model.cue(name)
        cue.evaluate(cue.cue.extract(frame))


def main(argv: list[str] | None = None) -> int:
    """`python -m place_recognition.runtime.warm MODEL_DIR`: warm every cue of the model; says what numba compiled."""
    from place_recognition.cues.compiled import watch_compiles
    from place_recognition.model.place_model import PlaceModel
    args = sys.argv[1:] if argv is None else argv
    if len(args) != 1:
        print('usage: python -m place_recognition.runtime.warm MODEL_DIR', file=sys.stderr)
        return 2
    with watch_compiles(lambda name: print(f'compiling the numba loops for this CPU ({name} first)',
                                           flush=True)) as compiles:
        warm_up(PlaceModel.load(args[0]))
    print(f'{compiles.count} numba loops compiled in {compiles.seconds:.1f} s; the others were in its cache')
    return 0


if __name__ == '__main__':
    raise SystemExit(main())
