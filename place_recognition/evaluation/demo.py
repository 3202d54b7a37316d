"""The demo loop: classify a run frame by frame, show a live line every few frames, then summarise.

`run_demo(dataset, classify, places)` is independent of where the classification happens: `classify`
is any callable that takes a BGR frame and returns an `integration.Classification` (label, confidence,
cues used, per-cue timings). `cascade_classifier(model)` is the in-process one (the confidence cascade,
SIFT only when CRFH is unsure, with the model's temporal filter and gate as the place node runs them,
frames 1 / fps apart); a ROS front end can pass a callable that publishes the frame to the
nodes and waits for their answer. The summary is computed from what the classifier returned plus
the latency measured around each call.
"""
from __future__ import annotations

import sys
import time
from dataclasses import dataclass, field
from typing import Callable, TextIO

import numpy as np
from tqdm import tqdm

from place_recognition.evaluation.metrics import compute_saving, confusion_matrix, overall_accuracy
from place_recognition.reliability.gate import FLAG_PREFIX
from place_recognition.reliability.temporal import TemporalFilter
from place_recognition.runtime.cascade import Cascade, Classification
from place_recognition.runtime.gated import GatedCascade
from place_recognition.svm.rates import avg_class_rate
from place_recognition.util.checks import check_fps
from place_recognition.util.progress import progress as show_progress

Classifier = Callable[[np.ndarray], Classification]


class SequenceClassifier:
    """The offline classifier of one drive: the cascade frame by frame in this process, with the model's
    temporal filter and gate when it is calibrated for them (frame k at k / fps seconds), as `place_node`."""

    def __init__(self, model, method: str | None = None, tau: float | None = None, fps: float | None = None):
        cascade = Cascade(model, method=method, tau=tau)
        cal = cascade.calibration                       # an empty one for a model saved before calibration
        filt = TemporalFilter.from_model(model, cascade.method) if cal.temporal else None
        self.runner = GatedCascade(cascade, filt, cal.gate.get(cascade.method) if filt is not None else None)
        self.fps = check_fps(fps or cal.fps)
        self._count = 0

    def __call__(self, image: np.ndarray) -> Classification:
        stamp = self._count / self.fps
        self._count += 1
        return self.runner.run(image, stamp)


def cascade_classifier(model, method: str | None = None, tau: float | None = None) -> Classifier:
    """The offline classifier: the model's confidence cascade run in this process (`SequenceClassifier`)."""
    return SequenceClassifier(model, method, tau)


@dataclass
class DemoSummary:
    """What the demo measured on a run (rates over the frames whose true place the model knows)."""

    places: list[str]
    n_frames: int
    n_known: int
    avg_class_rate: float
    accuracy: float
    per_place_rate: dict[str, float]
    confusion: list[list[int]]
    second_cue_fraction: float               # frames that needed more than the first cue (SIFT)
    unsure_fraction: float                   # frames whose final decision was still below tau
    cue_ms: dict[str, float]                 # mean extract + classify ms per cue, over the frames that used it
    compute_saving: float                    # 1 - cost(cascade) / cost(every cue on every frame); nan without timings
    latency_ms: dict[str, float] = field(default_factory=dict)   # median, p95, max, mean of the whole call
    method: str = ''
    tau: float = float('nan')
    gated_fraction: float = 0.0              # unsure frames the temporal gate decided without SIFT

    def format(self) -> str:
        pct = (lambda v: 'n/a' if not np.isfinite(v) else f'{100 * v:.1f} %')
        cues = ', '.join(f'{c} {ms:.1f} ms' for c, ms in self.cue_ms.items())
        lines = [
            f'summary over {self.n_frames} frames ({self.n_known} of known places); method {self.method}, tau {self.tau:.3g}',
            f'  per-place-averaged classification rate  {pct(self.avg_class_rate)}   (overall accuracy {pct(self.accuracy)})',
            '  per place: ' + ', '.join(f'{p} {pct(r)}' for p, r in self.per_place_rate.items()),
            f'  frames that needed SIFT                 {pct(self.second_cue_fraction)}'
            + (f'   (the temporal gate kept {pct(self.gated_fraction)} more from it)' if self.gated_fraction else ''),
            f'  decisions still unsure after all cues   {pct(self.unsure_fraction)}',
            f'  compute saving vs. G-DAS on every frame {pct(self.compute_saving)}   (mean per cue: {cues})',
            '  latency per frame                       ' + ', '.join(
                f'{k} {v:.1f} ms' for k, v in self.latency_ms.items()),
        ]
        return '\n'.join(lines)

    def to_json(self) -> dict:
        return {k: getattr(self, k) for k in self.__dataclass_fields__}


def live_line(index: int, truth: str, result: Classification, latency_ms: float) -> str:
    """One line of the live view: frame, true room, decision, confidence, cues, latency."""
    mark = 'ok ' if result.label == truth else 'ERR'
    sure = 'sure  ' if result.confident else 'unsure'
    return (f'{index:5d}  true {truth:<18} -> {result.label:<18} {mark}  confidence {result.confidence:6.3f} {sure}  '
            f'cues {"+".join(result.cues):<9}  {latency_ms:6.1f} ms')


def run_demo(dataset, classify: Classifier, places: list[str], every: int = 10, out: TextIO | None = None,
             progress: bool = False) -> DemoSummary:
    """Classify every frame of `dataset` with `classify`, print a live line every `every` frames to `out`
    (through tqdm, so a progress bar on stderr stays intact), and return the summary."""
    if every < 1:
        raise ValueError(f'every must be >= 1, got {every}')
    out = out or sys.stdout
    index = {p: i for i, p in enumerate(places)}
    n = len(dataset)
    y = np.full(n, -1, np.int64)
    pred = np.full(n, -1, np.int64)
    n_cues = np.zeros(n, np.int64)
    gated = np.zeros(n, bool)
    confident = np.zeros(n, bool)
    latency = np.zeros(n)
    cue_times: dict[str, list[float]] = {}
    method, tau = '', float('nan')
    # a bar on a terminal (live lines written through it), a progress line every few seconds in a log
    on_terminal = progress and sys.stderr.isatty()
    frames = (tqdm(range(n), desc='classifying', unit='frame', file=sys.stderr) if on_terminal
              else show_progress(range(n), desc='classifying', unit='frame', enabled=progress))
    for i in frames:
        image = dataset.image(i)
        t0 = time.perf_counter()
        result = classify(image)
        latency[i] = 1000 * (time.perf_counter() - t0)
        truth = dataset.labels[i]
        y[i] = index.get(truth, -1)
        pred[i] = index.get(result.label, -1)
        n_cues[i] = len(result.cues)
        gated[i] = any(f.startswith(FLAG_PREFIX) for f in result.flags)
        confident[i] = result.confident
        method, tau = result.method, result.tau
        for cue, timing in result.timing_ms.items():
            cue_times.setdefault(cue, []).append(timing.extract_ms + timing.classify_ms)
        if i % every == 0 or i == n - 1:
            line = live_line(i, truth, result, latency[i])
            if on_terminal:
                tqdm.write(line, file=out)
            else:
                print(line, file=out, flush=True)
    known = y >= 0
    m = len(places)
    yk, pk = y[known], pred[known]
    cue_ms = {c: float(np.mean(v)) for c, v in cue_times.items()}
    order = [c for c in cue_ms]                     # cues in the order the cascade first used them
    fractions = [float(np.mean(n_cues > k)) for k in range(1, len(order))]
    saving = compute_saving([cue_ms[c] for c in order], fractions) if len(order) > 1 else float('nan')
    # a decision outside `places` (a remote classifier may answer anything) counts as wrong
    rates = {p: float(np.mean(pk[yk == j] == j)) if np.any(yk == j) else float('nan') for j, p in enumerate(places)}
    valid = pk >= 0
    return DemoSummary(
        places=list(places), n_frames=n, n_known=int(known.sum()),
        avg_class_rate=avg_class_rate(yk, pk, m), accuracy=overall_accuracy(yk, pk) if known.any() else float('nan'),
        per_place_rate=rates,
        confusion=confusion_matrix(yk[valid], pk[valid], m).tolist(),
        second_cue_fraction=float(np.mean(n_cues > 1)) if n else float('nan'),
        unsure_fraction=float(np.mean(~confident)) if n else float('nan'),
        cue_ms=cue_ms, compute_saving=saving,
        latency_ms={'median': float(np.median(latency)), 'p95': float(np.percentile(latency, 95)),
                    'max': float(latency.max()), 'mean': float(latency.mean())} if n else {},
        method=method, tau=tau, gated_fraction=float(np.mean(gated)) if n else 0.0)
