"""The cascade behind the temporal gate, frame by frame: what `classify`, `bench`, replay and the demo run."""
from __future__ import annotations

from place_recognition.reliability.temporal import TemporalFilter
from place_recognition.runtime.streaming import StreamingCascade


class GatedCascade(StreamingCascade):
    """The streaming cascade of `place_node` run synchronously over one stream of frames: each frame, in
    time order, is gated, its SIFT cue evaluated here when asked, decided, folded into the filter and
    noted by the gate (`run(image, stamp_sec)`).

    `cascade` is a `runtime.cascade.Cascade` (its tau may change between frames); with `filt` None (a
    model without temporal calibration) frames are plain cascade runs.
    """

    def __init__(self, cascade, filt: TemporalFilter | None, threshold: float | None):
        super().__init__(cascade, filt, threshold)
