"""Uninformative frames through the cascade: how many are flagged, decided unknown, confident, sent to SIFT.

    .venv/bin/python docs/open-set/uninformative.py MODEL_DIR [DATASET] [--blocks 1,3,5,7,9]

Takes the frames of DATASET (default: the multifloor test blocks in ../shared), ruins each in the
ways a camera does (lights off, blinded, defocused) and runs the model's cascade on every version.
The README's "uninformative frames never confident" row comes from this script.
"""
from __future__ import annotations

import argparse

import cv2
import numpy as np

from place_recognition.data.load import load_dataset
from place_recognition.model.place_model import PlaceModel
from place_recognition.runtime.cascade import Cascade

VARIANTS = {
    'black frame': lambda im: np.zeros_like(im),
    'white frame': lambda im: np.full_like(im, 255),
    'lights off (x0.1)': lambda im: (im * 0.1).astype(np.uint8),
    'blinded (+220 grey)': lambda im: np.clip(im.astype(np.int32) + 220, 0, 255).astype(np.uint8),
    **{f'Gaussian blur sigma {s} px': (lambda im, s=s: cv2.GaussianBlur(im, (0, 0), s)) for s in (4, 8, 12, 16, 24)},
    'unchanged': lambda im: im,
}


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument('model')
    p.add_argument('dataset', nargs='?', default='../shared/data/multifloor/places.lst')
    p.add_argument('--blocks', default='1,3,5,7,9')
    args = p.parse_args()
    cv2.setNumThreads(1)
    runner = Cascade(PlaceModel.load(args.model))
    data = load_dataset(args.dataset)
    if args.blocks:
        data = data.select_blocks([int(b) for b in args.blocks.split(',')])
    frames = list(data.iter_images())
    flagged = confident_flagged = sift_flagged = 0
    for name, ruin in VARIANTS.items():
        results = [runner.run(ruin(im)) for im in (frames[:1] if name.endswith('frame') else frames)]
        bad = [r for r in results if r.uninformative]
        flagged += len(bad) if name != 'unchanged' else 0
        confident_flagged += sum(r.confident for r in bad)
        sift_flagged += sum(len(r.cues) > 1 for r in bad)
        print(f'{name}: {len(results)} frames, uninformative {np.mean([r.uninformative for r in results]):.3f}, '
              f'unknown {np.mean([r.unknown for r in results]):.3f}, '
              f'confident {np.mean([r.confident for r in results]):.3f}', flush=True)
    print(f'flagged uninformative: {flagged}; of them confident: {confident_flagged}, sent to SIFT: {sift_flagged}')


if __name__ == '__main__':
    main()
