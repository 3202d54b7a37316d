"""One simulated run: a seeded drive through the furnished, lit office, rendered frame by frame.

`Simulation(lighting, camera_height, seed, frames)` builds everything the seed decides (drive,
furniture, doors, lamps, people, sun) and bakes the light once; `frames()` then yields one
`SimFrame` per pose. `size` is the camera's (width, height) in pixels (default 320 x 240) at the same
horizontal field of view: another robot's camera; the drive and the scene do not depend on it.
`write_run` stores a run as IDOL-style images plus `places.lst` (and optionally a
rosbag2 bag). The same arguments always give the same images.
"""
from __future__ import annotations

import csv
import json
import os
import shutil
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Iterator

import cv2
import numpy as np

from place_recognition.simulation.building import CEILING, PLACES, furnish, outdoors, room_at
from place_recognition.simulation.camera import Intrinsics, Sensor
from place_recognition.simulation.geometry import Scene
from place_recognition.simulation.lighting import LIGHTINGS, condition, sun_direction
from place_recognition.simulation.path import FPS, TOURS, UNSEEN_ROOMS, default_frames, plan_drive
from place_recognition.simulation.renderer import Renderer, World, lit_boxes
from place_recognition.simulation.textures import material_table
from place_recognition.util.progress import progress as show_progress

SIMULATOR_VERSION = 1
MIN_HEIGHT, MAX_HEIGHT = 0.2, 2.0
MIN_FRAMES = 20
MAX_FRAMES = 100_000
MIN_SIZE, MAX_SIZE = 32, 1920      # camera width and height in pixels
JPEG_QUALITY = 92


class SimulationError(ValueError):
    """A bad simulation request (one clear line)."""


@dataclass
class SimFrame:
    index: int
    time: float
    image: np.ndarray             # BGR uint8, height x width of the camera (240 x 320 by default)
    label: str
    x: float
    y: float
    z: float
    yaw: float
    exposure_s: float
    gain: float


def visit_list(tour: str | None = None, visit=None) -> tuple[str, ...]:
    """The rooms beyond the five places a drive enters: those of the named `tour` ('default': none,
    'extended') plus the `visit` names (a comma-separated string or a sequence), in tour order."""
    if tour is not None and tour not in TOURS:
        raise SimulationError(f"unknown tour {tour!r} (expected one of {', '.join(TOURS)})")
    names = list(TOURS[tour or 'default'])
    extra = [v.strip() for v in visit.split(',')] if isinstance(visit, str) else list(visit or ())
    bad = [v for v in extra if v not in UNSEEN_ROOMS]
    if bad:
        raise SimulationError(f"cannot visit {', '.join(bad) or 'an empty name'}: the rooms a drive can enter besides "
                              f"the five places are {', '.join(UNSEEN_ROOMS)}")
    names += extra
    return tuple(r for r in UNSEEN_ROOMS if r in names)


def check_request(lighting: str, camera_height: float, seed: int, frames: int | None,
                  size: tuple[int, int] | None = None) -> None:
    """Raise SimulationError for an impossible request."""
    if lighting not in LIGHTINGS:
        raise SimulationError(f"unknown lighting {lighting!r} (expected one of {', '.join(LIGHTINGS)})")
    if not (isinstance(camera_height, (int, float)) and np.isfinite(camera_height)
            and MIN_HEIGHT <= camera_height <= MAX_HEIGHT):
        raise SimulationError(f'camera height must be between {MIN_HEIGHT} and {MAX_HEIGHT} m '
                              f'(the ceiling is at {CEILING} m), got {camera_height}')
    if isinstance(seed, bool) or int(seed) != seed or not 0 <= seed <= 2**32 - 1:
        raise SimulationError(f'seed must be a whole number from 0 to 2**32 - 1, got {seed}')
    if frames is not None and (isinstance(frames, bool) or int(frames) != frames
                               or not MIN_FRAMES <= frames <= MAX_FRAMES):
        raise SimulationError(f'frames must be a whole number from {MIN_FRAMES} (the tour visits five rooms) to '
                              f'{MAX_FRAMES} (about 5.5 hours at 5 fps), got {frames}')
    if size is not None and (not isinstance(size, (tuple, list)) or len(size) != 2 or not all(
            isinstance(v, (int, np.integer)) and not isinstance(v, bool) and MIN_SIZE <= v <= MAX_SIZE for v in size)):
        raise SimulationError(f'the camera size must be (width, height) in whole pixels from {MIN_SIZE} to {MAX_SIZE}, '
                              f'got {size!r}')


class Simulation:
    """A seeded run: drive, furniture, lighting and camera, ready to render."""

    def __init__(self, lighting: str, camera_height: float, seed: int, frames: int | None = None, visit=(),
                 size: tuple[int, int] | None = None):
        check_request(lighting, camera_height, seed, frames, size)
        self.intrinsics = Intrinsics() if size is None else Intrinsics(int(size[0]), int(size[1]))
        self.visit = visit_list(None, visit)
        self.lighting_name = lighting
        self.camera_height = float(camera_height)
        self.seed = int(seed)
        self.n_frames = int(frames) if frames is not None else default_frames(self.seed, self.visit)
        self.lighting = condition(lighting)
        t0 = time.perf_counter()
        self.drive = plan_drive(self.seed, self.n_frames, self.visit)
        rng = np.random.default_rng([self.seed, 11])
        self.furnishing = furnish(rng, self.drive.dense_xy, self.lighting, self.visit)
        sun = sun_direction(rng) if self.lighting.sun > 0 else None
        out = outdoors(lighting == 'night', self.lighting.outside)
        table = material_table()
        boxes = self.furnishing.boxes + out
        self.scene = Scene.pack(boxes, self.furnishing.cylinders, self.furnishing.spheres, table.index)
        self.world = World.build(self.scene, self.furnishing.rooms, self.lighting, table, sun,
                                 lit_boxes(self.scene, len(out)))
        self.renderer = Renderer(self.world, self.intrinsics)
        self.setup_seconds = time.perf_counter() - t0
        rooms = self.furnishing.rooms
        at = room_at(rooms, self.drive.x, self.drive.y)
        if np.any(at < 0):
            raise AssertionError('the drive leaves the building')   # a bug in the tour, not a user error
        self.labels = [rooms[i].name for i in at]
        if any(label not in PLACES + self.visit for label in self.labels):
            raise AssertionError('the drive enters a room that is neither one of the five places nor visited')

    def facts(self) -> dict:
        """What the seed decided, for run.json (`visit` and `frames_per_room` only for a drive that enters
        rooms beyond the five places)."""
        extra = {} if not self.visit else {
            'visit': list(self.visit), 'frames_per_room': {r: self.labels.count(r) for r in self.visit}}
        return {'simulator_version': SIMULATOR_VERSION, 'lighting': self.lighting_name,
                'camera_height_m': self.camera_height, 'seed': self.seed, 'frames': self.n_frames, 'fps': FPS,
                'image_size': [self.intrinsics.width, self.intrinsics.height],
                'horizontal_fov_deg': self.intrinsics.h_fov_deg, 'tour_length_m': round(self.drive.length, 3),
                'speed_m_per_s': round(self.drive.speed, 3),
                'sun_direction': None if self.world.sun is None else [round(float(v), 4) for v in self.world.sun],
                'places': list(PLACES),
                'frames_per_place': {p: self.labels.count(p) for p in PLACES}, **extra,
                **self.furnishing.facts}

    def frames(self, progress: bool = False) -> Iterator[SimFrame]:
        """Render the run frame by frame (deterministic: noise and vibration are seeded per run)."""
        sensor = Sensor(self.intrinsics)
        rng = np.random.default_rng([self.seed, 23, int(round(self.camera_height * 1000)),
                                     LIGHTINGS.index(self.lighting_name)])
        d = self.drive
        yaw_rate = d.yaw_rate
        frames = show_progress(range(self.n_frames), desc=f'simulating {self.lighting_name} {self.camera_height:g} m',
                               unit='frame', enabled=progress)
        for i in frames:
            pitch = np.radians(0.4) * rng.standard_normal()
            roll = np.radians(0.3) * rng.standard_normal()
            rad = self.renderer.radiance(float(d.x[i]), float(d.y[i]), self.camera_height, float(d.yaw[i]), pitch, roll)
            image = sensor.capture(rad, float(yaw_rate[i]), rng)
            yield SimFrame(i, float(d.time[i]), image, self.labels[i], float(d.x[i]), float(d.y[i]),
                           self.camera_height, float(d.yaw[i]), sensor.last['exposure_s'], sensor.last['gain'])


def write_run(out: str | os.PathLike, lighting: str, camera_height: float, seed: int, frames: int | None = None,
              bag: bool = False, progress: bool = False, visit=(), size: tuple[int, int] | None = None) -> dict:
    """Simulate a run into folder `out` (which must not exist or be empty): `images/*.jpg`, `places.lst`
    (`images/NNNNNN.jpg label` lines), `poses.csv`, `run.json`, and with `bag` a rosbag2 bag `bag/`.
    `visit`: rooms beyond the five places the drive also enters (see `visit_list`); their frames are
    labelled with the room's name; `size`: the camera's (width, height) (default 320 x 240).
    Written to a temporary folder first, so an interrupted run leaves nothing half-written."""
    out = Path(out)
    if out.exists() and (not out.is_dir() or any(out.iterdir())):
        raise SimulationError(f'{out}: already exists; remove it or choose another output folder (nothing was written)')
    check_request(lighting, camera_height, seed, frames, size)
    visit = visit_list(None, visit)
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f'.{out.name}.', dir=out.parent))
    umask = os.umask(0)
    os.umask(umask)
    os.chmod(tmp, 0o777 & ~umask)        # mkdtemp makes it private; a run is an ordinary folder
    try:
        sim = Simulation(lighting, camera_height, seed, frames, visit, size)
        (tmp / 'images').mkdir()
        lines, poses = [], []
        render_s = 0.0
        t_prev = time.perf_counter()
        for f in sim.frames(progress):
            render_s += time.perf_counter() - t_prev
            name = f'images/{f.index:06d}.jpg'
            ok, buf = cv2.imencode('.jpg', f.image, [cv2.IMWRITE_JPEG_QUALITY, JPEG_QUALITY])
            if not ok:
                raise OSError(f'cannot encode frame {f.index}')
            (tmp / name).write_bytes(buf.tobytes())
            lines.append(f'{name} {f.label}')
            poses.append([f.index, f'{f.time:.3f}', f'{f.x:.4f}', f'{f.y:.4f}', f'{f.z:.3f}', f'{f.yaw:.5f}',
                          f'{f.exposure_s:.6f}', f'{f.gain:.3f}', f.label])
            t_prev = time.perf_counter()
        (tmp / 'places.lst').write_text('\n'.join(lines) + '\n')
        with open(tmp / 'poses.csv', 'w', newline='') as stream:
            writer = csv.writer(stream)
            writer.writerow(['frame', 'time_s', 'x_m', 'y_m', 'z_m', 'yaw_rad', 'exposure_s', 'gain', 'label'])
            writer.writerows(poses)
        facts = sim.facts()
        facts['render_seconds'] = round(render_s, 3)
        facts['setup_seconds'] = round(sim.setup_seconds, 3)
        if bag:
            from place_recognition.data.bags import export_bag
            from place_recognition.data.folders import load_list_file
            export_bag(load_list_file(str(tmp / 'places.lst')), str(tmp / 'bag'), fps=FPS)
            facts['bag'] = 'bag'
        timing = {k: facts.pop(k) for k in ('render_seconds', 'setup_seconds')}
        (tmp / 'run.json').write_text(json.dumps(facts, indent=1) + '\n')
        if out.exists():
            out.rmdir()              # empty (checked above)
        os.replace(tmp, out)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return {**facts, **timing}
