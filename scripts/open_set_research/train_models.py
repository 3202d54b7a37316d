# ruff: noqa  (exploration code, kept as it was run: see README.md)
"""Harness: the table's models trained from cached features (identical to training from the images)."""
import sys
from pathlib import Path as _Path
ROOT = _Path(__file__).resolve().parents[2], time
sys.path.insert(0, str(__import__('pathlib').Path(__file__).resolve().parent))
from common import *
from place_recognition.data.load import load_dataset
from place_recognition.data.dataset import place_positions
from place_recognition.training.train import TrainingOptions, train_model

MODELS = H / 'models'

def indices_blocks_every(labels, blocks, every, block_size=25):
    pos = place_positions(labels)
    keep = np.flatnonzero(np.isin(pos // block_size, blocks))
    sub = [labels[i] for i in keep]
    pos2 = place_positions(sub)
    return keep, keep[pos2 % every == 0]

SPECS = {
    # name: (features set, dataset list, blocks or None, every)
    'mf100': ('multifloor', str(ROOT.parent / 'shared' / 'data' / 'multifloor' / 'places.lst'), [0, 2, 4, 6, 8], 5),
    'office106': ('sim-cloudy-0.98-seed1', str(ROOT / 'build' / 'open-set' / 'sim-cloudy-0.98-seed1' / 'places.lst'), None, 10),
}

def train(name):
    fset, spec, blocks, every = SPECS[name]
    out = MODELS / name
    if (out / 'model.json').is_file():
        print(name, 'exists'); return
    t0 = time.time()
    f = Feats(fset)
    ds = load_dataset(spec)
    if blocks is None:
        seq = np.arange(len(ds)); pos = place_positions(ds.labels); tr = np.flatnonzero(pos % every == 0)
    else:
        seq, tr = indices_blocks_every(ds.labels, blocks, every)
    np.save(MODELS / f'{name}-train-index.npy', tr) if MODELS.exists() else None
    train_set, seq_set = ds.subset(tr), ds.subset(seq)
    feats = f.subset(tr).feature_lists()
    opt = TrainingOptions(cues=('crfh', 'sift'), every=every, folds=5, seed=0, default_method='moaa')
    model = train_model(train_set, opt, features=feats, sequence=seq_set)
    model.save(out, overwrite=True)
    np.save(MODELS / f'{name}-train-index.npy', tr); np.save(MODELS / f'{name}-seq-index.npy', seq)
    print(name, len(tr), f'{time.time() - t0:.0f} s', flush=True)

if __name__ == '__main__':
    MODELS.mkdir(parents=True, exist_ok=True)
    for n in sys.argv[1:]:
        train(n)
