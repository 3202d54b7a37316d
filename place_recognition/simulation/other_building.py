"""Frames of another building for the calibration of a model of a real one: a short run of the simulated office.

A model knows what it does not know only as well as its calibration has seen unknown frames. Its own
data gives unknown rooms of the same building (each place left out in turn, in `training/`), but not
another building. The simulator always can: `other_building_run()` renders `OTHER_BUILDING` (a sunny run
of the simulated office, 60 frames) once into the cache folder (`cache_root()`) and reuses it
afterwards. For a model of the simulated office itself the office is no other building:
`is_simulated_run` tells a data set that is a simulator run (its folder holds the simulator's `run.json`).
"""
from __future__ import annotations

import json
import os
import shutil
import tempfile
from pathlib import Path

from place_recognition.simulation.run import SIMULATOR_VERSION, write_run

OTHER_BUILDING = {'lighting': 'sunny', 'camera_height': 0.98, 'seed': 20, 'frames': 60}


def cache_root() -> Path:
    """The folder the package keeps rendered runs in: $PLACE_RECOGNITION_CACHE, else
    $XDG_CACHE_HOME/place_recognition, else ~/.cache/place_recognition."""
    if os.environ.get('PLACE_RECOGNITION_CACHE'):
        return Path(os.environ['PLACE_RECOGNITION_CACHE'])
    base = os.environ.get('XDG_CACHE_HOME') or str(Path.home() / '.cache')
    return Path(base) / 'place_recognition'


def other_building_run(progress: bool = False) -> Path:
    """The list file of the other-building run, rendered into the cache the first time (about half a minute)."""
    o = OTHER_BUILDING
    folder = cache_root() / (f"other-building-v{SIMULATOR_VERSION}-{o['lighting']}-{o['camera_height']:g}m-"
                             f"seed{o['seed']}-{o['frames']}")
    lst = folder / 'places.lst'
    if lst.is_file() and (folder / 'run.json').is_file():
        return lst
    folder.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix='.other-building-', dir=folder.parent))
    try:
        write_run(tmp / 'run', o['lighting'], o['camera_height'], o['seed'], o['frames'], progress=progress)
        try:
            os.replace(tmp / 'run', folder)          # another process may have rendered it meanwhile
        except OSError:
            if not lst.is_file():
                raise
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    return lst


def is_simulated_run(spec: str) -> bool:
    """Whether the data set `spec` is a run of the simulator: a folder or list file whose folder holds the
    `run.json` that `write_run` writes, or the bag `simulate --bag` writes beside it (`OUT/bag`, or a storage
    file in it; that run.json names it)."""
    path = Path(spec).resolve()          # a relative storage file, a link to the bag: the real folder counts
    folder = path if path.is_dir() else path.parent
    if _run_facts(folder) is not None:
        return True
    bag = folder if (folder / 'metadata.yaml').is_file() else None
    facts = None if bag is None else _run_facts(bag.parent)
    return facts is not None and facts.get('bag') == bag.name


def _run_facts(folder: Path) -> dict | None:
    """The simulator's run.json in `folder` (None: none there)."""
    meta = folder / 'run.json'
    if not meta.is_file():
        return None
    try:
        facts = json.loads(meta.read_text())
    except (OSError, ValueError):
        return None
    return facts if isinstance(facts, dict) and 'simulator_version' in facts else None
