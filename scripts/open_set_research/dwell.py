# ruff: noqa  (exploration code, kept as it was run: see README.md)
"""Reading: rules for the filtered `reliable` on the decisions of every set of the open-set table.

Needs `make open-set-table` run once (build/open-set/scored/ and the models it trains). For each rule, per set:
precision counting unknown frames flagged as errors / coverage of the known frames / unknown frames flagged,
and the worst precision and the largest unknown share over the sets. The rules read the test labels only to
be rated; the ones tried: the posterior alone (no dwell), a stricter novelty bound, the dwell of the filtered
answer (seconds since it last changed), a run of agreeing in-set decisions ending at the frame, a fresh filter
started at the last change that must reach the posterior too.
"""
import os, sys, pickle
os.environ.setdefault('OPENBLAS_NUM_THREADS', '1'); os.environ.setdefault('OMP_NUM_THREADS', '1')
from pathlib import Path
ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT)); sys.path.insert(0, str(ROOT / 'scripts'))
import numpy as np
from open_set_table import model_key
from place_recognition.model.place_model import PlaceModel
from place_recognition.evaluation.openset import open_decisions, _times, _concat
from place_recognition.reliability.gate import run_gated
from place_recognition.reliability.temporal import TemporalFilter, filtered_reliable, state_dwell

OUT = ROOT / 'build' / 'open-set'
MODELS = {'bundled': ROOT / 'models' / 'default', 'mf': OUT / 'multifloor-model-default',
          'small': OUT / 'small-office-model-default'}
SETS = {'bundled': ['sim-cloudy-seed2', 'sim-sunny-seed7', 'sim-night-seed3', 'sim-cloudy-0.36-seed4',
                    'sim-extended-cloudy-seed5'], 'mf': ['multifloor-test'], 'small': ['sim-cloudy-seed2']}
UNK = {'bundled': 'multifloor-unknown', 'mf': 'sim-same-light-unknown', 'small': 'multifloor-unknown'}

def load(model_dir, name):
    with open(OUT / 'scored' / f'{model_key(Path(model_dir))}-{name}.pkl', 'rb') as f: return pickle.load(f)

def sequences():
    """Per set the rated sequence, as temporal_metrics builds it: decisions, filter states and posteriors, truth."""
    out = {}
    for key, mdir in MODELS.items():
        model = PlaceModel.load(mdir); method = model.default_method
        unk = load(mdir, UNK[key])
        for name in SETS[key]:
            sc = load(mdir, name)
            if sc.known.all():
                d = open_decisions(model, sc, method); t = _times(model, sc); du = open_decisions(model, unk, method)
                d = _concat(d, du); t = np.r_[t, t[-1] + np.median(np.diff(t)) * (1 + np.arange(len(du.best)))]
                truth = np.r_[sc.y, np.full(len(du.best), -1)]
            else:
                d = open_decisions(model, sc, method); t = _times(model, sc); truth = np.where(sc.known, sc.y, -1)
            run = run_gated(TemporalFilter.from_model(model, method), d, d, t, None)
            out[f'{key}:{name}'] = dict(d=d, s=run.states, p=run.posterior, t=t, truth=truth, m=len(model.places),
                                        model=model)
    return out

def rate(S, rel):
    truth, s = S['truth'], S['s']; kn = truth >= 0
    return (np.sum(rel & (s == truth)) / max(rel.sum(), 1), rel[kn].mean(), rel[~kn].sum() / max((~kn).sum(), 1))

def run_len(S, nm=0.5):
    d = S['d']; good = ~d.unknown & ~(np.nan_to_num(d.novelty, nan=-np.inf) > nm); r = np.zeros(len(d.best), int)
    for i in range(len(r)):
        if good[i]: r[i] = r[i-1] + 1 if i and good[i-1] and d.best[i-1] == d.best[i] else 1
    return r

def fresh(S):
    """A second filter, reset whenever the filter's answer changes: its state and posterior."""
    d, t, s = S['d'], S['t'], S['s']; f = TemporalFilter.from_model(S['model']); fs = np.zeros(len(s), int); fp = np.zeros(len(s))
    for i in range(len(s)):
        if i and s[i] != s[i-1]: f.reset()
        ex = None if not np.isfinite(d.novelty[i]) else bool(d.novelty[i] > 1.0)
        fs[i], fp[i] = f.update_values(d.gaps[i], int(d.used[i]), bool(d.uninformative[i]), ex, d.novelty_cues[i], t[i], float(d.novelty[i]))
    return fs, fp

def rule(S, post=0.999, nm=0.5, dwell=0.0):
    return filtered_reliable(S['s'], S['p'], S['d'].best, S['d'].unknown, S['d'].novelty, post, S['m'],
                             state_dwell(S['s'], S['t']), novelty_max=nm, dwell_min=dwell)

def show(tag, ALL, f):
    cells, worst, most = [], 1.0, 0.0
    for k, S in ALL.items():
        pr, cov, uf = rate(S, f(S)); worst = min(worst, pr); most = max(most, uf)
        cells.append('%5.1f/%4.1f/%3.1f' % (100 * pr, 100 * cov, 100 * uf))
    print('%-26s worst %5.1f, unknown flagged at most %4.2f |' % (tag, 100 * worst, 100 * most), ' '.join(cells), flush=True)

if __name__ == '__main__':
    ALL = sequences()
    print('sets:', ', '.join(ALL))
    show('posterior 0.999, no dwell', ALL, lambda S: rule(S))
    for p in (0.9995,): show(f'posterior {p}', ALL, lambda S: rule(S, post=p))
    for nm in (0.25, 0.0, -0.25): show(f'novelty <= {nm}', ALL, lambda S: rule(S, nm=nm))
    for k in (5, 10, 12, 20): show(f'run of {k} agreeing', ALL, lambda S: rule(S) & (run_len(S) >= k))
    F = {k: fresh(S) for k, S in ALL.items()}
    show('fresh filter at 0.999', ALL, lambda S: rule(S) & (F[next(k for k in ALL if ALL[k] is S)][0] == S['s'])
         & (F[next(k for k in ALL if ALL[k] is S)][1] >= 0.999))
    for T in np.arange(1.0, 4.01, 0.2): show(f'dwell {T:.1f} s', ALL, lambda S: rule(S, dwell=T))
