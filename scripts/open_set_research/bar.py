# ruff: noqa  (exploration code, kept as it was run: see README.md)
"""Reading: a bar on the filter's `unknown`: the filtered answer `unknown` only where the filter's posterior of
`unknown` is beyond PU (else the most likely place), with and without the filtered answer `unknown` wherever the
frame is decided unknown by its novelty; rated as feed.py rates what the filter weighs (the filtered ImageCLEF
score against the same filter without the open-set rules on the drives into unknown rooms of the table and of the
validation sets, their sum, the other building's lowest filtered recall and highest known share filtered unknown,
the filter against the per-frame answer), beside the filtered `reliable` (lowest precision, unknown frames
flagged) and the filtered ImageCLEF totals of the drives into unknown rooms and of the rows of another building,
on the decisions of build/open-set/ (OPEN_SET_OUT=DIR reads another build)."""
import os, sys
sys.path.insert(0, str(__import__('pathlib').Path(__file__).resolve().parent))
os.environ.setdefault('OPEN_SET_OUT', str(__import__('pathlib').Path(__file__).resolve().parents[2] / 'build' / 'open-set'))
import familiar as F, dwell as D, novel_reset as N   # familiar points dwell at OPEN_SET_OUT
import numpy as np
from place_recognition.evaluation.openset import _concat, _plain_decisions, run_closed_filter
from place_recognition.evaluation.metrics import imageclef_score
from place_recognition.svm.rates import avg_class_rate
from place_recognition.reliability.temporal import (TemporalFilter, filtered_reliable, state_dwell, since_novel,
                                                    recent_novelty)
ALL = D.sequences()
CL, OB, BEL, THR = {}, {}, {}, {}
for k, S in ALL.items():
    key, name = k.split(':'); model = S['model']; mdir = D.MODELS[key]; method = model.default_method
    sc = D.load(mdir, name); OB[k] = bool(sc.known.all())
    parts = [sc] + ([D.load(mdir, D.UNK[key])] if OB[k] else [])
    p = _plain_decisions(model, parts[0], method, np.ones(len(parts[0].y), bool))
    if OB[k]: p = _concat(p, _plain_decisions(model, parts[1], method, np.ones(len(parts[1].y), bool)))
    CL[k] = run_closed_filter(model, p, S['t'], method)
    d = S['d']; f = TemporalFilter.from_model(model, method); THR[k] = f.evidence.reliable.get(method)
    bel = np.zeros((len(d.best), S['m'] + 1))
    for i in range(len(d.best)):
        ex = None if not np.isfinite(d.novelty[i]) else bool(d.novelty[i] > 1.0)
        f.update_values(d.gaps[i], int(d.used[i]), bool(d.uninformative[i]), ex, d.novelty_cues[i], S['t'][i], float(d.novelty[i]))
        bel[i] = f.belief
    assert np.array_equal(bel.argmax(1), S['s']), k
    BEL[k] = bel

def rate(pu, novel_too):
    up = {'table': [0, 0], 'valid': [0, 0]}; rec, obu, fpf, prec = [], [], [], []; gain = flagged = 0; tot = [0.0, 0.0]
    for k, S in ALL.items():
        m, truth, d, t, bel = S['m'], S['truth'], S['d'], S['t'], BEL[k]; kn = truth >= 0
        s = S['s'] if pu is None else np.where(bel[:, m] > pu, m, bel[:, :m].argmax(1))
        if novel_too: s = np.where(d.unknown & ~d.uninformative, m, s)
        rel = filtered_reliable(s, bel[np.arange(len(s)), s], d.best, d.unknown, d.novelty, THR[k], m, state_dwell(s, t),
                                quiet=since_novel(d.unknown, d.uninformative, t), recent=recent_novelty(d.novelty, t))
        if rel.any(): prec.append(np.sum(rel & (s == truth)) / rel.sum())
        flagged += np.sum(rel & ~kn)
        ans = np.where(s == m, -1, s); score = imageclef_score(truth, ans)['score']; tot[OB[k]] += score
        fpf.append(100 * (avg_class_rate(truth[kn], s[kn], m) - avg_class_rate(truth[kn], np.where(d.unknown, m, d.best)[kn], m)))
        if OB[k]: rec.append(np.mean(ans[~kn] == -1)); obu.append(np.mean(ans[kn] == -1)); continue
        part = up['valid' if k in N.VALIDATION else 'table']; part[1] += 1
        df = score - imageclef_score(truth, CL[k])['score']; gain += df; part[0] += df > 0
    tag = ('argmax (the package)' if pu is None else f'unknown beyond {pu}') + (', and wherever novel' if novel_too else '')
    print(f"{tag:38s} above the closed filter: table {up['table'][0]}/{up['table'][1]}, validation {up['valid'][0]}/"
          f"{up['valid'][1]}, sum {gain:+.1f} | other building: recall >= {100*min(rec):.1f} %, known filtered unknown "
          f"<= {100*max(obu):.1f} % | filtered - per frame >= {min(fpf):+.2f} | filtered reliable >= {100*min(prec):.1f} %, "
          f"{flagged} unknown flagged | ImageCLEF totals: unknown rooms {tot[0]:.1f}, other building {tot[1]:.1f}", flush=True)

for pu in (None, 0.8, 0.9, 0.95):
    for novel_too in (False, True): rate(pu, novel_too)
