"""Score a labelled data set with a model once, then evaluate any method, cue set or tau on the scores.

Every cue is extracted and classified on every frame (timed per frame), so G-DAS, each single cue
and the cascade at any tau are all read off the same decision values without re-extracting.
"""
from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np

from place_recognition.data.dataset import image_digest, naming_frame
from place_recognition.data.framesize import conform
from place_recognition.data.quality import assess
from place_recognition.runtime.cascade import resolve_tau
from place_recognition.runtime.gdas import accumulate, cascade
from place_recognition.svm.multiclass import METHODS, decide, scores
from place_recognition.svm.rates import avg_class_rate
from place_recognition.util.progress import progress as show_progress


@dataclass
class ScoredSet:
    """Decision values of every cue on every frame of a data set, with per-frame timings."""

    places: list[str]
    cue_names: list[str]
    y: np.ndarray                               # true place index (-1: a place the model does not know)
    labels: list[str]
    f_oaa: dict[str, np.ndarray]
    f_oao: dict[str, np.ndarray]
    dhat: dict[str, dict[str, np.ndarray]]      # cue -> method -> Dhat
    extract_ms: dict[str, np.ndarray] = field(default_factory=dict)
    classify_ms: dict[str, np.ndarray] = field(default_factory=dict)
    empty: dict[str, np.ndarray] = field(default_factory=dict)
    features: dict[str, list] = field(default_factory=dict)   # kept only when asked (peers reuse them)
    digests: list[str] = field(default_factory=list)          # datasets.image_digest of every frame
    similarity: dict[str, np.ndarray] = field(default_factory=dict)   # largest kernel value vs support vectors
    uninformative: np.ndarray | None = None     # (n,) image-quality check (`quality.assess`)
    stamps: list[float] | None = None           # the data set's stamps (bags), else None

    def dissimilarity(self) -> np.ndarray:
        """(n, P) novelty dissimilarities (inf where a cue's feature was empty)."""
        from place_recognition.reliability.novelty import dissimilarity
        d = np.stack([dissimilarity(self.similarity[c]) for c in self.cue_names], axis=1)
        for k, c in enumerate(self.cue_names):
            if c in self.empty:
                d[np.asarray(self.empty[c], bool), k] = np.inf
        return d

    def scores(self, method: str, cue: str) -> np.ndarray:
        return scores(method, self.f_oaa[cue], self.f_oao[cue], self.dhat[cue].get(method))

    def per_cue(self, method: str) -> list[np.ndarray]:
        return [self.scores(method, c) for c in self.cue_names]

    @property
    def known(self) -> np.ndarray:
        return self.y >= 0


def score_dataset(model, dataset, progress: bool = False, keep_features: bool = False) -> ScoredSet:
    """Extract and classify every cue of `model` on every frame of `dataset` (timed per frame)."""
    places = list(model.places)
    index = {p: i for i, p in enumerate(places)}
    y = np.array([index.get(label, -1) for label in dataset.labels], np.int64)
    n = len(dataset)
    f_oaa = {c.name: np.zeros((n, len(places))) for c in model.cues}
    f_oao = {c.name: np.zeros((n, len(places) * (len(places) - 1) // 2)) for c in model.cues}
    ext = {c.name: np.zeros(n) for c in model.cues}
    cls = {c.name: np.zeros(n) for c in model.cues}
    empty = {c.name: np.zeros(n, bool) for c in model.cues}
    kept = {c.name: [] for c in model.cues} if keep_features else {}
    digests = []
    sim = {c.name: np.zeros(n) for c in model.cues}
    uninformative = np.zeros(n, bool)
    thresholds = model.calibration.quality
    frame_size = model.frame_size
    for i, image in enumerate(show_progress(dataset.iter_images(), total=n, desc='scoring frames', unit='frame',
                                            enabled=progress)):
        with naming_frame(dataset, i):          # an error about one frame names its file
            digests.append(image_digest(image))
            image, _ = conform(image, frame_size)       # as the cascade sees it (framesize.py)
            uninformative[i] = assess(image, thresholds).uninformative
            for c in model.cues:
                t0 = time.perf_counter()
                feature = c.cue.extract(image)
                t1 = time.perf_counter()
                a, b, similarity = c.decision_and_similarity([feature])
                t2 = time.perf_counter()
                f_oaa[c.name][i], f_oao[c.name][i], sim[c.name][i] = a[0], b[0], similarity[0]
                ext[c.name][i], cls[c.name][i] = 1000 * (t1 - t0), 1000 * (t2 - t1)
                empty[c.name][i] = c.cue.is_empty(feature)
                if keep_features:
                    kept[c.name].append(feature)
    dhat = {c.name: {'moaa': c.svm.dhat_, 'moaa-oof': c.dhat_oof} for c in model.cues}
    stamps = getattr(dataset, 'stamps', None)
    return ScoredSet(places, model.cue_names, y, list(dataset.labels), f_oaa, f_oao, dhat, ext, cls, empty, kept,
                     digests, sim, uninformative, None if stamps is None else list(stamps))


def method_summary(model, scored: ScoredSet, method: str, tau: float | None = None) -> dict:
    """Place-averaged rates of each cue alone, G-DAS and the cascade at tau (default: the model's)."""
    k = scored.known
    y, m = scored.y[k], len(scored.places)
    per_cue = [v[k] for v in scored.per_cue(method)]
    weights = model.weights[method]
    out = {c: avg_class_rate(y, decide(method, v).best, m) for c, v in zip(scored.cue_names, per_cue)}
    tau = resolve_tau(model, method, tau)
    if len(per_cue) > 1:
        out['gdas'] = avg_class_rate(y, decide(method, accumulate(per_cue, weights)).best, m)
        result, used = cascade(method, per_cue, weights, tau)
        out['cascade'] = {'tau': tau, 'avg_class_rate': avg_class_rate(y, result.best, m),
                          'second_cue_fraction': float(np.mean(used > 1))}
    return out


def quick_report(model, scored: ScoredSet) -> dict:
    """method -> method_summary, for every method."""
    return {method: method_summary(model, scored, method) for method in METHODS}
