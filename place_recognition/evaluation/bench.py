"""Speed benchmark: per-frame cost of every stage, G-DAS on every frame, the cascade, and the BoW peer.

Runs on one core (OpenCV and BLAS limited to one thread) so the figures are what one robot core
gets. Each frame is decoded once; the stages are timed separately, then the cascade is run as the
node runs it (extracting SIFT only when CRFH is unsure) and timed end to end, followed by the
temporal filter's update when the model is calibrated for it. The image-quality check (part of the
cascade's first step) is also timed on its own.
"""
from __future__ import annotations

import resource
import time

import cv2
import numpy as np
from threadpoolctl import threadpool_limits

from place_recognition.cues.kernel_paths import describe, model_kernel_paths
from place_recognition.data.dataset import naming_frame
from place_recognition.data.framesize import conform
from place_recognition.data.quality import assess
from place_recognition.reliability.temporal import TemporalFilter
from place_recognition.runtime.cascade import Cascade
from place_recognition.runtime.streaming import StreamingCascade, StreamOptions
from place_recognition.util.memory import keep_freed_memory
from place_recognition.util.progress import progress as show_progress


def _stats(ms: np.ndarray) -> dict:
    ms = np.asarray(ms, np.float64)
    return {'median': float(np.median(ms)), 'p95': float(np.percentile(ms, 95)), 'mean': float(np.mean(ms))}


def run_bench(model, dataset, method: str | None = None, max_frames: int | None = None,
              progress: bool = False, peers: bool = True) -> dict:
    """Time every stage on the frames of `dataset` (first `max_frames`); returns a JSON-able dict."""
    keep_freed_memory()        # what a robot process should do too: no page faults per frame
    method = method or model.default_method
    n = len(dataset) if max_frames is None else min(len(dataset), max_frames)
    idx = list(range(n))
    cascade = Cascade(model, method=method)
    times = {f'{c.name}_{s}': np.zeros(n) for c in model.cues for s in ('extract', 'classify')}
    cascade_ms, cascade_cues = np.zeros(n), np.zeros(n, np.int64)
    bow_ms = np.zeros(n)
    quality_ms, filter_us = np.zeros(n), np.zeros(n)
    cal, frame_size = model.calibration, model.frame_size
    # the filter's update timed alone, on the plain cascade's decisions
    temporal = TemporalFilter.from_model(model, method) if cal.temporal else None
    # the stream with the model's temporal gate: its own cascade, filter and gate, timed together
    stream = StreamingCascade.from_model(model, StreamOptions(method=method))
    threshold = stream.gate_threshold
    gated = stream if threshold is not None and len(model.cues) > 1 else None
    gated_ms, gated_cues = np.zeros(n), np.zeros(n, np.int64)
    bow = None
    if peers and 'sift' in model.cue_names:
        from place_recognition.evaluation.peers import BagOfWordsPeer
        s = model.cue('sift')
        bow = BagOfWordsPeer().fit(s.support_bank, s.svm.support_labels_, len(model.places))
    old_threads = cv2.getNumThreads()
    cv2.setNumThreads(1)
    try:
        with threadpool_limits(1):
            for i, image in enumerate(show_progress(dataset.iter_images(idx), total=n, desc='benchmarking',
                                                    unit='frame', enabled=progress)):
                with naming_frame(dataset, i):      # an error about one frame names its file
                    features = {}
                    t0 = time.perf_counter()
                    image, _ = conform(image, frame_size)      # part of the per-frame cost when sizes differ
                    assess(image, cal.quality)
                    quality_ms[i] = 1e3 * (time.perf_counter() - t0)
                    for c in model.cues:
                        t0 = time.perf_counter()
                        features[c.name] = c.cue.extract(image)
                        t1 = time.perf_counter()
                        c.decision([features[c.name]])
                        t2 = time.perf_counter()
                        times[f'{c.name}_extract'][i], times[f'{c.name}_classify'][i] = 1e3 * (t1 - t0), 1e3 * (t2 - t1)
                    if bow is not None:
                        t0 = time.perf_counter()
                        bow.predict_one(features['sift'])
                        bow_ms[i] = 1e3 * (time.perf_counter() - t0)
                    t0 = time.perf_counter()
                    result = cascade.run(image)
                    cascade_ms[i] = 1e3 * (time.perf_counter() - t0)
                    cascade_cues[i] = len(result.cues)
                    if temporal is not None:
                        t0 = time.perf_counter()
                        temporal.update(result, i / cal.fps)
                        filter_us[i] = 1e6 * (time.perf_counter() - t0)
                    if gated is not None:
                        t0 = time.perf_counter()
                        g = gated.run(image, i / cal.fps)
                        gated_ms[i] = 1e3 * (time.perf_counter() - t0)
                        gated_cues[i] = len(g.cues)
    finally:
        cv2.setNumThreads(old_threads)
    first = model.cue_names[0]
    first_ms = times[f'{first}_extract'] + times[f'{first}_classify']
    gdas_ms = sum(times.values())
    out = {
        'frames': n, 'method': method, 'tau': cascade.tau, 'threads': 1, 'cues': list(model.cue_names),
        'kernels': model_kernel_paths(model.cues),      # the CPU's SIMD features, each stage's kernel
        'support_vectors': {c.name: int(len(c.support_bank)) for c in model.cues},
        'stages_ms': {k: _stats(v) for k, v in times.items()},
        f'{first}_path_ms': _stats(first_ms),
        'gdas_every_frame_ms': _stats(gdas_ms),
        'cascade_ms': _stats(cascade_ms),
        'quality_ms': _stats(quality_ms),
        'temporal_update_us': _stats(filter_us) if temporal is not None else None,
        'cascade_second_cue_fraction': float(np.mean(cascade_cues > 1)),
        'fps': {'gdas_every_frame': 1e3 / float(np.mean(gdas_ms)), 'cascade': 1e3 / float(np.mean(cascade_ms)),
                f'{first}_only': 1e3 / float(np.mean(first_ms))},
        'ratios': {'cascade_over_gdas': float(np.mean(cascade_ms) / np.mean(gdas_ms)),
                   **{f'{c.name}_classify_over_extract': float(np.mean(times[f'{c.name}_classify'])
                                                               / np.mean(times[f'{c.name}_extract']))
                      for c in model.cues}},
        'peak_rss_mb': resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0,
    }
    if gated is not None:
        out['gated_cascade'] = {'gate': threshold, 'ms': _stats(gated_ms),
                                'second_cue_fraction': float(np.mean(gated_cues > 1))}
        out['ratios']['gated_cascade_over_gdas'] = float(np.mean(gated_ms) / np.mean(gdas_ms))
    if 'sift' in model.cue_names and 'crfh' in model.cue_names:
        sift_ms = times['sift_extract'] + times['sift_classify']
        out['ratios']['crfh_over_sift'] = float(np.mean(first_ms) / np.mean(sift_ms))
    if bow is not None:
        bow_total = times['sift_extract'] + bow_ms
        out['bow_peer_ms'] = {'classify': _stats(bow_ms), 'sift_extract_plus_classify': _stats(bow_total),
                              'fps': 1e3 / float(np.mean(bow_total)), 'trained_on': 'the model SIFT support vectors'}
    return out


def format_bench(b: dict) -> str:
    """A plain-text table of `run_bench` output (and of its `compare` block, when there is one)."""
    text = _format_one(b)
    if 'compare' in b:
        text += f"\n\ncompared model {b['compare'].get('model', '')}:\n" + _format_one(b['compare'])
    return text


def _format_one(b: dict) -> str:
    support = ', '.join(f'{k} {v}' for k, v in b.get('support_vectors', {}).items())
    lines = [f"{b['frames']} frames, one core, method {b['method']}, tau {b['tau']:.4g}"
             + (f'; support vectors: {support}' if support else ''),
             f"{'stage':<34}{'median ms':>10}{'p95 ms':>10}"]
    rows = [(k, v) for k, v in b['stages_ms'].items()]
    rows += [(k[:-3].replace('_', ' '), b[k]) for k in b if k.endswith('_path_ms')]
    cues = [c.upper() for c in b.get('cues') or ['crfh', 'sift']]
    if len(cues) > 1:
        rows += [('G-DAS on every frame', b['gdas_every_frame_ms']),
                 (f"cascade ({100 * b['cascade_second_cue_fraction']:.1f}% to {cues[1]})", b['cascade_ms'])]
        if 'gated_cascade' in b:
            g = b['gated_cascade']
            rows.append((f"gated {g['gate']:g} ({100 * g['second_cue_fraction']:.1f}% to {cues[1]})", g['ms']))
    else:      # one cue: the "cascade" is that cue on every frame
        rows += [(f'cascade (one cue: {cues[0]} on every frame)', b['cascade_ms'])]
    if 'bow_peer_ms' in b:
        rows += [('BoW peer classify', b['bow_peer_ms']['classify']),
                 ('BoW peer SIFT + classify', b['bow_peer_ms']['sift_extract_plus_classify'])]
    if 'quality_ms' in b:
        rows.append(('image-quality check', b['quality_ms']))
    for name, s in rows:
        lines.append(f"{name:<34}{s['median']:>10.2f}{s['p95']:>10.2f}")
    if b.get('temporal_update_us'):
        t = b['temporal_update_us']
        lines.append(f"{'temporal filter update (us)':<34}{t['median']:>10.1f}{t['p95']:>10.1f}")
    one_cue = len(cues) == 1           # G-DAS and the cascade are that cue: no G-DAS figures
    fps = ', '.join(f'{k} {v:.1f}' for k, v in b['fps'].items() if not (one_cue and k == 'gdas_every_frame'))
    ratios = ', '.join(f'{k} {v:.2f}' for k, v in b['ratios'].items() if not (one_cue and k == 'cascade_over_gdas'))
    lines.append(f'frames per second: {fps}')
    if ratios:
        lines.append(f'ratios (mean time): {ratios}')
    lines.append(f"peak memory (RSS): {b['peak_rss_mb']:.0f} MB")
    if 'kernels' in b:
        lines.append(f"kernels: {describe(b['kernels'])}")
    return '\n'.join(lines)
