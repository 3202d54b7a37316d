# ruff: noqa  (exploration code, kept as it was run: see README.md)
"""Reading: rules for the filtered `reliable` that ask the filter's answer to be settled, on the decisions of every
set of the open-set table and of its validation sets (build/open-set/, after `make open-set-table`): the dwell
alone, and the dwell with at most K changes of the filtered answer in the last W seconds."""
import sys
from pathlib import Path
sys.path.insert(0, str(Path(__file__).resolve().parent))
from dwell import *            # noqa
import dwell as D

D.MODELS['mfswap'] = D.OUT / 'multifloor-model-default-swapped'
D.SETS['bundled'] += ['sim-extended-cloudy-seed6', 'sim-extended-sunny-seed11', 'sim-sunny-seed9', 'sim-cloudy-0.36-seed8']
D.SETS['mfswap'] = ['multifloor-test']
D.UNK['mfswap'] = 'sim-same-light-unknown'
D.SETS['bundled'] += sys.argv[1:]

def changes_within(S, W):
    """(n,) number of changes of the filtered answer in the W seconds up to each frame (the last one included)."""
    s, t = S['s'], S['t']
    ch = np.r_[False, s[1:] != s[:-1]].astype(np.int64); c = np.cumsum(ch)
    j = np.searchsorted(t, t - W, side='left')       # first frame within W seconds
    return c - c[j] + ch[j]

if __name__ == '__main__':
    ALL = D.sequences()
    print('sets:', ', '.join(ALL))
    for T in (2.0, 2.5, 3.0, 3.5, 4.0, 5.0): show(f'dwell {T:.1f} s', ALL, lambda S: rule(S, dwell=T))
    for W in (5, 8, 10, 15, 20):
        for K in (1, 2, 3):
            show(f'dwell 2 s, <= {K} changes in {W} s', ALL, lambda S: rule(S, dwell=2.0) & (changes_within(S, W) <= K))

def scan():
    ALL = D.sequences()
    for W in (6, 7, 8, 9):
        for K in (1, 2):
            f = lambda S: rule(S, dwell=2.0) & (changes_within(S, W) <= K)
            cov = np.mean([rate(S, f(S))[1] for S in ALL.values()])
            show(f'<= {K} in {W} s (mean cov {100 * cov:.1f})', ALL, f)
