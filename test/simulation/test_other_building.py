"""The other building the calibration renders for a model of a real one (simulation/other_building.py)."""
from __future__ import annotations

import json

from place_recognition.simulation.other_building import (
    OTHER_BUILDING,
    cache_root,
    is_simulated_run,
    other_building_run,
)


def test_cache_root_follows_the_environment(monkeypatch, tmp_path):
    monkeypatch.setenv('PLACE_RECOGNITION_CACHE', str(tmp_path / 'a'))
    assert cache_root() == tmp_path / 'a'
    monkeypatch.delenv('PLACE_RECOGNITION_CACHE')
    monkeypatch.setenv('XDG_CACHE_HOME', str(tmp_path / 'b'))
    assert cache_root() == tmp_path / 'b' / 'place_recognition'


def test_a_simulator_run_is_told_apart_from_other_data(tmp_path):
    run = tmp_path / 'run'
    run.mkdir()
    (run / 'places.lst').write_text('images/000000.jpg corridor\n')
    assert not is_simulated_run(str(run / 'places.lst'))
    (run / 'run.json').write_text(json.dumps({'simulator_version': 1}))
    assert is_simulated_run(str(run / 'places.lst')) and is_simulated_run(str(run))
    # the bag `simulate --bag` writes beside its run.json (run/bag), as a folder and as its storage file
    bag = run / 'bag'
    bag.mkdir()
    (bag / 'metadata.yaml').write_text('rosbag2_bagfile_information: {}\n')
    (bag / 'bag_0.mcap').write_bytes(b'')
    assert not is_simulated_run(str(bag)) and not is_simulated_run(str(bag / 'bag_0.mcap'))   # run.json names none
    (run / 'run.json').write_text(json.dumps({'simulator_version': 1, 'bag': 'bag'}))
    assert is_simulated_run(str(bag)) and is_simulated_run(str(bag / 'bag_0.mcap'))
    other = tmp_path / 'robot' / 'bag'           # a bag of the user's own, with no simulator run above it
    other.mkdir(parents=True)
    (other / 'metadata.yaml').write_text('rosbag2_bagfile_information: {}\n')
    assert not is_simulated_run(str(other))
    (run / 'run.json').write_text('not json')
    assert not is_simulated_run(str(run)) and not is_simulated_run(str(bag))


def test_the_other_building_is_rendered_once_and_reused():
    lst = other_building_run()                 # the tests' cache (conftest): rendered by the first test that asks
    assert lst.is_file() and is_simulated_run(str(lst))
    lines = lst.read_text().split('\n')
    assert len([line for line in lines if line.strip()]) == OTHER_BUILDING['frames']
    stamp = lst.stat().st_mtime_ns
    assert other_building_run() == lst and lst.stat().st_mtime_ns == stamp
