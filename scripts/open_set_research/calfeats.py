# ruff: noqa  (exploration code, kept as it was run: see README.md)
"""Harness: candidate novelty features on the calibration folds (held-out known, LOPO unknown)."""
import sys; sys.path.insert(0, str(__import__('pathlib').Path(__file__).resolve().parent))
from calib import *
from feats_nov import kernel_features, descriptor_features

def fold_feats(r, m):
    out = {}
    for c in ('crfh', 'sift'):
        out.update(kernel_features(r[c]['rows'], r[c]['sv_labels'], m, c))
    out.update(descriptor_features(r['desc_best'], r['desc_off']))
    return out

_cache = {}
def cal_feats(name):
    if name in _cache: return _cache[name]
    g, F = folds(name); y = g['y']; n = len(y); m = int(y.max()) + 1
    known = None; lopo = None; lopo_place = np.zeros(n, int)
    for test, r in F['holdout']:
        f = fold_feats(r, m)
        if known is None: known = {k: np.full(n, np.nan) for k in f}
        for k, v in f.items(): known[k][test] = v
    for p, test, r in F['lopo']:
        f = fold_feats(r, m - 1)
        if lopo is None: lopo = {k: np.full(n, np.nan) for k in f}
        for k, v in f.items(): lopo[k][test] = v
        lopo_place[test] = p
    _cache[name] = (g, F, known, lopo, lopo_place)
    return _cache[name]

if __name__ == '__main__':
    from read_auroc import au
    for name in sys.argv[1:]:
        g, F, known, lopo, lp = cal_feats(name)
        m = int(g['y'].max()) + 1
        print(name, 'held-out known vs LOPO: AUROC overall and per left-out place')
        for k in known:
            per = [au(known[k], lopo[k][lp == p]) for p in range(m)]
            print('  %-16s %.3f  ' % (k, au(known[k], lopo[k])) + ' '.join('%.2f' % v for v in per))
