# ruff: noqa  (exploration code, kept as it was run: see README.md)
"""Reading: the filtered `reliable` withheld for W seconds after a frame decided unknown by its novelty (a frame
one cue alone finds beyond every held-out frame: the place is in doubt), on the decisions of every row of the
open-set table and of its validation sets (build/open-set/, after `make open-set-table`). Per rule, as stable.py:
the worst precision (unknown frames counted as errors), the most unknown-room frames flagged in one drive, the
coverage of the known frames, and the rows failing 98 % / 2 %, on the table's rows and on the validation rows."""
import sys
from pathlib import Path
sys.path.insert(0, str(Path(__file__).resolve().parent))
from dwell import *            # noqa
import dwell as D
from open_set_table import SIM_SETS, VALIDATION_SETS, SAME_LIGHT_MORE, VALIDATION_SAME_LIGHT

D.MODELS['mfswap'] = D.OUT / 'multifloor-model-default-swapped'
D.SETS['bundled'] = [name for name, *_ in SIM_SETS + VALIDATION_SETS]
D.SETS['mfswap'] = ['multifloor-test']
D.UNK['mfswap'] = 'sim-same-light-unknown'
D.SETS['small'] = ['sim-cloudy-seed2', *SAME_LIGHT_MORE, VALIDATION_SAME_LIGHT]
VALIDATION = {f'bundled:{name}' for name, *_ in VALIDATION_SETS} | {f'small:{VALIDATION_SAME_LIGHT}'}
# the validation rows rendered after the quiet time was fixed (seeds 61-66): rated apart, they chose nothing
FRESH = {f'bundled:{name}' for name, _, _, seed, *_ in VALIDATION_SETS if 61 <= seed <= 66}

def since_novel(S):
    """(n,) seconds since the last frame decided unknown by its novelty (inf before the first)."""
    d, t = S['d'], S['t']
    novel = d.unknown & ~d.uninformative
    last = np.maximum.accumulate(np.where(novel, np.arange(len(t)), -1))
    return np.where(last >= 0, t - t[np.maximum(last, 0)], np.inf)

def summary(ALL, tag, f, keys):
    bad, worst, most, covs = [], 1.0, 0.0, {}
    for k in keys:
        S = ALL[k]; rel = f(S); truth, s = S['truth'], S['s']; kn = truth >= 0
        n = rel.sum(); pr = np.sum(rel & (s == truth)) / n if n else np.nan
        uf = rel[~kn].sum() / max((~kn).sum(), 1); covs[k] = rel[kn].mean()
        if n: worst = min(worst, pr)
        most = max(most, uf)
        if (n and pr < 0.98) or uf > 0.02: bad.append(f"{k.split(':')[1]} {100*pr:.1f}/{100*uf:.1f}")
    sl = [covs[k] for k in keys if 'cloudy-seed' in k and '0.36' not in k and 'visit' not in k and 'extended' not in k and k.startswith('bundled')]
    su = [covs[k] for k in keys if k.startswith('bundled:sim-sunny')]
    span = lambda v: f'{100*min(v):4.1f}-{100*max(v):4.1f}' if v else '  -  '
    print(f'{tag:34s} worst {100*worst:5.1f} unk<= {100*most:5.2f} mean cov {100*np.mean(list(covs.values())):4.1f} '
          f'same light {span(sl)} sunny {span(su)} failing {len(bad)} {bad}', flush=True)

if __name__ == '__main__':
    ALL = D.sequences()
    table = [k for k in ALL if k not in VALIDATION]; valid = [k for k in ALL if k in VALIDATION and k not in FRESH]
    fresh = [k for k in ALL if k in FRESH]
    print(len(table), 'table rows,', len(valid), 'validation rows that chose,', len(fresh), 'that chose nothing')
    for W in (0.0, 1.0, 2.0, 3.0, 5.0, 10.0):
        for dw in (10.0,):
            f = lambda S, W=W, dw=dw: rule(S, dwell=dw) & (since_novel(S) > W)
            summary(ALL, f'dwell {dw:g} s, {W:g} s after a novel frame (table)', f, table)
            summary(ALL, f'dwell {dw:g} s, {W:g} s after a novel frame (valid)', f, valid)
            summary(ALL, f'dwell {dw:g} s, {W:g} s after a novel frame (fresh)', f, fresh)
    if '--more' in sys.argv:
        for W in (2.0, 3.0):
            for post, nm, dw in ((0.9995, 0.5, 10.0), (0.9999, 0.5, 10.0), (0.999, 0.25, 10.0), (0.999, 0.5, 12.0), (0.999, 0.5, 15.0)):
                f = lambda S, W=W, post=post, nm=nm, dw=dw: rule(S, post=post, nm=nm, dwell=dw) & (since_novel(S) > W)
                summary(ALL, f'{W:g} s, post {post}, nov {nm}, dwell {dw:g} (table)', f, table)
                summary(ALL, f'{W:g} s, post {post}, nov {nm}, dwell {dw:g} (valid)', f, valid)
