"""The drive: it visits the five places, passes walls only through doors, keeps clear of furniture."""
import numpy as np
import pytest

from place_recognition.simulation.building import DOORS, PLACES, clearances, furnish, room_at, rooms
from place_recognition.simulation.lighting import condition
from place_recognition.simulation.path import FPS, MAX_YAW_RATE, default_frames, plan_drive

SEEDS = range(6)


@pytest.mark.parametrize('seed', SEEDS)
def test_tour_visits_every_place_and_no_other_room(seed):
    d = plan_drive(seed, default_frames(seed))
    room_list = rooms()
    names = [room_list[i].name for i in room_at(room_list, d.x, d.y)]
    counts = {p: names.count(p) for p in PLACES}
    assert set(names) == set(PLACES)
    assert min(counts.values()) > 0.12 * len(names)          # no place starved of frames
    assert 0.25 < d.speed < 0.5                               # the natural pace of an indoor robot


def _crossing_allowed(p, q):
    """True if the step p -> q that changes room passes a door opening or the open corridor/printer-area
    boundary (x = 11.5, 0 < y < 2)."""
    for door in DOORS:
        if door.axis == 'x' and (p[1] - door.pos) * (q[1] - door.pos) <= 0:
            x = p[0] + (door.pos - p[1]) / (q[1] - p[1]) * (q[0] - p[0]) if q[1] != p[1] else p[0]
            if door.a0 + 0.2 < x < door.a1 - 0.2:
                return True
    if (p[0] - 11.5) * (q[0] - 11.5) <= 0:
        y = p[1] + (11.5 - p[0]) / (q[0] - p[0]) * (q[1] - p[1]) if q[0] != p[0] else p[1]
        return 0.2 < y < 1.8
    return False


@pytest.mark.parametrize('seed', SEEDS)
def test_path_passes_walls_only_through_openings(seed):
    dense = plan_drive(seed, 100).dense_xy
    room_list = rooms()
    where = room_at(room_list, dense[:, 0], dense[:, 1])
    assert np.all(where >= 0)
    changes = np.flatnonzero(where[1:] != where[:-1])
    assert len(changes) >= 8                                  # in and out of four rooms at least
    for i in changes:
        assert _crossing_allowed(dense[i], dense[i + 1]), (dense[i], dense[i + 1])


@pytest.mark.parametrize('seed', SEEDS)
def test_robot_keeps_clear_of_every_obstacle(seed):
    d = plan_drive(seed, 200)
    f = furnish(np.random.default_rng([seed, 11]), d.dense_xy, condition('sunny'))
    gap, what = min(clearances(f, d.dense_xy))
    assert gap >= 0.2, what                                   # a 40 cm wide robot passes


def test_fewer_frames_drive_the_same_tour_faster():
    slow, fast = plan_drive(4, 400), plan_drive(4, 100)
    assert fast.length == slow.length and fast.pace == pytest.approx(4 * slow.pace, rel=0.02)
    assert np.abs(slow.yaw_rate).max() <= MAX_YAW_RATE * slow.pace * 1.05
    step = np.hypot(np.diff(slow.x), np.diff(slow.y))
    assert step.max() <= 0.45 * slow.pace / FPS * 1.05        # never faster than the corridor speed
