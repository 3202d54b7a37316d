"""Frame times from header stamps (zero stamps included), the frames sent that never arrived (from the publisher's
sequence numbers, or from the stamps without them) and the pauses of a stream."""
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
    stamps += [stamps[-1] + 0.2 * 9]                      # eight more missed
    missed = [gaps.add(*ns(s)).missed for s in stamps]
    assert missed == [0] * 10 + [3, 0, 0, 8] and gaps.missed == 11 and gaps.pauses == 0


def test_stamp_gaps_ignore_jitter_zero_stamps_going_back_and_the_start():
    gaps = StampGaps()
    assert gaps.add(*ns(5.0)).missed == 0 and gaps.add(*ns(9.0)).missed == 0          # no period known yet
    for s in (9.2, 9.43, 9.58, 9.8, 10.04, 10.2, 10.41):                  # jitter below 1.5 periods
        assert gaps.add(*ns(s)).missed == 0
    assert gaps.add(0, 0).missed == 0 and gaps.add(*ns(3.0)).missed == 0 and gaps.add(*ns(3.2)).missed == 0
    assert gaps.missed == 0 and gaps.pauses == 0


def camera(gaps, start: float, frames: int, first_sequence: int | None = 1, fps: float = 15.0):
    """`frames` frames at `fps` from `start` s, numbered from `first_sequence` (None: no sequence numbers)."""
    return [gaps.add(*ns(start + k / fps), None if first_sequence is None else first_sequence + k)
            for k in range(frames)]


@pytest.mark.parametrize('sequences', [True, False])
def test_a_camera_pause_is_a_pause_not_frames_missed(sequences):
    """45 frames at 15 fps, 10 s of silence, 45 more: the stream paused; no frame was sent in between (the
    node used to count 149 missed frames and warn that they were missing)."""
    gaps = StampGaps()
    first = camera(gaps, 100.0, 45, 1 if sequences else None)
    second = camera(gaps, 100.0 + 44 / 15 + 10.0, 45, 46 if sequences else None)
    assert all(g.missed == 0 and not g.pause for g in first + second[1:])
    assert second[0].missed == 0 and second[0].pause == pytest.approx(10.0)
    assert (gaps.missed, gaps.pauses, gaps.longest_pause) == (0, 1, pytest.approx(10.0))


def test_sequence_numbers_count_exactly_the_frames_sent_and_lost_whatever_the_stamps():
    gaps = StampGaps()
    camera(gaps, 1.0, 10)
    lost = gaps.add(*ns(1.0 + 13 / 15), 14)              # frames 11, 12, 13 were sent and lost
    assert (lost.missed, lost.pause, lost.exact) == (3, 0.0, True)
    unstamped = gaps.add(0, 0, 17)                        # no stamp: the count needs none
    assert unstamped.missed == 2 and unstamped.exact
    slow = [gaps.add(*ns(1.0 + 13 / 15 + k * 2 / 15), 17 + k) for k in range(1, 9)]   # the camera halves its rate
    assert all(g.missed == 0 and not g.pause for g in slow)
    after = gaps.add(*ns(1.0 + 13 / 15 + 8 * 2 / 15 + 5.0), 40)     # a pause with frames lost in it: both said
    assert after.missed == 14 and after.pause == pytest.approx(5.0)
    assert (gaps.missed, gaps.pauses) == (19, 1)


def test_a_publisher_that_comes_back_or_a_stamp_jump_is_a_pause():
    gaps = StampGaps()
    camera(gaps, 1.0, 10)
    again = camera(gaps, 5.0, 5, first_sequence=1)         # a restarted camera: its count starts again
    assert again[0].pause == pytest.approx(5.0 - (1.0 + 9 / 15)) and not again[0].missed and not again[0].exact
    gaps.new_source()                                      # a publisher left or came (the matched event)
    other = gaps.add(*ns(8.0), 1000)
    assert other.pause == pytest.approx(8.0 - (5.0 + 4 / 15)) and other.missed == 0
    camera(gaps, 8.0 + 1 / 15, 10, first_sequence=1001)
    jump = gaps.add(*ns(3600.0), 1011)                      # the stamps jump by an hour, nothing lost
    assert jump.missed == 0 and jump.pause > 3500
    assert (gaps.missed, gaps.pauses) == (0, 3)


def test_without_sequence_numbers_a_short_gap_is_missed_frames_and_a_long_one_a_pause():
    gaps = StampGaps()
    camera(gaps, 1.0, 10, None)
    assert gaps.add(*ns(1.0 + 14 / 15)).missed == 4        # 5 periods: 4 frames missed
    assert gaps.add(*ns(1.0 + 14 / 15 + 2.0)).pause == pytest.approx(2.0)    # 30 periods: a pause
    assert (gaps.missed, gaps.pauses) == (4, 1)


@pytest.mark.parametrize('sequences', [True, False])
def test_a_camera_that_comes_back_at_a_lower_rate_is_one_pause_not_one_per_frame(sequences):
    """10 fps, then 20 frames stamped 1.5 s apart: one pause, after which the slower period is learnt (each frame
    was counted a pause before)."""
    gaps = StampGaps()
    camera(gaps, 10.0, 30, 1 if sequences else None, fps=10.0)
    slow = camera(gaps, 10.0 + 29 / 10 + 1.5, 20, 31 if sequences else None, fps=1 / 1.5)
    assert slow[0].pause == pytest.approx(1.5) and not any(g.pause or g.missed for g in slow[1:])
    assert (gaps.missed, gaps.pauses) == (0, 1)
    back = camera(gaps, 10.0 + 29 / 10 + 1.5 + 19 * 1.5 + 1.5, 10, 51 if sequences else None)
    assert not any(g.pause for g in back) and gaps.missed == 0      # faster again: steps under the period
