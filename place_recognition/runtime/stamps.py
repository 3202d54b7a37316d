"""Frame times of a camera stream: the time line the temporal filter and gate see, and the frames it misses.

ROS-free: `place_node` feeds it header stamps as they arrive; `replay`'s offline comparison uses the
same rule for the stamps of a bag (a zero stamp is "not stamped").
"""
from __future__ import annotations

from collections import deque

import numpy as np

GAP_FACTOR = 1.5         # a step between two stamps longer than this many median periods hides missed frames
GAP_WINDOW = 50          # steps the median period is taken over
GAP_MIN_STEPS = 5        # steps needed before a gap is judged (the period is not known before)


def stamp_seconds(sec: int, nanosec: int) -> float:
    """A ROS header stamp (sec, nanosec) in seconds."""
    return int(sec) + int(nanosec) * 1e-9


class StampClock:
    """The time of each frame for the temporal filter and the gate, in arrival order.

    A frame's header stamp when it has one (non-zero). A frame stamped 0 is not stamped: it gets the
    last stamped frame's stamp plus the receive time elapsed since that frame, so a camera that leaves
    some stamps 0 keeps one time line instead of jumping between two clocks. Before any stamped frame
    the time line starts at 0 s with the first frame: a bag whose first frame is stamped 0 and the
    others 0.2 s, 0.4 s, ... is seen as 0, 0.2, 0.4 as the offline cascade sees it (the receive clock,
    seconds since boot, would put the first frame after the second and restart the filter).
    """

    def __init__(self):
        self._anchor: tuple[float, float] | None = None      # (time, receive time) of the last stamped frame

    def __call__(self, sec: int, nanosec: int, received: float) -> float:
        """The frame's time in seconds; `received` is the node's receive clock (time.monotonic())."""
        stamp = stamp_seconds(sec, nanosec)
        if stamp > 0:
            self._anchor = (stamp, received)
            return stamp
        if self._anchor is None:
            self._anchor = (0.0, received)
            return 0.0
        return self._anchor[0] + (received - self._anchor[1])


class StampGaps:
    """Frames missed before they reached the node, counted from the steps between stamps.

    sensor_msgs/Image carries no sequence number, so a frame the middleware dropped (a keep_last
    queue that overflowed while the node was stopped or slow, a lost sample) leaves no trace but a
    longer step between two stamps. A step longer than `GAP_FACTOR` times the median step of the last
    `GAP_WINDOW` steps counts round(step / median) - 1 frames. Only real (non-zero) stamps that move
    forward count; a camera with an irregular rate, or frames dropped before they were stamped, are
    not seen.
    """

    def __init__(self, factor: float = GAP_FACTOR, window: int = GAP_WINDOW, min_steps: int = GAP_MIN_STEPS):
        self.factor, self.min_steps = float(factor), int(min_steps)
        self._steps: deque[float] = deque(maxlen=int(window))
        self._last: float | None = None
        self.missed = 0

    def add(self, sec: int, nanosec: int) -> int:
        """Note one frame's header stamp; the frames this step shows missed (0 mostly)."""
        stamp = stamp_seconds(sec, nanosec)
        if stamp <= 0:
            return 0
        last, self._last = self._last, stamp
        if last is None or stamp <= last:
            return 0
        step = stamp - last
        missed = 0
        if len(self._steps) >= self.min_steps:
            period = float(np.median(self._steps))
            if step > self.factor * period:
                missed = max(round(step / period) - 1, 0)
        if not missed:
            self._steps.append(step)       # a gap is not a period
        self.missed += missed
        return missed
