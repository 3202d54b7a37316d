"""The simulated office: a five-room part of a floor (the layout of KTH-IDOL2) and what moves between runs.

Plan (metres, x east, y north; walls on the lines, 12 cm thick, ceiling at 2.7 m):

    y=6.5 +----------+--------------+-------------+-------------+   windows on the north wall
          | one-     |  two-person  |   kitchen   |  (meeting)  |
          | person   |  office      |             |             |
    y=2.0 +---D------+-D------------+---------D---+----D--------+
          |  corridor                             |  printer    |   window on the east wall
    y=0.0 +---D----------D-----------------D------+  area       |
          | (office)   (office)      (office)     +--------D----+ y=-1.2
          |                                       |  (storage)  |
    y=-4  +---------------------------------------+-------------+
         x=0                                    11.5            16

The five labelled rooms are the corridor, the printer area (the corridor's wider east end), the kitchen,
and the one- and two-person offices; the rooms in brackets are never entered but are seen through doors.
Paint, floors, doors, desks, chairs and lamps are shared between rooms; posters, shelves, the kitchen
units and the printer are specific. A run's seed moves furniture, opens and closes doors, switches
lamps, places people and jitters the drive (see `furnish`).
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from place_recognition.simulation.geometry import Box, Cylinder, Sphere, box_from_bounds

CEILING = 2.7
HALF_WALL = 0.06
DOOR_WIDTH = 0.9
DOOR_HEIGHT = 2.05
SILL, WINDOW_TOP = 0.85, 2.3
PLACES = ('corridor', 'printer_area', 'kitchen', 'one_person_office', 'two_person_office')
LAMP_RADIANCE = 6.0           # emission of a lit ceiling panel (it over-exposes, as real ones do)
SCREEN_RADIANCE = 1.2
EXIT_RADIANCE = 2.0


@dataclass
class Window:
    """A window opening: `axis` 'x' (in a wall along x at y = pos) or 'y'; span a0..a1 along the wall;
    `inward` is the unit normal pointing into the room."""

    axis: str
    pos: float
    a0: float
    a1: float
    inward: tuple[float, float, float]
    z0: float = SILL
    z1: float = WINDOW_TOP

    def patches(self, nu: int = 3, nv: int = 2) -> tuple[np.ndarray, float]:
        """(n, 3) centres of nu x nv patches just inside the room, and the area of one patch."""
        us = self.a0 + (np.arange(nu) + 0.5) * (self.a1 - self.a0) / nu
        vs = self.z0 + (np.arange(nv) + 0.5) * (self.z1 - self.z0) / nv
        u, v = np.meshgrid(us, vs)
        inside = self.pos + (HALF_WALL + 0.01) * (self.inward[1] if self.axis == 'x' else self.inward[0])
        if self.axis == 'x':
            pts = np.stack([u.ravel(), np.full(u.size, inside), v.ravel()], axis=1)
        else:
            pts = np.stack([np.full(u.size, inside), u.ravel(), v.ravel()], axis=1)
        return pts, (self.a1 - self.a0) * (self.z1 - self.z0) / (nu * nv)


@dataclass
class Room:
    name: str
    x0: float
    x1: float
    y0: float
    y1: float
    floor: str
    paint: str
    lamps: list[tuple[float, float]]
    labelled: bool = True
    windows: list[Window] = field(default_factory=list)
    lamps_on: bool = True
    entered: bool = False         # a room beyond the five places that this run's drive enters

    def contains(self, x, y):
        return ((np.asarray(x) >= self.x0) & (np.asarray(x) < self.x1)
                & (np.asarray(y) >= self.y0) & (np.asarray(y) < self.y1))


def rooms() -> list[Room]:
    """The rooms of the floor; labelled ones first, in PLACES order."""
    r = [
        Room('corridor', 0.0, 11.5, 0.0, 2.0, 'floor_corridor', 'paint_corridor',
             [(1.4, 1.0), (3.9, 1.0), (6.4, 1.0), (8.9, 1.0), (11.0, 1.0)]),
        Room('printer_area', 11.5, 16.0, -1.2, 2.0, 'floor_corridor', 'paint_corridor', [(13.0, 0.4), (15.0, 0.4)],
             windows=[Window('y', 16.0, -0.6, 1.4, (-1.0, 0.0, 0.0))]),
        Room('kitchen', 8.0, 11.5, 2.0, 6.5, 'floor_kitchen', 'paint_kitchen', [(9.75, 3.4), (9.75, 5.2)],
             windows=[Window('x', 6.5, 8.9, 10.5, (0.0, -1.0, 0.0))]),
        Room('one_person_office', 0.0, 3.4, 2.0, 6.5, 'floor', 'paint', [(1.7, 3.4), (1.7, 5.2)],
             windows=[Window('x', 6.5, 0.9, 2.5, (0.0, -1.0, 0.0))]),
        Room('two_person_office', 3.4, 8.0, 2.0, 6.5, 'floor', 'paint',
             [(4.9, 3.4), (6.6, 3.4), (4.9, 5.2), (6.6, 5.2)],
             windows=[Window('x', 6.5, 4.1, 5.5, (0.0, -1.0, 0.0)), Window('x', 6.5, 6.0, 7.4, (0.0, -1.0, 0.0))]),
        Room('meeting', 11.5, 16.0, 2.0, 6.5, 'carpet_office', 'paint', [(13.0, 4.2), (14.8, 4.2)], labelled=False,
             windows=[Window('x', 6.5, 12.5, 14.0, (0.0, -1.0, 0.0)), Window('x', 6.5, 14.5, 15.5, (0.0, -1.0, 0.0))]),
        Room('office_south_1', 0.0, 3.8, -4.0, 0.0, 'floor', 'paint', [(1.9, -2.0)], labelled=False,
             windows=[Window('x', -4.0, 1.2, 2.6, (0.0, 1.0, 0.0))]),
        Room('office_south_2', 3.8, 7.6, -4.0, 0.0, 'floor', 'paint', [(5.7, -2.0)], labelled=False,
             windows=[Window('x', -4.0, 5.0, 6.4, (0.0, 1.0, 0.0))]),
        Room('office_south_3', 7.6, 11.5, -4.0, 0.0, 'floor', 'paint', [(9.5, -2.0)], labelled=False,
             windows=[Window('x', -4.0, 8.8, 10.2, (0.0, 1.0, 0.0))]),
        Room('storage', 11.5, 16.0, -4.0, -1.2, 'floor', 'paint', [(13.7, -2.6)], labelled=False,
             windows=[Window('x', -4.0, 13.0, 14.5, (0.0, 1.0, 0.0))]),
    ]
    return r


def room_at(room_list: list[Room], x, y) -> np.ndarray:
    """Index of the room containing each point (-1: outside every room)."""
    x, y = np.asarray(x, float), np.asarray(y, float)
    out = np.full(np.broadcast(x, y).shape, -1, np.int64)
    for i, r in enumerate(room_list):
        out[(out < 0) & r.contains(x, y)] = i
    return out


# ---------------------------------------------------------------------- doors (fixed openings)
@dataclass
class Door:
    """A door opening in a wall; `side` +1 opens into the room on the positive side of the wall."""

    axis: str
    pos: float
    a0: float
    a1: float
    side: int
    sign: int                   # index into the sign materials
    entered: bool = False       # one of the robot's rooms: always open during a run
    hinge_at_end: bool = False  # hinged at a1 instead of a0


DOOR_OF_ROOM = {'meeting': 3, 'office_south_1': 4, 'office_south_2': 5, 'office_south_3': 6, 'storage': 7}


DOORS = [
    Door('x', 2.0, 2.3, 3.2, +1, 0, True, True),   # one-person office
    Door('x', 2.0, 3.8, 4.7, +1, 1, True),     # two-person office
    Door('x', 2.0, 9.9, 10.8, +1, 2, True),    # kitchen
    Door('x', 2.0, 12.3, 13.2, +1, 3),         # meeting room
    Door('x', 0.0, 1.4, 2.3, -1, 4),           # south offices
    Door('x', 0.0, 5.2, 6.1, -1, 5),
    Door('x', 0.0, 9.0, 9.9, -1, 6),
    Door('x', -1.2, 14.6, 15.5, -1, 7),        # storage
    Door('y', 0.0, 0.55, 1.45, -1, 8),         # exit at the west end of the corridor
]


# ---------------------------------------------------------------------- building shell
def _wall(axis: str, pos: float, a0: float, a1: float, openings, neg: str, pos_mat: str,
          skirting: tuple[bool, bool] = (True, True)) -> list[Box]:
    """Boxes of a wall on the line (axis 'x': y = pos, from x = a0 to a1) with rectangular openings
    (b0, b1, z0, z1); faces on the negative side get material `neg`, on the positive side `pos_mat`."""
    boxes = []
    openings = sorted(openings)

    def seg(b0, b1, z0, z1):
        if b1 - b0 < 1e-6 or z1 - z0 < 1e-6:
            return
        if axis == 'x':
            mats = (neg, neg, neg, pos_mat, neg, neg)
            boxes.append(box_from_bounds((b0, pos - HALF_WALL, z0), (b1, pos + HALF_WALL, z1), mats))
        else:
            mats = (neg, pos_mat, neg, neg, neg, neg)
            boxes.append(box_from_bounds((pos - HALF_WALL, b0, z0), (pos + HALF_WALL, b1, z1), mats))

    cursor = a0
    for b0, b1, z0, z1 in openings:
        seg(cursor, b0, 0.0, CEILING)
        seg(b0, b1, 0.0, z0)
        seg(b0, b1, z1, CEILING)
        cursor = b1
    seg(cursor, a1, 0.0, CEILING)
    # skirting boards on both faces, interrupted by door openings
    gaps = [(b0, b1) for b0, b1, z0, _ in openings if z0 <= 0.0]
    pieces, cursor = [], a0
    for b0, b1 in gaps:
        pieces.append((cursor, b0))
        cursor = b1
    pieces.append((cursor, a1))
    for b0, b1 in pieces:
        if b1 - b0 < 0.05:
            continue
        for s, want in ((-1, skirting[0]), (1, skirting[1])):
            if not want:
                continue
            inner = pos + s * HALF_WALL
            lo, hi = (inner, inner + s * 0.012) if s > 0 else (inner - 0.012, inner)
            if axis == 'x':
                boxes.append(box_from_bounds((b0, min(lo, hi), 0.0), (b1, max(lo, hi), 0.08), 'skirting'))
            else:
                boxes.append(box_from_bounds((min(lo, hi), b0, 0.0), (max(lo, hi), b1, 0.08), 'skirting'))
    return boxes


def _window_fittings(w: Window) -> list[Box]:
    """Frame, mullion, sill and radiator of a window (on the room side)."""
    out = []
    t = 0.05
    s = w.inward[1] if w.axis == 'x' else w.inward[0]
    mid = (w.a0 + w.a1) / 2

    def box(a0, a1, n0, n1, z0, z1, mat):
        n_lo, n_hi = w.pos + s * n0, w.pos + s * n1
        lo_n, hi_n = min(n_lo, n_hi), max(n_lo, n_hi)
        if w.axis == 'x':
            out.append(box_from_bounds((a0, lo_n, z0), (a1, hi_n, z1), mat))
        else:
            out.append(box_from_bounds((lo_n, a0, z0), (hi_n, a1, z1), mat))

    box(w.a0, w.a0 + t, -0.03, 0.03, w.z0, w.z1, 'window_frame')
    box(w.a1 - t, w.a1, -0.03, 0.03, w.z0, w.z1, 'window_frame')
    box(w.a0, w.a1, -0.03, 0.03, w.z1 - t, w.z1, 'window_frame')
    box(w.a0, w.a1, -0.03, 0.03, w.z0, w.z0 + t, 'window_frame')
    box(mid - 0.03, mid + 0.03, -0.03, 0.03, w.z0, w.z1, 'window_frame')
    box(w.a0 + 0.02, w.a1 - 0.02, -0.02, 0.03, w.z0 + 0.75 * (w.z1 - w.z0), w.z0 + 0.75 * (w.z1 - w.z0) + 0.04,
        'window_frame')
    box(w.a0 - 0.05, w.a1 + 0.05, HALF_WALL - 0.01, HALF_WALL + 0.2, w.z0 - 0.03, w.z0, 'sill')
    box(w.a0 + 0.1, w.a1 - 0.1, HALF_WALL + 0.03, HALF_WALL + 0.11, 0.15, 0.7, 'radiator')
    return out


def shell(room_list: list[Room]) -> list[Box]:
    """Walls (with door and window openings), floors, ceilings, door frames, windows, lamps."""
    boxes: list[Box] = []
    by_name = {r.name: r for r in room_list}
    paint = {name: r.paint for name, r in by_name.items()}
    door_open = {}
    for d in DOORS:
        door_open.setdefault((d.axis, d.pos), []).append((d.a0, d.a1, 0.0, DOOR_HEIGHT))
    win_open = {}
    for r in room_list:
        for w in r.windows:
            win_open.setdefault((w.axis, w.pos), []).append((w.a0, w.a1, w.z0, w.z1))

    def openings(axis, pos, a0, a1):
        return [o for o in door_open.get((axis, pos), []) + win_open.get((axis, pos), []) if a0 <= o[0] and o[1] <= a1]

    e = HALF_WALL
    # exterior walls (outside faces: paint, never seen from inside)
    boxes += _wall('x', 6.5, -e, 3.4, openings('x', 6.5, -e, 3.4), paint['one_person_office'], 'paint', (True, False))
    boxes += _wall('x', 6.5, 3.4, 8.0, openings('x', 6.5, 3.4, 8.0), paint['two_person_office'], 'paint', (True, False))
    boxes += _wall('x', 6.5, 8.0, 11.5, openings('x', 6.5, 8.0, 11.5), paint['kitchen'], 'paint', (True, False))
    boxes += _wall('x', 6.5, 11.5, 16 + e, openings('x', 6.5, 11.5, 16 + e), paint['meeting'], 'paint', (True, False))
    for x0, x1, name in ((-e, 3.8, 'office_south_1'), (3.8, 7.6, 'office_south_2'), (7.6, 11.5, 'office_south_3'),
                         (11.5, 16 + e, 'storage')):
        boxes += _wall('x', -4.0, x0, x1, openings('x', -4.0, x0, x1), 'paint', paint[name], (False, True))
    boxes += _wall('y', 0.0, -4.0, 0.0, [], 'paint', paint['office_south_1'], (False, True))
    boxes += _wall('y', 0.0, 0.0, 2.0, openings('y', 0.0, 0.0, 2.0), 'paint', paint['corridor'], (False, True))
    boxes += _wall('y', 0.0, 2.0, 6.5, [], 'paint', paint['one_person_office'], (False, True))
    boxes += _wall('y', 16.0, -4.0, -1.2, [], paint['storage'], 'paint', (True, False))
    boxes += _wall('y', 16.0, -1.2, 2.0, openings('y', 16.0, -1.2, 2.0), paint['printer_area'], 'paint', (True, False))
    boxes += _wall('y', 16.0, 2.0, 6.5, [], paint['meeting'], 'paint', (True, False))
    # corridor walls
    boxes += _wall('x', 2.0, e, 3.4, openings('x', 2.0, e, 3.4), paint['corridor'], paint['one_person_office'])
    boxes += _wall('x', 2.0, 3.4, 8.0, openings('x', 2.0, 3.4, 8.0), paint['corridor'], paint['two_person_office'])
    boxes += _wall('x', 2.0, 8.0, 11.5, openings('x', 2.0, 8.0, 11.5), paint['corridor'], paint['kitchen'])
    boxes += _wall('x', 2.0, 11.5, 16 - e, openings('x', 2.0, 11.5, 16 - e), paint['printer_area'], paint['meeting'])
    boxes += _wall('x', 0.0, e, 3.8, openings('x', 0.0, e, 3.8), paint['office_south_1'], paint['corridor'])
    boxes += _wall('x', 0.0, 3.8, 7.6, openings('x', 0.0, 3.8, 7.6), paint['office_south_2'], paint['corridor'])
    boxes += _wall('x', 0.0, 7.6, 11.5 + e, openings('x', 0.0, 7.6, 11.5 + e), paint['office_south_3'],
                   paint['corridor'])
    boxes += _wall('x', -1.2, 11.5 + e, 16 - e, openings('x', -1.2, 11.5 + e, 16 - e), paint['storage'],
                   paint['printer_area'])
    # partitions
    boxes += _wall('y', 3.4, 2.0 + e, 6.5 - e, [], paint['one_person_office'], paint['two_person_office'])
    boxes += _wall('y', 8.0, 2.0 + e, 6.5 - e, [], paint['two_person_office'], paint['kitchen'])
    boxes += _wall('y', 11.5, 2.0 + e, 6.5 - e, [], paint['kitchen'], paint['meeting'])
    boxes += _wall('y', 3.8, -4.0 + e, 0.0 - e, [], paint['office_south_1'], paint['office_south_2'])
    boxes += _wall('y', 7.6, -4.0 + e, 0.0 - e, [], paint['office_south_2'], paint['office_south_3'])
    boxes += _wall('y', 11.5, -4.0 + e, -1.2 - e, [], paint['office_south_3'], paint['storage'])
    boxes += _wall('y', 11.5, -1.2 - e, 0.0 - e, [], paint['office_south_3'], paint['printer_area'])
    # floors, ceilings, lamps, windows
    for r in room_list:
        boxes.append(box_from_bounds((r.x0, r.y0, -0.02), (r.x1, r.y1, 0.0), r.floor))
        boxes.append(box_from_bounds((r.x0, r.y0, CEILING), (r.x1, r.y1, CEILING + 0.05), 'ceiling'))
        for lx, ly in r.lamps:
            boxes.append(Box((lx, ly, CEILING - 0.015), (0.6, 0.15, 0.015), 'lamp',
                             emit=LAMP_RADIANCE if r.lamps_on else 0.0,
                             occluder=False))
        for w in r.windows:
            boxes += _window_fittings(w)
    # door frames (both faces of the wall) and signs beside the doors
    for d in DOORS:
        for b0, b1 in ((d.a0 - 0.05, d.a0), (d.a1, d.a1 + 0.05)):
            boxes.append(_along(d.axis, d.pos, b0, b1, -HALF_WALL - 0.012, HALF_WALL + 0.012, 0.0, DOOR_HEIGHT + 0.05,
                                'door_frame'))
        boxes.append(_along(d.axis, d.pos, d.a0, d.a1, -HALF_WALL - 0.012, HALF_WALL + 0.012, DOOR_HEIGHT,
                            DOOR_HEIGHT + 0.05, 'door_frame'))
        side_out = -d.side      # the corridor side: where the sign hangs
        n0, n1 = (HALF_WALL, HALF_WALL + 0.01) if side_out > 0 else (-HALF_WALL - 0.01, -HALF_WALL)
        mat = 'exit_sign' if d.sign == 8 else f'sign_{d.sign}'
        if d.sign == 8:
            b = _along(d.axis, d.pos, d.a0 + 0.25, d.a1 - 0.25, n0, n1, DOOR_HEIGHT + 0.1, DOOR_HEIGHT + 0.3, mat)
            b.emit = EXIT_RADIANCE
            boxes.append(b)
        else:
            boxes.append(_along(d.axis, d.pos, d.a1 + 0.12, d.a1 + 0.36, n0, n1, 1.45, 1.57, mat))
    return boxes


def _along(axis: str, pos: float, b0: float, b1: float, n0: float, n1: float, z0: float, z1: float, mat) -> Box:
    """A box spanning b0..b1 along a wall on line `pos`, n0..n1 across it (relative to the line)."""
    if axis == 'x':
        return box_from_bounds((b0, pos + n0, z0), (b1, pos + n1, z1), mat)
    return box_from_bounds((pos + n0, b0, z0), (pos + n1, b1, z1), mat)


def outdoors(night: bool, level: float) -> list[Box]:
    """What the windows look out on: a backdrop on every side and the ground (emissive, unlit, no shadows)."""
    from place_recognition.simulation.textures import OUTSIDE_SPAN
    mat = 'outside_night' if night else 'outside_day'
    kw = dict(emit=level, occluder=False)
    top = OUTSIDE_SPAN[1] - 1.0
    return [
        box_from_bounds((-40, 30, -1), (56, 31, top), mat, **kw),
        box_from_bounds((-40, -31, -1), (56, -30, top), mat, **kw),
        box_from_bounds((45, -40, -1), (46, 56, top), mat, **kw),
        box_from_bounds((-31, -40, -1), (-30, 56, top), mat, **kw),
        box_from_bounds((-40, -40, -1.0), (56, 56, -0.03), 'ground', emit=level * (0.03 if night else 1.0),
                        occluder=False),
        box_from_bounds((-40, -40, top), (56, 56, top + 1), 'sky', emit=level * (0.02 if night else 1.0),
                        occluder=False),
    ]


# ---------------------------------------------------------------------- furniture
def wall_item(axis: str, pos: float, inward: int, a0: float, a1: float, z0: float, z1: float, mat: str,
              depth: float = 0.012) -> Box:
    """A flat item hung on the room side of a wall (poster, board, notice)."""
    n0 = inward * HALF_WALL
    n1 = n0 + inward * depth
    return _along(axis, pos, a0, a1, min(n0, n1), max(n0, n1), z0, z1, mat)


def desk(x: float, y: float, w: float, d: float, yaw: float, pedestal: bool = True) -> list[Box]:
    """A desk: top at 0.75 m, four legs, an optional drawer pedestal. (x, y) is the centre; width w along
    the desk's local x axis, depth d along local y (local -y is where the user sits)."""
    c, s = np.cos(yaw), np.sin(yaw)

    def at(lx, ly):
        return x + c * lx - s * ly, y + s * lx + c * ly

    out = [Box((x, y, 0.735), (w / 2, d / 2, 0.015),
               ('desk_edge', 'desk_edge', 'desk_edge', 'desk_edge', 'desk', 'desk'),
               yaw=yaw)]
    for lx in (-w / 2 + 0.04, w / 2 - 0.04):
        for ly in (-d / 2 + 0.04, d / 2 - 0.04):
            px, py = at(lx, ly)
            out.append(Box((px, py, 0.36), (0.025, 0.025, 0.36), 'steel', yaw=yaw))
    px, py = at(0.0, d / 2 - 0.03)
    out.append(Box((px, py, 0.5), (w / 2 - 0.07, 0.01, 0.2), 'desk', yaw=yaw))    # modesty panel
    if pedestal:
        px, py = at(w / 2 - 0.27, 0.02)
        out.append(Box((px, py, 0.31), (0.2, d / 2 - 0.08, 0.29),
                       ('cabinet_side', 'cabinet_side', 'cabinet', 'cabinet_side', 'cabinet_side', 'cabinet_side'),
                       yaw=yaw))
    return out


def chair(x: float, y: float, yaw: float, fabric: str = 'chair', office: bool = True) -> tuple[list, list]:
    """An office chair (seat, back, stem, star base) or, office=False, a four-legged kitchen chair.
    yaw: the direction the sitter faces. Returns (boxes, cylinders)."""
    c, s = np.cos(yaw), np.sin(yaw)
    bx, by = x - 0.21 * c, y - 0.21 * s
    boxes = [Box((x, y, 0.46), (0.23, 0.23, 0.035), fabric, yaw=yaw),
             Box((bx, by, 0.78 if office else 0.72), (0.025, 0.22, 0.24 if office else 0.2), fabric, yaw=yaw)]
    cyls = []
    if office:
        cyls.append(Cylinder(x, y, 0.025, 0.08, 0.43, 'black'))
        boxes.append(Box((x, y, 0.06), (0.3, 0.03, 0.02), 'black', yaw=yaw + 0.3))
        boxes.append(Box((x, y, 0.06), (0.03, 0.3, 0.02), 'black', yaw=yaw + 0.3))
    else:
        for lx in (-0.19, 0.19):
            for ly in (-0.19, 0.19):
                cyls.append(Cylinder(x + c * lx - s * ly, y + s * lx + c * ly, 0.015, 0.0, 0.43, 'steel'))
    return boxes, cyls


def desk_clutter(rng: np.random.Generator, x: float, y: float, w: float, d: float, yaw: float) -> tuple[list, list]:
    """Books, papers, a mug, a phone, a lamp, binders on the two ends of a desk (centre x, y; see `desk`)."""
    c, s = np.cos(yaw), np.sin(yaw)
    boxes: list[Box] = []
    cyls: list[Cylinder] = []

    def at(lx, ly):
        return x + c * lx - s * ly, y + s * lx + c * ly

    slots = [(-w / 2 + 0.22, 0.05), (-w / 2 + 0.22, d / 2 - 0.2), (w / 2 - 0.2, 0.08), (w / 2 - 0.25, d / 2 - 0.18)]
    order = rng.permutation(len(slots))
    kinds = rng.choice(['books', 'papers', 'mug', 'phone', 'lamp', 'binders', 'none'], size=len(slots))
    top = 0.75
    for k, kind in zip(order, kinds):
        lx, ly = slots[k]
        lx, ly = lx + rng.uniform(-0.05, 0.05), ly + rng.uniform(-0.05, 0.05)
        px, py = at(lx, ly)
        a = yaw + rng.uniform(-0.5, 0.5)
        if kind == 'books':
            z = top
            for _ in range(int(rng.integers(1, 4))):
                hgt = rng.uniform(0.02, 0.04)
                boxes.append(Box((px, py, z + hgt / 2), (0.12, 0.085, hgt / 2), f'book_{int(rng.integers(0, 6))}',
                                 yaw=a + rng.uniform(-0.2, 0.2)))
                z += hgt
        elif kind == 'papers':
            hgt = rng.uniform(0.01, 0.05)
            boxes.append(Box((px, py, top + hgt / 2), (0.15, 0.105, hgt / 2), 'paper', yaw=a))
        elif kind == 'mug':
            cyls.append(Cylinder(px, py, 0.04, top, top + 0.1, 'mug'))
        elif kind == 'phone':
            boxes.append(Box((px, py, top + 0.03), (0.1, 0.09, 0.03), 'black', yaw=a))
        elif kind == 'lamp':
            cyls.append(Cylinder(px, py, 0.07, top, top + 0.02, 'black'))
            cyls.append(Cylinder(px, py, 0.012, top + 0.02, top + 0.4, 'steel'))
            boxes.append(Box((px + 0.06 * np.cos(a), py + 0.06 * np.sin(a), top + 0.42), (0.09, 0.05, 0.03), 'black',
                             yaw=a))
        elif kind == 'binders':
            for j in range(int(rng.integers(2, 5))):
                bx, by = at(lx + 0.055 * j - 0.08, ly)
                boxes.append(Box((bx, by, top + 0.16), (0.025, 0.14, 0.16), f'book_{int(rng.integers(0, 6))}', yaw=yaw))
    return boxes, cyls


def monitor(x: float, y: float, yaw: float, on: bool, screen: str = 'screen') -> list[Box]:
    """A flat screen on a stand at desk height facing direction yaw."""
    c, s = np.cos(yaw), np.sin(yaw)
    mats = ['monitor'] * 6
    mats[1] = screen                      # local +x faces the viewer
    return [Box((x, y, 1.1), (0.02, 0.28, 0.17), tuple(mats), yaw=yaw, emit=SCREEN_RADIANCE if on else 0.0),
            Box((x - 0.03 * c, y - 0.03 * s, 0.85), (0.02, 0.03, 0.1), 'monitor', yaw=yaw),
            Box((x - 0.03 * c, y - 0.03 * s, 0.755), (0.09, 0.12, 0.006), 'monitor', yaw=yaw)]


def unit(x0, y0, x1, y1, z0, z1, front: str, side: str, facing: str) -> Box:
    """A box (shelf, cabinet, appliance) whose face `facing` ('-x', '+x', '-y', '+y') gets material `front`."""
    mats = [side] * 6
    mats[{'-x': 0, '+x': 1, '-y': 2, '+y': 3}[facing]] = front
    return box_from_bounds((x0, y0, z0), (x1, y1, z1), tuple(mats))


def plant(x: float, y: float, scale: float = 1.0) -> tuple[list, list]:
    cyls = [Cylinder(x, y, 0.14 * scale, 0.0, 0.32 * scale, 'pot')]
    spheres = [Sphere((x, y, 0.62 * scale), 0.3 * scale, 'leaves'),
               Sphere((x + 0.1 * scale, y - 0.05 * scale, 0.95 * scale), 0.2 * scale, 'leaves')]
    return cyls, spheres


def person(x: float, y: float, facing: float, rng: np.random.Generator) -> tuple[list, list]:
    """A standing person: legs, torso, arms and a head (cylinders and spheres)."""
    k = int(rng.integers(0, 7))
    skin = f'skin_{int(rng.integers(0, 3))}'
    h = rng.uniform(0.92, 1.08)
    c, s = np.cos(facing), np.sin(facing)
    px, py = -s, c                                  # to the person's left
    cyls = [Cylinder(x + 0.09 * px, y + 0.09 * py, 0.075, 0.0, 0.86 * h, f'trousers_{k}'),
            Cylinder(x - 0.09 * px, y - 0.09 * py, 0.075, 0.0, 0.86 * h, f'trousers_{k}'),
            Cylinder(x, y, 0.19, 0.84 * h, 1.45 * h, f'shirt_{k}'),
            Cylinder(x + 0.23 * px, y + 0.23 * py, 0.05, 0.82 * h, 1.4 * h, f'shirt_{k}'),
            Cylinder(x - 0.23 * px, y - 0.23 * py, 0.05, 0.82 * h, 1.4 * h, f'shirt_{k}'),
            Cylinder(x, y, 0.05, 1.45 * h, 1.52 * h, skin)]
    spheres = [Sphere((x, y, 1.62 * h), 0.11, skin),
               Sphere((x - 0.03 * c, y - 0.03 * s, 1.65 * h), 0.112, 'hair')]
    return cyls, spheres


@dataclass
class Furnishing:
    """Everything in the building for one run, and facts about the run's variation."""

    boxes: list[Box]
    cylinders: list[Cylinder]
    spheres: list[Sphere]
    rooms: list[Room]
    facts: dict


def _keep_clear(footprint_xy: np.ndarray, radius: float, path_xy: np.ndarray, clearance: float) -> bool:
    """True when a disc of `radius` around each footprint point stays `clearance` away from the path."""
    if len(path_xy) == 0:
        return True
    d = np.linalg.norm(path_xy[None, :, :] - np.atleast_2d(footprint_xy)[:, None, :], axis=2)
    return bool(d.min() >= radius + clearance)


def furnish(rng: np.random.Generator, path_xy: np.ndarray, lighting, visit=()) -> Furnishing:
    """The building furnished for one run: fixed furniture jittered, chairs, doors, lamps, screens,
    small items and people drawn from `rng`, all kept clear of the drive `path_xy` (n, 2).

    `visit`: rooms beyond the five places that the drive enters. Then every such room is furnished
    like the places, each with its own specifics (`_furnish_beyond`), the entered ones have their door
    wide open and their lamps switched like a place's. With no `visit` (the IDOL2 tour) those rooms,
    only seen through doors, keep a desk and a shelf each, exactly as before they could be entered."""
    room_list = rooms()
    visit = tuple(visit)
    full = bool(visit)
    for r in room_list:
        r.entered = r.name in visit
        if full and r.name == 'storage':
            r.floor = 'floor_concrete'
        if full and r.name == 'office_south_3':
            r.floor = 'carpet_green'
    entered_doors = {DOOR_OF_ROOM[name] for name in visit}
    facts: dict = {'lamps_on': {}, 'doors_open': {}, 'people': 0}
    for r in room_list:
        r.lamps_on = lighting.lamps_on(r, rng)
        facts['lamps_on'][r.name] = bool(r.lamps_on)
    boxes = shell(room_list)
    cyls: list[Cylinder] = []
    spheres: list[Sphere] = []
    J = lambda a=0.06: float(rng.uniform(-a, a))            # noqa: E731  small furniture jitter

    def add(parts):
        b, c = parts if isinstance(parts, tuple) else (parts, [])
        boxes.extend(b)
        cyls.extend(c)

    # anything that moves between runs is placed here: clear of the path and of each other
    placed: list[tuple[float, float, float]] = []

    def place(candidates, radius, clearance, tries=12):
        for _ in range(tries):
            x, y = candidates()
            if not _keep_clear(np.array([x, y]), radius, path_xy, clearance):
                continue
            if any(np.hypot(x - px, y - py) < radius + pr + 0.05 for px, py, pr in placed):
                continue
            placed.append((x, y, radius))
            return x, y
        return None


    # doors: the robot's rooms open wide; the others open or closed
    for d in DOORS:
        angle = rng.uniform(1.5, 1.68) if d.entered or d.sign in entered_doors else \
            (rng.uniform(0.3, 1.6) if rng.random() < 0.35 else 0.0)
        if d.sign == 8:
            angle = 0.0
        facts['doors_open'][f'{d.axis}{d.pos:+.1f}@{d.a0:.1f}'] = round(float(np.degrees(angle)))
        boxes.extend(door_leaf(d, angle))

    screens_on = lighting.screens_on(rng)
    # one-person office: desk on the west wall, shelf on the east wall, cabinet under the window
    add(desk(0.46 + J(0.03), 4.4 + J(0.15), 1.6, 0.8, -np.pi / 2))
    add(monitor(0.3, 4.4 + J(0.1), 0.0, screens_on))
    boxes.append(Box((0.62, 4.4, 0.755), (0.075, 0.22, 0.006), ('keyboard',) * 6, yaw=np.pi / 2))
    boxes.append(unit(3.0, 3.0 + J(), 3.34, 4.4 + J(), 0.0, 2.0, 'bookshelf_a', 'desk_edge', '-x'))
    boxes.append(unit(2.4 + J(), 6.0, 3.3, 6.44, 0.0, 0.75, 'cabinet', 'cabinet_side', '-y'))
    boxes.append(wall_item('x', 2.0, +1, 0.3, 1.9, 1.0, 1.9, 'whiteboard'))
    boxes.append(wall_item('y', 3.4, -1, 4.6, 5.4, 1.2, 2.0, 'poster_0'))
    boxes.append(wall_item('y', 0.0, +1, 2.4, 3.2, 1.2, 2.0, 'poster_1'))
    # two-person office: desks on the north and east walls, shelves on the west wall
    add(desk(4.8 + J(0.15), 6.07 + J(0.02), 1.6, 0.74, np.pi))
    add(monitor(4.8, 6.25, -np.pi / 2, screens_on, 'screen_b'))
    add(desk(7.57 + J(0.02), 4.4 + J(0.15), 1.6, 0.74, -np.pi / 2))
    add(monitor(7.75, 4.4, np.pi, screens_on))
    boxes.append(unit(3.46, 3.0 + J(), 3.8, 4.8, 0.0, 2.0, 'bookshelf_b', 'desk_edge', '+x'))
    boxes.append(unit(3.46, 5.0, 3.8, 6.0 + J(), 0.0, 1.2, 'bookshelf_c', 'desk_edge', '+x'))
    boxes.append(unit(6.6 + J(), 2.06, 7.9, 2.5, 0.0, 0.75, 'cabinet', 'cabinet_side', '+y'))
    boxes.append(wall_item('x', 2.0, +1, 5.0, 6.4, 1.0, 1.9, 'whiteboard_b'))
    boxes.append(wall_item('y', 8.0, -1, 2.6, 3.3, 1.2, 2.0, 'poster_2'))
    boxes.append(wall_item('y', 3.4, +1, 4.9, 5.6, 1.3, 2.1, 'poster_3'))
    # kitchen: counter, sink, appliances and upper cabinets on the east wall, table in the west half
    for k, y0 in enumerate((3.0, 3.8, 4.6)):
        boxes.append(unit(10.84, y0, 11.44, y0 + 0.8, 0.0, 0.86, 'kitchen_unit', 'kitchen_unit', '-x'))
        boxes.append(unit(11.09, y0, 11.44, y0 + 0.8, 1.5, 2.2, 'kitchen_upper', 'kitchen_unit', '-x'))
    boxes.append(box_from_bounds((10.82, 3.0, 0.86), (11.44, 5.4, 0.9), 'countertop'))
    boxes.append(box_from_bounds((11.43, 3.0, 0.9), (11.44, 5.4, 1.5), 'kitchen_tiles'))
    boxes.append(box_from_bounds((11.0, 4.0, 0.9), (11.35, 4.5, 0.905), 'steel'))
    boxes.append(unit(10.8, 5.45, 11.44, 6.1, 0.0, 1.8, 'fridge', 'cabinet_side', '-x'))
    mx = 3.2 + J(0.15)
    boxes.append(unit(11.05, mx, 11.4, mx + 0.5, 0.9, 1.2, 'microwave', 'cabinet_side', '-x'))
    cy = 4.8 + J(0.1)
    boxes.append(unit(11.1, cy, 11.4, cy + 0.3, 0.9, 1.3, 'coffee', 'black', '-x'))
    tx, ty = 8.42 + J(0.03), 4.6 + J(0.12)                    # table against the west wall
    boxes.append(Box((tx, ty, 0.735), (0.35, 0.6, 0.015), 'table_top'))
    for lx in (-0.31, 0.31):
        for ly in (-0.56, 0.56):
            cyls.append(Cylinder(tx + lx, ty + ly, 0.02, 0.0, 0.72, 'steel'))
    for cx_, cy_, yaw in ((tx + 0.55, ty - 0.28, np.pi), (tx + 0.55, ty + 0.28, np.pi), (tx, ty - 0.85, np.pi / 2),
                          (tx, ty + 0.85, -np.pi / 2)):
        if rng.random() < 0.9:
            spot = place(lambda: (cx_ + J(0.12), cy_ + J(0.12)), 0.3, 0.25)
            if spot:
                add(chair(spot[0], spot[1], yaw + J(0.4), 'kitchen_chair', office=False))
    cyls.append(Cylinder(11.1, 3.9 + J(0.15), 0.08, 0.9, 1.12, 'kettle'))
    boxes.append(unit(11.15, 5.1, 11.4, 5.35, 0.9, 1.08, 'black', 'kettle', '-x'))
    boxes.append(wall_item('y', 8.0, +1, 4.3, 5.0, 1.3, 1.8, 'picture_3'))
    boxes.append(wall_item('x', 2.0, +1, 10.95, 11.25, 2.0, 2.3, 'clock'))
    boxes.append(wall_item('y', 8.0, +1, 3.0, 4.0, 1.1, 1.8, 'notice'))
    boxes.append(wall_item('x', 2.0, +1, 8.4, 9.2, 1.2, 2.0, 'poster_4'))
    # printer area: copier, binders, small printer, paper and recycling
    boxes.append(unit(12.1, -1.14, 13.3, -0.44, 0.0, 1.1, 'printer', 'printer_side', '+y'))
    boxes.append(box_from_bounds((12.2, -1.0, 1.1), (13.0, -0.6, 1.18), 'printer_side'))
    boxes.append(unit(13.6, 1.6, 15.2, 1.94, 0.0, 1.8, 'binders', 'desk_edge', '-y'))
    boxes.append(unit(15.4, -1.1, 15.94, -0.5, 0.0, 0.75, 'cabinet', 'cabinet_side', '-x'))
    boxes.append(unit(15.45, -1.05, 15.9, -0.6, 0.75, 1.05, 'printer_small', 'printer_side', '-x'))
    boxes.append(wall_item('x', -1.2, +1, 13.6, 14.4, 1.2, 1.9, 'notice_b'))
    boxes.append(wall_item('y', 11.5, +1, -1.1, -0.2, 1.1, 1.9, 'poster_5'))
    # corridor: notice boards, posters, extinguisher
    boxes.append(wall_item('x', 0.0, +1, 3.0, 4.2, 1.1, 1.85, 'notice_c'))
    boxes.append(wall_item('x', 2.0, -1, 6.0, 6.7, 1.2, 2.0, 'poster_6'))
    boxes.append(wall_item('x', 0.0, +1, 7.0, 7.7, 1.2, 2.0, 'poster_7'))
    boxes.append(wall_item('x', 2.0, -1, 1.0, 1.9, 1.1, 1.8, 'notice'))
    cyls.append(Cylinder(8.2, 1.88, 0.08, 0.3, 0.85, 'extinguisher'))
    # generic rooms seen through doors: a desk and a shelf each
    for x0 in (0.0, 3.8, 7.6):
        add(desk(x0 + 1.9 + J(0.3), -3.4, 1.6, 0.8, 0.0, pedestal=False))
        boxes.append(unit(x0 + 0.3, -0.4, x0 + 1.3, -0.06, 0.0, 1.8, 'bookshelf_c', 'desk_edge', '-y'))
    add(desk(13.7, 4.3, 2.4, 1.1, 0.0, pedestal=False))
    boxes.append(unit(12.0, -3.9, 15.8, -3.5, 0.0, 2.0, 'binders', 'desk_edge', '+y'))

    # pictures, clocks, calendars (fixed: they belong to the rooms)
    boxes.append(wall_item('y', 3.4, -1, 2.4, 2.75, 1.3, 1.6, 'calendar'))
    boxes.append(wall_item('y', 0.0, +1, 3.9, 4.7, 1.4, 1.9, 'picture_1'))
    boxes.append(wall_item('x', 2.0, +1, 6.85, 7.15, 2.0, 2.3, 'clock'))
    boxes.append(wall_item('x', 6.5, -1, 5.57, 5.93, 1.4, 1.8, 'picture_2'))
    boxes.append(wall_item('y', 8.0, -1, 5.5, 5.8, 1.4, 1.7, 'calendar_b'))
    boxes.append(wall_item('y', 16.0, -1, -1.15, -0.75, 1.3, 1.8, 'picture_4'))
    boxes.append(wall_item('x', 2.0, -1, 15.3, 15.6, 1.3, 1.6, 'calendar'))
    boxes.append(wall_item('x', 0.0, +1, 4.4, 4.7, 2.0, 2.3, 'clock'))
    boxes.append(wall_item('x', 2.0, -1, 7.0, 7.8, 1.3, 1.85, 'picture_0'))
    # shared fittings: ceiling vents, smoke detectors, light switches beside the doors
    for r in room_list:
        if not r.labelled and not full:
            continue
        for k, (lx, ly) in enumerate(r.lamps):
            if k % 2 == 0:
                vx, vy = lx + 0.9 if lx + 1.2 < r.x1 else lx - 0.9, ly
                boxes.append(Box((vx, vy, CEILING - 0.005), (0.2, 0.2, 0.005), 'grille', occluder=False))
        cyls.append(Cylinder((r.x0 + r.x1) / 2 + 0.4, (r.y0 + r.y1) / 2 - 0.3, 0.06, CEILING - 0.04, CEILING, 'switch',
                             occluder=False))
    for d in DOORS[:8]:
        for side in (-1, 1):
            n0, n1 = (HALF_WALL, HALF_WALL + 0.012) if side > 0 else (-HALF_WALL - 0.012, -HALF_WALL)
            boxes.append(_along(d.axis, d.pos, d.a0 - 0.2, d.a0 - 0.12, n0, n1, 1.05, 1.17, 'switch'))
    # things on the desks and by them, moved between runs
    for dx, dy, dyaw, dw, dd in ((0.46, 4.4, -np.pi / 2, 1.6, 0.8), (4.8, 6.07, np.pi, 1.6, 0.74),
                                 (7.57, 4.4, -np.pi / 2, 1.6, 0.74)):
        b, c = desk_clutter(rng, dx, dy, dw, dd, dyaw)
        boxes.extend(b)
        cyls.extend(c)
    if rng.random() < 0.6:
        boxes.append(wall_item('y', 3.4, -1, 2.2, 2.5, 0.9, 1.7, 'coat', depth=0.1))
    if rng.random() < 0.5:
        boxes.append(wall_item('y', 8.0, -1, 2.3, 2.65, 0.9, 1.7, 'coat', depth=0.1))

    # movable items: office chairs, bins, plants, paper boxes, people (kept clear of the path)
    for cx_, cy_, yaw in ((1.25, 4.4, np.pi), (4.8, 5.45, np.pi / 2), (6.85, 4.4, 0.0)):
        spot = place(lambda: (cx_ + rng.uniform(-0.25, 0.25), cy_ + rng.uniform(-0.3, 0.3)), 0.33, 0.3)
        if spot:
            add(chair(spot[0], spot[1], yaw + rng.uniform(-0.8, 0.8)))
    for region in ((0.3, 0.7, 5.6, 6.2), (3.6, 4.0, 2.3, 2.8), (7.5, 7.8, 5.8, 6.2), (8.3, 8.6, 2.3, 2.7),
                   (15.3, 15.8, 1.4, 1.8), (0.3, 0.6, 0.15, 0.3), (10.0, 11.0, 1.75, 1.85)):
        if rng.random() < 0.6:
            spot = place(lambda: (rng.uniform(region[0], region[1]), rng.uniform(region[2], region[3])), 0.16, 0.2)
            if spot:
                cyls.append(Cylinder(spot[0], spot[1], 0.15, 0.0, 0.36,
                                     'bin' if rng.random() < 0.5 else 'recycle_blue'))
    for region in ((0.25, 0.6, 5.7, 6.2), (7.45, 7.7, 5.75, 6.15), (12.0, 12.4, 1.5, 1.75), (6.0, 7.0, 0.25, 0.35)):
        if rng.random() < 0.5:
            spot = place(lambda: (rng.uniform(region[0], region[1]), rng.uniform(region[2], region[3])), 0.3, 0.15)
            if spot:
                c, s = plant(spot[0], spot[1], rng.uniform(0.8, 1.15))
                cyls.extend(c)
                spheres.extend(s)
    for region in ((0.9, 1.2, 3.3, 3.6), (5.8, 6.3, 5.55, 5.75), (7.0, 7.15, 3.2, 3.5)):   # bags by the desks
        if rng.random() < 0.5:
            spot = place(lambda: (rng.uniform(region[0], region[1]), rng.uniform(region[2], region[3])), 0.2, 0.2)
            if spot:
                boxes.append(Box((spot[0], spot[1], 0.18), (0.15, 0.08, 0.18), 'bag', yaw=rng.uniform(0, np.pi)))
    for _ in range(int(rng.integers(1, 5))):                      # paper boxes in the printer area
        spot = place(lambda: (rng.uniform(14.4, 15.3), rng.uniform(-1.1, -0.6)), 0.25, 0.2)
        if spot:
            yaw = rng.uniform(-0.4, 0.4)
            boxes.append(Box((spot[0], spot[1], 0.15), (0.2, 0.15, 0.15), 'cardboard', yaw=yaw))
            if rng.random() < 0.5:
                boxes.append(Box((spot[0], spot[1], 0.4), (0.19, 0.14, 0.1), 'cardboard', yaw=yaw + 0.1))
    cyls.append(Cylinder(14.05, -0.95, 0.16, 0.0, 0.55, 'recycle_blue'))
    cyls.append(Cylinder(14.42, -0.95, 0.16, 0.0, 0.55, 'recycle_green'))
    people_regions = ((0.5, 11.0, 0.35, 1.65), (0.8, 3.0, 2.8, 6.0), (4.0, 7.6, 2.6, 5.8), (8.3, 10.6, 2.5, 6.0),
                      (11.8, 15.6, -0.3, 1.7))
    for _ in range(int(rng.integers(0, 4))):
        region = people_regions[int(rng.integers(0, len(people_regions)))]
        spot = place(lambda: (rng.uniform(region[0], region[1]), rng.uniform(region[2], region[3])), 0.3, 0.35)
        if spot:
            c, s = person(spot[0], spot[1], rng.uniform(-np.pi, np.pi), rng)
            cyls.extend(c)
            spheres.extend(s)
            facts['people'] += 1
    if full:
        _furnish_beyond(rng, J, add, place, boxes, cyls, spheres, screens_on)
        facts['entered_rooms'] = list(visit)
    facts['movable_items'] = len(placed)
    return Furnishing(boxes, cyls, spheres, room_list, facts)


def _furnish_beyond(rng, J, add, place, boxes, cyls, spheres, screens_on) -> None:
    """The rooms beyond the five places, furnished like them: the shared desks, chairs, lamps and
    clutter, plus what each room alone has (kept clear of the drive by `place` where it moves)."""
    def chair_at(x, y, yaw, fabric='chair', office=True, spread=0.15):
        spot = place(lambda: (x + rng.uniform(-spread, spread), y + rng.uniform(-spread, spread)), 0.33, 0.25)
        if spot:
            add(chair(spot[0], spot[1], yaw + rng.uniform(-0.4, 0.4), fabric, office))

    # meeting room: a long wooden table with red chairs, a projection screen, a whiteboard, a projector
    boxes.append(Box((13.7, 4.3, 0.755), (1.2, 0.58, 0.02), 'table_meeting'))
    for x in (12.9, 13.7, 14.5):
        chair_at(x, 3.4, np.pi / 2, 'chair_meeting', spread=0.08)
        chair_at(x, 5.2, -np.pi / 2, 'chair_meeting', spread=0.08)
    boxes.append(wall_item('y', 11.5, +1, 3.1, 5.5, 0.95, 2.35, 'projection'))
    boxes.append(wall_item('y', 16.0, -1, 3.3, 5.3, 0.9, 2.0, 'whiteboard_c'))
    boxes.append(Box((13.9, 4.3, 2.52), (0.18, 0.15, 0.06), 'projector', occluder=False))
    cyls.append(Cylinder(13.9, 4.3, 0.02, 2.58, CEILING, 'steel', occluder=False))
    cyls.append(Cylinder(13.4 + J(0.2), 4.3, 0.11, 0.775, 0.81, 'black'))           # conference phone
    boxes.append(wall_item('x', 2.0, +1, 13.7, 14.6, 1.2, 2.0, 'poster_8'))
    boxes.append(wall_item('x', 2.0, +1, 15.2, 15.5, 2.0, 2.3, 'clock'))
    spot = place(lambda: (rng.uniform(15.5, 15.7), rng.uniform(5.8, 6.0)), 0.3, 0.2)
    if spot:
        c, sp = plant(spot[0], spot[1], rng.uniform(1.0, 1.25))
        cyls.extend(c)
        spheres.extend(sp)
    # office_south_1: one person's office like the others, a tall shelf, a filing cabinet and a map
    x = 1.9
    add(monitor(x, -3.62, np.pi / 2, screens_on, 'screen_b'))
    chair_at(x, -2.75, -np.pi / 2)
    boxes.append(unit(0.06, -3.2, 0.4, -1.5, 0.0, 2.1, 'bookshelf_d', 'desk_edge', '+x'))
    boxes.append(unit(3.2, -3.94, 3.74, -3.4, 0.0, 1.3, 'filing', 'cabinet_side', '+y'))
    boxes.append(wall_item('y', 3.8, -1, -2.9, -1.6, 1.1, 1.9, 'map'))
    b, c = desk_clutter(rng, x, -3.4, 1.6, 0.8, 0.0)
    boxes.extend(b)
    cyls.extend(c)
    # office_south_2 (seen through its door only, in the extended tour): a second desk on the west wall
    add(desk(4.3, -2.0 + J(0.1), 1.4, 0.7, np.pi / 2, pedestal=True))
    add(monitor(4.15, -2.0, 0.0, screens_on))
    boxes.append(wall_item('y', 7.6, -1, -2.8, -1.9, 1.2, 2.0, 'poster_9'))
    boxes.append(unit(6.8, -3.94, 7.54, -3.5, 0.0, 1.1, 'filing', 'cabinet_side', '+y'))
    # office_south_3: a quiet room: sofa, low round table, a whiteboard, a poster, a green carpet
    boxes.append(box_from_bounds((10.7, -2.9, 0.0), (11.44, -1.0, 0.42), 'sofa'))
    boxes.append(box_from_bounds((11.2, -2.9, 0.42), (11.44, -1.0, 0.85), 'sofa'))
    for y0, y1 in ((-3.1, -2.9), (-1.0, -0.8)):
        boxes.append(box_from_bounds((10.7, y0, 0.0), (11.44, y1, 0.6), 'sofa'))
    tx, ty = 10.05 + J(0.05), -3.0
    cyls.append(Cylinder(tx, ty, 0.35, 0.45, 0.48, 'table_top'))
    cyls.append(Cylinder(tx, ty, 0.04, 0.0, 0.45, 'steel'))
    boxes.append(wall_item('y', 7.6, +1, -3.2, -1.6, 0.9, 1.9, 'whiteboard_d'))
    boxes.append(wall_item('x', 0.0, -1, 7.9, 8.7, 1.2, 2.0, 'poster_10'))
    chair_at(8.3, -3.35, np.pi / 4, 'chair_green', office=False, spread=0.1)
    # storage: blue steel racks of boxes along the walls, stacked cartons, a yellow bucket
    boxes.append(unit(11.56, -3.45, 12.0, -1.6, 0.0, 2.2, 'rack', 'rack_side', '+x'))
    boxes.append(unit(12.3, -1.68, 14.3, -1.26, 0.0, 2.0, 'rack', 'rack_side', '-y'))
    for _ in range(int(rng.integers(3, 6))):
        spot = place(lambda: (rng.uniform(12.6, 15.6), rng.uniform(-3.4, -3.2)), 0.3, 0.2)
        if spot:
            yaw = rng.uniform(-0.3, 0.3)
            for level in range(int(rng.integers(1, 4))):
                boxes.append(Box((spot[0], spot[1], 0.15 + 0.3 * level), (0.22, 0.16, 0.15), 'cardboard',
                                 yaw=yaw + 0.1 * level))
    spot = place(lambda: (rng.uniform(15.5, 15.7), rng.uniform(-2.2, -1.6)), 0.16, 0.2)
    if spot:
        cyls.append(Cylinder(spot[0], spot[1], 0.15, 0.0, 0.32, 'bucket'))


def door_leaf(d: Door, angle: float) -> list[Box]:
    """The leaf (and handles) of door `d` swung `angle` radians into the room on its `side`."""
    end = d.a1 if d.hinge_at_end else d.a0
    if d.axis == 'x':
        e, n = np.array([1.0, 0.0]), np.array([0.0, 1.0])
        hinge = np.array([end, d.pos])
    else:
        e, n = np.array([0.0, 1.0]), np.array([1.0, 0.0])
        hinge = np.array([d.pos, end])
    n = n * d.side
    if d.hinge_at_end:
        e = -e
    hinge = hinge + n * (HALF_WALL - 0.02) if angle > 0 else hinge
    direction = np.cos(angle) * e + np.sin(angle) * n
    normal = -np.sin(angle) * e + np.cos(angle) * n
    yaw = float(np.arctan2(direction[1], direction[0]))
    width = d.a1 - d.a0 - 0.02
    centre = hinge + direction * (width / 2 + 0.01)
    if angle > 0:
        centre = centre + normal * 0.021
    out = [Box((centre[0], centre[1], DOOR_HEIGHT / 2), (width / 2, 0.02, DOOR_HEIGHT / 2 - 0.005), 'door', yaw=yaw)]
    for s in (-1, 1):
        h = hinge + direction * (width - 0.08) + normal * s * 0.05 + (normal * 0.021 if angle > 0 else 0)
        out.append(Box((h[0], h[1], 1.0), (0.06, 0.015, 0.012), 'handle', yaw=yaw))
    return out


def clearances(furnishing: Furnishing, path_xy: np.ndarray, below: float = 1.3) -> list[tuple[float, str]]:
    """(distance in metres from the path, description) for every obstacle the robot could hit: boxes and
    cylinders whose bottom is below `below` metres (floors excluded). Used by the tests to check the drive."""
    out = []
    p = np.asarray(path_xy, float)
    for b in furnishing.boxes:
        if b.center[2] - b.half[2] >= below or b.center[2] + b.half[2] <= 0.001:
            continue
        c, s = np.cos(b.yaw), np.sin(b.yaw)
        rel = p - np.asarray(b.center[:2])
        local = np.stack([c * rel[:, 0] + s * rel[:, 1], -s * rel[:, 0] + c * rel[:, 1]], axis=1)
        gap = np.maximum(np.abs(local) - np.asarray(b.half[:2]), 0.0)
        out.append((float(np.linalg.norm(gap, axis=1).min()), f'box {b.face_materials()[0]} at {b.center[:2]}'))
    for cyl in furnishing.cylinders:
        if cyl.z0 >= below:
            continue
        d = np.hypot(p[:, 0] - cyl.x, p[:, 1] - cyl.y).min() - cyl.radius
        out.append((float(max(d, 0.0)), f'cylinder {cyl.material} at {(round(cyl.x, 2), round(cyl.y, 2))}'))
    return out
