# ruff: noqa  (exploration code, kept as it was run: see README.md)
"""Harness step 1: features of every frame of a set (CRFH bank, SIFT bank), uninformative flags, labels."""
import os, sys, time
from pathlib import Path
ROOT = Path(__file__).resolve().parents[2]
os.environ.setdefault('OPENBLAS_NUM_THREADS', '1'); os.environ.setdefault('OMP_NUM_THREADS', '1')
sys.path.insert(0, str(__import__('pathlib').Path(__file__).resolve().parents[2]))
import numpy as np
from pathlib import Path
from place_recognition.model.place_model import PlaceModel
from place_recognition.data.load import load_dataset, load_unlabelled
from place_recognition.data.quality import assess
from place_recognition.training.extraction import extract_features

OUT = ROOT / 'build' / 'harness' / 'feat'; OUT.mkdir(parents=True, exist_ok=True)
model = PlaceModel.load(str(ROOT / 'models' / 'default'))
cues = [c.cue for c in model.cues]

def run(name, spec, labelled=True, workers=2):
    path = OUT / f'{name}.npz'
    if path.is_file():
        print(name, 'exists'); return
    t0 = time.time()
    ds = load_dataset(spec) if labelled else load_unlabelled(spec)
    feats = extract_features(ds, cues, False, workers)
    unin = np.array([assess(im).uninformative for im in ds.iter_images()], bool)
    arrays = {}
    for c in cues:
        arrays.update(c.bank(feats[c.name]).to_arrays(f'{c.name}_'))
    arrays['empty_sift'] = np.array([c.is_empty(f) for f in feats['sift']], bool) if False else \
        np.array([cues[1].is_empty(f) for f in feats['sift']], bool)
    arrays['labels'] = np.array(list(ds.labels))
    arrays['uninformative'] = unin
    st = getattr(ds, 'stamps', None)
    arrays['stamps'] = np.array([] if st is None else st, np.float64)
    np.savez(path, **arrays)
    print(name, len(ds), f'{time.time()-t0:.0f} s', flush=True)

if __name__ == '__main__':
    B = str(ROOT / 'build' / 'open-set')
    sets = [('sim-cloudy-seed2', f'{B}/sim-cloudy-seed2/places.lst'),
            ('sim-sunny-seed7', f'{B}/sim-sunny-seed7/places.lst'),
            ('sim-night-seed3', f'{B}/sim-night-seed3/places.lst'),
            ('sim-cloudy-0.36-seed4', f'{B}/sim-cloudy-0.36-seed4/places.lst'),
            ('sim-extended-cloudy-seed5', f'{B}/sim-extended-cloudy-seed5/places.lst'),
            ('multifloor', str(ROOT.parent / 'shared' / 'data' / 'multifloor' / 'places.lst')),
            ('sim-cloudy-0.98-seed1', str(ROOT / 'build' / 'open-set' / 'sim-cloudy-0.98-seed1' / 'places.lst'))]
    only = sys.argv[1:]
    extra = [tuple(a.split('=', 1)) for a in only if '=' in a]
    only = [a for a in only if '=' not in a]
    for name, spec in sets + extra:
        if only and name not in only and (name, spec) not in extra: continue
        if (name, spec) not in extra and not only and extra: continue
        run(name, spec)
