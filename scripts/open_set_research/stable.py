# ruff: noqa  (exploration code, kept as it was run: see README.md)
"""Reading: the filtered `reliable` with other dwells, and with a limit on how often the filtered answer changed
in the last W seconds, a stricter posterior or novelty bound, on the decisions of the 26 rows of the open-set
table (build/open-set/, after `make open-set-table`). Per rule: the worst precision (unknown frames counted as
errors), the most unknown-room frames flagged in one drive, the mean coverage of the known frames, same-light
(seed 2) and sunny (seed 7) coverage, and the rows failing 98 % / 2 %."""
import sys
from pathlib import Path
sys.path.insert(0, str(Path(__file__).resolve().parent))
from dwell import *            # noqa
import dwell as D
from open_set_table import SIM_SETS, SAME_LIGHT_MORE

D.MODELS['mfswap'] = D.OUT / 'multifloor-model-default-swapped'
D.SETS['bundled'] = [name for name, *_ in SIM_SETS]
D.SETS['mfswap'] = ['multifloor-test']
D.UNK['mfswap'] = 'sim-same-light-unknown'
D.SETS['small'] = ['sim-cloudy-seed2', *SAME_LIGHT_MORE]

def changes_within(S, W):
    """(n,) number of changes of the filtered answer in the W seconds up to each frame (the last one included)."""
    s, t = S['s'], S['t']
    ch = np.r_[False, s[1:] != s[:-1]].astype(np.int64); c = np.cumsum(ch)
    j = np.searchsorted(t, t - W, side='left')       # first frame within W seconds
    return c - c[j] + ch[j]

def summary(ALL, tag, f):
    bad, worst, most, covs = [], 1.0, 0.0, []
    for k, S in ALL.items():
        rel = f(S); truth, s = S['truth'], S['s']; kn = truth >= 0
        n = rel.sum(); pr = np.sum(rel & (s == truth)) / n if n else np.nan
        uf = rel[~kn].sum() / max((~kn).sum(), 1); covs.append(rel[kn].mean())
        if n: worst = min(worst, pr)
        most = max(most, uf)
        if (n and pr < 0.98) or uf > 0.02: bad.append(k.split(':')[1])
    keys = list(ALL)
    sl, su = covs[keys.index('bundled:sim-cloudy-seed2')], covs[keys.index('bundled:sim-sunny-seed7')]
    print(f'{tag:32s} worst {100*worst:5.1f} unk<= {100*most:5.2f} mean cov {100*np.mean(covs):4.1f} '
          f'same light {100*sl:4.1f} sunny {100*su:4.1f} failing {len(bad)} {bad}', flush=True)

if __name__ == '__main__':
    ALL = D.sequences()
    print(len(ALL), 'rows:', ', '.join(ALL))
    for T in (2.0, 3.0, 4.0, 5.0, 6.0, 7.0, 8.0, 9.0, 10.0, 12.0):
        summary(ALL, f'dwell {T:g} s', lambda S: rule(S, dwell=T))
    for T in (2.0, 3.0, 5.0):
        for W, K in ((8, 2), (15, 2), (20, 3)):
            summary(ALL, f'dwell {T:g} s, <= {K} changes in {W} s',
                    lambda S: rule(S, dwell=T) & (changes_within(S, W) <= K))
    summary(ALL, 'posterior 0.9995, 5 s, <= 2 in 8 s', lambda S: rule(S, post=0.9995, dwell=5.0) & (changes_within(S, 8) <= 2))
    summary(ALL, 'novelty <= 0, 5 s, <= 2 in 8 s', lambda S: rule(S, nm=0.0, dwell=5.0) & (changes_within(S, 8) <= 2))
