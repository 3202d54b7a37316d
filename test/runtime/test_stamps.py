"""Frame times from header stamps (zero stamps included) and the frames missed between stamps."""
from __future__ import annotations

import pytest

from place_recognition.runtime.stamps import StampClock, StampGaps


def ns(sec: float) -> tuple[int, int]:
    total = round(sec * 1e9)
    return total // 1_000_000_000, total % 1_000_000_000


def test_a_first_frame_stamped_zero_starts_the_time_line_at_zero_as_offline():
    """export-bag used to stamp the first frame 0: the node took its receive clock (seconds since boot) for
    it, so the next frame, stamped 0.2 s, came 'before' it and restarted the temporal filter."""
    clock = StampClock()
    times = [clock(*ns(s), received=5000.0 + i * 0.21) for i, s in enumerate((0.0, 0.2, 0.4))]
    assert times == [0.0, 0.2, 0.4]                       # what the offline comparison uses for the bag


def test_zero_stamps_follow_the_stamped_frames_by_receive_time():
    clock = StampClock()
    assert clock(*ns(100.0), received=10.0) == 100.0
    assert clock(0, 0, received=10.5) == pytest.approx(100.5)
    assert clock(*ns(101.0), received=11.0) == 101.0
    unstamped = StampClock()
    assert [unstamped(0, 0, received=r) for r in (7.0, 7.2, 7.5)] == pytest.approx([0.0, 0.2, 0.5])


def test_stamp_gaps_count_the_frames_missed_between_stamps():
    gaps = StampGaps()
    stamps = [1.0 + 0.2 * i for i in range(10)]           # 5 fps
    stamps += [stamps[-1] + 0.2 * k for k in (4, 5, 6)]   # three frames missed, then regular again
    stamps += [stamps[-1] + 0.2 * 11]                     # ten more missed
    missed = [gaps.add(*ns(s)) for s in stamps]
    assert missed == [0] * 10 + [3, 0, 0, 10] and gaps.missed == 13


def test_stamp_gaps_ignore_jitter_zero_stamps_going_back_and_the_start():
    gaps = StampGaps()
    assert gaps.add(*ns(5.0)) == 0 and gaps.add(*ns(9.0)) == 0          # no period known yet
    for s in (9.2, 9.43, 9.58, 9.8, 10.04, 10.2, 10.41):                  # jitter below 1.5 periods
        assert gaps.add(*ns(s)) == 0
    assert gaps.add(0, 0) == 0 and gaps.add(*ns(3.0)) == 0 and gaps.add(*ns(3.2)) == 0
    assert gaps.missed == 0
