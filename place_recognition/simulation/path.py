"""The robot's drive: a tour through the five rooms like the IDOL2 runs, different for every seed.

The tour starts at the west end of the corridor, visits the one-person office, the two-person office,
the kitchen and the printer area (a loop in each), and drives back along the corridor. With `visit`
(the `extended` tour, or any rooms of ROOM_LOOPS) it also drives a loop into rooms that are not among
the five places (the meeting room, the south offices, the storage room), where it passes their door. Waypoints
are jittered by the seed (except in doorways, where the robot must pass the opening), joined by a
Catmull-Rom spline and sampled at equal arc length, one pose per frame at 5 frames per second; the
camera looks along the direction of travel plus a slow seeded look-around.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

FPS = 5.0
SPEED_CORRIDOR, SPEED_ROOM = 0.45, 0.3      # m/s at the natural pace
SPIN_RATE = 0.6                              # rad/s of the look-around turn
MAX_YAW_RATE = 1.0                           # rad/s: the heading follows the path no faster than this

# (x, y, jitter in metres, look-around turn here); jitter 0 pins doorway points
_CORRIDOR_START = [(0.9, 1.0, 0.15, False), (1.8, 1.0, 0.2, False)]
_ONE_PERSON = [(2.75, 1.05, 0.05, False), (2.75, 1.6, 0.0, False), (2.75, 2.4, 0.0, False), (2.45, 3.5, 0.15, False),
               (2.2, 4.6, 0.1, True), (2.2, 5.3, 0.15, False), (1.6, 5.75, 0.12, False), (1.95, 4.3, 0.15, False),
               (2.3, 3.0, 0.12, False), (2.75, 2.4, 0.0, False), (2.75, 1.6, 0.0, False)]
_TWO_PERSON = [(3.6, 1.0, 0.1, False), (4.25, 1.6, 0.0, False), (4.25, 2.4, 0.0, False), (5.1, 3.5, 0.15, False),
               (5.7, 4.25, 0.1, True), (6.0, 4.9, 0.15, False), (6.1, 5.45, 0.1, False), (5.4, 4.5, 0.15, False),
               (4.6, 3.4, 0.15, False), (4.25, 2.4, 0.0, False), (4.25, 1.6, 0.0, False)]
_KITCHEN = [(5.5, 1.0, 0.2, False), (7.5, 1.0, 0.2, False), (9.7, 1.0, 0.1, False), (10.35, 1.6, 0.0, False),
            (10.35, 2.4, 0.0, False), (10.2, 3.7, 0.1, False), (10.05, 4.5, 0.08, True), (10.05, 5.2, 0.1, False),
            (9.7, 5.85, 0.08, False), (9.95, 4.4, 0.1, False), (10.35, 3.0, 0.05, False), (10.35, 2.4, 0.0, False),
            (10.35, 1.6, 0.0, False)]
_PRINTER = [(11.3, 1.0, 0.1, False), (12.5, 1.0, 0.15, False), (13.8, 0.55, 0.15, False), (14.3, 0.45, 0.1, True),
            (14.9, 0.45, 0.15, False), (15.05, 1.05, 0.1, False), (14.2, -0.05, 0.1, False), (12.9, 0.25, 0.1, False),
            (12.0, 1.0, 0.1, False)]
_CORRIDOR_BACK = [(10.5, 1.0, 0.2, False), (8.0, 1.05, 0.2, False), (5.5, 0.95, 0.2, False), (3.0, 1.0, 0.2, False),
                  (1.2, 1.0, 0.1, False)]
TOUR = _CORRIDOR_START + _ONE_PERSON + _TWO_PERSON + _KITCHEN + _PRINTER + _CORRIDOR_BACK
_PER_SEGMENT = 40


def _south_office(dx: float) -> list:
    """A loop into a south office through its door (centre x = dx, wall y = 0; the leaf hinges at dx - 0.45)."""
    return [(dx, 0.45, 0.0, False), (dx, -0.45, 0.0, False), (dx + 0.3, -1.3, 0.1, False),
            (dx + 0.6, -2.1, 0.1, True), (dx - 0.6, -2.2, 0.1, False), (dx, -1.45, 0.05, False),
            (dx, -0.45, 0.0, False), (dx, 0.45, 0.0, False)]


# Loops into the rooms the default tour never enters: room -> (index of the TOUR waypoint after which the
# loop is driven, its waypoints). Each leaves and rejoins the tour through the room's door.
ROOM_LOOPS = {
    'office_south_1': (1, _south_office(1.85)),
    'office_south_2': (24, _south_office(5.65)),
    'office_south_3': (25, _south_office(9.45)),
    'storage': (42, [(15.05, -0.7, 0.0, False), (15.05, -1.7, 0.0, False), (15.0, -2.45, 0.05, False),
                     (14.0, -2.4, 0.1, False), (13.2, -2.45, 0.1, True), (12.45, -2.65, 0.08, False),
                     (13.6, -3.0, 0.08, False), (14.9, -3.0, 0.05, False), (15.3, -2.4, 0.05, False),
                     (15.05, -1.7, 0.0, False), (15.05, -0.7, 0.0, False)]),
    'meeting': (44, [(12.75, 1.35, 0.0, False), (12.75, 2.6, 0.0, False), (13.7, 2.75, 0.08, False),
                     (14.8, 2.8, 0.08, True), (15.5, 3.5, 0.05, False), (14.5, 2.95, 0.08, False),
                     (13.3, 2.6, 0.05, False), (12.75, 2.2, 0.0, False), (12.75, 1.35, 0.0, False)]),
}
UNSEEN_ROOMS = tuple(ROOM_LOOPS)
TOURS = {'default': (), 'extended': ('office_south_1', 'office_south_3', 'storage', 'meeting')}


def tour(visit=()) -> list:
    """The tour's waypoints, with a loop into each room of `visit` (names of ROOM_LOOPS) in its place
    along the drive; `visit` empty gives TOUR itself."""
    unknown = [r for r in visit if r not in ROOM_LOOPS]
    if unknown:
        raise ValueError(f"cannot visit {', '.join(unknown)} (rooms the tour can enter: {', '.join(UNSEEN_ROOMS)})")
    out = []
    for k, w in enumerate(TOUR):
        out.append(w)
        for room in UNSEEN_ROOMS:
            if room in visit and ROOM_LOOPS[room][0] == k:
                out.extend(ROOM_LOOPS[room][1])
    return out


@dataclass
class Drive:
    """One pose per frame: position (x, y), heading yaw (rad), time (s), and the spline's dense points."""

    x: np.ndarray
    y: np.ndarray
    yaw: np.ndarray
    time: np.ndarray
    dense_xy: np.ndarray          # the whole path, finely sampled (for keeping furniture clear of it)
    length: float
    pace: float                   # speed relative to the natural pace (2: twice as fast, fewer frames)
    drive_seconds: float          # time spent driving (the look-around turns excluded)

    @property
    def yaw_rate(self) -> np.ndarray:
        """rad/s at each frame (central differences, unwrapped)."""
        yaw = np.unwrap(self.yaw)
        return np.gradient(yaw, self.time) if len(yaw) > 1 else np.zeros_like(yaw)

    @property
    def speed(self) -> float:
        """Mean driving speed in m/s (the look-around turns excluded)."""
        return self.length / max(self.drive_seconds, 1e-9)


def _catmull_rom(points: np.ndarray, per_segment: int = _PER_SEGMENT) -> np.ndarray:
    p = np.vstack([points[:1], points, points[-1:]])
    t = np.linspace(0, 1, per_segment, endpoint=False)[:, None]
    out = []
    for i in range(1, len(p) - 2):
        p0, p1, p2, p3 = p[i - 1], p[i], p[i + 1], p[i + 2]
        out.append(0.5 * (2 * p1 + (-p0 + p2) * t + (2 * p0 - 5 * p1 + 4 * p2 - p3) * t ** 2
                          + (-p0 + 3 * p1 - 3 * p2 + p3) * t ** 3))
    out.append(points[-1:])
    return np.vstack(out)


def _smooth(values: np.ndarray, k: int) -> np.ndarray:
    kernel = np.hanning(2 * k + 1)
    kernel /= kernel.sum()
    return np.convolve(np.pad(values, k, mode='edge'), kernel, mode='valid')


@dataclass
class _Timeline:
    t: np.ndarray
    x: np.ndarray
    y: np.ndarray
    yaw: np.ndarray
    dense: np.ndarray
    length: float
    drive_seconds: float


def _timeline(seed: int, visit=()) -> _Timeline:
    """The tour (with loops into the rooms of `visit`) at the natural pace, finely sampled in time."""
    from place_recognition.simulation.building import room_at, rooms
    rng = np.random.default_rng([seed, 7001])
    waypoints = tour(visit)
    way = np.array([(x + rng.uniform(-j, j), y + rng.uniform(-j, j)) for x, y, j, _ in waypoints])
    spins = [k for k, w in enumerate(waypoints) if w[3]]
    spin_angle = {k: float(rng.choice([-1.0, 1.0]) * 2 * np.pi) for k in spins}
    dense = _catmull_rom(way)
    seg = np.linalg.norm(np.diff(dense, axis=0), axis=1)
    arc = np.concatenate([[0.0], np.cumsum(seg)])
    length = float(arc[-1])
    # heading: direction of travel smoothed over ~0.6 m, plus a slow seeded sway (none in doorways)
    ds = 0.005
    s = np.arange(0, length + ds, ds)
    x, y = np.interp(s, arc, dense[:, 0]), np.interp(s, arc, dense[:, 1])
    k = max(1, int(0.6 / ds))
    heading = _smooth(np.unwrap(np.arctan2(np.gradient(y), np.gradient(x))), k)
    knots = np.arange(0, length + 2.5, 2.5)
    sway = _smooth(np.interp(s, knots, rng.uniform(-0.45, 0.45, len(knots))), k)
    doors = np.array([(w[0], w[1]) for w in waypoints if w[2] == 0.0])
    near_door = np.min(np.hypot(x[:, None] - doors[None, :, 0], y[:, None] - doors[None, :, 1]), axis=1)
    sway *= np.clip((near_door - 0.5) / 0.8, 0.0, 1.0)
    # speed: slower in the rooms than in the corridor and printer area, slowest in doorways
    room_list = rooms()
    where = room_at(room_list, x, y)
    fast = np.isin(where, [i for i, r in enumerate(room_list) if r.name in ('corridor', 'printer_area')])
    speed = np.where(fast, SPEED_CORRIDOR, SPEED_ROOM) * np.clip(0.55 + near_door / 1.5, 0.55, 1.0)
    speed = _smooth(speed, k)
    dt = ds / speed
    t_drive = np.concatenate([[0.0], np.cumsum(dt[:-1])])
    # look-around turns: the robot stops at the marked waypoints and turns once around
    t_parts, x_parts, y_parts, yaw_parts = [], [], [], []
    offset_t, extra_yaw, start = 0.0, 0.0, 0
    for k_way in spins + [None]:
        stop = len(s) if k_way is None else int(np.searchsorted(s, arc[k_way * _PER_SEGMENT]))
        sl = slice(start, stop)
        t_parts.append(t_drive[sl] + offset_t)
        x_parts.append(x[sl])
        y_parts.append(y[sl])
        yaw_parts.append(heading[sl] + sway[sl] + extra_yaw)
        if k_way is None:
            break
        angle = spin_angle[k_way]
        duration = abs(angle) / SPIN_RATE
        tau = np.linspace(0, 1, int(duration / 0.02) + 2)[1:-1]
        ease = tau - np.sin(2 * np.pi * tau) / (2 * np.pi)          # starts and stops smoothly
        t0 = t_drive[stop] + offset_t if stop < len(s) else t_parts[-1][-1]
        t_parts.append(t0 + tau * duration)
        x_parts.append(np.full(len(tau), x[stop]))
        y_parts.append(np.full(len(tau), y[stop]))
        yaw_parts.append(heading[stop] + sway[stop] + extra_yaw + angle * ease)
        extra_yaw += angle
        offset_t += duration
        start = stop
    t_all, yaw_all = np.concatenate(t_parts), np.concatenate(yaw_parts)
    return _Timeline(t_all, np.concatenate(x_parts), np.concatenate(y_parts), _rate_limited(t_all, yaw_all),
                     dense, length, float(t_drive[-1]))


def _rate_limited(t: np.ndarray, yaw: np.ndarray, rate: float = MAX_YAW_RATE) -> np.ndarray:
    """The heading steered towards `yaw` no faster than `rate` (a sequential filter over the samples)."""
    step = np.diff(t, prepend=t[0]) * rate
    out = np.empty_like(yaw)
    current = yaw[0]
    for i, (target, limit) in enumerate(zip(yaw.tolist(), step.tolist())):
        current += min(max(target - current, -limit), limit)
        out[i] = current
    return out


def default_frames(seed: int = 0, visit=()) -> int:
    """Frames of a run at the natural pace (0.3 m/s in rooms, 0.45 m/s in the corridor, 5 frames per second)."""
    return int(_timeline(seed, tuple(visit)).t[-1] * FPS) + 1


def plan_drive(seed: int, frames: int, visit=()) -> Drive:
    """The seeded tour in `frames` frames at 5 fps: always the whole tour, so fewer frames drive faster;
    `visit`: rooms of ROOM_LOOPS the tour also enters (default none: the IDOL2 tour)."""
    if frames < 2:
        raise ValueError(f'a drive needs at least 2 frames, got {frames}')
    tl = _timeline(seed, tuple(visit))
    natural = tl.t[-1]
    when = np.linspace(0.0, natural, frames)
    x, y = np.interp(when, tl.t, tl.x), np.interp(when, tl.t, tl.y)
    yaw = np.interp(when, tl.t, tl.yaw)
    time = np.arange(frames) / FPS
    pace = natural / max(time[-1], 1e-9)
    return Drive(x, y, yaw, time, tl.dense, tl.length, pace, tl.drive_seconds / pace)
