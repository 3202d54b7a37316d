# ruff: noqa  (exploration code, kept as it was run: see README.md)
"""Harness: calibration folds of a model from its training frames only: contiguous hold-out stretches (known
frames, each scored by a model trained without its stretch) and leave-one-place-out (the left-out place's
frames scored by a model trained on the other places: unknown rooms of the same building)."""
import sys, time
sys.path.insert(0, str(__import__('pathlib').Path(__file__).resolve().parent))
from scored import *
from place_recognition.data.dataset import place_positions
from place_recognition.cues.cue import make_cue
from place_recognition.cues.match import MatchSimilarities
from place_recognition.svm.multiclass import CueSVM, METHODS, scores
from place_recognition.training.folds import folds_for

CAL = H / 'calib'; CAL.mkdir(parents=True, exist_ok=True)
TRAIN = {'bundled': ('sim-cloudy-0.98-seed1', None), 'mf100': ('multifloor', H / 'models' / 'mf100-train-index.npy'),
         'office106': ('sim-cloudy-0.98-seed1', H / 'models' / 'office106-train-index.npy')}

def train_index(name):
    fset, path = TRAIN[name]
    if path is not None:
        return fset, np.load(path)
    f = Feats(fset); pos = place_positions(f.labels)
    return fset, np.flatnonzero(pos % 5 == 0)

def grams(name):
    path = CAL / f'{name}-grams.npz'
    if path.is_file():
        z = np.load(path); return {k: z[k] for k in z.files}
    mdl = model(name); fset, idx = train_index(name)
    f = Feats(fset).subset(idx)
    out = {}
    for cm in mdl.cues:
        cue = make_cue(cm.name, cm.config)
        if cm.name == 'crfh':
            out['crfh_K'] = cue.pairwise(f.crfh, workers=1).kernel(cm.svm.gamma)
        else:
            ms = MatchSimilarities.compute(f.sift, workers=1)
            out['sift_K'] = ms.kernel(cm.svm.gamma)
            out['sift_best_ab'] = ms.best_ab.astype(np.float32)     # (total desc, n images)
            out['sift_offsets'] = f.sift.offsets
    out['uninformative'] = f.uninformative; out['empty_sift'] = f.empty_sift
    y = np.array([mdl.places.index(l) for l in f.labels]); out['y'] = y
    np.savez(path, **out)
    return out

def fold_values(name, g, train, test, classes):
    """Decision values / scores / kernel rows of frames `test` from the model fitted on frames `train`."""
    mdl = model(name); y = g['y']
    remap = {c: i for i, c in enumerate(classes)}
    yt = np.array([remap[v] for v in y[train]])
    m = len(classes)
    res = {}
    for cm in mdl.cues:
        K = g[f'{cm.name}_K']
        svm = CueSVM(C=cm.svm.C, gamma=cm.svm.gamma).fit(K[np.ix_(train, train)], yt, m)
        sv = train[svm.support_]
        rows = K[np.ix_(test, sv)]
        a, b = svm.decision_function(rows)
        res[cm.name] = {'f_oaa': a, 'f_oao': b, 'dhat': svm.dhat_, 'rows': rows, 'sv_labels': yt[svm.support_],
                        'sv': sv}
        if cm.name == 'sift':
            best = g['sift_best_ab']; off = g['sift_offsets']
            rows_desc = np.concatenate([np.arange(off[i], off[i + 1]) for i in test]) if len(test) else np.zeros(0, int)
            sub = best[rows_desc][:, sv]
            pp = np.stack([sub[:, yt[svm.support_] == j].max(axis=1) if np.any(yt[svm.support_] == j)
                           else np.full(len(sub), -1.0) for j in range(m)], axis=1)
            lengths = np.diff(off)[test]
            res['desc_best'] = pp; res['desc_off'] = np.r_[0, np.cumsum(lengths)]
    return res

def folds(name):
    g = grams(name); y = g['y']; m = int(y.max()) + 1
    hold = folds_for(y, 5, 0, contiguous=True)
    out = {'holdout': [], 'lopo': []}
    for train, test in hold:
        out['holdout'].append((test, fold_values(name, g, train, test, list(range(m)))))
    for p in range(m):
        train, test = np.flatnonzero(y != p), np.flatnonzero(y == p)
        out['lopo'].append((p, test, fold_values(name, g, train, test, [c for c in range(m) if c != p])))
    return g, out

if __name__ == '__main__':
    for n in sys.argv[1:]:
        t0 = time.time(); grams(n); print(n, 'grams', f'{time.time() - t0:.0f} s', flush=True)
