# ruff: noqa  (exploration code, kept as it was run: see README.md)
"""Reading: how often the cascade (no open-set rule) is right on the known frames the fixed blur threshold (3)
flags uninformative, per simulated set."""
import sys; sys.path.insert(0, str(__import__('pathlib').Path(__file__).resolve().parent))
from scored import *
from place_recognition.runtime.gdas import open_cascade
from place_recognition.data.quality import assess
from place_recognition.data.load import load_dataset
for s in ['sim-cloudy-seed2','sim-sunny-seed7','sim-night-seed3','sim-cloudy-0.36-seed4','sim-extended-cloudy-seed5']:
    mdl = model('bundled'); sc = scored_set('bundled', s); k = sc.known
    from place_recognition.data.quality import DEFAULT_THRESHOLDS
    from quality import uninformative
    sc.uninformative = uninformative(s, DEFAULT_THRESHOLDS)
    d = open_cascade('moaa', sc.per_cue('moaa'), mdl.weights['moaa'], mdl.tau['moaa'])
    u = sc.uninformative & k
    ds = load_dataset(str(ROOT / 'build' / 'open-set' / s / 'places.lst'))
    q = [assess(ds.image(int(i))) for i in np.flatnonzero(u)]
    reasons = {}
    for x in q:
        for r in x.reasons: reasons[r] = reasons.get(r, 0) + 1
    sharp = [x.to_dict()['sharpness'] for x in q]
    print(s, 'unin known', u.sum(), 'cascade right on them %.0f %%' % (100*np.mean(d.best[u] == sc.y[u])), reasons, 'sharpness', np.round(np.percentile(sharp, [0, 50, 100]), 2) if sharp else '')
