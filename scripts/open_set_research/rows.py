# ruff: noqa  (exploration code, kept as it was run: see README.md)
"""Harness step 2: kernel rows of every frame of a set against a model's support vectors, and for SIFT the
best dot product of each query descriptor with the support descriptors of each place."""
import sys, time
sys.path.insert(0, str(__import__('pathlib').Path(__file__).resolve().parent))
from common import *
from place_recognition.model.place_model import PlaceModel
from place_recognition.cues.match import _similarity

ROWS = H / 'rows'; ROWS.mkdir(parents=True, exist_ok=True)

def sift_rows(cm, bank, places_of_sv, m):
    lay = cm.layout
    gamma = cm.svm.gamma
    n = len(bank)
    K = np.zeros((n, lay.size))
    per_place = []
    # place of every non-empty support image
    sv_place = places_of_sv[lay.nonempty]
    for i in range(n):
        a = np.asarray(bank[i], np.float32)
        if len(a) == 0 or len(lay.nonempty) == 0:
            per_place.append(np.zeros((0, m), np.float32)); continue
        best_ab, best_ba = lay._best_matches_float32(a)
        khat_ab = _similarity(best_ab, gamma).mean(axis=0)
        khat_ba = np.add.reduceat(_similarity(best_ba, gamma), lay.starts) / lay.lengths
        K[i, lay.nonempty] = 0.5 * (khat_ab + khat_ba)
        pp = np.full((len(a), m), -1.0, np.float32)
        for j in range(m):
            sel = sv_place == j
            if sel.any():
                pp[:, j] = best_ab[:, sel].max(axis=1)
        per_place.append(pp)
    lengths = np.array([len(p) for p in per_place])
    return K, np.concatenate(per_place), np.r_[0, np.cumsum(lengths)]

def rows(model_name, model_dir, set_name, feats=None):
    path = ROWS / f'{model_name}--{set_name}.npz'
    if path.is_file():
        return path
    t0 = time.time()
    model = PlaceModel.load(model_dir)
    f = feats or Feats(set_name)
    m = len(model.places)
    out = {}
    for cm in model.cues:
        labels_sv = cm.svm.support_labels_
        if cm.name == 'crfh':
            K = cm.layout.kernel(f.crfh, cm.svm.gamma)
        else:
            K, pp, off = sift_rows(cm, f.sift, labels_sv, m)
            out['sift_desc_best'] = pp.astype(np.float16); out['sift_desc_offsets'] = off
        out[f'{cm.name}_K'] = K
        out[f'{cm.name}_sv_labels'] = labels_sv
    np.savez(path, **out)
    print(model_name, set_name, len(f), f'{time.time() - t0:.0f} s', flush=True)
    return path

if __name__ == '__main__':
    model_name, model_dir = sys.argv[1], sys.argv[2]
    for s in sys.argv[3:]:
        rows(model_name, model_dir, s)
