"""The bundled model models/default: it is there, small, loads, and classifies a simulated frame."""
import json

from place_recognition.model.bundled import default_model_dir
from place_recognition.model.place_model import PlaceModel
from place_recognition.runtime.cascade import Cascade
from place_recognition.simulation import PLACES


def test_bundled_model_loads_and_classifies_a_simulated_frame(sim_run):
    folder = default_model_dir()
    size = sum(f.stat().st_size for f in folder.iterdir())
    assert size < 20e6
    manifest = json.loads((folder / 'model.json').read_text())
    assert 'cloudy' in manifest['training']['dataset']        # made by `make model` from the cloudy run
    model = PlaceModel.load(folder)
    assert sorted(model.places) == sorted(PLACES) and model.cue_names == ['crfh', 'sift']
    from place_recognition.data.folders import load_list_file
    run, _ = sim_run
    frames = load_list_file(str(run / 'places.lst'))
    result = Cascade(model).run(frames.image(0))
    assert result.label in PLACES and result.cues[0] == 'crfh'
    assert [p for p, _ in result.ranking][0] == result.label


def test_bundled_model_is_found_without_a_ros_environment(monkeypatch):
    monkeypatch.delenv('AMENT_PREFIX_PATH', raising=False)
    assert (default_model_dir() / 'model.json').is_file()
