# ruff: noqa  (exploration code, kept as it was run: see README.md)
import sys; sys.path.insert(0, str(__import__('pathlib').Path(__file__).resolve().parent))
from read_thr import *
var = frame_feats('bundled', 'variant1-cloudy')
P = [1, 5, 25, 50, 75, 95, 99]
q = lambda v: ' '.join('%6.2f' % x for x in np.nanpercentile(v, P))
for k in ('crfh_nn', 'sift_nn', 'crfh_rel_z', 'sift_rel_z', 'crfh_density'):
    print(k); print('  held-out  ', q(kb[k])); print('  LOPO      ', q(lb[k])); print('  variant   ', q(var[k])); print('  multifloor', q(mfu[k])); print('  night     ', q(tb['sim-night-seed3'][k]))
    print('  AUROC held-out vs variant %.3f, vs multifloor (test) %.3f' % (au(kb[k], var[k]), au(kb[k], mfu[k])))
