"""The default tour renders exactly as before the unseen rooms were furnished and entered.

The bundled model (models/default) and `make demo` depend on the default drive: for the same arguments
it must give the same bytes. `default_tour.json` holds the SHA-256 of the raw frames (BGR arrays, before
JPEG) and of the drive's poses and labels of four short default-tour runs, recorded on the code of
8c69882 (before the extended tour existed) on this machine; re-record with `python
test/simulation/test_default_tour.py` only after an intended change of the default drive (and say why in
the commit). Like the other golden files, the pixel digests are tied to the NumPy / OpenCV versions and
CPU they were recorded on.
"""
from __future__ import annotations

import hashlib
import json
import sys
from pathlib import Path

import numpy as np
import pytest

GOLDEN = Path(__file__).with_name('default_tour.json')
RUNS = [('cloudy', 0.98, 1, 24), ('sunny', 0.98, 7, 24), ('night', 0.98, 2, 24), ('cloudy', 0.36, 3, 24)]
FRAMES = (0, 5, 11, 17, 23)     # spread over the whole tour (24 frames drive all of it)


def digests(lighting: str, height: float, seed: int, frames: int) -> dict:
    from place_recognition.simulation import Simulation
    sim = Simulation(lighting, height, seed, frames)
    d = sim.drive
    poses = np.stack([d.x, d.y, d.yaw, d.time]).astype(np.float64)
    out = {'poses': hashlib.sha256(poses.tobytes()).hexdigest(),
           'labels': sim.labels,
           'facts': {k: v for k, v in sim.facts().items() if k not in ('simulator_version',)},
           'frames': {}}
    for f in sim.frames():
        if f.index in FRAMES:
            out['frames'][str(f.index)] = hashlib.sha256(f.image.tobytes()).hexdigest()
    return out


def _key(run) -> str:
    return '{}-{:g}-seed{}-{}'.format(*run)


@pytest.mark.parametrize('run', RUNS, ids=_key)
def test_default_tour_is_byte_identical_to_before(run):
    golden = json.loads(GOLDEN.read_text())[_key(run)]
    now = json.loads(json.dumps(digests(*run)))
    assert now['labels'] == golden['labels']
    assert now['poses'] == golden['poses']
    assert now['facts'] == golden['facts']
    assert now['frames'] == golden['frames']


if __name__ == '__main__':      # re-record (see the module docstring)
    sys.path.insert(0, str(Path(__file__).resolve().parents[2]))
    GOLDEN.write_text(json.dumps({_key(r): digests(*r) for r in RUNS}, indent=1) + '\n')
    print(f'wrote {GOLDEN}')
