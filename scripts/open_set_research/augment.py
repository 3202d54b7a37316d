# ruff: noqa  (exploration code, kept as it was run: see README.md)
"""Harness: photometric variants of the training frames, scored against the contiguous-fold models (known frames
under other light), to see whether they move like the sunny / night / 36 cm known frames."""
import sys, time
from pathlib import Path as _Path
ROOT = _Path(__file__).resolve().parents[2]
sys.path.insert(0, str(__import__('pathlib').Path(__file__).resolve().parent))
from calib import *
import cv2
from place_recognition.data.load import load_dataset
from place_recognition.training.extraction import extract_features
from place_recognition.cues.cue import make_cue

def transforms():
    rng = np.random.default_rng(0)
    def dark_noise(im):
        return np.clip(im.astype(np.float32) * 0.55 + rng.normal(0, 4, im.shape), 0, 255).astype(np.uint8)
    def gamma(g):
        lut = np.clip(255 * (np.arange(256) / 255) ** g, 0, 255).astype(np.uint8)
        return lambda im: lut[im]
    def warm(im):
        f = im.astype(np.float32) * np.array([0.75, 0.95, 1.1]); return np.clip(f, 0, 255).astype(np.uint8)
    def blur(im): return cv2.GaussianBlur(im, (0, 0), 1.5)
    def contrast(im):
        f = (im.astype(np.float32) - 128) * 0.6 + 128 + 20; return np.clip(f, 0, 255).astype(np.uint8)
    return {'dark_noise': dark_noise, 'gamma0.6': gamma(0.6), 'gamma1.6': gamma(1.6), 'warm': warm, 'blur': blur,
            'contrast': contrast}

class ListDS:
    def __init__(self, images): self.images = images; self.labels = ['x'] * len(images)
    def __len__(self): return len(self.images)
    def iter_images(self, indices=None): return iter(self.images)
    def image(self, i): return self.images[i]

def aug_rows(name, spec):
    path = CAL / f'{name}-aug.npz'
    if path.is_file():
        z = np.load(path); return {k: z[k] for k in z.files}
    mdl = model(name); fset, idx = train_index(name)
    ds = load_dataset(spec)
    imgs = [ds.image(int(i)) for i in idx]
    cues = [make_cue(c.name, c.config) for c in mdl.cues]
    tf = transforms()
    out = {}
    f = Feats(fset).subset(idx)
    for tname, fn in tf.items():
        t0 = time.time()
        aug = ListDS([fn(im) for im in imgs])
        feats = extract_features(aug, cues, False, 2)
        for cm, cue in zip(mdl.cues, cues):
            bank = cue.bank(feats[cm.name])
            ref = f.crfh if cm.name == 'crfh' else f.sift
            if cm.name == 'crfh':
                K = cue.pairwise(bank, ref, workers=1).kernel(cm.svm.gamma)
            else:
                ms = MatchSimilarities.compute(bank, ref, workers=1); K = ms.kernel(cm.svm.gamma)
                out[f'{tname}_sift_best_ab'] = ms.best_ab.astype(np.float32); out[f'{tname}_sift_offsets'] = bank.offsets
            out[f'{tname}_{cm.name}_K'] = K       # (n aug, n train): augmented frame i vs training frame j
        print(name, tname, f'{time.time() - t0:.0f} s', flush=True)
    np.savez(path, **out)
    return out

if __name__ == '__main__':
    specs = {'bundled': str(ROOT / 'build' / 'open-set' / 'sim-cloudy-0.98-seed1' / 'places.lst'), 'mf100': str(ROOT.parent / 'shared' / 'data' / 'multifloor' / 'places.lst')}
    for n in sys.argv[1:]:
        aug_rows(n, specs[n])
