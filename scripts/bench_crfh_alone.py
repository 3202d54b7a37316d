#!/usr/bin/env python3
"""CRFH extraction and classification, each alone with warm caches (docs/performance.md).

Usage: scripts/bench_crfh_alone.py MODEL DATASET [--frames 20] [--repeats 7]
One OpenCV/BLAS thread; prints the median and best per-frame time over the repeats. `bench` times
the same stages inside the whole per-frame pipeline, where extraction evicts the classifier's data
from the caches; this isolates each stage.
"""
from __future__ import annotations

import argparse
import time

import cv2
import numpy as np
from threadpoolctl import threadpool_limits

from place_recognition.data.load import load_dataset
from place_recognition.model.place_model import PlaceModel


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('model')
    parser.add_argument('dataset')
    parser.add_argument('--frames', type=int, default=20)
    parser.add_argument('--repeats', type=int, default=7)
    args = parser.parse_args()
    cv2.setNumThreads(1)
    crfh = PlaceModel.load(args.model).cue('crfh')
    dataset = load_dataset(args.dataset)
    step = max(1, len(dataset) // args.frames)
    images = list(dataset.iter_images(list(range(0, len(dataset), step))[:args.frames]))
    with threadpool_limits(1):
        features = [crfh.cue.extract(image) for image in images]
        extract, classify = [], []
        for _ in range(args.repeats):
            t0 = time.perf_counter()
            for image in images:
                crfh.cue.extract(image)
            t1 = time.perf_counter()
            for feature in features:
                crfh.decision([feature])
            t2 = time.perf_counter()
            extract.append(1e3 * (t1 - t0) / len(images))
            classify.append(1e3 * (t2 - t1) / len(images))
    print(f'{len(images)} frames, {args.repeats} repeats, one thread; support vectors: {crfh.svm.support_.size}')
    print(f'crfh extract alone:  median {np.median(extract):.2f} ms, best {min(extract):.2f} ms')
    print(f'crfh classify alone: median {np.median(classify):.2f} ms, best {min(classify):.2f} ms')


if __name__ == '__main__':
    main()
