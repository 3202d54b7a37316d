# ruff: noqa  (exploration code, kept as it was run: see README.md)
"""Harness: ScoredSets (the package's own structure) rebuilt from cached kernel rows."""
import sys
from pathlib import Path as _Path
ROOT = _Path(__file__).resolve().parents[2]
sys.path.insert(0, str(__import__('pathlib').Path(__file__).resolve().parent))
from common import *
from place_recognition.evaluation.scoring import ScoredSet
from place_recognition.model.place_model import PlaceModel

ROWS = H / 'rows'
MODEL_DIRS = {'bundled': str(ROOT / 'models' / 'default'), 'mf100': str(H / 'models' / 'mf100'),
              'office106': str(H / 'models' / 'office106')}
_models = {}

def model(name):
    if name not in _models:
        _models[name] = PlaceModel.load(MODEL_DIRS.get(name, name))
    return _models[name]

class Rows:
    def __init__(self, model_name, set_name):
        z = np.load(ROWS / f'{model_name}--{set_name}.npz', allow_pickle=False)
        self.K = {c: z[f'{c}_K'] for c in ('crfh', 'sift')}
        self.sv_labels = {c: z[f'{c}_sv_labels'] for c in ('crfh', 'sift')}
        self.desc_best = z['sift_desc_best'].astype(np.float32)
        self.desc_off = z['sift_desc_offsets']

def scored_set(model_name, set_name, mask=None, unknown=False, feats=None, mdl=None):
    mdl = mdl or model(model_name)
    f = feats or Feats(set_name)
    r = Rows(model_name, set_name)
    places = list(mdl.places)
    index = {p: i for i, p in enumerate(places)}
    y = np.array([index.get(l, -1) for l in f.labels], np.int64)
    f_oaa, f_oao, sim, empty = {}, {}, {}, {}
    for cm in mdl.cues:
        K = r.K[cm.name]
        a, b = cm.svm.decision_function(K)
        f_oaa[cm.name], f_oao[cm.name] = a, b
        sim[cm.name] = K.max(axis=1)
        empty[cm.name] = f.empty_sift.copy() if cm.name == 'sift' else np.zeros(len(y), bool)
    dhat = {c.name: {'moaa': c.svm.dhat_, 'moaa-oof': c.dhat_oof} for c in mdl.cues}
    zeros = {c.name: np.zeros(len(y)) for c in mdl.cues}
    s = ScoredSet(places, mdl.cue_names, y, list(f.labels), f_oaa, f_oao, dhat, zeros, dict(zeros), empty, {}, [],
                  sim, _uninformative(set_name, mdl, f), None if f.stamps is None else list(f.stamps))
    if mask is not None:
        s = subset(s, mask)
    if unknown:
        s.y[:] = -1
    return s

def subset(s, mask):
    idx = np.flatnonzero(mask) if np.asarray(mask).dtype == bool else np.asarray(mask)
    take = lambda d: {k: v[idx] for k, v in d.items()}
    return ScoredSet(s.places, s.cue_names, s.y[idx], [s.labels[i] for i in idx], take(s.f_oaa), take(s.f_oao), s.dhat,
                     take(s.extract_ms), take(s.classify_ms), take(s.empty), {}, [], take(s.similarity),
                     s.uninformative[idx], None if s.stamps is None else [s.stamps[i] for i in idx])

def _uninformative(set_name, mdl, f):
    from quality import uninformative
    t = getattr(getattr(mdl, 'calibration', None), 'quality', None)
    if t is None:
        return f.uninformative.copy()
    return uninformative(set_name, t)
