# ruff: noqa  (exploration code, kept as it was run: see README.md)
import sys
from pathlib import Path as _Path
ROOT = _Path(__file__).resolve().parents[2]; sys.path.insert(0, str(__import__('pathlib').Path(__file__).resolve().parent))
from common import *
from place_recognition.data.quality import assess
from place_recognition.data.load import load_dataset, load_unlabelled
SPECS = {'multifloor': str(ROOT.parent / 'shared' / 'data' / 'multifloor' / 'places.lst')}
def spec(name):
    if name in SPECS: return SPECS[name]
    for base in (ROOT / 'build' / 'open-set', ROOT / 'build' / 'harness' / 'sim'):
        p = Path(base) / name / 'places.lst'
        if p.is_file(): return str(p)
    alias = {'office-cal-cloudy': 'office-cal-cloudy-seed31', 'office-cal-sunny': 'office-cal-sunny-seed32', 'office-cal-night': 'office-cal-night-seed33'}
    if name == 'other-building':
        from place_recognition.simulation.other_building import other_building_run
        return str(other_building_run())
    return str(ROOT / 'build' / 'harness' / 'sim' / alias[name] / 'places.lst')
def stats(name):
    path = FEAT / f'{name}-quality.npz'
    if path.is_file():
        z = np.load(path); return {k: z[k] for k in z.files}
    ds = load_dataset(spec(name))
    q = [assess(im).to_dict() for im in ds.iter_images()]
    out = {k: np.array([x[k] for x in q]) for k in ('p05', 'p95', 'std', 'clipped', 'sharpness')}
    np.savez(path, **out); return out
def uninformative(name, t):
    s = stats(name)
    return (s['p95'] < t['dark_p95']) | (s['p05'] > t['bright_p05']) | (s['clipped'] > t['clipped']) | (s['std'] < t['flat_std']) | (s['sharpness'] < t['blur_sharpness'])
if __name__ == '__main__':
    for n in sys.argv[1:]:
        stats(n); print(n, 'ok', flush=True)
