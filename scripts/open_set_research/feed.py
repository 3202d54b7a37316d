# ruff: noqa  (exploration code, kept as it was run: see README.md)
"""Reading: what the temporal filter weighs, rated on the ImageCLEF score of the filtered answer against the same
filter without the open-set rules (`filtered_without_open_set`) on every drive into unknown rooms of the table and
of the validation sets, beside the lines it must keep: the other building's filtered recall and the share of the
known frames of those rows filtered `unknown` (<= 3 %), and the filter against the per-frame answer (>= -0.5 points),
on the decisions of build/open-set/ (OPEN_SET_OUT=DIR reads another build). Candidates, each changing only the
novelty the filter is fed (the per-frame decisions stay the package's): the package's combined novelty (`min`);
the filtered answer `unknown` wherever the frame was decided unknown by its novelty; SIFT's own novelty where SIFT
was computed (the cue that tells the rooms of the same building apart, scaled 0.9 / 1 / 1.1); the larger of the
combined novelty and SIFT's own; the larger of SIFT's own and CRFH's own times s (1 / 2.75: the per-frame rule of
one cue it can trust); the combined novelty less the mean of the last 120 s (frames decided unknown left out,
capped at 0.5); SIFT's own, and the larger of it and the combined novelty where CRFH's own is beyond x (a frame
far for CRFH is what tells another building). Only the models without another building (bundled, small office) are changed: the multifloor
models weigh SIFT already (`last`)."""
import os, sys, dataclasses
sys.path.insert(0, str(__import__('pathlib').Path(__file__).resolve().parent))
os.environ.setdefault('OPEN_SET_OUT', str(__import__('pathlib').Path(__file__).resolve().parents[2] / 'build' / 'open-set'))
import familiar as F, dwell as D, novel_reset as N
import numpy as np
from place_recognition.evaluation.openset import _concat, _plain_decisions, run_closed_filter
from place_recognition.evaluation.metrics import imageclef_score
from place_recognition.svm.rates import avg_class_rate
from place_recognition.reliability.gate import run_gated
from place_recognition.reliability.temporal import TemporalFilter
ALL = D.sequences()
CL, OB, OWN, FF = {}, {}, {}, {}
for k, S in ALL.items():
    key, name = k.split(':'); model = S['model']; mdir = D.MODELS[key]; method = model.default_method
    sc = D.load(mdir, name); OB[k] = bool(sc.known.all()); cal = model.calibration.novelty
    FF[k] = cal.first_far is not None
    parts = [sc] + ([D.load(mdir, D.UNK[key])] if OB[k] else [])
    p = _plain_decisions(model, parts[0], method, np.ones(len(parts[0].y), bool))
    if OB[k]: p = _concat(p, _plain_decisions(model, parts[1], method, np.ones(len(parts[1].y), bool)))
    CL[k] = run_closed_filter(model, p, S['t'], method)
    z = cal.standardise(np.concatenate([s.dissimilarity() for s in parts]))
    OWN[k] = np.stack([cal._own(z, c) for c in range(z.shape[1])], 1)

def baseline(d, t, W):
    nov = np.where(d.unknown | ~np.isfinite(d.novelty), np.nan, d.novelty); ok = np.isfinite(nov)
    s = np.r_[0.0, np.cumsum(np.where(ok, np.clip(nov, -3, 3), 0.0))]; c = np.r_[0, np.cumsum(ok)]
    a = np.searchsorted(t, t - W, side='left'); b = np.arange(len(t)); n = c[b] - c[a]
    return np.where(n > 0, (s[b] - s[a]) / np.maximum(n, 1), 0.0)

def fed(k, S, kind, x=1.0):
    d = S['d']; v = d.novelty.copy()
    if not FF[k]: return v
    so, co = OWN[k][:, -1], OWN[k][:, 0]; ok = (d.used > 1) & np.isfinite(so) & np.isfinite(v)
    if kind == 'sift': v[ok] = x * so[ok]
    elif kind == 'max-min-sift': v[ok] = np.maximum(v[ok], so[ok])
    elif kind == 'max-own': v[ok] = np.maximum(so[ok], x * co[ok])
    elif kind == 'relative': v = v - np.clip(baseline(d, S['t'], 120.0), 0.0, 0.5)
    elif kind == 'sift-unless-crfh-far': v[ok] = np.where(co[ok] > x, np.maximum(v[ok], so[ok]), so[ok])
    return v

def states(k, S, kind, x=1.0):
    if kind == 'package': return S['s']
    if kind == 'override': return np.where(S['d'].unknown & ~S['d'].uninformative, S['m'], S['s'])
    d2 = dataclasses.replace(S['d'], novelty=fed(k, S, kind, x))
    return run_gated(TemporalFilter.from_model(S['model'], S['model'].default_method), d2, d2, S['t'], None).states

def rate(tag, kind, x=1.0):
    up = {'table': [0, 0], 'valid': [0, 0]}; ku, rec, obu, fpf = [], [], [], []
    for k, S in ALL.items():
        m, truth, d = S['m'], S['truth'], S['d']; s = states(k, S, kind, x); kn = truth >= 0
        ans = np.where(s == m, -1, s)
        fpf.append(100 * (avg_class_rate(truth[kn], s[kn], m) - avg_class_rate(truth[kn], np.where(d.unknown, m, d.best)[kn], m)))
        if OB[k]: rec.append(np.mean(ans[~kn] == -1)); obu.append(np.mean(ans[kn] == -1)); continue
        part = up['valid' if k in N.VALIDATION else 'table']; part[1] += 1
        part[0] += imageclef_score(truth, ans)['score'] > imageclef_score(truth, CL[k])['score']; ku.append(np.mean(ans[kn] == -1))
    print(f"{tag:44s} above the closed filter: table {up['table'][0]}/{up['table'][1]}, validation {up['valid'][0]}/{up['valid'][1]} "
          f"(known filtered unknown up to {100*max(ku):.1f} %) | other building: recall >= {100*min(rec):.1f} %, known filtered "
          f"unknown <= {100*max(obu):.1f} % | filtered - per frame >= {min(fpf):+.2f}", flush=True)

rate('the package (combined min novelty)', 'package')
rate('unknown wherever the frame is novel', 'override')
for x in (0.9, 1.0, 1.1): rate(f'SIFT own x {x}', 'sift', x)
rate('max(combined, SIFT own)', 'max-min-sift')
for x in (1 / 2.75, 0.75, 1.0): rate(f'max(SIFT own, CRFH own x {x:.2f})', 'max-own', x)
rate('combined less its 120 s mean (<= 0.5)', 'relative')
for x in (0.75, 1.0, 1.5): rate(f'SIFT own; larger of it and min where CRFH own > {x}', 'sift-unless-crfh-far', x)
