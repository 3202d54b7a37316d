"""Ray casting: the culled, front-to-back camera cast must equal testing every primitive on every ray."""
import numpy as np

from place_recognition.simulation.camera import Intrinsics, camera_basis
from place_recognition.simulation.geometry import (
    BOX,
    CYLINDER,
    SPHERE,
    Box,
    Cylinder,
    Scene,
    Sphere,
    cast_camera,
    ray_box,
    ray_cylinder,
    ray_sphere,
    segment_blocked,
)

MATS = {'m': 0}


def _random_scene(rng):
    boxes = [Box(tuple(rng.uniform([-4, -4, 0], [4, 4, 2])), tuple(rng.uniform(0.05, 1.0, 3)), 'm',
                 yaw=float(rng.choice([0.0, rng.uniform(-3, 3)]))) for _ in range(40)]
    boxes.append(Box((0, 0, -0.5), (10, 10, 0.5), 'm'))              # a floor the camera stands on
    cyls = [Cylinder(*rng.uniform([-4, -4], [4, 4]), float(rng.uniform(0.05, 0.5)), 0.0, float(rng.uniform(0.3, 2)),
                     'm')
            for _ in range(8)]
    sphs = [Sphere(tuple(rng.uniform([-4, -4, 0.2], [4, 4, 2])), float(rng.uniform(0.1, 0.6)), 'm') for _ in range(6)]
    return Scene.pack(boxes, cyls, sphs, MATS)


def _brute_force(scene, origin, dirs):
    best = np.full(dirs.shape[1:], np.inf)
    for i in range(len(scene.box_c)):
        o = scene.to_local(i, origin)
        d = np.moveaxis(scene.dirs_to_local(i, np.moveaxis(dirs, 0, -1)), -1, 0)
        with np.errstate(divide='ignore'):
            best = np.minimum(best, ray_box(o, 1.0 / np.where(d == 0, 1e-30, d), scene.box_h[i]))
    for i in range(len(scene.cyl)):
        best = np.minimum(best, ray_cylinder(origin, dirs, scene.cyl[i])[0])
    for i in range(len(scene.sph)):
        best = np.minimum(best, ray_sphere(origin, dirs, scene.sph[i]))
    return best


def test_culled_cast_equals_brute_force():
    rng = np.random.default_rng(0)
    intr = Intrinsics(width=64, height=48)
    for trial in range(6):
        scene = _random_scene(rng)
        origin = np.array([*rng.uniform(-5, 5, 2), rng.uniform(0.3, 1.5)])
        for yaw in (0.3 + trial, 2.0 + trial):
            basis = camera_basis(yaw, rng.uniform(-0.3, 0.3))
            dirs = np.tensordot(basis.T, intr.camera_rays(), axes=1)
            hits = cast_camera(scene, origin, dirs, basis, (intr.focal, intr.focal), intr.centre)
            expected = _brute_force(scene, origin, dirs)
            assert np.allclose(hits.t, expected, rtol=1e-9, atol=1e-9, equal_nan=False)
            assert np.all((hits.kind > 0) == np.isfinite(expected))
            assert set(np.unique(hits.kind)) <= {0, BOX, CYLINDER, SPHERE}


def test_primitive_distances():
    o = np.array([0.0, 0.0, 0.5])
    d = np.array([[1.0], [0.0], [0.0]])
    with np.errstate(divide='ignore'):
        inv = 1.0 / np.where(d == 0, 1e-30, d)
    assert ray_box(o - np.array([3.0, 0, 0.5]), inv, np.array([1.0, 1, 1]))[0] == 2.0
    assert ray_cylinder(o, d, np.array([3.0, 0.0, 0.5, 0.0, 1.0]))[0][0] == 2.5
    assert ray_sphere(o, d, np.array([3.0, 0.0, 0.5, 0.25]))[0] == 2.75
    # missing, and starting inside, give no hit
    assert np.isinf(ray_box(o - np.array([3.0, 5.0, 0.5]), inv, np.array([1.0, 1, 1]))[0])
    assert np.isinf(ray_box(o - np.array([0.0, 0.0, 0.5]), inv, np.array([1.0, 1, 1]))[0])


def test_segment_blocked_by_a_box_between():
    scene = Scene.pack([Box((1.0, 0.0, 0.5), (0.1, 0.5, 0.5), 'm')], [], [], MATS)
    p = np.array([[0.0, 0.0, 0.5], [0.0, 0.0, 0.5], [0.0, 2.0, 0.5]])
    q = np.array([[2.0, 0.0, 0.5], [0.8, 0.0, 0.5], [2.0, 2.0, 0.5]])
    assert segment_blocked(scene, p, q).tolist() == [True, False, False]
