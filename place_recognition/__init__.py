"""Confidence-based cue integration for visual place recognition (ROS-free core library).

The names below are the public API; each is imported on first use (PEP 562), so that
`import place_recognition.util.jsonio` stays light and the nodes start without loading training code.

    from place_recognition import PlaceModel, load_dataset
    model = PlaceModel.load('models/default')
"""
from __future__ import annotations

import importlib
from typing import Any

__version__ = '0.1.0'

# public name -> the module that defines it (a folder imports only the folders below it; see CONTRIBUTING.md)
_EXPORTS = {
    'Dataset': 'place_recognition.data.dataset',
    'DatasetError': 'place_recognition.data.dataset',
    'load_dataset': 'place_recognition.data.load',
    'Cue': 'place_recognition.cues.cue',
    'make_cue': 'place_recognition.cues.cue',
    'CueOutput': 'place_recognition.cues.output',
    'CRFH': 'place_recognition.cues.crfh',
    'SIFT': 'place_recognition.cues.sift',
    'TemporalFilter': 'place_recognition.reliability.temporal',
    'PlaceModel': 'place_recognition.model.place_model',
    'CueModel': 'place_recognition.model.place_model',
    'ModelError': 'place_recognition.model.format',
    'default_model_dir': 'place_recognition.model.bundled',
    'Cascade': 'place_recognition.runtime.cascade',
    'Classification': 'place_recognition.runtime.cascade',
    'StreamingCascade': 'place_recognition.runtime.streaming',
    'StreamOptions': 'place_recognition.runtime.streaming',
    'TrainingOptions': 'place_recognition.training.train',
    'train_model': 'place_recognition.training.train',
    'PlaceDecision': 'place_recognition.wire.decisions',
    'PlaceSet': 'place_recognition.wire.decisions',
}
__all__ = sorted(_EXPORTS)


def __getattr__(name: str) -> Any:
    """Import a public name from its module on first use."""
    module = _EXPORTS.get(name)
    if module is None:
        raise AttributeError(f'module {__name__!r} has no attribute {name!r}')
    value = getattr(importlib.import_module(module), name)
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    return sorted([*globals(), *__all__])
