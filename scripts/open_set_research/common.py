# ruff: noqa  (exploration code, kept as it was run: see README.md)
"""Harness: shared loading of cached features and models."""
import os, sys
os.environ.setdefault('OPENBLAS_NUM_THREADS', '1'); os.environ.setdefault('OMP_NUM_THREADS', '1')
sys.path.insert(0, str(__import__('pathlib').Path(__file__).resolve().parents[2]))
import numpy as np
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
from place_recognition.cues.chi2 import HistogramBank
from place_recognition.cues.match import DescriptorBank

H = ROOT / 'build' / 'harness'
FEAT = H / 'feat'

class Feats:
    def __init__(self, name):
        z = np.load(FEAT / f'{name}.npz', allow_pickle=False)
        self.name = name
        self.crfh = HistogramBank.from_arrays(z, 'crfh_') if hasattr(HistogramBank, 'from_arrays') else None
        self.sift = DescriptorBank.from_arrays(z, 'sift_')
        self.labels = [str(s) for s in z['labels']]
        self.uninformative = z['uninformative']
        self.empty_sift = z['empty_sift']
        st = z['stamps']
        self.stamps = None if st.size == 0 else st
    def __len__(self):
        return len(self.labels)
    def bank(self, cue):
        return self.crfh if cue == 'crfh' else self.sift
    def subset(self, idx):
        import copy
        o = copy.copy(self)
        idx = np.asarray(idx)
        o.crfh = self.crfh.subset(idx); o.sift = self.sift.subset(idx)
        o.labels = [self.labels[i] for i in idx]
        o.uninformative = self.uninformative[idx]; o.empty_sift = self.empty_sift[idx]
        o.stamps = None if self.stamps is None else self.stamps[idx]
        return o
    def feature_lists(self):
        from place_recognition.evaluation.experiment import _histogram
        c = [_histogram(self.crfh[i]) for i in range(len(self))]
        s = [self.sift[i] for i in range(len(self))]
        return {'crfh': c, 'sift': s}
