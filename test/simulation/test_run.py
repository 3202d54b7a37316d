"""Simulated runs: determinism, the written layout, labels against the geometry, bags, refusals."""
import csv
import hashlib
import json
import math

import cv2
import numpy as np
import pytest

from place_recognition.simulation import PLACES, Simulation, SimulationError, write_run
from place_recognition.simulation.building import rooms


def _hashes(sim, n):
    out = []
    for f in sim.frames():
        out.append(hashlib.sha256(f.image.tobytes()).hexdigest())
        if len(out) == n:
            return out


def test_same_seed_gives_the_same_images():
    a = _hashes(Simulation('sunny', 0.98, 11, 30), 4)
    b = _hashes(Simulation('sunny', 0.98, 11, 30), 4)
    assert a == b
    assert _hashes(Simulation('sunny', 0.98, 12, 30), 4) != a


def test_another_camera_size_sees_the_same_drive(tmp_path):
    """`size` changes the camera only: same labels and poses, frames of that size, at the same field of view."""
    small = Simulation('cloudy', 0.98, 5, 20, size=(160, 90))
    plain = Simulation('cloudy', 0.98, 5, 20)
    assert small.labels == plain.labels and np.array_equal(small.drive.x, plain.drive.x)
    a, b = next(small.frames()).image, next(plain.frames()).image
    assert a.shape == (90, 160, 3) and b.shape == (240, 320, 3)
    # the 16:9 frame is the 4:3 frame's middle rows at half the resolution (same horizontal field of view)
    middle = cv2.resize(b[30:210], (160, 90), interpolation=cv2.INTER_AREA).astype(float)
    assert np.corrcoef(middle.ravel(), a.astype(float).ravel())[0, 1] > 0.9
    facts = write_run(tmp_path / 'run', 'cloudy', 0.98, 5, 20, size=(160, 90))
    assert facts['image_size'] == [160, 90]
    assert cv2.imread(str(tmp_path / 'run' / 'images' / '000000.jpg')).shape == (90, 160, 3)
    with pytest.raises(SimulationError, match='camera size'):
        Simulation('cloudy', 0.98, 5, 20, size=(8000, 90))


def test_written_run_layout(sim_run):
    out, facts = sim_run
    lines = (out / 'places.lst').read_text().splitlines()
    assert len(lines) == 24 == facts['frames']
    labels = [line.split()[1] for line in lines]
    assert set(labels) == set(PLACES)            # even 24 frames cover the whole tour
    image = cv2.imread(str(out / lines[0].split()[0]))
    assert image.shape == (240, 320, 3)
    run = json.loads((out / 'run.json').read_text())
    assert run['lighting'] == 'cloudy' and run['camera_height_m'] == 0.98 and run['seed'] == 3
    assert run['frames_per_place'] == {p: labels.count(p) for p in PLACES}
    assert 'render_seconds' not in run           # run.json holds only what the seed decides


def test_labels_are_the_room_the_camera_is_in(sim_run):
    out, _ = sim_run
    by_name = {r.name: r for r in rooms()}
    with open(out / 'poses.csv') as stream:
        rows = list(csv.DictReader(stream))
    assert len(rows) == 24
    for row in rows:
        room = by_name[row['label']]
        x, y = float(row['x_m']), float(row['y_m'])
        assert room.x0 <= x < room.x1 and room.y0 <= y < room.y1, row
        assert float(row['z_m']) == 0.98


def test_bag_holds_the_same_frames(sim_run):
    from place_recognition.data.bags import load_bag
    from place_recognition.data.folders import load_list_file
    out, _ = sim_run
    bag = load_bag(str(out / 'bag'))
    files = load_list_file(str(out / 'places.lst'))
    assert bag.labels == files.labels
    for i in (0, 11, 23):
        assert np.array_equal(bag.image(i), files.image(i))
    assert bag.stamps[1] - bag.stamps[0] == pytest.approx(0.2)       # 5 frames per second


def test_write_run_never_replaces_a_folder(tmp_path):
    out = tmp_path / 'taken'
    out.mkdir()
    (out / 'keep.txt').write_text('mine')
    with pytest.raises(SimulationError, match='already exists'):
        write_run(out, 'cloudy', 0.98, 1, 20)
    assert (out / 'keep.txt').read_text() == 'mine' and len(list(out.iterdir())) == 1
    assert not [p for p in tmp_path.iterdir() if p.name.startswith('.')]     # no temporary folder left


@pytest.mark.parametrize('args, message', [
    (('foggy', 0.98, 1, 30), 'unknown lighting'),
    (('cloudy', 0.05, 1, 30), 'camera height'),
    (('cloudy', 2.5, 1, 30), 'camera height'),
    (('cloudy', math.nan, 1, 30), 'camera height'),
    (('cloudy', 0.98, -1, 30), 'seed'),
    (('cloudy', 0.98, 1, 5), 'frames'),
])
def test_bad_requests_are_one_clear_error(args, message):
    with pytest.raises(SimulationError, match=message):
        Simulation(*args)


def test_progress_in_a_log_is_plain_lines(tmp_path, capsys, monkeypatch):
    """With stderr sent to a log (not a terminal), rendering reports plain lines, not tqdm's carriage returns."""
    from place_recognition.util import progress
    monkeypatch.setattr(progress, 'INTERVAL_S', 0.0)
    write_run(tmp_path / 'run', 'cloudy', 0.98, 3, frames=20, progress=True)
    err = capsys.readouterr().err
    assert '\r' not in err
    lines = err.splitlines()
    assert lines[0].startswith('simulating cloudy 0.98 m: 1/20 frames')
    assert lines[-1].startswith('simulating cloudy 0.98 m: 20 frames done in')
