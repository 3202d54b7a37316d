# ruff: noqa  (exploration code, kept as it was run: see README.md)
import sys; sys.path.insert(0, str(__import__('pathlib').Path(__file__).resolve().parent))
from scored import *
from feats_nov import kernel_features, descriptor_features
from today import multifloor_test_mask
from place_recognition.evaluation.metrics import auroc

def frame_feats(model_name, set_name, mask=None):
    r = Rows(model_name, set_name); mdl = model(model_name); m = len(mdl.places)
    out = {}
    for c in ('crfh', 'sift'):
        out.update(kernel_features(r.K[c], r.sv_labels[c], m, c))
    out.update(descriptor_features(r.desc_best, r.desc_off))
    if mask is not None:
        out = {k: v[mask] for k, v in out.items()}
    return out

def au(a, b):
    v = np.r_[a, b]; ok = np.isfinite(v)
    lab = np.r_[np.zeros(len(a), bool), np.ones(len(b), bool)]
    return auroc(v[ok], lab[ok])[0]

if __name__ == '__main__':
    cases = []
    mf = frame_feats('bundled', 'multifloor')
    for s in ['sim-cloudy-seed2', 'sim-sunny-seed7', 'sim-night-seed3', 'sim-cloudy-0.36-seed4']:
        cases.append((f'bundled {s[4:14]} vs mf', frame_feats('bundled', s), mf))
    f = Feats('sim-extended-cloudy-seed5'); mdl = model('bundled')
    kn = np.array([l in mdl.places for l in f.labels])
    e = frame_feats('bundled', 'sim-extended-cloudy-seed5')
    cases.append(('bundled rooms', {k: v[kn] for k, v in e.items()}, {k: v[~kn] for k, v in e.items()}))
    cases.append(('mf100 vs office', frame_feats('mf100', 'multifloor', multifloor_test_mask()), frame_feats('mf100', 'sim-cloudy-seed2')))
    keys = list(cases[0][1].keys())
    print('%-16s' % 'feature' + ''.join('%22s' % c[0][:21] for c in cases))
    for k in keys:
        print('%-16s' % k + ''.join('%22.3f' % au(c[1][k], c[2][k]) for c in cases))
