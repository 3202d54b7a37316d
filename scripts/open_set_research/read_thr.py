# ruff: noqa  (exploration code, kept as it was run: see README.md)
import sys; sys.path.insert(0, str(__import__('pathlib').Path(__file__).resolve().parent))
from calfeats import cal_feats
from read_auroc import frame_feats, au
from scored import *
from today import multifloor_test_mask
q = 0.99
SETS = ['sim-cloudy-seed2', 'sim-sunny-seed7', 'sim-night-seed3', 'sim-cloudy-0.36-seed4']
_, _, kb, lb, _ = cal_feats('bundled')
_, _, km, lm, _ = cal_feats('mf100')
tb = {s: frame_feats('bundled', s) for s in SETS}
f = Feats('sim-extended-cloudy-seed5'); kn = np.array([l in model('bundled').places for l in f.labels])
ext = frame_feats('bundled', 'sim-extended-cloudy-seed5')
mfu = frame_feats('bundled', 'multifloor')
mft = frame_feats('mf100', 'multifloor', multifloor_test_mask()); off = frame_feats('mf100', 'sim-cloudy-seed2')
print(f'threshold: {q} quantile of held-out known; FU % per set | recall % other building | rooms FU/recall | mf100 FU / office recall')
for k in kb:
    t = np.nanquantile(kb[k], q); t2 = np.nanquantile(km[k], q)
    fu = [100*np.nanmean(tb[s][k] > t) for s in SETS]
    print('%-16s' % k, ' '.join('%5.1f' % v for v in fu), '| %5.1f' % (100*np.nanmean(mfu[k] > t)),
          '| %4.1f %5.1f' % (100*np.nanmean(ext[k][kn] > t), 100*np.nanmean(ext[k][~kn] > t)),
          '| %4.1f %5.1f' % (100*np.nanmean(mft[k] > t2), 100*np.nanmean(off[k] > t2)))
