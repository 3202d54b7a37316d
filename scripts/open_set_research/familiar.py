# ruff: noqa  (exploration code, kept as it was run: see README.md)
"""Reading: where the filtered `reliable` is wrong, the familiar conditions (the flag withheld while the mean
novelty of the last WIN seconds is above a bound: `temporal.recent_novelty`), and the steady time (the flag
withheld until the filter's posterior has stayed at its threshold for W seconds, not adopted), on the decisions of
every row of the open-set table and of its validation sets (build/open-set/, after `make open-set-table`;
OPEN_SET_OUT=DIR reads another build).

First, every wrong flag of the rule without the steady time, by kind: `lag` (the robot has entered the next room
and the filter still names the room it left: seconds since the label changed), `early` (the next room named
before the robot is in it), `unknown` (a frame of a room the model never saw), `other`. Then, per rule as in
novel_reset.py: the worst precision (unknown frames counted as errors), the most unknown-room frames flagged in
one drive, the coverage of the known frames, and the rows failing 98 % / 2 %, on the table's rows and on the
validation rows: the rule before the familiar conditions with steady times W and a stricter or looser posterior
and dwell; then the mean novelty over WIN seconds at bounds B (the package's rule at 30 s / 0.15), with and without
a steady time. Last, the median of each row's 30 s mean novelty over its known frames."""
import os, sys
from pathlib import Path
sys.path.insert(0, str(Path(__file__).resolve().parent))
import numpy as np
import dwell as D
from place_recognition.reliability.temporal import recent_novelty
if os.environ.get('OPEN_SET_OUT'):
    D.OUT = Path(os.environ['OPEN_SET_OUT'])
    D.MODELS.update(mf=D.OUT / 'multifloor-model-default', small=D.OUT / 'small-office-model-default')
import novel_reset as N
N.D.MODELS['mfswap'] = D.OUT / 'multifloor-model-default-swapped'


def window_all(ok, t, W):
    """(n,) ok held on every frame of the last W seconds (this one included)."""
    bad = np.cumsum(~ok); j = np.searchsorted(t, t - W - 1e-9, side='left')
    return (bad - np.where(j > 0, bad[np.maximum(j - 1, 0)], 0)) == 0


def rule(S, post=0.999, dwell=10.0, W=0.0, win=None, bound=None):
    """The filtered `reliable` before the familiar conditions, with a steady time W; with win and bound, also the
    mean novelty of the last win seconds at most bound (the package's `recent_novelty`)."""
    rel = D.rule(S, post=post, dwell=dwell) & (N.since_novel(S) > 5.0) & window_all(S['p'] >= post, S['t'], W)
    if win is not None:
        rel &= ~(recent_novelty(S['d'].novelty, S['t'], win) > bound)
    return rel


def kinds(ALL):
    tot = {}
    for k, S in ALL.items():
        rel = rule(S); s, truth, t = S['s'], S['truth'], S['t']
        wrong = np.flatnonzero(rel & (s != truth))
        if not len(wrong): continue
        chg = np.r_[0, np.flatnonzero(np.diff(truth)) + 1]; out = []
        for i in wrong:
            last = chg[chg <= i].max(); since = t[i] - t[last]; prev = truth[last - 1] if last else -9
            nxt = chg[chg > i]
            kind = ('lag' if s[i] == prev and since < 3 else 'unknown' if truth[i] < 0 else
                    'early' if len(nxt) and t[nxt[0]] - t[i] < 3 and s[i] == truth[nxt[0]] else 'other')
            out.append(f'{kind} {since:.1f} s'); tot[kind] = tot.get(kind, 0) + 1
        print(f"  {k.split(':')[1]:34s} {rel.sum():4d} flagged, {len(wrong)} wrong: {', '.join(out)}")
    print('  wrong flags by kind:', tot)


if __name__ == '__main__':
    ALL = D.sequences()
    # the validation rows that chose (seeds 41-78) and those rendered after the familiar conditions were fixed
    after = {f'bundled:{name}' for name, _, _, seed, *_ in N.VALIDATION_SETS if seed >= 81}
    table = [k for k in ALL if k not in N.VALIDATION]
    valid = [k for k in ALL if k in N.VALIDATION and k not in after]; fresh = [k for k in ALL if k in after]
    print(len(table), 'table rows,', len(valid), 'validation rows that chose,', len(fresh), 'that chose nothing')
    print('wrong flags without the steady time:'); kinds(ALL)
    for post, dw in ((0.999, 10.0), (0.998, 10.0), (0.995, 10.0), (0.999, 5.0)):
        for W in (0.0, 0.4, 0.6, 0.8, 1.0, 1.5, 2.0):
            f = lambda S, post=post, dw=dw, W=W: rule(S, post, dw, W)
            N.summary(ALL, f'posterior {post}, dwell {dw:g} s, steady {W:g} s (table)', f, table)
            N.summary(ALL, f'posterior {post}, dwell {dw:g} s, steady {W:g} s (valid)', f, valid)
            if fresh:
                N.summary(ALL, f'posterior {post}, dwell {dw:g} s, steady {W:g} s (fresh)', f, fresh)
    for W in (0.0, 0.8):
        for win in (10.0, 30.0, 60.0):
            for bound in (0.1, 0.15, 0.2, 0.25, 0.3):
                f = lambda S, W=W, win=win, bound=bound: rule(S, W=W, win=win, bound=bound)
                N.summary(ALL, f'steady {W:g} s, mean novelty of {win:g} s <= {bound} (table)', f, table)
                N.summary(ALL, f'steady {W:g} s, mean novelty of {win:g} s <= {bound} (valid)', f, valid)
                if fresh:
                    N.summary(ALL, f'steady {W:g} s, mean novelty of {win:g} s <= {bound} (fresh)', f, fresh)
    print('median of the 30 s mean novelty over the known frames of each row:')
    for k, S in ALL.items():
        print(f"  {k:44s} {np.nanmedian(recent_novelty(S['d'].novelty, S['t'], 30.0)[S['truth'] >= 0]):6.2f}")
