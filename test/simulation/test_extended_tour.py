"""The extended tour: it also enters rooms beyond the five places, labels their frames with the room's
name (checked against the geometry), passes walls only through doors and keeps clear of the furniture."""
import csv

import numpy as np
import pytest

from place_recognition.simulation import (
    PLACES,
    Simulation,
    SimulationError,
    visit_list,
    write_run,
)
from place_recognition.simulation.building import (
    DOORS,
    clearances,
    furnish,
    room_at,
    rooms,
)
from place_recognition.simulation.lighting import condition
from place_recognition.simulation.path import (
    ROOM_LOOPS,
    TOURS,
    UNSEEN_ROOMS,
    default_frames,
    plan_drive,
)

EXTENDED = TOURS['extended']


def test_extended_tour_enters_some_rooms_beyond_the_places():
    assert set(EXTENDED) < set(UNSEEN_ROOMS) and len(EXTENDED) >= 3
    d = plan_drive(2, default_frames(2, EXTENDED), EXTENDED)
    room_list = rooms()
    names = [room_list[i].name for i in room_at(room_list, d.x, d.y)]
    assert set(names) == set(PLACES) | set(EXTENDED)       # never a room it was not asked to enter
    for room in EXTENDED:
        assert names.count(room) > 0.05 * len(names), room  # a real visit, not a glance through the door
    assert 0.25 < d.speed < 0.5


def test_written_extended_run_labels_every_frame_by_the_room_the_camera_is_in(tmp_path):
    out = tmp_path / 'run'
    facts = write_run(out, 'cloudy', 0.98, seed=4, frames=60, visit=EXTENDED)
    by_name = {r.name: r for r in rooms()}
    with open(out / 'poses.csv') as stream:
        rows = list(csv.DictReader(stream))
    listed = [line.split()[1] for line in (out / 'places.lst').read_text().splitlines()]
    assert [r['label'] for r in rows] == listed and len(rows) == 60
    for row in rows:
        room = by_name[row['label']]                      # KeyError: a label that is no room
        x, y = float(row['x_m']), float(row['y_m'])
        assert room.x0 <= x < room.x1 and room.y0 <= y < room.y1, row
    assert set(listed) >= set(EXTENDED)                   # even 60 frames enter every room of the tour
    assert facts['visit'] == list(EXTENDED)
    assert facts['frames_per_room'] == {r: listed.count(r) for r in EXTENDED}
    assert sum(facts['frames_per_place'].values()) + sum(facts['frames_per_room'].values()) == 60


def _crossing_allowed(p, q):
    """True if the step p -> q that changes room passes a door opening or the open corridor/printer-area
    boundary (x = 11.5, 0 < y < 2); as in test_path, with every door of the floor."""
    for door in DOORS:
        if door.axis == 'x' and (p[1] - door.pos) * (q[1] - door.pos) <= 0:
            x = p[0] + (door.pos - p[1]) / (q[1] - p[1]) * (q[0] - p[0]) if q[1] != p[1] else p[0]
            if door.a0 + 0.2 < x < door.a1 - 0.2:
                return True
    if (p[0] - 11.5) * (q[0] - 11.5) <= 0 and 0 < p[1] < 2:
        y = p[1] + (11.5 - p[0]) / (q[0] - p[0]) * (q[1] - p[1]) if q[0] != p[0] else p[1]
        return 0.2 < y < 1.8
    return False


@pytest.mark.parametrize('seed', range(4))
def test_extended_path_passes_walls_only_through_openings(seed):
    dense = plan_drive(seed, 100, EXTENDED).dense_xy
    room_list = rooms()
    where = room_at(room_list, dense[:, 0], dense[:, 1])
    assert np.all(where >= 0)
    changes = np.flatnonzero(where[1:] != where[:-1])
    assert len(changes) >= 16
    for i in changes:
        assert _crossing_allowed(dense[i], dense[i + 1]), (dense[i], dense[i + 1])


@pytest.mark.parametrize('seed', range(4))
@pytest.mark.parametrize('room', UNSEEN_ROOMS)
def test_robot_keeps_clear_in_every_room_it_can_enter(seed, room):
    visit = EXTENDED if room in EXTENDED else (room,)
    d = plan_drive(seed, 200, visit)
    f = furnish(np.random.default_rng([seed, 11]), d.dense_xy, condition('sunny'), visit)
    gap, what = min(clearances(f, d.dense_xy))
    assert gap >= 0.2, what


def test_entered_rooms_are_furnished_and_lit_like_the_places():
    d = plan_drive(1, 100, EXTENDED)
    bare = furnish(np.random.default_rng([1, 11]), plan_drive(1, 100).dense_xy, condition('night'))
    full = furnish(np.random.default_rng([1, 11]), d.dense_xy, condition('night'), EXTENDED)
    assert len(full.boxes) > len(bare.boxes) + 40
    mats = {b.face_materials()[0] for b in full.boxes} - {b.face_materials()[0] for b in bare.boxes}
    assert {'projection', 'rack', 'map', 'sofa'} <= mats | {m for b in full.boxes for m in b.face_materials()}
    # at night every lamp of the five places is on; so is every lamp of an entered room
    assert all(full.facts['lamps_on'][r] for r in EXTENDED)
    # the doors of the rooms entered stand wide open
    sim = Simulation('cloudy', 0.98, 1, 40, visit=EXTENDED)
    opened = sim.facts()['doors_open']
    assert all(angle >= 85 for key, angle in opened.items()
               if any(key == f'x{p:+.1f}@{a:.1f}' for p, a in ((0.0, 1.4), (0.0, 9.0), (-1.2, 14.6), (2.0, 12.3))))


def test_visit_names_are_checked():
    assert visit_list('extended') == EXTENDED
    assert visit_list(None, 'meeting, storage') == ('storage', 'meeting')      # tour order
    assert visit_list('default') == ()
    assert set(ROOM_LOOPS) == set(UNSEEN_ROOMS)
    with pytest.raises(SimulationError, match='cannot visit kitchen'):
        visit_list(None, 'kitchen')
    with pytest.raises(SimulationError, match='unknown tour'):
        visit_list('grand')
