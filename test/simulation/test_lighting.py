"""Light: shadows under furniture, sun only through windows, the texture table."""
import numpy as np

from place_recognition.simulation.textures import material_table


def test_floor_under_the_kitchen_table_is_in_shadow(simulations):
    sim = simulations[('night', 0.98)]
    r = sim.renderer
    table = sim.world.materials.index['table_top']
    floor = sim.world.materials.index['floor_kitchen']
    # camera at 0.36 m, looking at the table: floor pixels under it are darker than the open floor
    s = sim.renderer.surfaces(9.9, 4.6, 0.36, np.pi, -0.25)
    rad = r.radiance(9.9, 4.6, 0.36, np.pi, -0.25).mean(axis=2)
    on_floor = s['material'] == floor
    rows, cols = np.nonzero(on_floor)
    # pixels whose ray hits the floor below the table's footprint
    from place_recognition.simulation.camera import camera_basis
    basis = camera_basis(np.pi, -0.25)
    rays = np.tensordot(basis.T, r._rays, axes=1)[:, rows, cols]
    t = -0.36 / rays[2]
    x, y = 9.9 + t * rays[0], 4.6 + t * rays[1]
    tb = sim.scene.box_c[np.flatnonzero(sim.scene.box_mat[:, 5] == table)[0]]
    under = (np.abs(x - tb[0]) < 0.25) & (np.abs(y - tb[1]) < 0.45)
    open_floor = (x > tb[0] + 0.8) & (np.abs(y - tb[1]) < 0.45)
    assert under.sum() > 50 and open_floor.sum() > 50
    assert rad[rows[under], cols[under]].mean() < 0.8 * rad[rows[open_floor], cols[open_floor]].mean()


def test_sun_enters_only_through_windows(simulations):
    from place_recognition.simulation.lighting import sun_light
    sim = simulations[('sunny', 0.98)]
    w = sim.world
    names = [room.name for room in w.rooms]
    up = np.tile([0.0, 0.0, 1.0], (400, 1))
    grid = np.stack(np.meshgrid(np.linspace(0.3, 7.7, 20), np.linspace(2.3, 6.2, 20)), -1).reshape(-1, 2)
    pts = np.column_stack([grid, np.zeros(400)])
    offices = [names.index('one_person_office'), names.index('two_person_office')]
    lit = sum((sun_light(pts, up, w.sun, 1.0, w.lights[i], w.scene) > 0).sum() for i in offices)
    assert lit > 10                                           # sun patches on the office floors
    corridor = names.index('corridor')
    pts_c = np.column_stack([np.linspace(0.5, 11, 400), np.full(400, 1.0), np.zeros(400)])
    assert not sun_light(pts_c, up, w.sun, 1.0, w.lights[corridor], w.scene).any()   # no window there


def test_materials_are_valid_albedos_and_sample_by_mode():
    table = material_table()
    assert np.isfinite(table.texels).all() and table.texels.min() >= 0 and table.texels.max() <= 1
    tile, fit = table.index['floor'], table.index['poster_0']
    u = np.array([0.25, 1.25, 0.999, 1.999])
    v = np.array([0.5, 0.5, 0.5, 0.5])
    a = table.sample(np.full(4, tile), u, v, np.zeros(4, np.int64))
    assert np.allclose(a[0], a[1], atol=1e-6)               # tile textures repeat
    b = table.sample(np.full(4, fit), u, v, np.zeros(4, np.int64))
    assert np.allclose(b[1], b[3], atol=1e-6) and np.allclose(b[2], b[3], atol=1e-2)  # fit textures clamp
