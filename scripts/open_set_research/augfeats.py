# ruff: noqa  (exploration code, kept as it was run: see README.md)
import sys; sys.path.insert(0, str(__import__('pathlib').Path(__file__).resolve().parent))
from calfeats import *
from augment import aug_rows, transforms
def aug_feats(name):
    g, F, known, lopo, lp = cal_feats(name)
    A = aug_rows(name, None)
    n = len(g['y']); m = int(g['y'].max()) + 1
    out = {}
    for t in transforms():
        d = None
        for test, r in F['holdout']:
            f = {}
            for c in ('crfh', 'sift'):
                rows = A[f'{t}_{c}_K'][np.ix_(test, r[c]['sv'])]
                f.update(kernel_features(rows, r[c]['sv_labels'], m, c))
            if d is None: d = {k: np.full(n, np.nan) for k in f}
            for k, v in f.items(): d[k][test] = v
        out[t] = d
    return out
if __name__ == '__main__':
    from read_thr import tb, SETS, mfu, mft, off, kb, km
    P = [1, 5, 25, 50, 75, 95, 99]
    q = lambda v: ' '.join('%6.2f' % x for x in np.nanpercentile(v, P))
    for name, known, tests in (('bundled', kb, [(s[4:15], tb[s]) for s in SETS] + [('multifloor', mfu)]), ('mf100', km, [('mf test', mft), ('office', off)])):
        A = aug_feats(name)
        for k in ('crfh_nn', 'sift_nn', 'crfh_rel_z', 'sift_rel_z'):
            print(name, k, 'percentiles', P)
            print('   %-12s' % 'held-out', q(known[k]))
            for t, d in A.items(): print('   %-12s' % t, q(d[k]))
            for s, d in tests: print('   %-12s' % s, q(d[k]))
