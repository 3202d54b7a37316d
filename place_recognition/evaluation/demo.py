"""The demo loop: classify a run frame by frame, show a live line every few frames, then summarise.

`run_demo(dataset, classify, places)` is independent of where the classification happens: `classify`
is any callable that takes a BGR frame and returns a `runtime.cascade.Classification` (label, confidence,
cues used, per-cue timings). `cascade_classifier(model)` is the in-process one (the confidence cascade,
SIFT only when CRFH is unsure, with the model's temporal filter and gate as the place node runs them,
frames 1 / fps apart); a ROS front end can pass a callable that publishes the frame to the
nodes and waits for their answer. The summary is computed from what the classifier returned plus
the latency measured around each call.

Around the loop, the steps of `place-recognition demo` that need neither the simulator nor ROS:
the output folder (`prepare_demo_out`), the model check, `classify_run` (through the nodes a caller
starts, falling back to this process), `report_demo` and `multifloor_demo`.
"""
from __future__ import annotations

import shutil
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable, Sequence, TextIO

import numpy as np
from tqdm import tqdm

from place_recognition.evaluation.metrics import compute_saving, confusion_matrix, overall_accuracy
from place_recognition.reliability.gate import FLAG_PREFIX
from place_recognition.runtime.cascade import Classification
from place_recognition.runtime.streaming import StreamingCascade, StreamOptions
from place_recognition.svm.rates import avg_class_rate
from place_recognition.util.checks import check_fps
from place_recognition.util.progress import progress as show_progress

Classifier = Callable[[np.ndarray], Classification]


class SequenceClassifier:
    """The offline classifier of one drive: the cascade frame by frame in this process, with the model's
    temporal filter and gate when it is calibrated for them (frame k at k / fps seconds), as `place_node`."""

    def __init__(self, model, method: str | None = None, tau: float | None = None, fps: float | None = None):
        self.runner = StreamingCascade.from_model(model, StreamOptions(method, tau))
        self.fps = check_fps(fps or model.calibration.fps)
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
            f'summary over {self.n_frames} frames ({self.n_known} of known places); method {self.method}, '
            f'tau {self.tau:.3g}',
            f'  per-place-averaged classification rate  {pct(self.avg_class_rate)}   '
            f'(overall accuracy {pct(self.accuracy)})',
            '  per place: ' + ', '.join(f'{p} {pct(r)}' for p, r in self.per_place_rate.items()),
            f'  frames that needed SIFT                 {pct(self.second_cue_fraction)}'
            + (f'   (the temporal gate kept {pct(self.gated_fraction)} more from it)' if self.gated_fraction else ''),
            f'  decisions still unsure after all cues   {pct(self.unsure_fraction)}',
            f'  compute saving vs. G-DAS on every frame {pct(self.compute_saving)}   (mean per cue: {cues})',
            '  latency per frame                       ' + ', '.join(
                f'{k} {v:.1f} ms' for k, v in self.latency_ms.items()),
        ]
        return '\n'.join(lines)

    def to_dict(self) -> dict:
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


# --------------------------------------------------------------------------- the demo's steps around the loop
DEMO_MARKER = '.place_recognition_demo'


class DemoError(ValueError):
    """A demo request that cannot run (a one-line message, before any work)."""


class NodesUnavailable(Exception):
    """The ROS nodes could not be started; the demo then classifies in this process."""


def _say(text: str) -> None:
    print(text, flush=True)


def prepare_demo_out(out: Path, overwrite: bool) -> None:
    """Create the demo's output folder; replace an earlier one only with `overwrite`, and only if the
    demo made it (marker file), so a mistyped --out never deletes anything else."""
    if out.exists() and (not out.is_dir() or any(out.iterdir())):
        if not overwrite:
            raise DemoError(f'{out}: already exists; choose another --out, or pass --overwrite to replace '
                            'an earlier demo there')
        if not (out / DEMO_MARKER).is_file():
            raise DemoError(f'{out}: exists and is not a demo output folder (no {DEMO_MARKER}); not replacing it')
        shutil.rmtree(out)
    out.mkdir(parents=True, exist_ok=True)
    (out / DEMO_MARKER).write_text('made by place-recognition demo; --overwrite may replace this folder\n')


def check_demo_model(model, model_dir, places: Sequence[str]) -> None:
    """The model knows at least one of the simulated office's `places` (else the demo could rate nothing)."""
    if not set(places) & set(model.places):
        raise DemoError(f"model {model_dir} knows none of the simulated office's places ({', '.join(places)}): "
                        f"it knows {', '.join(model.places)}; the demo needs a model of the office")


StartNodes = Callable[[], tuple]          # () -> (classify with close(), stop() -> exit codes)


def classify_run(dataset, model, start_nodes: StartNodes | None = None, *, method: str | None = None,
                 every: int = 10, progress: bool = False, nodes_log: str = '',
                 say: Callable[[str], None] = _say) -> DemoSummary:
    """The demo loop on `dataset` through the nodes, else with the cascade in this process.

    `start_nodes()` starts place_node and sift_node and returns (classify, stop): `classify` a classifier
    with `close()`, `stop()` the nodes' exit codes by name; it raises `NodesUnavailable` when they cannot
    run, and the run is then classified in this process (`cascade_classifier(model, method)`). `say`
    narrates each step."""
    if start_nodes is not None:
        say('starting place_node and sift_node (separate processes, DDS on this machine only)...')
        try:
            classify, stop = start_nodes()
        except NodesUnavailable as e:
            say(f'the ROS nodes are not available ({e}): running the cascade in this process instead')
        else:
            try:
                say(f'replaying the run into the nodes frame by frame; each line is what place_node decided '
                    f'(a line every {every} frames; latency = camera frame published to decision received):')
                summary = run_demo(dataset, classify, model.places, every=every, progress=progress)
            finally:
                classify.close()
                codes = stop()
            say(f"nodes stopped ({', '.join(f'{n} exit {c}' for n, c in codes.items())}); their logs: {nodes_log}")
            return summary
    say(f'classifying frame by frame with the cascade in this process (a line every {every} frames):')
    return run_demo(dataset, cascade_classifier(model, method), model.places, every=every, progress=progress)


def report_demo(model, dataset, out: Path, *, peers: bool = False, progress: bool = False,
                show: Callable[[dict], None] | None = None) -> Path:
    """Every cue on every frame of the run (`evaluate_model`): `show(result)`, then out/evaluation.json and
    the report with its plots under out/report; returns the report's path."""
    from place_recognition.evaluation.experiment import evaluate_model
    from place_recognition.evaluation.report import write_report
    from place_recognition.util import jsonio
    result = evaluate_model(model, dataset, progress=progress, peers=peers)
    if show is not None:
        show(result)
    (out / 'evaluation.json').write_text(jsonio.dumps(result, indent=1) + '\n')
    return write_report(result, out / 'report')


def multifloor_demo(places_list: str, progress: bool = False, say: Callable[[str], None] = _say):
    """The earlier demo on the real multifloor frames (train blocks 0,2,4,6,8, test 1,3,5,7,9): returns the
    model and `scoring.quick_report` of the test blocks."""
    from place_recognition.data.load import load_dataset
    from place_recognition.evaluation.scoring import quick_report, score_dataset
    from place_recognition.training.train import TrainingOptions, train_model
    data = load_dataset(places_list)
    train, test = data.select_blocks([0, 2, 4, 6, 8]), data.select_blocks([1, 3, 5, 7, 9])
    say(f'multifloor: {len(data.places)} places; training on blocks 0,2,4,6,8 (every 5th frame), '
        f'testing on blocks 1,3,5,7,9 ({len(test)} frames)')
    model = train_model(train, TrainingOptions(progress=progress))
    return model, quick_report(model, score_dataset(model, test, progress=progress))
