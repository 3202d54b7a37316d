"""Shared fixtures. Append new fixtures below; do not remove existing ones."""
from __future__ import annotations

import cv2
import numpy as np
import pytest

# --------------------------------------------------------------------------- synthetic places
# A tiny synthetic place-recognition problem: 3 places x 10 frames of 96x96 BGR images whose
# textures differ per place (stripe orientation and frequency, rectangle density, tint), with
# noise and random shifts so that frames of one place are not identical. SIFT finds points in
# every frame (rectangle corners) and the CRFH histograms differ between places.
SYNTH_PLACES = ('alpha', 'beta', 'gamma')
SYNTH_FRAMES = 10
SYNTH_SIZE = 96


def _synth_image(place: int, rng: np.random.Generator, size: int = SYNTH_SIZE) -> np.ndarray:
    yy, xx = np.mgrid[0:size, 0:size].astype(np.float64)
    angle = (0.0, np.pi / 3, 2 * np.pi / 3)[place]
    freq = (0.20, 0.45, 0.80)[place]
    dx, dy = rng.uniform(0, 25, 2)
    u = (xx + dx) * np.cos(angle) + (yy + dy) * np.sin(angle)
    grey = 128 + (40, 60, 30)[place] * np.sin(freq * u)
    img = np.clip(grey, 0, 255).astype(np.uint8)
    for _ in range((6, 12, 20)[place]):
        x, y = rng.integers(0, size - 8, 2)
        w, h = rng.integers(4, (24, 14, 8)[place], 2)
        cv2.rectangle(img, (int(x), int(y)), (int(x + w), int(y + h)), int(rng.integers(0, 256)), -1)
    noisy = img.astype(np.float64) + rng.normal(0, 8, img.shape)
    grey8 = np.clip(noisy, 0, 255).astype(np.uint8)
    tint = np.array([(1.0, 0.9, 0.8), (0.85, 1.0, 0.9), (0.9, 0.85, 1.0)][place])
    return np.clip(grey8[:, :, None] * tint[None, None, :], 0, 255).astype(np.uint8)


@pytest.fixture(scope='session')
def synth_image():
    """Factory: synth_image(place_index, rng) -> a BGR uint8 frame of that synthetic place."""
    return _synth_image


def _synth_run(root, seed: int):
    """A folder-per-place Dataset of SYNTH_FRAMES png frames of each synthetic place, drawn with `seed`."""
    from place_recognition.data.folders import load_place_folders
    rng = np.random.default_rng(seed)
    for p, name in enumerate(SYNTH_PLACES):
        folder = root / name
        folder.mkdir()
        for k in range(SYNTH_FRAMES):
            assert cv2.imwrite(str(folder / f'{k:03d}.png'), _synth_image(p, rng))
    return load_place_folders(str(root))


@pytest.fixture(scope='session')
def synth_dataset(tmp_path_factory):
    """Folder-per-place Dataset of the synthetic places (3 x 10 png frames)."""
    return _synth_run(tmp_path_factory.mktemp('synth_places'), 20240601)


@pytest.fixture(scope='session')
def synth_test_frames():
    """Fresh frames of the synthetic places, not in the training set: list of (place index, image)."""
    rng = np.random.default_rng(777)
    return [(p, _synth_image(p, rng)) for _ in range(4) for p in range(len(SYNTH_PLACES))]


@pytest.fixture(scope='session')
def synth_model(synth_dataset):
    """A PlaceModel (crfh then sift) trained once on the synthetic data set."""
    from place_recognition.training.train import TrainingOptions, train_model
    return train_model(synth_dataset, TrainingOptions(cues=('crfh', 'sift'), every=1, folds=3))


# --------------------------------------------------------------------------- ROS 2 isolation
# Tests that start nodes keep DDS on this machine and use a random domain per test run, so parallel
# runs (and other ROS graphs here) never hear each other. Set before any rclpy context exists. Under
# pytest-xdist (`make test` runs two workers) the run draws one base domain, which the workers inherit,
# and each worker takes the next one: workers never share a domain either.
import os as _os  # noqa: E402
import random as _random  # noqa: E402

_os.environ.setdefault('PLACE_RECOGNITION_TEST_DOMAIN', str(_random.SystemRandom().randint(1, 100)))
_worker = int(_os.environ.get('PYTEST_XDIST_WORKER', 'gw0')[2:] or 0)
_os.environ['ROS_DOMAIN_ID'] = str((int(_os.environ['PLACE_RECOGNITION_TEST_DOMAIN']) + _worker - 1) % 100 + 1)
_os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
_os.environ.pop('ROS_LOCALHOST_ONLY', None)


# --------------------------------------------------------------------------- simulated office
@pytest.fixture(scope='session')
def sim_run(tmp_path_factory):
    """A 24-frame simulated cloudy run at 0.98 m written by simulation.write_run with a bag: (folder, facts)."""
    from place_recognition.simulation import write_run
    out = tmp_path_factory.mktemp('sim') / 'run'
    facts = write_run(out, 'cloudy', 0.98, seed=3, frames=24, bag=True)
    return out, facts


# --------------------------------------------------------------------------- calls that must not block
@pytest.fixture
def within():
    """within(seconds, fn, *args): what fn(*args) returns, or the exception it raises, re-raised here; the
    test fails instead of hanging when fn blocks longer (e.g. opening a FIFO). The call runs in a daemon
    thread, which a blocked open() leaves behind harmlessly."""
    import threading

    def call(seconds, fn, *args):
        outcome = {}

        def target():
            try:
                outcome['value'] = fn(*args)
            except BaseException as e:     # noqa: BLE001 - handed back to the test
                outcome['error'] = e
        worker = threading.Thread(target=target, daemon=True)
        worker.start()
        worker.join(timeout=seconds)
        if worker.is_alive():
            pytest.fail(f'{getattr(fn, "__name__", fn)} blocked for more than {seconds} s')
        if 'error' in outcome:
            raise outcome['error']
        return outcome.get('value')
    return call


# --------------------------------------------------------------------------- parallel runs
SHARE_A_WORKER = ('test_golden.py',)     # files whose every test needs one costly module fixture


def pytest_collection_modifyitems(config, items):
    """How `make test` (pytest-xdist, `--dist loadgroup`) shares the tests between its workers. The tests
    that start ROS nodes run one after another in one worker, and first (they are the longest share,
    mostly waiting): each starts processes that need the CPU on time, and two such tests at once would
    starve each other. The others go one by one to whichever worker is free, except the files of
    SHARE_A_WORKER, which go whole to one worker so that their costly fixture is built once."""
    def group(item) -> str | None:
        parts = item.path.relative_to(config.rootpath).parts
        if 'nodes' in parts[:2]:
            return 'ros'
        return '/'.join(parts) if parts[-1] in SHARE_A_WORKER else None
    for item in items:
        if (name := group(item)) is not None:
            item.add_marker(pytest.mark.xdist_group(name))
    items.sort(key=lambda item: group(item) != 'ros')          # stable: the order within each part is kept


# --------------------------------------------------------------------------- the measurement scripts
@pytest.fixture(scope='session')
def project_script():
    """project_script(name): scripts/NAME.py loaded as a module (the scripts are not a package), so
    their table and fit functions can be tested without running their measurements."""
    import importlib.util
    from pathlib import Path
    scripts = Path(__file__).resolve().parents[1] / 'scripts'

    def load(name: str):
        spec = importlib.util.spec_from_file_location(name, scripts / f'{name}.py')
        module = importlib.util.module_from_spec(spec)
        spec.loader.exec_module(module)
        return module
    return load


# --------------------------------------------------------------------------- the rendered other building
# `train` and `experiment` render the simulated office once as the other building of a model's calibration
# (simulation/other_building.py); the tests keep that run in one folder of the temporary directory, shared
# by every test process and reused between runs, instead of the user's cache.
def _test_cache() -> str:
    import os
    import tempfile
    return os.path.join(tempfile.gettempdir(), f'place-recognition-test-cache-{os.getuid()}')


__import__('os').environ.setdefault('PLACE_RECOGNITION_CACHE', _test_cache())


@pytest.fixture(scope='session')
def synth_run2(tmp_path_factory):
    """A second run of the synthetic places (3 x 10 png frames, another seed): frames no model of
    `synth_dataset` was trained on, for updates."""
    return _synth_run(tmp_path_factory.mktemp('synth_run2'), 20240602)
