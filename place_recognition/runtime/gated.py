"""The cascade behind the temporal gate, frame by frame: what `classify`, `bench`, replay and the demo run."""
from __future__ import annotations

from place_recognition.reliability.gate import TemporalGate
from place_recognition.reliability.temporal import TemporalFilter


class GatedCascade:
    """A cascade over one stream of frames with a temporal filter and gate, as `place_node` runs them:
    each frame, in time order, is gated, decided, folded into the filter and noted by the gate.

    `cascade` is an `integration.Cascade` (its tau may change between frames); with `filt` None (a model
    without temporal calibration) frames are plain cascade runs.
    """

    def __init__(self, cascade, filt: TemporalFilter | None, threshold: float | None):
        self.cascade, self.filter, self.gate = cascade, filt, TemporalGate(threshold)

    def run(self, image, stamp_sec: float):
        """The `integration.Classification` of one frame taken at `stamp_sec` seconds."""
        if self.filter is None:
            return self.cascade.run(image)
        result = self.cascade.run(image, gate=lambda state: self.gate.flag(self.filter, state, stamp_sec))
        self.filter.update(result, stamp_sec)
        self.gate.record(result)
        return result
