"""Frame times of a camera stream: the time line the temporal filter and gate see, the frames that were sent but
never arrived, and the pauses of the stream.

ROS-free: `place_node` feeds it each frame's header stamp and its publisher's sequence number as they arrive.
"""
from __future__ import annotations

from collections import deque
from dataclasses import dataclass

import numpy as np

GAP_FACTOR = 1.5         # a step between two stamps longer than this many median periods is a gap
GAP_WINDOW = 50          # steps the median period is taken over
GAP_MIN_STEPS = 5        # steps needed before a gap is judged (the period is not known before)
PAUSE_PERIODS = 3        # a gap this many periods longer than its missing frames explain is a pause
PAUSE_AFTER = 10         # without sequence numbers: a gap of more periods is a pause, a shorter one missed frames
NO_SEQUENCE = 2 ** 64 - 1   # what an rmw without publication sequence numbers reports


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


@dataclass
class Gap:
    """What the step before one frame shows: frames sent that never arrived, and whether the stream paused."""

    missed: int = 0          # frames the publisher sent between the two that never reached the node
    pause: float = 0.0       # seconds between the two stamps when the stream paused there (0: no pause)
    exact: bool = False      # `missed` is the publisher's own count (sequence numbers), not read from stamps


class StampGaps:
    """Frames a publisher sent that never arrived, told apart from pauses of the stream.

    sensor_msgs/Image carries no sequence number, but DDS numbers the samples of each publisher
    (`publication_sequence_number` of rclpy's message info, given by Fast DDS): a jump from n to
    n + k + 1 between two frames of one publisher means k frames were sent and lost on the way (in
    transport, or overwritten in a queue while the node was stopped or starved), whatever the stamps say.
    Without sequence numbers (`sequence` None: another rmw, or several publishers on the topic) the
    stamps are all there is: a step longer than `GAP_FACTOR` median periods (of the last `GAP_WINDOW`
    steps) hides round(step / period) - 1 frames.

    A **pause** is a gap the missing frames do not explain: the camera sent nothing for a while (stopped,
    restarted, a publisher that left and came back), or its stamps jumped. With sequence numbers it is a
    step at least `PAUSE_PERIODS` periods longer than the frames lost in it; without them a step of more
    than `PAUSE_AFTER` periods; and any gap across a change of publisher (`new_source`, or a sequence
    that starts again). A pause counts no missed frames: `pauses` and `longest_pause` (seconds) count it,
    and the period is learnt again from the frames after it (a camera that comes back at a lower rate is one
    pause, not one per frame).
    Only real (non-zero) stamps that move forward give steps; the missed count of sequence numbers needs
    no stamps.
    """

    def __init__(self, factor: float = GAP_FACTOR, window: int = GAP_WINDOW, min_steps: int = GAP_MIN_STEPS,
                 pause_periods: float = PAUSE_PERIODS, pause_after: float = PAUSE_AFTER):
        self.factor, self.min_steps = float(factor), int(min_steps)
        self.pause_periods, self.pause_after = float(pause_periods), float(pause_after)
        self._steps: deque[float] = deque(maxlen=int(window))
        self._last: float | None = None
        self._last_sequence: int | None = None
        self._new_source = False
        self._before: float | None = None        # the period before the last pause, while it is learnt again
        self.missed = 0
        self.pauses = 0
        self.longest_pause = 0.0

    def new_source(self) -> None:
        """A publisher of the stream appeared or left: the step before the next frame does not count frames
        (they came from another publisher), and is a pause when it is a gap."""
        self._new_source = True

    @property
    def period(self) -> float | None:
        """The median step of the last frames (None before `min_steps` of them)."""
        return float(np.median(self._steps)) if len(self._steps) >= self.min_steps else None

    def add(self, sec: int, nanosec: int, sequence: int | None = None) -> Gap:
        """Note one frame's header stamp and its publisher's sequence number (None when unknown)."""
        if sequence is not None and not 0 < int(sequence) < NO_SEQUENCE:
            sequence = None
        new_source, self._new_source = self._new_source, False
        last_sequence, self._last_sequence = self._last_sequence, sequence
        if sequence is not None and last_sequence is not None and sequence <= last_sequence:
            new_source = True                     # the count started again: another publisher (or a restart)
        exact = not new_source and sequence is not None and last_sequence is not None
        gap = Gap(missed=sequence - last_sequence - 1 if exact else 0, exact=exact)

        stamp = stamp_seconds(sec, nanosec)
        last = self._last
        if stamp > 0:
            self._last = stamp
        if stamp <= 0 or last is None or stamp <= last:
            return self._count(gap)
        step, period = stamp - last, self.period
        if new_source and period is None and self._before is not None and step > self.factor * self._before:
            gap.pause = step                      # learning the period again after a pause: a new publisher's gap
            return self._count(gap)
        if period is None or step <= self.factor * period:
            self._steps.append(step if not exact else step / (gap.missed + 1))
            return self._count(gap)
        if new_source:
            gap.pause = step
        elif exact:
            if step > (gap.missed + self.pause_periods) * period:
                gap.pause = step
            else:
                self._steps.append(step / (gap.missed + 1))     # a period again, the lost frames taken out
        elif step > self.pause_after * period:
            gap.pause = step
        else:
            gap.missed = max(round(step / period) - 1, 0)      # a gap is not a period
        return self._count(gap)

    def _count(self, gap: Gap) -> Gap:
        self.missed += gap.missed
        if gap.pause:
            self.pauses += 1
            self.longest_pause = max(self.longest_pause, gap.pause)
            if self.period is not None:
                self._before = self.period
            self._steps.clear()        # the stream may come back at another rate: its period is learnt again
        return gap
