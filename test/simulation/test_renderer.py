"""What the camera sees: camera height, the three lightings, over-exposure, night noise, dark windows."""
import numpy as np

from place_recognition.simulation.geometry import BOX


def _frames(sim, indices):
    out = {}
    for f in sim.frames():
        if f.index in indices:
            out[f.index] = f
        if f.index >= max(indices):
            return out


def test_camera_height_changes_what_is_seen(simulations):
    """In front of the kitchen table: at 0.98 m the camera sees its top, at 0.36 m its underside and legs."""
    seen = {}
    for h in (0.98, 0.36):
        sim = simulations[('cloudy', h)]
        table = sim.world.materials.index['table_top']
        s = sim.renderer.surfaces(9.9, 4.6, h, np.pi)
        on_table = (s['kind'] == BOX) & (s['material'] == table)
        seen[h] = {'top': int(np.sum(on_table & (s['face'] == 5))), 'bottom': int(np.sum(on_table & (s['face'] == 4)))}
    assert seen[0.98]['top'] > 200 and seen[0.98]['bottom'] == 0
    assert seen[0.36]['top'] == 0 and seen[0.36]['bottom'] > 200


def test_every_lighting_and_height_renders_and_differs(simulations):
    picks = (4, 10)
    frames = {key: _frames(sim, picks) for key, sim in simulations.items()}
    keys = list(frames)
    for key in keys:
        for i in picks:
            image = frames[key][i].image
            assert image.shape == (240, 320, 3) and image.dtype == np.uint8
            assert 20 < image.mean() < 235 and image.std() > 10
    for a in range(len(keys)):
        for b in range(a + 1, len(keys)):
            diff = np.mean([np.abs(frames[keys[a]][i].image.astype(float) - frames[keys[b]][i].image).mean()
                            for i in picks])
            assert diff > 4.0, (keys[a], keys[b], diff)


def test_lightings_differ_physically(simulations):
    """Sunny over-exposes more (sun patches, bright windows), night needs more gain (noisier) and its
    windows are dark."""
    stats = {}
    for light in ('cloudy', 'sunny', 'night'):
        sim = simulations[(light, 0.98)]
        saturated, gains = [], []
        for f in sim.frames():
            saturated.append(np.mean(f.image.max(axis=2) >= 254))
            gains.append(f.gain)
        stats[light] = (np.mean(saturated), np.mean(gains))
    assert stats['sunny'][0] > stats['cloudy'][0] > stats['night'][0]
    assert stats['night'][1] > 1.5 * stats['cloudy'][1]
    window = {}
    for light, outside in (('cloudy', 'outside_day'), ('night', 'outside_night')):
        sim = simulations[(light, 0.98)]
        pose = (2.0, 5.0, 0.98, np.pi / 2)                  # in the one-person office, facing its window
        s = sim.renderer.surfaces(*pose)
        view = s['material'] == sim.world.materials.index[outside]
        assert view.sum() > 1000
        window[light] = sim.renderer.radiance(*pose)[view].mean()
    assert window['night'] < 0.05 * window['cloudy']


def test_same_seed_same_drive_in_every_lighting(simulations):
    a, b = simulations[('cloudy', 0.98)], simulations[('night', 0.36)]
    assert np.array_equal(a.drive.x, b.drive.x) and np.array_equal(a.drive.yaw, b.drive.yaw)
    assert a.labels == b.labels
