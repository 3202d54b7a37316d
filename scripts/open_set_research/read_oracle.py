# ruff: noqa  (exploration code, kept as it was run: see README.md)
"""Reading only: best recall any threshold could reach with FU <= 3 % on every set (an oracle on test labels)."""
import sys; sys.path.insert(0, str(__import__('pathlib').Path(__file__).resolve().parent))
from read_thr import *
def zs(d, k, ref):
    med = np.nanmedian(ref[k]); iqr = np.subtract(*np.nanpercentile(ref[k], [75, 25])) or 1
    return (d[k] - med) / iqr
combos = {}
def add(name, fn):
    combos[name] = fn
for k in ['crfh_nn', 'crfh_density', 'sift_nn', 'sift_frac80', 'sift_mdist', 'sift_rel_med', 'sift_ratio_frac', 'sift_frac85']:
    add(k, lambda d, ref, k=k: zs(d, k, ref))
for s in ['sift_nn', 'sift_frac80', 'sift_mdist', 'sift_rel_med', 'sift_frac85']:
    add(f'min(crfh,{s})', lambda d, ref, s=s: np.fmin(zs(d, 'crfh_nn', ref), zs(d, s, ref)))
    add(f'mean(crfh,{s})', lambda d, ref, s=s: (zs(d, 'crfh_nn', ref) + zs(d, s, ref)) / 2)
    add(f'max(crfh,{s})', lambda d, ref, s=s: np.fmax(zs(d, 'crfh_nn', ref), zs(d, s, ref)))
print('%-28s %s' % ('score', 'bundled: oracle t (FU<=3% on 4 sets): recall mf | mf100: recall office at FU<=3%'))
for name, fn in combos.items():
    v = [fn(tb[s], kb) for s in SETS]
    t = max(np.nanquantile(x, 0.97) for x in v)
    u = fn(mfu, kb)
    vm = fn(mft, km); t2 = np.nanquantile(vm, 0.97); u2 = fn(off, km)
    print('%-28s %5.1f  (FU %s) | %5.1f' % (name, 100*np.nanmean(u > t), ' '.join('%.1f' % (100*np.nanmean(x > t)) for x in v), 100*np.nanmean(u2 > t2)))
