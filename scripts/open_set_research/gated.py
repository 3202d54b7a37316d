# ruff: noqa  (exploration code, kept as it was run: see README.md)
"""Reading: the filtered `reliable` with the model's temporal gate, as the node and `classify --temporal` run it, against
every frame through the cascade (as `evaluate` rates it), on every row of the open-set table and of its validation
sets (build/open-set/; OPEN_SET_OUT=DIR reads another build): worst precision, coverage, unknown frames flagged,
the rows below 98 %, and the coverage of the same-light and sunny rows (the figures of docs/open-set.md, "which
output carries which flag")."""
import os, sys
sys.path.insert(0, str(__import__('pathlib').Path(__file__).resolve().parent))
os.environ.setdefault('OPEN_SET_OUT', str(__import__('pathlib').Path(__file__).resolve().parents[2] / 'build' / 'open-set'))
import familiar as F, dwell as D, novel_reset as N
import numpy as np
from place_recognition.evaluation.openset import open_decisions, _times, _concat
from place_recognition.reliability.gate import run_gated
from place_recognition.reliability.temporal import TemporalFilter, filtered_reliable, since_novel, state_dwell, recent_novelty
ALL = D.sequences()
res = {}
for k, S in ALL.items():
    key, name = k.split(':'); model = S['model']; mdir = D.MODELS[key]; method = model.default_method
    sc = D.load(mdir, name); unk = D.load(mdir, D.UNK[key])
    first = open_decisions(model, sc, method, n_cues=1)
    if sc.known.all():
        first = _concat(first, open_decisions(model, unk, method, n_cues=1))
    g = model.calibration.gate.get(method)
    d, t, truth, m = S['d'], S['t'], S['truth'], S['m']
    run = run_gated(TemporalFilter.from_model(model, method), d, first, t, g)
    dd = run.decisions; thr = model.calibration.evidence.reliable.get(method)
    rel = filtered_reliable(run.states, run.posterior, dd.best, dd.unknown, dd.novelty, thr, m, state_dwell(run.states, t),
                            quiet=since_novel(dd.unknown, dd.uninformative, t), recent=recent_novelty(np.where(run.gated, np.nan, dd.novelty), t))  # as the filter: gated frames left out
    base = F.rule(S, win=30.0, bound=0.15) if thr is not None else np.zeros(len(t), bool)
    kn = truth >= 0
    def stats(r, s):
        n = r.sum(); return (np.sum(r & (s == truth)) / n if n else np.nan, r[kn].mean(), r[~kn].sum())
    res[k] = (stats(base, S['s']), stats(rel, run.states), g, run.gated.mean())
table = [k for k in ALL if k not in N.VALIDATION]; valid = [k for k in ALL if k in N.VALIDATION]
for tag, keys in (('table', table), ('valid', valid)):
    pb = [res[k][0][0] for k in keys if np.isfinite(res[k][0][0])]; pg = [res[k][1][0] for k in keys if np.isfinite(res[k][1][0])]
    print(tag, 'gate off: worst', round(100*min(pb),1), 'flag rows', len(pb), 'mean cov', round(100*np.mean([res[k][0][1] for k in keys]),1), 'unk flagged', sum(res[k][0][2] for k in keys))
    print(tag, 'model gate: worst', round(100*min(pg),1), 'flag rows', len(pg), 'mean cov', round(100*np.mean([res[k][1][1] for k in keys]),1), 'unk flagged', sum(res[k][1][2] for k in keys),
          'failing', [(k.split(':')[1], round(100*res[k][1][0],1)) for k in keys if res[k][1][0] < 0.98])
    for k in keys:
        if 'cloudy-seed2' in k or 'sunny-seed7' in k or 'seed25' in k or 'seed37' in k or 'sunny-seed9' in k:
            print('   ', k, 'cov off', round(100*res[k][0][1],1), 'gated', round(100*res[k][1][1],1), 'gate', res[k][2], 'gated frac', round(res[k][3],2))
print('--- detail')
for k in ALL:
    (pb, cb, ub), (pg, cg, ug), g, fr = res[k]
    if (np.isfinite(pg) and pg < 0.995) or (not np.isfinite(pb) and np.isfinite(pg)):
        print(k, 'off', round(100*pb,1) if np.isfinite(pb) else '-', round(100*cb,1), '| gated', round(100*pg,1), round(100*cg,1))
sl=[res[k][1][1] for k in ALL if k.startswith('bundled:sim-cloudy-seed') and '0.36' not in k]
su=[res[k][1][1] for k in ALL if k.startswith('bundled:sim-sunny-seed')]
print('gated same light', [round(100*x,1) for x in sl], 'sunny', [round(100*x,1) for x in su])
