# ruff: noqa  (exploration code, kept as it was run: see README.md)
"""Prototype: the simulated office with other materials (a look-alike building), by patching the texture seed and colours."""
import sys, os
sys.path.insert(0, str(__import__('pathlib').Path(__file__).resolve().parents[2]))
import numpy as np, colorsys, hashlib
import place_recognition.simulation.textures as T
BUILDING = int(sys.argv[2])
T.TEXTURE_SEED = 20070410 + 7919 * BUILDING
orig = T._rgb
def varied(h):
    c = orig(h)
    if not isinstance(h, str):
        return c
    k = int(hashlib.sha256(f'{BUILDING}:{h}'.encode()).hexdigest()[:8], 16)
    r = np.random.default_rng(k)
    hh, ll, ss = colorsys.rgb_to_hls(*[float(v) for v in c])
    hh = (hh + r.uniform(0, 1)) % 1.0
    ss = min(1.0, ss * r.uniform(0.6, 1.8) + r.uniform(0, 0.15))
    ll = min(0.97, max(0.03, ll * r.uniform(0.7, 1.2)))
    return np.array(colorsys.hls_to_rgb(hh, ll, ss), np.float32)
T._rgb = varied
from place_recognition.simulation import write_run
write_run(sys.argv[1], sys.argv[3], 0.98, int(sys.argv[4]), int(sys.argv[5]), progress=False)
