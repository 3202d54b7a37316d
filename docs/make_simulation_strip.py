"""Render docs/simulation_strip.png: the same views under the three lightings and at both camera heights.

Run from the repository root: .venv/bin/python docs/make_simulation_strip.py
(rows: places; columns: cloudy, sunny, night at 0.98 m, then cloudy at 0.36 m; seed 1 furniture).
"""
import sys
from pathlib import Path

import cv2
import numpy as np

from place_recognition.simulation import Simulation
from place_recognition.simulation.camera import Sensor

VIEWS = [('two-person office', (6.9, 2.7, 2.25)), ('kitchen', (10.3, 3.0, 1.95)), ('corridor', (1.3, 1.05, 0.02)),
         ('printer area', (12.6, 1.3, -0.55))]
COLUMNS = [('cloudy', 0.98), ('sunny', 0.98), ('night', 0.98), ('cloudy', 0.36)]


def tile(sim: Simulation, x: float, y: float, yaw: float) -> np.ndarray:
    sensor = Sensor()
    rng = np.random.default_rng(0)
    radiance = sim.renderer.radiance(x, y, sim.camera_height, yaw)
    for _ in range(8):                                    # let auto-exposure settle on the view
        image = sensor.capture(radiance, 0.0, rng)
    return image


def main(out: str = 'docs/simulation_strip.png') -> None:
    sims = {c: Simulation(c[0], c[1], 1, 100) for c in COLUMNS}
    rows = []
    for name, (x, y, yaw) in VIEWS:
        tiles = []
        for (light, height) in COLUMNS:
            image = tile(sims[(light, height)], x, y, yaw).copy()
            label = f'{name}: {light}, {height:g} m'
            cv2.rectangle(image, (0, 0), (10 + 8 * len(label), 19), (0, 0, 0), -1)
            cv2.putText(image, label, (4, 14), cv2.FONT_HERSHEY_SIMPLEX, 0.48, (255, 255, 255), 1, cv2.LINE_AA)
            tiles.append(image)
        rows.append(np.hstack(tiles))
    strip = np.vstack(rows)
    strip = cv2.resize(strip, (strip.shape[1] * 3 // 4, strip.shape[0] * 3 // 4), interpolation=cv2.INTER_AREA)
    Path(out).parent.mkdir(parents=True, exist_ok=True)
    cv2.imwrite(out, strip, [cv2.IMWRITE_PNG_COMPRESSION, 9])
    print(f'wrote {out} ({strip.shape[1]}x{strip.shape[0]})')


if __name__ == '__main__':
    main(*sys.argv[1:])
