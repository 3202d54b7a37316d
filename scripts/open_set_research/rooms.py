# ruff: noqa  (exploration code, kept as it was run: see README.md)
"""Reading: the filtered answers flagged `reliable` on frames of rooms the bundled model never saw, on the
unknown-room drives (build/open-set/sim-extended-*), and what sets them apart from the flagged known frames."""
import os, sys, pickle
os.environ.setdefault('OPENBLAS_NUM_THREADS', '1'); os.environ.setdefault('OMP_NUM_THREADS', '1')
from pathlib import Path
ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT)); sys.path.insert(0, str(ROOT / 'scripts'))
import numpy as np
from open_set_table import model_key
from place_recognition.model.place_model import PlaceModel
from place_recognition.evaluation.openset import open_decisions, _times
from place_recognition.reliability.gate import run_gated
from place_recognition.reliability.temporal import TemporalFilter, filtered_reliable, state_dwell

OUT = ROOT / 'build' / 'open-set'
BUNDLED = ROOT / 'models' / 'default'

def load(model_dir, name):
    with open(OUT / 'scored' / f'{model_key(Path(model_dir))}-{name}.pkl', 'rb') as f: return pickle.load(f)

def seq(model, name):
    sc = load(BUNDLED, name); method = model.default_method
    d = open_decisions(model, sc, method); t = _times(model, sc)
    f = TemporalFilter.from_model(model, method)
    run = run_gated(f, d, d, t, None)
    truth = np.where(sc.known, sc.y, -1)
    return dict(d=d, s=run.states, p=run.posterior, t=t, truth=truth, m=len(model.places), sc=sc)

if __name__ == '__main__':
    model = PlaceModel.load(BUNDLED)
    for name in sys.argv[1:]:
        S = seq(model, name); d, s, t, truth = S['d'], S['s'], S['t'], S['truth']
        dw = state_dwell(s, t)
        rel = filtered_reliable(s, S['p'], d.best, d.unknown, d.novelty, 0.999, S['m'], dw)
        unk = truth < 0
        # time since the drive entered the current stretch of truth
        change = np.r_[True, truth[1:] != truth[:-1]]
        start = np.maximum.accumulate(np.where(change, np.arange(len(truth)), 0)); since = t - t[start]
        wrong = rel & (s != truth)
        print(f'{name}: flagged {rel.sum()}, wrong {wrong.sum()} (in unknown rooms {np.sum(rel & unk)} of {unk.sum()})')
        for i in np.flatnonzero(wrong):
            w = slice(max(0, i - 15), i + 1)
            agree = np.mean(d.best[w] == s[i]); used2 = np.mean(d.used[w] > 1)
            print(f'  i={i} truth={truth[i]} state={s[i]} dwell={dw[i]:.1f}s since-entry={since[i]:.1f}s nov={d.novelty[i]:.2f} '
                  f'conf={d.confidence[i]:.2f} used={d.used[i]} agree15={agree:.2f} sift15={used2:.2f} '
                  f'maxnov15={np.nanmax(d.novelty[w]):.2f} meannov15={np.nanmean(d.novelty[w]):.2f}')
        ok = rel & ~wrong
        w = [slice(max(0, i - 15), i + 1) for i in np.flatnonzero(ok)]
        print('  right flagged: agree15 median %.2f p10 %.2f; meannov15 median %.2f p90 %.2f; maxnov15 p90 %.2f' % (
            np.median([np.mean(d.best[x] == s[i]) for x, i in zip(w, np.flatnonzero(ok))]),
            np.percentile([np.mean(d.best[x] == s[i]) for x, i in zip(w, np.flatnonzero(ok))], 10),
            np.median([np.nanmean(d.novelty[x]) for x in w]), np.percentile([np.nanmean(d.novelty[x]) for x in w], 90),
            np.percentile([np.nanmax(d.novelty[x]) for x in w], 90)))
